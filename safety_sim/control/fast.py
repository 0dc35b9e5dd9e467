"""The same controller as :class:`~safety_sim.control.controller.VelocityQpController`, fused
for speed.

Equal results, fewer Python calls: the pose error uses MuJoCo's quaternion routines instead of
``mink.lie`` (log(R_d Rᵀ) = R · log(Rᵀ R_d), the latter being ``mju_subQuat``), the standard
limits (Table I velocity, joint-position look-ahead, braking bound) are intersected inline, the
time scaling reuses one Cholesky factor from ``mju_cholFactor``, and Eq. (10) is solved by
MuJoCo's box-constrained QP solver ``mju_boxQP`` (projected Newton with an exact active set;
it agrees with a bounded least-squares reference to 1e-10 rad/s, piqp to 4e-7).
``tests/test_fast_controller.py`` compares its commands with the reference formulation's on
recorded states.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.braking import JointLimits
from safety_sim.control.controller import BOUND_TOL_RAD_S, ControlOutput, fallback_command
from safety_sim.control.limits import (
    BrakingVelocityLimit,
    JointPositionLimit,
    LimitContext,
    MaxVelocityLimit,
    VelocityBoundLimit,
    intersect,
)
from safety_sim.control.task import TaskGains
from safety_sim.trajectory import TimeScaledReference

FloatArray = NDArray[np.float64]


class FastVelocityQpController:
    """Drop-in replacement of ``VelocityQpController`` (same arguments, same outputs)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        site_id: int,
        dof_adr: NDArray[np.int_],
        reference: TimeScaledReference,
        limits: JointLimits,
        velocity_limits: list[VelocityBoundLimit],
        gains: TaskGains | None = None,
        modulate: bool = True,
    ) -> None:
        self.model, self.site_id = model, site_id
        self.dof_adr = np.asarray(dof_adr)
        n = limits.n
        self.reference, self.limits, self.velocity_limits = reference, limits, velocity_limits
        self.gains = gains or TaskGains()
        self.modulate = modulate
        self.q_reg_rad = limits.q_mid_rad  # the middle of the range, see VelocityQpController
        self.fallbacks = 0
        self.last_cmd_rad_s = np.zeros(n)
        self._contiguous = bool(
            np.all(self.dof_adr == np.arange(self.dof_adr[0], self.dof_adr[0] + n))
        )
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self.jacobian = np.zeros((6, n))
        self._quat = np.zeros(4)
        self._rot_body = np.zeros(3)
        self._chol = np.zeros((n, n))
        self._qd_ff = np.zeros(n)
        self._x = np.zeros(n)
        self._R = np.zeros((n, n + 7))
        self._reg_eye = self.gains.w_reg * np.eye(n)
        self._ff_eye = 1e-6 * np.eye(n)
        self._kp = self.gains.kp_per_s
        self._kp_reg_q_reg = self.gains.kp_reg_per_s * self.q_reg_rad
        self._kp_reg = self.gains.kp_reg_per_s
        std = [type(v) for v in velocity_limits]
        self._inline = std == [MaxVelocityLimit, JointPositionLimit, BrakingVelocityLimit]
        if self._inline:
            pos = velocity_limits[1]
            assert isinstance(pos, JointPositionLimit)
            self._qmax_m = limits.q_max_rad - pos.margin_rad
            self._qmin_m = limits.q_min_rad + pos.margin_rad
            self._inv_la = 1.0 / pos.lookahead_s
            self._two_a = 2.0 * pos.limits.qdd_max_rad_s2
            self._cap = limits.qd_max_rad_s

    # The task reads the same quantities as PoseTask; exposed for the runner (ee speed).
    @property
    def task(self) -> FastVelocityQpController:
        return self

    def _bounds(
        self, q: FloatArray, qd: FloatArray, qd_brake: FloatArray, dt_s: float
    ) -> tuple[FloatArray, FloatArray]:
        if not self._inline:
            return intersect(self.velocity_limits, LimitContext(q, qd, qd_brake, dt_s), q.size)
        # Both sides at once: row 0 the gap to q_max, row 1 to q_min (as JointPositionLimit).
        gaps = np.maximum(np.array((self._qmax_m - q, q - self._qmin_m)), 0.0)
        b = np.minimum(np.minimum(gaps * self._inv_la, np.sqrt(self._two_a * gaps)), self._cap)
        b = np.minimum(b, qd_brake)
        return -b[1], b[0]

    def update(
        self,
        data: mujoco.MjData,
        q_rad: FloatArray,
        qd_rad_s: FloatArray,
        qd_brake_rad_s: FloatArray,
        dt_s: float,
        hold: bool = False,
    ) -> ControlOutput:
        t0 = time.perf_counter()
        m, sid, J = self.model, self.site_id, self.jacobian
        mujoco.mj_jacSite(m, data, self._jacp, self._jacr, sid)
        if self._contiguous:
            a = int(self.dof_adr[0])
            J[:3] = self._jacp[:, a : a + J.shape[1]]
            J[3:] = self._jacr[:, a : a + J.shape[1]]
        else:
            J[:3] = self._jacp[:, self.dof_adr]
            J[3:] = self._jacr[:, self.dof_adr]
        JT = J.T
        JtJ = JT @ J
        alpha = 1.0
        if hold:
            alpha = 0.0
        elif self.modulate:
            twist0 = self.reference.peek().twist
            if twist0.any():
                self._chol[:] = JtJ + self._ff_eye
                mujoco.mju_cholFactor(self._chol, 0.0)
                mujoco.mju_cholSolve(self._qd_ff, self._chol, JT @ twist0)
                # = min_i |q̇_brake,i| / |q̇_ff,i| as in time_scaling (|q̇_ff,i| ≤ 1e-9 never binds)
                ratio = qd_brake_rad_s / np.maximum(np.abs(self._qd_ff), 1e-9)
                alpha = min(1.0, max(0.0, float(ratio.min())))
        ref = self.reference.advance(alpha, dt_s)
        pos = data.site_xpos[sid]
        xmat = data.site_xmat[sid]
        mujoco.mju_mat2Quat(self._quat, xmat)
        mujoco.mju_subQuat(self._rot_body, ref.rot.wxyz, self._quat)
        error = np.empty(6)
        error[:3] = ref.pos_m - pos
        error[3:] = xmat.reshape(3, 3) @ self._rot_body
        v_des = self._kp * error + ref.twist
        qd_reg = self._kp_reg_q_reg - self._kp_reg * q_rad
        lower, upper = self._bounds(q_rad, qd_rad_s, qd_brake_rad_s, dt_s)
        w = self.gains.w_reg
        P = 2.0 * (JtJ + self._reg_eye)
        c = -2.0 * (JT @ v_des + w * qd_reg)
        x = self._x
        # warm start: the previous command, inside the box (np.clip costs 5 us, this 2)
        np.minimum(np.maximum(self.last_cmd_rad_s, lower, out=x), upper, out=x)
        # mju_boxQP needs lower < upper strictly; a zero-width box (a stopped joint) is widened
        # by 1e-12 rad/s and the answer clipped back into the true box below.
        rank = mujoco.mju_boxQP(x, self._R, None, P, c, lower, np.maximum(upper, lower + 1e-12))
        cmd = np.minimum(np.maximum(x, lower), upper)
        # One check covers failure, NaN (the comparison is False) and bound violations.
        fallback = not (rank >= 0 and float(np.abs(cmd - x).max()) <= BOUND_TOL_RAD_S)
        if fallback:
            self.fallbacks += 1
            cmd = fallback_command(self.last_cmd_rad_s, lower, upper, self.limits, dt_s)
        self.last_cmd_rad_s = cmd
        return ControlOutput(
            qd_cmd_rad_s=cmd,
            lower_rad_s=lower,
            upper_rad_s=upper,
            v_des=v_des,
            ee_pos_m=pos.copy(),
            ee_des_m=ref.pos_m,
            tracking_error_m=float(np.sqrt(error[0] ** 2 + error[1] ** 2 + error[2] ** 2)),
            alpha=alpha,
            fallback=bool(fallback),
            solver_status=f"boxqp rank {rank}",
            update_s=time.perf_counter() - t0,
        )
