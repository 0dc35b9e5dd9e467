"""The robot interface of the step: a commanded joint velocity q̇_cmd every 1 ms, tracked with
joint torques. Two plants (``[robot] plant``):

``franka`` (libfranka's joint-velocity interface): q̇_cmd is rate-limited to Table I's
acceleration and jerk limits (the commands it had to change are counted), then tracked by
τ = M(q)·(a + kv·(v − q̇)) + bias, each τ_i clipped to ±τ_max,i. Table I is true by construction.

``torque_limited``: no Table I clamp; v = clip(q̇_cmd, ±q̇_max) is tracked as well as the joint
torques allow, |τ_i| ≤ τ_max,i and |τ̇_i| ≤ τ̇_max,i. The velocity error e = v − q̇ is driven
to zero along its own direction ê = e/‖e‖∞: q̈ = α·ê, τ = bias + α·M(q)·ê, where the scalar α
[rad/s²] is a 1-D rate limiter with state-dependent limits (the largest α with every |τ_i| ≤
τ_max,i; α's rate such that every |τ̇_i| ≤ τ̇_max,i; the no-overshoot rule of
:class:`RateLimiter` with that rate as the jerk; α ≤ ‖e‖∞/Δt). Each τ_i is finally kept within
τ_max,i and within τ̇_max,i·Δt of the last torque (the actuator's limits, always). **The plant's
stop** is q̇_cmd = 0: e = −q̇, so q̈ = −α·q̇/‖q̇‖∞ — every joint brakes along the velocity's own
direction, as hard as the torques and torque rates allow, gravity and Coriolis compensated,
with the no-overshoot ramp at the end (the stop :mod:`safety_sim.braking_dynamic` bounds).

Measured joint velocities come from the simulator state (``MjData.qvel``); safety checks read
those, never the command.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numba import njit
from numpy.typing import NDArray

from safety_sim.braking import PANDA_TAU_RATE_MAX_NM_S, JointLimits

FloatArray = NDArray[np.float64]
PLANTS = ("franka", "torque_limited")
# Rows of the plant array (shape (6, n)): Table I's q⃛_max, q̈_max, q̇_max (the rate limiter's),
# τ_max [N·m], τ̇_max·Δt [N·m per step], and the state row [torque_limited?, ‖e‖∞, α, Δt, ...].
P_TAU, P_DTAU, P_STATE = 3, 4, 5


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
    if lim3.shape[0] > P_STATE and lim3[P_STATE, 0] == 1.0:
        return _error_direction(cmd, lim3, qvel, dof, qdd_nv)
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
def _error_direction(cmd, P, qvel, dof, e_nv):  # type: ignore[no-untyped-def]
    """torque_limited: v = clip(cmd, ±q̇_max); writes ê = (v − q̇)/‖v − q̇‖∞ to ``e_nv`` at
    ``dof`` and ‖v − q̇‖∞ to P[P_STATE, 1]; returns (v, zeros, limited)."""
    n = len(cmd)
    v, e = np.empty(n), np.empty(n)
    s, err = 0.0, 0.0
    for i in range(n):
        v[i] = min(max(cmd[i], -P[2, i]), P[2, i])
        e[i] = v[i] - qvel[dof[i]]
        s = max(s, abs(e[i]))
        err = max(err, abs(v[i] - cmd[i]))
    e_nv[:] = 0.0
    for i in range(n):
        e_nv[dof[i]] = e[i] / s if s > 0.0 else 0.0
    P[P_STATE, 1] = s
    return v, np.zeros(n), err > 1e-9


@njit(cache=True)
def _torque_limited(m_e, bias, dof, P, act, ctrl, dt):  # type: ignore[no-untyped-def]
    """torque_limited: τ = bias + α·(M·ê) with α the module's 1-D rate limiter (state α in
    P[P_STATE, 2]), then each τ_i within ±τ_max,i and τ̇_max,i·Δt of the last τ_i."""
    n = len(dof)
    s, alpha0 = P[P_STATE, 1], P[P_STATE, 2]
    amp, rate = np.inf, np.inf
    for i in range(n):
        u, b, t_max = m_e[dof[i]], bias[dof[i]], P[P_TAU, i]
        if u > 0.0:
            amp = min(amp, (t_max - b) / u)
        elif u < 0.0:
            amp = min(amp, (t_max + b) / -u)
        if u != 0.0:
            rate = min(rate, P[P_DTAU, i] / abs(u))  # α's change per step
    h = 1.5 * dt
    jerk = rate / dt
    a_nov = jerk * (np.sqrt(h * h + 2.0 * s / jerk) - h) if jerk < np.inf else s / dt
    alpha = max(0.0, min(amp, alpha0 + rate, a_nov, s / dt))
    P[P_STATE, 2] = alpha
    out = np.empty(n)
    saturated = alpha < min(alpha0 + rate, a_nov, s / dt)
    for i in range(n):
        tau = bias[dof[i]] + alpha * m_e[dof[i]]
        prev, t_max, dtau = ctrl[act[i]], P[P_TAU, i], P[P_DTAU, i]
        c = min(max(tau, prev - dtau, -t_max), prev + dtau, t_max)
        saturated = saturated or c != tau
        out[i] = c
        ctrl[act[i]] = c
    return out, saturated


@njit(cache=True)
def torque_kernel(
    m_qdd: FloatArray,
    bias: FloatArray,
    dof: NDArray[np.int64],
    plant: FloatArray,
    actuators: NDArray[np.int64],
    ctrl: FloatArray,
) -> tuple[FloatArray, bool]:
    """``franka``: τ = (M·q̈)[dof] + bias[dof] clipped to ±τ_max [N·m] (n,), written to ``ctrl``
    at ``actuators``; returns (clipped τ, whether any was clipped), numpy's arithmetic.
    ``torque_limited`` (``m_qdd`` is then M·ê): the law of the module's docstring. ``plant`` is
    the interface's :attr:`~FrankaVelocityInterface.plant_array`."""
    if plant[P_STATE, 0] == 1.0:
        return _torque_limited(m_qdd, bias, dof, plant, actuators, ctrl, plant[P_STATE, 3])
    n = len(dof)
    out = np.empty(n)
    saturated = False
    for i in range(n):
        tau = m_qdd[dof[i]] + bias[dof[i]]
        t_max = plant[P_TAU, i]
        c = tau if (tau >= -t_max or tau != tau) else -t_max
        c = c if (c <= t_max or c != c) else t_max
        if c != tau:  # NaN != NaN: counted, like (clipped != tau).any()
            saturated = True
        out[i] = c
        ctrl[actuators[i]] = c
    return out, saturated


class FrankaVelocityInterface:
    """Joint-velocity interface of the simulated Panda (torque mode): one of the module's two
    plants, writing ``MjData.ctrl`` of the robot's actuators (:meth:`arrays` for the step).

    Args:
        model, data: the simulator (read here, stepped by the step).
        qpos_adr, dof_adr, actuators: the robot's addresses, shape (7,) each.
        limits: Table I limits used by the rate limiter.
        tau_max_nm: torque limits [N·m], shape (7,).
        kv_per_s: velocity-tracking gain of the internal loop [1/s] (``franka``).
        plant: ``franka`` or ``torque_limited`` (:data:`PLANTS`).
        tau_rate_max_nm_s: torque-rate limits [N·m/s], shape (7,) (``torque_limited``).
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
        plant: str = "franka",
        tau_rate_max_nm_s: FloatArray = PANDA_TAU_RATE_MAX_NM_S,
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
        self.plant = plant
        n = limits.n
        self.plant_array = np.zeros((P_STATE + 1, n))
        self.plant_array[:3] = self.rate_limiter.lim3
        self.plant_array[P_TAU] = self.tau_max_nm
        self.plant_array[P_DTAU] = np.asarray(tau_rate_max_nm_s, dtype=float) * self.dt_s
        self.plant_array[P_STATE, 0] = float(plant == "torque_limited")
        self.plant_array[P_STATE, 3] = self.dt_s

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
        self.plant_array[P_STATE, 1:3] = 0.0

    def hold(self) -> None:
        """The actuators' last torque set to the bias forces (after ``mj_forward``): a plant
        limited in torque rate starts from holding still, not from zero torque."""
        bias = self.data.qfrc_bias[self.dof_adr]
        self.data.ctrl[self.actuators] = np.clip(bias, -self.tau_max_nm, self.tau_max_nm)

    def apply(self, cmd_rad_s: FloatArray) -> bool:
        """One period of this interface from Python, between ``mj_step1`` and ``mj_step2``, as
        the step's kernel runs it (rate limiter or error direction, M·q̈, torques, the limiter's
        state kept); for drivers outside the step such as ``brake-test``. Returns whether a
        torque was limited."""
        rl = self.rate_limiter
        pa, h2, kv, vec, res, bias, _, act, ctrl, rq, rqq = self.arrays(self.data)
        cmd = np.asarray(cmd_rad_s, dtype=float)
        rq[:], rqq[:], _ = rate_limit_kernel(cmd, rq, rqq, pa, rl.dt_s, h2, kv, self.data.qvel,
                                             self.dof, vec)  # fmt: skip
        mujoco.mj_mulM(self.model, self.data, res, vec)
        return bool(torque_kernel(res, bias, self.dof, pa, act, ctrl)[1])

    def arrays(self, data: mujoco.MjData) -> tuple:
        """What the step's robot interface takes: (the plant array as the rate limiter's limits,
        (1.5·dt)², kv, nv work arrays (2), bias, the plant array, actuators, ctrl, the rate
        limiter's q̇ and q̈)."""
        rl, pa = self.rate_limiter, self.plant_array
        return (pa, (1.5 * self.dt_s) ** 2, float(self.kv_per_s), self._nv_vec,
                self._nv_res, data.qfrc_bias, pa, self._act, data.ctrl,
                rl.qd_rad_s, rl.qdd_rad_s2)  # fmt: skip
