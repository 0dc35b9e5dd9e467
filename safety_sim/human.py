"""Scripted kinematic capsule human (its MJCF is ``assets/human.xml``).

A script (:mod:`safety_sim.script`: walk, pause, turn, reach, retract) is a list of phases
evaluated in order. Every body is a mocap body, so the pose is set, never simulated.

:class:`HumanMotion` turns the script into a table, one row per phase (its start state and what
the phase changes) and one for the state after the script. One set of kernels evaluates it:
``_phase_state`` (the state a fraction of the way through a phase; it also chains the phases'
start states), ``_state_at`` (the state at a time) and ``_pose_blocks_kernel`` (the mocap poses
at many times). :meth:`HumanMotion.body_poses` and :meth:`HumanMotion.pose_blocks` (which
:class:`HumanTimeline` calls for the 1 kHz loop) both use them, so they agree bit for bit;
``tests/test_human_timeline.py`` holds the straightforward numpy formulation they are compared
with (within 1e-12).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from safety_sim.errors import SafetySimError
from safety_sim.script import ARMS, PHASE_KINDS, HumanScript, Phase

__all__ = ["ARMS", "PHASE_KINDS", "HumanScript", "Phase"]  # the script (configuration), re-exported

FloatArray = NDArray[np.float64]

UPPER_ARM_LENGTH_M = 0.30


class BodyPose(NamedTuple):
    """A mocap body's pose (a NamedTuple: several are built every control step)."""

    pos_m: FloatArray  # (3,)
    quat_wxyz: FloatArray  # (4,)


# The mocap bodies in the order of a pose block's rows (left arm, then right).
_BODY_NAMES = (
    "human_root",
    "human_upper_arm_l",
    "human_lower_arm_l",
    "human_upper_arm_r",
    "human_lower_arm_r",
)
_SHOULDER_OFFSETS_M = np.array([[0.0, 0.21, 1.42], [0.0, -0.21, 1.42]])  # (2, 3), as ARMS

# The timeline table: one row per phase, then one for after the script (a pause). Per row: its
# start [s] and duration [s], the start state (x, y [m], heading [rad], reach per arm), what the
# phase changes (dx, dy [m] of a walk, d_heading [rad] of a turn) and per arm i whether it has a
# target (_AIMABLE + i: 1.0) and the target (_TARGET + 3 * i + (0, 1, 2) [m]).
_T0, _DURATION, _X, _Y, _DX, _DY, _HEADING, _D_HEADING, _REACH, _AIMABLE, _TARGET = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 12
)  # fmt: skip
_TABLE_COLUMNS = 18
_WALK, _PAUSE, _TURN, _REACH_KIND, _RETRACT = range(len(PHASE_KINDS))


class _Timeline(NamedTuple):
    """A script as the kernels read it."""

    ends_s: FloatArray  # (k,) end of each phase [s]
    table: FloatArray  # (k + 1, _TABLE_COLUMNS) the phases' rows, then the one after the script
    kinds: NDArray[np.int64]  # (k + 1,) index in PHASE_KINDS (an unknown kind: a pause)
    arms: NDArray[np.int64]  # (k + 1,) the arm a reach or retract moves, 0 left, 1 right


# The kernels index scalars only: an array view costs numba reference counting.
@njit(cache=True)
def _quat_from_to(
    ax: float, ay: float, az: float, bx: float, by: float, bz: float
) -> tuple[float, float, float, float]:
    """Shortest-arc rotation (w, x, y, z) taking unit vector a to unit vector b."""
    c = ax * bx + ay * by + az * bz
    if c < -1.0 + 1e-9:  # opposite: rotate by pi about an axis perpendicular to a
        if abs(ax) < 0.9:
            px, py, pz = 0.0, az, -ay
        else:
            px, py, pz = -az, 0.0, ax
        n = math.sqrt(px * px + py * py + pz * pz)
        return 0.0, px / n, py / n, pz / n
    w, x, y, z = 1.0 + c, ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


@njit(cache=True)
def _phase_state(
    table: FloatArray, kinds: NDArray[np.int64], arms: NDArray[np.int64], k: int, s: float
) -> tuple[float, float, float, float, float]:
    """The state ``s`` (0..1) of the way through row ``k``: (x, y [m], heading [rad], reach of
    the left and the right arm). A reach or retract eases with a cosine (zero velocity at both
    ends)."""
    x, y, heading = table[k, _X], table[k, _Y], table[k, _HEADING]
    reach_l, reach_r = table[k, _REACH], table[k, _REACH + 1]
    kind = kinds[k]
    if kind == _WALK:
        x, y = x + s * table[k, _DX], y + s * table[k, _DY]
    elif kind == _TURN:
        heading = heading + s * table[k, _D_HEADING]
    elif kind in (_REACH_KIND, _RETRACT):
        e = 0.5 - 0.5 * math.cos(math.pi * s)
        r = reach_l if arms[k] == 0 else reach_r
        r = r + e * (1.0 - r) if kind == _REACH_KIND else r * (1.0 - e)
        if arms[k] == 0:
            reach_l = r
        else:
            reach_r = r
    return x, y, heading, reach_l, reach_r


@njit(cache=True)
def _state_at(
    t: float,
    ends_s: FloatArray,
    table: FloatArray,
    kinds: NDArray[np.int64],
    arms: NDArray[np.int64],
) -> tuple[int, float, float, float, float, float]:
    """(row, x, y, heading, reach left, reach right) at time ``t`` [s] (see _phase_state)."""
    k = 0  # the phase running at t: the first that ends after it, else the row after the script
    while k < ends_s.shape[0] and not t < ends_s[k]:
        k += 1
    duration = table[k, _DURATION]
    s = 1.0
    if duration > 0:  # min(1.0, max(0.0, t - t0) / duration)
        elapsed = t - table[k, _T0]
        elapsed = elapsed if elapsed > 0.0 else 0.0
        s = elapsed / duration
        s = s if s < 1.0 else 1.0
    x, y, heading, reach_l, reach_r = _phase_state(table, kinds, arms, k, s)
    return k, x, y, heading, reach_l, reach_r


@njit(cache=True)
def _arm_rows(
    out: FloatArray,
    j: int,
    i: int,
    x: float,
    y: float,
    c: float,
    sn: float,
    reach: float,
    offsets: FloatArray,
    table: FloatArray,
    k: int,
) -> None:
    """Rows (x y z qw qx qy qz) of arm ``i``'s upper and lower part into ``out[j, 1 + 2 * i]``
    and ``out[j, 2 + 2 * i]``: from the shoulder, ``reach`` of the way (a slerp) from hanging
    to pointing at row ``k``'s target; hanging without a target or with it on the shoulder.
    The root is at (x, y) with its heading's cosine and sine (c, sn)."""
    ox, oy, oz = offsets[i, 0], offsets[i, 1], offsets[i, 2]
    px = x + (c * ox - sn * oy)  # root + yaw rotation of the offset
    py = y + (sn * ox + c * oy)
    pz = oz
    dirx, diry, dirz = 0.0, 0.0, -1.0  # hanging
    qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
    if reach > 0.0 and table[k, _AIMABLE + i] != 0.0:
        col = _TARGET + 3 * i
        vx, vy, vz = table[k, col] - px, table[k, col + 1] - py, table[k, col + 2] - pz
        norm = math.sqrt(vx * vx + vy * vy + vz * vz)
        if norm > 1e-6:
            bx, by, bz = vx / norm, vy / norm, vz / norm
            cos_omega = -bz  # hanging (0, 0, -1) . b, clipped to [-1, 1]
            cos_omega = cos_omega if cos_omega < 1.0 else 1.0
            cos_omega = cos_omega if cos_omega > -1.0 else -1.0
            omega = math.acos(cos_omega)
            if omega < 1e-9:
                dirx, diry, dirz = bx, by, bz
            else:
                wa, wb = math.sin((1 - reach) * omega), math.sin(reach * omega)
                so = math.sin(omega)
                dirx, diry, dirz = wb * bx / so, wb * by / so, (wb * bz - wa) / so
            qw, qx, qy, qz = _quat_from_to(0.0, 0.0, -1.0, dirx, diry, dirz)
    row = 1 + 2 * i
    out[j, row, 0], out[j, row, 1], out[j, row, 2] = px, py, pz
    out[j, row + 1, 0] = px + UPPER_ARM_LENGTH_M * dirx
    out[j, row + 1, 1] = py + UPPER_ARM_LENGTH_M * diry
    out[j, row + 1, 2] = pz + UPPER_ARM_LENGTH_M * dirz
    for r in (row, row + 1):
        out[j, r, 3], out[j, r, 4], out[j, r, 5], out[j, r, 6] = qw, qx, qy, qz


@njit(cache=True)
def _pose_blocks_kernel(
    t_s: FloatArray,
    ends_s: FloatArray,
    table: FloatArray,
    kinds: NDArray[np.int64],
    arms: NDArray[np.int64],
    offsets: FloatArray,
    out: FloatArray,
) -> None:
    """The mocap rows (x y z qw qx qy qz) of the bodies of ``_BODY_NAMES`` at every time of
    ``t_s`` [s] into ``out`` (n, 5, 7)."""
    for j in range(t_s.shape[0]):
        k, x, y, heading, reach_l, reach_r = _state_at(t_s[j], ends_s, table, kinds, arms)
        half = heading / 2
        out[j, 0, 0], out[j, 0, 1], out[j, 0, 2] = x, y, 0.0
        out[j, 0, 3], out[j, 0, 4], out[j, 0, 5] = math.cos(half), 0.0, 0.0
        out[j, 0, 6] = math.sin(half)
        c, sn = math.cos(heading), math.sin(heading)
        _arm_rows(out, j, 0, x, y, c, sn, reach_l, offsets, table, k)
        _arm_rows(out, j, 1, x, y, c, sn, reach_r, offsets, table, k)


class HumanMotion:
    """Evaluates a :class:`HumanScript` at any time; after the last phase the human stands still."""

    def __init__(self, script: HumanScript) -> None:
        self.script = script
        n = len(script.phases)
        ends, table = np.empty(n), np.zeros((n + 1, _TABLE_COLUMNS))
        kinds, arms = np.full(n + 1, _PAUSE, dtype=np.int64), np.zeros(n + 1, dtype=np.int64)
        x, y = (float(v) for v in script.start_xy_m)
        heading, reach = math.radians(script.heading_deg), [0.0, 0.0]
        targets: list[tuple[float, float, float] | None] = [None, None]
        t = 0.0

        def fill(row: FloatArray, t0: float, duration: float) -> None:
            """A row's start [s], duration [s] and start state: the current x, y, heading,
            reaches and targets."""
            row[[_T0, _DURATION, _X, _Y, _HEADING]] = t0, duration, x, y, heading
            for i, target in enumerate(targets):
                row[_REACH + i] = reach[i]
                if target is not None:
                    row[_AIMABLE + i] = 1.0
                    row[_TARGET + 3 * i : _TARGET + 3 * i + 3] = target

        for k, phase in enumerate(script.phases):
            i = 0 if phase.arm == "left" else 1
            row = table[k]
            if phase.kind == "walk":
                assert phase.to_m is not None
                dx, dy = float(phase.to_m[0]) - x, float(phase.to_m[1]) - y
                row[_DX], row[_DY] = dx, dy
                duration = math.sqrt(dx * dx + dy * dy) / phase.speed_m_s
            else:
                duration = phase.duration_s
            if phase.kind == "turn":  # the short way round
                target = math.radians(phase.heading_deg)
                row[_D_HEADING] = (target - heading + math.pi) % (2 * math.pi) - math.pi
            if phase.kind == "reach":
                assert phase.target_m is not None
                tx, ty, tz = phase.target_m
                targets[i] = (float(tx), float(ty), float(tz))
            fill(row, t, duration)
            # an unknown kind moves nothing, like a pause
            kinds[k] = PHASE_KINDS.index(phase.kind) if phase.kind in PHASE_KINDS else _PAUSE
            arms[k] = i
            ends[k] = t + duration
            x, y, heading, reach[0], reach[1] = _phase_state(table, kinds, arms, k, 1.0)
            t += duration
        fill(table[n], t, 0.0)
        self.duration_s = t
        self._timeline = _Timeline(ends, table, kinds, arms)

    @property
    def ends_s(self) -> FloatArray:
        """The end of each phase [s], shape (k,)."""
        return self._timeline.ends_s

    def body_poses(self, t_s: float, prefix: str = "human_") -> dict[str, BodyPose]:
        """Poses of the mocap bodies named in ``assets/human.xml`` at time ``t_s``, with the
        names' "human_" replaced by ``prefix`` (see ``safety_sim.scene.human_prefix``): the
        row :meth:`pose_blocks` gives for ``t_s``."""
        rows = self.pose_blocks(np.array([float(t_s)]))[0]
        return {name: BodyPose(r[:3], r[3:]) for name, r in zip(_names(prefix), rows, strict=True)}

    def pose_blocks(self, t_s: FloatArray) -> FloatArray:
        """The poses of :meth:`body_poses` at every time of ``t_s`` [s], shape (n,), at once: the
        human is scripted, so a run can compute them up front.

        Returns:
            (n, 5, 7) [m, -]: per time, per mocap body in the order of ``_BODY_NAMES`` (root,
            upper and lower left arm, upper and lower right arm), (x, y, z, qw, qx, qy, qz).
        """
        t = np.ascontiguousarray(t_s, dtype=np.float64)
        if t.ndim != 1:
            raise SafetySimError(f"pose_blocks: t_s has shape {t.shape}, expected (n,)")
        out = np.empty((t.shape[0], len(_BODY_NAMES), 7))
        _pose_blocks_kernel(t, *self._timeline, _SHOULDER_OFFSETS_M, out)
        return out


def _names(prefix: str) -> tuple[str, ...]:
    """``_BODY_NAMES`` with "human_" replaced by ``prefix``."""
    return tuple(n.replace("human_", prefix, 1) for n in _BODY_NAMES)


class HumanTimeline:
    """The mocap poses of every human of a run, one row per control step, computed a chunk of
    steps at a time by :meth:`HumanMotion.pose_blocks` instead of ``body_poses`` per step.

    Args:
        humans: (prefix, motion) per human (``safety_sim.scene.human_prefix``).
        dt_s: control period [s]; step i is at t = i · dt_s, as the runner counts.
        chunk_steps: steps computed per call (memory: 280 B per step and human).
    """

    def __init__(
        self, humans: list[tuple[str, HumanMotion]], dt_s: float, chunk_steps: int = 1000
    ) -> None:
        self.humans, self.dt_s, self.chunk_steps = humans, dt_s, max(1, int(chunk_steps))
        # mocap body names, in the order of a row's bodies
        self.names: tuple[str, ...] = tuple(name for prefix, _ in humans for name in _names(prefix))
        self._start = -1  # first step of the chunk held
        self._blocks = np.zeros((0, len(self.names), 7))
        self._same = np.zeros(0, dtype=bool)  # row k equals the step before it

    def window(self, first: int, last: int) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Rows of steps ``first``..``last`` (inclusive) [m, -], shape (k, bodies, 7), and per
        row whether it equals the previous step's (nothing to write then): views for a compiled
        loop. Steps are asked for in increasing order."""
        k = first - self._start
        if self._start < 0 or k < 0 or last - self._start >= len(self._blocks):
            steps = np.arange(first, first + max(self.chunk_steps, last - first + 1))
            t_s = (steps * self.dt_s).astype(np.float64, copy=False)  # the runner's i * dt floats
            blocks = np.concatenate([m.pose_blocks(t_s) for _, m in self.humans], axis=1)
            same = np.zeros(len(blocks), dtype=bool)
            same[1:] = np.all(blocks[1:] == blocks[:-1], axis=(1, 2))
            if len(self._blocks) and first == self._start + len(self._blocks):
                same[0] = bool(np.array_equal(blocks[0], self._blocks[-1]))
            self._start, self._blocks, self._same, k = first, blocks, same, 0
        stop = k + last - first + 1
        return self._blocks[k:stop], self._same[k:stop]
