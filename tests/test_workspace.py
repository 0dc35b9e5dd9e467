import mujoco
import numpy as np

from safety_sim.setup_ik import HOME_Q_RAD
from safety_sim.workspace import collision_vertices_world, fit_workspace_circle


def test_circle_encloses_every_collision_vertex(scene):
    ix = scene.index
    rng = np.random.default_rng(0)
    qs = [HOME_Q_RAD + rng.normal(size=7) * 0.4 for _ in range(5)]
    c = fit_workspace_circle(scene.model, ix.robot_qpos_adr, ix.robot_collision_geoms, qs, 0.1)
    d = mujoco.MjData(scene.model)
    for q in qs:
        d.qpos[:] = q
        mujoco.mj_kinematics(scene.model, d)
        v = collision_vertices_world(scene.model, d, ix.robot_collision_geoms)
        r = np.linalg.norm(v[:, :2], axis=1)
        assert np.all(r <= c.swept_radius_m + 1e-12)
    assert c.radius_m == c.swept_radius_m + 0.1
