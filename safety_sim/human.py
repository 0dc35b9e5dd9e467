"""Scripted kinematic capsule human (its MJCF is ``assets/human.xml``).

A script is a list of phases evaluated in order: ``walk`` (straight to a point at a constant
speed, keeping the heading), ``pause``, ``turn`` (to a heading, at constant yaw rate), ``reach``
(one arm swings, straight, from hanging to pointing at a target) and ``retract`` (it swings
back). ``retreat`` is a walk. Every body is a mocap body, so the pose is set, never simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

PHASE_KINDS = ("walk", "pause", "turn", "reach", "retract")
ARMS = ("left", "right")
SHOULDER_OFFSET_M = {"left": np.array([0.0, 0.21, 1.42]), "right": np.array([0.0, -0.21, 1.42])}
UPPER_ARM_LENGTH_M = 0.30
HANG_DIR = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class Phase:
    """One step of the script. Fields not used by a kind keep their defaults."""

    kind: str
    to_m: tuple[float, float] | None = None  # walk target (x, y) [m]
    speed_m_s: float = 1.0  # walk speed [m/s]
    duration_s: float = 1.0  # pause / turn / reach / retract duration [s]
    heading_deg: float = 0.0  # turn target heading [deg], 0 = facing +x
    arm: str = "right"  # reach / retract
    target_m: tuple[float, float, float] | None = None  # reach target [m]


@dataclass(frozen=True)
class HumanScript:
    start_xy_m: tuple[float, float]
    heading_deg: float
    phases: tuple[Phase, ...]


@dataclass(frozen=True)
class HumanState:
    """Kinematic state at one instant."""

    root_xy_m: FloatArray  # (2,)
    heading_rad: float
    reach: dict[str, float]  # per arm, 0 hanging .. 1 pointing at its target
    targets: dict[str, FloatArray | None]


@dataclass(frozen=True)
class BodyPose:
    pos_m: FloatArray  # (3,)
    quat_wxyz: FloatArray  # (4,)


def _yaw_quat(yaw: float) -> FloatArray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _quat_from_to(a: FloatArray, b: FloatArray) -> FloatArray:
    """Shortest-arc rotation (w, x, y, z) taking unit vector a to unit vector b."""
    ax, ay, az = float(a[0]), float(a[1]), float(a[2])
    bx, by, bz = float(b[0]), float(b[1]), float(b[2])
    c = ax * bx + ay * by + az * bz
    if c < -1.0 + 1e-9:  # opposite: rotate by pi about an axis perpendicular to a
        px, py, pz = (0.0, az, -ay) if abs(ax) < 0.9 else (-az, 0.0, ax)
        n = math.sqrt(px * px + py * py + pz * pz)
        return np.array([0.0, px / n, py / n, pz / n])
    w, x, y, z = 1.0 + c, ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return np.array([w / n, x / n, y / n, z / n])


def _slerp_dir(a: FloatArray, b: FloatArray, s: float) -> FloatArray:
    omega = math.acos(max(-1.0, min(1.0, float(a @ b))))
    if omega < 1e-9:
        return b.copy()
    return (math.sin((1 - s) * omega) * a + math.sin(s * omega) * b) / math.sin(omega)


_HANG_QUAT = np.array([1.0, 0.0, 0.0, 0.0])


def _smooth(s: float) -> float:
    """Cosine ease 0 -> 1 (zero velocity at both ends)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(s, 0.0, 1.0))


class HumanMotion:
    """Evaluates a :class:`HumanScript` at any time; after the last phase the human stands still."""

    def __init__(self, script: HumanScript) -> None:
        self.script = script
        state = HumanState(
            root_xy_m=np.asarray(script.start_xy_m, dtype=float),
            heading_rad=np.deg2rad(script.heading_deg),
            reach={arm: 0.0 for arm in ARMS},
            targets={arm: None for arm in ARMS},
        )
        self._starts: list[tuple[float, float, HumanState]] = []  # (t0, duration, state at t0)
        t = 0.0
        for phase in script.phases:
            duration = self._duration(phase, state)
            self._starts.append((t, duration, state))
            state = self._advance(phase, state, duration, duration)
            t += duration
        self._end_state = state
        self.duration_s = t
        # Poses do not change during a pause or after the script: cache them per phase.
        self._static_cache: dict[tuple[int, str], dict[str, BodyPose]] = {}

    @staticmethod
    def _duration(phase: Phase, state: HumanState) -> float:
        if phase.kind == "walk":
            assert phase.to_m is not None
            dist = float(np.linalg.norm(np.asarray(phase.to_m) - state.root_xy_m))
            return dist / phase.speed_m_s
        return phase.duration_s

    def _advance(
        self, phase: Phase, state: HumanState, elapsed: float, duration: float
    ) -> HumanState:
        s = 1.0 if duration <= 0 else min(1.0, elapsed / duration)
        if phase.kind == "walk":
            assert phase.to_m is not None
            xy = state.root_xy_m + s * (np.asarray(phase.to_m) - state.root_xy_m)
            return replace(state, root_xy_m=xy)
        if phase.kind == "turn":
            target = np.deg2rad(phase.heading_deg)
            delta = (target - state.heading_rad + np.pi) % (2 * np.pi) - np.pi
            return replace(state, heading_rad=state.heading_rad + s * delta)
        if phase.kind in ("reach", "retract"):
            reach = dict(state.reach)
            targets = dict(state.targets)
            if phase.kind == "reach":
                assert phase.target_m is not None
                targets[phase.arm] = np.asarray(phase.target_m, dtype=float)
                reach[phase.arm] = state.reach[phase.arm] + _smooth(s) * (
                    1.0 - state.reach[phase.arm]
                )
            else:
                reach[phase.arm] = state.reach[phase.arm] * (1.0 - _smooth(s))
            return replace(state, reach=reach, targets=targets)
        return state  # pause

    def _phase_index(self, t_s: float) -> int:
        """Index of the phase running at ``t_s``; len(phases) after the script."""
        for k, (t0, duration, _) in enumerate(self._starts):
            if t_s < t0 + duration:
                return k
        return len(self._starts)

    def state(self, t_s: float) -> HumanState:
        k = self._phase_index(t_s)
        if k == len(self._starts):
            return self._end_state
        t0, duration, start = self._starts[k]
        return self._advance(self.script.phases[k], start, max(0.0, t_s - t0), duration)

    def body_poses(self, t_s: float, prefix: str = "human_") -> dict[str, BodyPose]:
        """Poses of the mocap bodies named in ``assets/human.xml`` at time ``t_s``, with the
        names' "human_" replaced by ``prefix`` (see ``safety_sim.scene.human_prefix``)."""
        k = self._phase_index(t_s)
        static = k == len(self._starts) or self.script.phases[k].kind == "pause"
        if static and (k, prefix) in self._static_cache:
            return self._static_cache[(k, prefix)]
        poses = self._poses(self.state(t_s), prefix)
        if static:
            self._static_cache[(k, prefix)] = poses
        return poses

    def _poses(self, st: HumanState, prefix: str) -> dict[str, BodyPose]:
        yaw_q = _yaw_quat(st.heading_rad)
        c, s = np.cos(st.heading_rad), np.sin(st.heading_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        root = np.array([st.root_xy_m[0], st.root_xy_m[1], 0.0])
        poses = {f"{prefix}root": BodyPose(root, yaw_q)}
        for arm, tag in (("left", "l"), ("right", "r")):
            shoulder = root + rot @ SHOULDER_OFFSET_M[arm]
            direction = HANG_DIR
            target = st.targets[arm]
            if target is not None and st.reach[arm] > 0.0:
                to_target = target - shoulder
                norm = np.linalg.norm(to_target)
                if norm > 1e-6:
                    direction = _slerp_dir(HANG_DIR, to_target / norm, st.reach[arm])
            q = _HANG_QUAT if direction is HANG_DIR else _quat_from_to(HANG_DIR, direction)
            poses[f"{prefix}upper_arm_{tag}"] = BodyPose(shoulder, q)
            lower = shoulder + UPPER_ARM_LENGTH_M * direction
            poses[f"{prefix}lower_arm_{tag}"] = BodyPose(lower, q)
        return poses
