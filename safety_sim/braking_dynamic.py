"""The state-dependent braking model ``dynamic`` (paper Sec. V, Eqs. 12-13): |q̇_brake| from
M(q), the bias forces, the torque limits τ_max and the torque-rate limits τ̇_max.

**The stop it bounds** is the ``torque_limited`` plant's (:mod:`safety_sim.robot`): the command
q̇ = 0 brakes along the velocity's own direction, q̈ = −α·ê with ê = q̇/‖q̇‖∞, τ = bias + α·M·ê,
α as large as the torques and torque rates allow. With s = ‖q̇‖∞ the stop is one scalar
ṡ = −α, so Eq. 13's polytope is needed only along ê: the reachable α are those with every
τ_i = bias_i + α·(M·ê)_i in [τ_lim] (amplitude) and α̇·|(M·ê)_i| + |ḃias_i| ≤ τ̇_max,i (rate).

**Conservative over the whole stop.** For a box |q̇_i| ≤ B_i = min(q̇_max,i, b) every direction
has |ê_j| ≤ 1, so |(M·ê)_i| ≤ Σ_j |M_ij| (the row's 1-norm). Over a stop that ends within the
horizon t_h = min(t'_stop, ``horizon_s``) the joints move at most b·t_h, and with Lipschitz
constants L_M (of the row sums), L_g (of the gravity torques) and the Coriolis constant C
(|c_i(q, q̇)| ≤ C_i·‖q̇‖∞²), over every configuration and velocity of the stop (the interval):

    m̄_i = Σ_j |M_ij(q)| + L_M,i·b·τ,        b̄_i = |g_i(q)| + L_g,i·b·τ + C_i·b²
    A = min_i (τ_max,i − b̄_i) / m̄_i                         α that every joint's torque allows
    J = min_i (τ̇_max,i − L_g,i·b − 2·C_i·b·A) / m̄_i        α's rate the torque rates allow

with |g_i(q)| ≤ |bias_i(q, q̇)| + C_i·‖q̇‖∞² at the current state. The stop from s ≤ b then has
the profile of Eq. 3 with q̈_max = A and q⃛_max = J (ramp, constant, no-overshoot ramp, with
Eq. 3's worst case for the torque the stop starts from): T(b) = b/A + 2.5·A/J. The model
returns the largest b with T(b) ≤ τ for one of a few τ ≤ t_h (bisection on b) as
B_i = min(q̇_max,i, b),
for the smallest t'_stop of the joints (the stop is collective). A state where A ≤ 0 or J ≤ 0
(the torques cannot even hold the arm) gives B = 0.

L_M, L_g and C are estimated once per model (payload included) by finite differences and
velocity corners on ``n_samples`` configurations spread over the joint range, times
``safety_factor``: an estimate, not a proof. ``safety_sim brake-test`` measures the plant's
stops against the model, and ``tests/test_braking_dynamic.py`` checks it is never optimistic
on sampled states (and that a bound 10 % above it is caught).

**Cost.** The update reads M(q) (seven ``mj_mulM`` on unit vectors) and the bias forces of the
step's ``MjData`` (``mj_step1`` has computed both), then bisects: a few µs (docs/performance.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numba import carray, cfunc, njit
from numpy.typing import NDArray

from safety_sim import mjc
from safety_sim.braking import PANDA_TAU_RATE_MAX_NM_S, JointLimits
from safety_sim.plugins import BRAKING_MODELS, C_SIGNATURE, StepFunction, compiled_step_function

FloatArray = NDArray[np.float64]
BISECTIONS = 30
FRACTIONS = (1.0, 0.8, 0.64, 0.5, 0.4, 0.32, 0.25, 0.2)  # of t_h: the stop durations tried


@dataclass(frozen=True)
class DynamicBrakingParams:
    """``horizon_s``: the longest stop the bound considers [s] (a longer t'_stop is treated as
    this one: the box that stops within it stops within any longer time); ``n_samples``,
    ``safety_factor``, ``seed``: the estimate of the Lipschitz and Coriolis constants."""

    horizon_s: float = 1.0
    n_samples: int = 48
    safety_factor: float = 1.2
    seed: int = 0

    def __post_init__(self) -> None:
        if not (0.0 < self.horizon_s <= 5.0 and self.n_samples >= 4 and self.safety_factor >= 1):
            raise ValueError("need 0 < horizon_s <= 5, n_samples >= 4, safety_factor >= 1")


def eq13_vertices(
    mass: FloatArray,
    bias_nm: FloatArray,
    tau_nm: FloatArray,
    tau_max_nm: FloatArray,
    tau_rate_max_nm_s: FloatArray,
    dt_s: float,
) -> FloatArray:
    """Eq. (13): the vertices M⁻¹·vert([τ_eff]) of the polytope P of joint accelerations
    reachable within Δt = ``dt_s`` from the torque ``tau_nm`` [rad/s²], shape (2ⁿ, n), where
    [τ_eff] = [τ_lim] ∩ (τ + [−τ̇_max, τ̇_max]·Δt) − bias (a box: its vertices are its corners;
    empty intersections raise ValueError). P is their convex hull (Eq. 12: q̈ = M⁻¹(τ − bias))."""
    lo = np.maximum(-tau_max_nm, tau_nm - tau_rate_max_nm_s * dt_s) - bias_nm
    hi = np.minimum(tau_max_nm, tau_nm + tau_rate_max_nm_s * dt_s) - bias_nm
    if np.any(lo > hi):
        raise ValueError("[τ_eff] is empty: the torque limits and rate window do not meet")
    n = len(lo)
    corners = np.array(np.meshgrid(*zip(lo, hi, strict=True), indexing="ij")).reshape(n, -1).T
    return np.linalg.solve(mass, corners.T).T  # type: ignore[no-any-return]


@dataclass(frozen=True)
class DynamicsConstants:
    """Per joint, shape (n,) each: L_M [N·m·s²/rad²] bounds the change of Σ_j |M_ij| per rad of
    ‖Δq‖∞, L_g [N·m/rad] that of g_i, C [N·m·s²/rad²] bounds |c_i(q, q̇)| / ‖q̇‖∞²."""

    l_m: FloatArray
    l_g: FloatArray
    c: FloatArray


def _mass_and_gravity(
    model: mujoco.MjModel, d: mujoco.MjData, q: FloatArray, dof: NDArray[np.int_]
) -> tuple[FloatArray, FloatArray]:
    d.qpos[dof] = q  # the robot's joints are its first dofs and qpos entries (hinges)
    d.qvel[:] = 0.0
    mujoco.mj_forward(model, d)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, full)
    return full[np.ix_(dof, dof)], d.qfrc_bias[dof].copy()


def estimate_constants(
    model: mujoco.MjModel, dof: NDArray[np.int_], limits: JointLimits, p: DynamicBrakingParams
) -> DynamicsConstants:
    """L_M, L_g, C of :class:`DynamicsConstants` on ``p.n_samples`` configurations drawn
    uniformly in the joint range (seeded by ``p.seed``), times ``p.safety_factor``."""
    d = mujoco.MjData(model)
    rng = np.random.default_rng(p.seed)
    n, h = len(dof), 1e-5
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * n)).reshape(n, -1).T  # ‖v‖∞ = 1
    l_m, l_g, c = np.zeros(n), np.zeros(n), np.zeros(n)
    for _ in range(p.n_samples):
        q = rng.uniform(limits.q_min_rad, limits.q_max_rad)
        m0, g0 = _mass_and_gravity(model, d, q, dof)
        dm, dg = np.zeros(n), np.zeros(n)
        for k in range(n):
            step = np.zeros(n)
            step[k] = h
            m1, g1 = _mass_and_gravity(model, d, q + step, dof)
            dm += np.abs(m1 - m0).sum(axis=1) / h
            dg += np.abs(g1 - g0) / h
        l_m, l_g = np.maximum(l_m, dm), np.maximum(l_g, dg)
        _mass_and_gravity(model, d, q, dof)
        for v in corners:
            d.qvel[dof] = v
            mujoco.mj_fwdVelocity(model, d)
            c = np.maximum(c, np.abs(d.qfrc_bias[dof] - g0))
    f = p.safety_factor
    return DynamicsConstants(f * l_m, f * l_g, f * c)


_CONSTANTS: dict[tuple[int, DynamicBrakingParams], DynamicsConstants] = {}


def constants_for(
    model: mujoco.MjModel, dof: NDArray[np.int_], limits: JointLimits, p: DynamicBrakingParams
) -> DynamicsConstants:
    """:func:`estimate_constants`, once per model and parameters in a process."""
    key = (id(model), p)
    if key not in _CONSTANTS:
        _CONSTANTS[key] = estimate_constants(model, dof, limits, p)
    return _CONSTANTS[key]


# params: [n, nv, model, data, bias, vec, res, horizon, then n each: dof, τ_max, τ̇_max, q̇_max,
# L_M, L_g, C]; the addresses are exact in float64 (below 2^53).
K_N, K_NV, K_MODEL, K_DATA, K_BIAS, K_VEC, K_RES, K_HORIZON, K_ROWS = range(9)
(R_DOF, R_TAU, R_DTAU, R_QD, R_LM, R_LG, R_C), N_ROWS = range(7), 7


@njit(cache=True)
def _feasible(p, rows, bias, n, s0, t_h, b):  # type: ignore[no-untyped-def]
    """Whether a stop from the box of speed b ends within t_h: T(b) ≤ τ for the reach b·τ of
    some τ ≤ t_h in :data:`FRACTIONS` (a shorter stop moves less, so its bounds are tighter;
    more τ to choose from keeps the answer monotone in t_h)."""
    for f in FRACTIONS:  # noqa: SIM110 - a loop numba compiles
        if _stop_time(p, rows, bias, n, s0, b * f * t_h, b) <= f * t_h:
            return True
    return False


@njit(cache=True)
def _stop_time(p, rows, bias, n, s0, reach, b):  # type: ignore[no-untyped-def]
    """T(b) = b/A + 2.5·A/J of the module's docstring [s] for a stop whose joints move at most
    ``reach`` [rad] (inf where A or J ≤ 0)."""
    R = K_ROWS
    amp, m_bar = np.inf, np.empty(n)
    for i in range(n):
        c, dof = p[R + R_C * n + i], int(p[R + R_DOF * n + i])
        m_bar[i] = rows[i] + p[R + R_LM * n + i] * reach
        g_abs = abs(bias[dof]) + c * s0 * s0
        b_bar = g_abs + p[R + R_LG * n + i] * reach + c * b * b
        amp = min(amp, (p[R + R_TAU * n + i] - b_bar) / m_bar[i])
    if amp <= 0.0:
        return np.inf
    jerk = np.inf
    for i in range(n):
        rate = p[R + R_DTAU * n + i] - p[R + R_LG * n + i] * b - 2.0 * p[R + R_C * n + i] * b * amp
        jerk = min(jerk, rate / m_bar[i])
    if jerk <= 0.0:
        return np.inf
    return b / amp + 2.5 * amp / jerk


@cfunc(C_SIGNATURE, cache=True)
def _dynamic_brake(params, state, inputs, out):  # type: ignore[no-untyped-def]
    """|q̇_brake| of the module's docstring. ``state``: M's row sums (n), then the q (n) they
    are of: the step calls the model twice per period at the same q, and M depends on q only,
    so the second call reuses them."""
    n, nv = int(params[K_N]), int(params[K_NV])
    p = carray(params, K_ROWS + N_ROWS * n)
    m, d = mjc.ptr(int(p[K_MODEL])), mjc.ptr(int(p[K_DATA]))
    bias = carray(mjc.float_ptr(int(p[K_BIAS])), nv)
    vec, res = carray(mjc.float_ptr(int(p[K_VEC])), nv), carray(mjc.float_ptr(int(p[K_RES])), nv)
    st = carray(state, 2 * n)
    rows, q_of = st[:n], st[n:]
    R = K_ROWS
    same = True
    for i in range(n):
        same = same and q_of[i] == inputs[n + i]
        q_of[i] = inputs[n + i]
    for i in range(n):
        rows[i] = rows[i] if same else 0.0
    for j in range(0 if same else n):
        for k in range(nv):
            vec[k] = 0.0
        vec[int(p[R + R_DOF * n + j])] = 1.0
        mjc.mj_mulM(m, d, mjc.ptr(int(p[K_RES])), mjc.ptr(int(p[K_VEC])))
        for i in range(n):
            rows[i] += abs(res[int(p[R + R_DOF * n + i])])
    t_stop, s0 = np.inf, 0.0
    for i in range(n):
        t_stop = min(t_stop, inputs[i])
        s0 = max(s0, abs(inputs[2 * n + i]))
    t_h = min(max(t_stop, 0.0), p[K_HORIZON])
    b_max = 0.0
    for i in range(n):
        b_max = max(b_max, p[R + R_QD * n + i])
    lo, hi = 0.0, b_max
    if _feasible(p, rows, bias, n, s0, t_h, b_max):
        lo = b_max
    else:
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            if _feasible(p, rows, bias, n, s0, t_h, mid):
                lo = mid
            else:
                hi = mid
    for i in range(n):
        out[i] = min(p[R + R_QD * n + i], lo)
    return 0


@BRAKING_MODELS.register("dynamic", DynamicBrakingParams)
def dynamic_braking(
    params: DynamicBrakingParams, limits: JointLimits, sim: Any, **_: Any
) -> StepFunction:
    """The model on the run's simulator ``sim`` (its ``MjData`` is read at every call, after
    ``mj_step1``: a call from elsewhere needs ``mj_forward`` first)."""
    model, data, robot = sim.model, sim.data, sim.robot
    dof = np.asarray(robot.dof_adr, dtype=np.int64)
    k = constants_for(model, dof, limits, params)
    vec, res = np.zeros(model.nv), np.zeros(model.nv)
    head = [limits.n, model.nv, model._address, data._address, data.qfrc_bias.ctypes.data,
            vec.ctypes.data, res.ctypes.data, params.horizon_s]  # fmt: skip
    rows = [dof, robot.tau_max_nm, PANDA_TAU_RATE_MAX_NM_S, limits.qd_max_rad_s, k.l_m, k.l_g, k.c]
    state = np.r_[np.zeros(limits.n), np.full(limits.n, np.nan)]  # row sums, their q (none yet)
    f = compiled_step_function(_dynamic_brake, np.concatenate([head, *rows]), state, "dynamic")
    f.keep = (vec, res, data)  # the buffers the addresses point into
    return f
