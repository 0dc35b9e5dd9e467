"""Inverse kinematics with mink, used off-line: the initial configuration at the task's start
pose and the configurations along the task from which the workspace circle is fitted."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
from mink.lie import SE3, SO3
from numpy.typing import NDArray

from safety_sim.errors import ScenarioError

FloatArray = NDArray[np.float64]
HOME_Q_RAD = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])


def site_rotation(model: mujoco.MjModel, site: str, q_rad: FloatArray) -> SO3:
    data = mujoco.MjData(model)
    data.qpos[:] = q_rad
    mujoco.mj_kinematics(model, data)
    return SO3.from_matrix(data.site(site).xmat.reshape(3, 3).copy())


REACH_TOL_M = 1e-3  # a task point the IK ends farther from is out of reach


def solve_pose(
    model: mujoco.MjModel,
    site: str,
    pos_m: FloatArray,
    rot: SO3,
    q_seed_rad: FloatArray,
    iterations: int = 200,
    tol_m: float = 1e-5,
) -> FloatArray:
    """Joint positions [rad] (7,) placing ``site`` at (pos, rot), from ``q_seed_rad``.

    Raises:
        ScenarioError: the solve fails or ends farther than ``REACH_TOL_M`` from ``pos_m`` (a
            point out of the robot's reach).
    """
    config = mink.Configuration(model, q=np.asarray(q_seed_rad, dtype=float))
    frame = mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=1.0)
    frame.set_target(SE3.from_rotation_and_translation(rot, np.asarray(pos_m, dtype=float)))
    posture = mink.PostureTask(model, cost=1e-2)
    posture.set_target(HOME_Q_RAD)
    limits = [mink.ConfigurationLimit(model)]
    dt = 0.05
    where = f"task point {tuple(round(float(x), 3) for x in pos_m)}"
    for _ in range(iterations):
        try:
            vel = mink.solve_ik(config, [frame, posture], dt, "piqp", damping=1e-6, limits=limits)
        except mink.NoSolutionFound as failure:
            raise ScenarioError(f"{where}: the robot's IK has no solution ({failure})") from None
        config.integrate_inplace(vel, dt)
        err = frame.compute_error(config)
        if np.linalg.norm(err[:3]) < tol_m and np.linalg.norm(err[3:]) < 1e-4:
            break
        if np.linalg.norm(vel) * dt < 1e-12:  # converged where the posture task holds it
            break
    miss_m = float(np.linalg.norm(frame.compute_error(config)[:3]))
    if not miss_m <= REACH_TOL_M:
        raise ScenarioError(f"{where}: out of the robot's reach (the IK ends {miss_m:.3f} m off)")
    return config.q.copy()
