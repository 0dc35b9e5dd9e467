"""Compiled kernels of the controller's update (numba, ``cache=True``), called by
:func:`safety_sim.control.controller.control_step`.

The arithmetic is the straightforward formulation's term by term (the test oracle
``tests/oracles/piqp_controller.py``, with mink and piqp); ``tests/test_control_kernels.py`` and
``tests/test_controller.py`` compare them with tolerances.

Numba's dispatch costs time per argument, so the per-step state travels in a few packed arrays
whose rows are named below.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Rows of the per-step work array ``W`` [rad/s unless noted], shape (N_ROWS, max(n, 6)).
LO, HI, HI_QP, X, C, CMD, ERR, V_DES, EE_POS, NORMS = range(10)
N_ROWS = 10
# Columns of the NORMS row [m, m/s, m/s, rad/s].
TRACKING_ERROR, EE_SPEED, V_DES_NORM, OUT_OF_BOX = range(4)
# Rows of the constant array ``K``, shape (N_CONST, n).
# KP holds K_p (6,) of Eq. (7) in its first 6 columns; KP_REG and KP_REG_Q_REG are K_reg and
# K_reg q_reg of Eq. (9).
Q_MAX_M, Q_MIN_M, CAP, TWO_A, KP_REG_Q_REG, KP_REG, KP, SCALARS = range(8)
N_CONST = 8
# Columns of the SCALARS row.
INV_LOOKAHEAD, W_REG = range(2)
# Modes of the time scaling.
HOLD, MODULATE, FULL_SPEED = 0, 1, 2
FF_REG = 1e-6  # Tikhonov term of the feed-forward solve, as in time_scaling
BOX_WIDEN = 1e-12  # mju_boxQP needs lower < upper strictly; see control_step
# Violation of Eq. (10)'s optimality conditions, relative to 1 + max|c|, below which an answer
# of mju_boxQP is taken as optimal. A converged answer reaches ~1e-15 (the rounding of Px + c is
# ~1e-14); with ω_reg = 1e-7 (condition numbers ~1e7) the solver sometimes stops far from the
# optimum (residual ~1, seen in teleop_nearby) and a restart from its own answer converges, see
# fast.solve_eq10. In the flattest direction (eigenvalue 2 ω_reg) a residual r leaves the
# answer ~r (1 + |c|) / (2 ω_reg) from the optimum: 1e-12 → ~2e-5 rad/s.
KKT_TOL = 1e-12
KKT_ACCEPT = 1e-6  # still accepted when the restarts run out (never seen); above: a failure
AT_BOUND_RAD_S = 1e-10  # a joint this close to a bound counts as on it (moving it gains ~0)


@njit(cache=True)
def jacobian_and_scaling(
    jac: np.ndarray,
    dofs: np.ndarray,
    twist0: np.ndarray,
    qd_brake: np.ndarray,
    JJ: np.ndarray,
    mode: int,
) -> float:
    """Fill ``JJ`` (6 + n, n) with the site Jacobian J (rows 0-5, from ``jac`` (6, nv) = the
    stacked translational and rotational Jacobians, columns ``dofs``) and JᵀJ (rows 6..), and
    return the time-scaling factor α ∈ [0, 1] of the paper's online time scaling:
    α = min(1, min_i |q̇_brake,i| / |q̇_ff,i|) with q̇_ff = (JᵀJ + 1e-6 I)⁻¹ Jᵀ ξ_ff
    (``control.controller.time_scaling``); α = 0 when holding, 1 when not modulating or ξ_ff = 0.
    """
    n = dofs.shape[0]
    for r in range(6):
        for k in range(n):
            JJ[r, k] = jac[r, dofs[k]]
    for i in range(n):
        for k in range(i, n):
            s = 0.0
            for r in range(6):
                s += JJ[r, i] * JJ[r, k]
            JJ[6 + i, k] = s
            JJ[6 + k, i] = s
    if mode == HOLD:
        return 0.0
    if mode == FULL_SPEED:
        return 1.0
    for i in range(n):
        if qd_brake[i] != qd_brake[i]:  # a NaN bound: hold the reference (the update falls back)
            return 0.0
    moving = False
    for r in range(6):
        if twist0[r] != 0.0:
            moving = True
    if not moving:
        return 1.0
    # Cholesky factor L of JᵀJ + 1e-6 I, then L Lᵀ q̇_ff = Jᵀ ξ_ff.
    L = np.zeros((n, n))
    for i in range(n):
        for k in range(i + 1):
            s = JJ[6 + i, k] + (FF_REG if i == k else 0.0)
            for m in range(k):
                s -= L[i, m] * L[k, m]
            L[i, k] = math.sqrt(s) if i == k else s / L[k, k]
    y = np.empty(n)
    for i in range(n):
        s = 0.0
        for r in range(6):
            s += JJ[r, i] * twist0[r]
        for m in range(i):
            s -= L[i, m] * y[m]
        y[i] = s / L[i, i]
    ratio = np.inf
    for i in range(n - 1, -1, -1):
        s = y[i]
        for m in range(i + 1, n):
            s -= L[m, i] * y[m]
        y[i] = s / L[i, i]
    for i in range(n):
        need = abs(y[i])
        if need > 1e-9:  # a joint the feed-forward does not move never binds
            ratio = min(ratio, qd_brake[i] / need)
    return min(1.0, max(0.0, ratio))


@njit(cache=True)
def _mat2quat(m: np.ndarray) -> tuple[float, float, float, float]:
    """MuJoCo's ``mju_mat2Quat`` (largest-component branch, then normalised), (9,) → wxyz."""
    tr = m[0] + m[4] + m[8]
    if tr > 0.0:
        w = 0.5 * math.sqrt(1.0 + tr)
        x, y, z = 0.25 * (m[7] - m[5]) / w, 0.25 * (m[2] - m[6]) / w, 0.25 * (m[3] - m[1]) / w
    elif m[0] > m[4] and m[0] > m[8]:
        x = 0.5 * math.sqrt(1.0 + m[0] - m[4] - m[8])
        w, y, z = 0.25 * (m[7] - m[5]) / x, 0.25 * (m[1] + m[3]) / x, 0.25 * (m[2] + m[6]) / x
    elif m[4] > m[8]:
        y = 0.5 * math.sqrt(1.0 - m[0] + m[4] - m[8])
        w, x, z = 0.25 * (m[2] - m[6]) / y, 0.25 * (m[1] + m[3]) / y, 0.25 * (m[5] + m[7]) / y
    else:
        z = 0.5 * math.sqrt(1.0 - m[0] - m[4] + m[8])
        w, x, y = 0.25 * (m[3] - m[1]) / z, 0.25 * (m[2] + m[6]) / z, 0.25 * (m[5] + m[7]) / z
    s = math.sqrt(w * w + x * x + y * y + z * z)
    return w / s, x / s, y / s, z / s


@njit(cache=True)
def rotation_error(xmat: np.ndarray, quat_des: np.ndarray, out: np.ndarray) -> None:
    """World-frame rotation error log(R_d Rᵀ) [rad] into ``out`` (3,), from the site's rotation
    matrix ``xmat`` (9,) and the desired orientation ``quat_des`` (wxyz): R · log(Rᵀ R_d), where
    log(Rᵀ R_d) is MuJoCo's ``mju_subQuat(quat_des, quat(R))`` (= mink.lie's SO3 ``rminus``)."""
    w, x, y, z = _mat2quat(xmat)
    # q = conj(q_site) ⊗ q_des
    a0, a1, a2, a3 = quat_des[0], quat_des[1], quat_des[2], quat_des[3]
    qw = w * a0 + x * a1 + y * a2 + z * a3
    qx = w * a1 - x * a0 - y * a3 + z * a2
    qy = w * a2 + x * a3 - y * a0 - z * a1
    qz = w * a3 - x * a2 + y * a1 - z * a0
    sin_half = math.sqrt(qx * qx + qy * qy + qz * qz)
    if sin_half < 1e-15:  # mju_normalize3 below mjMINVAL: no rotation
        rb0 = rb1 = rb2 = 0.0
    else:
        angle = 2.0 * math.atan2(sin_half, qw)
        if angle > math.pi:
            angle -= 2.0 * math.pi
        f = angle / sin_half
        rb0, rb1, rb2 = qx * f, qy * f, qz * f
    for r in range(3):
        out[r] = xmat[3 * r] * rb0 + xmat[3 * r + 1] * rb1 + xmat[3 * r + 2] * rb2


@njit(cache=True)
def qp_setup(
    JJ: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    site_id: int,
    pos_des: np.ndarray,
    quat_des: np.ndarray,
    twist_des: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    qd_brake: np.ndarray,
    last_cmd: np.ndarray,
    K: np.ndarray,
    P: np.ndarray,
    W: np.ndarray,
) -> float:
    """Eqs. (7), (9) and the Hessian and gradient of Eq. (10), and the box; returns the
    end-effector position error [m].

    ``site_xpos`` (nsite, 3) [m] and ``site_xmat`` (nsite, 9): MjData's site poses, read at
    ``site_id`` (passed whole: cheaper than copying the row out); ``pos_des`` [m] (3,),
    ``quat_des`` (wxyz) and ``twist_des`` ξ_d (6,) (already scaled by α): the reference;
    ``q``, ``qd`` the measured joint positions [rad] and velocities [rad/s] (7,). Writes into
    ``W`` the tracking error and v_des = K_p e + ξ_d (rows ERR, V_DES), the site position
    (EE_POS), the bounds (LO, HI: Table I velocity ∩ joint-position look-ahead ∩ |q̇_brake| of
    Eq. (6), as the three limit objects), the QP's upper bound widened for mju_boxQP (HI_QP),
    the warm start (X: the previous command clipped into the box) and the gradient
    c = −2 (Jᵀ v_des + ω_reg q̇_reg) (C), with q̇_reg = K_reg (q_reg − q) of Eq. (9), the norms
    of the tracking error, of J_p q̇ (the end-effector speed) and of v_des (NORMS); and
    P = 2 (JᵀJ + ω_reg I) into ``P``.
    """
    n = q.shape[0]
    inv_la, w = K[SCALARS, INV_LOOKAHEAD], K[SCALARS, W_REG]
    for r in range(3):
        W[ERR, r] = pos_des[r] - site_xpos[site_id, r]
        W[EE_POS, r] = site_xpos[site_id, r]
    rotation_error(site_xmat[site_id], quat_des, W[ERR, 3:6])
    for r in range(6):
        W[V_DES, r] = K[KP, r] * W[ERR, r] + twist_des[r]
    for i in range(n):
        gap_hi = max(K[Q_MAX_M, i] - q[i], 0.0)
        gap_lo = max(q[i] - K[Q_MIN_M, i], 0.0)
        b_hi = min(min(gap_hi * inv_la, math.sqrt(K[TWO_A, i] * gap_hi)), K[CAP, i])
        b_lo = min(min(gap_lo * inv_la, math.sqrt(K[TWO_A, i] * gap_lo)), K[CAP, i])
        # a NaN |q̇_brake| stays NaN (as np.minimum keeps it) so the update falls back
        brake = qd_brake[i]
        hi = brake if brake != brake else min(b_hi, brake)
        lo = -brake if brake != brake else -min(b_lo, brake)
        W[HI, i], W[LO, i] = hi, lo
        W[HI_QP, i] = max(hi, lo + BOX_WIDEN)
        W[X, i] = min(max(last_cmd[i], lo), hi)
        s = 0.0
        for r in range(6):
            s += JJ[r, i] * W[V_DES, r]
        W[C, i] = -2.0 * (s + w * (K[KP_REG_Q_REG, i] - K[KP_REG, i] * q[i]))
        for k in range(n):
            P[i, k] = 2.0 * (JJ[6 + i, k] + (w if i == k else 0.0))
    v_ee = np.zeros(3)
    for r in range(3):
        for k in range(n):
            v_ee[r] += JJ[r, k] * qd[k]
    e, v = W[ERR], W[V_DES]
    err_m = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    W[NORMS, TRACKING_ERROR] = err_m
    W[NORMS, EE_SPEED] = math.sqrt(v_ee[0] ** 2 + v_ee[1] ** 2 + v_ee[2] ** 2)
    W[NORMS, V_DES_NORM] = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return err_m


@njit(cache=True)
def kkt_residual(P: np.ndarray, W: np.ndarray, n: int) -> float:
    """How far x = W[X] is from optimal for min ½ xᵀPx + cᵀx over the QP's box [LO, HI_QP]:
    the largest violation of the optimality conditions by the gradient G = Px + c (G_i = 0 for
    a free joint, G_i ≥ 0 at its lower bound, ≤ 0 at its upper; within ``AT_BOUND_RAD_S`` of a
    bound counts as on it), relative to 1 + max|c|; inf for NaN. Zero-width boxes (a stopped
    joint) have no condition."""
    r, scale = 0.0, 1.0
    for i in range(n):
        scale = max(scale, 1.0 + abs(W[C, i]))
    for i in range(n):
        g = W[C, i]
        for k in range(n):
            g += P[i, k] * W[X, k]
        x, lo, hi = W[X, i], W[LO, i], W[HI_QP, i]
        if not (g == g and x == x):
            return np.inf
        at_lo, at_hi = x <= lo + AT_BOUND_RAD_S, x >= hi - AT_BOUND_RAD_S
        if at_lo and at_hi:
            continue
        v = max(0.0, -g) if at_lo else (max(0.0, g) if at_hi else abs(g))
        r = max(r, v)
    return r / scale


@njit(cache=True)
def clip_command(W: np.ndarray, n: int) -> float:
    """The command = the QP's answer clipped into the true box (row CMD); returns how far the
    answer was outside it [rad/s] (inf when the answer or a bound is NaN), so one comparison
    detects every failure. Row CMD is complete only when the result is finite."""
    dev = 0.0
    for i in range(n):
        x, lo, hi = W[X, i], W[LO, i], W[HI, i]
        if x != x or lo != lo or hi != hi:
            return np.inf
        c = min(max(x, lo), hi)
        W[CMD, i] = c
        dev = max(dev, abs(c - x))
    return dev
