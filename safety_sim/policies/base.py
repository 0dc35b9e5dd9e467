"""The safety-policy plug-in: from what the sensors say to a joint-velocity bound |q̇_bound|.

A policy is a :class:`~safety_sim.plugins.StepFunction` called by the step once per control
period, ``f(params, state, inputs, out)``, with ``out`` = |q̇_bound| [rad/s] (n,) and
``inputs`` laid out as below (n = 7 joints). The braking envelope ``IN_BRAKE`` is the braking
model's Eq. (5) at t'_stop − ``brake_lead_s`` (per joint), so a policy need not know the model.
Before the first usable frame the step holds the robot (bound 0) whatever the policy says.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from safety_sim.plugins import StepFunction

N = 7  # joints
IN_T = 0  # time [s]
IN_DS = 1  # d_s of the reading in use [m]
IN_TCOL = 2  # t_col = d_s / v_h [s]
IN_TAVAIL = 3  # t'_stop of the timing rule (Eq. 4 as applied) [s]
IN_AGE = 4  # age of the reading in use [s]
IN_STALE = 5  # 1 when the reading is older than the stale timeout
IN_EE_SPEED = 6  # measured end-effector speed of the previous step [m/s]
IN_Q = 7  # q [rad] (n)
IN_QD = IN_Q + N  # measured q̇ [rad/s] (n)
IN_BRAKE = IN_QD + N  # |q̇_brake| [rad/s] (n), see the module docstring
N_INPUTS = IN_BRAKE + N


@dataclass
class Policy:
    """A built policy: its step function and the lead [s] (n,) subtracted from t'_stop before
    the braking model gives it ``IN_BRAKE``."""

    function: StepFunction
    brake_lead_s: np.ndarray

    @property
    def name(self) -> str:
        return self.function.name


def no_lead(n: int = N) -> np.ndarray:
    return np.zeros(n)


def policy_inputs(
    t_s: float, d_s_m: float, t_col_s: float, t_avail_s: float, age_s: float, stale: bool,
    ee_speed_m_s: float, q: Any, qd: Any, brake: Any,
) -> np.ndarray:  # fmt: skip
    """The inputs vector as the step fills it (for tests and for calling a policy directly)."""
    head = [t_s, d_s_m, t_col_s, t_avail_s, age_s, float(stale), ee_speed_m_s]
    return np.concatenate(
        [head, np.asarray(q, float), np.asarray(qd, float), np.asarray(brake, float)]
    )
