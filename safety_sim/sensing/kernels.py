"""Compiled (numba) kernels of the paper's ellipse (Sec. IV): the minimum-area enclosing
ellipse's weights, its principal frame and scale, the convex hull, the outline and the
point-ellipse distance.

They repeat the numpy formulation's floating-point operations in the same order (no fastmath,
no reassociation) as :mod:`safety_sim.sensing.ellipse` uses them; ``tests/test_ellipse.py``
checks the fit against brute force. ``cache=True`` keeps the compiled code next to this file.
``nogil=True``: a frame may be captured on a worker thread (``safety_sim.pipeline``, opt-in).
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


# ------------------------------------------------------------------ minimum-area ellipse weights
# A port of ``ellipse._mvee_weights_py`` (the readable reference, kept for the tests): the same
# iterates in the same order; its plain-Python loops cost ~1 ms per fit, this ~20 us. The 2-D
# moment sums and Newton systems are tiny, so everything is scalar code; the linear solves go
# through LAPACK (numpy's and numba's may round differently in the last bit).

_NEWTON_MAX_SUPPORT = 12  # ellipse._NEWTON_MAX_SUPPORT


@numba.njit(cache=True, nogil=True)
def _fsum(values: FloatArray, n: int) -> float:
    """``math.fsum(values[:n])``: the correctly rounded sum (Shewchuk, as CPython)."""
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
    """``ellipse._newton_step`` on the support ``idx[:m]`` with weights ``u_in[:m]``.

    On success overwrites ``idx``/``u_in`` with the new support and weights and returns its
    size; returns 0 when no ascent is possible (the arrays are then unchanged).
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
            trial[r] = 0.0 if t < 0.0 else t  # Python's max(t, 0.0)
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
    """``ellipse._mvee_weights_py``: Khachiyan / Todd-Yildirim steps with Newton re-optimisation.

    Args:
        verts: Well-scaled points in columns, shape (2, K), K >= 3, affinely spanning.
        tol: Relative tolerance of the stopping criterion.
        max_iter: Maximum number of steps.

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


# ------------------------------------------------------------- minimum-area ellipse: the O(N) part
# The passes of ``ellipse.min_area_enclosing_ellipse`` over every point (normalisation and
# principal frame, convex hull, final containment), one loop each instead of ~40 numpy calls.
# The sums (mean, covariance) run in plain order where numpy sums pairwise and BLAS with FMA,
# so the principal angle may differ in the last bits: it only conditions the problem (the
# ellipse is affinely equivariant); containment is enforced with the exact test of
# ``Ellipse2D`` on every point.


@numba.njit(cache=True, nogil=True, error_model="numpy")
def principal_frame(pts: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Bounding-box normalisation and principal axes of points (N, 2) [m], N >= 1.

    Returns:
        ``frame``: (origin_x, origin_y, scale, max |coordinate|, cos theta, sin theta,
        mid_u, mid_v, ext_u, ext_v, theta): the points ``x = (p - origin) / scale`` lie in
        [-1, 1]^2, theta is the principal angle of their covariance, ``mid``/``ext`` the centre
        and half extent of their principal-frame coordinates (u, v) = R(theta)^T x. When
        scale is 0 only the first four are set.
        ``y``: ``((u - mid_u) / ext_u, (v - mid_v) / ext_v)`` in rows, shape (2, N).
    """
    frame, y = principal_uv(pts)
    if frame[2] == 0.0:
        return frame, y
    mid_u, mid_v, ext_u, ext_v = frame[6], frame[7], frame[8], frame[9]
    for i in range(pts.shape[0]):
        y[0, i] = (y[0, i] - mid_u) / ext_u
        y[1, i] = (y[1, i] - mid_v) / ext_v
    return frame, y


@numba.njit(cache=True, nogil=True, error_model="numpy")
def principal_uv(pts: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`principal_frame` before its last step: the same ``frame`` and the points'
    principal-frame coordinates (u, v) in rows (2, N), not yet centred and scaled (a caller
    that needs few of them scales those alone, with the same operations).

    The element-wise steps run in loops of their own, which LLVM puts on SIMD lanes (the
    divisions dominate); the sums keep their plain order.
    """
    n = pts.shape[0]
    frame = np.zeros(11)
    flat = np.ascontiguousarray(pts).reshape(2 * n)  # read as one run: ~2x the speed
    lo0, lo1 = flat[0], flat[1]
    hi0, hi1 = lo0, lo1
    for i in range(1, n):
        x0, x1 = flat[2 * i], flat[2 * i + 1]
        lo0, hi0 = min(lo0, x0), max(hi0, x0)
        lo1, hi1 = min(lo1, x1), max(hi1, x1)
    o0, o1 = 0.5 * lo0 + 0.5 * hi0, 0.5 * lo1 + 0.5 * hi1
    scale = max(0.5 * hi0 - 0.5 * lo0, 0.5 * hi1 - 0.5 * lo1)
    frame[0], frame[1], frame[2] = o0, o1, scale
    frame[3] = max(max(abs(lo0), abs(lo1)), max(abs(hi0), abs(hi1)))
    y = np.empty((2, n))
    if scale == 0.0:
        return frame, y
    yf = y.reshape(2 * n)
    for i in range(n):
        yf[i] = (flat[2 * i] - o0) / scale
        yf[n + i] = (flat[2 * i + 1] - o1) / scale
    s0 = s1 = s00 = s01 = s11 = 0.0
    for i in range(n):
        x0, x1 = yf[i], yf[n + i]
        s0 += x0
        s1 += x1
        s00 += x0 * x0
        s01 += x0 * x1
        s11 += x1 * x1
    m0, m1 = s0 / n, s1 / n
    c00, c01, c11 = s00 - n * (m0 * m0), s01 - n * (m0 * m1), s11 - n * (m1 * m1)
    theta = 0.5 * np.arctan2(2.0 * c01, c00 - c11)
    c, s = np.cos(theta), np.sin(theta)
    for i in range(n):
        x0, x1 = yf[i], yf[n + i]
        yf[i], yf[n + i] = c * x0 + s * x1, -s * x0 + c * x1
    u_lo = v_lo = np.inf
    u_hi = v_hi = -np.inf
    for i in range(n):
        u, v = yf[i], yf[n + i]
        u_lo, u_hi = min(u_lo, u), max(u_hi, u)
        v_lo, v_hi = min(v_lo, v), max(v_hi, v)
    mid_u, mid_v = 0.5 * (u_lo + u_hi), 0.5 * (v_lo + v_hi)
    ext_u, ext_v = 0.5 * (u_hi - u_lo), 0.5 * (v_hi - v_lo)
    frame[4:] = (c, s, mid_u, mid_v, ext_u, ext_v, theta)
    return frame, y


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _radius_sq(u: float, v: float, a: float, b: float) -> float:
    """``ellipse._normalised_radius_sq`` of one point (0/0 = 0, x/0 = inf)."""
    ru, rv = u / a, v / b  # squared as products, like np.square
    if a > 0.0 and b > 0.0:
        return ru * ru + rv * rv
    tu = 0.0 if u == 0.0 else ru * ru
    tv = 0.0 if v == 0.0 else rv * rv
    return tu + tv


@numba.njit(cache=True, nogil=True, error_model="numpy")
def enclose_scale(pts: FloatArray, ellipse: FloatArray) -> tuple[float, float]:
    """Semi-axes (a, b) [m] of ``ellipse._enclose_all`` after its segment case: the ellipse
    rescaled about its centre by the least factor for which every point (N, 2) passes the exact
    test of ``Ellipse2D.contains(tol=0)``.

    Args:
        pts: Points [m], shape (N, 2).
        ellipse: (centre x, centre y, cos angle, sin angle, a, b), the angle's cosine and sine
            as ``Ellipse2D`` computes them.

    Returns:
        (a, b); (-1, -1) if 200 enlargements did not suffice (not expected).
    """
    cx, cy, c, s, a, b = ellipse[0], ellipse[1], ellipse[2], ellipse[3], ellipse[4], ellipse[5]
    n = pts.shape[0]
    u = np.empty(n)
    v = np.empty(n)
    q = np.empty(n)
    q_max = -np.inf
    for i in range(n):
        dx, dy = pts[i, 0] - cx, pts[i, 1] - cy
        u[i], v[i] = dx * c + dy * s, dy * c - dx * s  # Ellipse2D._local
        q[i] = _radius_sq(u[i], v[i], a, b)
        if q[i] > q_max or q[i] != q[i]:
            q_max = q[i]
    if q_max == 0.0:
        return a, b
    f = np.sqrt(q_max)
    a, b = a * f, b * f
    limit = q_max * (1.0 - 1e-9)  # only points this near the boundary can round outside
    n_near = 0  # np.flatnonzero(q >= limit) without the mask array
    for i in range(n):
        n_near += q[i] >= limit
    near = np.empty(n_near, dtype=np.int64)
    k = 0
    for i in range(n):
        if q[i] >= limit:
            near[k] = i
            k += 1
    eps = np.finfo(np.float64).eps
    for attempt in range(1, 200):
        q_near = -np.inf
        for i in near:  # type: ignore[assignment]
            qi = _radius_sq(u[i], v[i], a, b)
            if qi > q_near or qi != qi:
                q_near = qi
        if q_near <= 1.0:
            return a, b
        f = np.sqrt(q_near) * (1.0 + attempt * eps)
        a_up, b_up = np.nextafter(a, np.inf), np.nextafter(b, np.inf)
        a = a * f if not a_up > a * f else a_up  # Python's max(a * f, a_up)
        b = (b * f if not b_up > b * f else b_up) if b > 0.0 else 0.0
    return -1.0, -1.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cross(pts: FloatArray, a: int, b: int, i: int) -> float:
    """(b - a) x (i - a) of rows of pts (N, 2): > 0 when i is left of a -> b."""
    return (pts[b, 0] - pts[a, 0]) * (pts[i, 1] - pts[a, 1]) - (pts[b, 1] - pts[a, 1]) * (
        pts[i, 0] - pts[a, 0]
    )


@numba.njit(cache=True, nogil=True)
def convex_hull(pts: FloatArray) -> IntArray:
    """Indices of the convex hull's vertices of points (N, 2), counter-clockwise (quickhull).

    Quickhull rather than a sorting hull: numba's argsort is several times slower than numpy's,
    and the ~4000 candidates of a frame need only a few partition passes. Points on an edge are
    left out (they cannot change an enclosing ellipse); so is, at worst, a vertex within
    rounding of the line through its neighbours, which the exact containment pass after the
    fit covers. Fewer than 3 vertices (all points on a line): every index.
    """
    return _quickhull(pts, np.empty((0, 2)), 0.0, 0.0)[0]


# Pruning the interior before the hull. A point P of the input is left out when it lies inside
# the octagon of 8 input points (``_hull_prune``) with a disc of radius m around it: for every
# line, some octagon vertex is then farther than P by m (the support function of a convex set
# exceeds that of a disc inside it), while quickhull's crosses err by far less (~1e-16 of the
# extent). quickhull's output depends on a point only through the tasks whose farthest point it
# is, so without such points it does the same partitions in the same order and returns the same
# vertices (the surviving points keep their relative order). ``_quickhull`` checks that
# argument on the reduced run, task by task, with the octagon and m (``_witness_check``), and
# reports a task it cannot certify: the caller then runs the full hull.

_UNIT_ROUNDOFF = 2.0**-53
#: Margin of the pruning octagon, relative to the points' extent (1 um per metre: far above
#: rounding, far below the pixel spacing, so it costs no pruning).
_PRUNE_MARGIN_REL = 2.0**-20


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _witness_check(
    pts: FloatArray, p: int, q: int, sign: float, best: float, witness: FloatArray, geo: FloatArray
) -> int:
    """Can a pruned point be the farthest point of the task p -> q (or be in its set)?

    The task's set is the points with ``sign * _cross(pts, p, q, i) > 0`` and ``best`` the
    largest such value (0 for an empty set). ``geo`` = (m, extent): the pruned points' disc
    radius [m] and an upper bound of every coordinate difference [m].

    Returns:
        2: no pruned point is in the set (nor in any set split from it); 1: pruned points may
        be in the set but none can reach ``best``; 0: not certified.
    """
    ex, ey = pts[q, 0] - pts[p, 0], pts[q, 1] - pts[p, 1]
    px, py = pts[p, 0], pts[p, 1]
    top = -np.inf  # the octagon's farthest vertex, as _cross computes it
    for j in range(witness.shape[0]):
        c = sign * (ex * (witness[j, 1] - py) - ey * (witness[j, 0] - px))
        top = max(top, c)
    m, extent = geo[0], geo[1]
    # _cross's error for any point of the extent (<= 3u (|ex| + |ey|) extent) and the rounding
    # of these comparisons, with room to spare; the line's length is at least max(|ex|, |ey|).
    err = 32.0 * _UNIT_ROUNDOFF * (abs(ex) + abs(ey)) * extent
    reach = m * max(abs(ex), abs(ey))
    if top + 2.0 * err - reach < 0.0:
        return 2
    if top + 2.0 * err < best + reach:
        return 1
    return 0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _quickhull(
    pts: FloatArray, witness: FloatArray, m: float, extent: float
) -> tuple[IntArray, bool]:
    """:func:`convex_hull` of ``pts``; with a ``witness`` octagon (see above) also whether the
    run is certified to be that of the points before pruning (always True without one)."""
    n = pts.shape[0]
    geo = np.array([m, extent])
    a = b = 0
    for i in range(1, n):  # leftmost (lowest on ties) and rightmost (highest on ties)
        if pts[i, 0] < pts[a, 0] or (pts[i, 0] == pts[a, 0] and pts[i, 1] < pts[a, 1]):
            a = i
        if pts[i, 0] > pts[b, 0] or (pts[i, 0] == pts[b, 0] and pts[i, 1] > pts[b, 1]):
            b = i
    buf = np.empty(n, dtype=np.int64)
    scratch = np.empty(n, dtype=np.int64)
    n_below = 0  # right of a -> b: buf[:n_below]; right of b -> a: from the end down
    n_above = 0
    far_below = far_above = -1  # the farthest point of each side (first of the farthest)
    best_below = best_above = 0.0
    ax, ay = pts[a, 0], pts[a, 1]
    abx, aby = pts[b, 0] - ax, pts[b, 1] - ay
    for i in range(n):
        c = abx * (pts[i, 1] - ay) - aby * (pts[i, 0] - ax)
        if c < 0.0:
            buf[n_below] = i
            n_below += 1
            if -c > best_below:
                far_below, best_below = i, -c
        elif c > 0.0:
            n_above += 1
            buf[n - n_above] = i
            if c > best_above:
                far_above, best_above = i, c
    # Tasks (kind, p, q, start, stop, far, clean): kind 0 = the hull between p and q among the
    # points buf[start:stop] (all right of p -> q; far the farthest of them, found while they
    # were sorted out), kind 1 = emit p; clean: no pruned point can be in the task's set.
    # Popped in counter-clockwise order.
    clean_above = clean_below = 2  # _witness_check's verdicts
    if witness.shape[0]:
        clean_above = _witness_check(pts, a, b, 1.0, best_above, witness, geo)
        clean_below = _witness_check(pts, a, b, -1.0, best_below, witness, geo)
        if clean_above == 0 or clean_below == 0:
            return np.empty(0, dtype=np.int64), False
    tasks = np.empty((256, 7), dtype=np.int64)  # grown on demand (a stack of segments)
    tasks[0] = (0, b, a, n - n_above, n, far_above, int(clean_above == 2))
    tasks[1] = (1, b, 0, 0, 0, 0, 0)
    tasks[2] = (0, a, b, 0, n_below, far_below, int(clean_below == 2))
    tasks[3] = (1, a, 0, 0, 0, 0, 0)
    n_tasks = 4
    hull = np.empty(n, dtype=np.int64)
    k = 0
    while n_tasks > 0:
        n_tasks -= 1
        kind, p, q, start, stop, far, clean = tasks[n_tasks]
        if kind == 1:
            hull[k] = p
            k += 1
            continue
        if stop <= start:
            continue
        n1 = n2 = 0  # right of p -> far, then right of far -> q, compacted into the range
        far1 = far2 = -1
        best1 = best2 = 0.0
        px, py = pts[p, 0], pts[p, 1]
        fx, fy = pts[far, 0], pts[far, 1]
        e1x, e1y = fx - px, fy - py  # _cross(pts, p, far, i)'s and _cross(pts, far, q, i)'s
        e2x, e2y = pts[q, 0] - fx, pts[q, 1] - fy
        for r in range(start, stop):
            i = buf[r]
            x, y = pts[i, 0], pts[i, 1]
            c = e1x * (y - py) - e1y * (x - px)
            if c < 0.0:
                buf[start + n1] = i
                n1 += 1
                if -c > best1:
                    far1, best1 = i, -c
                continue
            c = e2x * (y - fy) - e2y * (x - fx)
            if c < 0.0:
                scratch[n2] = i
                n2 += 1
                if -c > best2:
                    far2, best2 = i, -c
        for r in range(n2):
            buf[start + n1 + r] = scratch[r]
        clean1 = clean2 = clean
        if not clean:
            check1 = _witness_check(pts, p, far, -1.0, best1, witness, geo)
            check2 = _witness_check(pts, far, q, -1.0, best2, witness, geo)
            if check1 == 0 or check2 == 0:
                return np.empty(0, dtype=np.int64), False
            clean1, clean2 = int(check1 == 2), int(check2 == 2)
        if n_tasks + 3 > tasks.shape[0]:
            grown = np.empty((2 * tasks.shape[0], 7), dtype=np.int64)
            grown[:n_tasks] = tasks[:n_tasks]
            tasks = grown
        tasks[n_tasks] = (0, far, q, start + n1, start + n1 + n2, far2, clean2)
        tasks[n_tasks + 1] = (1, far, 0, 0, 0, 0, 0)
        tasks[n_tasks + 2] = (0, p, far, start, start + n1, far1, clean1)
        n_tasks += 3
    if k < 3:
        return np.arange(n), witness.shape[0] == 0
    return hull[:k].copy(), True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _hull_prune(pts: FloatArray) -> tuple[IntArray, FloatArray, float, float]:
    """The points that may matter to :func:`convex_hull` (see above), in ascending order, the
    octagon of input points they were tested against (8, 2) and (m, extent) for
    :func:`_witness_check`; every index (and no octagon) when pruning does not pay or does not
    apply (few points, non-finite ones, a degenerate octagon).

    The octagon joins the points of largest x, x + y, y, y - x, -x, ... (in that, counter-
    clockwise, order) of every 8th point. A point is pruned when it is left of each of its
    edges by more than a margin R of the extent, tested as ``-ey x + ex y > threshold``; the
    rounding of that test and of the thresholds (<= 16 u (|ex| + |ey|) C for coordinates up to
    C) stays below R / 2 (checked), so each pruned point is at least R / 2 inside every edge:
    its disc of radius m = R / 4 lies in the octagon (a point strictly left of every edge of a
    closed polygon has a positive winding number, hence lies in its convex hull).
    """
    n = pts.shape[0]
    every = np.arange(n)
    none = np.empty((0, 2))
    if n < 256:
        return every, none, 0.0, 0.0
    xs = np.empty(n)
    ys = np.empty(n)
    lo_x = hi_x = pts[0, 0]
    lo_y = hi_y = pts[0, 1]
    finite = True
    for i in range(n):
        x, y = pts[i, 0], pts[i, 1]
        xs[i], ys[i] = x, y
        finite = finite and np.isfinite(x) and np.isfinite(y)
        lo_x, hi_x = min(lo_x, x), max(hi_x, x)
        lo_y, hi_y = min(lo_y, y), max(hi_y, y)
    if not finite:
        return every, none, 0.0, 0.0
    extent = max(hi_x - lo_x, hi_y - lo_y)
    big = max(max(abs(lo_x), abs(hi_x)), max(abs(lo_y), abs(hi_y)))
    margin = _PRUNE_MARGIN_REL * extent
    if not (extent > 0.0 and 64.0 * _UNIT_ROUNDOFF * big < 0.25 * margin):
        return every, none, 0.0, 0.0
    best = np.full(8, -np.inf)
    idx = np.zeros(8, dtype=np.int64)
    for i in range(0, n, 8):
        x, y = xs[i], ys[i]
        s, d = x + y, y - x
        for j, val in enumerate((x, s, y, d, -x, -s, -y, -d)):
            if val > best[j]:
                best[j], idx[j] = val, i
    witness = np.empty((8, 2))
    ea = np.zeros(8)  # -ey per edge (0 for a degenerate edge: always passed)
    eb = np.zeros(8)  # ex
    threshold = np.full(8, -np.inf)
    n_edges = 0
    for j in range(8):
        v, w = idx[j], idx[(j + 1) % 8]
        witness[j, 0], witness[j, 1] = xs[v], ys[v]
        ex, ey = xs[w] - xs[v], ys[w] - ys[v]
        if ex == 0.0 and ey == 0.0:
            continue
        ea[j], eb[j] = -ey, ex
        threshold[j] = (-ey * xs[v] + ex * ys[v]) + margin * (abs(ex) + abs(ey))
        n_edges += 1
    if n_edges < 3:
        return every, none, 0.0, 0.0
    inside = np.empty(n, dtype=np.uint8)
    a0, a1, a2, a3, a4, a5, a6, a7 = ea[0], ea[1], ea[2], ea[3], ea[4], ea[5], ea[6], ea[7]
    b0, b1, b2, b3, b4, b5, b6, b7 = eb[0], eb[1], eb[2], eb[3], eb[4], eb[5], eb[6], eb[7]
    t0, t1, t2, t3 = threshold[0], threshold[1], threshold[2], threshold[3]
    t4, t5, t6, t7 = threshold[4], threshold[5], threshold[6], threshold[7]
    for i in range(n):  # no branches: SIMD lanes
        x, y = xs[i], ys[i]
        inside[i] = (
            (a0 * x + b0 * y > t0)
            & (a1 * x + b1 * y > t1)
            & (a2 * x + b2 * y > t2)
            & (a3 * x + b3 * y > t3)
            & (a4 * x + b4 * y > t4)
            & (a5 * x + b5 * y > t5)
            & (a6 * x + b6 * y > t6)
            & (a7 * x + b7 * y > t7)
        )
    for j in range(8):
        inside[idx[j]] = 0  # the octagon's vertices stay, whatever the rounding
    keep = np.empty(n, dtype=np.int64)
    n_keep = 0
    for i in range(n):
        keep[n_keep] = i
        n_keep += 1 - inside[i]
    if n_keep > (3 * n) // 4:
        return every, none, 0.0, 0.0
    return keep[:n_keep], witness, 0.25 * margin, extent


@numba.njit(cache=True, nogil=True, error_model="numpy")
def convex_hull_pruned(pts: FloatArray) -> IntArray:
    """:func:`convex_hull` of ``pts``, the same indices in the same order, from the points that
    may matter (``_hull_prune``): ~1/8 of a frame's sensed points. Falls back to the full hull
    when the reduced run cannot be certified (not seen on real frames)."""
    keep, witness, m, extent = _hull_prune(pts)
    if witness.shape[0] == 0:
        return convex_hull(pts)
    sub = np.empty((keep.shape[0], 2))
    for r in range(keep.shape[0]):
        sub[r, 0], sub[r, 1] = pts[keep[r], 0], pts[keep[r], 1]
    hull, certified = _quickhull(sub, witness, m, extent)
    if not certified:
        return convex_hull(pts)
    out = np.empty(hull.shape[0], dtype=np.int64)
    for r in range(hull.shape[0]):
        out[r] = keep[hull[r]]
    return out


# ------------------------------------------------------------------------ ellipse outline


@numba.njit(cache=True, nogil=True)
def ellipse_boundary(
    trig: tuple[FloatArray, FloatArray],
    cx: float,
    cy: float,
    a: float,
    b: float,
    c: float,
    s: float,
    closed: bool,
) -> FloatArray:
    """``Ellipse2D.boundary``'s points (n, 2) [m] from the cosines and sines of its parametric
    angles, with the numpy formulation's operations per element (``cx + c u - s v``,
    ``cy + s u + c v``, u = a cos t, v = b sin t)."""
    cos_t, sin_t = trig
    n = cos_t.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        u, v = a * cos_t[i], b * sin_t[i]
        out[i, 0] = cx + c * u - s * v
        out[i, 1] = cy + s * u + c * v
    if closed and n > 1:
        out[n - 1, 0], out[n - 1, 1] = out[0, 0], out[0, 1]
    return out


# ------------------------------------------------------------------------ point-ellipse distance


@numba.njit(cache=True, nogil=True)
def nearest_first_quadrant(a: float, b: float, y0: float, y1: float) -> tuple[float, float]:
    """``ellipse._nearest_first_quadrant_py`` (Eberly's bisection to adjacent doubles, ~60 steps
    of scalar arithmetic: ~40 us in Python), the same operations."""
    if b == 0.0:
        return min(y0, a), 0.0
    if y1 == 0.0:
        return a, 0.0
    if y0 == 0.0:
        return 0.0, b
    w0, beta = y0 / a, b / a
    bw1, beta2 = beta * (y1 / a), beta * beta
    lo = 0.0  # Python's max(0.0, w0 - 1.0, bw1 - beta2): the first largest
    if w0 - 1.0 > lo:
        lo = w0 - 1.0
    if bw1 - beta2 > lo:
        lo = bw1 - beta2
    hi = np.sqrt(w0 * w0 + bw1 * bw1) - beta2
    if lo > hi:
        hi = lo
    sig = 0.5 * (lo + hi)
    for _ in range(1100):  # ellipse._MAX_BISECTIONS
        sig = 0.5 * (lo + hi)
        if sig == lo or sig == hi:  # noqa: SIM109 - a tuple is slower in numba
            break
        r0, r1 = w0 / (sig + 1.0), bw1 / (sig + beta2)
        f = r0 * r0 + r1 * r1 - 1.0
        if f > 0.0:
            lo = sig
        elif f < 0.0:
            hi = sig
        else:
            break
    return a * w0 / (sig + 1.0), a * beta * bw1 / (sig + beta2)
