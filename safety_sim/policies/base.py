from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from safety_sim.separation import SafetyState

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, init=False)
class PolicyInput:
    safety: SafetyState
    qd_meas_rad_s: FloatArray  # (7,)
    ee_speed_m_s: float  # measured end-effector speed [m/s]

    def __init__(self, safety: SafetyState, qd_meas_rad_s: FloatArray, ee_speed_m_s: float) -> None:
        # The generated frozen __init__ pays an object.__setattr__ per field; one per step
        # (1 kHz) is worth filling the instance dict directly.
        d = self.__dict__
        d["safety"] = safety
        d["qd_meas_rad_s"] = qd_meas_rad_s
        d["ee_speed_m_s"] = ee_speed_m_s


class SafetyPolicy(Protocol):
    @property
    def name(self) -> str: ...

    def velocity_bound(self, inp: PolicyInput) -> FloatArray:
        """|q̇_bound| [rad/s], shape (7,)."""
        ...
