"""Point rows (one row of 3D points per frame) buffered until a flush, as rerun stores them.

Every ``stride``-th point of a frame is cast to float32 straight into one buffer per flush, in
one compiled pass over the frame's array, so the flush sends the buffer as it is instead of
concatenating a copy per frame.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from safety_sim.recording.poses import FloatArray

F32 = NDArray[np.float32]

_OUT = numba.types.Array(numba.types.float32, 2, "C")
_SIGNATURES = [  # compiled (or loaded from numba's cache) at import, not in a run's first frame;
    # writable arrays are accepted as read-only ones
    numba.intp(numba.types.Array(dtype, 2, "A", readonly=True), numba.intp, _OUT, numba.intp)
    for dtype in (numba.types.float64, numba.types.float32)
]


@numba.njit(_SIGNATURES, cache=True, nogil=True)
def _every_into(points: FloatArray, stride: int, out: F32, start: int) -> int:  # pragma: no cover
    m = (points.shape[0] + stride - 1) // stride
    for i in range(m):
        for j in range(3):
            out[start + i, j] = np.float32(points[i * stride, j])  # round to nearest, as astype
    return m


class PointRows:
    """Rows of 3D points, one per frame, stacked as float32 as they come.

    A new buffer per flush (``PointRows(previous.capacity)``): rerun's columns wrap the last
    one without a copy and may still be reading it.
    """

    __slots__ = ("_buf", "lengths", "n", "present")

    def __init__(self, capacity: int) -> None:
        self._buf = np.empty((capacity, 3), dtype=np.float32)  # pages are touched as filled
        self.lengths: list[int] = []
        self.n = 0
        self.present = False  # some row had points (or an empty array), not only None

    def add(self, points_m: FloatArray | None, stride: int) -> None:
        """Append a row: every ``stride``-th of ``points_m`` (N, 3), or an empty row for None."""
        if points_m is None:
            self.lengths.append(0)
            return
        pts = np.asarray(points_m).reshape(-1, 3)
        if pts.dtype not in (np.float64, np.float32):
            pts = pts.astype(np.float64)
        m = (len(pts) + stride - 1) // stride
        n = self.n
        if n + m > len(self._buf):
            grown = np.empty((max(2 * len(self._buf), n + m), 3), dtype=np.float32)
            grown[:n] = self._buf[:n]
            self._buf = grown
        _every_into(pts, stride, self._buf, n)
        self.n = n + m
        self.lengths.append(m)
        self.present = True

    def points(self) -> F32:
        """All rows' points (n, 3), row after row."""
        return self._buf[: self.n]

    @property
    def capacity(self) -> int:
        return len(self._buf)
