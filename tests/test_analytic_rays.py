"""Analytic primitive rays against MuJoCo: single primitives (mju_rayGeom) and whole scenes
(mj_multiRay, with its geom filters and cutoff rule)."""

from __future__ import annotations

import functools

import mujoco
import numpy as np
import pytest

from safety_sim.sensing.analytic_rays import (
    PRIMITIVE_TYPES,
    PrimitiveRayScene,
    pixel_grid,
    ray_primitive,
)
from safety_sim.sensing.depth_camera import (
    CameraIntrinsics,
    camera_pose,
    max_ray_length_m,
    pixel_rays_camera,
    sphere_pixel_bounds,
    world_rays,
)

G = mujoco.mjtGeom


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
    return mat


def _mujoco_hits(pos, mat, size, pnt, vec, geom_type) -> np.ndarray:
    t = np.array([mujoco.mju_rayGeom(pos, mat, size, pnt, v, geom_type) for v in vec])
    return np.where(t >= 0.0, t, np.nan)


def _outside(geom_type: int, pnt: np.ndarray, pos, mat, size) -> bool:
    local = mat.reshape(3, 3).T @ (pnt - pos)
    if geom_type == int(G.mjGEOM_SPHERE):
        return np.linalg.norm(local) > size[0] + 1e-3
    if geom_type == int(G.mjGEOM_CAPSULE):
        z = np.clip(local[2], -size[1], size[1])
        return np.linalg.norm(local - [0.0, 0.0, z]) > size[0] + 1e-3
    if geom_type == int(G.mjGEOM_BOX):
        return bool(np.any(np.abs(local) > size + 1e-3))
    return True


@pytest.mark.parametrize("geom_type", PRIMITIVE_TYPES)
def test_primitive_hits_match_mju_ray_geom(geom_type):
    rng = np.random.default_rng(geom_type)
    n_hit = 0
    for trial in range(12):
        pos = rng.uniform(-1.0, 1.0, 3)
        mat = _random_rotation(rng)
        if geom_type == int(G.mjGEOM_PLANE):  # finite and (size 0) infinite planes
            size = np.array([*(rng.uniform(0.2, 2.0, 2) if trial % 3 else (0.0, 0.0)), 0.1])
        elif geom_type == int(G.mjGEOM_BOX):
            size = rng.uniform(0.05, 0.8, 3)
        else:
            half = rng.uniform(0.0, 0.6) if geom_type == int(G.mjGEOM_CAPSULE) else 0.0
            size = np.array([rng.uniform(0.03, 0.4), half, 0.0])
        extent = {
            int(G.mjGEOM_PLANE): max(float(np.max(size[:2])), 1.0),
            int(G.mjGEOM_BOX): float(np.max(size)),
        }.get(geom_type, float(size[0] + size[1]))
        pnt = pos + rng.normal(size=3) * 2.0
        while not _outside(geom_type, pnt, pos, mat, size):
            pnt = pos + rng.normal(size=3) * 2.0
        normal = mat.reshape(3, 3)[:, 2]
        if geom_type == int(G.mjGEOM_PLANE) and trial % 4 and (pnt - pos) @ normal < 0.0:
            pnt -= 2.0 * ((pnt - pos) @ normal) * normal  # mostly in front of the one-sided plane
        # Rays aimed around the geom (many hits, many near misses), some anywhere; unnormalised.
        target = pos + rng.normal(size=(400, 3)) * 0.7 * extent
        vec = (target - pnt) * rng.uniform(0.3, 3.0, (400, 1))
        vec[:80] = rng.normal(size=(80, 3))
        ours = ray_primitive(pnt, vec, pos, mat, size, geom_type)
        ref = _mujoco_hits(pos, mat, size, pnt, vec, geom_type)
        np.testing.assert_array_equal(np.isnan(ours), np.isnan(ref))
        hit = ~np.isnan(ref)
        np.testing.assert_allclose(ours[hit], ref[hit], rtol=1e-11, atol=1e-12)
        n_hit += int(hit.sum())
    assert n_hit > 1000


def test_capsule_rays_along_the_axis_and_from_inside_the_cylinder():
    # The camera inside the infinite cylinder (beyond an end), rays nearly along the axis.
    pos, size = np.zeros(3), np.array([0.1, 0.3, 0.0])
    mat = np.eye(3).ravel()
    pnt = np.array([0.02, -0.01, 1.5])
    rng = np.random.default_rng(4)
    vec = np.column_stack([rng.normal(0.0, 0.05, 300), rng.normal(0.0, 0.05, 300), -np.ones(300)])
    vec[0] = (0.0, 0.0, -1.0)  # exactly along the axis
    vec[1] = (1e-9, 0.0, -1.0)
    ours = ray_primitive(pnt, vec, pos, mat, size, int(G.mjGEOM_CAPSULE))
    ref = _mujoco_hits(pos, mat, size, pnt, vec, int(G.mjGEOM_CAPSULE))
    np.testing.assert_array_equal(np.isnan(ours), np.isnan(ref))
    assert (~np.isnan(ref)).sum() > 100
    np.testing.assert_allclose(ours, ref, rtol=1e-11, equal_nan=True)


# ---------------------------------------------------------------------------- whole scenes

_SCENE = """
<mujoco>
  <asset><material name="ghost" rgba="1 1 1 0"/></asset>
  <worldbody>
    <body name="mount" pos="-1.2 -0.4 1.6" quat="{quat}">
      <camera name="cam"/>
      <geom name="on_camera" type="sphere" size="0.05" pos="0 0 -0.3"/>
    </body>
    <geom name="floor" type="plane" size="3 2.5 0.1"/>
    <geom name="crate" type="box" pos="0.6 0.5 0.3" size="0.2 0.3 0.3" euler="0 0 25"/>
    <geom name="far_world_box" type="box" pos="9 0.6 1.2" size="0.5 0.5 0.5"/>
    <geom name="ghost_box" type="box" pos="0.3 -0.5 0.3" size="0.2 0.2 0.3" material="ghost"/>
    <geom name="hidden_group" type="box" pos="0.8 -0.2 0.2" size="0.2 0.2 0.2" group="2"/>
    <body name="a" mocap="true" pos="0.5 0 0.9">
      <geom name="cap_a" type="capsule" size="0.12 0.3" contype="0" conaffinity="0"/>
      <geom name="ball_a" type="sphere" size="0.1" pos="0 0.2 0.4" contype="0" conaffinity="0"/>
    </body>
    <body name="b" mocap="true" pos="0.9 -0.3 0.7">
      <geom name="cap_b" type="capsule" size="0.08 0.25" euler="70 10 0"/>
      <geom name="box_b" type="box" size="0.1 0.15 0.05" pos="0 0 0.35"/>
    </body>
    <body name="far" mocap="true" pos="8 -0.5 1.0">
      <geom name="far_capsule" type="capsule" size="0.4 0.6" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>"""


def _look_at(pos, target) -> str:
    fwd = np.asarray(target, float) - pos
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([right, up, -fwd]).ravel())
    return " ".join(f"{q:.17g}" for q in quat)


@pytest.fixture(scope="module")
def scene():
    quat = _look_at(np.array([-1.2, -0.4, 1.6]), (0.8, 0.0, 0.7))
    model = mujoco.MjModel.from_xml_string(_SCENE.format(quat=quat))
    return model


def _multiray(model, data, pos, vec, geomgroup, body_exclude, cutoff):
    n = vec.shape[0]
    geom = np.zeros(n, dtype=np.int32)
    dist = np.zeros(n)
    group = np.asarray(geomgroup, dtype=np.uint8)
    mujoco.mj_multiRay(
        model, data, pos, vec.ravel(), group, 1, body_exclude, geom, dist, None, n, cutoff
    )
    return np.where(dist >= 0.0, dist, np.inf), geom


def test_scene_nearest_hits_match_mj_multiray(scene):
    model = scene
    data = mujoco.MjData(model)
    intr = CameraIntrinsics().scaled(120, 100)
    geomgroup = (1, 1, 0, 1, 0, 0)
    camera_body = int(model.cam_bodyid[0])
    prim = PrimitiveRayScene(model, geomgroup, camera_body)
    name = {model.geom(g).name for g in prim.primitive_geoms}
    assert "ghost_box" not in name and "hidden_group" not in name and "on_camera" not in name
    assert prim.other_geoms.size == 0
    grid = pixel_grid(intr.width_px, intr.height_px, intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px)
    project = functools.partial(sphere_pixel_bounds, intrinsics=intr, inflate_px=1)
    cutoff = max_ray_length_m(intr)
    rect = (0, intr.height_px, 0, intr.width_px)
    rng = np.random.default_rng(17)
    seen = set()
    for trial in range(8):
        if trial:  # random poses of the two near mocap bodies
            for b in (0, 1):
                data.mocap_pos[b] = rng.uniform([0.0, -0.8, 0.3], [1.5, 0.8, 1.3])
                q = rng.normal(size=4)
                data.mocap_quat[b] = q / np.linalg.norm(q)
        mujoco.mj_kinematics(model, data)
        pos, rot = camera_pose(model, data, 0)
        vec = world_rays(pixel_rays_camera(intr), rot)
        hits = prim.nearest_hits(data, pos, rot, grid, rect, project, cutoff)
        ref_dist, ref_geom = _multiray(model, data, pos, vec, geomgroup, camera_body, cutoff)
        np.testing.assert_array_equal(hits.geom_id.ravel(), ref_geom)
        d = hits.dist.ravel()
        np.testing.assert_array_equal(np.isinf(d), np.isinf(ref_dist))
        ok = np.isfinite(ref_dist)
        np.testing.assert_allclose(d[ok], ref_dist[ok], rtol=1e-11)
        assert hits.fallback_geoms.size == 0 and not hits.cast_mask.any()
        seen |= {model.geom(g).name for g in np.unique(ref_geom[ref_geom >= 0])}
    # Every kind was seen; the far box of the (BVH-holding) world body is dropped by the cutoff,
    # the far capsule of a body without BVH is not (its hits lie beyond the cutoff).
    assert {"floor", "crate", "cap_a", "ball_a", "cap_b", "box_b", "far_capsule"} <= seen
    assert "far_world_box" not in seen
    assert model.body_bvhadr[model.body("far").id] == -1 and model.body_bvhadr[0] != -1


def test_camera_inside_a_primitive_is_left_to_mujoco(scene):
    model = scene
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    pos, rot = camera_pose(model, data, 0)
    data.mocap_pos[0] = pos + rot[:, 2] * 0.05  # capsule a around the camera
    mujoco.mj_kinematics(model, data)
    intr = CameraIntrinsics().scaled(40, 33)
    prim = PrimitiveRayScene(model, (1, 1, 0, 1, 0, 0), int(model.cam_bodyid[0]))
    grid = pixel_grid(intr.width_px, intr.height_px, intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px)
    project = functools.partial(sphere_pixel_bounds, intrinsics=intr, inflate_px=1)
    hits = prim.nearest_hits(data, pos, rot, grid, (0, 33, 0, 40), project, 10.0)
    assert model.geom("cap_a").id in hits.fallback_geoms
    assert hits.cast_mask.all()  # the capsule's box holds the camera: every ray may hit it
