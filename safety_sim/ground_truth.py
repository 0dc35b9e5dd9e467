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


def _as_slice(ids: NDArray[np.int_]) -> slice | NDArray[np.int_]:
    """A slice when the ids are contiguous (a view instead of a fancy-indexed copy)."""
    ids = np.asarray(ids)
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids


def human_capsules(model: mujoco.MjModel, data: mujoco.MjData, geoms: NDArray[np.int_]) -> Capsules:
    """The human's capsules from ``MjData`` (after kinematics). Capsule axes are local z."""
    sel = _as_slice(geoms)
    centre = data.geom_xpos[sel]
    axis = data.geom_xmat[sel][:, 2::3]  # the third column of each rotation matrix
    size = model.geom_size[sel]
    half = size[:, 1:2]
    return Capsules(centre - half * axis, centre + half * axis, size[:, 0].copy())


def _point_segment_distance_xy(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    ab = b - a
    ap = p - a
    t = (ap * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-18)
    r = ap - np.minimum(np.maximum(t, 0.0), 1.0)[:, None] * ab
    return np.sqrt((r * r).sum(1))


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
        self._sel_h = _as_slice(human_geoms)
        self._sel_r = _as_slice(robot_geoms)
        self._rh = model.geom_rbound[human_geoms][:, None]
        self._rr = model.geom_rbound[robot_geoms][None, :]
        self._rhr = self._rh + self._rr
        self._fromto = np.zeros(6)
        self._skip = 0

    def lower_bounds(self, data: mujoco.MjData) -> FloatArray:
        """Sphere lower bounds of every pair's distance [m], shape (h, r)."""
        ph = data.geom_xpos[self._sel_h][:, None, :]
        pr = data.geom_xpos[self._sel_r][None, :, :]
        diff = ph - pr
        return np.sqrt((diff * diff).sum(2)) - self._rhr

    def distance(self, data: mujoco.MjData, cap_m: float) -> float:
        """min(true distance, cap_m) [m]: exact for pairs whose bound is below ``cap_m``."""
        return self._exact(data, self.lower_bounds(data), cap_m)

    def _exact(self, data: mujoco.MjData, lb: FloatArray, cap_m: float) -> float:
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

    def capped_distance(
        self, data: mujoco.MjData, cap_m: float, closing_m_per_call: float = 0.008
    ) -> float:
        """``distance(data, cap_m)`` for a call every step, skipping provably-far steps.

        While the sphere bounds say every pair is at least ``cap_m + k·closing`` apart, the next
        k calls return ``cap_m`` without any work: ``closing_m_per_call`` bounds how much nearer
        human and robot can get per call (8 mm per 1 ms step: 4 m/s each, above anything the
        scenarios script, fast intrusions included).
        """
        if self._skip > 0:
            self._skip -= 1
            return cap_m
        lb = self.lower_bounds(data)
        lb_min = float(lb.min())
        if lb_min >= cap_m:
            self._skip = int((lb_min - cap_m) / closing_m_per_call)
            return cap_m
        return self._exact(data, lb, cap_m)

    def note_lower_bound(
        self, distance_m: float, cap_m: float, closing_m_per_call: float = 0.008
    ) -> None:
        """A known lower bound of the true distance lets ``capped_distance`` skip more calls."""
        self._skip = max(self._skip, int((distance_m - cap_m) / closing_m_per_call))

    def in_contact(self, data: mujoco.MjData) -> bool:
        return self.distance(data, self.near_m) <= 0.0
