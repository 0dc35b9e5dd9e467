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
from numba import njit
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

    def packed(self) -> FloatArray:
        """This trajectory for the compiled kernels (layout: :data:`PACKED_LAYOUT`), every value
        the one :meth:`sample` uses. Raises as :attr:`period_s` does (ZeroDivisionError when
        ``length_m == 0``: a zero-length profile has no duration)."""
        prof = self.profile
        head = _packed_header(KIND_SHUTTLE, self.period_s, self.rot)
        direction = float(np.sign(self.length_m) or 1.0)
        body = [prof.duration_s + self.dwell_s, *map(float, self.start_m), direction]
        return np.array([*head, *body, *_packed_profile(prof)], dtype=np.float64)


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
        """Move τ by α·Δt and return the reference there, its twist scaled by α.

        The path progress grows by the step's length as ``math.sqrt(dx*dx + dy*dy + dz*dz)``
        [m] (not ``math.dist``, whose CPython algorithm a compiled kernel cannot reproduce bit
        for bit: :func:`advance_into` sums exactly these floats; the two differ by about an ulp,
        and the progress is a reported metric only)."""
        self.tau_s += alpha * dt_s
        ref = self.trajectory.sample(self.tau_s)
        p = ref.pos_m.tolist()
        last = self._last_pos_m
        dx, dy, dz = p[0] - last[0], p[1] - last[1], p[2] - last[2]
        self.path_progress_m += math.sqrt(dx * dx + dy * dy + dz * dz)
        self._last, self._last_pos_m = ref, p
        return ref if alpha == 1.0 else Reference(ref.pos_m, ref.rot, alpha * ref.twist)

    def state_array(self) -> FloatArray:
        """The state :func:`advance_into` advances, (5,) float64: [τ [s], path progress [m],
        last position x, y, z [m]]."""
        return np.array([self.tau_s, self.path_progress_m, *self._last_pos_m], dtype=np.float64)

    def load_state(self, state: FloatArray) -> None:
        """Take τ and the path progress from a :meth:`state_array` advanced by compiled code;
        the reference :meth:`peek` returns (and the last position) is sampled again at τ, which
        is where :func:`advance_into` left ``state[2:5]``."""
        self.tau_s = float(state[0])
        self.path_progress_m = float(state[1])
        self._last = self.trajectory.sample(self.tau_s)
        self._last_pos_m = self._last.pos_m.tolist()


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

    def packed(self) -> FloatArray:
        """This trajectory for the compiled kernels (layout: :data:`PACKED_LAYOUT`), every value
        (the norms, the directions) the one :meth:`sample` uses. Raises as :attr:`period_s`
        does (ZeroDivisionError for a zero-length segment: its profile has no duration)."""
        out = [*_packed_header(KIND_WAYPOINTS, self.period_s, self.rot), len(self._segments)]
        for p0, p1, prof in self._segments:
            # sample() never uses the direction of a zero-length segment (it returns p0, at rest)
            direction = np.zeros(3) if prof.length_m <= 0 else (p1 - p0) / prof.length_m
            out += [prof.duration_s + self.dwell_s, *_packed_profile(prof)]
            out += [*p0.tolist(), *p1.tolist(), *direction.tolist()]
        return np.array(out, dtype=np.float64)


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


# --- Compiled form (numba) ---------------------------------------------------------------------

KIND_SHUTTLE = 1
KIND_WAYPOINTS = 2
_HEADER = 6  # kind, period [s], rot (w, x, y, z)
_PROFILE = 5  # Trapezoid1D: length [m], a_max [m/s²], t_acc [s], v_peak [m/s], duration [s]
_SEGMENT = 1 + _PROFILE + 9  # segment time [s], profile, p0, p1, direction (3 each)

PACKED_LAYOUT = """float64 1-D; indices:
  [0] kind (1 shuttle, 2 waypoint cycle)  [1] period_s  [2:6] rot wxyz (constant)
  shuttle  [6] half period = profile duration + dwell [s]  [7:10] start_m  [10] direction (±1)
           [11:16] profile: length_m (|length|), a_max_m_s2, t_acc_s, v_peak_m_s, duration_s
  waypoint [6] n segments, then per segment k at 7 + 15 k: [+0] duration + dwell [s],
           [+1:+6] profile (as above), [+6:+9] p0_m, [+9:+12] p1_m, [+12:+15] direction
           ((p1 - p0) / length, zeros when length <= 0)"""


def _packed_header(kind: int, period_s: float, rot: SO3) -> list[float]:
    return [float(kind), float(period_s), *np.asarray(rot.wxyz, dtype=np.float64).tolist()]


def _packed_profile(prof: Trapezoid1D) -> list[float]:
    values = (prof.length_m, prof.a_max_m_s2, prof.t_acc_s, prof.v_peak_m_s, prof.duration_s)
    return [float(v) for v in values]


def packed_reference(ref: TimeScaledReference) -> FloatArray | None:
    """The packed trajectory of ``ref`` for :func:`sample_into` / :func:`advance_into`, or None
    when it has no compiled form (any trajectory but a shuttle or a waypoint cycle)."""
    traj = ref.trajectory
    if isinstance(traj, ShuttleTrajectory | WaypointTrajectory):
        return traj.packed()
    return None


@njit(cache=True)
def _profile_sample(packed: FloatArray, i: int, t_s: float) -> tuple[float, float]:
    """Trapezoid1D.sample of the profile packed at ``packed[i:i + 5]``: (distance [m], speed
    [m/s]); the clamp compares as Python's ``min(max(t, 0.0), T)`` does (NaN passes)."""
    length, a, ta, vp, T = packed[i], packed[i + 1], packed[i + 2], packed[i + 3], packed[i + 4]
    t = t_s
    if t < 0.0:
        t = 0.0
    if t > T:
        t = T
    if t < ta:
        return 0.5 * a * t * t, a * t
    if t <= T - ta:
        return 0.5 * a * ta * ta + vp * (t - ta), vp
    r = T - t
    return length - 0.5 * a * r * r, a * r


@njit(cache=True)
def sample_into(
    packed: FloatArray, tau_s: float, pos_out: FloatArray, twist_out: FloatArray
) -> None:
    """``trajectory.sample(tau_s)`` of a packed trajectory: position [m] into ``pos_out`` (3,),
    twist (linear [m/s], angular [rad/s]) into ``twist_out`` (6,); bit for bit."""
    t = tau_s % packed[1]  # numba's float % is CPython's (fmod, then the divisor's sign)
    for i in range(6):
        twist_out[i] = 0.0
    if packed[0] == KIND_SHUTTLE:
        seg, d = packed[6], packed[10]
        forward = t < seg
        s, v = _profile_sample(packed, 11, t if forward else t - seg)
        pos_out[0], pos_out[2] = packed[7], packed[9]
        if forward:
            pos_out[1], twist_out[1] = packed[8] + d * s, d * v
        else:
            pos_out[1], twist_out[1] = packed[8] + d * (packed[11] - s), -d * v
        return
    n = int(packed[6])
    i = 7 + (n - 1) * _SEGMENT
    for k in range(n):
        j = 7 + k * _SEGMENT
        if t < packed[j] or k == n - 1:
            i = j
            break
        t -= packed[j]
    if packed[i + 1] <= 0:
        for m in range(3):
            pos_out[m] = packed[i + 6 + m]
        return
    s, v = _profile_sample(packed, i + 1, t)
    for m in range(3):
        d = packed[i + 12 + m]
        pos_out[m] = packed[i + 6 + m] + d * s
        twist_out[m] = d * v


@njit(cache=True)
def advance_into(
    packed: FloatArray,
    state: FloatArray,
    alpha: float,
    dt_s: float,
    pos_out: FloatArray,
    twist_out: FloatArray,
    nominal_out: FloatArray,
) -> None:
    """TimeScaledReference.advance(alpha, dt_s), bit for bit: ``state`` = [τ [s], path progress
    [m], last position (3,) [m]] is updated in place; the position [m] goes to ``pos_out`` (3,),
    the twist scaled by α to ``twist_out`` (6,) (α = 1 leaves it as sampled, as 1.0·x = x), and
    the unscaled twist, what ``peek()`` returns next, to ``nominal_out`` (6,)."""
    tau_s = state[0] + alpha * dt_s
    state[0] = tau_s
    sample_into(packed, tau_s, pos_out, nominal_out)
    dx, dy, dz = pos_out[0] - state[2], pos_out[1] - state[3], pos_out[2] - state[4]
    state[1] += math.sqrt(dx * dx + dy * dy + dz * dz)
    for m in range(3):
        state[2 + m] = pos_out[m]
    for m in range(6):
        twist_out[m] = alpha * nominal_out[m]
