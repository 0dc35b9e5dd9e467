"""Compiled (numba) kernels of the per-frame camera pipeline.

Why: at 512x424 and 30 Hz a frame's work is a few dozen short loops over 10-30 k pixels or
points; as numpy calls each costs a dispatch and a temporary, and the frame ~100 such calls.
Each kernel here replaces a chain of them with one pass and repeats the numpy formulation's
floating-point operations in the same order (no fastmath, no reassociation), so its results are
bit-identical to it; ``tests/test_sensing_kernels.py`` checks each one against the numpy code.

``cache=True`` keeps the compiled code next to this file (first import after a change: ~1 s per
kernel). Few arrays are passed per call: numba's dispatch costs ~0.25 us per array argument.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@numba.njit(cache=True)
def select_human_points(
    pixel_index: IntArray,
    depth_m: FloatArray,
    geom_id: npt.NDArray[np.int32],
    owner_of_geom: IntArray,
    rays_cam: FloatArray,
) -> tuple[FloatArray, IntArray]:
    """Camera-frame points of the pixels whose return is a human geom, as ``deproject`` makes
    them from the float32 frame.

    Args:
        pixel_index: Flat pixel indices, ascending, shape (N,).
        depth_m: Their depth [m] (float64; NaN: no return), shape (N,).
        geom_id: Their geom ids (-1: none), shape (N,).
        owner_of_geom: Person index per geom id, -1 for a geom that is not a human's, (ngeom,).
        rays_cam: Pixel rays ``(x_n, y_n, -1)`` of every pixel, shape (H * W, 3).

    Returns:
        Points ``z * ray`` in the camera frame [m] with z the depth rounded to float32 (as the
        frame stores it), shape (M, 3), in ascending pixel order; and each point's person (M,).
    """
    n = pixel_index.shape[0]
    keep = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        g = geom_id[i]
        if g >= 0 and owner_of_geom[g] >= 0 and np.isfinite(np.float32(depth_m[i])):
            keep[m] = i
            m += 1
    points = np.empty((m, 3))
    owner = np.empty(m, dtype=np.int64)
    for k in range(m):
        i = keep[k]
        z = np.float64(np.float32(depth_m[i]))
        p = pixel_index[i]
        points[k, 0] = rays_cam[p, 0] * z
        points[k, 1] = rays_cam[p, 1] * z
        points[k, 2] = rays_cam[p, 2] * z
        owner[k] = owner_of_geom[geom_id[i]]
    return points, owner

