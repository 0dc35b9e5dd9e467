"""``python -m safety_sim bench``: the performance figures, side by side in one run.

a. the controller update (safe bounds + task + QP + command) in µs over recorded states of the
   paper scenarios, for the fast and the reference implementation;
b. the same control problem solved with ``mink.solve_ik`` (FrameTask + PostureTask +
   ConfigurationLimit + a VelocityLimit set to the same safe bounds, solver piqp), and the ratio;
c. the real-time factor of the closed loop on ``paper_fig6_work_nearby`` with the 512×424 camera
   at 30 Hz, recording on and off, with the camera off, and with the frames captured on a second
   thread (``safety_sim.pipeline``); also the controller update as measured inside those loops;
d. where the time goes (the runner's per-section profile).
Every figure is repeated (``--repeats``) and reported as min / median / max, because this
machine is shared and noisy. The figures also go to a JSON file for later comparison.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from safety_sim.runner import ClosedLoop, run_scenario
from safety_sim.scenario import Scenario, load_scenario
from safety_sim.trajectory import TimeScaledReference

PAPER = ("paper_fig5_approach", "paper_fig6_work_nearby")


class _Columns:
    """Keeps the step columns of a run (a minimal RunObserver)."""

    def __init__(self) -> None:
        self.chunks: list[dict[str, np.ndarray]] = []

    def on_start(self, info: Any) -> None: ...

    def on_steps(self, columns: dict[str, np.ndarray]) -> None:
        self.chunks.append({k: v.copy() for k, v in columns.items()})

    def on_frame(self, frame: Any) -> None: ...

    def on_event(self, event: Any) -> None: ...

    def on_finish(self, summary: dict[str, Any]) -> None: ...

    def columns(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate([c[k] for c in self.chunks]) for k in self.chunks[0]}


def _ground_truth(s: Scenario, duration_s: float) -> Scenario:
    return dc.replace(
        s, duration_s=duration_s, sensing=dc.replace(s.sensing, source="ground_truth")
    )


def _stats(values: list[float]) -> dict[str, float]:
    return {
        "min": float(min(values)),
        "median": float(statistics.median(values)),
        "max": float(max(values)),
    }


def recorded_states(duration_s: float, every: int) -> list[tuple[Scenario, dict[str, np.ndarray]]]:
    """States of the paper scenarios (ground-truth sensing, to record them quickly)."""
    out = []
    for name in PAPER:
        s = _ground_truth(load_scenario(name), duration_s)
        grab = _Columns()
        run_scenario(s, observers=[grab])
        cols = grab.columns()
        out.append((s, {k: v[1::every] for k, v in cols.items()}))
    return out


def _mink_solver(loop: ClosedLoop) -> Any:
    import mink
    from mink.lie import SE3

    model = loop.scene.model
    config = mink.Configuration(model)
    g = loop.controller.gains
    frame = mink.FrameTask(
        "panda/ee_site", "site", position_cost=1.0, orientation_cost=1.0, gain=1.0
    )
    posture = mink.PostureTask(model, cost=float(np.sqrt(g.w_reg)))
    posture.set_target(loop.limits.q_mid_rad)
    velocity = mink.VelocityLimit(
        model, {f"panda/joint{i + 1}": float(loop.limits.qd_max_rad_s[i]) for i in range(7)}
    )
    limits = [mink.ConfigurationLimit(model), velocity]

    def solve(q: np.ndarray, ref: Any, bound: np.ndarray) -> np.ndarray:
        config.update(q)
        frame.set_target(SE3.from_rotation_and_translation(ref.rot, ref.pos_m))
        velocity.limit = np.maximum(bound, 1e-9)
        return mink.solve_ik(config, [frame, posture], 0.001, "piqp", limits=limits)

    return solve


def _set_state(m: mujoco.MjModel, d: mujoco.MjData, cols: dict[str, np.ndarray], i: int) -> None:
    d.qpos[:7], d.qvel[:7] = cols["q_rad"][i], cols["qd_meas_rad_s"][i]
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)


def bench_controller(states: list[tuple[Scenario, dict[str, np.ndarray]]]) -> dict[str, Any]:
    """Per-update wall times [µs] of the fast and reference controllers and of mink."""
    from safety_sim.compiled_loop import CompiledUpdate
    from safety_sim.control.controller import VelocityQpController
    from safety_sim.control.fast import FastVelocityQpController

    times: dict[str, list[float]] = {"fast": [], "compiled": [], "reference": [], "mink": []}
    max_diff = compiled_diff = 0.0
    for s, cols in states:
        loop = ClosedLoop(s)
        ix, m, d = loop.scene.index, loop.scene.model, loop.sim.data
        args = (m, ix.ee_site, ix.robot_dof_adr)
        ctrls: dict[str, Any] = {
            "fast": FastVelocityQpController(
                *args,
                TimeScaledReference(loop.reference.trajectory),
                loop.limits,
                loop.controller.velocity_limits,
            ),
            "reference": VelocityQpController(
                *args,
                TimeScaledReference(loop.reference.trajectory),
                loop.limits,
                loop.controller.velocity_limits,
            ),
        }
        mink_solve = _mink_solver(loop)
        n = len(cols["t_s"])
        compiled = CompiledUpdate(
            FastVelocityQpController(
                *args,
                TimeScaledReference(loop.reference.trajectory),
                loop.limits,
                loop.controller.velocity_limits,
            )
        )

        # One pass over the states per implementation (as in a loop, where one controller
        # runs every step), so that one's working set does not evict the other's; the update
        # inside the loop, between physics and sensing, is reported from the loop runs.
        cmds: dict[str, list[np.ndarray]] = {"fast": [], "reference": []}
        for name, c in ctrls.items():
            for i in range(n):
                _set_state(m, d, cols, i)
                c.reference.seek(float(cols["t_s"][i]))
                c.last_cmd_rad_s = cols["qd_cmd_rad_s"][i].copy()
                q, qd, bound = cols["q_rad"][i], cols["qd_meas_rad_s"][i], cols["qd_bound_rad_s"][i]
                t0 = time.perf_counter()
                out = c.update(d, q, qd, bound, 0.001)
                times[name].append((time.perf_counter() - t0) * 1e6)
                cmds[name].append(out.qd_cmd_rad_s)
        cmds["compiled"] = []
        cc = compiled.controller
        for i in range(n):  # timed inside the kernel, as the compiled loop times its updates
            _set_state(m, d, cols, i)
            cc.reference.seek(float(cols["t_s"][i]))
            cc.last_cmd_rad_s = cols["qd_cmd_rad_s"][i].copy()
            q, qd, bound = cols["q_rad"][i], cols["qd_meas_rad_s"][i], cols["qd_bound_rad_s"][i]
            cmd, us = compiled.update(d, q, qd, bound, 0.001)
            times["compiled"].append(us)
            cmds["compiled"].append(cmd)
        ref_traj = ctrls["reference"].reference
        for i in range(n):
            _set_state(m, d, cols, i)
            ref_traj.seek(float(cols["t_s"][i]))
            ref = ref_traj.peek()
            t0 = time.perf_counter()
            mink_solve(cols["q_rad"][i], ref, cols["qd_bound_rad_s"][i])
            times["mink"].append((time.perf_counter() - t0) * 1e6)
        diff = np.abs(np.array(cmds["fast"]) - np.array(cmds["reference"]))
        max_diff = max(max_diff, float(diff.max()))
        same = np.abs(np.array(cmds["compiled"]) - np.array(cmds["fast"]))
        compiled_diff = max(compiled_diff, float(same.max()))
    res: dict[str, Any] = {
        k: {"median_us": float(np.median(v)), "p99_us": float(np.percentile(v, 99))}
        for k, v in times.items()
    }
    res["states"] = len(times["fast"])
    res["fast_vs_reference_max_cmd_diff_rad_s"] = max_diff
    res["compiled_vs_fast_max_cmd_diff_rad_s"] = compiled_diff
    res["mink_over_fast"] = res["mink"]["median_us"] / res["fast"]["median_us"]
    res["mink_over_compiled"] = res["mink"]["median_us"] / res["compiled"]["median_us"]
    return res


def bench_loop(duration_s: float) -> dict[str, Any]:
    """Real-time factor of the closed loop on paper_fig6_work_nearby in four settings; the
    recorder is set up as ``python -m safety_sim run`` sets it up."""
    from safety_sim.cli import RECORD_DEPTH_EVERY, RECORD_HUMAN_STRIDE
    from safety_sim.recording import RerunRecorder

    base = dc.replace(load_scenario("paper_fig6_work_nearby"), duration_s=duration_s)
    out: dict[str, Any] = {}
    gt = _ground_truth(base, duration_s)
    settings = {  # scenario, record, threaded sensing, compiled loop
        "camera_512x424_record": (base, True, False, True),
        "kinect_scanner_record": (_kinect_and_scanner(base), True, False, True),
        "camera_512x424_record_python_loop": (base, True, False, False),
        "camera_512x424_record_threaded": (base, True, True, False),
        "camera_512x424_no_record": (base, False, False, True),
        "camera_off_no_record": (gt, False, False, True),
        "camera_off_no_record_python_loop": (gt, False, False, False),
    }
    for name, (s, record, threaded, compiled) in settings.items():
        observers: list[Any] = []
        tmp = None
        if record:
            tmp = tempfile.TemporaryDirectory()
            observers.append(
                RerunRecorder(
                    Path(tmp.name) / "bench.rrd",
                    depth_every=RECORD_DEPTH_EVERY,
                    human_stride=RECORD_HUMAN_STRIDE,
                )
            )
        summary = run_scenario(s, observers=observers, threaded_sensing=threaded, compiled=compiled)
        out[name] = {
            "real_time_factor": summary["real_time_factor"],
            "controller_update_us": summary["controller_update_us"],
            "profile_s": summary["profile_s"],
            "sensing_cost_ms": summary.get("sensing", {}).get("sensing_cost_ms"),
            "loop": summary["loop"],
        }
        if tmp is not None:
            tmp.cleanup()
    return out


def _kinect_and_scanner(s: Scenario) -> Scenario:
    """The scenario's cell with only the paper's Kinect and the scanners (no ceiling camera)."""
    from safety_sim.sensing.specs import CameraSpec

    keep = tuple(
        x for x in s.sensing.sensors if not (isinstance(x, CameraSpec) and x.name != "kinect")
    )
    return dc.replace(s, sensing=dc.replace(s.sensing, sensors=keep))


def bench_sensing(n_poses: int = 60) -> dict[str, Any]:
    """Cost of one fused frame [ms] (all its sensors' ray casts, free space, fusion and d_s;
    SensorSuite's own timing) on paper_fig6_work_nearby's human poses, per sensor set."""
    base = load_scenario("paper_fig6_work_nearby")
    one_camera = dc.replace(base, sensing=dc.replace(
        base.sensing, source="camera", sensors=()), walls=base.walls)  # fmt: skip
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
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # not available on this platform
        return []


def run_bench(duration_s: float, repeats: int, every: int) -> dict[str, Any]:
    load_before = _load()
    states = recorded_states(duration_s=min(duration_s, 8.0), every=every)
    ctrl_runs = [bench_controller(states) for _ in range(repeats)]
    loop_runs = [bench_loop(duration_s) for _ in range(repeats)]
    sensing_runs = [bench_sensing() for _ in range(repeats)]
    sensing = {
        k: {m: _stats([r[k][m] for r in sensing_runs]) for m in ("median_ms", "p99_ms")}
        for k in sensing_runs[0]
    }
    ctrl: dict[str, Any] = {
        k: {
            "median_us": _stats([r[k]["median_us"] for r in ctrl_runs]),
            "p99_us": _stats([r[k]["p99_us"] for r in ctrl_runs]),
        }
        for k in ("fast", "compiled", "reference", "mink")
    }
    ctrl["mink_over_fast"] = _stats([r["mink_over_fast"] for r in ctrl_runs])
    ctrl["mink_over_compiled"] = _stats([r["mink_over_compiled"] for r in ctrl_runs])
    ctrl["compiled_vs_fast_max_cmd_diff_rad_s"] = max(
        r["compiled_vs_fast_max_cmd_diff_rad_s"] for r in ctrl_runs
    )
    ctrl["states"] = ctrl_runs[0]["states"]
    ctrl["fast_vs_reference_max_cmd_diff_rad_s"] = max(
        r["fast_vs_reference_max_cmd_diff_rad_s"] for r in ctrl_runs
    )
    loops = {
        k: {
            "real_time_factor": _stats([r[k]["real_time_factor"] for r in loop_runs]),
            "controller_update_median_us": _stats(
                [r[k]["controller_update_us"]["median"] for r in loop_runs]
            ),
            "profile_s": loop_runs[-1][k]["profile_s"],
            "sensing_cost_ms": loop_runs[-1][k]["sensing_cost_ms"],
            "loop": loop_runs[-1][k]["loop"],
        }
        for k in loop_runs[0]
    }
    return {
        "machine": {
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "cores": os.cpu_count(),
            "load_average_before": load_before,
            "load_average_after": _load(),
        },
        "settings": {"duration_s": duration_s, "repeats": repeats, "state_stride": every},
        "controller": ctrl,
        "closed_loop": loops,
        "sensing": sensing,
    }


def format_report(r: dict[str, Any]) -> str:
    c = r["controller"]

    def mmm(s: dict[str, float], fmt: str = "{:.1f}") -> str:
        return " / ".join(fmt.format(s[k]) for k in ("min", "median", "max"))

    mach = r["machine"]
    lines = [
        f"machine: {mach['cores']} cores, load average (1/5/15 min) before"
        f" {mach['load_average_before']}, after {mach['load_average_after']}",
        f"controller update over {c['states']} recorded states (min / median / max of the repeats)",
        f"  {'':<12}{'median [us]':>26}{'p99 [us]':>26}",
    ]
    for k in ("fast", "compiled", "reference", "mink"):
        lines.append(f"  {k:<12}{mmm(c[k]['median_us']):>26}{mmm(c[k]['p99_us']):>26}")
    lines.append(
        "  (fast: FastVelocityQpController.update from Python, the Python loop's update;"
        " compiled: the compiled loop's update, timed inside the kernel)"
    )
    lines.append(f"  mink / fast median ratio: {mmm(c['mink_over_fast'], '{:.2f}')}")
    lines.append(f"  mink / compiled median ratio: {mmm(c['mink_over_compiled'], '{:.2f}')}")
    lines.append(
        "  compiled vs fast commands: max |diff|"
        f" {c['compiled_vs_fast_max_cmd_diff_rad_s']:.1e} rad/s"
    )
    lines.append(
        f"  fast vs reference commands: max |diff| {c['fast_vs_reference_max_cmd_diff_rad_s']:.1e}"
        " rad/s"
    )
    lines.append("one fused sensor frame on paper_fig6's poses [ms] (min / median / max)")
    for k, v in r.get("sensing", {}).items():
        lines.append(
            f"  {k:<46} median {mmm(v['median_ms'], '{:.2f}')}   p99 {mmm(v['p99_ms'], '{:.2f}')}"
        )
    lines.append(
        "closed loop on paper_fig6_work_nearby (the paper cell: Kinect, ceiling camera, scanner),"
        " real-time factor (min / median / max)"
    )
    for k, v in r["closed_loop"].items():
        loop = v.get("loop", "")
        lines.append(f"  {k:<36}{mmm(v['real_time_factor'], '{:.2f}')}   {loop}")
    ratio_lines = []
    for a, b in (
        ("camera_512x424_record", "camera_512x424_record_python_loop"),
        ("camera_off_no_record", "camera_off_no_record_python_loop"),
    ):
        if a in r["closed_loop"] and b in r["closed_loop"]:
            ra = r["closed_loop"][a]["real_time_factor"]["median"]
            rb = r["closed_loop"][b]["real_time_factor"]["median"]
            ratio_lines.append(f"  compiled / python loop, {a}: {ra / rb:.2f}")
    lines.extend(ratio_lines)
    lines.append("controller update inside those loops, medians [us] (min / median / max)")
    for k, v in r["closed_loop"].items():
        lines.append(f"  {k:<36}{mmm(v['controller_update_median_us'])}")
    lines.append(
        "where the time goes (last repeat, camera + recording): the loop's thread [s of wall"
        " time]; the sensor thread's own time apart"
    )
    prof = dict(r["closed_loop"]["camera_512x424_record"]["profile_s"])
    worker = prof.pop("sensing_worker", 0.0)
    total = sum(prof.values())
    for k, v in sorted(prof.items(), key=lambda kv: -kv[1]):
        lines.append(f"  {k:<30}{v:8.3f}  {100 * v / total:5.1f} %")
    lines.append(f"  {'(sensor thread: captures)':<30}{worker:8.3f}")
    ks = r["closed_loop"].get("kinect_scanner_record")
    if ks is not None:
        lines.append(
            f"  closed loop, Kinect + scanner + recording: {mmm(ks['real_time_factor'], '{:.2f}')}"
        )
    sens = r.get("sensing", {}).get("kinect_scanner")
    lines.append("targets (issues 6 and 11), medians")
    if sens is not None:
        m = sens["median_ms"]["median"]
        lines.append(
            f"  {'fused frame, Kinect + scanner [ms]':<48}{m:8.2f}  target <= 3   "
            f"{'met' if m <= 3.0 else 'NOT met'}"
        )
    fast, ratio = c["fast"]["median_us"]["median"], c["mink_over_fast"]["median"]
    comp, ratio_c = c["compiled"]["median_us"]["median"], c["mink_over_compiled"]["median"]
    rtf = r["closed_loop"]["camera_512x424_record"]["real_time_factor"]["median"]
    for label, value, target, ok in (
        ("controller update, compiled loop [us]", comp, "<= 30", comp <= 30.0),
        ("controller update, Python loop [us]", fast, "<= 30", fast <= 30.0),
        ("mink / compiled", ratio_c, ">= 4", ratio_c >= 4.0),
        ("mink / fast", ratio, ">= 4", ratio >= 4.0),
        ("closed loop, paper cell + recording [x real time]", rtf, ">= 8", rtf >= 8.0),
    ):
        lines.append(f"  {label:<48}{value:8.2f}  target {target:<6} {'met' if ok else 'NOT met'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m safety_sim bench", description=__doc__)
    p.add_argument("--duration", type=float, default=6.0, help="simulated seconds per loop run")
    p.add_argument("--repeats", type=int, default=3, help="repeats of every figure")
    p.add_argument("--stride", type=int, default=5, help="use every n-th recorded state")
    p.add_argument("--out", type=Path, default=None, help="JSON output (default runs/bench-*.json)")
    args = p.parse_args(argv)
    if args.duration <= 0 or args.repeats < 1 or args.stride < 1:
        sys.stderr.write("safety_sim: error: --duration > 0, --repeats >= 1, --stride >= 1\n")
        return 2
    report = run_bench(args.duration, args.repeats, args.stride)
    out = args.out or Path("runs") / f"bench-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(format_report(report))
    print(f"  figures: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
