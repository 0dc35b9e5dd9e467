"""``sweep``: N seeded random variants of a scenario's human, run in parallel, unsafe outcomes
counted.

A run is **unsafe** when the robot moved while the human's footprint was inside the workspace
circle (``unsafe_at_entry``: ``workspace_entry`` and not ``stopped_before_workspace_entry``) or
while touching it (``unsafe_at_contact``: ``contact_while_moving``).
The claim holds only for a human within v_h, so variants whose measured human speed exceeds v_h
(``human_respects_v_h`` false) are counted apart and left out of the unsafe count's denominator
and of the figures' distributions. Variants are drawn by ``safety_sim.variants``.
"""

from __future__ import annotations

import csv
import sys
import textwrap
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from safety_sim.check import columns, fmt
from safety_sim.errors import ScenarioError
from safety_sim.expectations import BOOL_FIELDS
from safety_sim.metrics import STOPPED_RAD_S
from safety_sim.outputs import figure, write_json
from safety_sim.overrides import Overrides
from safety_sim.parallel import INTERRUPTED, TaskFailure, progress_lines, run_tasks
from safety_sim.scenario import Scenario
from safety_sim.variants import VariantRanges, make_variant

T = TypeVar("T")
Row = TypeVar("Row", bound=dict[str, Any])

# The summary's boolean flags (assumption_violated is only the negation of human_respects_v_h).
FLAGS = tuple(f for f in BOOL_FIELDS if f != "assumption_violated")
FIGURES = (
    "min_separation_m",
    "min_sensed_separation_m",
    "robot_max_joint_speed_at_workspace_entry_rad_s",
    "robot_max_joint_speed_at_contact_rad_s",
    "path_progress_m",
    "tracking_error_rms_m",
    "human_max_speed_m_s",
    "first_workspace_entry_s",
)
# Figures meaningful only for runs where the event happened (else the summary reports 0).
CONDITIONAL = {
    "robot_max_joint_speed_at_workspace_entry_rad_s": "workspace_entry",
    "robot_max_joint_speed_at_contact_rad_s": "contact",
    "first_workspace_entry_s": "workspace_entry",
}
CSV_FIELDS = ("index", "unsafe", "unsafe_at_entry", "unsafe_at_contact", *FLAGS, *FIGURES)
UNSAFE = "workspace_entry and not stopped_before_workspace_entry, or contact_while_moving"
# The counts of :func:`report` a table shows (sweep and acceptance), in its order.
COUNTS = ("runs", "crashed", "over_v_h", "over_v_h_unsafe", "judged", "entries", "contacts",
          "unsafe", "unsafe_at_entry", "unsafe_at_contact")  # fmt: skip


def parse_choices(text: str, option: str, allowed: Sequence[str]) -> tuple[str, ...]:
    """``"a, b"`` -> ``("a", "b")`` (in order, repeats kept) when each is one of ``allowed``;
    raises ScenarioError naming ``option`` otherwise."""
    items = tuple(c.strip() for c in text.split(",") if c.strip())
    if not items or not set(items) <= set(allowed):
        raise ScenarioError(f"{option} {text!r}: allowed a comma-separated list of "
                            f"{', '.join(allowed)}")  # fmt: skip
    return items


@dataclass(frozen=True)
class SweepTask:
    """One variant: the base scenario travels with the task (no shared filesystem needed on a
    Ray cluster) and the worker draws the variant itself.

    Attributes:
        base: the base scenario, command-line overrides applied.
        seed: the sweep's seed.
        index: the variant's index; its generator is ``default_rng([seed, index])``.
        ranges: how far variants depart from the base human.
    """

    base: Scenario
    seed: int
    index: int
    ranges: VariantRanges = field(default_factory=VariantRanges)


def variant_of(task: SweepTask) -> Scenario:
    """The scenario the task runs (deterministic in the task)."""
    return make_variant(task.base, task.seed, task.index, task.ranges)


def outcome(
    summary: dict[str, Any] | None, error: str | None = None, **extra: Any
) -> dict[str, Any]:
    """A run's flags, figures, verdict (unsafe: see the module's docstring), ``extra``, error and
    wall time: the part of a row the sweep and ``acceptance`` share. ``summary`` None: a run that
    raised or whose worker died, with ``error``; its flags, figures and verdict are None."""
    s = summary or {}
    row: dict[str, Any] = {k: s.get(k) for k in (*FLAGS, *FIGURES)}
    if summary is None:
        row.update(unsafe=None, unsafe_at_entry=None, unsafe_at_contact=None)
    else:
        at_entry = bool(s.get("workspace_entry")) and not s.get("stopped_before_workspace_entry")
        at_contact = bool(s.get("contact_while_moving"))
        row.update(unsafe=at_entry or at_contact, unsafe_at_entry=at_entry)
        row["unsafe_at_contact"] = at_contact
    if s.get("interrupted"):  # a run Ctrl-C cut short is not judged
        row.update(unsafe=None, unsafe_at_entry=None, unsafe_at_contact=None)
        error = error or INTERRUPTED
    row.update(extra, error=error or s.get("error"), wall_time_s=s.get("wall_time_s"))
    return row


def record(
    task: SweepTask,
    summary: dict[str, Any] | None,
    error: str | None = None,
    variant: Scenario | None = None,
) -> dict[str, Any]:
    """One row of sweep.json: the variant's index, :func:`outcome` and its human script."""
    human = (variant or variant_of(task)).human
    return {"index": task.index, **outcome(summary, error), "human": asdict(human)}


def run_variant(task: SweepTask) -> dict[str, Any]:
    """Worker (local process or Ray task): draw variant ``task.index``, run it, return its row."""
    from safety_sim.runner import run_scenario

    variant = variant_of(task)
    return record(task, run_scenario(variant), variant=variant)


def run_rows(
    fn: Callable[[T], Row],
    row: Callable[[T, None, str], Row],
    tasks: Sequence[T],
    jobs: int,
    backend: str,
    label: Callable[[T], str],
    detail: Callable[[Row], str],
) -> list[Row]:
    """The rows of ``fn`` over ``tasks`` (``safety_sim.parallel.run_tasks``), in task order; a
    task that failed gets ``row(task, None, message)``. One stderr line per finished run:
    ``[k/n] <label> CRASH <message>``, else ``[k/n] <label> UNSAFE|safe<detail(row)>``."""

    def line(i: int, result: Row | TaskFailure) -> str:
        if isinstance(result, TaskFailure):
            return f"{label(tasks[i])} CRASH {result.message}"
        return f"{label(tasks[i])} {'UNSAFE' if result['unsafe'] else 'safe'}{detail(result)}"

    results = run_tasks(fn, tasks, jobs, backend, progress_lines(len(tasks), line))
    return [
        row(t, None, r.message) if isinstance(r, TaskFailure) else r
        for t, r in zip(tasks, results, strict=True)
    ]


def split(rows: Sequence[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(completed rows, judged rows): judged are the completed runs within v_h."""
    done = [r for r in rows if r["error"] is None and r["unsafe"] is not None]
    return done, [r for r in done if r["human_respects_v_h"]]


def conditional(row: dict[str, Any], key: str) -> Any:
    """Figure ``key`` of ``row``, None where it means nothing: unset, or its event
    (``CONDITIONAL``) did not happen."""
    event = CONDITIONAL.get(key)
    return None if event is not None and not row.get(event) else row.get(key)


def meaningful(rows: Sequence[dict[str, Any]], key: str) -> list[dict[str, Any]]:
    """The rows where figure ``key`` means something (:func:`conditional`)."""
    return [r for r in rows if conditional(r, key) is not None]


def spread(values: Sequence[float]) -> dict[str, Any]:
    """n, min, median and max of ``values`` (None each when there are none)."""
    keys, a = ("min", "median", "max"), np.asarray(values, dtype=float)
    if not a.size:
        return {"n": 0, **dict.fromkeys(keys)}
    return {"n": a.size, **dict(zip(keys, map(float, np.quantile(a, [0, 0.5, 1])), strict=True))}


def report(rows: Sequence[dict[str, Any]], ident: str = "index") -> dict[str, Any]:
    """Counts of outcomes and min/median/max of each figure over the judged runs (see
    :func:`split`); the unsafe, the crashed and the over-v_h runs by their ``ident`` (in row
    order). The tally of sweep.json and of each kind of a cell in acceptance.json.

    Conditional figures (speed at entry / at contact, entry time) are taken over the judged runs
    where the event happened (:func:`meaningful`).
    """
    done, judged = split(rows)
    over = [r for r in done if not r["human_respects_v_h"]]

    def n(key: str, among: Sequence[dict[str, Any]] = judged) -> int:
        return sum(bool(r[key]) for r in among)

    return {
        "runs": len(rows),
        "completed": len(done),
        "crashed": len(rows) - len(done),
        "interrupted": sum(r["error"] == INTERRUPTED for r in rows),
        "over_v_h": len(over),
        "over_v_h_unsafe": n("unsafe", over),
        "judged": len(judged),
        "unsafe": n("unsafe"),
        "unsafe_at_entry": n("unsafe_at_entry"),
        "unsafe_at_contact": n("unsafe_at_contact"),
        "entries": n("workspace_entry"),
        "contacts": n("contact"),
        "unsafe_ids": [r[ident] for r in judged if r["unsafe"]],
        "crashed_ids": [r[ident] for r in rows if r not in done],
        "over_v_h_ids": [r[ident] for r in over],
        "distributions": {k: spread([r[k] for r in meaningful(judged, k)]) for k in FIGURES},
    }


def format_counts(reps: dict[str, dict[str, Any]], first: str, prefix: str = "") -> list[str]:
    """A table of :func:`report` answers, a line per ``reps`` item (``first``: the label column's
    head): its ``COUNTS`` (and ``skipped`` if all have one), max robot speed at entry and min
    separation; then the last one's unsafe, crashed and over-v_h runs (ids without ``prefix``)."""
    keys = (*COUNTS, *(["skipped"] if all("skipped" in r for r in reps.values()) else []))
    head = (first, *keys, "max |qd| at entry", "min sep [m]")
    table = [
        (label, *(fmt(r[k]) for k in keys), fmt(r["distributions"][FIGURES[2]]["max"]),
         fmt(r["distributions"][FIGURES[0]]["min"]))
        for label, r in reps.items()
    ]  # fmt: skip
    lines = columns([head, *table], "  ")
    for what in ("unsafe", "crashed", "over_v_h"):
        if ids := [str(i).removeprefix(prefix) for i in list(reps.values())[-1][f"{what}_ids"]]:
            text = f"{what} ({len(ids)}): {', '.join(ids)}"
            lines += textwrap.wrap(text, 98, initial_indent="  ", subsequent_indent="    ")
    return lines


def format_report(rep: dict[str, Any]) -> str:
    """The counts (:func:`format_counts`) and a figure table (min / median / max over n runs)."""
    figures = [("figure", "n", "min", "median", "max")]
    for k, st in rep["distributions"].items():
        figures.append((k, *(fmt(st[s]) for s in ("n", "min", "median", "max"))))
    stopped = [f"  INTERRUPTED: {rep['interrupted']} runs stopped or not run (Ctrl-C)"]
    return "\n".join([*format_counts({"sweep": rep}, ""), *columns(figures, "  ")]
                     + (stopped if rep.get("interrupted") else []))  # fmt: skip


def write_csv(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """One line per variant: verdict, flags and figures (the human script is in sweep.json)."""
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[*CSV_FIELDS, "error"], extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def plot_histograms(rows: Sequence[dict[str, Any]], title: str, path: Path) -> None:
    """Histograms of min separation, robot speed at workspace entry and path progress (PNG),
    over the judged runs; unsafe runs are stacked in red."""
    from matplotlib.ticker import MaxNLocator

    judged = split(rows)[1]
    panels = (
        ("min_separation_m", "min separation [m]"),
        ("robot_max_joint_speed_at_workspace_entry_rad_s", "robot speed at entry [rad/s]"),
        ("path_progress_m", "path progress [m]"),
    )
    with figure(path, 1, 3, figsize=(13, 3.8)) as (fig, axes):
        for ax, (key, label) in zip(axes, panels, strict=True):
            use = meaningful(judged, key)
            safe = [r[key] for r in use if not r["unsafe"]]
            unsafe = [r[key] for r in use if r["unsafe"]]
            values = safe + unsafe
            if key.startswith("robot_max"):  # keep the "stopped" threshold in view
                ax.axvline(STOPPED_RAD_S, color="k", ls="--", lw=0.8, label="stopped")
                values.append(2 * STOPPED_RAD_S)
            if use:
                lo, hi = min(values), max(values)
                bins = np.linspace(lo, hi if hi > lo else lo + 1e-3, 21)
                ax.hist([safe, unsafe], bins=bins, stacked=True, color=["C0", "C3"])
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set(xlabel=label, ylabel="runs")
            ax.set_title(f"{label.split(' [')[0]} (n={len(use)}, unsafe {len(unsafe)})", fontsize=9)
        fig.suptitle(title)


def run_sweep(
    scenario: Scenario,
    n: int,
    seed: int,
    overrides: Overrides,
    jobs: int,
    backend: str,
    out_dir: Path,
    ranges: VariantRanges | None = None,
) -> dict[str, Any]:
    """Run ``n`` variants on ``backend``; writes sweep.json, sweep.csv and sweep_hist.png into
    ``out_dir`` and returns the report (see :func:`report`)."""
    ranges = ranges or VariantRanges()
    base = overrides.apply(scenario)
    tasks = [SweepTask(base, seed, i, ranges) for i in range(n)]
    sys.stderr.write(
        f"sweep {scenario.name}: {n} variants, seed {seed}, backend {backend}, {jobs} jobs, "
        f"{overrides.describe()}, output {out_dir}\n"
    )
    wall0 = time.perf_counter()

    def detail(row: dict[str, Any]) -> str:
        over = "" if row["human_respects_v_h"] else " (human over v_h)"
        return f"{over}, min sep {fmt(row['min_separation_m'])} m"

    rows = run_rows(
        run_variant, record, tasks, jobs, backend, lambda t: f"variant {t.index}", detail
    )
    rep = report(rows)
    settings = {
        "scenario": scenario.name,
        "scenario_path": scenario.source_path,
        "n": n,
        "seed": seed,
        "rng": "numpy.random.default_rng([seed, index]) per variant",
        "backend": backend,
        "jobs": jobs,
        "overrides": asdict(overrides),
        "ranges": asdict(ranges),
        "v_h_m_s": scenario.controller.v_h_m_s,
        "unsafe": UNSAFE,
        "wall_time_s": round(time.perf_counter() - wall0, 3),
    }
    doc = {"settings": settings, "report": rep, "runs": rows}
    write_json(out_dir / "sweep.json", doc)  # makes out_dir for sweep.csv too
    write_csv(rows, out_dir / "sweep.csv")
    title = f"{scenario.name}: {n} variants, seed {seed}"
    plot_histograms(rows, title, out_dir / "sweep_hist.png")
    return rep
