"""``none``: no safety bound at all (the negative twin of every safety test)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import carray, cfunc

from safety_sim.braking import JointLimits
from safety_sim.plugins import C_SIGNATURE, POLICIES, compiled_step_function
from safety_sim.policies.base import Policy, no_lead


@dataclass(frozen=True)
class NoSafetyParams:
    """No parameters: the bound is q̇_max."""


@cfunc(C_SIGNATURE, cache=True)
def _none(params, state, inputs, out):  # type: ignore[no-untyped-def]
    n = int(params[0])
    p = carray(params, 1 + n)
    for i in range(n):
        out[i] = p[1 + i]
    return 0


@POLICIES.register("none", NoSafetyParams)
def no_safety(params: NoSafetyParams, limits: JointLimits, **_: Any) -> Policy:
    p = np.concatenate([[limits.n], limits.qd_max_rad_s])
    return Policy(compiled_step_function(_none, p, name="none"), no_lead(limits.n))
