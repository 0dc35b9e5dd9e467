"""``braking_qp``: the paper's braking bound |q̇_brake| = Eq. (5) at t'_stop (Eq. 4)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from safety_sim.braking import BrakingModel, ConstantBrakingModel
from safety_sim.policies.base import PolicyInput


@dataclass(frozen=True)
class BrakingQpPolicy:
    model: BrakingModel = field(default_factory=ConstantBrakingModel)
    name: str = "braking_qp"

    def velocity_bound(self, inp: PolicyInput) -> np.ndarray:
        return self.model.brake_velocity(inp.safety.t_stop_available_s)
