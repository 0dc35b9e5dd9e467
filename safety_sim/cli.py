"""``python -m safety_sim run|list|coverage|check|compare|sweep|acceptance|brake-test|bench|
schema|new``.

``check``, ``compare``, ``sweep`` and ``acceptance`` run scenarios in worker processes
(``--jobs``, default min(2, CPUs)); ``--sensing ground_truth`` swaps a camera scenario's depth
camera for the cheap ground-truth separation source, for quick runs. A bad argument, scenario or
override is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from safety_sim.errors import SafetySimError

if TYPE_CHECKING:
    from safety_sim.overrides import Overrides
    from safety_sim.records import RunObserver

RUNS_DIR = Path("runs")
# One depth image in 10 frames (3 Hz): raw 512x424 images are 0.43 MB each and would otherwise
# be 90 % of a recording; the point cloud and everything else stay at the full 30 Hz.
RECORD_DEPTH_EVERY = 10
RECORD_HUMAN_STRIDE = 4  # every 4th human point: still ~3-5 k points, a quarter of the bytes


def _usage_error(message: str) -> int:
    """Report ``message`` as the one line ``safety_sim: error: ...``; returns exit code 2."""
    sys.stderr.write(f"safety_sim: error: {message}\n")
    return 2


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad arguments as one line with exit code 2 (its default code)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise SystemExit(_usage_error(message))


def _number(convert: Callable[[str], Any], what: str, ok: Callable[[Any], bool]) -> Any:
    """An argparse type: ``convert(text)`` when it parses and passes ``ok``, else the error
    ``expected <what>, got '<text>'``."""

    def parse(text: str) -> Any:
        try:
            value = convert(text)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


_positive_float = _number(float, "a positive number", lambda v: 0 < v < math.inf)
_positive_int = _number(int, "a positive integer", lambda v: v >= 1)
_int = _number(int, "an integer", lambda v: True)


def _degrees(low: float, high: float, low_open: bool) -> Any:
    """An argparse type: an angle [deg] in (low, high] (``low_open``) or [low, high]."""
    what = f"degrees in {'(' if low_open else '['}{low:g}, {high:g}]"
    return _number(float, what, lambda v: (low < v if low_open else low <= v) and v <= high)


def build_parser() -> argparse.ArgumentParser:
    from safety_sim.parallel import BACKENDS, default_jobs
    from safety_sim.scenario import SENSING_SOURCES

    p = _Parser(prog="python -m safety_sim", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def command(name: str, about: str, *uses: str, out: str = "") -> argparse.ArgumentParser:
        """Sub-command ``name`` with the arguments several commands share, by name (``uses``):
        ``scenario`` (one), ``scenarios`` (any number, and --tag), ``duration``, ``mode``,
        ``batch`` (--duration, --jobs, --sensing); and --out defaulting to runs/``out``."""
        cmd = sub.add_parser(name, help=about)
        if "scenario" in uses:
            cmd.add_argument("scenario", help="a path to a .toml file or a name from scenarios/")
        if "scenarios" in uses:
            cmd.add_argument("scenarios", nargs="*", metavar="SCENARIO", help="names or .toml")
            cmd.add_argument("--tag", help="only the scenarios with this tag (e.g. ci, cell)")
        if "duration" in uses or "batch" in uses:
            cmd.add_argument("--duration", type=_positive_float, help="override duration_s [s]")
        if "mode" in uses:
            cmd.add_argument("--mode", help="override controller.mode (none: no safety policy)")
        if "batch" in uses:
            jobs = "worker processes (default min(2, CPUs))"
            cmd.add_argument("--jobs", type=_positive_int, default=default_jobs(), help=jobs)
            sensing = "override sensing.source (ground_truth: fast)"
            cmd.add_argument("--sensing", choices=SENSING_SOURCES, help=sensing)
        if out:
            cmd.add_argument("--out", type=Path, help=f"output directory (default runs/{out})")
        return cmd

    run = command("run", "run one scenario", "scenario", "duration", "mode", out="<name>-<time>")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--rrd", type=Path, help="rerun recording (default DIR/recording.rrd)")
    run.add_argument("--no-record", action="store_true", help="write no rerun recording")
    run.add_argument("--spawn", action="store_true", help="also stream to a live rerun viewer")
    command("list", "list the scenarios")
    cov = command("coverage", "what the sensors see of the empty cell: PNG, verdict", "scenario")
    cov.add_argument("--out", type=Path, help="the PNG (default runs/<name>-coverage.png)")
    about = "the cell from above with the humans' scripted paths, before any run: PNG, warnings"
    preview = command("preview", about, "scenario")
    preview.add_argument("--out", type=Path, help="the PNG (default runs/<name>-preview.png)")
    about = "run scenarios in parallel and check their expectations"
    command("check", about, "scenarios", "batch", out="check-<time>")
    about = "one scenario under several safety modes"
    compare = command("compare", about, "scenario", "batch", out="compare-<name>-<time>")
    compare.add_argument(
        "--modes",
        default="braking_qp,zones,iso_ssm,none",
        help="comma-separated controller modes (default: all four)",
    )
    about = "N seeded random variants of the human; unsafe counts"
    sweep = command("sweep", about, "scenario", "mode", "batch", out="sweep-<name>-<time>")
    sweep.add_argument("--n", type=_positive_int, required=True, help="number of variants")
    sweep.add_argument("--seed", type=_int, required=True, help="seed of the variants")
    sweep.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="local: process pool; ray: $RAY_ADDRESS or a running cluster, else a local Ray",
    )
    sweep.add_argument(
        "--heading-range-deg",
        type=_degrees(0.0, 360.0, low_open=False),
        default=40.0,
        help="width of the uniform range of the start and turn headings around the scenario's "
        "(default 40: ±20°; 360: any)",
    )
    about = "approaches at v_h from every direction against cells; unsafe counts"
    acc = command("acceptance", about, "scenarios", "mode", "batch", out="acceptance-<time>")
    acc.add_argument(
        "--kinds", help="comma-separated approach kinds (default radial,diagonal,reenter,second)"
    )
    acc.add_argument(
        "--every-deg",
        type=_degrees(0.0, 360.0, low_open=True),
        default=10.0,
        help="bearing step of the radial approaches (the others: max(this, 30)) [deg]",
    )
    acc.add_argument(
        "--delays", type=_positive_int, default=1, help="entry times per approach (top-speed "
        "windows of the task: the shuttle's forward and backward segments alternate)",
    )  # fmt: skip
    acc.add_argument(
        "--occupancy",
        choices=("on", "off"),
        help="on (default) or off: off counts only the human points the cameras see (the "
        "negative twin of the unseen-space rule)",
    )

    command("schema", "write scenarios/scenario.schema.json and docs/scenarios.md")
    new = command("new", "write a commented scenario template NAME.toml")
    new.add_argument("name", help="the scenario's name (letters, digits, _ . + -)")
    new.add_argument("--out", type=Path, help="the file (default ./NAME.toml)")
    about = "stopping time and angle of the torque-limited plant against Table I and 'dynamic'"
    brake = command("brake-test", about, out="brake-test-<time>")
    brake.add_argument("scenario", nargs="?", default="paper_fig5_approach",
                       help="whose task start the configurations spread around")  # fmt: skip
    brake.add_argument("--n", type=_positive_int, default=12, help="configurations per payload")
    brake.add_argument("--seed", type=_int, default=0, help="seed of the configurations")
    brake.add_argument("--jobs", type=_positive_int, default=default_jobs(), help="processes")
    # its options are safety_sim.bench's own parser's: cmd_bench hands it the rest
    sub.add_parser("bench", help="controller and closed-loop speed, side by side", add_help=False)
    return p


def summary_table(summary: dict[str, Any]) -> str:
    """The figures of one run's summary, one ``name  value`` line each."""
    from safety_sim.check import columns, fmt

    rows = []
    if summary.get("interrupted"):
        why = "expectations below are scored on the truncated run"
        rows.append(("INTERRUPTED", f"at t = {fmt(summary.get('sim_time_s'))} s ({why})"))
    if summary.get("error"):
        rows.append(("ERROR", str(summary["error"])))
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
        "frames_nobody_seen",
    ]
    rows += [(k, fmt(summary.get(k))) for k in keys]
    upd = summary.get("controller_update_us", {})
    rows.append(
        ("controller_update_us", f"median {fmt(upd.get('median'))}, p99 {fmt(upd.get('p99'))}")
    )
    for r in summary.get("expectations", []):
        passed = "PASS" if r["passed"] else "FAIL"
        rows.append((f"expect {r['key']}", f"{passed} ({fmt(r['actual'])})"))
    return "\n".join(columns(rows, indent="  "))


def _note_first_compile() -> None:
    """Say why the first run of this version of the package sits still: numba compiles the
    kernels (in every worker process of a batch command) and caches them under
    ``NUMBA_CACHE_DIR`` (one folder per version of the sources, set by
    :mod:`safety_sim.kernel_cache`). Called before anything compiles (the recorder's import
    does)."""
    cache = os.environ.get("NUMBA_CACHE_DIR")
    if cache is None or not any(Path(cache).rglob("*.nbi")):
        sys.stderr.write(
            "safety_sim: compiling the numba kernels for this machine (first run, ~1 min)\n"
        )


def _overrides(args: argparse.Namespace) -> Overrides:
    """The overrides the command's options ask for (none for an option it does not have)."""
    from safety_sim.overrides import Overrides

    occupancy = getattr(args, "occupancy", None)
    return Overrides(
        duration_s=args.duration,
        sensing_source=getattr(args, "sensing", None),
        mode=getattr(args, "mode", None),
        occupancy=None if occupancy is None else occupancy == "on",
    )


def _out_dir(args: argparse.Namespace, stem: str) -> Path:
    """``--out``, or ``runs/<stem>-<local time>``."""
    return args.out or RUNS_DIR / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"


def cmd_run(args: argparse.Namespace) -> int:
    from safety_sim.runner import ClosedLoop, run_scenario
    from safety_sim.scenario import load_scenario

    scenario = _overrides(args).apply(load_scenario(args.scenario))
    out = _out_dir(args, scenario.name)
    rrd = None if args.no_record else (args.rrd or out / "recording.rrd")
    for flag, folder in (("--out", out), ("--rrd", None if rrd is None else rrd.parent)):
        if folder is not None and not _writable(folder):  # before any simulation runs
            return _usage_error(f"{flag} {folder}: cannot create or write this folder")
    if not args.quiet:  # the cell, the IK and the recorder take 2-3 s before the bar
        sys.stderr.write(f"safety_sim: {scenario.name}: building the cell and the controller\n")
    observers: list[RunObserver] = []
    if (
        args.spawn
        and sys.platform.startswith("linux")
        and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    ):
        where = f"; the recording still goes to {rrd}" if rrd is not None else ""
        sys.stderr.write(f"safety_sim: --spawn: no display (DISPLAY unset), no viewer{where}\n")
        args.spawn = False
    if rrd is not None or args.spawn:
        from safety_sim.recording import RerunRecorder  # rerun is loaded only when recording

        observers.append(
            RerunRecorder(
                rrd,
                spawn=args.spawn,
                depth_every=RECORD_DEPTH_EVERY,
                human_stride=RECORD_HUMAN_STRIDE,
            )
        )
    loop = ClosedLoop(scenario)
    if hasattr(loop.source, "free_space"):
        from safety_sim.coverage import empty_cell_coverage, unseen_near_workspace

        cov = empty_cell_coverage(loop)
        print(cov.line(scenario.name), flush=True)
        for warning in unseen_near_workspace(loop, cov):
            print(warning, flush=True)
    summary = run_scenario(
        scenario, out_dir=out, progress=not args.quiet, observers=observers, loop=loop
    )
    print(summary_table(summary))
    print(f"  summary: {out / 'summary.json'}")
    if rrd is not None:
        print(f"  recording: {rrd}  (open with: rerun {rrd})")
    if summary.get("interrupted"):
        return 130
    return 0 if summary.get("expectations_passed", True) and not summary.get("error") else 1


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK)


def cmd_list(args: argparse.Namespace) -> int:
    from safety_sim.scenario import list_scenarios

    for s in list_scenarios():
        tags = f" [{', '.join(s.tags)}]" if s.tags else ""
        print(f"{s.name:<28} {s.description}{tags}")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from safety_sim.check import format_table, run_check, select_scenarios

    overrides, out = _overrides(args), _out_dir(args, "check")
    outcomes = run_check(select_scenarios(args.scenarios, args.tag), overrides, args.jobs, out)
    print(format_table(outcomes))
    print(f"  summaries: {out}/<scenario>/summary.json, {out}/check.json")
    if any(o.status == "INTERRUPTED" for o in outcomes):
        return 130
    return 0 if all(o.passed for o in outcomes) else 1


def cmd_compare(args: argparse.Namespace) -> int:
    from safety_sim.compare import format_table, parse_modes, run_compare
    from safety_sim.scenario import load_scenario

    modes, overrides = parse_modes(args.modes), _overrides(args)
    scenario = load_scenario(args.scenario)
    out = _out_dir(args, f"compare-{scenario.name}")
    rows = run_compare(scenario, modes, overrides, args.jobs, out)
    print(format_table(rows))
    print("  task time = sim_time_s / path_progress_m (simulated seconds per metre of task path)")
    print("  path progress = reference path advanced; every mode pauses its reference (time")
    print("  scaling) while its safety bound keeps the joints from following it")
    print(f"  plot: {out / 'compare.png'}  figures: {out / 'compare.json'}")
    return 1 if any(r["error"] for r in rows) else 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from safety_sim.scenario import load_scenario
    from safety_sim.sweep import format_report, run_sweep
    from safety_sim.variants import VariantRanges

    overrides = _overrides(args)
    scenario = load_scenario(args.scenario)
    out = _out_dir(args, f"sweep-{scenario.name}")
    ranges = VariantRanges(heading_jitter_deg=args.heading_range_deg / 2)
    rep = run_sweep(scenario, args.n, args.seed, overrides, args.jobs, args.backend, out, ranges)
    print(f"sweep {scenario.name}: seed {args.seed}, {overrides.describe()}")
    print(format_report(rep))
    print(f"  files: {out / 'sweep.json'}, {out / 'sweep.csv'}, {out / 'sweep_hist.png'}")
    if rep["interrupted"]:
        return 130
    return 1 if rep["unsafe"] or rep["crashed"] else 0


def cmd_acceptance(args: argparse.Namespace) -> int:
    from safety_sim.approaches import (
        KINDS,
        ApproachSettings,
        format_cell,
        parse_kinds,
        run_acceptance,
    )
    from safety_sim.check import select_scenarios

    if not args.scenarios and args.tag is None:
        return _usage_error("acceptance: name a SCENARIO (a cell) or give --tag")
    settings = ApproachSettings(
        kinds=KINDS if args.kinds is None else parse_kinds(args.kinds),
        every_deg=args.every_deg,
        delays=args.delays,
    )
    overrides, out = _overrides(args), _out_dir(args, "acceptance")
    doc = run_acceptance(
        select_scenarios(args.scenarios, args.tag), settings, overrides, args.jobs, out
    )
    kinds = ",".join(settings.kinds)
    print(f"acceptance: kinds {kinds}, every {settings.every_deg:g}°, {overrides.describe()}")
    for name, rep in doc["cells"].items():
        print(format_cell(name, rep["workspace_radius_m"], rep))
    print(f"  runs: {out / 'acceptance.json'}")
    return 1 if doc["failed"] else 0


def cmd_coverage(args: argparse.Namespace) -> int:
    from safety_sim import coverage
    from safety_sim.runner import ClosedLoop
    from safety_sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    loop = ClosedLoop(scenario)
    sensors = hasattr(loop.source, "free_space")
    if not sensors and args.command == "coverage":
        return _usage_error(
            f"coverage {scenario.name}: sensing.source = {scenario.sensing.source!r} has no "
            "sensors; allowed camera, sensors"
        )
    cov = coverage.empty_cell_coverage(loop) if sensors else None
    plot = coverage.plot_preview if args.command == "preview" else coverage.plot_coverage
    path = plot(loop, cov, args.out or RUNS_DIR / f"{scenario.name}-{args.command}.png")
    if cov is not None:
        print(cov.line(scenario.name))
    if cov is not None and args.command == "preview":
        for warning in coverage.unseen_near_workspace(loop, cov):
            print(warning)
    print(f"  top view: {path}")
    return 0


cmd_preview = cmd_coverage


def cmd_schema(args: argparse.Namespace) -> int:
    from safety_sim.schema import write

    for path in write():
        print(f"  wrote {path}")
    return 0


def cmd_new(args: argparse.Namespace) -> int:
    from safety_sim.scenario import NAME
    from safety_sim.schema import template

    if not NAME.fullmatch(args.name):
        return _usage_error(f"new {args.name!r}: allowed letters, digits and _ . + - (no paths)")
    path = args.out or Path(f"{args.name}.toml")
    if path.exists():
        return _usage_error(f"new: {path} exists; give another NAME or --out")
    if not _writable(path.parent if str(path.parent) else Path(".")):
        return _usage_error(f"--out {path}: cannot create or write its folder")
    path.write_text(template(args.name, path))
    print(f"  wrote {path}; run it with: python -m safety_sim run {path}")
    return 0


def cmd_brake_test(args: argparse.Namespace) -> int:
    from safety_sim.brake_test import format_table, run_brake_test
    from safety_sim.runner import ClosedLoop
    from safety_sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = _out_dir(args, "brake-test")
    doc = run_brake_test(ClosedLoop(scenario).q0_rad, args.n, args.seed, args.jobs, out)
    print(f"brake-test around {scenario.name}'s task: {args.n} configurations x 3 speeds per "
          f"payload, seed {args.seed}")  # fmt: skip
    print(format_table(doc["summary"]))
    print(f"  files: {out / 'brake_test.json'}, {out / 'brake_test.png'}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from safety_sim import bench

    return bench.main(args.rest)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)  # bench's options go to bench's own parser
    if rest and args.command != "bench":
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    args.rest = rest
    if args.command not in ("list", "schema", "new") and not getattr(args, "quiet", False):
        _note_first_compile()  # every command that simulates: say why it may sit still
    name = args.command.replace("-", "_")
    handler: Callable[[argparse.Namespace], int] = globals()[f"cmd_{name}"]
    try:
        return handler(args)
    except SafetySimError as err:
        return _usage_error(str(err))
    except KeyboardInterrupt:
        sys.stderr.write("safety_sim: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
