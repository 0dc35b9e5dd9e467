"""Safety policies: from what the sensor says to a joint-velocity bound |q̇_bound| (shape (7,)).

``braking_qp`` is the paper's (Eqs. 4-6); ``none``, ``zones`` and ``iso_ssm`` are the baselines
it is compared with. Each registers in :data:`safety_sim.plugins.POLICIES` with its parameter
dataclass; all of them feed the same QP controller (see :mod:`safety_sim.policies.base`).
"""

from safety_sim.policies import braking_qp, iso_ssm, none, zones
from safety_sim.policies.base import Policy
from safety_sim.policies.braking_qp import BrakingQpParams
from safety_sim.policies.iso_ssm import IsoSsmParams
from safety_sim.policies.none import NoSafetyParams
from safety_sim.policies.zones import ZonesParams

__all__ = [
    "BrakingQpParams",
    "IsoSsmParams",
    "NoSafetyParams",
    "Policy",
    "ZonesParams",
    "braking_qp",
    "iso_ssm",
    "none",
    "zones",
]
