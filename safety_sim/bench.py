"""``python -m safety_sim bench``: the performance figures of the one compiled step, side by side.

a. the real-time factor of the closed loop on ``paper_fig5_approach`` with recording on (as
   ``run`` records): in the paper cell (the 512×424 Kinect and the ceiling camera at 30 Hz, the
   base scanner), with the Kinect and the scanner only, and in the paper cell with a plain-Python
   policy plug-in (the braking envelope, called through a ctypes callback every step);
b. ``--baseline DIR``: the first two with the code in DIR (an exported older tree, e.g.
   ``git archive ff9caa0 | tar -x -C DIR``), each run by DIR's own runner in a subprocess,
   alternated with the current runs so that the machine's drift hits both;
c. the controller update as the kernel times it inside those runs, and the same control problem
   solved by ``mink.solve_ik`` (piqp) on recorded states against the kernel's update on them;
d. one fused sensor frame per sensor set (SensorSuite's own timing).
Every figure is min / median / max over ``--repeats``, with the load average before and after
(this machine is shared and noisy). The figures also go to a JSON file.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import inspect
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from safety_sim.outputs import write_json
from safety_sim.plugins import POLICIES, python_step_function
from safety_sim.policies.base import IN_BRAKE, N_INPUTS, Policy
from safety_sim.policies.braking_qp import BrakingQpParams
from safety_sim.runner import ClosedLoop, run_scenario
from safety_sim.scenario import Scenario, load_scenario
from safety_sim.sweep import spread

SCENARIO = "paper_fig5_approach"
PYTHON_POLICY = "bench_python_braking_qp"
LOOPS = {  # name: (sensor set, policy)
    "paper_cell_record": ("paper_cell", "braking_qp"),
    "kinect_scanner_record": ("kinect_scanner", "braking_qp"),
    "paper_cell_record_python_policy": ("paper_cell", PYTHON_POLICY),
}
BASELINE_LOOPS = ("paper_cell_record", "kinect_scanner_record")


@POLICIES.register(PYTHON_POLICY, BrakingQpParams)
def python_braking_qp(params: BrakingQpParams, limits: Any, **_: Any) -> Policy:
    """``braking_qp`` as a plain-Python plug-in (bench only): the cost of the ctypes path."""
    n = limits.n

    def policy(p: np.ndarray, s: np.ndarray, inputs: np.ndarray, out: np.ndarray) -> None:
        out[:] = inputs[IN_BRAKE : IN_BRAKE + n]

    lead = 2.0 * limits.t_slope_s if params.lag_compensation else np.zeros(n)
    return Policy(python_step_function(policy, [n], [], N_INPUTS, n, PYTHON_POLICY), lead)


def _kinect_and_scanner(s: Scenario) -> Scenario:
    """The scenario's cell with only the paper's Kinect and the scanners (no ceiling camera)."""
    from safety_sim.sensing.specs import CameraSpec

    keep = tuple(x for x in s.sensing.sensors
                 if not (isinstance(x, CameraSpec) and x.name != "kinect"))  # fmt: skip
    return dc.replace(s, sensing=dc.replace(s.sensing, sensors=keep))


def recorded_run(scenario: str, sensors: str, mode: str, duration_s: float) -> dict[str, Any]:
    """One recorded run, set up as ``run`` records, by whichever ``safety_sim`` is imported: this
    code's (:func:`run_current`), or a baseline's (this source run in a subprocess, ``_CHILD``)."""
    import safety_sim
    from safety_sim.cli import RECORD_DEPTH_EVERY, RECORD_HUMAN_STRIDE
    from safety_sim.recording import RerunRecorder
    from safety_sim.runner import run_scenario
    from safety_sim.scenario import load_scenario

    s = dc.replace(load_scenario(scenario), duration_s=duration_s)
    s = _kinect_and_scanner(s) if sensors == "kinect_scanner" else s
    s = dc.replace(s, controller=dc.replace(s.controller, mode=mode))
    with tempfile.TemporaryDirectory() as tmp:
        rec = RerunRecorder(Path(tmp) / "bench.rrd", depth_every=RECORD_DEPTH_EVERY,
                            human_stride=RECORD_HUMAN_STRIDE)  # fmt: skip
        run_scenario(s, out_dir=Path(tmp), observers=[rec])
        summary = json.loads((Path(tmp) / "summary.json").read_text())
    return {"package": safety_sim.__file__, "summary": summary}


def run_current(setting: str, duration_s: float) -> dict[str, Any]:
    """One recorded run of ``setting`` with this code: its summary."""
    return recorded_run(SCENARIO, *LOOPS[setting], duration_s)["summary"]


# The baseline's run: recorded_run's source, with DIR's own loader, runner and recorder.
_CHILD = "\n".join([
    "from __future__ import annotations\nimport dataclasses as dc, json, sys, tempfile",
    "from pathlib import Path",
    *(inspect.getsource(f) for f in (_kinect_and_scanner, recorded_run)),
    "print(json.dumps(recorded_run(*json.loads(sys.argv[1]))))",
])  # fmt: skip


def run_baseline(baseline: Path, setting: str, duration_s: float) -> dict[str, Any]:
    """One run of ``setting`` by the code in ``baseline`` (a subprocess, PYTHONPATH=DIR)."""
    baseline = baseline.resolve()
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}  # DIR's own cache
    env["PYTHONPATH"] = str(baseline)
    args = [sys.executable, "-c", _CHILD, json.dumps([SCENARIO, *LOOPS[setting], duration_s])]
    p = subprocess.run(args, cwd=baseline, env=env, capture_output=True, text=True, timeout=1800)
    if p.returncode != 0:
        raise RuntimeError(f"baseline run in {baseline} failed:\n{p.stderr[-2000:]}")
    out = json.loads(p.stdout.strip().splitlines()[-1])
    if not Path(out["package"]).resolve().is_relative_to(baseline):
        raise RuntimeError(f"the baseline imported {out['package']}, not the code in {baseline}")
    return {"real_time_factor": out["summary"]["real_time_factor"]}


def bench_loops(duration_s: float, repeats: int, baseline: Path | None) -> dict[str, Any]:
    """Every setting ``repeats`` times; with a baseline, its run and the current one in turn
    (baseline first on even repeats, current first on odd ones)."""
    runs: dict[str, list[dict[str, Any]]] = {k: [] for k in LOOPS}
    base: dict[str, list[dict[str, Any]]] = {k: [] for k in BASELINE_LOOPS if baseline}
    for r in range(repeats):
        for setting in LOOPS:
            order = [False] if setting not in base else [r % 2 == 0, r % 2 == 1]
            for is_base in order:
                if is_base and baseline is not None:
                    base[setting].append(run_baseline(baseline, setting, duration_s))
                else:
                    runs[setting].append(run_current(setting, duration_s))
    out: dict[str, Any] = {}
    for k, rs in runs.items():
        rtf = [x["real_time_factor"] for x in rs]
        out[k] = {"real_time_factor": spread(rtf), "runs": rtf, "plugins": rs[-1]["plugins"],
                  "profile_s": rs[-1]["profile_s"]}  # fmt: skip
        for q in ("median", "p99"):
            out[k][f"controller_update_{q}_us"] = spread([x["controller_update_us"][q] for x in rs])
        if k in base:
            b = [x["real_time_factor"] for x in base[k]]
            out[k]["baseline_real_time_factor"], out[k]["baseline_runs"] = spread(b), b
            out[k]["over_baseline"] = spread([x / y for x, y in zip(rtf, b, strict=True)])
    return out


class _Columns:
    """Keeps some step columns of a run (a minimal RunObserver)."""

    def __init__(self, *keys: str) -> None:
        self.keys = keys
        self.chunks: list[list[np.ndarray]] = [[] for _ in keys]

    def on_steps(self, columns: dict[str, np.ndarray]) -> None:
        for k, c in zip(self.keys, self.chunks, strict=True):
            c.append(columns[k].copy())

    def _ignore(self, *_: Any) -> None: ...

    on_start = on_frame = on_event = on_finish = _ignore


def bench_mink(duration_s: float, every: int) -> dict[str, Any]:
    """``mink.solve_ik`` (FrameTask + PostureTask, ConfigurationLimit, VelocityLimit at the safe
    bounds, piqp) on every ``every``-th state of a ground-truth run, and the kernel's update
    times [µs] on those states."""
    import mink
    from mink.lie import SE3, SO3

    from safety_sim.control.controller import TaskGains

    s = dc.replace(load_scenario(SCENARIO), duration_s=duration_s)
    s = dc.replace(s, sensing=dc.replace(s.sensing, source="ground_truth", sensors=()))
    loop, grab = ClosedLoop(s), _Columns("q_rad", "qd_bound_rad_s", "ee_des_m", "update_us")
    run_scenario(s, observers=[grab], loop=loop)
    qs, bounds, poss, kernel_us = (np.concatenate(c)[1::every] for c in grab.chunks)
    model, lim = loop.scene.model, loop.limits
    config = mink.Configuration(model)
    frame = mink.FrameTask("panda/ee_site", "site", position_cost=1.0, orientation_cost=1.0)
    posture = mink.PostureTask(model, cost=float(np.sqrt(TaskGains().w_reg)))
    posture.set_target(lim.q_mid_rad)
    velocity = mink.VelocityLimit(model, {f"panda/joint{i + 1}": float(v)
                                          for i, v in enumerate(lim.qd_max_rad_s)})  # fmt: skip
    limits, rot, times = [mink.ConfigurationLimit(model), velocity], SO3(loop.task.quat_wxyz), []
    for q, bound, pos in zip(qs, bounds, poss, strict=True):
        t0 = time.perf_counter()
        config.update(q)
        frame.set_target(SE3.from_rotation_and_translation(rot, pos))
        velocity.limit = np.maximum(bound, 1e-9)
        mink.solve_ik(config, [frame, posture], 0.001, "piqp", limits=limits)
        times.append((time.perf_counter() - t0) * 1e6)
    kernel, mink_us = float(np.median(kernel_us)), float(np.median(times))
    return {"states": len(times), "kernel_us": kernel, "mink_us": mink_us,
            "ratio": mink_us / kernel}  # fmt: skip


def bench_sensing(n_poses: int = 60) -> dict[str, Any]:
    """Cost of one fused frame [ms] (all its sensors' ray casts, free space, fusion and d_s;
    SensorSuite's own timing) on paper_fig6_work_nearby's human poses, per sensor set."""
    base = load_scenario("paper_fig6_work_nearby")
    one_camera = dc.replace(base, sensing=dc.replace(base.sensing, source="camera", sensors=()))
    sets = {
        "kinect": one_camera,
        "kinect_scanner": _kinect_and_scanner(base),
        "paper_cell (kinect, ceiling camera, scanner)": base,
    }
    out: dict[str, Any] = {}
    for name, sc in sets.items():
        loop = ClosedLoop(sc)
        suite: Any = loop.source
        data = loop.sim.data
        rng = np.random.default_rng(0)
        for k, t in enumerate(np.linspace(0.0, sc.duration_s, n_poses + 3)):
            loop.sim.reset(loop.q0_rad, loop.human_poses(float(t)))
            data.time = k / suite.rate_hz
            suite.capture(data, rng)
        cost = suite.stats.cost_ms[3:]  # the first captures load the kernels
        out[name] = {"median_ms": float(np.median(cost)), "p99_ms": float(np.percentile(cost, 99))}
    return out


def _load() -> list[float]:
    """The machine's 1/5/15-minute load averages (how noisy the figures are likely to be)."""
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else []


def _commit() -> str:
    """The checkout's commit, ``-dirty`` when the tree differs from it ('' outside git)."""
    git = ["git", "-C", str(Path(__file__).resolve().parents[1]), "describe", "--always"]
    try:
        return subprocess.run([*git, "--dirty"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return ""


def run_bench(
    duration_s: float, repeats: int, every: int, baseline: Path | None = None
) -> dict[str, Any]:
    load_before = _load()
    loops = bench_loops(duration_s, repeats, baseline)
    mink_runs = [bench_mink(min(duration_s, 8.0), every) for _ in range(repeats)]
    sensing_runs = [bench_sensing() for _ in range(repeats)]
    machine = {"date": time.strftime("%Y-%m-%d %H:%M"), "commit": _commit(),
               "package": str(Path(__file__).resolve().parent), "cores": os.cpu_count(),
               "python": sys.version.split()[0], "platform": platform.platform(),
               "load_average_before": load_before, "load_average_after": _load()}  # fmt: skip
    settings = {"scenario": SCENARIO, "duration_s": duration_s, "repeats": repeats,
                "state_stride": every, "baseline": baseline and str(baseline)}  # fmt: skip
    mink = {k: spread([r[k] for r in mink_runs]) for k in ("kernel_us", "mink_us", "ratio")}
    sensing = {k: {m: spread([r[k][m] for r in sensing_runs]) for m in ("median_ms", "p99_ms")}
               for k in sensing_runs[0]}  # fmt: skip
    return {"machine": machine, "settings": settings, "closed_loop": loops,
            "mink": mink | {"states": mink_runs[0]["states"]}, "sensing": sensing}  # fmt: skip


def _mmm(s: dict[str, float], fmt: str = "{:.2f}") -> str:
    return " / ".join(fmt.format(s[k]) for k in ("min", "median", "max"))


def format_report(r: dict[str, Any]) -> str:
    m, st, loops, mk = r["machine"], r["settings"], r["closed_loop"], r["mink"]
    cam, py = loops["paper_cell_record"], loops["paper_cell_record_python_policy"]
    lines = [
        f"{m['date']}, commit {m['commit'] or '?'} ({m['package']}), {m['cores']} cores, load"
        f" average (1/5/15 min) before {m['load_average_before']}, after {m['load_average_after']}",
        f"closed loop on {st['scenario']}, {st['duration_s']:g} s, recording on: real-time factor,"
        f" min / median / max of {st['repeats']}; baseline {st['baseline'] or '-'}",
        f"  {'':<34}{'this version':>22}{'baseline':>22}{'this / baseline':>22}",
    ]
    for k, v in loops.items():
        b = [_mmm(v[x]) if x in v else "-" for x in ("baseline_real_time_factor", "over_baseline")]
        lines.append(f"  {k:<34}{_mmm(v['real_time_factor']):>22}{b[0]:>22}{b[1]:>22}")
    ratio = py["real_time_factor"]["median"] / cam["real_time_factor"]["median"]
    lines.append(f"  python / compiled policy, medians: {ratio:.2f} ({py['plugins']['policy']})")
    ks = loops["kinect_scanner_record"]
    lines.append("controller update timed inside the kernel [us], each run's median and p99")
    for k, v in loops.items():
        med, p99 = _mmm(v["controller_update_median_us"]), _mmm(v["controller_update_p99_us"])
        lines.append(f"  {k:<34}median {med:<24}p99 {p99}")
    lines.append(f"  mink.solve_ik (piqp) on {mk['states']} states of a ground-truth run:"
                 f" {_mmm(mk['mink_us'], '{:.0f}')}; the kernel on them {_mmm(mk['kernel_us'])};"
                 f" mink / kernel {_mmm(mk['ratio'], '{:.0f}')}")  # fmt: skip
    prof = sorted(cam["profile_s"].items(), key=lambda kv: -kv[1])
    total = sum(v for _, v in prof)
    lines.append("where the time goes, paper cell + recording, last repeat [% of the loop]")
    lines.append("  " + ", ".join(f"{k} {100 * v / total:.1f}" for k, v in prof if v > 0))
    lines.append("one fused sensor frame on paper_fig6's poses [ms] (min / median / max)")
    for k, v in r["sensing"].items():
        lines.append(f"  {k:<46} median {_mmm(v['median_ms'])}   p99 {_mmm(v['p99_ms'])}")
    upd, py_rtf = cam["controller_update_median_us"]["median"], py["real_time_factor"]["median"]
    checks = [("controller update, kernel-timed [us]", upd, "<= 30", upd <= 30.0),
              ("python policy plug-in [x real time]", py_rtf, ">= 5", py_rtf >= 5.0)]  # fmt: skip
    for k in BASELINE_LOOPS:
        if "over_baseline" in loops[k]:
            x = loops[k]["over_baseline"]["median"]
            checks.append((f"{k} / baseline", x, ">= 0.90", x >= 0.9))
    ks_rtf = ks["real_time_factor"]["median"]
    checks.append(("kinect_scanner_record [x real time]", ks_rtf, ">= 8", ks_rtf >= 8.0))
    lines.append("targets (issues 15 and 11), medians")
    for label, value, target, ok in checks:
        lines.append(f"  {label:<44}{value:8.2f}  target {target:<7} {'met' if ok else 'NOT met'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m safety_sim bench", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("--duration", type=float, default=6.0, help="simulated seconds per loop run")
    p.add_argument("--repeats", type=int, default=3, help="repeats of every figure")
    p.add_argument("--stride", type=int, default=5, help="mink: every n-th recorded state")
    p.add_argument("--baseline", type=Path, help="also run the closed loops with the code in DIR")
    p.add_argument("--out", type=Path, default=None, help="JSON output (default runs/bench-*.json)")
    args = p.parse_args(argv)
    if args.duration <= 0 or args.repeats < 1 or args.stride < 1:
        sys.stderr.write("safety_sim: error: --duration > 0, --repeats >= 1, --stride >= 1\n")
        return 2
    if args.baseline is not None and not (args.baseline / "safety_sim" / "runner.py").is_file():
        sys.stderr.write(f"safety_sim: error: --baseline {args.baseline}: no safety_sim there"
                         f" (make one: git archive <commit> | tar -x -C DIR)\n")  # fmt: skip
        return 2
    report = run_bench(args.duration, args.repeats, args.stride, args.baseline)
    out = args.out or Path("runs") / f"bench-{time.strftime('%Y%m%d-%H%M%S')}.json"
    write_json(out, report)
    print(format_report(report))
    print(f"  figures: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
