"""``none``: no safety bound at all (the negative twin of every safety test)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safety_sim.braking import PANDA_LIMITS, JointLimits
from safety_sim.policies.base import PolicyInput


@dataclass(frozen=True)
class NoSafetyPolicy:
    limits: JointLimits = PANDA_LIMITS
    name: str = "none"

    def velocity_bound(self, inp: PolicyInput) -> np.ndarray:
        return self.limits.qd_max_rad_s
