"""The closed loop at 1 kHz: human, sensor, safety policy, controller, robot, ground truth.

:class:`ClosedLoop` builds a scenario's pieces once (the cell, the plug-ins from their
registries, the sensors); :func:`run_scenario` runs the compiled step (:mod:`safety_sim.step`)
from frame to frame, captures and pushes the sensors' readings between, hands the typed records
(``safety_sim.records``) to the observers (the rerun recorder, progress) and computes the summary
with ``safety_sim.metrics``; it never imports rerun.
"""

from __future__ import annotations

import functools
import json
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from safety_sim.braking import PANDA_LIMITS, brake_velocity, joint_stopping_times
from safety_sim.control import QpController
from safety_sim.errors import ScenarioError
from safety_sim.expectations import check_expectations
from safety_sim.ground_truth import ContactMonitor, HumanGroundTruth
from safety_sim.human import HumanMotion, HumanTimeline
from safety_sim.metrics import round_floats, safety_metrics, task_metrics
from safety_sim.plugins import BRAKING_MODELS, POLICIES, REFERENCES
from safety_sim.records import Event, EventKind, RunInfo, RunObserver, StepLog, frame_record
from safety_sim.scenario import Scenario, plugin_params, task_params
from safety_sim.scene import EE_SITE, BoxObstacle, SceneConfig, build_scene, human_prefix
from safety_sim.sensing.build import make_source, recorded_camera_pose, wall_obstacle
from safety_sim.separation import SeparationSource
from safety_sim.setup_ik import HOME_Q_RAD, site_rotation, solve_pose
from safety_sim.sim import Simulation
from safety_sim.step import S_LIMITED, S_RESTARTS, S_SATURATED, TIMER_SECTIONS, Step
from safety_sim.timing import FrameTiming
from safety_sim.trajectory import STATE_PROGRESS
from safety_sim.workspace import WorkspaceCircle, fit_workspace_circle

OBSERVER_BATCH = 100  # steps per on_steps batch (100 ms)
# Where a run's wall time goes (summary["profile_s"]); "sensing" includes the separation.
PROFILE_SECTIONS = (*TIMER_SECTIONS, "sensing", "recording", "step_calls")


@functools.lru_cache(maxsize=8)
def cached_scene(config: SceneConfig) -> Any:
    """Compiling the cell takes about a second (the Panda's meshes); sweeps and checks run many
    scenarios on the same cell in one process, so the compiled scene is reused (every run makes
    its own MjData)."""
    return build_scene(config)


@functools.lru_cache(maxsize=32)
def _task_setup(
    config: SceneConfig, task_points: tuple[tuple[float, float, float], ...], margin_m: float
) -> tuple[np.ndarray, WorkspaceCircle]:
    """Initial configuration at the first task point (IK with mink) and the workspace circle
    over IK configurations at every task point (cached: pure functions of their arguments)."""
    scene = cached_scene(config)
    model, ix = scene.model, scene.index
    rot = site_rotation(model, EE_SITE, HOME_Q_RAD)
    q0 = solve_pose(model, EE_SITE, np.array(task_points[0]), rot, HOME_Q_RAD)
    qs, q = [], q0
    for p in task_points:
        q = solve_pose(model, EE_SITE, np.array(p), rot, q)
        qs.append(q)
    circle = fit_workspace_circle(model, ix.robot_qpos_adr, ix.robot_collision_geoms, qs, margin_m)
    q0.setflags(write=False)
    return q0, circle


@dataclass
class Progress:
    """A one-line progress bar on stderr, redrawn at most twice a second."""

    total_s: float
    stream: TextIO = field(default_factory=lambda: sys.stderr)
    enabled: bool = True
    _last: float = 0.0
    _t0: float = field(default_factory=time.perf_counter)

    def update(self, t_s: float, final: bool = False) -> None:
        now = time.perf_counter()
        if not self.enabled or (not final and now - self._last < 0.5):
            return
        self._last = now
        frac = min(1.0, t_s / self.total_s) if self.total_s > 0 else 1.0
        rtf = t_s / max(now - self._t0, 1e-9)
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        end = "\n" if final else "\r"
        pct = f"{100 * frac:5.1f}%"
        self.stream.write(f"[{bar}] {pct}  t={t_s:6.2f}/{self.total_s:.2f} s  {rtf:5.1f}x{end}")
        self.stream.flush()


class ClosedLoop:
    """Everything one scenario run needs, built once: the cell and its simulation, the humans,
    the plug-ins (policy, braking model, reference) from their registries, the controller,
    the frame timing, the separation source and the contact monitor."""

    def __init__(self, scenario: Scenario, source: SeparationSource | None = None) -> None:
        self.scenario = sc = scenario
        c, sn = scenario.controller, scenario.sensing
        self.limits = PANDA_LIMITS
        self.scene = cached_scene(
            SceneConfig(
                robot_variant=sc.robot.variant,
                payload_kg=sc.robot.payload_kg,
                payload_com_m=sc.robot.payload_com_m,
                payload_inertia_kgm2=sc.robot.payload_inertia_kgm2,
                camera=recorded_camera_pose(sn, c.t_acq_s),
                obstacles=tuple(BoxObstacle(o.pos_m, o.half_size_m) for o in sc.obstacles)
                + tuple(wall_obstacle(w) for w in sc.walls),
                n_humans=1 + len(sc.other_humans),
            )
        )
        self.sim = Simulation(self.scene, limits=self.limits, plant=sc.robot.plant)
        model, ix = self.scene.model, self.scene.index
        self.dt_s = self.sim.dt_s
        specs = (sc.human, *sc.other_humans)
        self.humans = [(human_prefix(i), HumanMotion(h.script())) for i, h in enumerate(specs)]
        # Independent streams: the sensor's faults and the task's operator never share draws.
        sensor_seed, task_seed = np.random.SeedSequence(sc.seed).spawn(2)
        self.rng = np.random.default_rng(sensor_seed)
        rot = site_rotation(model, EE_SITE, HOME_Q_RAD)
        self.task = REFERENCES.make(
            sc.task.kind, task_params(sc.task), rot=rot, rng=np.random.default_rng(task_seed)
        )
        self.q0_rad, self.workspace = _task_setup(
            self.scene.config,
            tuple(tuple(map(float, p)) for p in self.task.points_m),
            c.workspace_margin_m,
        )
        ctx = {"limits": self.limits, "v_h_m_s": c.v_h_m_s, "dt_s": self.dt_s}
        self.policy = POLICIES.make(
            c.mode, plugin_params(POLICIES, c.mode, c.params, "controller.params"), **ctx
        )
        params = plugin_params(
            BRAKING_MODELS, c.braking_model, c.braking_params, "controller.braking_params"
        )
        self.brake = BRAKING_MODELS.make(c.braking_model, params, **ctx, sim=self.sim)
        self.controller = QpController(
            model, ix.ee_site, ix.robot_dof_adr, self.limits, modulate=c.modulate_trajectory
        )
        self.timing = FrameTiming(
            c.v_h_m_s, self.dt_s, c.t_acq_s, c.timing_rule, c.stale_timeout_s, 1.0 / sn.rate_hz
        )
        self.source = source or make_source(sc, model, self.sim.data, ix, self.workspace)
        self.contact = ContactMonitor(model, ix.human_geoms, ix.robot_collision_geoms)

    def human_poses(self, t_s: float) -> dict[str, Any]:
        poses: dict[str, Any] = {}
        for prefix, motion in self.humans:
            poses.update(motion.body_poses(t_s, prefix))
        return poses

    @property
    def path_progress_m(self) -> float:
        return float(self.task.function.state[STATE_PROGRESS])

    @property
    def plugin_paths(self) -> dict[str, str]:
        """Which path each plug-in ran: ``compiled`` or ``python`` (the summary's ``plugins``)."""
        fns = {"policy": self.policy.function, "braking_model": self.brake,
               "reference": self.task.function}  # fmt: skip
        return {k: f"{f.name} ({'compiled' if f.compiled else 'python'})" for k, f in fns.items()}


def derive_columns(cols: dict[str, np.ndarray], loop: ClosedLoop) -> None:
    """Per batch of rows: ``t_stop_required_s``, Eq. (3) at the measured velocity, and
    ``qd_brake_table1_rad_s``, Table I's Eq. (5) at the frame's true age (the envelope of the
    paper's constant model, beside the run's own model in ``qd_brake_rad_s``)."""
    lim = loop.limits
    cols["t_stop_required_s"][:] = np.max(joint_stopping_times(cols["qd_meas_rad_s"], lim), axis=1)
    age = np.maximum(cols["frame_age_s"], loop.scenario.controller.t_acq_s)
    t_true = np.maximum(cols["t_col_s"] - loop.dt_s - age, 0.0)
    cols["qd_brake_table1_rad_s"][:] = brake_velocity(t_true[:, None], lim)


# Configurations whose compiled code this process has loaded (see warm_up).
_WARM: set[tuple[Any, ...]] = set()
WARM_UP_S = 0.1  # simulated time of the throwaway run that loads the kernels [s]


def warm_up(scenario: Scenario) -> float:
    """Load the compiled code a run of ``scenario`` calls; returns the time it took [s].

    numba loads a cached kernel at its first call, which would otherwise land inside the first
    run's timed loop and lower its real-time factor. A throwaway
    run of ``WARM_UP_S`` on a fresh ``ClosedLoop`` (the scene is cached) makes those calls; once
    per process and configuration. If it fails, the real run reports the failure.
    """
    sn, c = scenario.sensing, scenario.controller
    key = (sn.source, sn.classifier, c.mode, c.braking_model, scenario.task.kind,
           len(scenario.other_humans) > 0)  # fmt: skip
    if key in _WARM:
        return 0.0
    t0 = time.perf_counter()
    short = dc_replace(scenario, duration_s=min(WARM_UP_S, scenario.duration_s))
    try:
        run_scenario(short, warm=False)
    except Exception:  # noqa: BLE001 - the real run raises it again, with its summary
        return time.perf_counter() - t0
    _WARM.add(key)
    return time.perf_counter() - t0


def run_scenario(
    scenario: Scenario,
    out_dir: Path | None = None,
    observers: list[RunObserver] | None = None,
    progress: bool = False,
    loop: ClosedLoop | None = None,
    warm: bool = True,
    single_steps: bool = False,
) -> dict[str, Any]:
    """Run one scenario; returns the summary (also written to ``out_dir/summary.json``).

    The run alternates the compiled step (from one sensor frame to the next) with the frame's
    capture in Python. ``warm`` first loads the compiled code outside the timed loop
    (:func:`warm_up`; ``warm_up_s`` in the summary, part of ``wall_time_s``, not of
    ``loop_wall_time_s``, from which the real-time factor is computed). ``single_steps`` calls the
    step once per control period (the same kernel: a driver for debugging, e.g. an observer
    that inspects every step; slow). Ctrl-C ends the run early
    with ``"interrupted": true``; an exception is recorded as ``"error"`` and re-raised after the
    summary and the observers have been finalised.
    """
    observers = observers or []
    wall0 = time.perf_counter()
    warm_up_s = warm_up(scenario) if warm else 0.0
    loop = loop or ClosedLoop(scenario)
    sim, data, dt = loop.sim, loop.sim.data, loop.dt_s
    n_steps = int(round(scenario.duration_s / dt))
    log = StepLog(n_steps, derive=lambda cols: derive_columns(cols, loop))
    events: list[Event] = []
    info = RunInfo(scenario, loop.scene.model, loop.scene.index, loop.workspace,
                   getattr(loop.source, "camera_spec", None))  # fmt: skip
    for ob in observers:
        ob.on_start(info)

    def emit(event: Event) -> None:
        events.append(event)
        for ob in observers:
            ob.on_event(event)

    def take() -> None:
        """The last chunk's rows and events (also those before a failing plug-in)."""
        if len(step.chunk_rows):
            log.extend(step.columns(), len(step.chunk_rows))
        for k, code, a, b in step.events.tolist():
            emit(_event(int(k) * dt, EventKind(int(code)), a, b))

    sim.reset(loop.q0_rad, loop.human_poses(0.0))
    if loop.contact.distance(data) <= 0.0:  # bad input, before anything is simulated
        raise ScenarioError("human.start_xy_m: a human starts overlapping the robot")
    learn = getattr(loop.source, "learn_background", None)
    if learn is not None and scenario.sensing.classifier == "realistic":
        learn(data, loop.rng)
    timeline = HumanTimeline(loop.humans, dt)
    truth = HumanGroundTruth(loop.scene.model, loop.scene.index.human_geoms, loop.workspace, dt)
    step = Step(sim, timeline, truth, loop.contact, loop.timing, loop.policy, loop.brake,
                loop.task, loop.controller)  # fmt: skip
    bar = Progress(scenario.duration_s, enabled=progress)
    period = max(1, int(round(1.0 / (scenario.sensing.rate_hz * dt))))
    prof = dict.fromkeys(PROFILE_SECTIONS, 0.0)
    clock, flushed, interrupted, error = time.perf_counter, 0, False, None
    unseen = 0  # delivered frames in which no sensor found a human point
    # Ctrl-C sets a flag read between chunks, so an interrupt never lands inside an observer.
    stop: list[bool] = []
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    wall_loop0 = clock()
    try:
        i, start_b = 0, False
        while i < n_steps:
            if stop:
                raise KeyboardInterrupt
            # a frame step's part A (physics, ground truth) alone, then its capture
            i1 = i if not start_b and i % period == 0 else min((i // period + 1) * period, n_steps)
            end_a = i1 < n_steps
            if single_steps and i1 > i + 1:  # the debugging driver: one step per call
                i1, end_a = i + 1, False
            c0 = clock()
            try:
                step.run(i, i1, start_b, end_a)
            finally:
                take()
            c1 = clock()
            prof["step_calls"] += c1 - c0
            if end_a:  # the capture at step i1 (after its physics), pushed, then recorded
                reading = loop.source.capture(data, loop.rng)
                record = frame_record(i1 * dt, data, loop.source, reading)
                if not reading.dropped:
                    loop.timing.push(reading)
                    unseen += not reading.human_seen
                c2 = clock()
                prof["sensing"] += c2 - c1
                for ob in observers:
                    ob.on_frame(record)
            c3 = clock()
            while log.n - flushed >= OBSERVER_BATCH:
                view = log.view(flushed, flushed + OBSERVER_BATCH)
                for ob in observers:
                    ob.on_steps(view)
                flushed += OBSERVER_BATCH
            prof["recording"] += clock() - c3
            bar.update(log.n * dt)
            i, start_b = i1, end_a
    except KeyboardInterrupt:
        interrupted = True
        emit(Event(log.n * dt, EventKind.INTERRUPTED.label, "SIGINT"))
    except Exception as err:  # recorded, then re-raised
        error = f"{type(err).__name__}: {err}"
        emit(Event(log.n * dt, EventKind.ERROR.label, error))
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        for k, name in enumerate(TIMER_SECTIONS):  # the kernel's own sections
            prof[name] += float(step.timers_us[k]) * 1e-6
            prof["step_calls"] -= float(step.timers_us[k]) * 1e-6
        close = getattr(loop.source, "close", None)
        if close is not None:
            close()
        if log.n > flushed:
            for ob in observers:
                ob.on_steps(log.view(flushed, log.n))
        bar.update(log.n * dt, final=True)
        run = {"profile_s": {k: round(v, 4) for k, v in prof.items()}, "warm_up_s": warm_up_s,
               "interrupted": interrupted, "frames_nobody_seen": unseen}  # fmt: skip
        run |= {"error": error} if error else {}
        summary = summarise(loop, step, log, events, clock() - wall_loop0, clock() - wall0, run)
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        for ob in observers:
            ob.on_finish(summary)
    if error:
        raise RuntimeError(error)
    return summary


def _event(t_s: float, kind: EventKind, a: float, b: float) -> Event:
    """A step's event row as an Event."""
    if kind in (EventKind.STALE_SENSOR, EventKind.SENSOR_RECOVERED):
        return Event(t_s, kind.label, f"frame age {a:.3f} s")
    if kind is EventKind.QP_FALLBACK:
        return Event(t_s, kind.label, f"solver status boxqp rank {int(a)}, {int(b)} restarts")
    return Event(t_s, kind.label, f"max |qd| {a:.4f} rad/s")


def summarise(
    loop: ClosedLoop, step: Step, log: StepLog, events: list[Event], wall_loop_s: float,
    wall_s: float, run: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    """The run's summary: the scenario, the safety and task metrics from the log and the
    step's counters, the events, the expectations, and ``run`` (profile, flags), rounded."""
    sc = loop.scenario
    cols = log.view()
    sim_time = log.n * loop.dt_s
    summary: dict[str, Any] = {
        "scenario": sc.name,
        "controller_mode": sc.controller.mode,
        "sensing_source": sc.sensing.source,
        "timing_rule": sc.controller.timing_rule,
        "seed": sc.seed,
        "sim_time_s": sim_time,
        "wall_time_s": wall_s,
        "loop_wall_time_s": wall_loop_s,
        "real_time_factor": sim_time / wall_loop_s if wall_loop_s > 0 else 0.0,
    }
    summary.update(safety_metrics(cols, sc.controller.v_h_m_s))
    min_sep_m = step.min_sep_m
    summary["min_separation_m"] = float(min_sep_m) if np.isfinite(min_sep_m) else None
    summary.update(task_metrics(cols))
    summary["path_progress_m"] = loop.path_progress_m
    summary["path_progress"] = loop.path_progress_m
    summary["rate_limited_commands"] = int(step.scalars[S_LIMITED])
    summary["torque_saturated_steps"] = int(step.scalars[S_SATURATED])
    summary["qp_restarts"] = int(step.scalars[S_RESTARTS])  # boxQP answers restarted to optimum
    summary["frames_used"] = loop.timing.frames_used
    sensing_summary = getattr(loop.source, "summary", None)
    if sensing_summary is not None:
        summary["sensing"] = sensing_summary()
        summary["sensed_error_max_m"] = summary["sensing"]["sensed_error_max_m"]
    summary["stale_events"] = sum(1 for e in events if e.kind == "stale_sensor")
    summary["workspace"] = loop.workspace.to_dict()
    compact: list[dict[str, Any]] = []
    counts: dict[str, int] = {}
    for ev in events:
        counts[ev.kind] = counts.get(ev.kind, 0) + 1
        if counts[ev.kind] <= 20:
            compact.append(ev.to_dict())
    summary["events"] = compact
    summary["event_counts"] = counts
    results = check_expectations(dict(sc.expect), summary)
    summary["expectations"] = [asdict(r) for r in results]  # key, expected, actual, passed
    summary["expectations_passed"] = all(r.passed for r in results)
    summary["plugins"] = loop.plugin_paths
    return round_floats(summary | run)
