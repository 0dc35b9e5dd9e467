"""Braking capabilities of the robot (paper Sec. II, Eqs. 3-6) and Table I as data.

The paper's model assumes constant, state-independent acceleration and jerk limits (the
manufacturer's data sheet). It is kept behind the :class:`BrakingModel` protocol so that the
state-dependent model of Sec. V (Eqs. 12-13) can replace it without touching the controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits of a serial robot, each of shape (n,).

    Attributes:
        q_min_rad: lower position limits [rad].
        q_max_rad: upper position limits [rad].
        qd_max_rad_s: velocity limits [rad/s].
        qdd_max_rad_s2: acceleration limits [rad/s^2].
        qddd_max_rad_s3: jerk limits [rad/s^3].
    """

    q_min_rad: FloatArray
    q_max_rad: FloatArray
    qd_max_rad_s: FloatArray
    qdd_max_rad_s2: FloatArray
    qddd_max_rad_s3: FloatArray

    def __post_init__(self) -> None:
        n = len(self.q_min_rad)
        for name in ("q_max_rad", "qd_max_rad_s", "qdd_max_rad_s2", "qddd_max_rad_s3"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"JointLimits.{name} must have {n} entries")

    @property
    def n(self) -> int:
        return len(self.q_min_rad)

    @cached_property
    def t_slope_s(self) -> FloatArray:
        """Time to ramp the acceleration from 0 to q̈_max at q⃛_max [s], shape (n,)."""
        return self.qdd_max_rad_s2 / self.qddd_max_rad_s3

    @cached_property
    def q_mid_rad(self) -> FloatArray:
        """Middle of the position range [rad], shape (n,)."""
        return 0.5 * (self.q_max_rad + self.q_min_rad)


def _a(values: tuple[float, ...]) -> FloatArray:
    return np.array(values, dtype=np.float64)


# Table I of the paper: the Franka Panda's published common joint limits. The only place where
# these data-sheet constants are written down.
PANDA_LIMITS = JointLimits(
    q_min_rad=_a((-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)),
    q_max_rad=_a((2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)),
    qd_max_rad_s=_a((2.175, 2.175, 2.175, 2.175, 2.610, 2.610, 2.610)),
    qdd_max_rad_s2=_a((15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)),
    qddd_max_rad_s3=_a((7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)),
)

# Joint torque limits of the Panda [N·m] (Franka data sheet; equal to the Menagerie force ranges).
PANDA_TAU_MAX_NM = _a((87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0))


def joint_stopping_times(qd_rad_s: FloatArray, limits: JointLimits) -> FloatArray:
    """Per-joint worst-case stopping time, the term inside the max of Eq. (3) [s], shape (n,)."""
    return np.abs(qd_rad_s) / limits.qdd_max_rad_s2 + 2.5 * limits.t_slope_s


def stopping_time(qd_rad_s: FloatArray, limits: JointLimits) -> float:
    """Eq. (3): worst-case time for all joints to stop from velocity ``qd_rad_s`` [s].

    Args:
        qd_rad_s: joint velocities [rad/s], shape (n,).
        limits: the robot's joint limits (acceleration and jerk are used).
    """
    return float(np.max(joint_stopping_times(qd_rad_s, limits)))


def available_stop_time(t_col_s: float, dt_s: float, t_acq_s: float) -> float:
    """Eq. (4): time that can be allocated to braking, t'_stop = max(0, t_col − Δt − t_acq) [s]."""
    return max(0.0, t_col_s - dt_s - t_acq_s)


def brake_velocity(t_stop_available_s: float | FloatArray, limits: JointLimits) -> FloatArray:
    """Eq. (5): largest |q̇_i| that can still be braked to zero within the available time.

    |q̇_i,brake| = max(0, min(q̇_i,max, (t'_stop − 2.5 q̈_i,max/q⃛_i,max) q̈_i,max)).

    Returns:
        |q̇_brake| [rad/s], shape (n,).
    """
    v = (t_stop_available_s - 2.5 * limits.t_slope_s) * limits.qdd_max_rad_s2
    return np.minimum(np.maximum(v, 0.0), limits.qd_max_rad_s)


def safe_velocity_bounds(
    t_col_s: float, dt_s: float, t_acq_s: float, limits: JointLimits
) -> tuple[FloatArray, FloatArray]:
    """Eq. (6): [q̇_safe] = [−|q̇_brake|, |q̇_brake|] from the time to collision (Eqs. 4-5).

    Returns:
        (lower, upper) joint velocity bounds [rad/s], each of shape (n,).
    """
    qd_brake = brake_velocity(available_stop_time(t_col_s, dt_s, t_acq_s), limits)
    return -qd_brake, qd_brake


class BrakingModel(Protocol):
    """What the controller needs to know of the robot's braking capability."""

    @property
    def limits(self) -> JointLimits: ...

    def brake_velocity(self, t_stop_available_s: float | FloatArray) -> FloatArray:
        """|q̇_brake| [rad/s], shape (n,), for the given available stopping time [s]."""
        ...


@dataclass(frozen=True)
class ConstantBrakingModel:
    """The paper's model: constant data-sheet acceleration and jerk limits (Eq. 5)."""

    limits: JointLimits = PANDA_LIMITS

    def brake_velocity(self, t_stop_available_s: float | FloatArray) -> FloatArray:
        return brake_velocity(t_stop_available_s, self.limits)
