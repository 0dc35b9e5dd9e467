"""``acceptance``: approaches within v_h from every direction, against a cell.

The requirement: the robot is stopped (every measured |q̇ᵢ| ≤ 0.01 rad/s) whenever a person's
true footprint is inside the workspace circle, for any approach within v_h. From a base
scenario (a *cell*: robot, task, controller, sensing, obstacles; its own humans are dropped)
:func:`generate_approaches` builds named variants, deterministically (bearing θ: 0° = +x,
counter-clockwise):

- ``radial``: from ``start_radius_m`` at θ (every ``every_deg``) straight at the base at v_h to
  ``stop_radius_m``, a pause, a turn, out of the circle;
- ``diagonal``: in at v_h on a line crossing the workspace circle at θ at
  ±``diagonal_offset_deg`` to the radial line there, to the line's point nearest the base
  (R·sin 45° away), a pause, a turn, back out the way it came (a pass through the circle would
  meet the side fences of a fenced cell);
- ``reenter``: in at v_h until the footprint is ``reenter_gap_m`` outside the circle, back out
  ``reenter_back_m`` at v_h (facing the robot), in again at v_h as ``radial``;
- ``second``: one person stands facing the robot ``second_gap_m`` outside the circle (toward the
  camera's target by default) while a second one approaches as ``radial``.

The kinds but ``radial`` take θ every ``max(every_deg, coarse_every_deg)``. Walks are at v_h or
slower, turns slow; every script's peak speed is checked (:func:`peak_speed_m_s`), so variants
respect v_h by construction.

Start timing: each script opens with a pause chosen so that the person's predicted footprint
(:func:`footprint_distance_m` on the scripted capsules) first enters the circle at the middle of
a top-speed window of the task (nominal reference speed ≥ 98 % of its maximum: the shuttle's
cruise), the first after ``min_pause_s``; ``delays`` = n takes n successive windows (the
shuttle's segments alternate direction). The times are nominal: a robot already slowed by the
person (``reenter``'s second entry, ``second``'s standing person) lags its reference. A task
without windows (teleop) gets ``min_pause_s`` (+ 0.5 s per delay). A variant runs until its
script ends plus ``tail_s``.

A candidate the scenario validation rejects (a ScenarioError, e.g. a path through a wall) is
skipped and counted. :func:`run_acceptance` runs and judges them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from safety_sim.check import fmt
from safety_sim.errors import ScenarioError
from safety_sim.human import HumanMotion
from safety_sim.outputs import write_json
from safety_sim.overrides import Overrides
from safety_sim.scenario import HumanSpec, PhaseSpec, Scenario
from safety_sim.scenario import _validate as validate  # the loader's checks; ScenarioError
from safety_sim.sweep import UNSAFE, format_counts, outcome, parse_choices, report, run_rows
from safety_sim.variants import first_entry_s, footprint_distance_m, peak_speed_m_s, round4

KINDS = ("radial", "diagonal", "reenter", "second")
XY = Sequence[float] | NDArray[np.float64]  # a point on the floor (x, y) [m]
TOP_SPEED_FRACTION = 0.98  # a top-speed window: nominal reference speed at least this · max
ACCEPTANCE_EXPECT = {"workspace_entry": True, "stopped_before_workspace_entry": True,
                     "contact_while_moving": False, "human_respects_v_h": True}  # fmt: skip


@dataclass(frozen=True)
class ApproachSettings:
    """What :func:`generate_approaches` builds (distances from the base axis [m], speeds [m/s]).

    Attributes:
        kinds: a subset of ``KINDS``.
        every_deg: bearing step of ``radial`` [deg].
        coarse_every_deg: the other kinds' step is ``max(every_deg, coarse_every_deg)`` [deg].
        start_radius_m: where every walk starts (inside the ±5 m floor).
        stop_radius_m: where ``radial`` / ``reenter`` / ``second`` walks end, inside the circle.
        delays: start delays per approach (successive top-speed windows of the task).
        min_pause_s: the shortest opening pause (first frames; the robot up to speed).
        dwell_s: pause at ``stop_radius_m``.
        turn_s: duration of the 180° turn before leaving.
        leave_speed_m_s: walking speed out of the circle.
        leave_clear_m: a leaving walk ends this far outside the circle (root distance − R).
        diagonal_offset_deg: ``diagonal``'s angle to the radial line where it crosses the circle.
        reenter_gap_m: ``reenter``'s first walk ends with the footprint this far outside.
        reenter_back_m: how far it then backs out.
        second_bearing_deg: where ``second``'s standing person is; None: toward the cell's
            camera target (in its view).
        second_gap_m: footprint gap of the standing person to the circle.
        second_min_sep_deg: approaches nearer than this to the standing person are not built
            (25°: the walker's path clears the standing body, 1.5 m·sin 25° > 2 · 0.26 m).
        tail_s: simulated time after the script's end.
    """

    kinds: tuple[str, ...] = KINDS
    every_deg: float = 10.0
    coarse_every_deg: float = 30.0
    start_radius_m: float = 3.5
    stop_radius_m: float = 0.45
    delays: int = 1
    min_pause_s: float = 1.0
    dwell_s: float = 1.0
    turn_s: float = 1.0
    leave_speed_m_s: float = 1.2
    leave_clear_m: float = 1.0
    diagonal_offset_deg: float = 45.0
    reenter_gap_m: float = 0.1
    reenter_back_m: float = 1.0
    second_bearing_deg: float | None = None
    second_gap_m: float = 0.6
    second_min_sep_deg: float = 25.0
    tail_s: float = 0.5

    def __post_init__(self) -> None:
        parse_kinds(",".join(self.kinds))
        for name in ("every_deg", "coarse_every_deg"):
            if not 0 < getattr(self, name) <= 360:
                raise ScenarioError(f"{name} = {getattr(self, name)}: allowed (0, 360]")
        if not 0 < self.stop_radius_m < self.start_radius_m <= 4.8:
            raise ScenarioError("start_radius_m, stop_radius_m: need 0 < stop < start <= 4.8 m")
        if self.delays < 1:
            raise ScenarioError(f"delays = {self.delays}: must be >= 1")


@dataclass(frozen=True)
class Approach:
    """One generated variant (also the task a worker runs: its scenario travels with it).

    Attributes:
        cell: the base scenario's name.
        name: the variant's name (also ``scenario.name``), e.g. ``cell-radial-030``.
        kind: one of ``KINDS``.
        bearing_deg: bearing of the approach's start (``diagonal``: of its circle crossing).
        offset_deg: ``diagonal``'s signed angle to the radial line; 0 for the others.
        delay_index: which top-speed window the entry is timed for.
        target_entry_s: the nominal time of the footprint's first entry [s].
        scenario: the cell with this approach's humans and duration.
    """

    cell: str
    name: str
    kind: str
    bearing_deg: float
    offset_deg: float
    delay_index: int
    target_entry_s: float
    scenario: Scenario

    def meta(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)[:-1]}


@dataclass(frozen=True)
class ApproachSet:
    """:func:`generate_approaches`' answer: the variants and the skipped candidates as
    ``(kind, name, reason)``."""

    cell: str
    workspace_radius_m: float
    approaches: tuple[Approach, ...]
    skipped: tuple[tuple[str, str, str], ...] = ()


def parse_kinds(text: str) -> tuple[str, ...]:
    """``"radial,second"`` -> ``("radial", "second")`` (repeats dropped); raises ScenarioError
    otherwise."""
    return tuple(dict.fromkeys(parse_choices(text, "--kinds", KINDS)))


def bearings(step_deg: float) -> tuple[float, ...]:
    """0, step, 2·step, ... below 360 [deg]."""
    n = math.ceil(360.0 / step_deg - 1e-9)
    return tuple(round(i * step_deg, 6) for i in range(n))


def workspace_radius(cell: Scenario) -> float:
    """The workspace circle's radius [m] the runner computes for ``cell``'s task (builds the
    cell's scene once)."""
    from safety_sim.runner import ClosedLoop

    gt = dataclasses.replace(cell.sensing, source="ground_truth")
    return float(ClosedLoop(dataclasses.replace(cell, sensing=gt)).workspace.radius_m)


# --- the scripts --------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def front_reach_m() -> float:
    """How far the footprint reaches ahead of the root toward a base it faces [m]."""
    far = HumanSpec(start_xy_m=(3.0, 0.0), heading_deg=180.0)
    return float(3.0 - footprint_distance_m(far, 0.0, np.zeros(1))[0])


def top_speed_times(cell: Scenario, horizon_s: float = 60.0) -> list[float]:
    """Middles of the task's top-speed windows in nominal reference time [s] (empty for a task
    without a fixed trajectory)."""
    from mink.lie import SO3

    from safety_sim.plugins import REFERENCES
    from safety_sim.scenario import task_params
    from safety_sim.trajectory import sample

    rot, rng = SO3.identity(), np.random.default_rng(0)
    task = REFERENCES.make(cell.task.kind, task_params(cell.task), rot=rot, rng=rng)
    if task.packed is None:
        return []
    t = np.arange(0.0, horizon_s, 0.004)
    speed = np.array([np.linalg.norm(sample(task.packed, rot, float(x)).twist[:3]) for x in t])
    if not np.max(speed) > 0:
        return []
    top = np.concatenate([[0], (speed >= TOP_SPEED_FRACTION * np.max(speed)).astype(int), [0]])
    starts, ends = np.flatnonzero(np.diff(top) == 1), np.flatnonzero(np.diff(top) == -1) - 1
    return [float((t[a] + t[b]) / 2) for a, b in zip(starts, ends, strict=True)]


def _pt(xy: XY) -> tuple[float, float]:
    return round4(xy[0]), round4(xy[1])


def _xy(radius_m: float, bearing_deg: float) -> tuple[float, float]:
    a = math.radians(bearing_deg)
    return _pt((radius_m * math.cos(a), radius_m * math.sin(a)))


def _outside(radius_m: float, gap_m: float) -> float:
    """The root's distance to the base [m] with the footprint, facing the base, ``gap_m``
    outside the circle of ``radius_m``."""
    return radius_m + front_reach_m() + gap_m


def _walk(to: XY, speed: float) -> PhaseSpec:
    return PhaseSpec(kind="walk", to_m=_pt(to), speed_m_s=round4(speed))


def _in_and_out(
    start: XY,
    heading_deg: float,
    near: XY,
    out: XY,
    back_deg: float,
    v_h: float,
    st: ApproachSettings,
) -> HumanSpec:
    """The walk of ``radial`` and ``diagonal``: from ``start`` facing ``heading_deg``, in at v_h
    to ``near``, a pause, a turn to ``back_deg``, out to ``out`` (points [m], headings [deg])."""
    return HumanSpec(
        start_xy_m=_pt(start),
        heading_deg=round4(heading_deg % 360.0),
        phases=(
            _walk(near, v_h),
            PhaseSpec(kind="pause", duration_s=st.dwell_s),
            PhaseSpec(kind="turn", heading_deg=round4(back_deg % 360.0), duration_s=st.turn_s),
            _walk(out, min(st.leave_speed_m_s, v_h)),
        ),
    )


def _radial(bearing: float, radius_m: float, v_h: float, st: ApproachSettings) -> HumanSpec:
    out = _xy(_outside(radius_m, st.leave_clear_m), bearing)
    start, near = _xy(st.start_radius_m, bearing), _xy(st.stop_radius_m, bearing)
    return _in_and_out(start, bearing + 180.0, near, out, bearing, v_h, st)


def _diagonal(
    bearing: float, offset: float, radius_m: float, v_h: float, st: ApproachSettings
) -> HumanSpec:
    """On the line through the circle's point at ``bearing``, ``offset`` [deg] off the radial
    line there, to the line's point nearest the base and back."""
    c = np.array(_xy(radius_m, bearing))
    a = math.radians(bearing + 180.0 + offset)
    d = np.array([math.cos(a), math.sin(a)])
    along = -float(c @ d)  # from the crossing to the line's point nearest the base
    near2 = radius_m**2 - along**2  # that point's squared distance to the base
    start = c - (-along + math.sqrt(st.start_radius_m**2 - near2)) * d  # start_radius_m out
    near = c + along * d
    out = near - math.sqrt(_outside(radius_m, st.leave_clear_m) ** 2 - near2) * d
    return _in_and_out(start, math.degrees(a), near, out, math.degrees(a) + 180.0, v_h, st)


def _reenter(bearing: float, radius_m: float, v_h: float, st: ApproachSettings) -> HumanSpec:
    base = _radial(bearing, radius_m, v_h, st)
    near = _outside(radius_m, st.reenter_gap_m)
    first = (_walk(_xy(near, bearing), v_h), _walk(_xy(near + st.reenter_back_m, bearing), v_h))
    return dataclasses.replace(base, phases=first + base.phases)


def _candidates(
    cell: Scenario, radius_m: float, st: ApproachSettings
) -> list[tuple[str, float, float, tuple[HumanSpec, ...]]]:
    """(kind, bearing, offset, humans: the timed one first) for every approach asked."""
    v_h, first = cell.controller.v_h_m_s, st.second_bearing_deg  # first: the standing person
    if first is None:  # toward the camera's target
        x, y, _ = cell.sensing.camera_target_m
        first = round4(math.degrees(math.atan2(y, x)) % 360.0)
    coarse = bearings(max(st.every_deg, st.coarse_every_deg))
    off = st.diagonal_offset_deg
    at = _xy(_outside(radius_m, st.second_gap_m), first)
    standing = HumanSpec(start_xy_m=at, heading_deg=round4((first + 180.0) % 360.0))
    apart = [b for b in coarse if abs((b - first + 180.0) % 360.0 - 180.0) >= st.second_min_sep_deg]
    out: list[tuple[str, float, float, tuple[HumanSpec, ...]]] = []
    for kind in st.kinds:
        if kind == "radial":
            out += [
                (kind, b, 0.0, (_radial(b, radius_m, v_h, st),)) for b in bearings(st.every_deg)
            ]
        elif kind == "diagonal":
            out += [
                (kind, b, o, (_diagonal(b, o, radius_m, v_h, st),))
                for b in coarse
                for o in (off, -off)
            ]
        elif kind == "reenter":
            out += [(kind, b, 0.0, (_reenter(b, radius_m, v_h, st),)) for b in coarse]
        else:
            out += [(kind, b, 0.0, (_radial(b, radius_m, v_h, st), standing)) for b in apart]
    return out


def _label(kind: str, bearing: float, offset: float, delay: int) -> str:
    b = f"{bearing:03.0f}" if float(bearing).is_integer() else f"{bearing:05.1f}"
    kind = f"{kind}{offset:+.0f}" if offset else kind
    return f"{kind}-{b}" + (f"-d{delay}" if delay else "")


def _timed(
    spec: HumanSpec, radius_m: float, windows: Sequence[float], st: ApproachSettings
) -> list[tuple[float, float]]:
    """(opening pause, nominal entry time) [s] per delay: entries at top-speed windows."""
    walk_in = first_entry_s(spec, radius_m)
    if walk_in is None:
        raise ScenarioError("the predicted footprint never enters the workspace circle")
    earliest = st.min_pause_s + walk_in
    later = [w for w in windows if w >= earliest]
    if len(later) >= st.delays:
        targets = later[: st.delays]
    else:
        targets = [earliest + 0.5 * k for k in range(st.delays)]
    return [(round(t - walk_in, 3), t) for t in targets]


def generate_approaches(
    cell: Scenario,
    settings: ApproachSettings | None = None,
    workspace_radius_m: float | None = None,
) -> ApproachSet:
    """The approach variants of ``cell`` (see the module's docstring).

    Args:
        cell: the base scenario; its humans are replaced, the rest is kept.
        settings: what to build; the defaults when None.
        workspace_radius_m: the circle's radius [m]; computed for ``cell``'s task when None.

    Returns:
        The variants in a fixed order (kind, bearing, offset, delay) and the candidates the
        scenario validation rejected, with its message.
    """
    st = settings or ApproachSettings()
    radius = workspace_radius(cell) if workspace_radius_m is None else float(workspace_radius_m)
    windows = top_speed_times(cell)
    v_h = cell.controller.v_h_m_s
    approaches, skipped = [], []
    for kind, bearing, offset, humans in _candidates(cell, radius, st):
        try:
            timing = _timed(humans[0], radius, windows, st)
        except ScenarioError as err:
            skipped.append((kind, f"{cell.name}-{_label(kind, bearing, offset, 0)}", str(err)))
            continue
        for k, (pause, entry) in enumerate(timing):
            name = f"{cell.name}-{_label(kind, bearing, offset, k)}"
            opening = (PhaseSpec(kind="pause", duration_s=pause), *humans[0].phases)
            timed = (dataclasses.replace(humans[0], phases=opening), *humans[1:])
            ends = [HumanMotion(h.script()).duration_s for h in timed]
            variant = dataclasses.replace(
                cell,
                name=name,
                description=f"acceptance {kind} approach of {cell.name}",
                duration_s=round(max(ends) + st.tail_s, 3),
                human=timed[0] if kind != "second" else timed[1],
                other_humans=(timed[0],) if kind == "second" else (),
                expect=dict(ACCEPTANCE_EXPECT),
            )
            try:
                if max(peak_speed_m_s(h) for h in timed) > v_h * (1 + 1e-6):
                    raise ScenarioError(f"a script exceeds v_h = {v_h} m/s")  # a bug
                validate(variant)
            except ScenarioError as err:
                skipped.append((kind, name, str(err)))
            else:
                approaches.append(
                    Approach(cell.name, name, kind, bearing, offset, k, round(entry, 3), variant)
                )
    return ApproachSet(cell.name, radius, tuple(approaches), tuple(skipped))


# --- running and judging ------------------------------------------------------------------


def approach_row(
    approach: Approach, summary: dict[str, Any] | None, error: str | None = None
) -> dict[str, Any]:
    """One run's row of acceptance.json: the approach, its outcome (``safety_sim.sweep.outcome``;
    ``summary`` None for a run that failed with ``error``), the circle's radius [m] and the
    humans' scripts."""
    sc, radius_m = approach.scenario, (summary or {}).get("workspace", {}).get("radius_m")
    return {
        **approach.meta(),
        "duration_s": sc.duration_s,
        **outcome(summary, error, workspace_radius_m=radius_m),
        "humans": [asdict(h) for h in (sc.human, *sc.other_humans)],
    }


def run_approach(approach: Approach) -> dict[str, Any]:
    """Worker: run one approach, return its row."""
    from safety_sim.runner import run_scenario

    return approach_row(approach, run_scenario(approach.scenario))


def cell_report(
    rows: Sequence[dict[str, Any]], skipped: Sequence[tuple[str, str, str]], kinds: Sequence[str]
) -> dict[str, Any]:
    """The sweep's tally (``safety_sim.sweep.report``, runs by name) per kind and over all
    (``"all"``), each with its number of skipped candidates; the skipped candidates."""

    def tally(kind: str | None) -> dict[str, Any]:
        counts = report([r for r in rows if kind in (None, r["kind"])], "name")
        return {**counts, "skipped": sum(kind in (None, k) for k, _, _ in skipped)}

    listed = [{"kind": k, "name": n, "reason": why} for k, n, why in skipped]
    return {"kinds": {k: tally(k) for k in kinds}, "all": tally(None), "skipped": listed}


def failed(rep: dict[str, Any]) -> bool:
    """A cell fails on an unsafe or crashed run, a person over v_h, or no run at all."""
    a = rep["all"]
    return bool(a["unsafe"] or a["crashed"] or a["over_v_h"] or a["runs"] == 0)


def format_cell(cell: str, radius_m: float, rep: dict[str, Any]) -> str:
    """One cell's table (``safety_sim.sweep.format_counts``): a line per kind and the total,
    then the unsafe runs by name; the verdict."""
    lines = [f"cell {cell}: workspace circle r = {radius_m:.3f} m"]
    lines += format_counts({**rep["kinds"], "all": rep["all"]}, "kind", f"{cell}-")
    lines.append(f"  verdict: {'FAIL' if failed(rep) else 'PASS'}")
    return "\n".join(lines)


def run_acceptance(
    cells: Sequence[Scenario],
    settings: ApproachSettings,
    overrides: Overrides,
    jobs: int,
    out_dir: Path,
) -> dict[str, Any]:
    """Generate every cell's approaches, run them all in ``jobs`` processes, judge them.

    ``overrides`` apply to the cells before generation and to every variant after (a duration
    replaces the generated one). Writes ``out_dir/acceptance.json`` (settings, per-cell reports,
    every run's row) and returns that document; ``doc["failed"]`` is the verdict (see
    :func:`failed`).
    """
    wall0 = time.perf_counter()
    sets = [generate_approaches(overrides.apply(cell), settings) for cell in cells]
    tasks = [dataclasses.replace(a, scenario=overrides.apply(a.scenario))
             for gen in sets for a in gen.approaches]  # fmt: skip
    skipped = sum(len(g.skipped) for g in sets)
    sys.stderr.write(f"acceptance: {len(cells)} cells, {len(tasks)} runs ({skipped} skipped), "
                     f"{jobs} jobs, {overrides.describe()}, output {out_dir}\n")  # fmt: skip

    def detail(row: dict[str, Any]) -> str:
        entry = "" if row["workspace_entry"] else " (no entry)"
        speed = fmt(row["robot_max_joint_speed_at_workspace_entry_rad_s"])
        return f"{entry}, max |qd| at entry {speed} rad/s"

    rows = run_rows(run_approach, approach_row, tasks, jobs, "local", lambda a: a.name, detail)
    reports = {}
    for gen in sets:
        rep = cell_report([r for r in rows if r["cell"] == gen.cell], gen.skipped, settings.kinds)
        reports[gen.cell] = {"workspace_radius_m": gen.workspace_radius_m, **rep}
    doc = {
        "settings": {
            "cells": [c.name for c in cells],
            "approaches": asdict(settings),
            "overrides": asdict(overrides),
            "jobs": jobs,
            "unsafe": UNSAFE,
            "wall_time_s": round(time.perf_counter() - wall0, 3),
        },
        "cells": reports,
        "failed": any(failed(r) for r in reports.values()),
        "runs": rows,
    }
    write_json(out_dir / "acceptance.json", doc)
    return doc
