"""The minimum-area enclosing (Löwner-John) ellipse of planar points: the compiled fit.

:func:`fit_ellipse` normalises the points (bounding box, principal axes), takes their convex
hull (:mod:`safety_sim.sensing.hull`), finds the optimal weights (:mod:`safety_sim.sensing.mvee`)
and returns the ellipse; :func:`enclose_scale` then scales it about its centre until every
point passes the exact containment test of :func:`radii_sq` (``q <= 1``), the one
``Ellipse2D.contains`` (``tol=0``) uses. The API:
:func:`safety_sim.sensing.ellipse.min_area_enclosing_ellipse`.

The sums run in plain order (no fastmath, no reassociation). ``nogil=True``: a frame may be
captured on a worker thread (``safety_sim.pipeline``). Units: metres and radians.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from safety_sim.sensing.hull import convex_hull
from safety_sim.sensing.mvee import mvee_weights

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: :func:`fit_ellipse` statuses: a converged fit; the fit of the last weights when ``max_iter``
#: ran out (it still contains every point after :func:`enclose_scale`, but may be larger than
#: optimal); a segment ``b = 0`` (fewer than 3 points, collinear ones or all in one point);
#: invalid input (non-finite, or a coordinate beyond :data:`MAX_COORD`).
FIT_OK, FIT_NOT_CONVERGED, FIT_SEGMENT, FIT_INVALID = 0, 1, 2, 3
#: Coordinates beyond this magnitude [m] are invalid: squares of them would overflow.
MAX_COORD = 1e100
# Point sets whose extent across the principal axis is at most this fraction of the extent along
# it are treated as collinear (their Löwner-John ellipse is a segment, area 0).
_COLLINEAR_REL = 1e-10


# --------------------------------------------------------------------------------- the fit


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _principal_frame(pts: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Bounding-box normalisation and principal axes of finite points (N, 2) [m], N >= 1.

    Returns:
        ``frame``: (origin_x, origin_y, scale, max |coordinate|, cos theta, sin theta,
        mid_u, mid_v, ext_u, ext_v, theta): the points ``x = (p - origin) / scale`` lie in
        [-1, 1]^2, theta is the principal angle of their covariance, ``mid``/``ext`` the centre
        and half extent of their principal-frame coordinates (u, v) = R(theta)^T x. When
        scale is 0 (one point) only the first four are set.
        ``uv``: the points' (u, v) in rows, shape (2, N).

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
def fit_ellipse(pts: FloatArray, tol: float, max_iter: int) -> FloatArray:
    """The Löwner-John ellipse of points (N, 2) [m], C-contiguous, N >= 1, before containment.

    1. Normalise (:func:`_principal_frame`): the Löwner-John ellipse is affinely equivariant,
       so this only improves conditioning (thin sets stay well conditioned).
    2. Convex hull (:func:`~safety_sim.sensing.hull.convex_hull`): the maximum of the convex
       ``g`` of :func:`mvee_weights` is attained at hull vertices, the only points the fit needs.
    3. Weights ``u`` (:func:`mvee_weights`) on the vertices ``y`` (principal frame, scaled to
       [-1, 1]^2); the ellipse ``{c + F z : |z| <= 1}`` with ``c = Y u`` and ``F`` the Cholesky
       factor of ``2 (Y - c) diag(u) (Y - c)^T``: every vertex satisfies
       ``(x - c)^T A (x - c) <= 1 + 1.5 tol`` at convergence, the area within about
       ``1 + 1.5 tol`` of the optimum. Its semi-axes and angle come from the closed-form 2x2
       SVD of ``H = scale diag(ext) F`` (the small singular value as ``|det H| / sigma_1``, to
       full relative accuracy).

    Fewer than 3 points, or collinear ones (extent across the principal axis <= 1e-10 of the
    extent along it), give the segment between the extremes (``b = 0``); one point (or all
    equal), the point ``a = b = 0``; :func:`enclose_scale` then covers any point off the line.

    Args:
        pts: Points [m] (N, 2), C-contiguous.
        tol: Relative tolerance of the stopping criterion (> 0).
        max_iter: Maximum number of weight steps.

    Returns:
        (status, centre x, centre y, a, b, angle) [m, rad], the angle not normalised; status
        :data:`FIT_OK`, :data:`FIT_NOT_CONVERGED`, :data:`FIT_SEGMENT` or :data:`FIT_INVALID`
        (then nothing else is set).
    """
    out = np.zeros(6)
    out[0] = FIT_INVALID
    n = pts.shape[0]
    flat = pts.reshape(2 * n)  # one run, no branches: SIMD lanes
    finite = True
    for i in range(2 * n):
        finite &= np.isfinite(flat[i])
    if not finite:
        return out
    frame, uv = _principal_frame(pts)
    if not frame[3] <= MAX_COORD:
        return out
    out[0], out[1], out[2] = FIT_SEGMENT, frame[0], frame[1]
    scale = frame[2]
    if scale == 0.0:
        return out
    cos_t, sin_t, theta = frame[4], frame[5], frame[10]
    mid_u, mid_v, ext0, ext1 = frame[6], frame[7], frame[8], frame[9]
    status, m0, m1 = FIT_SEGMENT, mid_u, mid_v  # the segment along the longer extent
    a, b = scale * max(ext0, ext1), 0.0
    angle = theta + (0.0 if ext0 >= ext1 else 0.5 * np.pi)
    if n >= 3 and min(ext0, ext1) > _COLLINEAR_REL * max(ext0, ext1):
        hull = convex_hull(pts)
        k = hull.shape[0]
        verts = np.empty((2, k))
        for c in range(k):
            verts[0, c] = (uv[0, hull[c]] - mid_u) / ext0
            verts[1, c] = (uv[1, hull[c]] - mid_v) / ext1
        u, _, converged = mvee_weights(verts, tol, max_iter)
        c0 = c1 = 0.0  # verts @ u
        for c in range(k):
            c0 += verts[0, c] * u[c]
            c1 += verts[1, c] * u[c]
        s00 = s01 = s11 = 0.0  # (d * u) @ d.T
        for c in range(k):
            d0, d1 = verts[0, c] - c0, verts[1, c] - c1
            s00 += d0 * u[c] * d0
            s01 += d0 * u[c] * d1
            s11 += d1 * u[c] * d1
        s00, s01, s11 = 2.0 * s00, 2.0 * s01, 2.0 * s11
        f00 = np.sqrt(s00)  # Cholesky factor of the 2x2 matrix, lower
        f10 = s01 / f00
        f11_sq = s11 - f10 * f10
        if s00 > 0.0 and f11_sq > 0.0:  # else (not expected): the segment, thickened
            f11 = np.sqrt(f11_sq)
            h00, h10, h11 = scale * (ext0 * f00), scale * (ext1 * f10), scale * (ext1 * f11)
            det = scale * scale * (ext0 * ext1 * f00 * f11)
            fro2 = h00 * h00 + h10 * h10 + h11 * h11
            disc = np.sqrt(max(fro2 - 2.0 * det, 0.0)) * np.sqrt(fro2 + 2.0 * det)
            a = np.sqrt(0.5 * (fro2 + disc))
            b = min(det / a, a) if a > 0.0 else 0.0
            hh = h00 * h00 - (h10 * h10 + h11 * h11)
            angle = theta + 0.5 * np.arctan2(2.0 * (h00 * h10), hh)
            status = FIT_OK if converged else FIT_NOT_CONVERGED
            m0, m1 = mid_u + ext0 * c0, mid_v + ext1 * c1
    out[0] = status
    out[1] = frame[0] + scale * (cos_t * m0 - sin_t * m1)
    out[2] = frame[1] + scale * (sin_t * m0 + cos_t * m1)
    out[3], out[4], out[5] = a, b, angle
    return out


# -------------------------------------------------------------------------------- containment


@numba.njit(cache=True, nogil=True, error_model="numpy")
def radii_sq(
    pts: FloatArray, cx: float, cy: float, c: float, s: float, a: float, b: float
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """Local coordinates and normalised squared radii of points (N, 2) [m] for the ellipse of
    centre (cx, cy) [m], major axis at angle t (c = cos t, s = sin t) and semi-axes
    a >= b >= 0 [m].

    Returns:
        ``u = dx c + dy s``, ``v = dy c - dx s`` [m] and ``q = (u/a)^2 + (v/b)^2`` with
        ``0/0 = 0`` and ``x/0 = inf``, each (N,): ``q <= 1`` is the exact containment test (a
        segment, b = 0, contains only the points exactly on it); and the largest ``q`` (-inf
        for no point, NaN if any is).
    """
    n = pts.shape[0]
    u, v, q = np.empty(n), np.empty(n), np.empty(n)
    q_max = -np.inf
    for i in range(n):  # one loop: the comparisons hide behind the divisions
        dx, dy = pts[i, 0] - cx, pts[i, 1] - cy
        u[i], v[i] = dx * c + dy * s, dy * c - dx * s
        q[i] = radius_sq(u[i], v[i], a, b)
        if q[i] > q_max or q[i] != q[i]:
            q_max = q[i]
    return u, v, q, q_max


@numba.njit(cache=True, nogil=True, error_model="numpy")
def radius_sq(u: float, v: float, a: float, b: float) -> float:
    """:func:`radii_sq`'s ``q`` of one point at (u, v) [m] in the ellipse's frame."""
    ru, rv = u / a, v / b
    if a > 0.0 and b > 0.0:
        return ru * ru + rv * rv
    return (0.0 if u == 0.0 else ru * ru) + (0.0 if v == 0.0 else rv * rv)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def enclose_scale(pts: FloatArray, ellipse: FloatArray) -> tuple[float, float]:
    """Semi-axes (a, b) [m] of the ellipse scaled about its centre by the least factor for
    which every point (N, 2) passes the exact test of :func:`radii_sq` (``q <= 1``).

    A segment (b = 0) that misses points off its line by ``h`` (rounding, or a genuinely tiny
    width) first becomes the ellipse around the ``2 a0 x 2 h`` rectangle with
    ``a = a0 (1 + d)``, ``b = h / sqrt(1 - (1 + d)^-2)``, ``d = (h / a0)^(2/3)`` (a grows by
    that relative amount, b is about ``a0^(1/3) h^(2/3)``). Then the factor is
    ``sqrt(max q)``; only points with ``q`` within 1e-9 of the maximum can round outside
    after it, and those are re-checked, the axes grown by ulps until they pass.

    Args:
        pts: Points [m], shape (N, 2).
        ellipse: (centre x, centre y, cos angle, sin angle, a, b), the angle's cosine and sine
            as ``Ellipse2D`` computes them.

    Returns:
        (a, b); (-1, -1) if 200 enlargements did not suffice (not expected).
    """
    cx, cy, c, s, a, b = ellipse[0], ellipse[1], ellipse[2], ellipse[3], ellipse[4], ellipse[5]
    u, v, q, q_max = radii_sq(pts, cx, cy, c, s, a, b)
    eps = np.finfo(np.float64).eps
    if b == 0.0:
        h = a0 = 0.0
        for i in range(pts.shape[0]):
            h, a0 = max(h, abs(v[i])), max(a0, abs(u[i]))
        a0 = max(a, a0)
        if a0 == 0.0:
            a = b = h  # all points on the (then arbitrary) minor axis, or all at the centre
        elif h > 0.0:
            d = max((h / a0) ** (2.0 / 3.0), 4.0 * eps)
            a, b = a0 * (1.0 + d), h / np.sqrt(1.0 - (1.0 + d) ** -2)
            if b > a:
                a = b = np.hypot(a0, h)
        else:
            a = a0
        u, v, q, q_max = radii_sq(pts, cx, cy, c, s, a, b)
    if q_max == 0.0:
        return a, b
    f = np.sqrt(q_max)
    a, b = a * f, b * f
    limit = q_max * (1.0 - 1e-9)  # only points this near the boundary can round outside
    n_near = 0  # np.flatnonzero(q >= limit) without the mask array
    for i in range(q.shape[0]):
        n_near += q[i] >= limit
    near = np.empty(n_near, dtype=np.int64)
    k = 0
    for i in range(q.shape[0]):
        if q[i] >= limit:
            near[k] = i
            k += 1
    for attempt in range(1, 200):
        q_near = -np.inf
        for i in near:  # type: ignore[assignment]
            qi = radius_sq(u[i], v[i], a, b)
            if qi > q_near or qi != qi:
                q_near = qi
        if q_near <= 1.0:
            return a, b
        f = np.sqrt(q_near) * (1.0 + attempt * eps)
        a_up, b_up = np.nextafter(a, np.inf), np.nextafter(b, np.inf)
        a = a * f if not a_up > a * f else a_up  # max(a * f, a_up)
        b = (b * f if not b_up > b * f else b_up) if b > 0.0 else 0.0
    return -1.0, -1.0
