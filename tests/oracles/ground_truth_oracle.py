"""Straightforward formulations of the ground truth, the oracles of tests/test_ground_truth.py
and tests/test_kernels_loop.py.

Each is the plain numpy (or plain ``mujoco`` per pair) statement of what a kernel of
``safety_sim.ground_truth`` computes; the tests compare within a tolerance, not bit for bit.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.ground_truth import Capsules, ContactMonitor
from safety_sim.workspace import WorkspaceCircle

FloatArray = NDArray[np.float64]


def human_capsules_reference(model: Any, data: Any, geoms: NDArray[np.int_]) -> Capsules:
    """The capsules of ``geoms``: centre ∓ half-length · local z axis (the third column of each
    rotation matrix), radius ``geom_size[:, 0]``."""
    geoms = np.asarray(geoms)
    centre = data.geom_xpos[geoms]
    axis = data.geom_xmat[geoms][:, 2::3]
    size = model.geom_size[geoms]
    half = size[:, 1:2]
    return Capsules(centre - half * axis, centre + half * axis, size[:, 0].copy())


def _point_segment_distance_xy(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance [m] (k,) from the point p (2,) to each segment a-b (k, 2)."""
    ab = b - a
    ap = p - a
    t = (ap * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-18)
    r = ap - np.clip(t, 0.0, 1.0)[:, None] * ab
    return np.sqrt((r * r).sum(1))


def footprint_distance_reference(capsules: Capsules, circle: WorkspaceCircle) -> float:
    """XY distance [m] from the union of the capsules' projections (stadiums) to the circle."""
    d = _point_segment_distance_xy(circle.center_xy_m, capsules.a_m[:, :2], capsules.b_m[:, :2])
    return float(np.min(d - capsules.radius_m) - circle.radius_m)


class HumanStepOracle:
    """``HumanGroundTruth.step`` restated: the footprint distance and the surface-speed bound
    (per capsule the faster end point's displacement + radius · ‖ΔR‖₂, ‖ΔR‖₂ = ‖ΔR‖_F / √2 for
    a difference of rotations) over ``dt_s``, 0 at the first call; keeps its own previous pose."""

    def __init__(
        self, model: Any, geoms: NDArray[np.int_], circle: WorkspaceCircle, dt_s: float
    ) -> None:
        self.model, self.geoms, self.circle, self.dt_s = model, np.asarray(geoms), circle, dt_s
        self.prev: tuple[FloatArray, FloatArray] | None = None

    def step(self, data: Any) -> tuple[float, float]:
        caps = human_capsules_reference(self.model, data, self.geoms)
        d_fp = footprint_distance_reference(caps, self.circle)
        ends = np.concatenate([caps.a_m, caps.b_m])
        mat = data.geom_xmat[self.geoms].reshape(len(self.geoms), 9).copy()
        speed = 0.0
        if self.prev is not None:
            k = len(caps.radius_m)
            moved = np.linalg.norm(ends - self.prev[0], axis=1)
            end = np.maximum(moved[:k], moved[k:])
            turn = np.linalg.norm(mat - self.prev[1], axis=1) / np.sqrt(2.0)
            speed = float(np.max(end + caps.radius_m * turn)) / self.dt_s
        self.prev = (ends, mat)
        return d_fp, speed


def lower_bounds_reference(monitor: ContactMonitor, data: Any) -> FloatArray:
    """Sphere lower bounds [m] (h, r): centre distance − the two bounding radii (the robot's
    grown by its margin)."""
    h, r = np.asarray(monitor.human_geoms), np.asarray(monitor.robot_geoms)
    diff = data.geom_xpos[h][:, None, :] - data.geom_xpos[r][None, :, :]
    rho = monitor.model.geom_rbound[h][:, None] + (monitor.model.geom_rbound[r] + monitor.margin_m)
    return np.linalg.norm(diff, axis=2) - rho


def distance_reference(monitor: ContactMonitor, data: Any, cap_m: float = 10.0) -> float:
    """min(cap_m, ``mj_geomDistance`` − margin over every human-robot pair) [m], every pair
    evaluated in index order, nothing skipped."""
    best = cap_m
    for h in monitor.human_geoms:
        for r, e in zip(monitor.robot_geoms, monitor.margin_m, strict=True):
            d = mujoco.mj_geomDistance(monitor.model, data, int(h), int(r), cap_m + e, None)
            best = min(best, d - e)
    return float(best)
