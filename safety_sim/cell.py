"""The cell's static layout: walls and fences, obstacles, and what a person can walk through.

A wall (a fence panel, a cell wall) is a box standing on the floor between two floor points;
sensors see it (it hides what is behind it) and a person cannot pass it. An obstacle (a cabinet,
a table) is a box too; it blocks a person's way only when it is at least ``BLOCKING_TOP_M`` tall
(a person reaches over a lower one, so the space above it is part of their footprint). Human
scripts are checked against the blocking boxes when the scenario loads: a walk whose body
(radius ``BODY_RADIUS_M`` about its path) would pass through one is an error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from safety_sim.errors import ScenarioError

FloatArray = NDArray[np.float64]
BLOCKING_TOP_M = 1.8  # ISO 13857: a structure this tall is not reached over at arm's length
BODY_RADIUS_M = 0.15  # the capsule human's torso radius: the body around its walked path


@dataclass(frozen=True)
class WallSpec:
    """A wall or fence from ``from_m`` to ``to_m`` on the floor [m], ``height_m`` tall and
    ``thickness_m`` thick."""

    from_m: tuple[float, float]
    to_m: tuple[float, float]
    height_m: float = 2.0
    thickness_m: float = 0.06


@dataclass(frozen=True)
class Box2D:
    """A box's floor rectangle: centre [m], half sizes [m] in its own frame, yaw [rad], top [m]."""

    center_xy_m: tuple[float, float]
    half_xy_m: tuple[float, float]
    yaw_rad: float
    top_m: float

    def signed_distance(self, xy_m: FloatArray) -> FloatArray:
        """Signed distance [m] of points (N, 2) to the rectangle (negative inside)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        d = np.atleast_2d(np.asarray(xy_m, float)) - np.asarray(self.center_xy_m)
        local = np.abs(np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]]))
        q = local - np.asarray(self.half_xy_m)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(np.max(q, axis=1), 0.0)


def wall_box(w: WallSpec) -> Box2D:
    dx, dy = w.to_m[0] - w.from_m[0], w.to_m[1] - w.from_m[1]
    length = math.hypot(dx, dy)
    center = ((w.from_m[0] + w.to_m[0]) / 2, (w.from_m[1] + w.to_m[1]) / 2)
    return Box2D(center, (length / 2, w.thickness_m / 2), math.atan2(dy, dx), w.height_m)


def blocking_boxes(
    walls: tuple[WallSpec, ...],
    obstacles: Sequence[tuple[Sequence[float], Sequence[float]]],
) -> tuple[Box2D, ...]:
    """The boxes a person cannot pass: every wall, and the obstacles at least BLOCKING_TOP_M tall
    (``obstacles``: (centre (3,), half sizes (3,)) pairs [m])."""
    boxes = [wall_box(w) for w in walls]
    for pos, half in obstacles:
        box = Box2D((pos[0], pos[1]), (half[0], half[1]), 0.0, pos[2] + half[2])
        if box.top_m >= BLOCKING_TOP_M:
            boxes.append(box)
    return tuple(boxes)


def check_path(
    label: str, waypoints_xy_m: list[tuple[float, float]], boxes: tuple[Box2D, ...]
) -> None:
    """Raise a one-line ScenarioError when the body about the walked polyline (its first point:
    where the person starts) meets a box."""
    for k, box in enumerate(boxes):
        if box.signed_distance(np.asarray([waypoints_xy_m[0]], dtype=float))[0] < BODY_RADIUS_M:
            raise ScenarioError(
                f"{label}.start_xy_m = {tuple(waypoints_xy_m[0])}: inside wall/obstacle {k} or "
                f"closer than the {BODY_RADIUS_M} m a person needs"
            )
    for i in range(len(waypoints_xy_m) - 1):
        a, b = np.asarray(waypoints_xy_m[i]), np.asarray(waypoints_xy_m[i + 1])
        n = max(2, int(np.linalg.norm(b - a) / 0.02) + 1)
        pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        for k, box in enumerate(boxes):
            d = box.signed_distance(pts)
            if np.any(d < BODY_RADIUS_M):
                p = pts[np.argmax(d < BODY_RADIUS_M)]
                raise ScenarioError(
                    f"{label}: the walk from {tuple(np.round(a, 2))} to {tuple(np.round(b, 2))} "
                    f"passes through wall/obstacle {k} near ({p[0]:.2f}, {p[1]:.2f}); a person "
                    f"needs {BODY_RADIUS_M} m clearance"
                )
