"""Compiled kernels of the camera source's per-frame path after the rays (one call per stage).

Why: between the ray kernels and d_s a frame ran ~100 numpy calls and Python checks (points to
the world, the XY copy, the fit's validation, principal frame, hull, weights, axes, the final
containment pass and the point-ellipse distance), each with its dispatch and temporaries. Here
they are three calls: :func:`human_points_world`, :func:`fit_axes` and :func:`enclose_distance`.

Each kernel names the reference it follows (``camera_source.to_world`` after
``kernels.select_human_points``; ``ellipse.min_area_enclosing_ellipse`` and
``ellipse.ellipse_circle_distance``; ``ground_truth.footprint_outline_xy``) and the tests compare
them: the points and the outline exactly; the ellipse to rounding (the fit's 2x2 sums run in
plain order where numpy calls BLAS), far inside the fit's tolerance. Cases off the main path
(non-finite or huge input, a point or a segment, no convergence) return a status and the caller
runs the reference, which raises or warns as documented there.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from safety_sim.sensing.kernels import (
    convex_hull_pruned,
    enclose_scale,
    mvee_weights,
    nearest_first_quadrant,
    principal_uv,
)

FloatArray = npt.NDArray[np.float64]

IntArray = npt.NDArray[np.int64]

#: ``fit_axes`` status: the main path's result is valid.
FIT_OK = 0
#: ``fit_axes`` / ``enclose_distance`` status: run the reference instead (it raises, warns or
#: handles the degenerate case exactly as documented in ``min_area_enclosing_ellipse``).
FIT_USE_REFERENCE = 1

_MAX_COORD = 1e100  # ellipse._MAX_COORD
_COLLINEAR_REL = 1e-10  # ellipse._COLLINEAR_REL


@intrinsic
def _fma(typingctx, x, y, z):  # type: ignore[no-untyped-def]  # noqa: ARG001 - numba's signature
    """``x * y + z`` rounded once (LLVM's fma: the hardware instruction, or exact software)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]  # noqa: ARG001
        f64 = ir.DoubleType()
        fnty = ir.FunctionType(f64, [f64, f64, f64])
        fn = builder.module.declare_intrinsic("llvm.fma", [f64], fnty)
        return builder.call(fn, args)

    return sig, codegen


@numba.njit(cache=True, nogil=True, error_model="numpy")
def fit_axes(pts: FloatArray, tol: float, max_iter: int) -> FloatArray:
    """Steps 1-3 of ``min_area_enclosing_ellipse`` (checks, frame, hull, weights, axes).

    Args:
        pts: Points [m] (N, 2), C-contiguous.
        tol: The fit's relative tolerance (> 0).
        max_iter: Its step limit.

    Returns:
        (status, centre x, centre y, a, b, angle) [m, rad], the ellipse before the containment
        pass (angle not normalised); status :data:`FIT_USE_REFERENCE` for anything but a
        converged fit of a non-degenerate set of finite points.
    """
    out = np.zeros(6)
    out[0] = FIT_USE_REFERENCE
    n = pts.shape[0]
    if n < 3 or not tol > 0.0:
        return out
    flat = np.ascontiguousarray(pts).reshape(2 * n)  # one run, no branches: SIMD lanes
    finite = True
    for i in range(2 * n):
        finite &= np.isfinite(flat[i])
    if not finite:
        return out
    frame, uv = principal_uv(pts)  # principal_frame's, scaled below for the hull alone
    scale = frame[2]
    if not frame[3] <= _MAX_COORD or scale == 0.0:
        return out
    ext0, ext1 = frame[8], frame[9]
    if min(ext0, ext1) <= _COLLINEAR_REL * max(ext0, ext1):
        return out
    hull = convex_hull_pruned(pts)  # convex_hull's indices, from fewer points
    k = hull.shape[0]
    verts = np.empty((2, k))
    mid_u, mid_v = frame[6], frame[7]
    for c in range(k):  # principal_frame's y of the vertices
        verts[0, c] = (uv[0, hull[c]] - mid_u) / ext0
        verts[1, c] = (uv[1, hull[c]] - mid_v) / ext1
    u, _, converged = mvee_weights(verts, tol, max_iter)
    if not converged:
        return out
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
    if not s00 > 0.0:
        return out
    f00 = np.sqrt(s00)  # Cholesky factor of the 2x2 matrix, lower
    f10 = s01 / f00
    f11_sq = s11 - f10 * f10
    if not f11_sq > 0.0:
        return out
    f11 = np.sqrt(f11_sq)
    h00, h10, h11 = scale * (ext0 * f00), scale * (ext1 * f10), scale * (ext1 * f11)
    det = scale * scale * (ext0 * ext1 * f00 * f11)
    fro2 = h00 * h00 + h10 * h10 + h11 * h11  # ellipse._axes_from_factor, h01 = 0
    disc = np.sqrt(max(fro2 - 2.0 * det, 0.0)) * np.sqrt(fro2 + 2.0 * det)
    sigma1 = np.sqrt(0.5 * (fro2 + disc))
    sigma2 = min(det / sigma1, sigma1) if sigma1 > 0.0 else 0.0
    angle_local = 0.5 * np.arctan2(2.0 * (h00 * h10), h00 * h00 - (h10 * h10 + h11 * h11))
    cos_t, sin_t, theta = frame[4], frame[5], frame[10]
    m0, m1 = frame[6] + ext0 * c0, frame[7] + ext1 * c1
    out[0] = FIT_OK
    out[1] = frame[0] + scale * (cos_t * m0 - sin_t * m1)
    out[2] = frame[1] + scale * (sin_t * m0 + cos_t * m1)
    out[3], out[4], out[5] = sigma1, sigma2, theta + angle_local
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def enclose_distance(pts: FloatArray, ellipse: FloatArray, circle: FloatArray) -> FloatArray:
    """Step 4 of ``min_area_enclosing_ellipse`` (``kernels.enclose_scale``) and then
    ``ellipse_circle_distance`` of the result, the same operations as the reference's.

    Args:
        pts: Points [m] (N, 2).
        ellipse: (centre x, centre y, cos angle, sin angle, a, b) with b > 0, the angle
            normalised and its cosine and sine as ``Ellipse2D`` computes them.
        circle: (centre x, centre y, radius) [m].

    Returns:
        (status, a, b, d_s, nearest x, nearest y) [m]: the enclosing semi-axes, the distance to
        the circle and the ellipse's point nearest to it; status :data:`FIT_USE_REFERENCE` if
        the containment pass failed (not expected).
    """
    out = np.zeros(6)
    a, b = enclose_scale(pts, ellipse)
    if a < 0.0:
        out[0] = FIT_USE_REFERENCE
        return out
    cx, cy, c, s = ellipse[0], ellipse[1], ellipse[2], ellipse[3]
    px, py, radius = circle[0], circle[1], circle[2]
    dx, dy = px - cx, py - cy  # ellipse._point_distance_scalar
    u, v = dx * c + dy * s, dy * c - dx * s
    ru = 0.0 if u == 0.0 else (np.inf if a == 0.0 else u / a)
    rv = 0.0 if v == 0.0 else (np.inf if b == 0.0 else v / b)
    if ru * ru + rv * rv <= 1.0:
        d_center, nx, ny = 0.0, px, py
    else:
        x0 = x1 = 0.0
        if a > 0.0:
            x0, x1 = nearest_first_quadrant(a, b, abs(u), abs(v))
            x0, x1 = np.copysign(x0, u), np.copysign(x1, v)
        du, dv = u - x0, v - x1
        d_center = np.sqrt(du * du + dv * dv)
        nx, ny = cx + c * x0 - s * x1, cy + s * x0 + c * x1
    out[0], out[1], out[2] = FIT_OK, a, b
    out[3] = 0.0 if d_center <= radius else d_center - radius
    out[4], out[5] = nx, ny
    return out
