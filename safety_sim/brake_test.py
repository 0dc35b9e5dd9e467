"""``safety_sim brake-test``: stopping time and angle of the plant against the braking models,
in the spirit of ISO 10218-1's stopping measurements.

Sampled states: configurations spread over the task's workspace and beyond (the scenario's
start configuration with Gaussian joint offsets of ``spread_rad``, clipped to the joint range,
drawn again while the robot touches the floor or itself),
joint velocities in the direction of the task's motion (the end effector along ±y, through the
Jacobian's pseudo-inverse) scaled so the fastest joint runs at 33 / 66 / 100 % of its q̇_max,
payloads 0 / 1.5 / 3 kg. From each state held at constant velocity (torques = bias forces) the
``torque_limited`` plant's stop is triggered (q̇_cmd = 0) and measured per joint: the stopping
time t_i (the first time from which |q̇_i| ≤ ``metrics.STOPPED_RAD_S``) and angle
|q_i(t_i) − q_i(0)|.

Predictions: what a braking model promises is that a velocity inside its box |q̇_brake(t'_stop)|
stops within t'_stop, every joint. So each joint's measured time is compared with the robot's
predicted time: Table I's Eq. 3 (the max over joints), and the ``dynamic`` model's smallest
t'_stop whose box holds q̇ (bisection through the plug-in interface, as the step calls it).
The predicted angle is |q̇_i|·t (a stop that never speeds up). A prediction is *optimistic*
when it is shorter than measured by more than one step.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.braking import PANDA_LIMITS, stopping_time
from safety_sim.metrics import STOPPED_RAD_S
from safety_sim.outputs import figure, write_json
from safety_sim.parallel import TaskFailure, progress_lines, run_tasks
from safety_sim.plugins import BRAKING_MODELS, call_step_function
from safety_sim.scene import SceneConfig, build_scene
from safety_sim.sim import Simulation

FloatArray = NDArray[np.float64]
PAYLOADS_KG = (0.0, 1.5, 3.0)
SPEED_FRACTIONS = (0.33, 0.66, 1.0)
MAX_STOP_S = 2.0  # a stop not over by then counts as lasting this long
MODELS = ("constant", "dynamic")


@dataclass(frozen=True)
class BrakeTask:
    """State ``index`` of one payload: a configuration drawn from ``seed`` around ``q0_rad``."""

    payload_kg: float
    q0_rad: tuple[float, ...]
    index: int
    seed: int
    spread_rad: float = 0.4


@functools.cache
def _plant(payload_kg: float) -> tuple[Simulation, Any]:
    """The torque-limited plant with the payload, and the ``dynamic`` model on it (per process)."""
    sim = Simulation(build_scene(SceneConfig(payload_kg=payload_kg)), plant="torque_limited")
    return sim, BRAKING_MODELS.make("dynamic", None, limits=PANDA_LIMITS, sim=sim)


def task_direction(sim: Simulation, q_rad: FloatArray, y_sign: float) -> FloatArray:
    """Joint velocity direction that moves the end effector along ``y_sign``·y [rad/s per m/s],
    shape (7,)."""
    m, d = sim.model, sim.data
    d.qpos[sim.robot.qpos_adr] = q_rad
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jac = np.zeros((3, m.nv))
    site = m.site("panda/ee_site").id
    mujoco.mj_jacSite(m, d, jac, None, site)
    return np.linalg.pinv(jac[:, sim.robot.dof_adr]) @ np.array([0.0, y_sign, 0.0])


def measure_stop(
    sim: Simulation, q_rad: FloatArray, qd_rad_s: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The plant's stop from (q, q̇) at constant velocity: per joint (time [s], angle [rad])."""
    m, d, r = sim.model, sim.data, sim.robot
    sim.reset(q_rad, {})
    d.qvel[r.dof_adr] = qd_rad_s
    mujoco.mj_forward(m, d)
    r.hold()
    q0, n = d.qpos[r.qpos_adr].copy(), len(q_rad)
    t_stop, angle = np.full(n, MAX_STOP_S), np.zeros(n)
    moving_since = np.ones(n, dtype=bool)
    still_for = 0
    for k in range(int(MAX_STOP_S / sim.dt_s)):
        mujoco.mj_step1(m, d)
        r.apply(np.zeros(n))  # the plant's stop: command 0
        mujoco.mj_step2(m, d)
        qd, q = d.qvel[r.dof_adr], d.qpos[r.qpos_adr]
        still = np.abs(qd) <= STOPPED_RAD_S
        newly = still & moving_since
        t_stop[newly], angle[newly] = (k + 1) * sim.dt_s, np.abs(q - q0)[newly]
        t_stop[~still], moving_since = MAX_STOP_S, ~still
        still_for = still_for + 1 if still.all() else 0
        if still_for >= 50:
            break
    return t_stop, angle


def dynamic_time(sim: Simulation, model: Any, q_rad: FloatArray, qd_rad_s: FloatArray) -> float:
    """The smallest t'_stop [s] whose box |q̇_brake| holds the velocity (every joint; inf: none
    up to MAX_STOP_S), by bisection through the plug-in interface."""
    n = len(q_rad)
    sim.reset(q_rad, {})
    sim.data.qvel[sim.robot.dof_adr] = qd_rad_s
    mujoco.mj_forward(sim.model, sim.data)

    def holds(t_s: float) -> bool:
        box = call_step_function(model, np.r_[np.full(n, t_s), q_rad, qd_rad_s], n)
        return bool(np.all(box >= np.abs(qd_rad_s)))

    if not holds(MAX_STOP_S):
        return np.inf
    lo, hi = 0.0, MAX_STOP_S
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if holds(mid) else (mid, hi)
    return hi


def run_state(task: BrakeTask) -> list[dict[str, Any]]:
    """One sampled configuration at every speed fraction: measured and predicted, per joint."""
    sim, model = _plant(task.payload_kg)
    lim, k = PANDA_LIMITS, task.index
    rng = np.random.default_rng([task.seed, k])  # the same configurations for every payload
    for _ in range(1000):  # a configuration in which the robot touches nothing (floor, itself)
        q = np.clip(np.asarray(task.q0_rad) + rng.normal(0.0, task.spread_rad, 7),
                    lim.q_min_rad + 0.05, lim.q_max_rad - 0.05)  # fmt: skip
        sim.reset(q, {})
        if sim.data.ncon == 0:
            break
    else:
        raise RuntimeError(f"brake-test: no contact-free configuration near {task.q0_rad}")
    direction = task_direction(sim, q, 1.0 if k % 2 == 0 else -1.0)
    unit = direction / np.max(np.abs(direction) / lim.qd_max_rad_s)
    rows = []
    for frac in SPEED_FRACTIONS:
        qd = frac * unit
        t, angle = measure_stop(sim, q, qd)
        rows.append({
                "payload_kg": task.payload_kg, "state": k, "speed_fraction": frac,
                "q_rad": q.tolist(), "qd_rad_s": qd.tolist(),
                "measured_s": t.tolist(), "measured_rad": angle.tolist(),
                "constant_s": [stopping_time(qd, lim)] * 7,
                "dynamic_s": [dynamic_time(sim, model, q, qd)] * 7,
            })  # fmt: skip
    return rows


def summarise(rows: list[dict[str, Any]], dt_s: float = 0.001) -> dict[str, Any]:
    """Per payload and model: the fraction of (state, joint) pairs where the model is
    optimistic, the worst excess [s] and [rad], the median slack where conservative [s]."""
    out: dict[str, Any] = {}
    for payload in sorted({r["payload_kg"] for r in rows}):
        mine = [r for r in rows if r["payload_kg"] == payload]
        measured = np.array([r["measured_s"] for r in mine]).ravel()
        angle = np.array([r["measured_rad"] for r in mine]).ravel()
        speed = np.abs(np.array([r["qd_rad_s"] for r in mine])).ravel()
        entry: dict[str, Any] = {"pairs": int(measured.size)}
        for name in MODELS:
            pred = np.array([r[f"{name}_s"] for r in mine]).ravel()
            excess = measured - pred
            optimistic = excess > dt_s
            ang_excess = angle - speed * pred
            slack = -excess[~optimistic & np.isfinite(pred)]
            entry[name] = {
                "optimistic_fraction": float(np.mean(optimistic)),
                "worst_excess_s": float(max(0.0, excess.max())),
                "worst_excess_rad": float(max(0.0, np.nanmax(ang_excess))),
                "median_slack_s": float(np.median(slack)) if slack.size else None,
                "refused_fraction": float(np.mean(~np.isfinite(pred))),
            }
        out[f"{payload:g}"] = entry
    return out


def format_table(summary: dict[str, Any]) -> str:
    lines = [f"{'payload':>8} {'model':>9} {'optimistic':>10} {'worst [s]':>9} {'worst [rad]':>11}"
             f" {'median slack [s]':>16} {'refused':>7}"]  # fmt: skip
    for payload, entry in summary.items():
        for name in MODELS:
            e = entry[name]
            slack = "-" if e["median_slack_s"] is None else f"{e['median_slack_s']:.3f}"
            lines.append(f"{payload + ' kg':>8} {name:>9} {e['optimistic_fraction']:>10.1%} "
                         f"{e['worst_excess_s']:>9.3f} {e['worst_excess_rad']:>11.4f} "
                         f"{slack:>16} {e['refused_fraction']:>7.1%}")  # fmt: skip
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], path: Path) -> Path:
    """Predicted against measured stopping time, per model, per joint (markers) and payload
    (colours)."""
    colours = dict(zip(PAYLOADS_KG, ("tab:blue", "tab:orange", "tab:red"), strict=True))
    with figure(path, 1, 2, figsize=(11, 5), dpi=110, sharex=True, sharey=True) as (fig, axes):
        for ax, name in zip(axes, MODELS, strict=True):
            for payload in sorted({r["payload_kg"] for r in rows}):
                mine = [r for r in rows if r["payload_kg"] == payload]
                meas = np.array([r["measured_s"] for r in mine])
                pred = np.minimum(np.array([r[f"{name}_s"] for r in mine]), MAX_STOP_S)
                for j in range(meas.shape[1]):
                    ax.scatter(meas[:, j], pred[:, j], s=10, marker=f"${j + 1}$",
                               color=colours.get(payload, "k"),
                               label=f"{payload:g} kg" if j == 0 else None)  # fmt: skip
            top = max(0.6, float(np.max([r["measured_s"] for r in rows])))
            ax.plot([0, top], [0, top], "k--", lw=0.8)
            ax.set(title=f"{name}: below the line = optimistic", xlabel="measured stop [s]")
            ax.legend()
        axes[0].set_ylabel("predicted stop [s] (digit = joint)")
    return path


def run_brake_test(q0_rad: FloatArray, n: int, seed: int, jobs: int, out: Path) -> dict[str, Any]:
    """The whole test: ``n`` configurations per payload; writes brake_test.json and .png."""
    q0 = tuple(map(float, q0_rad))
    tasks = [BrakeTask(p, q0, k, seed) for p in PAYLOADS_KG for k in range(n)]

    def line(i: int, result: Any) -> str:
        t = tasks[i]
        return f"payload {t.payload_kg:g} kg, state {t.index}" + (
            f": {result.message}" if isinstance(result, TaskFailure) else "")  # fmt: skip

    results = run_tasks(run_state, tasks, jobs, on_done=progress_lines(len(tasks), line))
    rows = []
    for r in results:
        if isinstance(r, TaskFailure):
            raise RuntimeError(f"brake-test: a state failed: {r.message}")
        rows += r
    summary = summarise(rows)
    doc = {"n": n, "seed": seed, "summary": summary, "rows": rows}
    write_json(out / "brake_test.json", doc, indent=1)
    plot(rows, out / "brake_test.png")
    return doc
