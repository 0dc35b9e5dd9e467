"""Compiled element-wise parts of ``depth_camera.geom_pixel_rects`` (the geoms' pixel rectangles).

Why: the projection of ~30 bounding spheres per frame was ~60 numpy calls on arrays of a few
dozen elements. The arithmetic before and after the transcendental functions is done here, the
same operations in the same order as ``geom_pixel_rects_reference``; the arctangent, arcsine,
tangent and hypot stay numpy's (its SIMD versions round differently from libm, and a rectangle
edge is a ceil/floor of their result). ``tests/test_frame_kernels.py`` compares the rectangles.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@numba.njit(cache=True, nogil=True)
def bounding_spheres(
    geom_xpos: FloatArray,
    geom_xmat: FloatArray,
    ids: IntArray,
    camera_pos_m: FloatArray,
    camera_rot: FloatArray,
    geom_size: FloatArray,
    geom_rbound: FloatArray,
    is_capsule: npt.NDArray[np.bool_],
) -> tuple[FloatArray, FloatArray]:
    """Two spheres per geom in the camera frame: a capsule's end caps when it lies wholly in
    front of the camera, else its bounding sphere twice.

    Returns:
        Centres [m] (2k, 3) (rows 2i, 2i + 1 for geom i) and radii [m] (2k,).
    """
    k = ids.shape[0]
    centers = np.empty((2 * k, 3))
    radii = np.empty(2 * k)
    pos = np.empty(3)
    axis = np.empty(3)
    for i in range(k):
        g = ids[i]
        v0 = geom_xpos[g, 0] - camera_pos_m[0]
        v1 = geom_xpos[g, 1] - camera_pos_m[1]
        v2 = geom_xpos[g, 2] - camera_pos_m[2]
        a0, a1, a2 = geom_xmat[g, 2], geom_xmat[g, 5], geom_xmat[g, 8]  # the z column
        for j in range(3):  # depth_camera._rows_times
            pos[j] = v0 * camera_rot[0, j] + v1 * camera_rot[1, j] + v2 * camera_rot[2, j]
            axis[j] = a0 * camera_rot[0, j] + a1 * camera_rot[1, j] + a2 * camera_rot[2, j]
        h, r = geom_size[g, 1], geom_size[g, 0]
        top_z, bottom_z = pos[2] + h * axis[2], pos[2] - h * axis[2]
        caps = is_capsule[g] and -top_z - r > 1e-6 and -bottom_z - r > 1e-6
        for j in range(3):
            if caps:
                centers[2 * i, j] = pos[j] + h * axis[j]
                centers[2 * i + 1, j] = pos[j] - h * axis[j]
            else:
                centers[2 * i, j] = pos[j]
                centers[2 * i + 1, j] = pos[j]
        radii[2 * i] = radii[2 * i + 1] = r if caps else geom_rbound[g]
    return centers, radii


@numba.njit(cache=True, nogil=True)
def _nan_min(a: float, b: float) -> float:
    """``np.minimum`` / ``np.min``: NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a < b else b


@numba.njit(cache=True, nogil=True)
def _nan_max(a: float, b: float) -> float:
    """``np.maximum`` / ``np.max``: NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a > b else b


@numba.njit(cache=True, nogil=True)
def rects_from_tangents(
    t_lo: FloatArray,
    t_hi: FloatArray,
    visible: npt.NDArray[np.bool_],
    camera: FloatArray,
    pad_px: FloatArray,
) -> IntArray:
    """Inclusive pixel bounds (u0, u1, v0, v1) (k, 4) of each geom's two spheres.

    Args:
        t_lo, t_hi: ``depth_camera._sphere_tangents`` of the 2k spheres, (2k, 2) each.
        visible: Its per-axis visibility (2k, 2).
        camera: (fx, fy, cx, cy, width, height) [px].
        pad_px: Inflation per geom [px] (k,).

    Returns:
        The bounds of ``geom_pixel_rects_reference``: the box of the spheres' extents, rounded
        outwards, inflated, clipped to the image; (1, 0, 1, 0) if a sphere is behind the camera.
    """
    fx, fy, cx, cy, w, h = camera[0], camera[1], camera[2], camera[3], camera[4], camera[5]
    k = pad_px.shape[0]
    out = np.empty((k, 4), dtype=np.int64)
    ext = np.empty((2, 4))
    for i in range(k):
        seen = True
        for s in range(2):
            row = 2 * i + s
            ext[s, 0] = t_lo[row, 0] * fx + cx - 0.5
            ext[s, 1] = t_hi[row, 0] * fx + cx - 0.5
            ext[s, 2] = cy - 0.5 - t_hi[row, 1] * fy
            ext[s, 3] = cy - 0.5 - t_lo[row, 1] * fy
            seen = seen and visible[row, 0] and visible[row, 1]
        if not seen:
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = 1, 0, 1, 0
            continue
        pad = pad_px[i]
        u_lo, u_hi = _nan_min(ext[0, 0], ext[1, 0]), _nan_max(ext[0, 1], ext[1, 1])
        v_lo, v_hi = _nan_min(ext[0, 2], ext[1, 2]), _nan_max(ext[0, 3], ext[1, 3])
        out[i, 0] = np.int64(_nan_min(_nan_max(np.ceil(u_lo) - pad, 0.0), w))
        out[i, 1] = np.int64(_nan_min(_nan_max(np.floor(u_hi) + pad, -1.0), w - 1.0))
        out[i, 2] = np.int64(_nan_min(_nan_max(np.ceil(v_lo) - pad, 0.0), h))
        out[i, 3] = np.int64(_nan_min(_nan_max(np.floor(v_hi) + pad, -1.0), h - 1.0))
    return out


# The element-wise steps of ``depth_camera._sphere_tangents`` between numpy's hypot / arctan2,
# arcsin and tan (which stay numpy calls on arrays of the same shape and layout).


@numba.njit(cache=True, nogil=True)
def arcsin_argument(d: FloatArray, radii_m: FloatArray) -> FloatArray:
    """``clip(r / maximum(d, 1e-300), 0, 1)`` of ``_sphere_tangents`` (d (K, 2), r (K,))."""
    out = np.empty(d.shape)
    for i in range(d.shape[0]):
        for j in range(2):
            q = radii_m[i] / _nan_max(d[i, j], 1e-300)
            out[i, j] = _nan_min(_nan_max(q, 0.0), 1.0)
    return out


@numba.njit(cache=True, nogil=True)
def tangent_angles(
    d: FloatArray, alpha: FloatArray, beta: FloatArray, radii_m: FloatArray
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """``_sphere_tangents``' angular extents ``lo``, ``hi`` (K, 2) and visibility (K, 2)."""
    half_pi = np.pi / 2.0
    lo = np.empty(d.shape)
    hi = np.empty(d.shape)
    visible = np.empty(d.shape, dtype=np.bool_)
    for i in range(d.shape[0]):
        for j in range(2):
            a, b = alpha[i, j], beta[i, j]
            inside = d[i, j] <= radii_m[i]
            visible[i, j] = inside or abs(a) - b < half_pi
            lo[i, j] = -half_pi if inside else _nan_max(a - b, -half_pi)
            hi[i, j] = half_pi if inside else _nan_min(a + b, half_pi)
    return lo, hi, visible


@numba.njit(cache=True, nogil=True)
def rects_from_tan(
    tan_lo: FloatArray,
    tan_hi: FloatArray,
    visible: npt.NDArray[np.bool_],
    camera: FloatArray,
    pad_px: FloatArray,
) -> IntArray:
    """:func:`rects_from_tangents` of the tangents clipped to ``+-4 (width + height)`` (as
    ``_sphere_tangents`` clips numpy's tan)."""
    big = 4.0 * (camera[4] + camera[5])
    t_lo = np.empty(tan_lo.shape)
    t_hi = np.empty(tan_hi.shape)
    for i in range(tan_lo.shape[0]):
        for j in range(2):
            t_lo[i, j] = _nan_min(_nan_max(tan_lo[i, j], -big), big)
            t_hi[i, j] = _nan_min(_nan_max(tan_hi[i, j], -big), big)
    return rects_from_tangents(t_lo, t_hi, visible, camera, pad_px)
