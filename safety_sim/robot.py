"""A robot interface that behaves like the Franka joint-velocity interface.

Every 1 ms it takes a commanded joint velocity q̇_cmd, rate-limits it to Table I's acceleration
and jerk limits (counting the commands it had to change, as libfranka's rate limiter would), and
tracks the result with joint torques that compensate gravity and Coriolis terms, clipped to the
joint torque limits. ``ideal`` mode integrates the command exactly (for unit tests).

Measured joint velocities come from the simulator state (``MjData.qvel``); safety checks read
those, never the command.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.braking import JointLimits

FloatArray = NDArray[np.float64]
ROBOT_MODES = ("torque", "ideal")


@dataclass
class RateLimiter:
    """Jerk, acceleration and velocity limiting of a velocity command stream.

    The acceleration toward the command is also kept to the largest x for which, after this
    step, the acceleration can still be ramped to zero at q⃛_max before the command is reached:
    x²/(2 q⃛) + 1.5·x·Δt ≤ |Δv| (the 1.5·x·Δt term accounts for the discrete step), so a fixed
    command is approached without overshoot.
    """

    limits: JointLimits
    dt_s: float

    def __post_init__(self) -> None:
        n = self.limits.n
        self.qd_rad_s = np.zeros(n)
        self.qdd_rad_s2 = np.zeros(n)
        self.limited_count = 0

    def reset(self, qd_rad_s: FloatArray) -> None:
        self.qd_rad_s = np.array(qd_rad_s, dtype=float)
        self.qdd_rad_s2 = np.zeros_like(self.qd_rad_s)

    def __call__(self, qd_cmd_rad_s: FloatArray) -> FloatArray:
        # np.minimum/np.maximum pairs instead of np.clip: the same result, a third of the cost.
        lim, dt = self.limits, self.dt_s
        dv = qd_cmd_rad_s - self.qd_rad_s
        j = lim.qddd_max_rad_s3
        a_nov = j * (np.sqrt((1.5 * dt) ** 2 + 2.0 * np.abs(dv) / j) - 1.5 * dt)
        a = np.minimum(np.maximum(dv / dt, -a_nov), a_nov)
        j_step = j * dt
        a = np.minimum(np.maximum(a, self.qdd_rad_s2 - j_step), self.qdd_rad_s2 + j_step)
        a_max = lim.qdd_max_rad_s2
        a = np.minimum(np.maximum(a, -a_max), a_max)
        v_max = lim.qd_max_rad_s
        v = np.minimum(np.maximum(self.qd_rad_s + a * dt, -v_max), v_max)
        a = (v - self.qd_rad_s) / dt
        if float(np.abs(v - qd_cmd_rad_s).max()) > 1e-9:
            self.limited_count += 1
        self.qd_rad_s, self.qdd_rad_s2 = v, a
        return v


class FrankaVelocityInterface:
    """Joint-velocity interface of the simulated Panda.

    It writes ``MjData.ctrl`` (torque mode) or ``qpos``/``qvel`` (ideal mode) of the robot's
    joints only; the :class:`~safety_sim.sim.Simulation` owns the stepping.

    Args:
        model, data: the simulator (read here, stepped by the Simulation).
        qpos_adr, dof_adr, actuators: the robot's addresses, shape (7,) each.
        limits: Table I limits used by the rate limiter.
        tau_max_nm: torque limits [N·m], shape (7,).
        mode: ``torque`` (dynamics, the default) or ``ideal`` (exact integration).
        kv_per_s: velocity-tracking gain of the internal loop [1/s].
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        qpos_adr: NDArray[np.int_],
        dof_adr: NDArray[np.int_],
        actuators: NDArray[np.int_],
        limits: JointLimits,
        tau_max_nm: FloatArray,
        mode: str = "torque",
        kv_per_s: float = 300.0,
    ) -> None:
        if mode not in ROBOT_MODES:
            raise ValueError(f"robot mode {mode!r}: allowed {', '.join(ROBOT_MODES)}")
        self.model, self.data, self.mode = model, data, mode
        self.qpos_adr, self.dof_adr, self.actuators = qpos_adr, dof_adr, actuators
        self.limits, self.tau_max_nm, self.kv_per_s = limits, tau_max_nm, kv_per_s
        self.dt_s = float(model.opt.timestep)
        self.rate_limiter = RateLimiter(limits, self.dt_s)
        self.qd_cmd_rad_s = np.zeros(limits.n)  # last command received
        self.qd_ref_rad_s = np.zeros(limits.n)  # last command after rate limiting
        self.tau_nm = np.zeros(limits.n)
        self.torque_saturated_count = 0
        self._nv_vec = np.zeros(model.nv)
        self._nv_res = np.zeros(model.nv)

    @property
    def q_rad(self) -> FloatArray:
        """Measured joint positions [rad], shape (7,)."""
        return self.data.qpos[self.qpos_adr]

    @property
    def qd_rad_s(self) -> FloatArray:
        """Measured joint velocities [rad/s], shape (7,) (the simulator's state)."""
        return self.data.qvel[self.dof_adr]

    @property
    def rate_limited_commands(self) -> int:
        return self.rate_limiter.limited_count

    def reset(self, q_rad: FloatArray) -> None:
        self.data.qpos[self.qpos_adr] = q_rad
        self.data.qvel[self.dof_adr] = 0.0
        self.rate_limiter.reset(np.zeros(self.limits.n))
        self.qd_cmd_rad_s[:] = 0.0
        self.qd_ref_rad_s[:] = 0.0

    def apply(self, qd_cmd_rad_s: FloatArray) -> None:
        """Take one command. Needs M(q) and the bias forces of the current state (mj_step1)."""
        self.qd_cmd_rad_s = np.array(qd_cmd_rad_s, dtype=float)
        if self.mode == "ideal":
            self.qd_ref_rad_s = self.qd_cmd_rad_s
            return
        self.qd_ref_rad_s = self.rate_limiter(self.qd_cmd_rad_s)
        qdd = self.rate_limiter.qdd_rad_s2 + self.kv_per_s * (self.qd_ref_rad_s - self.qd_rad_s)
        self._nv_vec[:] = 0.0
        self._nv_vec[self.dof_adr] = qdd
        mujoco.mj_mulM(self.model, self.data, self._nv_res, self._nv_vec)
        tau = self._nv_res[self.dof_adr] + self.data.qfrc_bias[self.dof_adr]
        clipped = np.minimum(np.maximum(tau, -self.tau_max_nm), self.tau_max_nm)
        if (clipped != tau).any():
            self.torque_saturated_count += 1
        self.tau_nm = clipped
        self.data.ctrl[self.actuators] = clipped

    def integrate_ideal(self) -> None:
        """Ideal mode: exact kinematic integration of the command over one step."""
        self.data.qpos[self.qpos_adr] += self.qd_ref_rad_s * self.dt_s
        self.data.qvel[self.dof_adr] = self.qd_ref_rad_s
