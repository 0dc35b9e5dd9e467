"""Small pose helpers (numpy only): quaternion order, composition, outlines on the floor."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def xyzw(quat_wxyz: FloatArray) -> FloatArray:
    """MuJoCo (w, x, y, z) → rerun (x, y, z, w), shape (..., 4)."""
    return np.roll(np.asarray(quat_wxyz, dtype=float), -1, axis=-1)


def quat_mul_wxyz(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product a ⊗ b of (w, x, y, z) quaternions, broadcasting over leading axes."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_rotate_wxyz(q: FloatArray, v: FloatArray) -> FloatArray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4) in (w, x, y, z) order."""
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def compose(
    pos_m: FloatArray, quat_wxyz: FloatArray, local_pos_m: FloatArray, local_quat_wxyz: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """World pose of a frame given in a parent frame: (pos [m] (..., 3), quat wxyz (..., 4))."""
    return (
        np.asarray(pos_m) + quat_rotate_wxyz(quat_wxyz, local_pos_m),
        quat_mul_wxyz(quat_wxyz, local_quat_wxyz),
    )


def circle_xy(center_xy_m: FloatArray, radius_m: float, z_m: float, n: int = 128) -> FloatArray:
    """Closed polyline [m], shape (n + 1, 3), of a horizontal circle at height ``z_m``."""
    ang = np.linspace(0.0, 2.0 * np.pi, n + 1)
    c = np.asarray(center_xy_m, dtype=float)
    return np.column_stack(
        [c[0] + radius_m * np.cos(ang), c[1] + radius_m * np.sin(ang), np.full(n + 1, z_m)]
    )
