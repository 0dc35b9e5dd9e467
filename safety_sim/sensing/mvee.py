"""The optimal weights of the minimum-area enclosing (Löwner-John) ellipse (compiled).

:func:`mvee_weights` solves the dual problem on well-scaled points (the hull vertices that
:func:`safety_sim.sensing.fit.fit_ellipse` passes). The moment sums and Newton systems are tiny
(a handful of support points), so everything is scalar code, summed in plain order; the linear
solves go through LAPACK. ``nogil=True``: a frame may be captured on a worker thread.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Newton re-optimisation is used on supports up to this size (the optimum needs at most 5).
_NEWTON_MAX_SUPPORT = 12


@numba.njit(cache=True, nogil=True)
def _fsum(values: FloatArray, n: int) -> float:
    """The correctly rounded sum of ``values[:n]`` (Shewchuk's algorithm, as ``math.fsum``):
    the Newton decrement and the weights' total cancel near the optimum."""
    partials = np.empty(n + 1)
    n_p = 0
    for k in range(n):
        x = values[k]
        if not np.isfinite(x):  # math.fsum's special values: only nan / inf reach the caller
            total = 0.0
            for i in range(n):
                total += values[i]
            return total
        i = 0
        for j in range(n_p):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        partials[i] = x
        n_p = i + 1
    if n_p == 0:
        return 0.0
    m = n_p - 1
    hi = partials[m]
    lo = 0.0
    while m > 0:
        x = hi
        m -= 1
        y = partials[m]
        hi = x + y
        yr = hi - x
        lo = y - yr
        if lo != 0.0:
            break
    if m > 0 and ((lo < 0.0 and partials[m - 1] < 0.0) or (lo > 0.0 and partials[m - 1] > 0.0)):
        y = lo * 2.0
        x = hi + y
        yr = x - hi
        if y == yr:
            hi = x
    return hi


@numba.njit(cache=True, nogil=True)
def _moments(xs: FloatArray, ys: FloatArray, idx: IntArray, u: FloatArray, m: int) -> FloatArray:
    """``(Sxx, Sxy, Syy, Sx, Sy, S1)`` of ``M(u) = sum_i u_i q_i q_i^T`` over ``idx[:m]``."""
    sxx = sxy = syy = sx = sy = s1 = 0.0
    for r in range(m):
        x, y, ui = xs[idx[r]], ys[idx[r]], u[r]
        ux, uy = ui * x, ui * y
        sxx += ux * x
        sxy += ux * y
        syy += uy * y
        sx += ux
        sy += uy
        s1 += ui
    return np.array([sxx, sxy, syy, sx, sy, s1])


@numba.njit(cache=True, nogil=True)
def _det_moments(mo: FloatArray) -> float:
    a, b, d, c, e, f = mo[0], mo[1], mo[2], mo[3], mo[4], mo[5]
    return a * (d * f - e * e) + b * (c * e - b * f) + c * (b * e - c * d)


@numba.njit(cache=True, nogil=True)
def _inv_moments(mo: FloatArray) -> tuple[float, FloatArray]:
    a, b, d, c, e, f = mo[0], mo[1], mo[2], mo[3], mo[4], mo[5]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    if not det > 0.0:
        return det, np.full(6, np.nan)
    r = 1.0 / det
    return det, np.array([c00 * r, c01 * r, c11 * r, c02 * r, c12 * r, c22 * r])


@numba.njit(cache=True, nogil=True)
def _newton_step(
    xs: FloatArray,
    ys: FloatArray,
    idx: IntArray,
    u_in: FloatArray,
    m: int,
    m_inv: FloatArray,
    det: float,
) -> int:
    """One damped Newton step of ``f = log det M(u)`` on the simplex face of the support
    ``idx[:m]`` with weights ``u_in[:m]`` (``m_inv``, ``det``: ``M(u)^{-1}`` and ``det M(u)``).

    Gradient ``g_i = q_i^T M^{-1} q_i``, Hessian ``-(G * G)`` with ``G_ij = q_i^T M^{-1} q_j``;
    the step ``d`` solves the bordered system ``[[G*G, 1], [1^T, 0]] [d; lam] = [g; 0]``
    (``sum d = 0``). Weights that are (nearly) zero and would decrease are fixed at 0 and the
    step recomputed without them (active set); a ratio test drops weights reaching 0 and Armijo
    back-tracking ensures ascent.

    On success overwrites ``idx``/``u_in`` with the new support and weights (all > 0, summing
    to 1) and returns its size; returns 0 when no ascent is possible (converged or stalled; the
    arrays are then unchanged).
    """
    i00, i01, i11, i02, i12, i22 = m_inv[0], m_inv[1], m_inv[2], m_inv[3], m_inv[4], m_inv[5]
    w0 = np.empty(m)
    w1 = np.empty(m)
    w2 = np.empty(m)
    for s in range(m):
        x, y = xs[idx[s]], ys[idx[s]]
        w0[s] = i00 * x + i01 * y + i02
        w1[s] = i01 * x + i11 * y + i12
        w2[s] = i02 * x + i12 * y + i22
    gram = np.empty((m, m))
    for r in range(m):
        x, y = xs[idx[r]], ys[idx[r]]
        for s in range(m):
            gram[r, s] = x * w0[s] + y * w1[s] + w2[s]
    g = np.empty(m)
    for r in range(m):
        g[r] = gram[r, r]
    u = u_in[:m].copy()
    free = np.arange(m)
    n_free = m
    d = np.zeros(m)
    gd = np.empty(m)
    while True:
        size = n_free
        kkt = np.empty((size + 1, size + 1))
        rhs = np.empty(size + 1)
        for a in range(size):
            r = free[a]
            for b in range(size):
                kkt[a, b] = gram[r, free[b]] * gram[r, free[b]]
            kkt[a, size] = 1.0
            kkt[size, a] = 1.0
            rhs[a] = g[r]
        kkt[size, size] = 0.0
        rhs[size] = 0.0
        singular = False
        sol = rhs
        try:
            sol = np.linalg.solve(kkt, rhs)  # type: ignore[assignment]
        except Exception:  # noqa: BLE001 - numba raises LinAlgError as a plain exception
            singular = True
        if singular:
            eps = np.finfo(np.float64).eps
            sol = np.linalg.lstsq(kkt, rhs, rcond=eps * (size + 1))[0]  # type: ignore[assignment]
        shift = _fsum(sol, size) / size
        d[:] = 0.0
        for a in range(size):
            d[free[a]] = sol[a] - shift
        for r in range(m):
            gd[r] = g[r] * d[r]
        decrement = _fsum(gd, m)
        if not (decrement > 1e-15 and np.isfinite(decrement)):
            return 0
        n_block = 0
        for a in range(n_free):
            r = free[a]
            if d[r] < 0.0 and u[r] <= 1e-9 * -d[r]:
                n_block += 1
        if n_block == 0:
            break
        if n_block == n_free:
            return 0
        kept = 0
        for a in range(n_free):
            r = free[a]
            if d[r] < 0.0 and u[r] <= 1e-9 * -d[r]:
                u[r] = 0.0
            else:
                free[kept] = r
                kept += 1
        n_free = kept
        total = _fsum(u, m)
        for r in range(m):
            u[r] = u[r] / total
        det = _det_moments(_moments(xs, ys, idx, u, m))
        if not det > 0.0:
            return 0
    ratios = np.empty(m)
    alpha_max = np.inf
    for r in range(m):
        ratios[r] = u[r] / -d[r] if d[r] < 0.0 else np.inf
        if ratios[r] < alpha_max:
            alpha_max = ratios[r]
    alpha = 1.0 if not alpha_max < 1.0 else alpha_max
    f0 = np.log(det)
    trial = np.empty(m)
    while alpha > 1e-12:
        for r in range(m):
            t = u[r] + alpha * d[r]
            trial[r] = 0.0 if t < 0.0 else t  # max(t, 0.0)
            if alpha == alpha_max and ratios[r] <= alpha_max:
                trial[r] = 0.0
        total = _fsum(trial, m)
        for r in range(m):
            trial[r] = trial[r] / total
        det_t = _det_moments(_moments(xs, ys, idx, trial, m))
        if det_t > 0.0 and np.log(det_t) >= f0 + 0.1 * alpha * decrement:
            n_new = 0
            new_idx = idx[:m].copy()
            for r in range(m):
                if trial[r] > 0.0:
                    idx[n_new] = new_idx[r]
                    u_in[n_new] = trial[r]
                    n_new += 1
            return n_new
        alpha *= 0.5
    return 0


@numba.njit(cache=True, nogil=True)
def mvee_weights(verts: FloatArray, tol: float, max_iter: int) -> tuple[FloatArray, int, bool]:
    """Khachiyan / Todd-Yildirim iterations with Newton re-optimisation on the core set.

    Dual problem: maximise ``f(u) = log det M(u)``, ``M(u) = sum_i u_i q_i q_i^T``, over the
    unit simplex, with lifted points ``q_i = (x_i, 1)``. With ``g_i = q_i^T M(u)^{-1} q_i``,
    ``sum_i u_i g_i = n = 3`` and ``u`` is optimal iff ``max_i g_i <= n``; the iteration stops
    when ``max_i g_i <= n (1 + tol)``. Each step first tries Newton (:func:`_newton_step`) on
    the support plus the most violating point ``j`` (entering with weight 0); if that stalls,
    Khachiyan's step toward ``j`` (exact line search, ``u <- (1 - lam) u + lam e_j``,
    ``lam = (g_j - n) / (n (g_j - 1))``), which always increases ``f``. First-order Khachiyan
    needs thousands of steps for round clouds (many nearly active points); this 5-15. The
    initial core set: the extremes along the first axis and the farthest point on each side of
    the line through them.

    Args:
        verts: Well-scaled points in columns, shape (2, K), K >= 3, affinely spanning.
        tol: Relative tolerance of the stopping criterion.
        max_iter: Maximum number of steps (Khachiyan plus Newton).

    Returns:
        ``(u, steps, converged)``, ``u`` (K,) on the unit simplex.
    """
    k = verts.shape[1]
    n = 3.0
    xs = verts[0].copy()
    ys = verts[1].copy()
    i0 = int(np.argmin(xs))
    i1 = int(np.argmax(xs))
    ex, ey = xs[i1] - xs[i0], ys[i1] - ys[i0]
    side = ex * (ys - ys[i0]) - ey * (xs - xs[i0])
    first = np.array([i0, i1, int(np.argmin(side)), int(np.argmax(side))])
    first = np.unique(first)  # sorted, as sorted({...})
    idx = np.empty(k + 1, dtype=np.int64)
    u = np.empty(k + 1)
    m = first.shape[0]
    for r in range(m):
        idx[r] = first[r]
        u[r] = 1.0 / m
    threshold = n * (1.0 + tol)
    steps = 0
    g_j = np.inf
    while True:
        det, m_inv = _inv_moments(_moments(xs, ys, idx, u, m))
        if not det > 0.0:
            return np.full(k, 1.0 / k), steps, False
        i00, i01, i11, i02, i12, i22 = m_inv[0], m_inv[1], m_inv[2], m_inv[3], m_inv[4], m_inv[5]
        j = 0
        g_j = -np.inf
        for c in range(k):
            x, y = xs[c], ys[c]
            gc = (
                i00 * (x * x)
                + i01 * (2.0 * x * y)
                + i11 * (y * y)
                + i02 * (2.0 * x)
                + i12 * (2.0 * y)
                + i22
            )
            if gc > g_j or c == 0:
                j, g_j = c, gc
        if g_j <= threshold or steps >= max_iter:
            break
        steps += 1
        in_support = False
        for r in range(m):
            if idx[r] == j:
                in_support = True
        m_trial = m
        if not in_support:
            idx[m] = j
            u[m] = 0.0
            m_trial = m + 1
        if m_trial <= _NEWTON_MAX_SUPPORT:
            m_new = _newton_step(xs, ys, idx, u, m_trial, m_inv, det)
            if m_new > 0:
                m = m_new
                continue
        lam = (g_j - n) / (n * (g_j - 1.0))
        m = m_trial
        for r in range(m):
            u[r] = u[r] * (1.0 - lam) + (lam if idx[r] == j else 0.0)
    full = np.zeros(k)
    for r in range(m):
        full[idx[r]] = u[r]
    return full, steps, g_j <= threshold
