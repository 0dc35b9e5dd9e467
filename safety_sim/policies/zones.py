"""``zones``: discrete industrial practice with a safety laser scanner's two fields.

With d = d_s − v_h·(frame age) (the separation as it may be now):

|q̇_bound| = 0                 if d < r_stop   (protective stop, category 2: the robot brakes at
                                                its limits and stays powered)
          = s_slow · q̇_max     if d < r_slow   (reduced speed)
          = q̇_max              otherwise       (automatic restart once the fields are clear)

Parameters (scenario ``[controller]``): ``stop_radius_m``, ``slow_radius_m``, ``slow_scale``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safety_sim.braking import PANDA_LIMITS, JointLimits
from safety_sim.policies.base import PolicyInput


@dataclass(frozen=True)
class ZonesPolicy:
    stop_radius_m: float = 0.3
    slow_radius_m: float = 1.0
    slow_scale: float = 0.3
    v_h_m_s: float = 1.6
    limits: JointLimits = PANDA_LIMITS
    name: str = "zones"

    def velocity_bound(self, inp: PolicyInput) -> np.ndarray:
        s = inp.safety
        d_now = s.distance_m - self.v_h_m_s * max(0.0, s.frame_age_s)
        if d_now < self.stop_radius_m:
            return np.zeros(self.limits.n)
        if d_now < self.slow_radius_m:
            return self.slow_scale * self.limits.qd_max_rad_s
        return self.limits.qd_max_rad_s
