"""A robot interface that behaves like the Franka joint-velocity interface.

Every 1 ms it takes a commanded joint velocity q̇_cmd, rate-limits it to Table I's acceleration
and jerk limits (counting the commands it had to change, as libfranka's rate limiter would), and
tracks the result with joint torques that compensate gravity and Coriolis terms, clipped to the
joint torque limits.

Measured joint velocities come from the simulator state (``MjData.qvel``); safety checks read
those, never the command.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numba import njit
from numpy.typing import NDArray

from safety_sim.braking import JointLimits

FloatArray = NDArray[np.float64]


@dataclass
class RateLimiter:
    """Jerk, acceleration and velocity limiting of a velocity command stream (the state of
    :func:`rate_limit_kernel`: the last velocity [rad/s] and acceleration [rad/s²], (n,) each).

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
        lim = self.limits  # (q⃛_max, q̈_max, q̇_max) rows (3, n) for the kernel
        self.lim3 = np.stack([lim.qddd_max_rad_s3, lim.qdd_max_rad_s2, lim.qd_max_rad_s])

    def reset(self) -> None:
        self.qd_rad_s[:] = 0.0
        self.qdd_rad_s2[:] = 0.0


@njit(cache=True)
def rate_limit_kernel(
    cmd: FloatArray,
    qd: FloatArray,
    qdd: FloatArray,
    lim3: FloatArray,
    dt: float,
    h2: float,
    kv: float,
    qvel: FloatArray,
    dof: NDArray[np.int64],
    qdd_nv: FloatArray,
) -> tuple[FloatArray, FloatArray, bool]:
    """One step of the rate limiter: (v [rad/s], a [rad/s²], limited) from the command ``cmd``,
    the state (``qd``, ``qdd``), the limits ``lim3`` (q⃛_max, q̈_max, q̇_max) (3, n), the period
    ``dt`` [s] and h2 = (1.5·dt)² [s²]:

    a_nov = q⃛ (sqrt(h2 + 2|Δv|/q⃛) − 1.5 dt), a = clip(Δv/dt, ±a_nov), then within q̈ ± q⃛·dt
    and ±q̈_max; v = clip(q̇ + a·dt, ±q̇_max), a = (v − q̇)/dt; limited when |v − cmd| > 1e-9.

    With ``dof`` (n,) it also writes the torque loop's joint acceleration a + kv·(v − qvel[dof])
    into ``qdd_nv`` (nv,) at ``dof`` (zero elsewhere); with empty ``dof`` it does not.
    """
    n = len(cmd)
    v = np.empty(n)
    a = np.empty(n)
    h = 1.5 * dt
    err = 0.0
    for i in range(n):
        j, a_max, v_max = lim3[0, i], lim3[1, i], lim3[2, i]
        dv = cmd[i] - qd[i]
        a_nov = j * (np.sqrt(h2 + 2.0 * abs(dv) / j) - h)
        x = dv / dt
        x = x if (x >= -a_nov or x != x) else -a_nov
        x = x if (x <= a_nov or x != x) else a_nov
        j_step = j * dt
        lo, hi = qdd[i] - j_step, qdd[i] + j_step
        x = x if (x >= lo or x != x) else lo
        x = x if (x <= hi or x != x) else hi
        x = x if (x >= -a_max or x != x) else -a_max
        x = x if (x <= a_max or x != x) else a_max
        y = qd[i] + x * dt
        y = y if (y >= -v_max or y != y) else -v_max
        y = y if (y <= v_max or y != y) else v_max
        v[i] = y
        a[i] = (y - qd[i]) / dt
        e = abs(y - cmd[i])
        if e > err or e != e:  # np.max keeps NaN
            err = e
    if len(dof):
        qdd_nv[:] = 0.0
        for i in range(n):
            qdd_nv[dof[i]] = a[i] + kv * (v[i] - qvel[dof[i]])
    return v, a, err > 1e-9


@njit(cache=True)
def torque_kernel(
    m_qdd: FloatArray,
    bias: FloatArray,
    dof: NDArray[np.int64],
    tau_max: FloatArray,
    actuators: NDArray[np.int64],
    ctrl: FloatArray,
) -> tuple[FloatArray, bool]:
    """τ = (M·q̈)[dof] + bias[dof] clipped to ±tau_max [N·m] (n,), written to ``ctrl`` at
    ``actuators``; returns (clipped τ, whether any was clipped), numpy's arithmetic."""
    n = len(dof)
    out = np.empty(n)
    saturated = False
    for i in range(n):
        tau = m_qdd[dof[i]] + bias[dof[i]]
        c = tau if (tau >= -tau_max[i] or tau != tau) else -tau_max[i]
        c = c if (c <= tau_max[i] or c != c) else tau_max[i]
        if c != tau:  # NaN != NaN: counted, like (clipped != tau).any()
            saturated = True
        out[i] = c
        ctrl[actuators[i]] = c
    return out, saturated


class FrankaVelocityInterface:
    """Joint-velocity interface of the simulated Panda (torque mode): the rate limiter, then a
    velocity-tracking torque loop τ = M(q)·(a + kv·(v − q̇)) + bias, clipped to the torque
    limits, written to ``MjData.ctrl`` of the robot's actuators (:data:`arrays` for the step).

    Args:
        model, data: the simulator (read here, stepped by the step).
        qpos_adr, dof_adr, actuators: the robot's addresses, shape (7,) each.
        limits: Table I limits used by the rate limiter.
        tau_max_nm: torque limits [N·m], shape (7,).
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
        kv_per_s: float = 300.0,
    ) -> None:
        self.model, self.data = model, data
        self.qpos_adr, self.dof_adr, self.actuators = qpos_adr, dof_adr, actuators
        self.limits, self.kv_per_s = limits, kv_per_s
        self.tau_max_nm = np.ascontiguousarray(tau_max_nm, dtype=float)
        self.dt_s = float(model.opt.timestep)
        self.rate_limiter = RateLimiter(limits, self.dt_s)
        self._nv_vec = np.zeros(model.nv)
        self._nv_res = np.zeros(model.nv)
        self.dof = np.ascontiguousarray(dof_adr, dtype=np.int64)
        self._act = np.ascontiguousarray(actuators, dtype=np.int64)

    @property
    def q_rad(self) -> FloatArray:
        """Measured joint positions [rad], shape (7,), a new array (never a view of MjData)."""
        return self.data.qpos[self.qpos_adr]

    @property
    def qd_rad_s(self) -> FloatArray:
        """Measured joint velocities [rad/s], shape (7,) (the simulator's state), a new array."""
        return self.data.qvel[self.dof_adr]

    def reset(self, q_rad: FloatArray) -> None:
        self.data.qpos[self.qpos_adr] = q_rad
        self.data.qvel[self.dof_adr] = 0.0
        self.rate_limiter.reset()

    def arrays(self, data: mujoco.MjData) -> tuple:
        """What the step's robot interface takes: (lim3, (1.5·dt)², kv, nv work arrays (2),
        bias, τ_max, actuators, ctrl, the rate limiter's q̇ and q̈)."""
        rl = self.rate_limiter
        return (rl.lim3, (1.5 * self.dt_s) ** 2, float(self.kv_per_s), self._nv_vec,
                self._nv_res, data.qfrc_bias, self.tau_max_nm, self._act, data.ctrl,
                rl.qd_rad_s, rl.qdd_rad_s2)  # fmt: skip
