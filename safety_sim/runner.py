"""The closed loop at 1 kHz: human, sensor, safety policy, controller, robot, ground truth.

The runner produces typed records (``safety_sim.records``) for observers (the rerun recorder,
progress) and computes the summary with ``safety_sim.metrics``; it never imports rerun.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from safety_sim.braking import PANDA_LIMITS, brake_velocity, joint_stopping_times
from safety_sim.compiled_loop import (
    EV_ENTRY,
    EV_FALLBACK,
    EV_RECOVERED,
    EV_STALE,
    TIMER_SECTIONS,
    CompiledSteps,
    compiled_form,
)
from safety_sim.control import (
    BrakingVelocityLimit,
    JointPositionLimit,
    MaxVelocityLimit,
    VelocityQpController,
)
from safety_sim.control.fast import FastVelocityQpController
from safety_sim.expectations import check_expectations
from safety_sim.ground_truth import ContactMonitor, HumanGroundTruth
from safety_sim.human import HumanMotion, HumanTimeline
from safety_sim.metrics import round_floats, safety_metrics, task_metrics
from safety_sim.pipeline import Captured, ThreadedCapture, make_capture
from safety_sim.policies import (
    BrakingQpPolicy,
    IsoSsmPolicy,
    NoSafetyPolicy,
    PolicyInput,
    SafetyPolicy,
    ZonesPolicy,
)
from safety_sim.records import Event, RunInfo, RunObserver, StepLog
from safety_sim.scenario import Scenario
from safety_sim.scene import (
    EE_SITE,
    BoxObstacle,
    SceneConfig,
    build_scene,
    human_prefix,
)
from safety_sim.sensing.build import make_source, recorded_camera_pose, wall_obstacle
from safety_sim.separation import SeparationMonitor, SeparationSource
from safety_sim.setup_ik import HOME_Q_RAD, site_rotation, solve_pose
from safety_sim.sim import Simulation
from safety_sim.trajectory import (
    OnlineTargetReference,
    ShuttleTrajectory,
    TimeScaledReference,
    WaypointTrajectory,
)
from safety_sim.workspace import WorkspaceCircle, fit_workspace_circle

CONTACT_NEAR_M = 0.05  # per-step exact 3D distance below this (contact is d <= 0); sampled above
EXACT_DISTANCE_EVERY = 20  # steps between uncapped 3D distance evaluations
OBSERVER_BATCH = 100  # steps per on_steps batch (100 ms)
# Where a run's wall time goes (summary["profile_s"]); "sensing" includes the separation.
PROFILE_SECTIONS = (
    "physics",
    "human",
    "ground_truth",
    "sensing",
    "safety_policy",
    "controller",
    "robot_interface_and_logging",
    "logging",
    "recording",
    "sensing_worker",  # the captures' own time, on the worker thread when threaded
    "compiled_steps",  # the compiled loop's calls, beyond its kernel's own sections above
)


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


def make_reference(
    scenario: Scenario, rot: Any, rng: np.random.Generator
) -> tuple[Any, list[np.ndarray]]:
    """The task reference and the end-effector positions the workspace must cover (the first is
    the start pose)."""
    t = scenario.task
    if t.kind == "teleop":
        ref = OnlineTargetReference(
            rng, rot, t.teleop_box_min_m, t.teleop_box_max_m, t.start_m, t.teleop_speed_m_s
        )
        lo, hi = np.array(t.teleop_box_min_m), np.array(t.teleop_box_max_m)
        corners = [np.where([i & 1, i & 2, i & 4], hi, lo) for i in range(8)]
        return ref, [np.array(t.start_m, dtype=float), *corners]
    if t.kind == "pick_place":
        traj: Any = WaypointTrajectory(t.waypoints_m, rot, t.v_max_m_s, t.a_max_m_s2, t.dwell_s)
    else:
        traj = ShuttleTrajectory(t.start_m, t.length_m, rot, t.v_max_m_s, t.a_max_m_s2, t.dwell_s)
    taus = np.linspace(0.0, traj.period_s, 17)[:-1]
    return TimeScaledReference(traj), [traj.sample(float(tau)).pos_m for tau in taus]


def make_policy(scenario: Scenario) -> SafetyPolicy:
    c = scenario.controller
    if c.mode == "none":
        return NoSafetyPolicy()
    if c.mode == "zones":
        return ZonesPolicy(c.stop_radius_m, c.slow_radius_m, c.slow_scale, c.v_h_m_s)
    if c.mode == "iso_ssm":
        return IsoSsmPolicy(
            reaction_time_s=c.reaction_time_s,
            sensor_uncertainty_m=c.sensor_uncertainty_m,
            intrusion_distance_m=c.intrusion_distance_m,
            v_h_m_s=c.v_h_m_s,
        )
    return BrakingQpPolicy(lag_compensation=c.lag_compensation)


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


def _cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class ClosedLoop:
    """Everything one scenario run needs, built once."""

    def __init__(self, scenario: Scenario, source: SeparationSource | None = None) -> None:
        self.scenario = scenario
        self.limits = PANDA_LIMITS
        sn = scenario.sensing
        self.scene = cached_scene(
            SceneConfig(
                robot_variant=scenario.robot.variant,
                camera=recorded_camera_pose(sn, scenario.controller.t_acq_s),
                obstacles=tuple(BoxObstacle(o.pos_m, o.half_size_m) for o in scenario.obstacles)
                + tuple(wall_obstacle(w) for w in scenario.walls),
                n_humans=1 + len(scenario.other_humans),
            )
        )
        self.sim = Simulation(self.scene, robot_mode=scenario.robot.mode, limits=self.limits)
        model, ix = self.scene.model, self.scene.index
        self.dt_s = self.sim.dt_s
        specs = (scenario.human, *scenario.other_humans)
        self.humans = [(human_prefix(i), HumanMotion(h.script())) for i, h in enumerate(specs)]
        # Independent streams: the sensor's faults and the task's operator never share draws.
        sensor_seed, task_seed = np.random.SeedSequence(scenario.seed).spawn(2)
        self.rng = np.random.default_rng(sensor_seed)
        rot = site_rotation(model, EE_SITE, HOME_Q_RAD)
        self.reference, task_points = make_reference(
            scenario, rot, np.random.default_rng(task_seed)
        )
        self.q0_rad, self.workspace = _task_setup(
            self.scene.config,
            tuple(tuple(map(float, p)) for p in task_points),
            scenario.controller.workspace_margin_m,
        )
        c = scenario.controller
        velocity_limits: list[Any] = [
            MaxVelocityLimit(self.limits),
            JointPositionLimit(self.limits),
        ]
        velocity_limits.append(BrakingVelocityLimit())
        self.policy = make_policy(scenario)
        controller_cls: Any = (
            FastVelocityQpController if c.implementation == "fast" else VelocityQpController
        )
        self.controller = controller_cls(
            model,
            ix.ee_site,
            ix.robot_dof_adr,
            self.reference,
            self.limits,
            velocity_limits,
            modulate=c.modulate_trajectory,
        )
        self.monitor = SeparationMonitor(
            v_h_m_s=c.v_h_m_s,
            dt_s=self.dt_s,
            t_acq_s=c.t_acq_s,
            rule=c.timing_rule,
            stale_timeout_s=c.stale_timeout_s,
            frame_period_s=1.0 / scenario.sensing.rate_hz,
        )
        self.source = source or self._make_source()
        self.contact = ContactMonitor(model, ix.human_geoms, ix.robot_collision_geoms)

    def human_poses(self, t_s: float) -> dict[str, Any]:
        if len(self.humans) == 1:  # the same dict object while the human stands still
            prefix, motion = self.humans[0]
            return motion.body_poses(t_s, prefix)
        poses: dict[str, Any] = {}
        for prefix, motion in self.humans:
            poses.update(motion.body_poses(t_s, prefix))
        return poses

    def _make_source(self) -> SeparationSource:
        return make_source(
            self.scenario, self.scene.model, self.sim.data, self.scene.index, self.workspace
        )


def derive_columns(cols: dict[str, np.ndarray], limits: Any, dt_s: float, t_acq_s: float) -> None:
    """Columns that follow from others, computed per batch instead of per step.

    ``qd_brake_rad_s`` is the braking envelope that holds whatever the timing rule: Eq. (5) at
    t'_stop = t_col − Δt − max(age, t_acq) (the frame's true age). A joint inside it can stop
    before a human moving at ≤ v_h reaches the workspace; the safety checks read it.
    ``t_stop_required_s`` is Eq. (3) at the measured velocity.
    """
    age = np.maximum(cols["frame_age_s"], t_acq_s)
    t_avail = np.maximum(cols["t_col_s"] - dt_s - age, 0.0)
    cols["qd_brake_rad_s"][:] = brake_velocity(t_avail[:, None], limits)
    cols["t_stop_required_s"][:] = np.max(
        joint_stopping_times(cols["qd_meas_rad_s"], limits), axis=1
    )


# Configurations whose compiled kernels this process has loaded (see warm_up).
_WARM: set[tuple[Any, ...]] = set()
WARM_UP_S = 0.1  # simulated time of the throwaway run that loads the kernels [s]


def _warm_key(scenario: Scenario, compiled: bool = True) -> tuple[Any, ...]:
    """What decides which kernels a run calls (and so has to load)."""
    sn, c = scenario.sensing, scenario.controller
    return (compiled, sn.source, sn.classifier, c.implementation, c.mode, c.timing_rule,
            scenario.robot.mode, scenario.task.kind, len(scenario.other_humans) > 0)  # fmt: skip


def warm_up(scenario: Scenario, compiled: bool = True) -> float:
    """Load the compiled kernels a run of ``scenario`` calls; returns the time it took [s].

    numba loads a cached kernel from ``__pycache__`` at its first call (~0.3 s for a camera run
    in all), which would otherwise land inside the first run's timed loop and lower its
    real-time factor by ~20 % for a 6 s scenario. A throwaway run of ``WARM_UP_S`` on a fresh
    ``ClosedLoop`` (the scene is cached) makes those calls; once per process and configuration.
    It records nothing; if it fails, the real run reports the failure.
    """
    key = _warm_key(scenario, compiled)
    if key in _WARM:
        return 0.0
    t0 = time.perf_counter()
    short = dc_replace(scenario, duration_s=min(WARM_UP_S, scenario.duration_s))
    try:
        run_scenario(short, warm=False, compiled=compiled)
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
    threaded_sensing: bool = False,
    warm: bool = True,
    compiled: bool = True,
) -> dict[str, Any]:
    """Run one scenario; returns the summary (also written to ``out_dir/summary.json``).

    ``compiled`` runs the steps between frames in one compiled kernel
    (:mod:`safety_sim.compiled_loop`) when the configuration has a compiled form (the summary's
    ``loop`` says which loop ran, and why not compiled); the run is the same either way.

    ``warm`` first loads the compiled kernels outside the timed loop (:func:`warm_up`); the
    summary's ``warm_up_s`` says how long that took (it is part of ``wall_time_s``, not of
    ``loop_wall_time_s``, from which the real-time factor is computed).

    ``threaded_sensing`` captures sensor frames on a second thread while the loop goes on
    (:mod:`safety_sim.pipeline`; the run is identical either way), when there are two cores.
    Off by default: under the GIL it gains nothing here (see the module's docstring).

    Ctrl-C ends the run early with ``"interrupted": true``; an exception is recorded as
    ``"error"`` and re-raised after the summary and the observers have been finalised.
    """
    observers = observers or []
    wall0 = time.perf_counter()
    warm_up_s = warm_up(scenario, compiled) if warm else 0.0
    loop = loop or ClosedLoop(scenario)
    sim, model, ix = loop.sim, loop.scene.model, loop.scene.index
    data = sim.data
    dt = loop.dt_s
    n_steps = int(round(scenario.duration_s / dt))
    t_acq = scenario.controller.t_acq_s
    log = StepLog(n_steps, derive=lambda cols: derive_columns(cols, loop.limits, dt, t_acq))
    events: list[Event] = []
    info = RunInfo(
        scenario=scenario,
        model=model,
        scene_index=ix,
        workspace=loop.workspace,
        camera=getattr(loop.source, "camera_spec", None),
    )
    for ob in observers:
        ob.on_start(info)

    def emit(event: Event) -> None:
        events.append(event)
        for ob in observers:
            ob.on_event(event)

    sim.reset(loop.q0_rad, loop.human_poses(0.0))
    learn = getattr(loop.source, "learn_background", None)
    if learn is not None and scenario.sensing.classifier == "realistic":
        learn(data, loop.rng)
    bar = Progress(scenario.duration_s, enabled=progress)
    period_steps = max(1, int(round(1.0 / (scenario.sensing.rate_hz * dt))))
    min_sep = np.inf
    flushed = 0
    was_stale = True  # the bring-up before the first frame is not a stale-sensor event
    entered = touched = False
    interrupted = False
    error: str | None = None
    ee_speed = 0.0
    clock = time.perf_counter
    prof = dict.fromkeys(PROFILE_SECTIONS, 0.0)
    # Ctrl-C sets a flag the loop reads once per step, so an interrupt never lands inside an
    # observer (a recorder half-way through sending a batch would lose it).
    stop_requested: list[bool] = []
    previous_handler = None
    if threading.current_thread() is threading.main_thread():
        previous_handler = signal.signal(signal.SIGINT, lambda *_: stop_requested.append(True))
    capture = make_capture(
        loop.source, loop.rng, model, t_acq, dt, threaded=threaded_sensing and _cores() > 1
    )
    threaded = isinstance(capture, ThreadedCapture)
    human_truth = HumanGroundTruth(model, ix.human_geoms, loop.workspace, dt)
    timeline = HumanTimeline(loop.humans, dt)
    why_python = "not asked for" if not compiled else compiled_form(loop, threaded)
    engine = None
    if why_python is None:
        engine = CompiledSteps(
            loop, timeline, human_truth, n_steps, n_steps // period_steps + 2,
            CONTACT_NEAR_M, EXACT_DISTANCE_EVERY,
        )  # fmt: skip
    push = loop.monitor.push if engine is None else engine.push

    def deliver(got: Captured) -> float:
        """Hand a capture to the monitor and the observers; returns the observers' time [s]."""
        if threaded:  # in line, the capture's time is the loop's "sensing" already
            prof["sensing_worker"] += got.cost_s
        if not got.reading.dropped:
            push(got.reading)
        c = clock()
        for ob in observers:
            ob.on_frame(got.record)
        return clock() - c

    def capture_at(i: int) -> float:
        """The frame step's capture (after its physics and ground truth); returns the
        observers' time [s]."""
        c_rec = 0.0
        got = capture.collect(i, final=True)  # the previous frame, if still in flight
        if got is not None:
            c_rec += deliver(got)
        capture.submit(i, i * dt, data)
        got = capture.collect(i)
        if got is not None:
            c_rec += deliver(got)
        return c_rec

    def emit_compiled(rows: np.ndarray) -> None:
        for step, code, a, b in rows.tolist():
            t_ev = int(step) * dt
            if code in (EV_STALE, EV_RECOVERED):
                kind = "stale_sensor" if code == EV_STALE else "sensor_recovered"
                emit(Event(t_ev, kind, f"frame age {a:.3f} s"))
            elif code == EV_FALLBACK:
                status = f"boxqp rank {int(a)}, {int(b)} restarts"
                emit(Event(t_ev, "qp_fallback", f"solver status {status}"))
            else:
                kind = "workspace_entry" if code == EV_ENTRY else "contact"
                emit(Event(t_ev, kind, f"max |qd| {a:.4f} rad/s"))

    wall_loop0 = time.perf_counter()
    try:
        i, start_b = 0, False
        while engine is not None and i < n_steps:
            if stop_requested:
                raise KeyboardInterrupt
            if not start_b and i % period_steps == 0:
                i1 = i  # only the frame step's physics and ground truth, then its capture
            else:
                i1 = min((i // period_steps + 1) * period_steps, n_steps)
            end_a = i1 < n_steps
            c0 = clock()
            n_rows = engine.run(i, i1, start_b, end_a)
            c1 = clock()
            prof["compiled_steps"] += c1 - c0
            if n_rows:
                log.extend(engine.columns(), n_rows)
            emit_compiled(engine.events)
            c2 = clock()
            c_rec = capture_at(i1) if end_a else 0.0
            c3 = clock()
            prof["sensing"] += c3 - c2 - c_rec
            while log.n - flushed >= OBSERVER_BATCH:  # the Python loop's batches of 100 steps
                view = log.view(flushed, flushed + OBSERVER_BATCH)
                for ob in observers:
                    ob.on_steps(view)
                flushed += OBSERVER_BATCH
            c4 = clock()
            prof["logging"] += c2 - c1
            prof["recording"] += c_rec + (c4 - c3)
            bar.update(log.n * dt)
            i, start_b = i1, end_a
        for i in range(0 if engine is None else n_steps, n_steps):
            if stop_requested:
                raise KeyboardInterrupt
            t = i * dt
            c0 = clock()
            poses = timeline.block(i)
            if poses is not None:
                sim.set_human_block(timeline.names, poses)
            c1 = clock()
            sim.begin_step()
            c2 = clock()
            d_fp, h_speed = human_truth.step(data)
            d3 = loop.contact.capped_distance(data, CONTACT_NEAR_M)
            if i % EXACT_DISTANCE_EVERY == 0 and d3 >= CONTACT_NEAR_M:
                # min(true distance, min_sep so far): only pairs that could lower the minimum
                d_far = loop.contact.distance(data, min(min_sep, 10.0))
                min_sep = min(min_sep, d_far)
                loop.contact.note_lower_bound(d_far, CONTACT_NEAR_M)
            if d3 < CONTACT_NEAR_M:
                min_sep = min(min_sep, d3)
            in_contact = d3 <= 0.0
            c3 = clock()
            c_rec = 0.0
            if i % period_steps == 0:
                got = capture.collect(i, final=True)  # the previous frame, if still in flight
                if got is not None:
                    c_rec += deliver(got)
                capture.submit(i, t, data)
            got = capture.collect(i)
            if got is not None:
                c_rec += deliver(got)
            c4 = clock()
            prof["sensing"] += c4 - c3 - c_rec
            safety = loop.monitor.state(t)
            if safety.stale != was_stale:
                if safety.stale or any(e.kind == "stale_sensor" for e in events):
                    kind = "stale_sensor" if safety.stale else "sensor_recovered"
                    emit(Event(t, kind, f"frame age {safety.frame_age_s:.3f} s"))
                was_stale = safety.stale
            q, qd = sim.robot.q_rad, sim.robot.qd_rad_s  # new arrays (fancy-indexed)
            if safety.reading is None:
                # Sensor bring-up, in every mode: the cell holds until a first frame is usable.
                bound = np.zeros(loop.limits.n)
            else:
                bound = loop.policy.velocity_bound(PolicyInput(safety, qd, ee_speed))
            c5 = clock()
            out = loop.controller.update(data, q, qd, bound, dt, hold=safety.reading is None)
            c6 = clock()
            ee_speed = out.ee_speed_m_s
            limited_before = sim.robot.rate_limited_commands
            sim.robot.apply(out.qd_cmd_rad_s)
            if out.fallback:
                emit(Event(t, "qp_fallback", f"solver status {out.solver_status}"))
            if d_fp <= 0.0 and not entered:
                entered = True
                emit(Event(t, "workspace_entry", f"max |qd| {np.max(np.abs(qd)):.4f} rad/s"))
            if in_contact and not touched:
                touched = True
                emit(Event(t, "contact", f"max |qd| {np.max(np.abs(qd)):.4f} rad/s"))
            log.append(
                {
                    "t_s": t,
                    "q_rad": q,
                    "qd_meas_rad_s": qd,
                    "qd_cmd_rad_s": out.qd_cmd_rad_s,
                    "qd_lower_rad_s": out.lower_rad_s,
                    "qd_upper_rad_s": out.upper_rad_s,
                    "qd_bound_rad_s": bound,
                    "d_sensed_m": safety.distance_m,
                    "d_footprint_m": d_fp,
                    "d_robot_human_m": d3,
                    "t_col_s": safety.t_col_s,
                    "t_stop_available_s": safety.t_stop_available_s,
                    "frame_age_s": safety.frame_age_s,  # inf before the first usable frame
                    "v_des_norm_m_s": out.v_des_norm_m_s,
                    "tracking_error_m": out.tracking_error_m,
                    "ee_pos_m": out.ee_pos_m,
                    "ee_des_m": out.ee_des_m,
                    "human_speed_m_s": h_speed,
                    "alpha": out.alpha,
                    "update_us": out.update_s * 1e6,
                    "fallback": float(out.fallback),
                    "rate_limited": float(sim.robot.rate_limited_commands > limited_before),
                    "contact": float(in_contact),
                }
            )
            c7 = clock()
            sim.end_step()
            c8 = clock()
            if log.n - flushed >= OBSERVER_BATCH:
                view = log.view(flushed, log.n)
                c9 = clock()
                prof["logging"] += c9 - c8
                for ob in observers:
                    ob.on_steps(view)
                c_rec += clock() - c9
                flushed = log.n
            bar.update(t + dt)
            prof["human"] += c1 - c0
            prof["physics"] += (c2 - c1) + (c8 - c7)
            prof["ground_truth"] += c3 - c2
            prof["recording"] += c_rec
            prof["safety_policy"] += c5 - c4
            prof["controller"] += c6 - c5
            prof["robot_interface_and_logging"] += c7 - c6
    except KeyboardInterrupt:
        interrupted = True
        emit(Event(log.n * dt, "interrupted", "SIGINT"))
    except Exception as err:  # recorded, then re-raised
        error = f"{type(err).__name__}: {err}"
        emit(Event(log.n * dt, "error", error))
    finally:
        if previous_handler is not None:
            signal.signal(signal.SIGINT, previous_handler)
        if engine is not None:
            engine.sync()
            min_sep = engine.min_sep_m
            # the kernel's own section timers; what remains is its calls' overhead
            for k, name in enumerate(TIMER_SECTIONS):
                prof[name] += float(engine.timers_us[k]) * 1e-6
                prof["compiled_steps"] -= float(engine.timers_us[k]) * 1e-6
        if error is None and not interrupted:
            last = capture.collect(n_steps, final=True)  # delivered in line as well
            if last is not None:
                deliver(last)
        capture.close()
        close = getattr(loop.source, "close", None)
        if close is not None:
            close()
        if log.n > flushed:
            for ob in observers:
                ob.on_steps(log.view(flushed, log.n))
        bar.update(log.n * dt, final=True)
        wall_loop = time.perf_counter() - wall_loop0
        # the monitor's exact minimum over every step, the last <20 unsampled ones included
        min_sep = min(min_sep, loop.contact.min_distance_m)
        summary = summarise(loop, log, events, wall_loop, time.perf_counter() - wall0, min_sep)
        summary["profile_s"] = {k: round(v, 4) for k, v in prof.items()}
        summary["warm_up_s"] = warm_up_s
        summary["loop"] = "compiled" if engine is not None else f"python ({why_python})"
        summary["interrupted"] = interrupted
        if error:
            summary["error"] = error
        summary = round_floats(summary)
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        for ob in observers:
            ob.on_finish(summary)
    if error:
        raise RuntimeError(error)
    return summary


def summarise(
    loop: ClosedLoop,
    log: StepLog,
    events: list[Event],
    wall_loop_s: float,
    wall_s: float,
    min_sep_m: float,
) -> dict[str, Any]:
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
    summary["min_separation_m"] = float(min_sep_m) if np.isfinite(min_sep_m) else None
    summary.update(task_metrics(cols))
    summary["path_progress_m"] = loop.reference.path_progress_m
    summary["path_progress"] = loop.reference.path_progress_m
    summary["rate_limited_commands"] = loop.sim.robot.rate_limited_commands
    summary["torque_saturated_steps"] = loop.sim.robot.torque_saturated_count
    # fast controller: mju_boxQP answers that needed restarts to reach the optimum
    summary["qp_restarts"] = getattr(loop.controller, "restarts", 0)
    summary["frames_used"] = loop.monitor.frames_used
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
    summary["expectations"] = [
        {"key": r.key, "expected": r.expected, "actual": r.actual, "passed": r.passed}
        for r in results
    ]
    summary["expectations_passed"] = all(r.passed for r in results)
    return summary
