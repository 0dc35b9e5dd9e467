"""The robot workspace circle of Sec. IV: the XY-projected workspace, circumscribed by a circle.

Centre on the base axis; radius = the largest XY distance from that axis of any vertex of the
robot's collision meshes over a set of configurations (the task trajectory), plus a margin.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class WorkspaceCircle:
    center_xy_m: FloatArray  # (2,)
    radius_m: float
    swept_radius_m: float  # before the margin
    margin_m: float

    def to_dict(self) -> dict[str, object]:
        return {**asdict(self), "center_xy_m": [float(v) for v in self.center_xy_m]}


def collision_vertices_world(
    model: mujoco.MjModel, data: mujoco.MjData, geoms: NDArray[np.int_]
) -> FloatArray:
    """World positions [m], shape (V, 3), of the mesh vertices of ``geoms`` (after kinematics)."""
    out = []
    for g in geoms:
        mesh = model.geom_dataid[g]
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH or mesh < 0:
            out.append(data.geom_xpos[g][None, :])
            continue
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        verts = model.mesh_vert[start : start + count]
        out.append(data.geom_xpos[g] + verts @ data.geom_xmat[g].reshape(3, 3).T)
    return np.concatenate(out)


def fit_workspace_circle(
    model: mujoco.MjModel,
    qpos_adr: NDArray[np.int_],
    robot_geoms: NDArray[np.int_],
    configurations: Iterable[FloatArray],
    margin_m: float,
) -> WorkspaceCircle:
    """Circle around the base axis enclosing the swept collision geometry, plus ``margin_m``."""
    center = np.zeros(2)  # the base axis: the robot's base is at the origin
    data = mujoco.MjData(model)
    radius = 0.0
    for q in configurations:
        data.qpos[qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        verts = collision_vertices_world(model, data, robot_geoms)
        radius = max(radius, float(np.max(np.linalg.norm(verts[:, :2] - center, axis=1))))
    return WorkspaceCircle(center, radius + margin_m, radius, margin_m)
