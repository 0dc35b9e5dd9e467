"""``zones``: discrete industrial practice with a safety laser scanner's two fields.

With d = d_s − v_h·(frame age) (the separation as it may be now):

|q̇_bound| = 0                 if d < r_stop   (protective stop, category 2: the robot brakes at
                                                its limits and stays powered)
          = s_slow · q̇_max     if d < r_slow   (reduced speed)
          = q̇_max              otherwise       (automatic restart once the fields are clear)

Parameters (scenario ``[controller.zones]``): ``stop_radius_m``, ``slow_radius_m``,
``slow_scale``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import carray, cfunc

from safety_sim.braking import JointLimits
from safety_sim.plugins import C_SIGNATURE, POLICIES, compiled_step_function
from safety_sim.policies.base import IN_AGE, IN_DS, Policy, no_lead


@dataclass(frozen=True)
class ZonesParams:
    stop_radius_m: float = 0.3
    slow_radius_m: float = 1.0
    slow_scale: float = 0.3


@cfunc(C_SIGNATURE, cache=True)
def _zones(params, state, inputs, out):  # type: ignore[no-untyped-def]
    n = int(params[0])
    p = carray(params, 5 + n)
    age = inputs[IN_AGE] if inputs[IN_AGE] > 0.0 else 0.0
    d_now = inputs[IN_DS] - p[4] * age
    scale = 0.0 if d_now < p[1] else (p[3] if d_now < p[2] else 1.0)
    for i in range(n):
        out[i] = scale * p[5 + i]
    return 0


@POLICIES.register("zones", ZonesParams)
def zones(params: ZonesParams, limits: JointLimits, v_h_m_s: float, **_: Any) -> Policy:
    p = [limits.n, params.stop_radius_m, params.slow_radius_m, params.slow_scale, v_h_m_s]
    fn = compiled_step_function(_zones, np.concatenate([p, limits.qd_max_rad_s]), name="zones")
    return Policy(fn, no_lead(limits.n))
