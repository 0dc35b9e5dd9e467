"""``iso_ssm``: ISO/TS 15066 speed and separation monitoring with a protective stop.

Protective separation distance (ISO/TS 15066:2016, Eq. 1, constant speeds):

    S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r

v_h the human speed (1.6 m/s), T_r the reaction time (sensor + controller), T_s the robot's
stopping time (Eq. (3) of the paper at the measured joint velocity, the same worst-case braking
model), v_r the robot's measured end-effector speed, S_s = v_r T_s / 2 its stopping distance
under constant deceleration, C the intrusion distance, Z_d + Z_r the sensor's and the robot's
position uncertainty (``sensor_uncertainty_m``). When the separation, aged by v_h over the frame's
age, falls below S_p the policy commands a protective stop (bound 0); it restarts automatically
once the separation exceeds S_p of the stopped robot by ``restart_margin_m``. State: stopped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import carray, cfunc

from safety_sim.braking import JointLimits, eq3_joint_stop_time
from safety_sim.plugins import C_SIGNATURE, POLICIES, compiled_step_function
from safety_sim.policies.base import IN_AGE, IN_DS, IN_EE_SPEED, IN_QD, Policy, no_lead


@dataclass(frozen=True)
class IsoSsmParams:
    reaction_time_s: float = 0.1
    sensor_uncertainty_m: float = 0.05
    intrusion_distance_m: float = 0.0
    restart_margin_m: float = 0.1


# params: n, T_r, Z, C, restart margin, v_h, then q̇_max, q̈_max, t_slope (n each)
@cfunc(C_SIGNATURE, cache=True)
def _iso_ssm(params, state, inputs, out):  # type: ignore[no-untyped-def]
    n = int(params[0])
    p = carray(params, 6 + 3 * n)
    t_r, v_h = p[1], p[5]
    const = p[2] + p[3]
    t_s = 0.0  # Eq. (3) at the measured velocity
    t_rest = 0.0  # ... and at rest
    for i in range(n):
        t_s = max(t_s, eq3_joint_stop_time(inputs[IN_QD + i], p[6 + n + i], p[6 + 2 * n + i]))
        t_rest = max(t_rest, eq3_joint_stop_time(0.0, p[6 + n + i], p[6 + 2 * n + i]))
    v_r = inputs[IN_EE_SPEED]
    age = inputs[IN_AGE] if inputs[IN_AGE] > 0.0 else 0.0
    d_now = inputs[IN_DS] - v_h * age
    if state[0] > 0.0:
        s_p_rest = v_h * (t_r + t_rest) + const
        stopped = d_now < s_p_rest + p[4]
    else:
        stopped = d_now < v_h * (t_r + t_s) + v_r * t_r + 0.5 * v_r * t_s + const
    state[0] = 1.0 if stopped else 0.0
    for i in range(n):
        out[i] = 0.0 if stopped else p[6 + i]
    return 0


@POLICIES.register("iso_ssm", IsoSsmParams)
def iso_ssm(params: IsoSsmParams, limits: JointLimits, v_h_m_s: float, **_: Any) -> Policy:
    ps = params
    head = [limits.n, ps.reaction_time_s, ps.sensor_uncertainty_m, ps.intrusion_distance_m,
            ps.restart_margin_m, v_h_m_s]  # fmt: skip
    rows = [limits.qd_max_rad_s, limits.qdd_max_rad_s2, limits.t_slope_s]
    p = np.concatenate([head, *rows])
    return Policy(compiled_step_function(_iso_ssm, p, [0.0], name="iso_ssm"), no_lead(limits.n))
