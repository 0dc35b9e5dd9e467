"""Depth images as the recording stores them: uint16 millimetres, buffered until a flush.

``depth_mm_into`` converts one image [m] in a single compiled pass, straight into its slot of a
block of images (no float64 temporaries). ``DepthBlocks`` holds the images of one flush
interval; the recorder sends each block with one ``send_columns``.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from safety_sim.recording.poses import FloatArray

DEPTH_METER = 1000.0  # stored units per metre: uint16 millimetres (half the bytes of float32)
_MAX_MM = float(np.iinfo(np.uint16).max)
BLOCK_IMAGES = 8  # images per block (a 2 s flush holds ≈ 6 at 30 Hz with depth_every=10)

U16 = NDArray[np.uint16]


_OUT = numba.types.Array(numba.types.uint16, 1, "C")
_SIGNATURES = [  # compiled (or loaded from numba's cache) at import, not in a run's first frame;
    # writable arrays are accepted as read-only ones
    numba.void(numba.types.Array(dtype, 1, "C", readonly=True), _OUT)
    for dtype in (numba.types.float32, numba.types.float64)
]


@numba.njit(_SIGNATURES, cache=True, nogil=True)
def _to_mm(depth_m: FloatArray, out: U16) -> None:  # pragma: no cover - compiled
    for i in range(depth_m.size):
        mm = np.float64(depth_m[i]) * DEPTH_METER
        if not np.isfinite(mm) or mm <= 0.0:  # no return (nan, ±inf) or behind: 0
            out[i] = 0
        elif mm >= _MAX_MM:  # beyond 65.535 m: saturates
            out[i] = 65535
        else:
            out[i] = np.uint16(mm)  # truncated, as numpy's float → uint16 cast


def depth_mm_into(depth_m: FloatArray, out: U16) -> None:
    """Depth [m] (any shape, float32 or float64) → uint16 mm in ``out`` (its size, flat).

    No return (nan, ±inf) and negative depths are 0, beyond 65.535 m saturates, the rest is
    truncated, as numpy's float → uint16 cast (``tests/test_recording_buffers.py``).
    """
    d = np.ascontiguousarray(depth_m).reshape(-1)
    if d.dtype != np.float32:
        d = d.astype(np.float64, copy=False)
    if out.shape != d.shape:
        raise ValueError(f"depth_mm_into: {d.size} pixels into a buffer of {out.size}")
    _to_mm(d, out)


class DepthBlock(NamedTuple):
    """Up to ``BLOCK_IMAGES`` images of one size: ``images[:len(times_s)]`` are filled."""

    width: int
    height: int
    images: U16  # (BLOCK_IMAGES, height * width)
    times_s: list[float]


class DepthBlocks:
    """Depth images [mm] waiting for the next flush, in blocks of ``BLOCK_IMAGES``.

    A block is never written again once taken (``take``): rerun's columns wrap its memory
    without a copy and may still be reading it while the next images come in.
    """

    def __init__(self) -> None:
        self._blocks: list[DepthBlock] = []

    def add(self, t_s: float, depth_m: FloatArray) -> None:
        height, width = depth_m.shape[:2]
        last = self._blocks[-1] if self._blocks else None
        if (
            last is None
            or len(last.times_s) == len(last.images)
            or (last.width, last.height) != (width, height)
        ):
            images = np.empty((BLOCK_IMAGES, height * width), dtype=np.uint16)
            last = DepthBlock(int(width), int(height), images, [])
            self._blocks.append(last)
        depth_mm_into(depth_m, last.images[len(last.times_s)])
        last.times_s.append(t_s)

    def take(self) -> list[DepthBlock]:
        blocks, self._blocks = self._blocks, []
        return blocks

    def __len__(self) -> int:
        return sum(len(b.times_s) for b in self._blocks)
