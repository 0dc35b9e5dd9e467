from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from safety_sim.separation import SafetyState

FloatArray = NDArray[np.float64]


class PolicyInput(NamedTuple):
    """What a policy sees each control step (a NamedTuple: built at 1 kHz)."""

    safety: SafetyState
    qd_meas_rad_s: FloatArray  # (7,)
    ee_speed_m_s: float  # measured end-effector speed [m/s]


class SafetyPolicy(Protocol):
    @property
    def name(self) -> str: ...

    def velocity_bound(self, inp: PolicyInput) -> FloatArray:
        """|q̇_bound| [rad/s], shape (7,)."""
        ...
