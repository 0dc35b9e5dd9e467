"""Separation distance d_s (Sec. IV): the readings a source captures at its own rate.

A :class:`SeparationSource` captures a reading at its own rate (the sensors, or the human's
exact geometry); :mod:`safety_sim.timing` holds readings until they are usable
(t_capture + t_acq), uses the newest usable one, and computes the available stopping time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.ground_truth import footprint_outline_xy, human_capsules
from safety_sim.sensing.ellipse import (
    Ellipse2D,
    ellipse_circle_distance,
    min_area_enclosing_ellipse,
)
from safety_sim.workspace import WorkspaceCircle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SeparationReading:
    """One frame's result. ``distance_m`` is d_s [m] (0 when the ellipse touches the circle)."""

    t_capture_s: float
    latency_s: float  # time from capture until the reading is usable
    human_seen: bool
    distance_m: float
    ellipse: Ellipse2D | None = None
    nearest_xy_m: FloatArray | None = None  # on the ellipse: Fig. 4's purple sphere
    points_m: FloatArray | None = None  # (N, 3) human points used
    cost_s: float = 0.0
    dropped: bool = False

    @property
    def t_usable_s(self) -> float:
        return self.t_capture_s + self.latency_s


def ellipse_separation(
    points_xy_m: FloatArray, circle: WorkspaceCircle
) -> tuple[float, Ellipse2D, FloatArray]:
    """d_s [m], the circumscribed ellipse and its point nearest the circle (Sec. IV): the
    minimum-area enclosing ellipse of the points (N, 2) [m] and its distance to the workspace
    circle (0 when they overlap). Invalid points raise ``GeometryError``."""
    ellipse = min_area_enclosing_ellipse(points_xy_m)
    geo = ellipse_circle_distance(ellipse, circle.center_xy_m, circle.radius_m)
    return geo.distance_m, ellipse, geo.nearest_on_ellipse_xy


def grouped_separation(
    groups_xy_m: list[FloatArray], circle: WorkspaceCircle
) -> tuple[float, Ellipse2D, FloatArray]:
    """One ellipse per person (each group of points), d_s = the smallest distance (Sec. IV for
    each human; a single ellipse around two people would be needlessly conservative)."""
    results = [ellipse_separation(pts, circle) for pts in groups_xy_m if len(pts)]
    if not results:
        raise ValueError("no points in any group")
    return min(results, key=lambda r: r[0])  # the first of the nearest


def split_by_owner(points: FloatArray, owner: NDArray[np.int_]) -> list[FloatArray]:
    """Groups of ``points`` (N, k) by ``owner`` (N,) index."""
    return [points[owner == o] for o in np.unique(owner)]


class SeparationSource(Protocol):
    rate_hz: float

    def capture(self, data: mujoco.MjData, rng: np.random.Generator) -> SeparationReading: ...


class GroundTruthSource:
    """d_s from the human's exact capsules: the paper's metric without a sensor's errors."""

    def __init__(
        self,
        model: mujoco.MjModel,
        human_geoms: NDArray[np.int_],
        circle: WorkspaceCircle,
        rate_hz: float = 30.0,
        latency_s: float = 0.03,
        owner: NDArray[np.int_] | None = None,
    ) -> None:
        self.model, self.human_geoms, self.circle = model, human_geoms, circle
        self.rate_hz, self.latency_s = rate_hz, latency_s
        self.owner = np.zeros(len(human_geoms), dtype=int) if owner is None else owner

    def capture(self, data: mujoco.MjData, rng: np.random.Generator) -> SeparationReading:
        t0 = time.perf_counter()
        caps = human_capsules(self.model, data, self.human_geoms)
        outline = footprint_outline_xy(caps)  # rows ordered as [a of each capsule, b of each]
        n_ring = len(outline) // (2 * len(self.human_geoms))
        owner = np.repeat(np.concatenate([self.owner, self.owner]), n_ring)
        d, ellipse, nearest = grouped_separation(split_by_owner(outline, owner), self.circle)
        return SeparationReading(
            t_capture_s=float(data.time),
            latency_s=self.latency_s,
            human_seen=True,
            distance_m=d,
            ellipse=ellipse,
            nearest_xy_m=nearest,
            points_m=caps.endpoints_m,
            cost_s=time.perf_counter() - t0,
        )
