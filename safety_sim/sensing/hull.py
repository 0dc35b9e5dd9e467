"""The convex hull of planar points (compiled): the only points the ellipse fit needs.

:func:`convex_hull` is quickhull on the points that survive an octagon pruning pass: a camera
frame's ~15 k footprint points leave ~1/8 to the hull, ~1 k of them hull vertices.
``nogil=True``: a frame may be captured on a worker thread (``safety_sim.pipeline``).
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_UNIT_ROUNDOFF = 2.0**-53
#: Margin of the pruning octagon, relative to the points' extent (1 um per metre: far above
#: rounding, far below the pixel spacing, so it costs no pruning).
_PRUNE_MARGIN_REL = 2.0**-20


@numba.njit(cache=True, nogil=True, error_model="numpy")
def convex_hull(pts: FloatArray) -> IntArray:
    """Indices of the convex hull's vertices of points (N, 2) [m], counter-clockwise.

    Quickhull rather than a sorting hull: numba's argsort is several times slower than numpy's,
    and the candidates of a frame need only a few partition passes. Before it, the interior is
    pruned (:func:`_hull_candidates`): a pruned point lies a margin m inside an octagon of input
    points, so for every line some octagon vertex is farther than it by m, far beyond the
    crosses' rounding (~1e-16 of the extent): it is never a task's farthest point, and the hull
    is that of all the points. Points on an edge are left out (they cannot change an enclosing
    ellipse); so is, at worst, a vertex within rounding of the line through its neighbours,
    which the fit's exact containment pass over every point covers. Fewer than 3 vertices (all
    points on a line): every index.
    """
    keep = _hull_candidates(pts)
    sub = np.empty((keep.shape[0], 2))
    for r in range(keep.shape[0]):
        sub[r, 0], sub[r, 1] = pts[keep[r], 0], pts[keep[r], 1]
    hull = _quickhull(sub)
    out = np.empty(hull.shape[0], dtype=np.int64)
    for r in range(hull.shape[0]):
        out[r] = keep[hull[r]]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _quickhull(pts: FloatArray) -> IntArray:
    """:func:`convex_hull` of every point of ``pts`` (N, 2), no pruning."""
    n = pts.shape[0]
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
        c = abx * (pts[i, 1] - ay) - aby * (pts[i, 0] - ax)  # (b - a) x (i - a)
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
    # Tasks (kind, p, q, start, stop, far): kind 0 = the hull between p and q among the points
    # buf[start:stop] (all right of p -> q; far the farthest of them, found while they were
    # sorted out), kind 1 = emit p. Popped in counter-clockwise order.
    tasks = np.empty((256, 6), dtype=np.int64)  # grown on demand (a stack of segments)
    tasks[0] = (0, b, a, n - n_above, n, far_above)
    tasks[1] = (1, b, 0, 0, 0, 0)
    tasks[2] = (0, a, b, 0, n_below, far_below)
    tasks[3] = (1, a, 0, 0, 0, 0)
    n_tasks = 4
    hull = np.empty(n, dtype=np.int64)
    k = 0
    while n_tasks > 0:
        n_tasks -= 1
        kind, p, q, start, stop, far = tasks[n_tasks]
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
        e1x, e1y = fx - px, fy - py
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
        if n_tasks + 3 > tasks.shape[0]:
            grown = np.empty((2 * tasks.shape[0], 6), dtype=np.int64)
            grown[:n_tasks] = tasks[:n_tasks]
            tasks = grown
        tasks[n_tasks] = (0, far, q, start + n1, start + n1 + n2, far2)
        tasks[n_tasks + 1] = (1, far, 0, 0, 0, 0)
        tasks[n_tasks + 2] = (0, p, far, start, start + n1, far1)
        n_tasks += 3
    if k < 3:
        return np.arange(n)
    return hull[:k].copy()


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _hull_candidates(pts: FloatArray) -> IntArray:
    """The points that may be hull vertices, in ascending order; every index when pruning does
    not pay or does not apply (under 256 points, non-finite ones, a degenerate octagon, or
    fewer than 1/4 pruned).

    The octagon joins the points of largest x, x + y, y, y - x, -x, ... (in that, counter-
    clockwise, order) of every 8th point. A point is pruned when it is left of each of its
    edges by more than a margin R (:data:`_PRUNE_MARGIN_REL` of the extent), tested as
    ``-ey x + ex y > threshold``; the rounding of that test and of the thresholds
    (<= 16 u (|ex| + |ey|) C for coordinates up to C) stays below R / 2 (checked), so each
    pruned point is at least R / 2 inside every edge (a point strictly left of every edge of a
    closed polygon has a positive winding number, hence lies in its convex hull).
    """
    n = pts.shape[0]
    every = np.arange(n)
    if n < 256:
        return every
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
        return every
    extent = max(hi_x - lo_x, hi_y - lo_y)
    big = max(max(abs(lo_x), abs(hi_x)), max(abs(lo_y), abs(hi_y)))
    margin = _PRUNE_MARGIN_REL * extent
    if not (extent > 0.0 and 64.0 * _UNIT_ROUNDOFF * big < 0.25 * margin):
        return every
    best = np.full(8, -np.inf)
    idx = np.zeros(8, dtype=np.int64)
    for i in range(0, n, 8):
        x, y = xs[i], ys[i]
        s, d = x + y, y - x
        for j, val in enumerate((x, s, y, d, -x, -s, -y, -d)):
            if val > best[j]:
                best[j], idx[j] = val, i
    ea = np.zeros(8)  # -ey per edge (0 for a degenerate edge: always passed)
    eb = np.zeros(8)  # ex
    threshold = np.full(8, -np.inf)
    n_edges = 0
    for j in range(8):
        v, w = idx[j], idx[(j + 1) % 8]
        ex, ey = xs[w] - xs[v], ys[w] - ys[v]
        if ex == 0.0 and ey == 0.0:
            continue
        ea[j], eb[j] = -ey, ex
        threshold[j] = (-ey * xs[v] + ex * ys[v]) + margin * (abs(ex) + abs(ey))
        n_edges += 1
    if n_edges < 3:
        return every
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
        return every
    return keep[:n_keep]
