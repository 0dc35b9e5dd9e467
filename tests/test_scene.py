import mujoco
import numpy as np
import pytest

from safety_sim.errors import ScenarioError
from safety_sim.scene import (
    GROUP_HUMAN,
    BoxObstacle,
    SceneConfig,
    build_scene,
)


def test_timestep_and_robot_dofs(scene):
    m = scene.model
    assert m.opt.timestep == pytest.approx(0.001)
    assert m.nq == 7 and m.nu == 7
    np.testing.assert_allclose(scene.index.tau_max_nm, [87, 87, 87, 87, 12, 12, 12])


def test_human_takes_no_contact_forces(scene):
    m = scene.model
    hg = scene.index.human_geoms
    assert len(hg) == 11
    assert np.all(m.geom_contype[hg] == 0) and np.all(m.geom_conaffinity[hg] == 0)
    assert np.all(m.geom_group[hg] == GROUP_HUMAN)
    assert len(scene.index.human_mocap) == 5


def test_camera_mount_is_its_own_body(scene):
    m = scene.model
    assert m.cam_bodyid[scene.index.camera] == scene.index.camera_body != 0


def test_ground_truth_distance_between_human_and_robot(scene):
    m = scene.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    g_h = int(scene.index.human_geoms[0])
    g_r = int(scene.index.robot_collision_geoms[0])
    dist = mujoco.mj_geomDistance(m, d, g_h, g_r, 10.0, None)
    assert 1.0 < dist < 5.0  # human starts at x = 3 m


def test_hand_variant_and_obstacles():
    s = build_scene(
        SceneConfig(robot_variant="panda", obstacles=(BoxObstacle((1, 1, 0.5), (0.2, 0.2, 0.5)),))
    )
    assert s.model.nq == 7
    assert s.model.geom("obstacle_0").id >= 0


def test_bad_variant_names_field():
    with pytest.raises(ScenarioError, match="robot.variant"):
        build_scene(SceneConfig(robot_variant="ur5"))
