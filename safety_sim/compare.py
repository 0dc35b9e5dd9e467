"""``compare``: the same scenario and human script under several safety modes, side by side.

Figures per mode (from each run's summary):

- path progress [m]: arc length of the task path the reference got through
  (``path_progress_m``). Only ``braking_qp`` slows its reference down (the paper's online time
  scaling, α from |q̇_brake|); a baseline's reference runs on while its robot is held, so for
  the baselines this is the commanded progress and the robot's lag shows as tracking error;
- task time [s/m]: simulated time per metre of task path, ``sim_time_s / path_progress_m``;
  the time the task costs under that mode (lower is better; ``None`` if the robot never moved);
- tracking error RMS [m];
- min separation [m]: smallest true 3D robot-human distance;
- robot speed at workspace entry and at contact [rad/s]: largest measured |q̇ᵢ| while the
  human's footprint is inside the workspace circle / while touching; n/a in the table and the
  plot if it never happened (``sweep.conditional``).

A mode's row is sweep's outcome of its summary (flags, figures, ``unsafe``) with its ``mode``
and ``task_time_s_per_m``; compare.json lists them.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from safety_sim.check import RunTask, columns, fmt, run_task
from safety_sim.errors import ScenarioError
from safety_sim.metrics import STOPPED_RAD_S
from safety_sim.outputs import figure, write_json
from safety_sim.overrides import Overrides
from safety_sim.parallel import TaskFailure
from safety_sim.scenario import CONTROLLER_MODES, Scenario
from safety_sim.sweep import conditional, outcome, parse_choices, run_rows

COLUMNS = (
    ("path progress [m]", "path_progress_m"),
    ("task time [s/m]", "task_time_s_per_m"),
    ("track err RMS [m]", "tracking_error_rms_m"),
    ("min sep [m]", "min_separation_m"),
    ("entry speed [rad/s]", "robot_max_joint_speed_at_workspace_entry_rad_s"),
    ("contact speed [rad/s]", "robot_max_joint_speed_at_contact_rad_s"),
)


def parse_modes(text: str) -> tuple[str, ...]:
    """``"braking_qp,zones"`` -> ``("braking_qp", "zones")``; raises ScenarioError if bad."""
    modes = parse_choices(text, "--modes", CONTROLLER_MODES)
    if len(set(modes)) != len(modes):
        raise ScenarioError(f"--modes {text!r}: a mode is listed twice")
    return modes


def mode_row(mode: str, result: dict[str, Any] | TaskFailure) -> dict[str, Any]:
    """One mode's row: ``mode``, sweep's :func:`~safety_sim.sweep.outcome` of its summary and
    ``task_time_s_per_m`` (None if the robot never moved); for a failed run, its error and
    None figures."""
    if isinstance(result, TaskFailure):
        return {"mode": mode, **outcome(None, result.message, task_time_s_per_m=None)}
    progress, sim_time = result.get("path_progress_m"), result.get("sim_time_s")
    per_m = sim_time / progress if progress and sim_time is not None else None
    return {"mode": mode, **outcome(result, task_time_s_per_m=per_m)}


def run_mode(task: RunTask) -> dict[str, Any]:
    """Worker: run one mode (``task.name``) and return its :func:`mode_row`."""
    return mode_row(task.name, run_task(task))


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """One line per :func:`mode_row`; ``safe`` is "yes" when the run was not unsafe (the robot
    was still while the human was inside the workspace and while touching)."""
    lines: list[tuple[str, ...]] = [("mode", *(c for c, _ in COLUMNS), "safe")]
    for r in rows:
        cells = tuple(fmt(None if r["error"] else conditional(r, key)) for _, key in COLUMNS)
        verdict = f"CRASH: {r['error']}" if r["error"] else "NO" if r["unsafe"] else "yes"
        lines.append((r["mode"], *cells, verdict))
    return "\n".join(columns(lines))


def plot(rows: Sequence[dict[str, Any]], title: str, path: Path) -> None:
    """Bar charts of the compared figures, one panel per figure, one bar per mode (PNG)."""
    modes = [r["mode"] for r in rows]
    with figure(path, 2, 3, figsize=(12, 6.5)) as (fig, axes):
        for ax, (label, key) in zip(axes.flat, COLUMNS, strict=True):
            values = [conditional(r, key) for r in rows]
            heights = [0.0 if v is None else float(v) for v in values]
            bars = ax.bar(modes, heights, color=["C0", "C1", "C2", "C3", "C4"][: len(modes)])
            ax.bar_label(bars, labels=[fmt(v) for v in values], fontsize=8)  # n/a for None
            if key.startswith("robot_max"):
                ax.axhline(STOPPED_RAD_S, color="k", ls="--", lw=0.8, label="stopped")
                ax.legend(fontsize=7, loc="upper left")
            ax.set_title(label, fontsize=10)
            ax.tick_params(axis="x", labelsize=8)
            ax.margins(y=0.15)
        fig.suptitle(title)


def run_compare(
    scenario: Scenario, modes: Sequence[str], overrides: Overrides, jobs: int, out_dir: Path
) -> list[dict[str, Any]]:
    """Run ``scenario`` under every mode in ``jobs`` processes; writes
    ``out_dir/<mode>/summary.json``, ``out_dir/compare.json`` and ``out_dir/compare.png``."""
    path = str(Path(scenario.source_path).resolve())
    tasks = [RunTask(m, path, dataclasses.replace(overrides, mode=m), out_dir / m) for m in modes]
    sys.stderr.write(
        f"compare {scenario.name}: {', '.join(modes)}; {min(jobs, len(tasks))} jobs, "
        f"{overrides.describe()}, output {out_dir}\n"
    )

    def failed(task: RunTask, _: None, message: str) -> dict[str, Any]:
        return mode_row(task.name, TaskFailure(message))

    def detail(row: dict[str, Any]) -> str:
        return f", task time {fmt(row['task_time_s_per_m'])} s/m"

    rows = run_rows(run_mode, failed, tasks, jobs, "local", lambda t: t.name, detail)
    report = {
        "scenario": scenario.name,
        "overrides": asdict(overrides),
        "task_time_definition": "sim_time_s / path_progress_m [s per metre of task path]",
        "modes": rows,
    }
    write_json(out_dir / "compare.json", report)
    duration = overrides.duration_s or scenario.duration_s
    plot(rows, f"{scenario.name}: {duration:g} s, same human script", out_dir / "compare.png")
    return rows
