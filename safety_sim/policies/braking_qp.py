"""``braking_qp``: the paper's braking bound |q̇_brake| = Eq. (5) at t'_stop (Eq. 4)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from safety_sim.braking import BrakingModel, ConstantBrakingModel
from safety_sim.policies.base import PolicyInput


@dataclass(frozen=True)
class BrakingQpPolicy:
    """Eq. (5) at the available stopping time, optionally compensated for the robot's lag.

    Eq. (6) bounds the *command*, but a jerk-limited robot realises a command late: a joint that
    accelerates toward a bound which starts to shrink needs 2·q̈_max/q⃛_max to turn its
    acceleration around, and its measured velocity overshoots the bound by up to 2·q̈_max²/q⃛_max
    (0.08 rad/s on joint 7 in the simulator). With ``lag_compensation`` the bound is Eq. (5) at
    t'_stop − 2·t_slope (per joint), i.e. the bound as it will be once the joint can follow it, so
    the *measured* velocity stays inside Eq. (6). It costs nothing while the bound is saturated at
    q̇_max and 2·q̈_max·t_slope of bound once it binds. ``False`` is the paper's constraint.
    """

    model: BrakingModel = field(default_factory=ConstantBrakingModel)
    lag_compensation: bool = True
    name: str = "braking_qp"

    def velocity_bound(self, inp: PolicyInput) -> np.ndarray:
        t = inp.safety.t_stop_available_s
        if self.lag_compensation:
            lim = self.model.limits
            return self.model.brake_velocity(np.maximum(t - 2.0 * lim.t_slope_s, 0.0))
        return self.model.brake_velocity(t)
