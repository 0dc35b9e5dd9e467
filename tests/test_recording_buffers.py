"""What the recorder buffers between flushes (depth images as uint16 mm, point rows, outlines)
holds the values the previous per-frame path stored, and the file reads them back equal."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from safety_sim.recording import RerunRecorder, columns, paths
from safety_sim.recording.depth import (
    BLOCK_IMAGES,
    DEPTH_METER,
    DepthBlocks,
    depth_mm_into,
)
from safety_sim.recording.points import PointRows
from safety_sim.recording.recorder import _closed_outlines
from safety_sim.recording.static_scene import FLOOR_Z_M
from safety_sim.records import FrameRecord

RNG = np.random.default_rng(11)


def depth_mm_reference(depth_m: np.ndarray) -> np.ndarray:
    """The conversion in numpy (the recorder's previous one): no return (nan, ±inf) and
    negative depths are 0, beyond 65.535 m saturates, the rest is truncated."""
    mm = np.multiply(depth_m, DEPTH_METER, dtype=np.float64)
    mm[~np.isfinite(mm)] = 0.0
    np.clip(mm, 0.0, float(np.iinfo(np.uint16).max), out=mm)
    return mm.astype(np.uint16)


def _depth_image(shape: tuple[int, int], dtype: type = np.float32) -> np.ndarray:
    """Depths [m] with every edge case: no return, ±inf, behind, beyond 65.535 m, and exact
    millimetres (whose float32 value may sit just below the integer)."""
    d = RNG.uniform(-1.0, 70.0, shape).astype(dtype)
    d[RNG.random(shape) < 0.3] = np.nan
    flat = d.reshape(-1)
    flat[:6] = [np.inf, -np.inf, 65.535, 65.5349, 0.0, -0.0]
    mm = np.arange(1, min(flat.size - 6, 70000) + 1)
    flat[6 : 6 + mm.size] = (mm / 1000.0).astype(dtype)
    return d


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("writeable", [True, False])
def test_depth_kernel_equals_the_numpy_conversion(dtype: type, writeable: bool) -> None:
    depth = _depth_image((424, 512), dtype)
    depth.flags.writeable = writeable
    out = np.full(depth.size, 7, dtype=np.uint16)
    depth_mm_into(depth, out)
    expected = depth_mm_reference(depth).reshape(-1)
    np.testing.assert_array_equal(out, expected)
    assert out[0] == 0 and out[1] == 0 and out[2] == 65535  # inf, -inf: no return; saturated
    with pytest.raises(ValueError, match="pixels"):
        depth_mm_into(depth, out[:-1])


def test_depth_blocks_split_by_size_and_count() -> None:
    blocks = DepthBlocks()
    images = [_depth_image((4, 5)) for _ in range(BLOCK_IMAGES + 1)] + [_depth_image((2, 3))]
    for k, image in enumerate(images):
        blocks.add(k * 0.1, image)
    assert len(blocks) == len(images)
    taken = blocks.take()
    assert len(blocks) == 0
    assert [len(b.times_s) for b in taken] == [BLOCK_IMAGES, 1, 1]
    assert [(b.width, b.height) for b in taken] == [(5, 4), (5, 4), (3, 2)]
    got = [img for b in taken for img in b.images[: len(b.times_s)]]
    for image, stored in zip(images, got, strict=True):
        np.testing.assert_array_equal(stored, depth_mm_reference(image).reshape(-1))


def test_depth_columns_match_rerun() -> None:
    images = np.stack([depth_mm_reference(_depth_image((3, 4))).reshape(-1) for _ in range(2)])
    ours = columns.depth_images(images, 4, 3, DEPTH_METER)
    one = rr.DepthImage(images[0].reshape(3, 4), meter=DEPTH_METER)
    theirs = rr.DepthImage.columns(
        buffer=[images[0].view(np.uint8), images[1].view(np.uint8)],
        format=pa.concat_arrays([one.format.as_arrow_array()] * 2),
        meter=[DEPTH_METER] * 2,
    )
    assert [c.component_descriptor() for c in ours] == [c.component_descriptor() for c in theirs]
    for a, b in zip(ours, theirs, strict=True):
        assert a.as_arrow_array().equals(b.as_arrow_array())


def _depth_rows(path: Path) -> list[tuple[int, np.ndarray, dict, float]]:
    """(time [ns], uint16 image, format, meter) of every DepthImage row, by time."""
    rows = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != "/" + paths.CAMERA or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "DepthImage:buffer" not in batch.schema.names:
            continue
        times = batch.column(paths.TIMELINE).cast("int64").to_pylist()
        buffers = batch.column("DepthImage:buffer")
        formats = batch.column("DepthImage:format").to_pylist()
        meters = batch.column("DepthImage:meter").to_pylist()
        for t, buf, fmt, meter in zip(times, buffers, formats, meters, strict=True):
            image = buf.values.flatten().to_numpy(zero_copy_only=False).view(np.uint16)
            rows.append((t, image, fmt[0], meter[0]))
    return sorted(rows, key=lambda r: r[0])


def test_depth_images_read_back_equal(tmp_path: Path) -> None:
    """Every depth_every-th depth frame, over several flushes and blocks, reads back as the
    uint16 mm image of that frame, at its time, with the uint16 format and meter."""
    path = tmp_path / "depth.rrd"
    shape = (6, 7)
    frames = [
        FrameRecord(
            k / 30,
            np.zeros((0, 3)),
            np.zeros((0, 4)),
            depth_frame=SimpleNamespace(depth_m=_depth_image(shape)),
        )
        for k in range(60)
    ]
    with RerunRecorder(path, depth_every=3, flush_interval_s=0.5) as rec:
        for k, f in enumerate(frames):
            rec.on_frame(f)
            if k % 10 == 9:
                rec.flush()
    rows = _depth_rows(path)
    logged = frames[::3]
    assert len(rows) == len(logged) == 20
    for (t_ns, image, fmt, meter), f in zip(rows, logged, strict=True):
        assert t_ns == round(f.t_s * 1e9)
        np.testing.assert_array_equal(image, depth_mm_reference(f.depth_frame.depth_m).reshape(-1))
        assert (fmt["width"], fmt["height"]) == (shape[1], shape[0])
        assert meter == DEPTH_METER


def test_point_rows_hold_every_nth_point_as_float32() -> None:
    rows = PointRows(4)  # grows while filled
    a, b = RNG.normal(size=(10, 3)), RNG.normal(size=(7, 3)).astype(np.float32)
    b.flags.writeable = False
    strided = RNG.normal(size=(9, 6))[:, ::2]  # not contiguous
    for pts, stride in ((a, 4), (None, 4), (b, 1), (np.zeros((0, 3)), 2), (strided, 2)):
        rows.add(pts, stride)
    assert rows.lengths == [3, 0, 7, 0, 5]
    expected = np.concatenate([a[::4], b, strided[::2]]).astype(np.float32)
    np.testing.assert_array_equal(rows.points(), expected)
    assert rows.present and rows.capacity >= 15
    assert not PointRows(8).present


def test_outlines_are_closed_whatever_their_sizes() -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    closed = np.vstack([square, square[:1]])
    tri = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    cases = [
        [square, None, square * 2],  # all open, a frame without one
        [closed, closed],  # already closed
        [square, closed[:4], closed],  # open and closed mixed
        [square, tri],  # several sizes
        [None],
    ]
    for outlines in cases:
        pts, lengths = _closed_outlines(outlines)
        expected = [
            np.vstack([o, o[:1]]) if (o[0] != o[-1]).any() else o for o in outlines if o is not None
        ]
        assert lengths == [len(e) for e in expected]
        want = np.concatenate(expected) if expected else np.zeros((0, 2))
        np.testing.assert_array_equal(pts[:, :2], want)
        assert (pts[:, 2] == FLOOR_Z_M).all()
