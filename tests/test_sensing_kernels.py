"""The compiled kernels of safety_sim.sensing.kernels against their numpy / Python formulations."""

import mujoco
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from safety_sim.sensing import ellipse as ell
from safety_sim.sensing.depth_camera import (
    CameraIntrinsics,
    RayCastDepthCamera,
    SensorFaults,
    pixel_rays_camera,
)
from safety_sim.sensing.kernels import mvee_weights, select_human_points
from safety_sim.sensing.point_cloud import deproject, human_label_mask

ROBOT_REACHING = [0.5, 0.6, 0.0, -1.4, 0.0, 2.0, 0.8]


@pytest.fixture(scope="module")
def cell():
    from safety_sim.scene import build_scene

    return build_scene()


def _posed(scene, human_xy, qpos) -> mujoco.MjData:
    model = scene.model
    data = mujoco.MjData(model)
    root = scene.index.human_mocap["human_root"]
    delta = np.array([*human_xy, 0.0]) - data.mocap_pos[root]
    delta[2] = 0.0
    data.mocap_pos[:] += delta
    data.qpos[scene.index.robot_qpos_adr] = qpos
    mujoco.mj_kinematics(model, data)
    return data


@pytest.mark.parametrize(
    ("human_xy", "qpos", "faults"),
    [
        ((1.5, 0.0), [0.0] * 7, SensorFaults()),
        ((0.75, 0.45), [0.6, 0.3, 0.0, -1.2, 0.0, 1.5, 0.0], SensorFaults()),  # arm occludes
        ((1.1, -0.1), ROBOT_REACHING, SensorFaults(0.004, pixel_dropout_prob=0.2)),
    ],
)
def test_human_points_from_hits_equal_deprojected_frame(cell, human_xy, qpos, faults):
    intr = CameraIntrinsics()
    humans = cell.index.human_geoms
    data = _posed(cell, human_xy, qpos)
    owner_of_geom = np.full(cell.model.ngeom, -1, dtype=np.int64)
    owner_of_geom[humans] = np.arange(humans.size) % 2  # two "people", to check the labels
    with RayCastDepthCamera(cell.model, cell.index.camera, intr) as cam:
        frame, hits = cam.capture_human_frame(data, humans, np.random.default_rng(3), faults)
    cloud = deproject(frame, pixel_mask=human_label_mask(frame, humans))
    assert len(cloud) > 1000
    p_cam, owner = select_human_points(
        hits.pixel_index, hits.dist_m, hits.geom_id, owner_of_geom, pixel_rays_camera(intr)
    )
    points = p_cam @ frame.camera_rot.T + frame.camera_pos_m
    np.testing.assert_array_equal(points, cloud.points_m)  # bit for bit, same order
    np.testing.assert_array_equal(owner, owner_of_geom[cloud.geom_id])


def _scaled_hull(points: np.ndarray) -> np.ndarray:
    verts = points[:, ConvexHull(points.T).vertices]
    verts = verts - verts.mean(axis=1, keepdims=True)
    return verts / np.abs(verts).max()


def _shape(verts: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Centre and scatter matrix of the weights: the ellipse they define."""
    c = verts @ u
    d = verts - c[:, None]
    return np.concatenate([c, ((d * u) @ d.T).ravel()])


def test_mvee_kernel_follows_the_python_iterates():
    rng = np.random.default_rng(0)
    for trial in range(150):
        n = int(rng.integers(5, 400))
        if trial % 2:
            points = rng.normal(size=(2, n)) * np.array([[1.0], [rng.uniform(0.05, 1.0)]])
        else:
            points = rng.uniform(-1.0, 1.0, size=(2, n))
        verts = _scaled_hull(points)
        u_ref, steps_ref, ok_ref = ell._mvee_weights_py(verts, 1e-7, 1000)
        u, steps, ok = mvee_weights(verts, 1e-7, 1000)
        assert ok and ok_ref and steps == steps_ref
        np.testing.assert_allclose(u, u_ref, rtol=0.0, atol=1e-9)


def test_mvee_kernel_on_points_of_one_ellipse_reaches_the_same_optimum():
    # Every point on the optimum's boundary: many weight vectors are optimal, so rounding (the
    # LAPACK solves) may pick another one; the ellipse they define is the same.
    rng = np.random.default_rng(1)
    for _ in range(40):
        t = rng.uniform(0.0, 2.0 * np.pi, int(rng.integers(8, 300)))
        verts = _scaled_hull(np.stack([np.cos(t), rng.uniform(0.1, 1.0) * np.sin(t)]))
        u_ref, _, ok_ref = ell._mvee_weights_py(verts, 1e-7, 1000)
        u, _, ok = mvee_weights(verts, 1e-7, 1000)
        assert ok and ok_ref
        assert abs(u.sum() - 1.0) < 1e-12 and u.min() >= 0.0
        np.testing.assert_allclose(_shape(verts, u), _shape(verts, u_ref), rtol=0.0, atol=1e-6)


def test_mvee_kernel_reports_no_convergence():
    verts = _scaled_hull(np.random.default_rng(2).normal(size=(2, 200)))
    u_ref, steps_ref, ok_ref = ell._mvee_weights_py(verts, 1e-7, 1)
    u, steps, ok = mvee_weights(verts, 1e-7, 1)
    assert (steps, ok) == (steps_ref, ok_ref) == (1, False)
    np.testing.assert_allclose(u, u_ref, rtol=0.0, atol=1e-12)
