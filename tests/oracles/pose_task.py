"""End-effector task, Eq. (7): v_des = diag(k_p) (x_traj ⊖ x) + v_traj, and Eq. (9)."""

from __future__ import annotations

import mujoco
import numpy as np
from mink.lie import SO3
from numpy.typing import NDArray

# The gains are parameters, not what the oracle checks: the package's one table of them.
from safety_sim.control.controller import TaskGains

FloatArray = NDArray[np.float64]


def pose_error(
    pos_des_m: FloatArray, rot_des: SO3, pos_m: FloatArray, quat_wxyz: FloatArray
) -> FloatArray:
    """x_traj ⊖ x as a world-frame 6-vector (position [m], rotation vector [rad]).

    The pose difference is taken in the frame at the end-effector point with world-aligned axes,
    the frame of the twist that ``mj_jacSite`` maps joint velocities to: the translation part is
    p_des − p, the rotation part log(R_des Rᵀ) on SO(3) (mink.lie's left minus).
    """
    rot_err = rot_des.lminus(SO3(wxyz=quat_wxyz))
    return np.concatenate([pos_des_m - pos_m, rot_err])


class PoseTask:
    """Reads the end-effector site pose and Jacobian from ``MjData`` (after kinematics)."""

    def __init__(self, model: mujoco.MjModel, site_id: int, dof_adr: NDArray[np.int_]) -> None:
        self.model, self.site_id, self.dof_adr = model, site_id, dof_adr
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._quat = np.zeros(4)
        self.jacobian = np.zeros((6, len(dof_adr)))

    def read(self, data: mujoco.MjData) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(site position [m] (3,), site quaternion wxyz (4,), Jacobian (6, 7))."""
        mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, self.site_id)
        self.jacobian[:3] = self._jacp[:, self.dof_adr]
        self.jacobian[3:] = self._jacr[:, self.dof_adr]
        mujoco.mju_mat2Quat(self._quat, data.site_xmat[self.site_id])
        return data.site_xpos[self.site_id].copy(), self._quat.copy(), self.jacobian

    @staticmethod
    def desired_twist(gains: TaskGains, error: FloatArray, twist_ff: FloatArray) -> FloatArray:
        """Eq. (7): v_des [m/s, rad/s], shape (6,)."""
        return gains.kp_per_s * error + twist_ff


def regularisation_velocity(
    gains: TaskGains, q_reg_rad: FloatArray, q_rad: FloatArray
) -> FloatArray:
    """Eq. (9): q̇_reg = diag(k_p,reg)(q_reg − q) [rad/s], shape (7,)."""
    return gains.kp_reg_per_s * (q_reg_rad - q_rad)
