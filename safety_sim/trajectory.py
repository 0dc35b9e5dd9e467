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
from typing import Any, NamedTuple

import numpy as np
from mink.lie import SO3
from numba import carray, cfunc, njit
from numpy.typing import NDArray

from safety_sim.plugins import (
    C_SIGNATURE,
    REFERENCES,
    StepFunction,
    compiled_step_function,
    python_step_function,
)

FloatArray = NDArray[np.float64]
# The reference plug-in (plugins.REFERENCES): state [τ [s], path progress [m], last position (3)],
# inputs [α, Δt [s]], out [position [m] (3), twist scaled by α (6), nominal twist (6)]; see
# control.controller.control_step. STATE_PROGRESS is what the summary reports as path progress.
STATE_TAU, STATE_PROGRESS, N_STATE = 0, 1, 5
N_OUT = 15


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


class Reference(NamedTuple):
    """Desired end-effector state: position [m] (3,), orientation, twist (6,)
    = (linear [m/s], angular [rad/s]) in the world frame."""

    pos_m: FloatArray
    rot: SO3
    twist: FloatArray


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
        ends = pts[1:] + pts[:1]  # the last segment goes back to the first waypoint
        return [
            (p0, p1, Trapezoid1D(float(np.linalg.norm(p1 - p0)), self.v_max_m_s, self.a_max_m_s2))
            for p0, p1 in zip(pts, ends, strict=True)
        ]

    @cached_property
    def period_s(self) -> float:
        return sum(prof.duration_s + self.dwell_s for _, _, prof in self._segments)

    def sample(self, tau_s: float) -> Reference:
        return sample(self.packed(), self.rot, tau_s)

    def packed(self) -> FloatArray:
        """This trajectory for the compiled kernels (layout: :data:`PACKED_LAYOUT`), every value
        (the norms, the directions) the one :meth:`sample` uses. Raises as :attr:`period_s`
        does (ZeroDivisionError for a zero-length segment: its profile has no duration)."""
        rot_wxyz = np.asarray(self.rot.wxyz, dtype=np.float64).tolist()
        out = [float(self.period_s), *rot_wxyz, len(self._segments)]
        for p0, p1, prof in self._segments:
            # sample() never uses the direction of a zero-length segment (it returns p0, at rest)
            direction = np.zeros(3) if prof.length_m <= 0 else (p1 - p0) / prof.length_m
            out += [prof.duration_s + self.dwell_s, *_packed_profile(prof)]
            out += [*p0.tolist(), *p1.tolist(), *direction.tolist()]
        return np.array(out, dtype=np.float64)


# --- Compiled form (numba) ---------------------------------------------------------------------

_PROFILE = 5  # Trapezoid1D: length [m], a_max [m/s²], t_acc [s], v_peak [m/s], duration [s]
_SEGMENT = 1 + _PROFILE + 9  # segment time [s], profile, p0, p1, direction (3 each)

PACKED_LAYOUT = """float64 1-D; indices:
  [0] period_s  [1:5] rot wxyz (constant)  [5] n segments, then per segment k at 6 + 15 k:
  [+0] duration + dwell [s], [+1:+6] profile: length_m, a_max_m_s2, t_acc_s, v_peak_m_s,
  duration_s, [+6:+9] p0_m, [+9:+12] p1_m, [+12:+15] direction ((p1 - p0) / length, zeros
  when length <= 0)"""


def _packed_profile(prof: Trapezoid1D) -> list[float]:
    values = (prof.length_m, prof.a_max_m_s2, prof.t_acc_s, prof.v_peak_m_s, prof.duration_s)
    return [float(v) for v in values]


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
    """The packed trajectory at τ = ``tau_s``: position [m] into ``pos_out`` (3,), twist
    (linear [m/s], angular [rad/s]) into ``twist_out`` (6,)."""
    t = tau_s % packed[0]  # numba's float % is CPython's (fmod, then the divisor's sign)
    for i in range(6):
        twist_out[i] = 0.0
    n = int(packed[5])
    i = 6 + (n - 1) * _SEGMENT
    for k in range(n):
        j = 6 + k * _SEGMENT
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
    """Move τ by α·Δt: ``state`` = [τ [s], path progress [m], last position (3,) [m]] is updated
    in place (the progress grows by the step's length); the position [m] goes to ``pos_out``
    (3,), the twist scaled by α to ``twist_out`` (6,), the unscaled twist to ``nominal_out``."""
    tau_s = state[0] + alpha * dt_s
    state[0] = tau_s
    sample_into(packed, tau_s, pos_out, nominal_out)
    dx, dy, dz = pos_out[0] - state[2], pos_out[1] - state[3], pos_out[2] - state[4]
    state[1] += math.sqrt(dx * dx + dy * dy + dz * dz)
    for m in range(3):
        state[2 + m] = pos_out[m]
    for m in range(6):
        twist_out[m] = alpha * nominal_out[m]


def sample(packed: FloatArray, rot: SO3, tau_s: float) -> Reference:
    """The packed trajectory at τ = ``tau_s`` [s] (one call of :func:`sample_into`)."""
    pos, twist = np.zeros(3), np.zeros(6)
    sample_into(packed, float(tau_s), pos, twist)
    return Reference(pos, rot, twist)


@cfunc(C_SIGNATURE, cache=True)
def _packed_advance(params, state, inputs, out):  # type: ignore[no-untyped-def]
    """:func:`advance_into` as a reference plug-in; params = [len, packed...]."""
    packed = carray(params, int(params[0]) + 1)[1:]
    o = carray(out, N_OUT)
    advance_into(packed, carray(state, N_STATE), inputs[0], inputs[1], o[0:3], o[3:9], o[9:15])
    return 0


class Task(NamedTuple):
    """A built reference: its step function, the fixed orientation (w, x, y, z), and the
    end-effector positions [m] the workspace must cover (the first is the start pose)."""

    function: StepFunction
    quat_wxyz: FloatArray
    points_m: list[FloatArray]
    packed: FloatArray | None = None  # the trajectory of a packed reference (sample() it)


def _packed_task(traj: WaypointTrajectory) -> Task:
    packed = traj.packed()
    pos = sample(packed, traj.rot, 0.0).pos_m
    fn = compiled_step_function(
        _packed_advance, np.concatenate([[len(packed)], packed]), [0.0, 0.0, *pos], "packed"
    )
    taus = np.linspace(0.0, traj.period_s, 17)[:-1]
    points = [sample(packed, traj.rot, float(tau)).pos_m for tau in taus]
    return Task(fn, np.asarray(traj.rot.wxyz, dtype=float), points, packed)


@dataclass(frozen=True)
class ShuttleParams:
    """The paper's two segments parallel to Y from ``start_m`` over ``length_m``."""

    start_m: tuple[float, float, float] = (0.45, -0.35, 0.40)
    length_m: float = 0.7
    v_max_m_s: float = 0.6
    a_max_m_s2: float = 0.8
    dwell_s: float = 0.0


@dataclass(frozen=True)
class PickPlaceParams:
    """A cycle through ``waypoints_m`` with ``dwell_s`` at each."""

    waypoints_m: tuple[tuple[float, float, float], ...] = ()
    v_max_m_s: float = 0.6
    a_max_m_s2: float = 0.8
    dwell_s: float = 0.0


@dataclass(frozen=True)
class TeleopParams:
    """An operator moves the target online inside ``box_min_m``..``box_max_m``."""

    start_m: tuple[float, float, float] = (0.45, -0.35, 0.40)
    box_min_m: tuple[float, float, float] = (0.35, -0.35, 0.25)
    box_max_m: tuple[float, float, float] = (0.6, 0.35, 0.55)
    speed_m_s: float = 0.4
    smoothing_s: float = 0.2


@REFERENCES.register("shuttle", ShuttleParams)
def shuttle(p: ShuttleParams, rot: SO3, **_: Any) -> Task:
    """The two-waypoint cycle: ``start_m`` to ``start_m + (0, length_m, 0)`` and back, with
    ``dwell_s`` at each end (a negative length runs along -Y; a zero one raises
    ZeroDivisionError, as any zero-length segment does)."""
    x, y, z = p.start_m
    ends = (p.start_m, (x, y + p.length_m, z))
    return _packed_task(WaypointTrajectory(ends, rot, p.v_max_m_s, p.a_max_m_s2, p.dwell_s))


@REFERENCES.register("pick_place", PickPlaceParams)
def pick_place(p: PickPlaceParams, rot: SO3, **_: Any) -> Task:
    return _packed_task(
        WaypointTrajectory(p.waypoints_m, rot, p.v_max_m_s, p.a_max_m_s2, p.dwell_s)
    )


@REFERENCES.register("teleop", TeleopParams)
def teleop(p: TeleopParams, rot: SO3, rng: np.random.Generator, **_: Any) -> Task:
    """A teleoperation-like reference, a plain-Python plug-in: the operator moves the target
    toward goals drawn at random in the box (from the scenario's seeded generator) at
    ``speed_m_s``, with a first-order smoothing of ``smoothing_s``; the controller sees the
    current target and its velocity (no preview). The braking bounds cannot slow the operator,
    so α is ignored: the tracking error grows instead while the robot brakes."""
    lo, hi = np.asarray(p.box_min_m, float), np.asarray(p.box_max_m, float)
    vel, goal = np.zeros(3), lo + rng.random(3) * (hi - lo)

    def advance(params: FloatArray, state: FloatArray, inputs: FloatArray, out: FloatArray) -> None:
        nonlocal goal
        dt = inputs[1]
        pos = state[2:5]
        to_goal = goal - pos
        dist = float(np.linalg.norm(to_goal))
        if dist < 0.01:
            goal = lo + rng.random(3) * (hi - lo)
            to_goal = goal - pos
            dist = float(np.linalg.norm(to_goal))
        v_cmd = to_goal / max(dist, 1e-9) * min(p.speed_m_s, dist / max(dt, 1e-9))
        vel[:] += (v_cmd - vel) * min(1.0, dt / p.smoothing_s)
        step = vel * dt
        pos += step
        state[STATE_TAU] += dt
        state[STATE_PROGRESS] += float(np.linalg.norm(step))
        out[0:3], out[3:6], out[6:9], out[9:12], out[12:15] = pos, vel, 0.0, vel, 0.0

    fn = python_step_function(advance, [0.0], [0.0, 0.0, *p.start_m], 2, N_OUT, "teleop")
    corners = [np.where([i & 1, i & 2, i & 4], hi, lo) for i in range(8)]
    return Task(fn, np.asarray(rot.wxyz, dtype=float), [np.array(p.start_m, float), *corners])
