"""scene_kernels (PrimitiveRayScene.mask_hits) against nearest_hits + gather_mask, bit for bit."""

import functools

import mujoco
import numpy as np
import pytest

from safety_sim.sensing import kernels, scene_kernels
from safety_sim.sensing.analytic_rays import PrimitiveRayScene, half_open
from safety_sim.sensing.depth_camera import (
    CameraIntrinsics,
    RayCastDepthCamera,
    geom_pixel_rects,
    sphere_pixel_bounds,
)
from tests.test_sensing_kernels import ROBOT_REACHING, _posed


@pytest.fixture(scope="module")
def cell():
    from safety_sim.scene import build_scene

    return build_scene()


def _reference(cam, data, humans, inflate_px=1):
    """What _analytic_human_hits computes before the fallback cast, the reference path."""
    pos, rot = cam.pose(data)
    cam._world_rays(rot)
    scene = cam._primitives
    ids = np.concatenate([humans, scene.geoms])
    pads = np.concatenate([np.full(humans.size, inflate_px), np.ones(scene.geoms.size, int)])
    bounds = geom_pixel_rects(cam.model, data, ids, pos, rot, cam.intrinsics, pads)
    known = {
        g: half_open(b) for g, b in zip(scene.geoms.tolist(), bounds[humans.size :], strict=True)
    }
    box, in_box = scene_kernels.mask_box(bounds, humans.size)
    v0, v1, u0, u1 = box.tolist()
    sd, sg = cam._static_image(data, pos, rot)
    base = (sd[v0:v1, u0:u1], sg[v0:v1, u0:u1])
    project = functools.partial(sphere_pixel_bounds, intrinsics=cam.intrinsics, inflate_px=1)
    hits = scene.nearest_hits(
        data, pos, rot, cam._grid, (v0, v1, u0, u1), project, cam._caster.cutoff_m, base, known
    )
    gathered = kernels.gather_mask(
        in_box, (hits.dist, hits.geom_id, hits.cast_mask), box, cam.intrinsics.width_px
    )
    fused = scene.mask_hits(
        data, pos, rot, cam._grid_xy, box, cam._caster.cutoff_m, base, bounds[humans.size :], in_box
    )
    return gathered, hits.fallback_geoms, fused


def test_mask_box_is_the_union_of_the_rectangles():
    bounds = np.array([[3, 5, 2, 4], [4, 9, 3, 3], [1, 0, 1, 0], [0, 2, 7, 8]], dtype=np.int64)
    box, in_box = scene_kernels.mask_box(bounds, 3)  # the last row is not in the mask
    assert box.tolist() == [2, 5, 3, 10]
    expect = np.zeros((3, 7), dtype=bool)
    expect[0:3, 0:3] = True
    expect[1:2, 1:7] = True
    np.testing.assert_array_equal(in_box, expect)
    box, in_box = scene_kernels.mask_box(bounds[2:3], 1)
    assert box.tolist() == [0, 0, 0, 0] and in_box.shape == (0, 0)


def test_fused_set_up_equals_nearest_hits_in_the_cell(cell):
    humans = cell.index.human_geoms
    rng = np.random.default_rng(11)
    cases = [((0.9, 0.2), [0.0] * 7), ((0.75, 0.45), [0.6, 0.3, 0.0, -1.2, 0.0, 1.5, 0.0])]
    cases += [((1.1, -0.1), ROBOT_REACHING)]
    for _ in range(12):
        xy = tuple(rng.uniform([0.3, -1.2], [2.5, 1.2]))
        cases.append((xy, rng.uniform(-1.5, 1.5, 7).tolist()))
    n_cast = 0
    with RayCastDepthCamera(cell.model, cell.index.camera, CameraIntrinsics()) as cam:
        assert cam._primitives.fused
        for xy, qpos in cases:
            data = _posed(cell, xy, qpos)
            (pixels, dist, geom, cast), fallback, fused = _reference(cam, data, humans)
            np.testing.assert_array_equal(fused[0], pixels)
            np.testing.assert_array_equal(fused[1], dist)
            np.testing.assert_array_equal(fused[2], geom)
            np.testing.assert_array_equal(fused[3], cast)
            np.testing.assert_array_equal(fused[4], fallback)
            n_cast += cast.size
            a = cam.human_hits(data, humans)
            cam.fused = False
            b = cam.human_hits(data, humans)
            cam.fused = True
            for x, y in ((a.pixel_index, b.pixel_index), (a.dist_m, b.dist_m)):
                np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(a.geom_id, b.geom_id)
            assert a.n_cast == b.n_cast
    assert n_cast > 0  # some rays were left to mj_multiRay (the arm in front of the human)


def test_camera_inside_a_capsule_goes_to_the_fallback(cell):
    humans = cell.index.human_geoms
    data = _posed(cell, (0.9, 0.2), [0.0] * 7)
    with RayCastDepthCamera(cell.model, cell.index.camera, CameraIntrinsics()) as cam:
        pos, rot = cam.pose(data)
        mocap = cell.index.human_mocap["human_root"]
        data.mocap_pos[mocap] += pos - data.geom_xpos[humans[0]]  # a human geom on the camera
        mujoco.mj_kinematics(cell.model, data)
        (pixels, dist, geom, cast), fallback, fused = _reference(cam, data, humans)
        assert np.isin(humans, fallback).any()
        for x, y in zip(fused, (pixels, dist, geom, cast, fallback), strict=True):
            np.testing.assert_array_equal(x, y)


def test_scenes_with_boxes_or_planes_keep_the_reference_path():
    from tests.test_analytic_rays import _SCENE

    model = mujoco.MjModel.from_xml_string(_SCENE.format(quat="1 0 0 0"))
    scene = PrimitiveRayScene(model, (1, 1, 0, 1, 0, 0), int(model.cam_bodyid[0]))
    assert not scene.fused  # the floor and the boxes: nearest_hits
