"""Component columns for ``send_columns`` built straight from numpy arrays.

rerun's archetype helpers (``rr.Scalars.columns``, ``rr.Transform3D.columns``,
``rr.LineStrips3D.columns``, ...) validate and convert their input field by field, and line strips
one strip at a time: 0.1-0.5 ms per call on this machine, as much again as sending the chunk.
These functions build the same arrow layout in a few vectorised numpy operations and wrap it in
the public ``rr.ComponentColumn`` (via ``rr.AnyBatchValue``, which takes an arrow array as is). The
arrow types are taken from rerun's own converters once, so a rerun upgrade that changes them
changes them here too; ``tests/test_recording_columns.py`` compares both paths element by element.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
import pyarrow as pa
import rerun as rr
from numpy.typing import NDArray

from safety_sim.recording import paths
from safety_sim.recording.poses import FloatArray

IntArray = NDArray[np.int32]

# Element types as rerun's converters produce them (e.g. fixed_size_list<float not null>[3]).
_VEC3 = rr.components.Position3DBatch(np.zeros((1, 3))).as_arrow_array().type
_QUAT = rr.components.RotationQuatBatch([rr.Quaternion(xyzw=[0, 0, 0, 1])]).as_arrow_array().type
_STRIP = rr.components.LineStrip3DBatch([np.zeros((2, 3))]).as_arrow_array().type
_BLOB = rr.components.ImageBufferBatch(np.zeros(1, dtype=np.uint8)).as_arrow_array().type

_SCALARS = rr.Scalars.descriptor_scalars()
_TRANSLATION = rr.Transform3D.descriptor_translation()
_QUATERNION = rr.Transform3D.descriptor_quaternion()
_POSITIONS = rr.Points3D.descriptor_positions()
_STRIPS = rr.LineStrips3D.descriptor_strips()
_DEPTH_BUFFER = rr.DepthImage.descriptor_buffer()
_DEPTH_FORMAT = rr.DepthImage.descriptor_format()
_DEPTH_METER = rr.DepthImage.descriptor_meter()


def _column(
    descriptor: rr.ComponentDescriptor, array: pa.Array, offsets: IntArray | None = None
) -> rr.ComponentColumn:
    """Column of ``array`` as it is (``rr.AnyBatchValue`` passes an arrow array through): row
    ``i`` is ``array[offsets[i]:offsets[i + 1]]``, one element per row without ``offsets``."""
    if offsets is None:
        offsets = np.arange(len(array) + 1, dtype=np.int32)
    return rr.ComponentColumn(descriptor, rr.AnyBatchValue(descriptor, array), offsets=offsets)


def offsets(lengths: Sequence[int] | NDArray[np.integer]) -> IntArray:
    """Row offsets (leading 0) from row lengths, as int32 for arrow list arrays."""
    out = np.zeros(len(lengths) + 1, dtype=np.int32)
    np.cumsum(lengths, out=out[1:])
    return out


def _fixed(values: NDArray[np.floating], type_: pa.DataType) -> pa.Array:
    flat = np.ascontiguousarray(values, dtype=np.float32).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat), type=type_)


def time_column(t_s: Sequence[float] | FloatArray) -> rr.TimeColumn:
    """``sim_time`` column from seconds, rounded to whole nanoseconds (0.003 s is 3 000 000 ns)."""
    ns = np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
    return rr.TimeColumn(paths.TIMELINE, duration=ns.astype("timedelta64[ns]"))


def scalars(values: FloatArray) -> rr.ComponentColumn:
    """``Scalars`` column: shape (n,) gives one scalar per row, (n, k) gives k (k lines)."""
    v = np.ascontiguousarray(values, dtype=np.float64)
    width = 1 if v.ndim == 1 else v.shape[1]
    return _column(
        _SCALARS, pa.array(v.reshape(-1)), np.arange(0, v.size + 1, width, dtype=np.int32)
    )


def points(positions_m: NDArray[np.floating], row_offsets: IntArray) -> rr.ComponentColumn:
    """``Points3D`` positions: all rows' points (N, 3) stacked, row ``i`` is ``[o[i]:o[i+1]]``."""
    return _column(_POSITIONS, _fixed(positions_m, _VEC3), row_offsets)


def strips(
    points_m: FloatArray, strip_offsets: IntArray, row_offsets: IntArray | None = None
) -> rr.ComponentColumn:
    """``LineStrips3D`` strips: all strips' points (N, 3) stacked.

    Strip ``s`` is ``points_m[strip_offsets[s]:strip_offsets[s + 1]]``; row ``i`` holds strips
    ``row_offsets[i]:row_offsets[i + 1]`` (an empty row clears the previous strips; default:
    one strip per row).
    """
    inner = pa.ListArray.from_arrays(pa.array(strip_offsets), _fixed(points_m, _VEC3), type=_STRIP)
    return _column(_STRIPS, inner, row_offsets)


def body_transforms(
    translation_m: FloatArray, quat_xyzw: FloatArray
) -> list[list[rr.ComponentColumn]]:
    """``Transform3D`` translation and quaternion columns, one transform per row, of several
    bodies at once: translations (n_bodies, n, 3), quaternions (n_bodies, n, 4, x y z w); one
    float32 conversion and arrow array for all, sliced per body."""
    n_bodies, n = translation_m.shape[:2]
    p = _fixed(translation_m, _VEC3)
    q = _fixed(quat_xyzw, _QUAT)
    return [
        [_column(_TRANSLATION, p.slice(k * n, n)), _column(_QUATERNION, q.slice(k * n, n))]
        for k in range(n_bodies)
    ]


@functools.cache
def _depth_format(width: int, height: int) -> pa.Array:
    """rerun's ``ImageFormat`` of a (height, width) uint16 depth image, as one arrow struct."""
    fmt = rr.DepthImage(np.zeros((height, width), dtype=np.uint16)).format
    assert fmt is not None  # a DepthImage always has one
    return fmt.as_arrow_array()


def depth_images(
    images_mm: NDArray[np.uint16], width: int, height: int, meter: float
) -> list[rr.ComponentColumn]:
    """``DepthImage`` buffer, format and meter columns of ``k`` uint16 images (k, height * width),
    one image per row; the buffer wraps ``images_mm``'s memory (no copy)."""
    k = len(images_mm)
    flat = np.ascontiguousarray(images_mm).reshape(-1).view(np.uint8)
    blobs = pa.ListArray.from_arrays(
        pa.array(np.arange(k + 1, dtype=np.int32) * (2 * width * height)),
        pa.array(flat),
        type=_BLOB,
    )
    return [
        _column(_DEPTH_BUFFER, blobs),
        _column(_DEPTH_FORMAT, pa.concat_arrays([_depth_format(width, height)] * k)),
        _column(_DEPTH_METER, pa.array(np.full(k, meter, dtype=np.float32))),
    ]
