"""Simulated depth camera: geometry, range limits, human-only capture, faults, classification."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from safety_sim.errors import ResourceError, ScenarioError
from safety_sim.sensing.depth_camera import (
    HUMAN_CAPTURE_METHODS,
    CameraIntrinsics,
    GLDepthCamera,
    RayCastDepthCamera,
    SensorFaults,
    camera_pose,
    geom_pixel_mask,
    pixel_rays_camera,
    sphere_pixel_bounds,
)
from safety_sim.sensing.point_cloud import (
    BackgroundSubtractor,
    RobotSelfFilter,
    classify_human,
    classify_human_mask,
    deproject,
    human_label_mask,
    human_points,
    score_classification,
)

LOW = CameraIntrinsics().scaled(64, 53)


def _look_at_quat(pos, target) -> str:
    """MJCF quat of a camera at ``pos`` looking at ``target`` (z up)."""
    pos, target = np.asarray(pos, float), np.asarray(target, float)
    fwd = (target - pos) / np.linalg.norm(target - pos)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([right, up, -fwd]).flatten())
    return " ".join(f"{q:.17g}" for q in quat)


def _inline(
    world: str, cam_pos=(0.0, 0.0, 2.0), target=None
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """Model with a camera on its own body plus ``world`` MJCF; kinematics done."""
    target = target if target is not None else (cam_pos[0], cam_pos[1], cam_pos[2] - 1.0)
    pos, quat = " ".join(map(str, cam_pos)), _look_at_quat(cam_pos, target)
    xml = f"""
    <mujoco>
      <worldbody>
        <body name="mount" pos="{pos}" quat="{quat}">
          <camera name="cam"/>
        </body>
        {world}
      </worldbody>
    </mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return model, data


def _place_human(scene, data: mujoco.MjData, x: float, y: float) -> None:
    """Move every human mocap body so the root stands at (x, y)."""
    root = scene.index.human_mocap["human_root"]
    model = scene.model
    for b in np.flatnonzero(model.body_mocapid >= 0):  # back to the modelled stance, then shift
        data.mocap_pos[model.body_mocapid[b]] = model.body_pos[b]
    delta = np.array([x, y, 0.0]) - data.mocap_pos[root]
    delta[2] = 0.0
    data.mocap_pos[:] += delta


@pytest.fixture(scope="module")
def cell():
    from safety_sim.scene import build_scene

    return build_scene()


@pytest.fixture(scope="module")
def full_res_camera(cell):
    with RayCastDepthCamera(cell.model, cell.index.camera, CameraIntrinsics(), n_threads=2) as cam:
        yield cam


# ---------------------------------------------------------------------------------- intrinsics


def test_intrinsics_defaults_and_rays():
    intr = CameraIntrinsics()
    assert (intr.width_px, intr.height_px) == (512, 424)
    assert (intr.min_range_m, intr.max_range_m, intr.rate_hz) == (0.5, 4.5, 30.0)
    rays = pixel_rays_camera(intr).reshape(424, 512, 3)
    assert np.all(rays[..., 2] == -1.0)
    # Image edges (pixel borders, not centres) sit at the half field of view.
    half_x = np.degrees(np.arctan(rays[0, -1, 0] + 0.5 / intr.fx_px))
    half_y = np.degrees(np.arctan(rays[0, 0, 1] + 0.5 / intr.fy_px))
    assert half_x == pytest.approx(35.3) and half_y == pytest.approx(30.0)
    assert rays[0, 0, 0] < 0 < rays[0, 0, 1]  # top-left pixel: left (-x) and up (+y)
    assert pixel_rays_camera(intr) is pixel_rays_camera(CameraIntrinsics())  # computed once
    with pytest.raises(ScenarioError):
        CameraIntrinsics(min_range_m=5.0)
    with pytest.raises(ScenarioError):
        SensorFaults(pixel_dropout_prob=1.5)


# ---------------------------------------------------------------------------------- geometry


def test_depth_is_axial_distance_not_ray_length():
    model, data = _inline('<geom type="plane" size="10 10 0.1"/>', cam_pos=(0.1, 0.2, 2.0))
    frame = RayCastDepthCamera(model, 0, LOW, n_threads=1).capture(data)
    assert np.all(np.isfinite(frame.depth_m)) and frame.depth_m.dtype == np.float32
    np.testing.assert_allclose(frame.depth_m, 2.0, atol=1e-6)  # corners too: z, not |ray|
    assert np.all(frame.geom_id == 0)
    assert not frame.depth_m.flags.writeable and not frame.geom_id.flags.writeable


def test_camera_pose_matches_mj_forward(cell):
    data = mujoco.MjData(cell.model)
    mujoco.mj_forward(cell.model, data)
    pos, rot = camera_pose(cell.model, data, cell.index.camera)
    np.testing.assert_allclose(pos, data.cam_xpos[cell.index.camera], atol=1e-12)
    np.testing.assert_allclose(rot.ravel(), data.cam_xmat[cell.index.camera], atol=1e-12)


def test_plane_points_lie_on_the_plane():
    # A plane through p0 with normal n (tilted 30 deg about x, 20 deg about y).
    model, data = _inline(
        '<geom name="slab" type="plane" size="10 10 0.1" pos="0.3 -0.2 0.4" euler="30 20 0"/>',
        cam_pos=(-0.5, -1.5, 2.2),
        target=(0.3, -0.2, 0.4),
    )
    g = model.geom("slab").id
    frame = RayCastDepthCamera(model, 0, LOW, n_threads=2).capture(data)
    cloud = deproject(frame, LOW)
    assert len(cloud) > 0.5 * LOW.n_pixels and np.all(cloud.geom_id == g)
    normal = data.geom_xmat[g].reshape(3, 3)[:, 2]
    dist = (cloud.points_m - data.geom_xpos[g]) @ normal
    assert np.abs(dist).max() < 1e-3
    # Depth respects the range limits.
    z = frame.depth_m[np.isfinite(frame.depth_m)]
    assert z.min() >= LOW.min_range_m and z.max() <= LOW.max_range_m


def test_capsule_points_lie_on_its_surface():
    a, b, r = np.array([0.6, -0.3, 0.4]), np.array([0.9, 0.4, 1.3]), 0.12
    model, data = _inline(
        f'<geom name="cap" type="capsule" fromto="{" ".join(map(str, a))} {" ".join(map(str, b))}"'
        f' size="{r}"/><geom name="floor" type="plane" size="10 10 0.1"/>',
        cam_pos=(-0.8, -0.9, 1.8),
        target=(0.75, 0.05, 0.85),
    )
    g = model.geom("cap").id
    intr = CameraIntrinsics().scaled(128, 106)
    frame = RayCastDepthCamera(model, 0, intr, n_threads=2).capture(data)
    cloud = deproject(frame, intr)
    pts = cloud.points_m[cloud.geom_id == g]
    assert len(pts) > 100
    t = np.clip((pts - a) @ (b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    dist = np.linalg.norm(pts - (a + t[:, None] * (b - a)), axis=1) - r
    assert np.abs(dist).max() < 1e-3
    floor = cloud.points_m[cloud.geom_id == model.geom("floor").id]
    assert np.abs(floor[:, 2]).max() < 1e-3


def test_range_limits_give_nan():
    # Camera 2 m up, looking 60 deg below the horizon: the floor runs from ~2 m to far beyond 4.5.
    pos = np.array([0.0, 0.0, 2.0])
    target = pos + np.array([np.cos(np.radians(-35)), 0.0, np.sin(np.radians(-35))])
    world = (
        '<geom name="floor" type="plane" size="20 20 0.1"/>'
        '<body name="near" mocap="true"><geom name="ball" type="sphere" size="0.05"/></body>'
    )
    model, data = _inline(world, cam_pos=tuple(pos), target=tuple(target))
    # A small ball 0.3 m in front of the lens: nearer than the 0.5 m minimum.
    data.mocap_pos[0] = pos + 0.3 * (target - pos) / np.linalg.norm(target - pos)
    mujoco.mj_kinematics(model, data)
    cam = RayCastDepthCamera(model, 0, LOW, n_threads=1)
    frame = cam.capture(data)
    _, rot = cam.pose(data)
    rays = pixel_rays_camera(LOW) @ rot.T  # world directions with camera-z component -1
    with np.errstate(divide="ignore", invalid="ignore"):
        z_floor = np.where(rays[:, 2] < 0, -pos[2] / rays[:, 2], np.inf)  # axial depth of floor
    z_floor = z_floor.reshape(frame.depth_m.shape)
    ball = model.geom("ball").id
    # No pixel reports the near ball; pixels that see it (its geom is hit when range-free) are NaN.
    assert not np.any(frame.geom_id == ball)
    far = z_floor > LOW.max_range_m
    assert far.any() and (~far).any()
    assert np.all(np.isnan(frame.depth_m[far])) and np.all(frame.geom_id[far] == -1)
    ok = np.isfinite(frame.depth_m)
    np.testing.assert_allclose(frame.depth_m[ok], z_floor[ok], rtol=1e-6)
    # The ball does block some rays (those pixels are NaN, not floor).
    hidden = (~far) & ~ok
    assert hidden.sum() > 0
    # Everything beyond 4.5 m: all NaN from 5 m up; all too near from 0.3 m up.
    for height in (5.0, 0.3):
        m2, d2 = _inline('<geom type="plane" size="10 10 0.1"/>', cam_pos=(0.0, 0.0, height))
        f2 = RayCastDepthCamera(m2, 0, LOW, n_threads=1).capture(d2)
        assert np.all(np.isnan(f2.depth_m)) and np.all(f2.geom_id == -1)


def test_sphere_pixel_bounds_are_conservative_and_tight():
    rng = np.random.default_rng(3)
    intr = CameraIntrinsics().scaled(96, 80)
    rays = pixel_rays_camera(intr)
    unit = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    n_tight = 0
    for i in range(400):
        if i % 2:  # anywhere, also around or behind the camera (it looks along -z)
            c = rng.uniform([-3, -3, -4], [3, 3, 1.0])
        else:  # in the view cone
            depth = rng.uniform(1.0, 4.0)
            c = np.array([*rng.uniform(-0.6, 0.6, 2) * depth, -depth])
        r = rng.uniform(0.05, 1.5)
        proj = unit @ c  # a ray meets the ball iff its point nearest the centre is inside it
        hit = ((proj > 0) & (c @ c - proj**2 <= r * r)) | (c @ c <= r * r)
        u0, u1, v0, v1 = sphere_pixel_bounds(c[None], np.array([r]), intr, inflate_px=0)[0]
        rect = np.zeros((intr.height_px, intr.width_px), dtype=bool)
        if u0 <= u1 and v0 <= v1:
            rect[v0 : v1 + 1, u0 : u1 + 1] = True
        hit = hit.reshape(rect.shape)
        assert not np.any(hit & ~rect)
        vs, us = np.nonzero(hit)
        inside = hit.any() and us.min() > 0 and vs.min() > 0
        inside = inside and us.max() < intr.width_px - 1 and vs.max() < intr.height_px - 1
        if inside and -c[2] - r > 0.1:  # in front, image inside the frame: rectangle ~ bbox
            assert u0 >= us.min() - 2 and u1 <= us.max() + 2
            assert v0 >= vs.min() - 2 and v1 <= vs.max() + 2
            n_tight += 1
    assert n_tight > 40


def test_capsule_mask_covers_its_pixels_in_any_pose():
    world = '<body name="c" mocap="true"><geom name="cap" type="capsule" size="0.08 0.4"/></body>'
    model, data = _inline(world, cam_pos=(0.0, 0.0, 0.0), target=(1.0, 0.0, 0.0))
    cam = RayCastDepthCamera(model, 0, LOW, n_threads=1)
    rng = np.random.default_rng(7)
    g = model.geom("cap").id
    seen = 0
    for _ in range(60):
        data.mocap_pos[0] = rng.uniform([-0.5, -1.5, -1.5], [3.0, 1.5, 1.5])
        q = rng.normal(size=4)
        data.mocap_quat[0] = q / np.linalg.norm(q)
        mujoco.mj_kinematics(model, data)
        frame = cam.capture(data)
        mask = cam.human_mask(data, [g], inflate_px=0)
        hit = frame.geom_id == g
        assert not np.any(hit & ~mask)
        seen += int(hit.any())
    assert seen > 10


# ------------------------------------------------------------------- threads, cache, human-only


def test_threads_and_static_cache_are_bit_identical(cell):
    data = mujoco.MjData(cell.model)
    _place_human(cell, data, 1.2, 0.3)
    data.qpos[cell.index.robot_qpos_adr] = [0.4, 0.6, -0.2, -1.8, 0.1, 1.6, 0.3]
    mujoco.mj_kinematics(cell.model, data)
    intr = CameraIntrinsics().scaled(128, 106)
    ref = RayCastDepthCamera(cell.model, cell.index.camera, intr, n_threads=1, cache_static=False)
    f_ref = ref.capture(data)
    for n, cache in ((1, True), (2, False), (2, True), (3, True)):
        with RayCastDepthCamera(
            cell.model, cell.index.camera, intr, n_threads=n, cache_static=cache
        ) as cam:
            for _ in range(2):  # second frame: static hits come from the cache
                f = cam.capture(data)
                np.testing.assert_array_equal(f.depth_m, f_ref.depth_m)
                np.testing.assert_array_equal(f.geom_id, f_ref.geom_id)
    assert np.isin(f_ref.geom_id, cell.index.robot_collision_geoms).any()
    assert np.isin(f_ref.geom_id, cell.index.human_geoms).any()
    assert not np.isin(f_ref.geom_id, cell.index.robot_visual_geoms).any()


@pytest.mark.parametrize(
    ("human_xy", "qpos"),
    [
        ((1.5, 0.0), [0.0] * 7),
        ((2.4, -0.8), [0.3, -0.4, 0.0, -2.0, 0.0, 1.8, 0.0]),
        # Behind the robot as the camera sees it: the arm hides part of the body.
        ((0.75, 0.45), [0.6, 0.3, 0.0, -1.2, 0.0, 1.5, 0.0]),
        ((0.6, 0.4), [0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0]),
    ],
)
def test_human_only_capture_equals_full_frame(cell, full_res_camera, human_xy, qpos):
    model, index = cell.model, cell.index
    data = mujoco.MjData(model)
    _place_human(cell, data, *human_xy)
    data.qpos[index.robot_qpos_adr] = qpos
    mujoco.mj_kinematics(model, data)
    intr = CameraIntrinsics()  # full resolution: the one Kinect-size test
    cam = full_res_camera
    full = cam.capture(data)
    fast = cam.capture_human_points(data, index.human_geoms)
    assert fast.human_only and not full.human_only
    mask = cam.human_mask(data, index.human_geoms)
    labels = human_label_mask(full, index.human_geoms)
    assert labels.sum() > 500 and not np.any(labels & ~mask)
    np.testing.assert_array_equal(fast.depth_m[mask], full.depth_m[mask])
    np.testing.assert_array_equal(fast.geom_id[mask], full.geom_id[mask])
    assert np.all(np.isnan(fast.depth_m[~mask])) and np.all(fast.geom_id[~mask] == -1)
    p_full = human_points(deproject(full, intr), index.human_geoms)
    p_fast = human_points(deproject(fast, intr), index.human_geoms)
    np.testing.assert_array_equal(p_fast, p_full)
    if human_xy == (0.75, 0.45):
        # Partial occlusion: a human-only camera would see the human where the robot is in front.
        human_cam = RayCastDepthCamera(
            model, index.camera, intr, geomgroup=(0, 1, 0, 0, 0, 0), n_threads=2
        )
        unoccluded = np.isin(human_cam.capture(data).geom_id, index.human_geoms)
        occluded = unoccluded & np.isin(full.geom_id, index.robot_collision_geoms)
        assert occluded.sum() > 50 and labels.sum() > 50


# ------------------------------------------------------------ analytic vs ray-cast human capture

ROBOT_REACHING = [0.0, 0.7, 0.0, -1.3, 0.0, 2.0, 0.8]


def _reach_arms(scene, data: mujoco.MjData) -> None:
    """Both human arms stretched out along -x (towards the robot), from the shoulders."""
    mocap = scene.index.human_mocap
    quat = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]  # 90 deg about y: -z -> -x
    for side in ("l", "r"):
        upper, lower = mocap[f"human_upper_arm_{side}"], mocap[f"human_lower_arm_{side}"]
        data.mocap_quat[upper] = data.mocap_quat[lower] = quat
        data.mocap_pos[lower] = data.mocap_pos[upper] + [-0.30, 0.0, 0.0]


@pytest.fixture(scope="module")
def obstacle_cell():
    from safety_sim.scene import BoxObstacle, SceneConfig, build_scene

    return build_scene(SceneConfig(obstacles=(BoxObstacle((1.0, 0.3, 0.5), (0.12, 0.35, 0.5)),)))


@pytest.fixture(scope="module")
def obstacle_camera(obstacle_cell):
    index = obstacle_cell.index
    with RayCastDepthCamera(obstacle_cell.model, index.camera, CameraIntrinsics()) as cam:
        yield cam


def _posed(scene, human_xy, qpos, arms: bool) -> mujoco.MjData:
    data = mujoco.MjData(scene.model)
    _place_human(scene, data, *human_xy)
    if arms:
        _reach_arms(scene, data)
    data.qpos[scene.index.robot_qpos_adr] = qpos
    mujoco.mj_kinematics(scene.model, data)
    return data


def _assert_same_hits(a, r) -> None:
    np.testing.assert_array_equal(a.pixel_index, r.pixel_index)
    np.testing.assert_array_equal(a.geom_id, r.geom_id)
    np.testing.assert_array_equal(np.isnan(a.dist_m), np.isnan(r.dist_m))
    hit = np.isfinite(r.dist_m)
    np.testing.assert_allclose(a.dist_m[hit], r.dist_m[hit], rtol=0.0, atol=1e-9)


def _assert_same_frame(a, r) -> None:
    assert a.dropped == r.dropped and a.latency_s == r.latency_s and a.human_only
    np.testing.assert_array_equal(a.depth_m, r.depth_m)  # NaN where NaN, else equal float32
    np.testing.assert_array_equal(a.geom_id, r.geom_id)


@pytest.mark.parametrize(
    ("with_obstacle", "human_xy", "qpos", "arms", "occluder"),
    [
        (False, (1.5, 0.0), [0.0] * 7, False, None),
        (False, (0.9, 0.2), [0.0] * 7, False, None),
        # Behind the robot as the camera sees it: the arm hides part of the body.
        (False, (0.75, 0.45), [0.6, 0.3, 0.0, -1.2, 0.0, 1.5, 0.0], False, "robot"),
        # The human reaches towards the robot, the robot towards the human.
        (False, (1.1, -0.1), ROBOT_REACHING, True, None),
        # Behind an obstacle box: the box hides the legs.
        (True, (1.7, 0.55), [0.0] * 7, False, "obstacle"),
        (True, (1.2, -0.3), ROBOT_REACHING, True, None),
    ],
)
def test_analytic_human_capture_equals_raycast(
    cell,
    obstacle_cell,
    full_res_camera,
    obstacle_camera,
    with_obstacle,
    human_xy,
    qpos,
    arms,
    occluder,
):
    scene = obstacle_cell if with_obstacle else cell
    cam = obstacle_camera if with_obstacle else full_res_camera
    index = scene.index
    data = _posed(scene, human_xy, qpos, arms)
    humans = index.human_geoms
    fast = cam.human_hits(data, humans)
    plain = cam.human_hits(data, humans, method="raycast")
    _assert_same_hits(fast, plain)
    assert fast.n_cast < 0.25 * plain.n_cast and plain.n_cast == plain.pixel_index.size
    labels = np.isin(plain.geom_id, humans)
    assert labels.sum() > 500
    # Noiseless frames and the human points in them are identical.
    f_fast = cam.capture_human_points(data, humans)
    f_plain = cam.capture_human_points(data, humans, method="raycast")
    _assert_same_frame(f_fast, f_plain)
    np.testing.assert_array_equal(
        human_points(deproject(f_fast), humans), human_points(deproject(f_plain), humans)
    )
    # With every fault on, one seed gives the same frames by either method.
    faults = SensorFaults(
        depth_noise_std_at_1m_m=0.003,
        pixel_dropout_prob=0.05,
        frame_drop_prob=0.25,
        latency_jitter_s=0.004,
    )
    rng_fast, rng_plain = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(4):
        _assert_same_frame(
            cam.capture_human_points(data, humans, rng_fast, faults),
            cam.capture_human_points(data, humans, rng_plain, faults, method="raycast"),
        )
    if occluder is not None:
        # The occluder hides part of the human: a human-only camera sees the human there.
        intr = cam.intrinsics
        unoccluded = RayCastDepthCamera(
            scene.model, index.camera, intr, geomgroup=(0, 1, 0, 0, 0, 0), n_threads=2
        ).capture(data)
        sees_human = np.isin(unoccluded.geom_id.reshape(-1)[plain.pixel_index], humans)
        ids = (
            index.robot_collision_geoms
            if occluder == "robot"
            else [scene.model.geom("obstacle_0").id]
        )
        hidden = sees_human & np.isin(fast.geom_id, ids)
        assert hidden.sum() > 50


def test_analytic_capture_without_static_cache(cell):
    # Without the cache the floor plane is intersected analytically too.
    intr = CameraIntrinsics().scaled(256, 212)
    index = cell.index
    with RayCastDepthCamera(cell.model, index.camera, intr, cache_static=False) as cam:
        assert index.robot_collision_geoms[0] in cam._primitives.other_geoms  # the base link
        for human_xy, qpos, arms in (
            ((1.5, 0.0), [0.0] * 7, False),
            ((0.75, 0.45), [0.6, 0.3, 0.0, -1.2, 0.0, 1.5, 0.0], False),
            ((1.1, -0.1), ROBOT_REACHING, True),
            ((4.5, 2.5), [0.0] * 7, False),  # far: rays beyond the floor's edge and the range
        ):
            data = _posed(cell, human_xy, qpos, arms)
            fast = cam.human_hits(data, index.human_geoms)
            _assert_same_hits(fast, cam.human_hits(data, index.human_geoms, method="raycast"))
            assert np.isin(fast.geom_id, index.human_geoms).sum() > 30


def test_human_capture_method_is_checked(cell):
    cam = RayCastDepthCamera(cell.model, cell.index.camera, LOW, n_threads=1)
    data = mujoco.MjData(cell.model)
    mujoco.mj_kinematics(cell.model, data)
    with pytest.raises(ScenarioError, match="analytic, raycast"):
        cam.capture_human_points(data, cell.index.human_geoms, method="gl")
    with pytest.raises(ScenarioError):
        cam.human_hits(data, cell.index.human_geoms, method="fast")
    # Nobody in view: an empty (not dropped) frame by either method.
    _place_human(cell, data, -30.0, 0.0)
    mujoco.mj_kinematics(cell.model, data)
    for method in HUMAN_CAPTURE_METHODS:
        frame = cam.capture_human_points(data, cell.index.human_geoms, method=method)
        assert not frame.dropped and np.all(np.isnan(frame.depth_m))


# ---------------------------------------------------------------------------------- faults


def _floor_camera(
    height: float, intr: CameraIntrinsics = LOW
) -> tuple[RayCastDepthCamera, mujoco.MjData]:
    model, data = _inline('<geom type="plane" size="20 20 0.1"/>', cam_pos=(0.0, 0.0, height))
    return RayCastDepthCamera(model, 0, intr, n_threads=1), data


def test_noise_std_grows_with_square_of_depth():
    faults = SensorFaults(depth_noise_std_at_1m_m=0.004)
    rng = np.random.default_rng(11)
    stds = {}
    for z in (1.0, 3.0):
        cam, data = _floor_camera(z)
        samples = np.concatenate(
            [cam.capture(data, rng, faults).depth_m.ravel() - z for _ in range(3)]
        )
        assert np.all(np.isfinite(samples))
        stds[z] = samples.std()
        assert stds[z] == pytest.approx(faults.noise_std_m(z), rel=0.05)
    assert stds[3.0] / stds[1.0] == pytest.approx(9.0, rel=0.08)


def test_pixel_dropout_fraction():
    cam, data = _floor_camera(2.0)
    faults = SensorFaults(pixel_dropout_prob=0.2)
    rng = np.random.default_rng(5)
    lost = np.mean([np.isnan(cam.capture(data, rng, faults).depth_m).mean() for _ in range(5)])
    assert lost == pytest.approx(0.2, abs=0.015)


def test_frame_drop_rate():
    cam, data = _floor_camera(2.0, CameraIntrinsics().scaled(16, 13))
    faults = SensorFaults(frame_drop_prob=0.3)
    rng = np.random.default_rng(9)
    frames = [cam.capture(data, rng, faults) for _ in range(1000)]
    rate = np.mean([f.dropped for f in frames])
    assert rate == pytest.approx(0.3, abs=0.05)
    dropped = next(f for f in frames if f.dropped)
    assert np.all(np.isnan(dropped.depth_m)) and np.all(dropped.geom_id == -1)
    kept = next(f for f in frames if not f.dropped)
    assert np.all(np.isfinite(kept.depth_m))


def test_latency_jitter_within_bounds():
    cam, data = _floor_camera(2.0, CameraIntrinsics().scaled(16, 13))
    faults = SensorFaults(latency_jitter_s=0.01)
    rng = np.random.default_rng(13)
    lat = np.array([cam.capture(data, rng, faults).latency_s for _ in range(300)])
    assert lat.min() >= 0.0 and lat.max() <= 0.01
    assert lat.mean() == pytest.approx(0.005, abs=0.001) and lat.std() > 0.002
    assert cam.capture(data).latency_s == 0.0


def test_same_seed_same_frames_and_rng_required(cell):
    data = mujoco.MjData(cell.model)
    _place_human(cell, data, 1.5, 0.0)
    mujoco.mj_kinematics(cell.model, data)
    data.time = 0.25
    cam = RayCastDepthCamera(cell.model, cell.index.camera, LOW, n_threads=2)
    faults = SensorFaults(0.002, 0.05, 0.2, 0.004)

    def run(seed: int):
        rng = np.random.default_rng(seed)
        return [cam.capture(data, rng, faults) for _ in range(6)] + [
            cam.capture_human_points(data, cell.index.human_geoms, rng, faults) for _ in range(3)
        ]

    a, b, c = run(42), run(42), run(43)
    for fa, fb in zip(a, b, strict=True):
        assert fa.dropped == fb.dropped and fa.latency_s == fb.latency_s
        np.testing.assert_array_equal(fa.depth_m, fb.depth_m)
        np.testing.assert_array_equal(fa.geom_id, fb.geom_id)
        assert fa.t_capture_s == 0.25
    assert any(
        not np.array_equal(fa.depth_m, fc.depth_m, equal_nan=True)
        for fa, fc in zip(a, c, strict=True)
    )
    with pytest.raises(ScenarioError):
        cam.capture(data, None, faults)


# ----------------------------------------------------------------------- realistic vs idealised


@pytest.mark.parametrize("noise", [0.0, 0.0015])
def test_background_subtraction_and_self_filter_match_labels(cell, noise):
    model, index = cell.model, cell.index
    intr = CameraIntrinsics().scaled(160, 132)
    faults = SensorFaults(depth_noise_std_at_1m_m=noise)
    rng = np.random.default_rng(21)
    cam = RayCastDepthCamera(model, index.camera, intr, n_threads=2)
    data = mujoco.MjData(model)
    _place_human(cell, data, 50.0, 50.0)  # far away: the empty cell
    mujoco.mj_kinematics(model, data)
    background = BackgroundSubtractor.from_frames(
        [cam.capture(data, rng, faults) for _ in range(5)], faults
    )
    # The human walks in and the robot moves to a new pose.
    _place_human(cell, data, 1.5, 0.0)
    data.qpos[index.robot_qpos_adr] = [0.8, 0.5, 0.0, -1.6, 0.0, 2.0, 0.5]
    mujoco.mj_kinematics(model, data)
    frame = cam.capture(data, rng, faults)
    robot_filter = RobotSelfFilter(model, index.camera, intr, noise_std_at_1m_m=noise, n_threads=2)
    mask = classify_human_mask(frame, background, robot_filter, data)
    score = score_classification(frame, mask, index.human_geoms)
    assert score.n_true > 300
    assert score.precision > 0.95 and score.recall > 0.95, score
    pts = classify_human(frame, background, robot_filter, data)
    assert pts.shape == (score.n_predicted, 3)
    # Without the self-filter the moved robot links count as human.
    unfiltered = score_classification(
        frame, classify_human_mask(frame, background), index.human_geoms
    )
    assert unfiltered.n_predicted - unfiltered.n_true_positive > 0.05 * score.n_true
    with pytest.raises(ScenarioError):
        classify_human_mask(frame, background, robot_filter)


# ---------------------------------------------------------------------------------- OpenGL


_GL_SCRIPT = """
import sys
import numpy as np
try:
    import mujoco
    from safety_sim.errors import ResourceError
    from safety_sim.scene import build_scene
    from safety_sim.sensing.depth_camera import CameraIntrinsics, GLDepthCamera, RayCastDepthCamera
    scene = build_scene()
    intr = CameraIntrinsics().scaled(128, 106)
    gl = GLDepthCamera(scene.model, scene.index.camera, intr)
except Exception as err:  # no GL libraries / context: skip
    print(f"{type(err).__name__}: {err}")
    sys.exit(3)
data = mujoco.MjData(scene.model)
data.mocap_pos[:] += [-1.5, 0.0, 0.0]  # human at (1.5, 0)
mujoco.mj_forward(scene.model, data)
frame = gl.capture(data)
ray = RayCastDepthCamera(scene.model, scene.index.camera, intr, n_threads=1).capture(data)
both = np.isfinite(ray.depth_m) & np.isfinite(frame.depth_m)
assert both.mean() > 0.5, both.mean()
assert (np.isfinite(ray.depth_m) != np.isfinite(frame.depth_m)).mean() < 0.01
err = np.abs(ray.depth_m[both] - frame.depth_m[both])
assert np.median(err) < 1e-4 and np.percentile(err, 95) < 0.005, np.percentile(err, [50, 95])
assert (frame.geom_id == ray.geom_id).mean() > 0.99
gl.close()
"""


def test_gl_backend_matches_ray_caster_when_available():
    # MUJOCO_GL is read when mujoco is imported, so the GL backend runs in a fresh interpreter.
    backend = os.environ.get("MUJOCO_GL", "")
    env = dict(os.environ, MUJOCO_GL=backend if backend in ("egl", "osmesa") else "egl")
    env["PYTHONPATH"] = os.pathsep.join(
        [str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")]
    )
    proc = subprocess.run(
        [sys.executable, "-c", _GL_SCRIPT], env=env, capture_output=True, text=True, timeout=300
    )
    if proc.returncode == 3:
        pytest.skip(f"no OpenGL ({env['MUJOCO_GL']}): {proc.stdout.strip()[-200:]}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    if backend not in ("egl", "osmesa"):  # this process runs without GL: a clear error
        with pytest.raises(ResourceError):
            GLDepthCamera(mujoco.MjModel.from_xml_string("<mujoco/>"), 0, LOW)


def test_geom_pixel_mask_empty_for_geoms_behind_camera():
    model, data = _inline(
        '<geom name="s" type="sphere" size="0.2" pos="0 0 3"/>', cam_pos=(0.0, 0.0, 2.0)
    )
    pos, rot = camera_pose(model, data, 0)
    assert not geom_pixel_mask(model, data, [model.geom("s").id], pos, rot, LOW).any()
