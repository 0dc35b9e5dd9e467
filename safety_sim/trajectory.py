"""The paper's task (Sec. IV) and its online time scaling.

Two linear segments parallel to the Y axis (there and back), each a rest-to-rest trapezoidal
velocity profile (0.8 m/s², 0.6 m/s), at a fixed orientation, repeated. The reference advances in
its own time τ; each control step τ grows by α·Δt, where α ∈ [0, 1] is set from |q̇_brake| by the
controller (the paper's "scale the time to the next desired pose").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple, Protocol

import numpy as np
from mink.lie import SO3
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Trapezoid1D:
    """Rest-to-rest trapezoidal profile over ``length_m`` [m]."""

    length_m: float
    v_max_m_s: float = 0.6
    a_max_m_s2: float = 0.8

    @cached_property
    def t_acc_s(self) -> float:
        return min(self.v_max_m_s / self.a_max_m_s2, math.sqrt(self.length_m / self.a_max_m_s2))

    @cached_property
    def v_peak_m_s(self) -> float:
        return self.a_max_m_s2 * self.t_acc_s

    @cached_property
    def duration_s(self) -> float:
        cruise = (self.length_m - self.a_max_m_s2 * self.t_acc_s**2) / self.v_peak_m_s
        return 2 * self.t_acc_s + cruise

    def sample(self, t_s: float) -> tuple[float, float]:
        """(distance [m], speed [m/s]) along the segment at time t."""
        ta, a, vp, T = self.t_acc_s, self.a_max_m_s2, self.v_peak_m_s, self.duration_s
        t = min(max(t_s, 0.0), T)
        if t < ta:
            return 0.5 * a * t * t, a * t
        if t <= T - ta:
            return 0.5 * a * ta * ta + vp * (t - ta), vp
        r = T - t
        return self.length_m - 0.5 * a * r * r, a * r


class Reference(NamedTuple):
    """Desired end-effector state: position [m] (3,), orientation, twist (6,)
    = (linear [m/s], angular [rad/s]) in the world frame. (A NamedTuple: one is built every
    control step, and a frozen dataclass costs ~1 µs more.)"""

    pos_m: FloatArray
    rot: SO3
    twist: FloatArray


class Trajectory(Protocol):
    def sample(self, tau_s: float) -> Reference: ...


@dataclass(frozen=True)
class ShuttleTrajectory:
    """Back and forth between ``start_m`` and ``start_m + (0, length_m, 0)``, forever."""

    start_m: tuple[float, float, float]
    length_m: float
    rot: SO3
    v_max_m_s: float = 0.6
    a_max_m_s2: float = 0.8
    dwell_s: float = 0.0

    @cached_property
    def profile(self) -> Trapezoid1D:
        return Trapezoid1D(abs(self.length_m), self.v_max_m_s, self.a_max_m_s2)

    @cached_property
    def period_s(self) -> float:
        return 2 * (self.profile.duration_s + self.dwell_s)

    def sample(self, tau_s: float) -> Reference:
        prof = self.profile
        seg = prof.duration_s + self.dwell_s
        t = tau_s % self.period_s
        forward = t < seg
        s, v = prof.sample(t if forward else t - seg)
        direction = np.sign(self.length_m) or 1.0
        y0 = self.start_m[1]
        if forward:
            y, vy = y0 + direction * s, direction * v
        else:
            y, vy = y0 + direction * (prof.length_m - s), -direction * v
        pos = np.array((self.start_m[0], y, self.start_m[2]))
        twist = np.array((0.0, vy, 0.0, 0.0, 0.0, 0.0))
        return Reference(pos, self.rot, twist)


class TimeScaledReference:
    """Advances a trajectory in its own time τ, scaled by α each step; tracks path progress."""

    def __init__(self, trajectory: Trajectory) -> None:
        self.trajectory = trajectory
        self.tau_s = 0.0
        self.path_progress_m = 0.0
        self._last = trajectory.sample(0.0)
        self._last_pos_m = self._last.pos_m.tolist()  # floats: math.dist on them is cheapest

    def seek(self, tau_s: float) -> None:
        """Jump to τ = ``tau_s`` [s] without counting path progress (to replay recorded states)."""
        self.tau_s = tau_s
        self._last = self.trajectory.sample(tau_s)
        self._last_pos_m = self._last.pos_m.tolist()

    def peek(self) -> Reference:
        """Reference at the current τ with the nominal (unscaled) twist."""
        return self._last

    def advance(self, alpha: float, dt_s: float) -> Reference:
        """Move τ by α·Δt and return the reference there, its twist scaled by α."""
        self.tau_s += alpha * dt_s
        ref = self.trajectory.sample(self.tau_s)
        p = ref.pos_m.tolist()
        self.path_progress_m += math.dist(p, self._last_pos_m)
        self._last, self._last_pos_m = ref, p
        return ref if alpha == 1.0 else Reference(ref.pos_m, ref.rot, alpha * ref.twist)


@dataclass(frozen=True)
class WaypointTrajectory:
    """A closed cycle through waypoints (pick-and-place): straight rest-to-rest trapezoidal
    segments between consecutive waypoints (the last back to the first), with a dwell at each."""

    waypoints_m: tuple[tuple[float, float, float], ...]
    rot: SO3
    v_max_m_s: float = 0.6
    a_max_m_s2: float = 0.8
    dwell_s: float = 0.3

    @cached_property
    def _segments(self) -> list[tuple[FloatArray, FloatArray, Trapezoid1D]]:
        pts = [np.asarray(p, dtype=float) for p in self.waypoints_m]
        segs = []
        for i, p0 in enumerate(pts):
            p1 = pts[(i + 1) % len(pts)]
            segs.append(
                (
                    p0,
                    p1,
                    Trapezoid1D(float(np.linalg.norm(p1 - p0)), self.v_max_m_s, self.a_max_m_s2),
                )
            )
        return segs

    @cached_property
    def period_s(self) -> float:
        return sum(prof.duration_s + self.dwell_s for _, _, prof in self._segments)

    def sample(self, tau_s: float) -> Reference:
        t = tau_s % self.period_s
        segments = self._segments
        p0, p1, prof = segments[-1]
        for k, (a, b, pr) in enumerate(segments):
            seg_t = pr.duration_s + self.dwell_s
            if t < seg_t or k == len(segments) - 1:
                p0, p1, prof = a, b, pr
                break
            t -= seg_t
        if prof.length_m <= 0:
            return Reference(p0.copy(), self.rot, np.zeros(6))
        direction = (p1 - p0) / prof.length_m
        s, v = prof.sample(t)
        twist = np.concatenate([direction * v, np.zeros(3)])
        return Reference(p0 + direction * s, self.rot, twist)


class OnlineTargetReference:
    """A teleoperation-like reference: the operator's target is known only as it comes.

    The operator moves the target toward goals drawn at random in a box (from the scenario's
    seeded generator) at ``speed_m_s``, with a first-order smoothing of ``smoothing_s``; the
    controller sees the current target and its velocity (no preview). The braking bounds cannot
    slow the operator, so α is ignored: the tracking error grows instead while the robot brakes.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        rot: SO3,
        box_min_m: tuple[float, float, float],
        box_max_m: tuple[float, float, float],
        start_m: tuple[float, float, float],
        speed_m_s: float = 0.4,
        smoothing_s: float = 0.2,
    ) -> None:
        self.rng, self.rot = rng, rot
        self.lo, self.hi = np.asarray(box_min_m, float), np.asarray(box_max_m, float)
        self.speed_m_s, self.smoothing_s = speed_m_s, smoothing_s
        self.pos = np.asarray(start_m, dtype=float)
        self.vel = np.zeros(3)
        self.goal = self._draw()
        self.tau_s = 0.0
        self.path_progress_m = 0.0

    def _draw(self) -> FloatArray:
        return self.lo + self.rng.random(3) * (self.hi - self.lo)

    def peek(self) -> Reference:
        return Reference(self.pos.copy(), self.rot, np.concatenate([self.vel, np.zeros(3)]))

    def advance(self, alpha: float, dt_s: float) -> Reference:
        to_goal = self.goal - self.pos
        dist = float(np.linalg.norm(to_goal))
        if dist < 0.01:
            self.goal = self._draw()
            to_goal = self.goal - self.pos
            dist = float(np.linalg.norm(to_goal))
        v_cmd = to_goal / max(dist, 1e-9) * min(self.speed_m_s, dist / max(dt_s, 1e-9))
        self.vel += (v_cmd - self.vel) * min(1.0, dt_s / self.smoothing_s)
        step = self.vel * dt_s
        self.pos = self.pos + step
        self.path_progress_m += float(np.linalg.norm(step))
        self.tau_s += dt_s
        return self.peek()
