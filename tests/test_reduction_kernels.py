"""reduction_kernels: the kernels equal mask_hits' numpy reductions where probed, else numpy."""

import numpy as np
import pytest

from safety_sim.sensing import reduction_kernels as rk
from safety_sim.sensing.depth_camera import CameraIntrinsics, RayCastDepthCamera
from tests.test_sensing_kernels import ROBOT_REACHING, _posed


@pytest.fixture(scope="module")
def cell():
    from safety_sim.scene import build_scene

    return build_scene()


def _same(got, want):
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        assert a.shape == b.shape
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(np.signbit(a), np.signbit(b))


def test_kernels_equal_numpy_on_the_cells_poses_where_the_probe_agrees(cell):
    humans = cell.index.human_geoms
    with RayCastDepthCamera(cell.model, cell.index.camera, CameraIntrinsics()) as cam:
        scene = cam._primitives
        ids, others = scene._prim_consts[0], scene._other_consts[0]
        if not rk.kernels_match(ids.size, others.size):
            assert scene._camera_frame is rk.camera_frame_numpy
            pytest.skip("this host's numpy rounds otherwise: mask_hits keeps numpy")
        assert scene._camera_frame is rk.camera_frame and scene._row_sums is rk.row_sums
        rng = np.random.default_rng(5)
        for qpos in ([0.0] * 7, ROBOT_REACHING, rng.uniform(-1.5, 1.5, 7).tolist()):
            data = _posed(cell, tuple(rng.uniform([0.3, -1.2], [2.5, 1.2])), qpos)
            pos, rot = cam.pose(data)
            args = (data.geom_xpos, data.geom_xmat, ids, others, pos, rot)
            _same(rk.camera_frame(*args), rk.camera_frame_numpy(*args))
            assert humans.size > 0


def test_row_sums_equal_numpy_at_every_size_and_on_zeros():
    rng = np.random.default_rng(3)
    if not rk.kernels_match(30, 0):
        pytest.skip("this host's einsum sums in another order")
    for n in (0, 1, 2, 3, 7, 30):
        wev = rng.normal(size=(5, n, 3)) * rng.uniform(1e-4, 1e2, size=(5, n, 1))
        if n:
            wev[:, 0] = -0.0
        _same(rk.row_sums(wev), rk.row_sums_numpy(wev))


def test_probe_failure_selects_numpy_and_the_hits_are_the_same(monkeypatch, cell):
    humans = cell.index.human_geoms
    data = _posed(cell, (1.1, -0.1), ROBOT_REACHING)
    with RayCastDepthCamera(cell.model, cell.index.camera, CameraIntrinsics()) as cam:
        a = cam.human_hits(data, humans)
    monkeypatch.setattr(rk, "kernels_match", lambda n_ids, n_others: False)
    with RayCastDepthCamera(cell.model, cell.index.camera, CameraIntrinsics()) as cam:
        assert cam._primitives.fused
        assert cam._primitives._camera_frame is rk.camera_frame_numpy
        assert cam._primitives._row_sums is rk.row_sums_numpy
        b = cam.human_hits(data, humans)
    np.testing.assert_array_equal(a.pixel_index, b.pixel_index)
    np.testing.assert_array_equal(a.dist_m, b.dist_m)
    np.testing.assert_array_equal(a.geom_id, b.geom_id)
    assert a.n_cast == b.n_cast
