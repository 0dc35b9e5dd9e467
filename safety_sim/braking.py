"""Braking capabilities of the robot (paper Sec. II, Eqs. 3-6) and Table I as data.

The paper's model assumes constant, state-independent acceleration and jerk limits (the
manufacturer's data sheet). It is kept behind the :class:`BrakingModel` protocol so that the
state-dependent model of Sec. V (Eqs. 12-13) can replace it without touching the controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numba import carray, cfunc, njit, vectorize
from numpy.typing import NDArray

from safety_sim.plugins import BRAKING_MODELS, C_SIGNATURE, StepFunction, compiled_step_function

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

# Joint torque limits of the Panda [N·m] (Franka data sheet; equal to the Menagerie force ranges)
# and its torque-rate limits [N·m/s] (the data sheet's τ̇_max).
PANDA_TAU_MAX_NM = _a((87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0))
PANDA_TAU_RATE_MAX_NM_S = _a((1000.0,) * 7)


@vectorize(["float64(float64, float64, float64)"], cache=True)
def eq3_joint_stop_time(qd_rad_s: float, qdd_max_rad_s2: float, t_slope_s: float) -> float:
    """The term inside the max of Eq. (3) for one joint: |q̇|/q̈_max + 2.5·q̈_max/q⃛_max [s]
    (a ufunc: broadcasts from Python, scalar inside kernels)."""
    return abs(qd_rad_s) / qdd_max_rad_s2 + 2.5 * t_slope_s


@vectorize(["float64(float64, float64, float64, float64)"], cache=True)
def eq5_brake_speed(
    t_stop_s: float, t_slope_s: float, qdd_max_rad_s2: float, qd_max_rad_s: float
) -> float:
    """Eq. (5) for one joint: max(0, min(q̇_max, (t'_stop − 2.5·t_slope)·q̈_max)) [rad/s]
    (a ufunc; NaN stays NaN)."""
    v = (t_stop_s - 2.5 * t_slope_s) * qdd_max_rad_s2
    v = v if (v >= 0.0 or v != v) else 0.0
    return v if (v <= qd_max_rad_s or v != v) else qd_max_rad_s


def joint_stopping_times(qd_rad_s: FloatArray, limits: JointLimits) -> FloatArray:
    """Per-joint worst-case stopping time, the term inside the max of Eq. (3) [s], shape (n,)
    (or (k, n) for k rows of velocities)."""
    return eq3_joint_stop_time(qd_rad_s, limits.qdd_max_rad_s2, limits.t_slope_s)  # type: ignore[no-any-return]


def stopping_time(qd_rad_s: FloatArray, limits: JointLimits) -> float:
    """Eq. (3): worst-case time for all joints to stop from velocity ``qd_rad_s`` [s].

    Args:
        qd_rad_s: joint velocities [rad/s], shape (n,).
        limits: the robot's joint limits (acceleration and jerk are used).
    """
    return float(np.max(joint_stopping_times(qd_rad_s, limits)))


@njit(cache=True)
def available_stop_time(t_col_s: float, dt_s: float, t_acq_s: float) -> float:
    """Eq. (4): time that can be allocated to braking, t'_stop = max(0, t_col − Δt − t_acq) [s]
    (the frame timing rules pass their own age for t_acq, :mod:`safety_sim.timing`)."""
    return max(0.0, t_col_s - dt_s - t_acq_s)


def brake_velocity(t_stop_available_s: float | FloatArray, limits: JointLimits) -> FloatArray:
    """Eq. (5): largest |q̇_i| that can still be braked to zero within the available time.

    |q̇_i,brake| = max(0, min(q̇_i,max, (t'_stop − 2.5 q̈_i,max/q⃛_i,max) q̈_i,max)).

    Eq. (6)'s safe velocity set is the box [−|q̇_brake|, |q̇_brake|] (the policies' bound).

    Returns:
        |q̇_brake| [rad/s], shape (n,) (or broadcast with ``t_stop_available_s``).
    """
    lim = limits
    return eq5_brake_speed(  # type: ignore[no-any-return]
        t_stop_available_s, lim.t_slope_s, lim.qdd_max_rad_s2, lim.qd_max_rad_s
    )


# ---- the braking-model plug-in (plugins.BRAKING_MODELS)
# inputs: t'_stop per joint [s] (n), q [rad] (n), q̇ [rad/s] (n); out: |q̇_brake| [rad/s] (n).
# A model may read q and q̇ (the state-dependent models of Sec. V); the constant one does not.
BR_T, BR_Q, BR_QD = 0, 1, 2  # blocks of n in the inputs


def limit_rows(limits: JointLimits) -> FloatArray:
    """[n, t_slope (n), q̈_max (n), q̇_max (n)]: the constant model's parameters."""
    lim = limits
    return np.concatenate([[lim.n], lim.t_slope_s, lim.qdd_max_rad_s2, lim.qd_max_rad_s])


@cfunc(C_SIGNATURE, cache=True)
def _constant_brake(params, state, inputs, out):  # type: ignore[no-untyped-def]
    """Eq. (5) per joint at the inputs' t'_stop."""
    n = int(params[0])
    p = carray(params, 1 + 3 * n)
    for i in range(n):
        out[i] = eq5_brake_speed(inputs[i], p[1 + i], p[1 + n + i], p[1 + 2 * n + i])
    return 0


@dataclass(frozen=True)
class ConstantBrakingParams:
    """The paper's model: constant data-sheet acceleration and jerk limits (Eq. 5); no
    parameters beyond the robot's Table I limits."""


@BRAKING_MODELS.register("constant", ConstantBrakingParams)
def constant_braking(params: ConstantBrakingParams, limits: JointLimits, **_: Any) -> StepFunction:
    return compiled_step_function(_constant_brake, limit_rows(limits), name="constant")
