"""``check``: run scenarios in parallel and compare each summary with its expectations.

This is the regression on braking before contact: every scenario of the library states what
must hold (``[expect]`` in its TOML file) and ``check`` fails when one of them does not. The
worker task and the text tables are ``compare``'s and ``run``'s too.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from safety_sim.errors import ScenarioError
from safety_sim.expectations import BOUNDS, split_key
from safety_sim.outputs import write_json
from safety_sim.overrides import Overrides
from safety_sim.parallel import INTERRUPTED, TaskFailure, interrupted, progress_lines, run_local
from safety_sim.scenario import Scenario, list_scenarios, load_scenario


@dataclass(frozen=True)
class RunTask:
    """One scenario to run in a worker process, which loads ``scenario_path`` itself.

    Attributes:
        name: the run's name (for messages).
        scenario_path: absolute path of its TOML file.
        overrides: applied after loading.
        out_dir: where the worker writes ``summary.json``.
    """

    name: str
    scenario_path: str
    overrides: Overrides
    out_dir: Path


def run_task(task: RunTask) -> dict[str, Any]:
    """Worker: load, override, run; returns the summary (also written to ``out_dir``)."""
    from safety_sim.runner import run_scenario

    scenario = task.overrides.apply(load_scenario(task.scenario_path))
    return run_scenario(scenario, out_dir=task.out_dir)


@dataclass(frozen=True)
class CheckOutcome:
    """The verdict on one scenario.

    Attributes:
        name: scenario name.
        status: ``"PASS"``, ``"FAIL"`` (an expectation does not hold), ``"CRASH"`` (the run
            raised or its worker died) or ``"INTERRUPTED"`` (Ctrl-C: stopped or never run).
        n_expectations: number of expectations in the scenario.
        failures: one ``"figure = actual, expected ..."`` text per failing expectation, or the
            error for a crash.
        sim_time_s: simulated time [s] (0 for a crash).
        wall_time_s: wall time of the run in its worker [s] (0 for a crash).
    """

    name: str
    status: str
    n_expectations: int
    failures: tuple[str, ...]
    sim_time_s: float
    wall_time_s: float

    @property
    def passed(self) -> bool:
        return self.status == "PASS"


def select_scenarios(names: Sequence[str], tag: str | None) -> list[Scenario]:
    """The scenarios named (all in ``scenarios/`` if none), keeping those tagged ``tag``.

    Raises:
        ScenarioError: an unknown name or file, or no scenario left after the tag filter.
    """
    chosen = [load_scenario(n) for n in names] if names else list_scenarios()
    unique: dict[str, Scenario] = {}
    for s in chosen:
        unique.setdefault(str(Path(s.source_path).resolve()), s)
    selected = [s for s in unique.values() if tag is None or tag in s.tags]
    if not selected:
        tags = sorted({t for s in unique.values() for t in s.tags})
        raise ScenarioError(
            f"--tag {tag!r}: no selected scenario has it; tags in use: {', '.join(tags) or 'none'}"
        )
    return selected


def fmt(value: Any) -> str:
    """A summary figure in a table: 4 significant digits, booleans as TOML writes them, n/a."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def columns(rows: Sequence[Sequence[str]], indent: str = "") -> list[str]:
    """``rows`` as lines of left-aligned columns two spaces apart (the last column unpadded)."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    padded = ([*(f"{c:<{w}}" for c, w in zip(r[:-1], widths, strict=True)), r[-1]] for r in rows)
    return [(indent + "  ".join(cells)).rstrip() for cells in padded]


def describe_failure(row: dict[str, Any]) -> str:
    """``"min_path_progress_m: path_progress_m = 0.7011, expected >= 1000"`` for one row of a
    summary's ``expectations``."""
    key, expected, actual = row["key"], row["expected"], row["actual"]
    op, name = split_key(key)
    if op == "eq":
        return f"{key} = {fmt(actual)}, expected {fmt(expected)}"
    return f"{key}: {name} = {fmt(actual)}, expected {BOUNDS[op][1]} {fmt(expected)}"


def outcome(name: str, result: dict[str, Any] | TaskFailure) -> CheckOutcome:
    """Judge one worker result: its summary, or the failure of the task."""
    if isinstance(result, TaskFailure):
        status = "INTERRUPTED" if interrupted(result) else "CRASH"
        return CheckOutcome(name, status, 0, (result.message,), 0.0, 0.0)
    rows = result.get("expectations", [])
    sim_s, wall_s = float(result.get("sim_time_s", 0.0)), float(result.get("wall_time_s", 0.0))
    if interrupted(result):
        return CheckOutcome(name, "INTERRUPTED", len(rows), (INTERRUPTED,), sim_s, wall_s)
    if result.get("error"):
        return CheckOutcome(name, "CRASH", len(rows), (str(result["error"]),), sim_s, wall_s)
    failures = tuple(describe_failure(r) for r in rows if not r["passed"])
    status = "FAIL" if failures else "PASS"
    return CheckOutcome(name, status, len(rows), failures, sim_s, wall_s)


def format_table(outcomes: Sequence[CheckOutcome]) -> str:
    """The check table: one line per scenario, one more per extra failing expectation."""
    rows = [("scenario", "result", "expect", "sim [s]", "wall [s]", "failing figure")]
    for o in outcomes:
        n_ok = o.n_expectations - (len(o.failures) if o.status == "FAIL" else 0)
        count = f"{n_ok}/{o.n_expectations}" if o.status in ("PASS", "FAIL") else "-"
        first = o.failures[0] if o.failures else ""
        rows.append((o.name, o.status, count, f"{o.sim_time_s:.1f}", f"{o.wall_time_s:.1f}", first))
        rows.extend(("", "", "", "", "", more) for more in o.failures[1:])
    footer = f"{sum(o.passed for o in outcomes)}/{len(outcomes)} scenarios pass"
    return "\n".join([*columns(rows), footer])


def run_check(
    scenarios: Sequence[Scenario], overrides: Overrides, jobs: int, out_dir: Path
) -> list[CheckOutcome]:
    """Run ``scenarios`` in ``jobs`` processes, a progress line per finished one on stderr.

    Writes ``out_dir/<scenario>/summary.json`` per run and ``out_dir/check.json``.
    """
    names: list[str] = []
    for s in scenarios:
        names.append(s.name if s.name not in names else f"{s.name}-{len(names)}")
    tasks = [
        RunTask(n, str(Path(s.source_path).resolve()), overrides, out_dir / n)
        for n, s in zip(names, scenarios, strict=True)
    ]
    sys.stderr.write(
        f"check: {len(tasks)} scenarios, {min(jobs, len(tasks))} jobs, {overrides.describe()}, "
        f"output {out_dir}\n"
    )

    def line(i: int, result: dict[str, Any] | TaskFailure) -> str:
        o = outcome(names[i], result)
        detail = f" ({o.failures[0]})" if o.failures else ""
        return f"{o.name} {o.status} {o.wall_time_s:.1f} s{detail}"

    results = run_local(run_task, tasks, jobs, progress_lines(len(tasks), line))
    outcomes = [outcome(n, r) for n, r in zip(names, results, strict=True)]
    report = {"overrides": asdict(overrides), "outcomes": [asdict(o) for o in outcomes]}
    write_json(out_dir / "check.json", report)
    return outcomes
