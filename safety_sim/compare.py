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
  human's footprint is inside the workspace circle / while touching; ``None`` if it never
  happened.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from safety_sim.check import RunTask, columns, fmt, run_task
from safety_sim.errors import ScenarioError
from safety_sim.metrics import STOPPED_RAD_S
from safety_sim.overrides import Overrides
from safety_sim.parallel import TaskFailure, progress_lines, run_local
from safety_sim.scenario import CONTROLLER_MODES, Scenario


@dataclass(frozen=True)
class ModeFigures:
    """The compared figures of one mode (units in the names; see the module docstring)."""

    mode: str
    path_progress_m: float | None = None
    task_time_s_per_m: float | None = None
    tracking_error_rms_m: float | None = None
    min_separation_m: float | None = None
    speed_at_entry_rad_s: float | None = None
    speed_at_contact_rad_s: float | None = None
    stopped_before_workspace_entry: bool | None = None
    contact_while_moving: bool | None = None
    error: str | None = None


COLUMNS = (
    ("path progress [m]", "path_progress_m"),
    ("task time [s/m]", "task_time_s_per_m"),
    ("track err RMS [m]", "tracking_error_rms_m"),
    ("min sep [m]", "min_separation_m"),
    ("entry speed [rad/s]", "speed_at_entry_rad_s"),
    ("contact speed [rad/s]", "speed_at_contact_rad_s"),
)


def parse_modes(text: str) -> tuple[str, ...]:
    """``"braking_qp,zones"`` -> ``("braking_qp", "zones")``; raises ScenarioError if bad."""
    from safety_sim.sweep import parse_choices

    modes = parse_choices(text, "--modes", CONTROLLER_MODES)
    if len(set(modes)) != len(modes):
        raise ScenarioError(f"--modes {text!r}: a mode is listed twice")
    return modes


def figures(mode: str, result: dict[str, Any] | TaskFailure) -> ModeFigures:
    """The compared figures from one run's summary (all ``None`` for a failed run)."""
    if isinstance(result, TaskFailure):
        return ModeFigures(mode, error=result.message)
    progress, sim_time = result.get("path_progress_m"), result.get("sim_time_s")
    entry = result.get("robot_max_joint_speed_at_workspace_entry_rad_s")
    contact = result.get("robot_max_joint_speed_at_contact_rad_s")
    same = {f.name: result[f.name] for f in dataclasses.fields(ModeFigures) if f.name in result}
    return ModeFigures(
        **{**same, "mode": mode},
        speed_at_entry_rad_s=entry if result.get("workspace_entry") else None,
        speed_at_contact_rad_s=contact if result.get("contact") else None,
        task_time_s_per_m=sim_time / progress if progress and sim_time is not None else None,
    )


def format_table(rows: Sequence[ModeFigures]) -> str:
    """One line per mode; ``safe`` is "yes" when the robot was still at entry and at contact."""
    lines: list[tuple[str, ...]] = [("mode", *(c for c, _ in COLUMNS), "safe")]
    for r in rows:
        safe = bool(r.stopped_before_workspace_entry) and not r.contact_while_moving
        cells = tuple(fmt(None if r.error else getattr(r, attr)) for _, attr in COLUMNS)
        verdict = f"CRASH: {r.error}" if r.error else "yes" if safe else "NO"
        lines.append((r.mode, *cells, verdict))
    return "\n".join(columns(lines))


def plot(rows: Sequence[ModeFigures], title: str, path: Path) -> None:
    """Bar charts of the compared figures, one panel per figure, one bar per mode (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    modes = [r.mode for r in rows]
    for ax, (label, attr) in zip(axes.flat, COLUMNS, strict=True):
        values = [getattr(r, attr) for r in rows]
        heights = [0.0 if v is None else float(v) for v in values]
        bars = ax.bar(modes, heights, color=["C0", "C1", "C2", "C3", "C4"][: len(modes)])
        ax.bar_label(bars, labels=[fmt(v) for v in values], fontsize=8)  # n/a for None
        if attr.startswith("speed_at"):
            ax.axhline(STOPPED_RAD_S, color="k", ls="--", lw=0.8, label="stopped")
            ax.legend(fontsize=7, loc="upper left")
        ax.set_title(label, fontsize=10)
        ax.tick_params(axis="x", labelsize=8)
        ax.margins(y=0.15)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_compare(
    scenario: Scenario, modes: Sequence[str], overrides: Overrides, jobs: int, out_dir: Path
) -> list[ModeFigures]:
    """Run ``scenario`` under every mode in ``jobs`` processes; writes
    ``out_dir/<mode>/summary.json``, ``out_dir/compare.json`` and ``out_dir/compare.png``."""
    path = str(Path(scenario.source_path).resolve())
    tasks = [RunTask(m, path, dataclasses.replace(overrides, mode=m), out_dir / m) for m in modes]
    sys.stderr.write(
        f"compare {scenario.name}: {', '.join(modes)}; {min(jobs, len(tasks))} jobs, "
        f"{overrides.describe()}, output {out_dir}\n"
    )

    def line(i: int, result: dict[str, Any] | TaskFailure) -> str:
        return f"{modes[i]} {result.message if isinstance(result, TaskFailure) else 'done'}"

    results = run_local(run_task, tasks, jobs, progress_lines(len(tasks), line))
    rows = [figures(m, r) for m, r in zip(modes, results, strict=True)]
    report = {
        "scenario": scenario.name,
        "overrides": asdict(overrides),
        "task_time_definition": "sim_time_s / path_progress_m [s per metre of task path]",
        "modes": [asdict(r) for r in rows],
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "compare.json").write_text(json.dumps(report, indent=2))
    duration = overrides.duration_s or scenario.duration_s
    plot(rows, f"{scenario.name}: {duration:g} s, same human script", out_dir / "compare.png")
    return rows
