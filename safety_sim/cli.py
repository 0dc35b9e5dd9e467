"""``python -m safety_sim run|list`` (and the commands later issues add)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from safety_sim.errors import SafetySimError

RUNS_DIR = Path("runs")


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad arguments as one line with exit code 2 (its default code)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"safety_sim: error: {message}\n")
        raise SystemExit(2)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m safety_sim", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run one scenario")
    run.add_argument("scenario", help="a path to a .toml file or a name from scenarios/")
    run.add_argument("--out", type=Path, help="output directory (default runs/<name>-<time>)")
    run.add_argument("--duration", type=_positive_float, help="override duration_s [s]")
    run.add_argument("--mode", help="override controller.mode")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--rrd", type=Path, help="rerun recording (default DIR/recording.rrd)")
    run.add_argument("--no-record", action="store_true", help="write no rerun recording")
    run.add_argument("--spawn", action="store_true", help="also stream to a live rerun viewer")
    sub.add_parser("list", help="list the scenarios")
    return p


def _format_table(rows: list[tuple[str, str]]) -> str:
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def summary_table(summary: dict[str, Any]) -> str:
    keys = [
        "scenario",
        "controller_mode",
        "sim_time_s",
        "real_time_factor",
        "workspace_entry",
        "robot_max_joint_speed_at_workspace_entry_rad_s",
        "stopped_before_workspace_entry",
        "contact",
        "min_separation_m",
        "min_sensed_separation_m",
        "human_max_speed_m_s",
        "path_progress_m",
        "tracking_error_rms_m",
        "qp_fallbacks",
        "rate_limited_commands",
    ]
    rows = [(k, _fmt(summary.get(k))) for k in keys]
    upd = summary.get("controller_update_us", {})
    rows.append(
        ("controller_update_us", f"median {_fmt(upd.get('median'))}, p99 {_fmt(upd.get('p99'))}")
    )
    for r in summary.get("expectations", []):
        rows.append(
            (f"expect {r['key']}", ("PASS" if r["passed"] else "FAIL") + f" ({_fmt(r['actual'])})")
        )
    return _format_table(rows)


def cmd_run(args: argparse.Namespace) -> int:
    from safety_sim.runner import run_scenario
    from safety_sim.scenario import CONTROLLER_MODES, load_scenario

    scenario = load_scenario(args.scenario)
    if args.duration:
        scenario = dataclasses.replace(scenario, duration_s=args.duration)
    if args.mode:
        if args.mode not in CONTROLLER_MODES:
            raise SystemExit(
                _usage_error(f"--mode {args.mode!r}: allowed {', '.join(CONTROLLER_MODES)}")
            )
        scenario = dataclasses.replace(
            scenario, controller=dataclasses.replace(scenario.controller, mode=args.mode)
        )
    out = args.out or RUNS_DIR / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    observers = []
    rrd = None if args.no_record else (args.rrd or out / "recording.rrd")
    if rrd is not None or args.spawn:
        from safety_sim.recording import RerunRecorder  # rerun is loaded only when recording

        observers.append(RerunRecorder(rrd, spawn=args.spawn, depth_every=3))
    summary = run_scenario(scenario, out_dir=out, progress=not args.quiet, observers=observers)
    print(summary_table(summary))
    print(f"  summary: {out / 'summary.json'}")
    if rrd is not None:
        print(f"  recording: {rrd}  (open with: rerun {rrd})")
    return 0 if not summary.get("interrupted") else 130


def _usage_error(message: str) -> int:
    sys.stderr.write(f"safety_sim: error: {message}\n")
    return 2


def cmd_list(args: argparse.Namespace) -> int:
    from safety_sim.scenario import list_scenarios

    for s in list_scenarios():
        tags = f" [{', '.join(s.tags)}]" if s.tags else ""
        print(f"{s.name:<28} {s.description}{tags}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handlers = {"run": cmd_run, "list": cmd_list}
    try:
        return handlers[args.command](args)
    except SafetySimError as err:
        return _usage_error(str(err))


if __name__ == "__main__":
    raise SystemExit(main())
