"""The simulator of a cell: the compiled scene's ``MjData``, the robot interface and the reset.

Stepping belongs to the step (:mod:`safety_sim.step`: ``mj_step1``, the controls, ``mj_step2``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from safety_sim.braking import PANDA_LIMITS, JointLimits
from safety_sim.human import BodyPose
from safety_sim.robot import FrankaVelocityInterface
from safety_sim.scene import Scene


class Simulation:
    def __init__(
        self, scene: Scene, limits: JointLimits = PANDA_LIMITS, plant: str = "franka"
    ) -> None:
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        ix = scene.index
        self.robot = FrankaVelocityInterface(
            self.model, self.data, ix.robot_qpos_adr, ix.robot_dof_adr, ix.robot_actuators,
            limits, ix.tau_max_nm, plant=plant,
        )  # fmt: skip
        self.dt_s = float(self.model.opt.timestep)
        self._mocap_ids = ix.human_mocap

    def mocap_id(self, body: str) -> int:
        """The mocap row of the human body ``body`` (e.g. ``human_torso``)."""
        return int(self._mocap_ids[body])

    def reset(self, q_rad: np.ndarray, human: dict[str, BodyPose]) -> None:
        """Robot at ``q_rad`` at rest, the humans' bodies at ``human``, kinematics computed."""
        mujoco.mj_resetData(self.model, self.data)
        self.robot.reset(q_rad)
        self.set_human(human)
        mujoco.mj_forward(self.model, self.data)
        self.robot.hold()

    def set_human(self, poses: dict[str, BodyPose]) -> None:
        for name, pose in poses.items():
            mid = self._mocap_ids[name]
            self.data.mocap_pos[mid] = pose.pos_m
            self.data.mocap_quat[mid] = pose.quat_wxyz
