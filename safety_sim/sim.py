"""The one owner of ``MjModel``/``MjData``: steps physics at 1 ms and places the human.

Per step, in this order:
1. ``set_human`` writes the mocap poses of the human at time t;
2. ``begin_step`` runs ``mj_step1`` (positions, velocities, M(q), bias forces: what the robot
   interface and the controller read) or, in ideal mode, ``mj_kinematics`` + ``mj_comPos``
   (enough for Jacobians);
3. the controller reads the state and the robot interface writes ``ctrl``;
4. ``end_step`` runs ``mj_step2`` (or integrates the command exactly in ideal mode).
Splitting ``mj_step`` this way means the controller sees the state of time t without a second
``mj_forward``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from safety_sim.braking import PANDA_LIMITS, JointLimits
from safety_sim.human import BodyPose, BodyPoses
from safety_sim.robot import FrankaVelocityInterface
from safety_sim.scene import Scene


class Simulation:
    def __init__(
        self, scene: Scene, robot_mode: str = "torque", limits: JointLimits = PANDA_LIMITS
    ) -> None:
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        ix = scene.index
        self.robot = FrankaVelocityInterface(
            self.model,
            self.data,
            ix.robot_qpos_adr,
            ix.robot_dof_adr,
            ix.robot_actuators,
            limits,
            ix.tau_max_nm,
            mode=robot_mode,
        )
        self.dt_s = float(self.model.opt.timestep)
        self._mocap_ids = ix.human_mocap
        self._last_poses: dict[str, BodyPose] | None = None
        # mocap rows of a BodyPoses block, by its names: a slice when contiguous
        self._block_rows: dict[tuple[str, ...], slice | np.ndarray] = {}
        self._mocap_views: tuple = (None,)  # (data, data.mocap_pos, data.mocap_quat)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def reset(self, q_rad: np.ndarray, human: dict[str, BodyPose]) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self._last_poses = None
        self.robot.reset(q_rad)
        self.set_human(human)
        mujoco.mj_forward(self.model, self.data)

    def set_human(self, poses: dict[str, BodyPose]) -> None:
        if poses is self._last_poses:  # unchanged (a pause): nothing to write
            return
        self._last_poses = poses
        if type(poses) is BodyPoses and poses.block is not None:  # two assignments in all
            self._write_block(poses.names, poses.block)
            return
        for name, pose in poses.items():
            mid = self._mocap_ids[name]
            self.data.mocap_pos[mid] = pose.pos_m
            self.data.mocap_quat[mid] = pose.quat_wxyz

    def set_human_block(self, names: tuple[str, ...], block: np.ndarray) -> None:
        """Write the poses of the mocap bodies ``names``: ``block`` (len(names), 7) rows of
        [x, y, z [m], qw, qx, qy, qz] (a ``BodyPoses.block``, or a row of a precomputed human
        timeline). Two array assignments."""
        self._last_poses = None  # set_human must write its next poses
        self._write_block(names, block)

    def _write_block(self, names: tuple[str, ...], block: np.ndarray) -> None:
        rows = self._block_rows.get(names)
        if rows is None:
            ids = np.array([self._mocap_ids[n] for n in names])
            contiguous = np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids)))
            rows = slice(int(ids[0]), int(ids[0]) + len(ids)) if contiguous else ids
            self._block_rows[names] = rows
        views = self._mocap_views
        if views[0] is not self.data:  # MjData's arrays cost ~0.2 µs per attribute access
            views = self._mocap_views = (self.data, self.data.mocap_pos, self.data.mocap_quat)
        views[1][rows] = block[:, :3]
        views[2][rows] = block[:, 3:]

    def begin_step(self) -> None:
        if self.robot.mode == "ideal":
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_comPos(self.model, self.data)
        else:
            mujoco.mj_step1(self.model, self.data)

    def end_step(self) -> None:
        if self.robot.mode == "ideal":
            self.robot.integrate_ideal()
            self.data.time += self.dt_s
        else:
            mujoco.mj_step2(self.model, self.data)
