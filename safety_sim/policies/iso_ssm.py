"""``iso_ssm``: ISO/TS 15066 speed and separation monitoring with a protective stop.

Protective separation distance (ISO/TS 15066:2016, Eq. 1, constant speeds):

    S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r

v_h the human speed (1.6 m/s), T_r the reaction time (sensor + controller), T_s the robot's
stopping time (Eq. (3) of the paper at the measured joint velocity, the same worst-case braking
model), v_r the robot's measured end-effector speed, S_s = v_r T_s / 2 its stopping distance
under constant deceleration, C the intrusion distance, Z_d + Z_r the sensor's and the robot's
position uncertainty (``sensor_uncertainty_m``). When the separation, aged by v_h over the frame's
age, falls below S_p the policy commands a protective stop (bound 0); it restarts automatically
once the separation exceeds S_p of the stopped robot by ``restart_margin_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from safety_sim.braking import PANDA_LIMITS, JointLimits, stopping_time
from safety_sim.policies.base import PolicyInput


@dataclass
class IsoSsmPolicy:
    reaction_time_s: float = 0.1
    sensor_uncertainty_m: float = 0.05
    intrusion_distance_m: float = 0.0
    restart_margin_m: float = 0.1
    v_h_m_s: float = 1.6
    limits: JointLimits = field(default_factory=lambda: PANDA_LIMITS)
    name: str = "iso_ssm"
    stopped: bool = False

    def protective_distance_m(self, t_stop_s: float, v_r_m_s: float) -> float:
        """S_p [m] for stopping time T_s [s] and robot speed v_r [m/s]."""
        t_r = self.reaction_time_s
        return (
            self.v_h_m_s * (t_r + t_stop_s)
            + v_r_m_s * t_r
            + 0.5 * v_r_m_s * t_stop_s
            + self.intrusion_distance_m
            + self.sensor_uncertainty_m
        )

    def velocity_bound(self, inp: PolicyInput) -> np.ndarray:
        s = inp.safety
        d_now = s.distance_m - self.v_h_m_s * max(0.0, s.frame_age_s)
        s_p = self.protective_distance_m(
            stopping_time(inp.qd_meas_rad_s, self.limits), inp.ee_speed_m_s
        )
        if self.stopped:
            s_p_rest = self.protective_distance_m(
                stopping_time(np.zeros(self.limits.n), self.limits), 0.0
            )
            self.stopped = d_now < s_p_rest + self.restart_margin_m
        else:
            self.stopped = d_now < s_p
        return np.zeros(self.limits.n) if self.stopped else self.limits.qd_max_rad_s
