"""Scripted kinematic capsule human (its MJCF is ``assets/human.xml``).

A script is a list of phases evaluated in order: ``walk`` (straight to a point at a constant
speed, keeping the heading), ``pause``, ``turn`` (to a heading, at constant yaw rate), ``reach``
(one arm swings, straight, from hanging to pointing at a target) and ``retract`` (it swings
back). ``retreat`` is a walk. Every body is a mocap body, so the pose is set, never simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic
from numpy.typing import NDArray

from safety_sim.errors import SafetySimError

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


class BodyPose(NamedTuple):
    """A mocap body's pose (a NamedTuple: several are built every control step)."""

    pos_m: FloatArray  # (3,)
    quat_wxyz: FloatArray  # (4,)


def _yaw_quat(yaw: float) -> FloatArray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _quat_from_to(a: FloatArray, b: FloatArray) -> FloatArray:
    """Shortest-arc rotation (w, x, y, z) taking unit vector a to unit vector b."""
    return np.array(
        _quat_from_to_floats(
            float(a[0]), float(a[1]), float(a[2]), float(b[0]), float(b[1]), float(b[2])
        )
    )


def _quat_from_to_floats(
    ax: float, ay: float, az: float, bx: float, by: float, bz: float
) -> tuple[float, float, float, float]:
    """:func:`_quat_from_to` on the vectors' components; returns (w, x, y, z)."""
    c = ax * bx + ay * by + az * bz
    if c < -1.0 + 1e-9:  # opposite: rotate by pi about an axis perpendicular to a
        px, py, pz = (0.0, az, -ay) if abs(ax) < 0.9 else (-az, 0.0, ax)
        n = math.sqrt(px * px + py * py + pz * pz)
        return 0.0, px / n, py / n, pz / n
    w, x, y, z = 1.0 + c, ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


ArmGeometry = tuple[float, float, float, tuple[float, float, float, float] | None]


def _arm_geometry(
    x: float,
    y: float,
    c: float,
    sn: float,
    offset: tuple[float, float, float],
    target: tuple[float, float, float] | None,
) -> ArmGeometry:
    """Shoulder (px, py, pz) [m] for the root at (x, y) with heading cosine/sine (c, sn), and the
    unit direction to ``target`` with its angle from hanging (bx, by, bz, ω [rad]), None without
    a target or on the shoulder: ``HumanMotion._poses``'s arithmetic in floats."""
    ox, oy, oz = offset
    # root + rot @ offset: rot's zeros make numpy's sums exact in any order
    px = x + (c * ox + -sn * oy + 0.0 * oz)
    py = y + (sn * ox + c * oy + 0.0 * oz)
    pz = 0.0 + (0.0 * ox + 0.0 * oy + 1.0 * oz)
    if target is None:
        return px, py, pz, None
    v = np.array([target[0] - px, target[1] - py, target[2] - pz])
    norm = math.sqrt(float(v.dot(v)))  # np.linalg.norm's own formula (a BLAS dot)
    if not norm > 1e-6:
        return px, py, pz, None
    vx, vy, vz = v.tolist()
    bx, by, bz = vx / norm, vy / norm, vz / norm
    # _slerp_dir(HANG_DIR, b, reach)'s angle; HANG_DIR @ b is exactly -bz
    omega = math.acos(max(-1.0, min(1.0, 0.0 * bx + 0.0 * by + -1.0 * bz)))
    return px, py, pz, (bx, by, bz, omega)


def _arm_rows(geometry: ArmGeometry, reach: float) -> list[float]:
    """Rows (x y z qw qx qy qz) of an arm's upper and lower part, 14 floats, ``reach`` of the way
    from hanging to pointing along ``geometry``'s direction."""
    px, py, pz, unit = geometry
    dirx, diry, dirz = 0.0, 0.0, -1.0
    qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
    if unit is not None and reach > 0.0:
        bx, by, bz, omega = unit
        if omega < 1e-9:
            dirx, diry, dirz = bx, by, bz
        else:
            wa, wb = math.sin((1 - reach) * omega), math.sin(reach * omega)
            so = math.sin(omega)
            dirx = (wa * 0.0 + wb * bx) / so
            diry = (wa * 0.0 + wb * by) / so
            dirz = (wa * -1.0 + wb * bz) / so
        qw, qx, qy, qz = _quat_from_to_floats(0.0, 0.0, -1.0, dirx, diry, dirz)
    lx = px + UPPER_ARM_LENGTH_M * dirx
    ly = py + UPPER_ARM_LENGTH_M * diry
    lz = pz + UPPER_ARM_LENGTH_M * dirz
    return [px, py, pz, qw, qx, qy, qz, lx, ly, lz, qw, qx, qy, qz]


def _slerp_dir(a: FloatArray, b: FloatArray, s: float) -> FloatArray:
    omega = math.acos(max(-1.0, min(1.0, float(a @ b))))
    if omega < 1e-9:
        return b.copy()
    return (math.sin((1 - s) * omega) * a + math.sin(s * omega) * b) / math.sin(omega)


_HANG_QUAT = np.array([1.0, 0.0, 0.0, 0.0])
# The mocap bodies in the order body_poses lists them (left arm, then right).
_BODY_NAMES = (
    "human_root",
    "human_upper_arm_l",
    "human_lower_arm_l",
    "human_upper_arm_r",
    "human_lower_arm_r",
)
_NAMES: dict[str, tuple[str, ...]] = {}  # prefix -> _BODY_NAMES with "human_" replaced
_POS_SLICES = tuple(slice(7 * row, 7 * row + 3) for row in range(len(_BODY_NAMES)))
_QUAT_SLICES = tuple(slice(7 * row + 3, 7 * row + 7) for row in range(len(_BODY_NAMES)))
_SHOULDER_OFFSETS: tuple[tuple[float, float, float], ...] = tuple(
    (float(o[0]), float(o[1]), float(o[2])) for o in (SHOULDER_OFFSET_M[arm] for arm in ARMS)
)


def _floats3(v: FloatArray | None) -> tuple[float, float, float] | None:
    return None if v is None else (float(v[0]), float(v[1]), float(v[2]))


@intrinsic
def _fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """a * b + c rounded once (LLVM's ``fma``: one instruction on FMA hardware, else libm's)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        f64 = ir.DoubleType()
        fnty = ir.FunctionType(f64, [f64, f64, f64])
        fn = builder.module.declare_intrinsic("llvm.fma", [f64], fnty)
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True)
def _fma_py(a: float, b: float, c: float) -> float:
    return _fma(a, b, c)  # type: ignore[call-arg]  # typingctx is numba's, not an argument


_DOT_ORDER: list[int] = []  # once known: 1 = fused, 0 = plain, -1 = neither


def _dot_order() -> int:
    """How numpy's ``v.dot(v)`` (``np.linalg.norm``'s BLAS ddot) sums a 3-vector, found once by
    probing: 1 when as ``fma(z, z, fma(y, y, x * x))`` (OpenBLAS's scalar tail compiled with FMA
    contraction: this host), 0 when as ``x * x + y * y + z * z``, -1 when as neither.

    It is the one operation of ``_arm_geometry`` that numpy, not Python, performs; the plain sum
    differs from the fused one by an ulp for about one vector in five."""
    if not _DOT_ORDER:
        probes = np.random.default_rng(0).normal(size=(256, 3))
        fused = plain = True
        for v in probes:
            d = float(v.dot(v))
            x, y, z = v.tolist()
            plain = plain and d == x * x + y * y + z * z
            fused = fused and d == _fma_py(z, z, _fma_py(y, y, x * x))
        _DOT_ORDER.append(1 if fused else 0 if plain else -1)
    return _DOT_ORDER[0]


# _pose_blocks_kernel's per-phase table: HumanMotion._fast's floats, one row per phase.
_T0, _DURATION, _X, _Y, _DX, _DY, _HEADING, _D_HEADING, _REACH, _AIMABLE, _TARGET = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 12
)  # fmt: skip
# _REACH + i, _AIMABLE + i (1.0 with a target), _TARGET + 3 * i + (0, 1, 2) per arm i
_TABLE_COLUMNS = 18
_WALK, _PAUSE, _TURN, _REACH_KIND, _RETRACT = range(len(PHASE_KINDS))
_quat_from_to_kernel = njit(cache=True)(_quat_from_to_floats)  # the very same arithmetic
_SHOULDER_OFFSETS_M = np.array([SHOULDER_OFFSET_M[arm] for arm in ARMS])  # (2, 3), as ARMS


# The kernels index scalars only: an array view costs numba reference counting, ~10 ns each.
@njit(cache=True)
def _arm_rows_kernel(
    out: FloatArray,
    j: int,
    row: int,
    x: float,
    y: float,
    c: float,
    sn: float,
    offsets: FloatArray,
    aimed: bool,
    table: FloatArray,
    k: int,
    reach: float,
    fused: bool,
) -> None:
    """``_arm_geometry`` then ``_arm_rows`` of arm ``i = (row - 1) // 2`` into ``out[j, row]``
    and ``out[j, row + 1]`` (upper and lower arm, (x y z qw qx qy qz)); ``aimed`` stands for a
    target that is not None (phase ``k``'s in ``table``)."""
    i = (row - 1) // 2
    ox, oy, oz = offsets[i, 0], offsets[i, 1], offsets[i, 2]
    px = x + (c * ox + -sn * oy + 0.0 * oz)
    py = y + (sn * ox + c * oy + 0.0 * oz)
    pz = 0.0 + (0.0 * ox + 0.0 * oy + 1.0 * oz)
    dirx, diry, dirz = 0.0, 0.0, -1.0
    qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
    if aimed:
        col = _TARGET + 3 * i
        vx, vy, vz = table[k, col] - px, table[k, col + 1] - py, table[k, col + 2] - pz
        if fused:
            norm = math.sqrt(_fma(vz, vz, _fma(vy, vy, vx * vx)))  # type: ignore[call-arg]
        else:
            norm = math.sqrt(vx * vx + vy * vy + vz * vz)
        if norm > 1e-6 and reach > 0.0:
            bx, by, bz = vx / norm, vy / norm, vz / norm
            cos_omega = 0.0 * bx + 0.0 * by + -1.0 * bz
            cos_omega = cos_omega if cos_omega < 1.0 else 1.0  # Python's min(1.0, .)
            cos_omega = cos_omega if cos_omega > -1.0 else -1.0  # max(-1.0, .)
            omega = math.acos(cos_omega)
            if omega < 1e-9:
                dirx, diry, dirz = bx, by, bz
            else:
                wa, wb = math.sin((1 - reach) * omega), math.sin(reach * omega)
                so = math.sin(omega)
                dirx = (wa * 0.0 + wb * bx) / so
                diry = (wa * 0.0 + wb * by) / so
                dirz = (wa * -1.0 + wb * bz) / so
            qw, qx, qy, qz = _quat_from_to_kernel(0.0, 0.0, -1.0, dirx, diry, dirz)
    lx = px + UPPER_ARM_LENGTH_M * dirx
    ly = py + UPPER_ARM_LENGTH_M * diry
    lz = pz + UPPER_ARM_LENGTH_M * dirz
    out[j, row, 0], out[j, row, 1], out[j, row, 2] = px, py, pz
    out[j, row + 1, 0], out[j, row + 1, 1], out[j, row + 1, 2] = lx, ly, lz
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
    end_rows: FloatArray,
    fused: bool,
    out: FloatArray,
) -> None:
    """``HumanMotion._fast_poses`` (phases ``k < len(ends_s)``) or ``end_rows`` (after the
    script) for every time of ``t_s`` [s] into ``out`` (n, 5, 7), operation for operation."""
    n_phases, n_rows = ends_s.shape[0], end_rows.shape[0]
    for j in range(t_s.shape[0]):
        t = t_s[j]
        k = 0
        while k < n_phases and not t < ends_s[k]:  # HumanMotion._phase_index
            k += 1
        if k == n_phases:
            for r in range(n_rows):
                for col in range(7):
                    out[j, r, col] = end_rows[r, col]
            continue
        t0, duration = table[k, _T0], table[k, _DURATION]
        if duration <= 0:
            s = 1.0
        else:  # min(1.0, max(0.0, t - t0) / duration), with Python's min and max
            elapsed = t - t0
            elapsed = elapsed if elapsed > 0.0 else 0.0
            s = elapsed / duration
            s = s if s < 1.0 else 1.0
        x, y, heading = table[k, _X], table[k, _Y], table[k, _HEADING]
        reach_l, reach_r = table[k, _REACH], table[k, _REACH + 1]
        kind, moving = kinds[k], -1  # moving: the arm of a reach or retract
        if kind == _WALK:
            x, y = x + s * table[k, _DX], y + s * table[k, _DY]
        elif kind == _TURN:
            heading = heading + s * table[k, _D_HEADING]
        elif kind in (_REACH_KIND, _RETRACT):
            moving = arms[k]
            clipped = s if s > 0.0 else 0.0  # min(max(s, 0.0), 1.0)
            clipped = 1.0 if clipped > 1.0 else clipped
            e = 0.5 - 0.5 * math.cos(math.pi * clipped)
            r = reach_l if moving == 0 else reach_r
            r = r + e * (1.0 - r) if kind == _REACH_KIND else r * (1.0 - e)
            if moving == 0:
                reach_l = r
            else:
                reach_r = r
        c, sn = math.cos(heading), math.sin(heading)
        half = heading / 2
        out[j, 0, 0], out[j, 0, 1], out[j, 0, 2] = x, y, 0.0
        out[j, 0, 3], out[j, 0, 4], out[j, 0, 5] = math.cos(half), 0.0, 0.0
        out[j, 0, 6] = math.sin(half)
        for i in range(2):
            reach = reach_l if i == 0 else reach_r
            aimed = (reach > 0.0 or moving == i) and table[k, _AIMABLE + i] != 0.0
            _arm_rows_kernel(out, j, 1 + 2 * i, x, y, c, sn, offsets, aimed, table, k, reach, fused)


class _Timeline(NamedTuple):
    """:func:`_pose_blocks_kernel`'s inputs for one script."""

    ends_s: FloatArray  # (k,) end of each phase, summed as _phase_index sums it
    table: FloatArray  # (k, _TABLE_COLUMNS) HumanMotion._fast's floats per phase
    kinds: NDArray[np.int64]  # (k,) index in PHASE_KINDS (an unknown kind: a pause)
    arms: NDArray[np.int64]  # (k,) the arm a reach or retract moves, 0 left, 1 right
    end_rows: FloatArray  # (5, 7) the rows after the script


class BodyPoses(dict[str, BodyPose]):
    """Poses by body name, also as one ``block`` [m, -] (k, 7) of rows (x, y, z, qw, qx, qy, qz)
    in the order of ``names`` (a new block per call; the poses' arrays are views of it or, for
    bodies that did not move since, equal to its rows)."""

    __slots__ = ("block", "names")
    block: FloatArray | None  # None once the dict was changed: no longer the poses
    names: tuple[str, ...]

    def _changed(self) -> None:
        self.block = None

    def __setitem__(self, key: str, value: BodyPose) -> None:
        self._changed()
        super().__setitem__(key, value)

    def __delitem__(self, key: str) -> None:
        self._changed()
        super().__delitem__(key)

    def __ior__(self, other):  # type: ignore[no-untyped-def, override, misc]
        self._changed()
        return super().__ior__(other)

    def update(self, *args, **kwargs):  # type: ignore[no-untyped-def, override]
        self._changed()
        super().update(*args, **kwargs)

    def pop(self, *args):  # type: ignore[no-untyped-def, override]
        self._changed()
        return super().pop(*args)

    def popitem(self):  # type: ignore[no-untyped-def, override]
        self._changed()
        return super().popitem()

    def setdefault(self, *args):  # type: ignore[no-untyped-def, override]
        self._changed()
        return super().setdefault(*args)

    def clear(self) -> None:
        self._changed()
        super().clear()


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
        # Per phase, as Python floats (np.float64 arithmetic is slower, with the same results),
        # what _advance derives from the start state alone (with _advance's numpy arithmetic):
        # (t0, duration, kind, x0, y0, dx, dy, heading0, d_heading, reach (l, r), targets (l, r))
        self._fast: list[tuple] = []
        for phase, (t0, duration, st) in zip(script.phases, self._starts, strict=True):
            dx = dy = 0.0
            if phase.kind == "walk":
                d = np.asarray(phase.to_m) - st.root_xy_m
                dx, dy = float(d[0]), float(d[1])
            target = np.deg2rad(phase.heading_deg)
            d_heading = float((target - st.heading_rad + np.pi) % (2 * np.pi) - np.pi)
            targets = dict(st.targets)
            if phase.kind == "reach":
                targets[phase.arm] = np.asarray(phase.target_m, dtype=float)
            self._fast.append((
                t0, duration, phase.kind,
                float(st.root_xy_m[0]), float(st.root_xy_m[1]), dx, dy,
                float(st.heading_rad), d_heading,
                tuple(float(st.reach[arm]) for arm in ARMS),
                tuple(_floats3(targets[arm]) for arm in ARMS),
            ))  # fmt: skip
        # In a reach or retract only the moving arm changes: the other bodies' poses, per phase.
        # (rows, poses of the other bodies, the moving arm's geometry)
        self._still: dict[
            tuple[int, str], tuple[list[float], dict[int, BodyPose], ArmGeometry]
        ] = {}
        # Poses do not change during a pause or after the script: cache them per phase.
        self._static_cache: dict[tuple[int, str], dict[str, BodyPose]] = {}
        self._timeline: _Timeline | None = None  # pose_blocks' kernel inputs, once needed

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
        names' "human_" replaced by ``prefix`` (see ``safety_sim.scene.human_prefix``).

        The result is a :class:`BodyPoses` (a dict that also holds the poses as one block, so
        that ``Simulation.set_human`` writes it in two assignments). It equals
        ``_poses(state(t_s), prefix)`` (the straightforward formulation, kept as the reference
        of the tests), computed with plain floats: a 1 kHz loop pays ~1 µs per numpy call.
        :meth:`pose_blocks` gives the same rows for a whole run at once, ~30x cheaper per time.
        """
        k = self._phase_index(t_s)
        static = k == len(self._starts) or self.script.phases[k].kind == "pause"
        if static and (k, prefix) in self._static_cache:
            return self._static_cache[(k, prefix)]
        if k == len(self._starts):
            poses = self._poses(self._end_state, prefix)
        else:
            poses = self._fast_poses(k, t_s, prefix)
        if static:
            self._static_cache[(k, prefix)] = poses
        return poses

    def pose_blocks(self, t_s: FloatArray) -> FloatArray:
        """The poses of :meth:`body_poses` at every time of ``t_s`` [s], shape (n,), at once: the
        human is scripted, so a run can compute them up front.

        Returns:
            (n, 5, 7) [m, -]: per time, per mocap body in the order of ``_BODY_NAMES`` (root,
            upper and lower left arm, upper and lower right arm), (x, y, z, qw, qx, qy, qz).
            Row ``j`` is bit-identical to ``body_poses(t_s[j]).block`` (the rows of the plain
            dict that ``body_poses`` returns after the script): ``_pose_blocks_kernel`` repeats
            ``_fast_poses``' operations in their order, with libm's sin/cos/acos as ``math``
            calls them and the sum numpy's BLAS dot uses in the norm; after the script the
            rows are ``_poses``' own.
        """
        t = np.ascontiguousarray(t_s, dtype=np.float64)
        if t.ndim != 1:
            raise SafetySimError(f"pose_blocks: t_s has shape {t.shape}, expected (n,)")
        out = np.empty((t.shape[0], len(_BODY_NAMES), 7))
        order = _dot_order()
        if order < 0:  # no kernel reproduces this numpy's norm: the per-time path, exactly
            for j, tj in enumerate(t.tolist()):
                out[j] = np.array([np.concatenate(p) for p in self.body_poses(tj).values()])
            return out
        if self._timeline is None:
            self._timeline = self._timeline_arrays()
        ends, table, kinds, arms, end_rows = self._timeline
        fused = order == 1
        _pose_blocks_kernel(t, ends, table, kinds, arms, _SHOULDER_OFFSETS_M, end_rows, fused, out)
        return out

    def _timeline_arrays(self) -> _Timeline:
        """``_pose_blocks_kernel``'s inputs: per phase its end [s] (as ``_phase_index`` sums
        it), ``_fast``'s floats as a table row, kind code and moving arm; the rows after it."""
        n = len(self._fast)
        ends, table = np.empty(n), np.zeros((n, _TABLE_COLUMNS))
        kinds, arms = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
        for k, (fast, phase, (t0, duration, _)) in enumerate(
            zip(self._fast, self.script.phases, self._starts, strict=True)
        ):
            _, _, kind, x, y, dx, dy, heading, d_heading, reach, targets = fast
            ends[k] = t0 + duration
            row = table[k]
            row[[_T0, _DURATION, _X, _Y, _DX, _DY, _HEADING, _D_HEADING]] = (
                t0, duration, x, y, dx, dy, heading, d_heading
            )  # fmt: skip
            for i in (0, 1):
                row[_REACH + i] = reach[i]
                if targets[i] is not None:
                    row[_AIMABLE + i] = 1.0
                    row[_TARGET + 3 * i : _TARGET + 3 * i + 3] = targets[i]
            # an unknown kind moves nothing in _fast_poses, like a pause
            kinds[k] = PHASE_KINDS.index(kind) if kind in PHASE_KINDS else _PAUSE
            arms[k] = 0 if phase.arm == "left" else 1
        after = self._poses(self._end_state, "human_")
        end_rows = np.array([np.concatenate(p) for p in after.values()])
        return _Timeline(ends, table, kinds, arms, end_rows)

    def _fast_poses(self, k: int, t_s: float, prefix: str) -> BodyPoses:
        """``_poses(state(t_s), prefix)`` for phase ``k`` (running at ``t_s``), in plain floats.

        Every operation is the one numpy performs in ``_advance``/``_poses``, in the same order,
        so the floats are the same; the one numpy computes differently from plain Python (the BLAS
        dot inside ``np.linalg.norm``, which may use FMA) stays a numpy call.
        """
        t0, duration, kind, x, y, dx, dy, heading, d_heading, reach, targets = self._fast[k]
        s = 1.0 if duration <= 0 else min(1.0, max(0.0, t_s - t0) / duration)
        moving: tuple[int, ...] = (0, 1)  # the arms whose poses change
        if kind == "walk":
            x, y = x + s * dx, y + s * dy
        elif kind == "turn":
            heading = heading + s * d_heading
        elif kind in ("reach", "retract"):
            i = 0 if self.script.phases[k].arm == "left" else 1
            e = 0.5 - 0.5 * math.cos(math.pi * min(max(s, 0.0), 1.0))  # _smooth(s)
            r = reach[i] + e * (1.0 - reach[i]) if kind == "reach" else reach[i] * (1.0 - e)
            reach = (r, reach[1]) if i == 0 else (reach[0], r)
            moving = (i,)
        c, sn = math.cos(heading), math.sin(heading)
        names = self._names(prefix)
        still = self._still.get((k, prefix)) if len(moving) == 1 else None
        if still is None:
            half = heading / 2
            rows = [[x, y, 0.0, math.cos(half), 0.0, 0.0, math.sin(half)], [], []]
            geometries = []
            for i in (0, 1):
                # a hanging arm needs no direction, unless it is the one a reach will move
                aim = reach[i] > 0.0 or moving == (i,)
                target = targets[i] if aim else None
                geometries.append(_arm_geometry(x, y, c, sn, _SHOULDER_OFFSETS[i], target))
                rows[1 + i] = _arm_rows(geometries[i], reach[i])
            flat = rows[0] + rows[1] + rows[2]
        else:  # the root and the heading are fixed during a reach: so is the arm's geometry
            flat = list(still[0])
            i = moving[0]
            flat[7 + 14 * i : 21 + 14 * i] = _arm_rows(still[2], reach[i])
        values = np.array(flat)
        block = values.reshape(5, 7)
        items = []
        for row, name in enumerate(names):
            pose = None if still is None else still[1].get(row)
            if pose is None:  # 1-D slices of the same memory: cheaper than block[row, :3]
                pose = BodyPose(values[_POS_SLICES[row]], values[_QUAT_SLICES[row]])
            items.append((name, pose))
        poses = BodyPoses(items)  # dict's own insertion: not the overridden __setitem__
        poses.block, poses.names = block, names
        if still is None and len(moving) == 1:
            keep = {0} | {1 + 2 * j + m for j in (0, 1) if j not in moving for m in (0, 1)}
            self._still[(k, prefix)] = (
                flat,
                {row: poses[names[row]] for row in keep},
                geometries[moving[0]],
            )
        return poses

    @staticmethod
    def _names(prefix: str) -> tuple[str, ...]:
        return _NAMES.get(prefix) or _NAMES.setdefault(
            prefix, tuple(n.replace("human_", prefix, 1) for n in _BODY_NAMES)
        )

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
        self.names: tuple[str, ...] = tuple(
            name for prefix, _ in humans for name in HumanMotion._names(prefix)
        )
        self._start = -1  # first step of the chunk held
        self._blocks = np.zeros((0, len(self.names), 7))
        self._same = np.zeros(0, dtype=bool)  # row k equals the step before it

    def block(self, step: int) -> FloatArray | None:
        """Poses at step ``step`` [m, -], shape (bodies, 7), rows (x, y, z, qw, qx, qy, qz) in
        the order of ``names``; ``None`` when they equal the previous step's (a pause), so
        nothing needs writing. Steps are asked for in increasing order."""
        k = step - self._start
        if self._start < 0 or not 0 <= k < len(self._blocks):
            self._compute(step)
            k = 0
        return None if self._same[k] else self._blocks[k]

    def _compute(self, start: int, n_steps: int | None = None) -> None:
        steps = np.arange(start, start + (n_steps or self.chunk_steps))
        t_s = (steps * self.dt_s).astype(np.float64, copy=False)  # the runner's i * dt floats
        blocks = np.concatenate([m.pose_blocks(t_s) for _, m in self.humans], axis=1)
        same = np.zeros(len(blocks), dtype=bool)
        same[1:] = np.all(blocks[1:] == blocks[:-1], axis=(1, 2))
        if len(self._blocks) and start == self._start + len(self._blocks):
            same[0] = bool(np.array_equal(blocks[0], self._blocks[-1]))
        self._start, self._blocks, self._same = start, blocks, same

    def window(self, first: int, last: int) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Rows of steps ``first``..``last`` (inclusive) [m, -], shape (k, bodies, 7), and per
        row whether it equals the previous step's (as :meth:`block` returns ``None``): views
        for a compiled loop. Steps are asked for in increasing order."""
        k = first - self._start
        if self._start < 0 or k < 0 or last - self._start >= len(self._blocks):
            self._compute(first, max(self.chunk_steps, last - first + 1))
            k = 0
        stop = k + last - first + 1
        return self._blocks[k:stop], self._same[k:stop]
