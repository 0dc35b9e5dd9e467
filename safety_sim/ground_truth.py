"""Ground truth from the simulator's geometry: what safety claims are checked against.

Never the controller's belief: the human's capsules as placed in ``MjData``, the robot's
collision meshes, and measured joint velocities.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.workspace import WorkspaceCircle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Capsules:
    """Capsule segments in the world frame: endpoints a, b [m] (k, 3), radii [m] (k,)."""

    a_m: FloatArray
    b_m: FloatArray
    radius_m: FloatArray

    @property
    def endpoints_m(self) -> FloatArray:
        return np.concatenate([self.a_m, self.b_m])


def human_capsules(model: mujoco.MjModel, data: mujoco.MjData, geoms: NDArray[np.int_]) -> Capsules:
    """The human's capsules from ``MjData`` (after kinematics). Capsule axes are local z."""
    centre = data.geom_xpos[geoms]
    axis = data.geom_xmat[geoms][:, [2, 5, 8]]
    half = model.geom_size[geoms, 1][:, None]
    return Capsules(centre - half * axis, centre + half * axis, model.geom_size[geoms, 0].copy())


def _point_segment_distance_xy(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / denom, 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - p, axis=1)


def footprint_distance(capsules: Capsules, circle: WorkspaceCircle) -> float:
    """Exact XY distance [m] from the human's footprint (the union of the capsules' projections,
    each a 2D stadium) to the workspace circle; negative when the footprint is inside it."""
    d = _point_segment_distance_xy(circle.center_xy_m, capsules.a_m[:, :2], capsules.b_m[:, :2])
    return float(np.min(d - capsules.radius_m) - circle.radius_m)


def footprint_outline_xy(capsules: Capsules, n_per_disc: int = 16) -> FloatArray:
    """Points [m] (k·2·n, 2) whose convex hull contains the footprint.

    Each capsule's projection is the hull of two discs; each disc is replaced by the regular
    n-gon circumscribing it (vertex radius r / cos(π/n)), so the hull of the points contains the
    footprint rather than cutting corners off it.
    """
    ang = np.linspace(0.0, 2 * np.pi, n_per_disc, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1) / np.cos(np.pi / n_per_disc)
    centres = np.concatenate([capsules.a_m[:, :2], capsules.b_m[:, :2]])
    radii = np.concatenate([capsules.radius_m, capsules.radius_m])
    return (centres[:, None, :] + radii[:, None, None] * ring[None]).reshape(-1, 2)


class ContactMonitor:
    """Human-robot distance [m] with ``mj_geomDistance``, culled by bounding spheres.

    Exact distances are computed only for pairs whose bounding spheres come closer than
    ``near_m``, so a far human costs a few microseconds per step.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        human_geoms: NDArray[np.int_],
        robot_geoms: NDArray[np.int_],
        near_m: float = 0.05,
    ) -> None:
        self.model = model
        self.human_geoms, self.robot_geoms = human_geoms, robot_geoms
        self.near_m = near_m
        self._rh = model.geom_rbound[human_geoms][:, None]
        self._rr = model.geom_rbound[robot_geoms][None, :]
        self._fromto = np.zeros(6)

    def lower_bounds(self, data: mujoco.MjData) -> FloatArray:
        """Sphere lower bounds of every pair's distance [m], shape (h, r)."""
        ph = data.geom_xpos[self.human_geoms][:, None, :]
        pr = data.geom_xpos[self.robot_geoms][None, :, :]
        return np.linalg.norm(ph - pr, axis=2) - self._rh - self._rr

    def distance(self, data: mujoco.MjData, cap_m: float) -> float:
        """min(true distance, cap_m) [m]: exact for pairs whose bound is below ``cap_m``."""
        lb = self.lower_bounds(data)
        best = cap_m
        for i, j in zip(*np.nonzero(lb < cap_m), strict=True):
            d = mujoco.mj_geomDistance(
                self.model,
                data,
                int(self.human_geoms[i]),
                int(self.robot_geoms[j]),
                best,
                self._fromto,
            )
            best = min(best, d)
        return float(best)

    def in_contact(self, data: mujoco.MjData) -> bool:
        return self.distance(data, self.near_m) <= 0.0
