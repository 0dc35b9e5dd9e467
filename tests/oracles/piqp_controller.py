"""Test oracle: the joint-velocity controller of Fig. 3 (Eqs. 7-10) stated with numpy, mink.lie
and piqp, independently of the package's compiled ``control.controller.control_step``.

Per 1 ms control period: :meth:`VelocityQpController.alpha` is the reference's time scaling from
the braking capability (the paper's online modulation); the caller advances its reference by
α·Δt and hands :meth:`VelocityQpController.update` the result as a plain (position, quaternion,
twist) triple; ``update`` forms Eq. (7) and Eq. (9), intersects the velocity-limit objects,
solves Eq. (10) with piqp, checks the answer and returns the command. A failed or non-finite
solve never reaches the robot: the maximum-deceleration stop is commanded instead.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import mujoco
import numpy as np
from mink.lie import SO3
from numpy.typing import NDArray

from safety_sim.braking import JointLimits
from tests.oracles.piqp_qp import PiqpBoxSolver, build_qp
from tests.oracles.pose_task import PoseTask, TaskGains, pose_error, regularisation_velocity
from tests.oracles.velocity_limits import (
    BrakingVelocityLimit,
    JointPositionLimit,
    LimitContext,
    MaxVelocityLimit,
    VelocityBoundLimit,
    intersect,
)

FloatArray = NDArray[np.float64]
BOUND_TOL_RAD_S = 1e-7


class ControlOutput(NamedTuple):
    """What one controller update produced (a NamedTuple: built every 1 ms, and a frozen
    dataclass costs ~2 µs more to construct)."""

    qd_cmd_rad_s: FloatArray  # (7,) the command sent
    lower_rad_s: FloatArray  # (7,) the bounds it had to respect
    upper_rad_s: FloatArray  # (7,)
    v_des: FloatArray  # (6,) Eq. (7)
    ee_pos_m: FloatArray  # (3,) measured
    ee_des_m: FloatArray  # (3,) reference
    tracking_error_m: float  # position error norm
    ee_speed_m_s: float  # |J_p q̇| at the measured q̇: the end-effector speed this step
    v_des_norm_m_s: float  # |v_des| (translation part)
    alpha: float  # reference time scaling in [0, 1]
    fallback: bool  # True when the QP answer was rejected
    solver_status: str
    update_s: float  # wall time of the whole update


def braking_stop(last_cmd_rad_s: FloatArray, limits: JointLimits, dt_s: float) -> FloatArray:
    """Maximum-deceleration stop: each joint's command falls by q̈_max·Δt toward zero."""
    step = limits.qdd_max_rad_s2 * dt_s
    return np.sign(last_cmd_rad_s) * np.maximum(np.abs(last_cmd_rad_s) - step, 0.0)


def fallback_command(
    last_cmd_rad_s: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    limits: JointLimits,
    dt_s: float,
) -> FloatArray:
    """What is sent when a QP answer is rejected: the braking stop, kept inside the bounds
    (widened to contain 0, so that stopping is always allowed; a NaN bound constrains nothing,
    so that joint brakes at q̈_max)."""
    stop = braking_stop(last_cmd_rad_s, limits, dt_s)
    lo = np.where(np.isnan(lower), -np.inf, np.minimum(lower, 0.0))
    hi = np.where(np.isnan(upper), np.inf, np.maximum(upper, 0.0))
    return np.clip(stop, lo, hi)


def time_scaling(
    jacobian: FloatArray, twist_nominal: FloatArray, qd_brake_rad_s: FloatArray
) -> float:
    """α ∈ [0, 1]: the fraction of the nominal reference speed the braking bounds allow.

    The paper scales "the time to the next desired pose" with |q̇_brake| without a formula. Here
    α = min_i |q̇_brake,i| / |q̇_ff,i|, capped at 1, with q̇_ff the least-squares joint velocity of
    the nominal feed-forward twist: the reference slows only when the bounds would keep the joints
    from following it (so the human nearby but the bounds slack leaves the task untouched, as in
    Fig. 6, phase 1), and stops when they shrink to zero.
    """
    n = jacobian.shape[1]
    if not np.any(twist_nominal):
        return 1.0
    qd_ff = np.linalg.solve(jacobian.T @ jacobian + 1e-6 * np.eye(n), jacobian.T @ twist_nominal)
    need = np.abs(qd_ff)
    ratio = np.where(need > 1e-9, qd_brake_rad_s / np.maximum(need, 1e-9), np.inf)
    return float(np.clip(np.min(ratio), 0.0, 1.0))


class RefPose(NamedTuple):
    """A reference sample: position [m] (3,), orientation (w, x, y, z) (4,), twist (6,) =
    (linear [m/s], angular [rad/s]) in the world frame, already scaled by α."""

    pos_m: FloatArray
    quat_wxyz: FloatArray
    twist: FloatArray


def default_limits(limits: JointLimits) -> list[VelocityBoundLimit]:
    """The bounds of Eq. (10) the package's controller applies: Table I's q̇_max, the
    joint-position look-ahead and the safety policy's |q̇_brake|."""
    return [MaxVelocityLimit(limits), JointPositionLimit(limits), BrakingVelocityLimit()]


class VelocityQpController:
    """Eq. (10) with limit objects.

    Args:
        model: the compiled cell (for the Jacobian).
        site_id, dof_adr: end-effector site and robot dof addresses.
        limits: Table I (for q_reg and the fallback's deceleration).
        velocity_limits: the bound objects intersected each step (default: :func:`default_limits`).
        gains: Eq. (11).
        modulate: scale the reference with |q̇_brake| (the paper's online modulation).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site_id: int,
        dof_adr: NDArray[np.int_],
        limits: JointLimits,
        velocity_limits: list[VelocityBoundLimit] | None = None,
        gains: TaskGains | None = None,
        modulate: bool = True,
    ) -> None:
        self.task = PoseTask(model, site_id, dof_adr)
        self.limits = limits
        self.velocity_limits = (
            default_limits(limits) if velocity_limits is None else velocity_limits
        )
        self.gains = gains or TaskGains()
        self.modulate = modulate
        # The paper writes q_reg = (q_max − q_min)/2, which is half the range's width, not its
        # middle (for joint 4 it lies outside [q_min, q_max]); the middle (q_max + q_min)/2 is
        # what a regularisation toward the centre of the range needs.
        self.q_reg_rad = limits.q_mid_rad
        self.solver = PiqpBoxSolver(limits.n)
        self.last_cmd_rad_s = np.zeros(limits.n)
        self.fallbacks = 0

    def braking_stop(self, dt_s: float) -> FloatArray:
        return braking_stop(self.last_cmd_rad_s, self.limits, dt_s)

    def alpha(
        self,
        data: mujoco.MjData,
        twist_nominal: FloatArray,
        qd_brake_rad_s: FloatArray,
        hold: bool = False,
    ) -> float:
        """The reference's time scaling α for this period, from the nominal (unscaled) twist at
        the reference's current τ. ``hold`` freezes the reference (α = 0) whatever the
        modulation; without modulation α = 1; a NaN bound holds it (the update then falls
        back)."""
        if hold:
            return 0.0
        if not self.modulate:
            return 1.0
        if np.any(np.isnan(qd_brake_rad_s)):
            return 0.0
        _, _, jac = self.task.read(data)
        return time_scaling(jac, twist_nominal, qd_brake_rad_s)

    def update(
        self,
        data: mujoco.MjData,
        q_rad: FloatArray,
        qd_rad_s: FloatArray,
        qd_brake_rad_s: FloatArray,
        dt_s: float,
        reference: RefPose,
        alpha: float = 1.0,
    ) -> ControlOutput:
        """One control period towards ``reference`` (the reference advanced by α·Δt, its twist
        scaled by α; ``alpha`` is only reported)."""
        t0 = time.perf_counter()
        pos, quat, jac = self.task.read(data)
        ref = reference
        error = pose_error(ref.pos_m, SO3(wxyz=np.asarray(ref.quat_wxyz, float)), pos, quat)
        v_des = PoseTask.desired_twist(self.gains, error, ref.twist)
        qd_reg = regularisation_velocity(self.gains, self.q_reg_rad, q_rad)
        ctx = LimitContext(q_rad=q_rad, qd_rad_s=qd_rad_s, qd_brake_rad_s=qd_brake_rad_s, dt_s=dt_s)
        lower, upper = intersect(self.velocity_limits, ctx, self.limits.n)
        qp = build_qp(jac, v_des, qd_reg, self.gains.w_reg, lower, upper)
        sol = self.solver.solve(qp)
        fallback = not (
            sol.found
            and np.all(sol.x >= lower - BOUND_TOL_RAD_S)
            and np.all(sol.x <= upper + BOUND_TOL_RAD_S)
        )
        if fallback:
            self.fallbacks += 1
            cmd = fallback_command(self.last_cmd_rad_s, lower, upper, self.limits, dt_s)
        else:
            cmd = np.clip(sol.x, lower, upper)
        self.last_cmd_rad_s = cmd
        return ControlOutput(
            qd_cmd_rad_s=cmd,
            lower_rad_s=lower,
            upper_rad_s=upper,
            v_des=v_des,
            ee_pos_m=pos,
            ee_des_m=ref.pos_m,
            tracking_error_m=float(np.linalg.norm(error[:3])),
            ee_speed_m_s=float(np.linalg.norm(jac[:3] @ qd_rad_s)),
            v_des_norm_m_s=float(np.linalg.norm(v_des[:3])),
            alpha=alpha,
            fallback=bool(fallback),
            solver_status=sol.status,
            update_s=time.perf_counter() - t0,
        )
