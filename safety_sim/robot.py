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
from numba import njit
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
        lim = self.limits  # (q⃛_max, q̈_max, q̇_max) rows (3, n) for the kernel
        self._lim3 = np.stack([lim.qddd_max_rad_s3, lim.qdd_max_rad_s2, lim.qd_max_rad_s])

    def reset(self, qd_rad_s: FloatArray) -> None:
        self.qd_rad_s = np.array(qd_rad_s, dtype=float)
        self.qdd_rad_s2 = np.zeros_like(self.qd_rad_s)

    def __call__(self, qd_cmd_rad_s: FloatArray) -> FloatArray:
        """The next velocity [rad/s] (n,) toward ``qd_cmd_rad_s``; equals :meth:`reference_call`
        (one kernel instead of ~20 numpy calls)."""
        return self.step(qd_cmd_rad_s, 0.0, _NO_F, _NO_I, _NO_F)

    def step(
        self,
        qd_cmd_rad_s: FloatArray,
        kv_per_s: float,
        qvel_rad_s: FloatArray,
        dof_adr: NDArray[np.int64],
        qdd_nv_rad_s2: FloatArray,
    ) -> FloatArray:
        """``__call__`` that also writes the torque loop's acceleration a + kv·(v − qvel[dof])
        [rad/s²] into ``qdd_nv_rad_s2`` (nv,) at ``dof_adr`` (n,), zero elsewhere (empty
        ``dof_adr``: nothing written)."""
        dt = self.dt_s
        v, a, limited = _rate_limit_kernel(
            np.asarray(qd_cmd_rad_s, dtype=float),
            self.qd_rad_s,
            self.qdd_rad_s2,
            self._lim3,
            dt,
            (1.5 * dt) ** 2,  # Python's pow, as in the reference
            kv_per_s,
            qvel_rad_s,
            dof_adr,
            qdd_nv_rad_s2,
        )
        if limited:
            self.limited_count += 1
        self.qd_rad_s, self.qdd_rad_s2 = v, a
        return v

    def reference_call(self, qd_cmd_rad_s: FloatArray) -> FloatArray:
        """The straightforward formulation of :meth:`__call__` (the tests compare them)."""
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


_NO_F = np.zeros(0)  # "no torque loop" arguments of _rate_limit_kernel
_NO_I = np.zeros(0, dtype=np.int64)


@njit(cache=True)
def _rate_limit_kernel(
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
    """RateLimiter's step: (v [rad/s], a [rad/s²], limited) from the command ``cmd``, the state
    (``qd``, ``qdd``), the limits ``lim3`` (q⃛_max, q̈_max, q̇_max) (3, n), the period ``dt`` [s]
    and h2 = (1.5·dt)² [s²]: numpy's operations of ``RateLimiter.reference_call`` in the same
    order (np.maximum/np.minimum keep NaN).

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
def _torque_kernel(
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
        self.limits, self.kv_per_s = limits, kv_per_s
        self.tau_max_nm = np.ascontiguousarray(tau_max_nm, dtype=float)
        self.dt_s = float(model.opt.timestep)
        self.rate_limiter = RateLimiter(limits, self.dt_s)
        self.qd_cmd_rad_s = np.zeros(limits.n)  # last command received
        self.qd_ref_rad_s = np.zeros(limits.n)  # last command after rate limiting
        self.tau_nm = np.zeros(limits.n)
        self.torque_saturated_count = 0
        self._nv_vec = np.zeros(model.nv)
        self._nv_res = np.zeros(model.nv)
        # the kernels' typed copies of the addresses and limits
        self._dof = np.ascontiguousarray(dof_adr, dtype=np.int64)
        self._act = np.ascontiguousarray(actuators, dtype=np.int64)
        self._views: tuple = (None,)  # (data, data.qvel, data.qfrc_bias, data.ctrl)

    @property
    def q_rad(self) -> FloatArray:
        """Measured joint positions [rad], shape (7,), a new array (never a view of MjData)."""
        return self.data.qpos[self.qpos_adr]

    @property
    def qd_rad_s(self) -> FloatArray:
        """Measured joint velocities [rad/s], shape (7,) (the simulator's state), a new array."""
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
        # Two kernels around mj_mulM instead of ~30 numpy calls; apply_reference is the
        # straightforward formulation (the tests compare them).
        views = self._views
        if views[0] is not self.data:  # MjData's arrays cost ~0.2 µs per attribute access
            d = self.data
            views = self._views = (d, d.qvel, d.qfrc_bias, d.ctrl)
        data, qvel, bias, ctrl = views
        self.qd_ref_rad_s = self.rate_limiter.step(
            self.qd_cmd_rad_s, self.kv_per_s, qvel, self._dof, self._nv_vec
        )
        mujoco.mj_mulM(self.model, data, self._nv_res, self._nv_vec)
        clipped, saturated = _torque_kernel(
            self._nv_res, bias, self._dof, self.tau_max_nm, self._act, ctrl
        )
        if saturated:
            self.torque_saturated_count += 1
        self.tau_nm = clipped

    def apply_reference(self, qd_cmd_rad_s: FloatArray) -> None:
        """The straightforward formulation of :meth:`apply`."""
        self.qd_cmd_rad_s = np.array(qd_cmd_rad_s, dtype=float)
        if self.mode == "ideal":
            self.qd_ref_rad_s = self.qd_cmd_rad_s
            return
        self.qd_ref_rad_s = self.rate_limiter.reference_call(self.qd_cmd_rad_s)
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
