"""The human-only frame from its pixels' hits: the no-fault kernel path and the lazy image
against the numpy reference (_frame_from_hits_reference), bit for bit, same random draws."""

import dataclasses
import pickle

import numpy as np
import pytest

from safety_sim.sensing.depth_camera import (
    CameraIntrinsics,
    DepthFrame,
    PixelHits,
    SensorFaults,
    _frame_from_hits,
    _frame_from_hits_reference,
)
from safety_sim.sensing.ellipse import Ellipse2D, GeometryError

INTR = CameraIntrinsics().scaled(64, 53)


def _hits(rng: np.random.Generator) -> PixelHits:
    n = int(rng.integers(0, INTR.n_pixels))
    pixels = np.sort(rng.choice(INTR.n_pixels, size=n, replace=False)).astype(np.int64)
    dist = rng.uniform(0.2, 5.0, size=n)  # some outside the 0.5-4.5 m range
    dist[rng.random(n) < 0.1] = np.nan
    geom = rng.integers(0, 30, size=n).astype(np.int32)
    geom[np.isnan(dist)] = -1
    return PixelHits(pixels, dist, geom, int(rng.integers(0, 10)))


@pytest.mark.parametrize(
    "faults",
    [
        SensorFaults(),
        SensorFaults(frame_drop_prob=0.1, latency_jitter_s=0.003),  # no per-pixel draws
        SensorFaults(depth_noise_std_at_1m_m=0.004),
        SensorFaults(0.002, pixel_dropout_prob=0.3),
    ],
)
def test_frame_from_hits_equals_the_reference(faults):
    rng = np.random.default_rng(4)
    pos, rot = np.array([0.1, -2.0, 1.5]), np.eye(3)
    for _ in range(12):
        hits = _hits(rng)
        seed = int(rng.integers(1 << 30))
        rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
        frame_a, final_a = _frame_from_hits(INTR, 1.0, pos, rot, hits, rng_a, faults, 0.01)
        frame_b, final_b = _frame_from_hits_reference(
            INTR, 1.0, pos, rot, hits, rng_b, faults, 0.01
        )
        assert rng_a.random() == rng_b.random()  # the same numbers drawn
        np.testing.assert_array_equal(final_a.pixel_index, final_b.pixel_index)
        np.testing.assert_array_equal(final_a.dist_m, final_b.dist_m)
        np.testing.assert_array_equal(final_a.geom_id, final_b.geom_id)
        assert final_a.n_cast == final_b.n_cast
        assert "depth_m" not in frame_a.__dict__  # not filled until read
        np.testing.assert_array_equal(frame_a.depth_m, frame_b.depth_m)
        np.testing.assert_array_equal(frame_a.geom_id, frame_b.geom_id)
        for name in ("t_capture_s", "dropped", "latency_s", "intrinsics", "human_only"):
            assert getattr(frame_a, name) == getattr(frame_b, name)
        assert frame_a.depth_m.dtype == np.float32 and frame_a.geom_id.dtype == np.int32
        assert not frame_a.depth_m.flags.writeable and not final_a.dist_m.flags.writeable


def test_lazy_frame_pickles_and_replaces():
    hits = _hits(np.random.default_rng(1))
    frame, _ = _frame_from_hits(INTR, 0.5, np.zeros(3), np.eye(3), hits, None, SensorFaults(), 0.0)
    copy = pickle.loads(pickle.dumps(frame))
    np.testing.assert_array_equal(copy.depth_m, frame.depth_m)
    moved = dataclasses.replace(frame, t_capture_s=0.7)
    np.testing.assert_array_equal(moved.geom_id, frame.geom_id)
    assert isinstance(moved, DepthFrame) and moved.t_capture_s == 0.7
    with pytest.raises(AttributeError):
        _ = frame.no_such_field


def test_ellipse_from_checked_floats_equals_the_constructor():
    for args in [(0.1, -0.2, 0.5, 0.3, 4.0), (1.0, 2.0, 0.2, 0.2, -1.5707963267948966)]:
        fast = Ellipse2D._checked_floats(*args)
        ref = Ellipse2D(np.array(args[:2]), np.array(args[2:4]), args[4])
        assert fast == ref and fast.angle_rad == ref.angle_rad
        assert (fast._cos, fast._sin) == (ref._cos, ref._sin)
        assert not fast.center_m.flags.writeable and not fast.semi_axes_m.flags.writeable
    with pytest.raises(GeometryError):
        Ellipse2D._checked_floats(0.0, 0.0, 0.1, 0.2, 0.0)  # a < b
    with pytest.raises(GeometryError):
        Ellipse2D._checked_floats(0.0, float("nan"), 0.3, 0.2, 0.0)
