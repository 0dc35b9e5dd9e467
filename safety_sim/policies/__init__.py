"""Safety policies: from what the sensor says to a joint-velocity bound |q̇_bound| (shape (7,)).

``braking_qp`` is the paper's (Eqs. 4-6); ``none``, ``zones`` and ``iso_ssm`` are the baselines
it is compared with. All of them feed the same QP controller through ``BrakingVelocityLimit``.
"""

from safety_sim.policies.base import PolicyInput, SafetyPolicy
from safety_sim.policies.braking_qp import BrakingQpPolicy
from safety_sim.policies.iso_ssm import IsoSsmPolicy
from safety_sim.policies.none import NoSafetyPolicy
from safety_sim.policies.zones import ZonesPolicy

__all__ = [
    "BrakingQpPolicy",
    "IsoSsmPolicy",
    "NoSafetyPolicy",
    "PolicyInput",
    "SafetyPolicy",
    "ZonesPolicy",
]
