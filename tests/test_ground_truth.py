import mujoco
import numpy as np

from safety_sim.ground_truth import (
    Capsules,
    ContactMonitor,
    footprint_distance,
    footprint_outline_xy,
    human_capsules,
)
from safety_sim.workspace import WorkspaceCircle


def _dense_footprint(caps, n=400):
    pts = []
    for a, b, r in zip(caps.a_m[:, :2], caps.b_m[:, :2], caps.radius_m, strict=True):
        for s in np.linspace(0, 1, 50):
            c = a + s * (b - a)
            ang = np.linspace(0, 2 * np.pi, n)
            pts.append(c + r * np.stack([np.cos(ang), np.sin(ang)], 1))
    return np.concatenate(pts)


def test_footprint_distance_against_sampling():
    rng = np.random.default_rng(0)
    circle = WorkspaceCircle(np.array([0.1, -0.2]), 0.7, 0.6, 0.1)
    for _ in range(10):
        a = rng.uniform(-2, 2, size=(3, 3))
        b = a + rng.normal(size=(3, 3)) * 0.4
        caps = Capsules(a, b, rng.uniform(0.03, 0.2, size=3))
        exact = footprint_distance(caps, circle)
        pts = _dense_footprint(caps)
        sampled = np.min(np.linalg.norm(pts - circle.center_xy_m, axis=1)) - circle.radius_m
        assert abs(exact - sampled) < 2e-3 or (exact < 0 and sampled < 0.002)


def test_outline_hull_contains_footprint():
    from scipy.spatial import Delaunay

    caps = Capsules(np.array([[0, 0, 0.0]]), np.array([[1, 0.5, 1.0]]), np.array([0.1]))
    hull = Delaunay(footprint_outline_xy(caps))
    assert np.all(hull.find_simplex(_dense_footprint(caps)) >= 0)


def test_contact_monitor_matches_brute_force(scene):
    m = scene.model
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, scene.index.human_geoms, scene.index.robot_collision_geoms)
    for x in (3.0, 1.0, 0.6, 0.35):
        d.mocap_pos[:, 0] = x
        mujoco.mj_kinematics(m, d)
        brute = min(
            mujoco.mj_geomDistance(m, d, int(h), int(r), 10.0, None)
            for h in scene.index.human_geoms
            for r in scene.index.robot_collision_geoms
        )
        assert abs(mon.distance(d, 10.0) - brute) < 1e-9
        assert (
            mon.distance(d, 0.3) == min(brute, 0.3)
            or abs(mon.distance(d, 0.3) - min(brute, 0.3)) < 1e-9
        )
    assert mon.in_contact(d) == (brute <= 0)


def test_capsules_from_model(scene):
    d = mujoco.MjData(scene.model)
    mujoco.mj_kinematics(scene.model, d)
    caps = human_capsules(scene.model, d, scene.index.human_geoms)
    assert caps.a_m.shape == (11, 3)
    assert (
        np.max(np.concatenate([caps.a_m, caps.b_m])[:, 2] + np.r_[caps.radius_m, caps.radius_m])
        < 1.80
    )
