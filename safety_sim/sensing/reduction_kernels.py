"""The numpy reductions of ``PrimitiveRayScene.mask_hits`` in two kernels, where probed equal.

Why: around the scene kernels a frame ran ~10 small numpy calls (the camera-frame centres by
``@``, three ``einsum`` forms, ``linalg.norm`` and five row dot products), ~120 us with their
dispatch and temporaries. Their rounding is numpy's and the BLAS's: the summation order of an
``einsum`` depends on the SIMD width numpy's loop was built for, the product's on the BLAS
kernel for this CPU. So each kernel here follows the order those calls were found to use on one
host (the references beside them are the numpy calls themselves), and :func:`kernels_match` runs
both on representative arrays of the scene's sizes at start-up: the caller uses the kernels only
where they agree bit for bit, numpy otherwise.
"""

from __future__ import annotations

import functools

import numba
import numpy as np
import numpy.typing as npt

from safety_sim.kernel_cache import refresh_dependent_cache
from safety_sim.sensing.frame_kernels import _fma

FloatArray = npt.NDArray[np.float64]

# Kernels here inline kernels of these modules: numba's cache must follow their sources too.
refresh_dependent_cache(__file__, ("frame_kernels.py", "kernels.py"))
IntArray = npt.NDArray[np.int64]

CameraFrame = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]
RowSums = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]


def camera_frame_numpy(
    xpos: FloatArray,
    xmat: FloatArray,
    ids: IntArray,
    others: IntArray,
    camera_pos_m: FloatArray,
    camera_rot: FloatArray,
) -> CameraFrame:
    """The reference: ``mask_hits``' numpy calls. Returns centres (k, 3) and axes (k, 3, 3) in
    the camera frame, squared distances (k,), the camera in each geom's frame (k, 3) and the
    other geoms' distances (m,)."""
    offset = np.asarray(xpos[ids], dtype=np.float64) - camera_pos_m
    centers = offset @ camera_rot
    axes = np.einsum("ji,kjl->kil", camera_rot, xmat[ids].reshape(-1, 3, 3))
    off_sq = np.einsum("ij,ij->i", offset, offset)
    local = np.einsum("kj,kji->ki", -centers, axes)
    gap = np.linalg.norm(xpos[others] - camera_pos_m, axis=1) if others.size else np.empty(0)
    return centers, axes, off_sq, local, gap


@numba.njit(cache=True, nogil=True)
def camera_frame(
    xpos: FloatArray,
    xmat: FloatArray,
    ids: IntArray,
    others: IntArray,
    camera_pos_m: FloatArray,
    camera_rot: FloatArray,
) -> CameraFrame:
    """:func:`camera_frame_numpy` in one pass, in the orders found (and probed) there: the
    product as OpenBLAS's FMA chain, ``einsum``'s strided sums and the norm in index order, its
    contiguous 3-term dot as the 2-lane loop's ``(t0 + t2) + t1``, each sum added to 0."""
    k, m = ids.shape[0], others.shape[0]
    centers = np.empty((k, 3))
    axes = np.empty((k, 3, 3))
    off_sq = np.empty(k)
    local = np.empty((k, 3))
    gap = np.empty(m)
    r = camera_rot
    for a in range(k):
        g = ids[a]
        o0, o1, o2 = (
            xpos[g, 0] - camera_pos_m[0],
            xpos[g, 1] - camera_pos_m[1],
            xpos[g, 2] - camera_pos_m[2],
        )
        for i in range(3):
            centers[a, i] = _fma(o2, r[2, i], _fma(o1, r[1, i], o0 * r[0, i]))  # type: ignore[call-arg]
        off_sq[a] = 0.0 + ((o0 * o0 + o2 * o2) + o1 * o1)
        for i in range(3):
            for c in range(3):
                axes[a, i, c] = (
                    0.0 + r[0, i] * xmat[g, c] + r[1, i] * xmat[g, 3 + c] + r[2, i] * xmat[g, 6 + c]
                )
        n0, n1, n2 = -centers[a, 0], -centers[a, 1], -centers[a, 2]
        for i in range(3):
            local[a, i] = 0.0 + n0 * axes[a, 0, i] + n1 * axes[a, 1, i] + n2 * axes[a, 2, i]
    for b in range(m):
        g = others[b]
        d0, d1, d2 = (
            xpos[g, 0] - camera_pos_m[0],
            xpos[g, 1] - camera_pos_m[1],
            xpos[g, 2] - camera_pos_m[2],
        )
        gap[b] = np.sqrt((d0 * d0 + d1 * d1) + d2 * d2)
    return centers, axes, off_sq, local, gap


def row_sums_numpy(wev: FloatArray) -> RowSums:
    """The reference: ``mask_hits``' five ``einsum("ij,ij->i", ...)`` of the capsule rows
    ``w, e, wxe, w_top, w_bottom = wev`` (5, n, 3)."""
    w, e, wxe, w_top, w_bottom = wev
    return (
        np.einsum("ij,ij->i", w, e),
        np.einsum("ij,ij->i", wxe, wxe),
        np.einsum("ij,ij->i", w_top, w_top),
        np.einsum("ij,ij->i", w_bottom, w_bottom),
        np.einsum("ij,ij->i", w, w),
    )


@numba.njit(cache=True, nogil=True)
def _dot3(x: FloatArray, y: FloatArray, i: int) -> float:
    return 0.0 + ((x[i, 0] * y[i, 0] + x[i, 2] * y[i, 2]) + x[i, 1] * y[i, 1])


@numba.njit(cache=True, nogil=True)
def row_sums(wev: FloatArray) -> RowSums:
    """:func:`row_sums_numpy` in one call (the contiguous dot's order of :func:`camera_frame`)."""
    w, e, wxe, w_top, w_bottom = wev[0], wev[1], wev[2], wev[3], wev[4]
    n = w.shape[0]
    s0, s1, s2, s3, s4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        s0[i] = _dot3(w, e, i)
        s1[i] = _dot3(wxe, wxe, i)
        s2[i] = _dot3(w_top, w_top, i)
        s3[i] = _dot3(w_bottom, w_bottom, i)
        s4[i] = _dot3(w, w, i)
    return s0, s1, s2, s3, s4


def _rotations(rng: np.random.Generator, k: int) -> FloatArray:
    q, r = np.linalg.qr(rng.normal(size=(k, 3, 3)))
    return q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]


@functools.cache
def kernels_match(n_ids: int, n_others: int) -> bool:
    """Whether :func:`camera_frame` and :func:`row_sums` equal their numpy references bit for bit
    on this host, at a scene's sizes (``n_ids`` primitives, ``n_others`` other geoms; the row
    sums at every size up to ``n_ids``): poses of metres around a camera, rotations, the
    capsules' rows of mixed scales, and rows with zeros of both signs."""
    rng = np.random.default_rng(20240611)
    ngeom = n_ids + n_others + 3
    ids = np.sort(rng.choice(ngeom, n_ids, replace=False)).astype(np.int64)
    others = np.setdiff1d(np.arange(ngeom), ids)[:n_others].astype(np.int64)
    for trial in range(8):
        xpos = rng.normal(size=(ngeom, 3)) * rng.uniform(0.1, 4.0)
        if trial == 1:
            xpos[: ngeom // 2] = 0.0
        xmat = _rotations(rng, ngeom).reshape(ngeom, 9)
        if trial == 2:
            xmat[::2] = np.eye(3).ravel()  # exact zeros and ones, as an unrotated body's
        pos = rng.normal(size=3) * 2.0
        rot = _rotations(rng, 1)[0]
        got = camera_frame(xpos, xmat, ids, others, pos, rot)
        want = camera_frame_numpy(xpos, xmat, ids, others, pos, rot)
        if not all(_same(a, b) for a, b in zip(got, want, strict=True)):
            return False
    for n in range(max(n_ids, 1) + 1):
        rows = [rng.normal(size=(n, 3)) * rng.uniform(1e-3, 10.0, size=(n, 1)) for _ in range(4)]
        if n:
            rows[0][0] = (0.0, -0.0, 0.0)
            rows[1][-1] = (-0.0, 0.0, -0.0)
        wev = np.stack([*rows, -rows[3][::-1]])
        got = row_sums(wev)
        if not all(_same(a, b) for a, b in zip(got, row_sums_numpy(wev), strict=True)):
            return False
    return True


def _same(a: FloatArray, b: FloatArray) -> bool:
    """Equal values, shapes and signs of zero."""
    return (
        a.shape == b.shape
        and bool(np.array_equal(a, b, equal_nan=True))
        and bool(np.array_equal(np.signbit(a), np.signbit(b)))
    )
