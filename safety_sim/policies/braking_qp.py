"""``braking_qp``: the paper's braking bound |q̇_bound| = Eq. (5) at t'_stop (Eq. 4).

Eq. (6) bounds the *command*, but a jerk-limited robot realises a command late: a joint that
accelerates toward a bound which starts to shrink needs 2·q̈_max/q⃛_max to turn its
acceleration around, and its measured velocity overshoots the bound by up to 2·q̈_max²/q⃛_max
(0.08 rad/s on joint 7 in the simulator). With ``lag_compensation`` the bound is Eq. (5) at
t'_stop − 2·t_slope (per joint), i.e. the bound as it will be once the joint can follow it, so
the *measured* velocity stays inside Eq. (6). It costs nothing while the bound is saturated at
q̇_max and 2·q̈_max·t_slope of bound once it binds. ``False`` is the paper's constraint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from numba import cfunc

from safety_sim.braking import JointLimits
from safety_sim.plugins import C_SIGNATURE, POLICIES, compiled_step_function
from safety_sim.policies.base import IN_BRAKE, Policy, no_lead


@dataclass(frozen=True)
class BrakingQpParams:
    lag_compensation: bool = True  # keep the measured, not only the commanded, q̇ in Eq. (6)


@cfunc(C_SIGNATURE, cache=True)
def _braking_qp(params, state, inputs, out):  # type: ignore[no-untyped-def]
    for i in range(int(params[0])):
        out[i] = inputs[IN_BRAKE + i]
    return 0


@POLICIES.register("braking_qp", BrakingQpParams)
def braking_qp(params: BrakingQpParams, limits: JointLimits, **_: Any) -> Policy:
    lead = 2.0 * limits.t_slope_s if params.lag_compensation else no_lead(limits.n)
    return Policy(compiled_step_function(_braking_qp, [limits.n], name="braking_qp"), lead)
