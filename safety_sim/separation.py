"""Separation distance d_s (Sec. IV) and the timing rules that turn it into t'_stop (Eq. 4).

A :class:`SeparationSource` captures a reading at its own rate (a depth camera, or the human's
exact geometry); the :class:`SeparationMonitor` holds readings until they are usable
(t_capture + t_acq), uses the newest usable one, and computes the available stopping time.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.braking import available_stop_time
from safety_sim.ground_truth import footprint_outline_xy, human_capsules
from safety_sim.sensing.ellipse import (
    Ellipse2D,
    ellipse_circle_distance,
    min_area_enclosing_ellipse,
)
from safety_sim.workspace import WorkspaceCircle

FloatArray = NDArray[np.float64]
TIMING_RULES = ("held", "conservative", "paper")
V_HUMAN_M_S = 1.6  # ISO/TS 15066 walking speed used by the paper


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
    best: tuple[float, Ellipse2D, FloatArray] | None = None
    for pts in groups_xy_m:
        if len(pts) == 0:
            continue
        res = ellipse_separation(pts, circle)
        if best is None or res[0] < best[0]:
            best = res
    if best is None:
        raise ValueError("no points in any group")
    return best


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


class SafetyState(NamedTuple):
    """What the braking layer knows at time t (a NamedTuple: built every control step)."""

    distance_m: float  # d_s of the reading in use [m] (inf before any)
    t_col_s: float  # d_s / v_h [s]
    t_stop_available_s: float  # Eq. (4), possibly minus the frame's age [s]
    frame_age_s: float  # t − t_capture of the reading in use [s]
    stale: bool  # no usable reading younger than the stale timeout
    reading: SeparationReading | None


class SeparationMonitor:
    """Timing of Sec. IV.

    ``paper``: t'_stop = t_col − Δt − t_acq (Eq. 4), with the reading's d_s as if it were current.
    ``conservative``: t'_stop = t_col − Δt − age, age = t − t_capture ≥ t_acq: the human may have
    approached at v_h since the frame was captured. Between frames the bound then falls and jumps
    back up at every new frame, a 30 Hz sawtooth that makes the joints chatter when it binds.
    ``held`` (default): t'_stop = t_col − Δt − max(age, t_acq + T_frame), T_frame the frame
    period: the age a frame reaches just before the next one is due. It is never less
    conservative than ``conservative`` (the subtracted time is at least the age), stays constant
    between frames that arrive on time, and ages like ``conservative`` once frames are late.
    Under every rule a reading older than ``stale_timeout_s`` is aged conservatively, so a dead
    sensor drives the bounds to zero.

    Args:
        v_h_m_s: assumed maximum human speed [m/s].
        dt_s: control period Δt [s].
        t_acq_s: sensor acquisition time [s].
        rule: ``conservative`` or ``paper``.
        stale_timeout_s: frame age beyond which the sensor counts as stale [s].
    """

    def __init__(
        self,
        v_h_m_s: float = V_HUMAN_M_S,
        dt_s: float = 0.001,
        t_acq_s: float = 0.03,
        rule: str = "held",
        stale_timeout_s: float = 0.2,
        frame_period_s: float = 1.0 / 30.0,
    ) -> None:
        if rule not in TIMING_RULES:
            raise ValueError(f"timing rule {rule!r}: allowed {', '.join(TIMING_RULES)}")
        self.v_h_m_s, self.dt_s, self.t_acq_s = v_h_m_s, dt_s, t_acq_s
        self.rule, self.stale_timeout_s = rule, stale_timeout_s
        self.frame_period_s = frame_period_s
        self._pending: deque[SeparationReading] = deque()
        self.current: SeparationReading | None = None
        self.frames_used = 0

    def push(self, reading: SeparationReading) -> None:
        self._pending.append(reading)

    def state(self, t_s: float) -> SafetyState:
        newest: SeparationReading | None = None
        while self._pending and self._pending[0].t_usable_s <= t_s + 1e-12:
            head = self._pending.popleft()
            if self.current is None or head.t_capture_s >= self.current.t_capture_s:
                newest = head
        if newest is not None:
            self.current = newest
            self.frames_used += 1
        r = self.current
        if r is None:  # nothing usable yet: assume the worst
            return SafetyState(0.0, 0.0, 0.0, np.inf, True, None)
        age = t_s - r.t_capture_s
        stale = age > self.stale_timeout_s
        t_col = r.distance_m / self.v_h_m_s
        if self.rule == "paper" and not stale:
            t_avail = available_stop_time(t_col, self.dt_s, self.t_acq_s)
        elif self.rule == "held":
            held = max(age, self.t_acq_s + self.frame_period_s)
            t_avail = available_stop_time(t_col, self.dt_s, held)
        else:
            t_avail = available_stop_time(t_col, self.dt_s, max(age, self.t_acq_s))
        return SafetyState(r.distance_m, t_col, t_avail, age, stale, r)
