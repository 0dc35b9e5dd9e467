"""The same controller as :class:`~safety_sim.control.controller.VelocityQpController`, fused
for speed.

Equal results, fewer Python calls: the pose error uses MuJoCo's quaternion routines instead of
``mink.lie`` (log(R_d Rᵀ) = R · log(Rᵀ R_d), the latter being ``mju_subQuat``), the standard
limits (Table I velocity, joint-position look-ahead, braking bound) are intersected inline, the
time scaling reuses one Cholesky factor from ``mju_cholFactor``, and Eq. (10) is solved by
MuJoCo's box-constrained QP solver ``mju_boxQP`` (projected Newton with an exact active set;
it agrees with a bounded least-squares reference to 1e-10 rad/s, piqp to 4e-7).
The arithmetic runs in compiled kernels (:mod:`safety_sim.control.kernels`), because at 1 kHz
the cost is Python's per-call overhead, not the arithmetic. ``tests/test_fast_controller.py``
compares its commands with the reference formulation's on recorded states.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.braking import JointLimits
from safety_sim.control import kernels as kn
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
MAX_RESTARTS = 20  # of mju_boxQP from its own answer before the answer counts as a failure


def pack_constants(
    limits: JointLimits, gains: TaskGains, position_limit: JointPositionLimit | None
) -> FloatArray:
    """The kernels' constant array K (rows named in :mod:`~safety_sim.control.kernels`): the
    gains of Eqs. (7) and (9) with q_reg = the middle of the range, and, with
    ``position_limit``, what the inline bounds need of Table I and of the joint-position
    look-ahead (the three standard limits)."""
    n = limits.n
    K = np.zeros((kn.N_CONST, max(n, 6)))
    K[kn.KP_REG_Q_REG] = gains.kp_reg_per_s * limits.q_mid_rad
    K[kn.KP, :6] = gains.kp_per_s
    K[kn.KP_REG] = gains.kp_reg_per_s
    K[kn.SCALARS, kn.W_REG] = gains.w_reg
    if position_limit is not None:
        K[kn.Q_MAX_M] = limits.q_max_rad - position_limit.margin_rad
        K[kn.Q_MIN_M] = limits.q_min_rad + position_limit.margin_rad
        K[kn.CAP] = limits.qd_max_rad_s
        K[kn.TWO_A] = 2.0 * position_limit.limits.qdd_max_rad_s2
        K[kn.SCALARS, kn.INV_LOOKAHEAD] = 1.0 / position_limit.lookahead_s
    return K


def solve_eq10(
    W: FloatArray,
    P: FloatArray,
    R: FloatArray,
    x: FloatArray,
    c: FloatArray,
    lower: FloatArray,
    upper_qp: FloatArray,
) -> tuple[int, int]:
    """Eq. (10) by ``mju_boxQP``: x ← argmin ½ xᵀPx + cᵀx over [lower, upper_qp], warm-started
    from x; ``x``, ``c``, ``lower``, ``upper_qp`` are the rows X, C, LO, HI_QP of ``W``, and
    ``R`` the solver's (n, n + 7) workspace. Returns (rank, restarts); rank −1 is a failure.
    With rank ≥ 0, W's row CMD holds the answer clipped into the true box and NORMS[OUT_OF_BOX]
    how far outside it the answer was.

    mju_boxQP can stop short of the optimum on these ill-conditioned problems (ω_reg = 1e-7):
    its answer is checked against the optimality conditions (``kernels.kkt_residual``) and the
    solver restarted from it, which converges (1-5 restarts in the cases seen,
    ``tests/data/boxqp_stalls.npz``); an answer still short of ``KKT_ACCEPT`` after
    ``MAX_RESTARTS`` is rejected like a failure (the braking-stop fallback).
    """
    n = x.shape[0]
    rank = mujoco.mju_boxQP(x, R, None, P, c, lower, upper_qp)
    restarts = 0
    while rank >= 0:
        residual = kn.check_answer(P, W, n)  # also clips the answer into row CMD
        if residual <= kn.KKT_TOL:
            break
        if residual == np.inf:  # NaN in the problem
            return -1, restarts
        if restarts == MAX_RESTARTS:
            return (rank if residual <= kn.KKT_ACCEPT else -1), restarts
        rank = mujoco.mju_boxQP(x, R, None, P, c, lower, upper_qp)
        restarts += 1
    return rank, restarts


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
        self.dof_adr = np.ascontiguousarray(dof_adr, dtype=np.int64)
        n = limits.n
        self.reference, self.limits, self.velocity_limits = reference, limits, velocity_limits
        self.gains = gains or TaskGains()
        self.modulate = modulate
        self.q_reg_rad = limits.q_mid_rad  # the middle of the range, see VelocityQpController
        self.fallbacks = 0
        self.restarts = 0  # mju_boxQP restarts from its own answer (see update)
        self.last_cmd_rad_s = np.zeros(n)
        # mj_jacSite writes the translational and rotational halves into rows of one array.
        self._jac = np.zeros((6, model.nv))
        self._jacp, self._jacr = self._jac[:3], self._jac[3:]
        self._JJ = np.zeros((6 + n, n))  # J (rows 0-5) and JᵀJ (rows 6..)
        self._P = np.zeros((n, n))
        self._R = np.zeros((n, n + 7))
        self._W = np.zeros((kn.N_ROWS, max(n, 6)))
        W = self._W
        self._x, self._c = W[kn.X, :n], W[kn.C, :n]
        self._lo, self._hi, self._hi_qp = W[kn.LO, :n], W[kn.HI, :n], W[kn.HI_QP, :n]
        std = [type(v) for v in velocity_limits]
        self._inline = std == [MaxVelocityLimit, JointPositionLimit, BrakingVelocityLimit]
        pos = velocity_limits[1] if self._inline else None
        assert pos is None or isinstance(pos, JointPositionLimit)
        self._K = pack_constants(limits, self.gains, pos)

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
        sid, n = self.site_id, self.limits.n
        mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, sid)
        mode = kn.HOLD if hold else (kn.MODULATE if self.modulate else kn.FULL_SPEED)
        alpha = kn.jacobian_and_scaling(
            self._jac, self.dof_adr, self.reference.peek().twist, qd_brake_rad_s, self._JJ, mode
        )
        ref = self.reference.advance(alpha, dt_s)
        inline = self._inline
        if not inline:
            ctx = LimitContext(q_rad, qd_rad_s, qd_brake_rad_s, dt_s)
            self._lo[:], self._hi[:] = intersect(self.velocity_limits, ctx, n)
        W = self._W
        err_m = kn.qp_setup(
            self._JJ,
            data.site_xpos,
            data.site_xmat,
            sid,
            ref.pos_m,
            ref.rot.wxyz,
            ref.twist,
            q_rad,
            qd_rad_s,
            qd_brake_rad_s,
            self.last_cmd_rad_s,
            self._K,
            self._P,
            W,
            inline,
        )
        rank, restarts = solve_eq10(W, self._P, self._R, self._x, self._c, self._lo, self._hi_qp)
        self.restarts += restarts
        dev = W[kn.NORMS, kn.OUT_OF_BOX] if rank >= 0 else np.inf
        out = W.copy()  # the outputs are rows of a fresh array, never overwritten later
        cmd = out[kn.CMD, :n]
        # One check covers failure, NaN (dev is inf) and bound violations.
        fallback = not (rank >= 0 and dev <= BOUND_TOL_RAD_S)
        lower, upper = out[kn.LO, :n], out[kn.HI, :n]
        if fallback:
            self.fallbacks += 1
            cmd = fallback_command(self.last_cmd_rad_s, lower, upper, self.limits, dt_s)
        self.last_cmd_rad_s = cmd
        return ControlOutput(
            qd_cmd_rad_s=cmd,
            lower_rad_s=lower,
            upper_rad_s=upper,
            v_des=out[kn.V_DES, :6],
            ee_pos_m=out[kn.EE_POS, :3],
            ee_des_m=ref.pos_m,
            tracking_error_m=err_m,
            ee_speed_m_s=float(out[kn.NORMS, kn.EE_SPEED]),
            v_des_norm_m_s=float(out[kn.NORMS, kn.V_DES_NORM]),
            alpha=alpha,
            fallback=fallback,
            solver_status=f"boxqp rank {rank}, {restarts} restarts",
            update_s=time.perf_counter() - t0,
        )
