"""The compiled loop runs the Python loop's steps: every logged column, event and summary figure
is the same, bit for bit (the update time aside: it is a measurement)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest

from safety_sim import compiled_loop as cl
from safety_sim import runner
from safety_sim.braking import PANDA_LIMITS
from safety_sim.control import kernels as kn
from safety_sim.control.controller import fallback_command
from safety_sim.control.fast import solve_eq10
from safety_sim.ground_truth import CLOSING_M_PER_CALL, ContactMonitor
from safety_sim.scenario import load_scenario
from tests.helpers import ColumnGrabber

pytestmark = pytest.mark.skipif(not cl.mjc.AVAILABLE, reason="libmujoco not found")

TIMING = {
    "wall_time_s",
    "loop_wall_time_s",
    "real_time_factor",
    "profile_s",
    "warm_up_s",
    "controller_update_us",
    "loop",
}


def _run(scenario, compiled: bool):
    grab = ColumnGrabber()
    summary = runner.run_scenario(scenario, observers=[grab], compiled=compiled)
    events = [(e.t_s, e.kind, e.detail) for e in grab.events]
    batches = [len(c["t_s"]) for c in grab.chunks]  # what observers were handed, step-wise
    frames = [f.t_s for f in grab.frames]
    return summary, grab.columns, (events, batches, frames)


def _untimed(summary: dict) -> dict:
    out = {k: v for k, v in summary.items() if k not in TIMING}
    if "sensing" in out:
        out["sensing"] = {k: v for k, v in out["sensing"].items() if k != "sensing_cost_ms"}
    return out


def _differing(a: dict, b: dict) -> list[str]:
    return [k for k in a if k != "update_us" and not np.array_equal(a[k], b[k], equal_nan=True)]


def _variant(name: str, duration_s: float, **controller) -> object:
    s = load_scenario(name)
    s = dataclasses.replace(s, duration_s=min(s.duration_s, duration_s))
    if controller:
        s = dataclasses.replace(s, controller=dataclasses.replace(s.controller, **controller))
    return s


CASES = [
    ("paper_fig6_work_nearby", 3.0, {}),  # the camera, the held rule
    ("walk_into_robot", 6.0, {}),  # workspace entry and contact events
    ("sensor_dropout", 5.0, {}),  # stale-sensor and recovery events
    ("two_humans", 3.0, {}),  # two timelines, one ellipse each
    ("pick_place_cycle", 3.0, {}),  # the waypoint reference
    ("paper_fig5_approach", 4.0, {"timing_rule": "paper"}),
    ("approach_front", 4.0, {"timing_rule": "conservative", "modulate_trajectory": False}),
]


@pytest.mark.parametrize(("name", "duration_s", "controller"), CASES, ids=[c[0] for c in CASES])
def test_compiled_loop_is_the_python_loop(name, duration_s, controller):
    s = _variant(name, duration_s, **controller)
    py, py_cols, py_events = _run(s, compiled=False)
    co, co_cols, co_events = _run(s, compiled=True)
    assert co["loop"] == "compiled" and py["loop"].startswith("python")
    assert _differing(py_cols, co_cols) == []
    assert co_events == py_events
    assert _untimed(co) == _untimed(py)
    assert np.all(co_cols["update_us"] > 0.0)
    prof = co["profile_s"]  # the kernel's own section timers reach the profile
    assert min(prof["physics"], prof["controller"], prof["ground_truth"]) > 0.0
    assert prof["compiled_steps"] >= 0.0


def test_the_comparison_sees_a_tiny_change():
    """Negative twin: the same comparison on runs whose assumed human speed differs by 1e-9."""
    s = _variant("paper_fig6_work_nearby", 2.0)
    other = dataclasses.replace(s, controller=dataclasses.replace(s.controller, v_h_m_s=1.6 + 1e-9))
    _, a, _ = _run(s, compiled=False)
    _, b, _ = _run(other, compiled=True)
    assert "t_col_s" in _differing(a, b)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"task": "teleop"}, "reference without a compiled form"),
        ({"mode": "none"}, "policy"),
        ({"robot": "ideal"}, "robot mode ideal"),
        ({"implementation": "reference"}, "controller without a compiled form"),
    ],
)
def test_configurations_without_a_compiled_form_run_in_python(change, reason):
    s = _variant("paper_fig5_approach", 0.2)
    if "task" in change:
        s = _variant("teleop_nearby", 0.2)
    elif "robot" in change:
        s = dataclasses.replace(s, robot=dataclasses.replace(s.robot, mode=change["robot"]))
    else:
        s = dataclasses.replace(s, controller=dataclasses.replace(s.controller, **change))
    summary = runner.run_scenario(s)
    assert summary["loop"].startswith("python (") and reason in summary["loop"]


def test_threaded_capture_runs_in_python():
    s = _variant("paper_fig6_work_nearby", 0.2)
    loop = runner.ClosedLoop(s)
    assert cl.compiled_form(loop, threaded=True) == "threaded capture"
    assert cl.compiled_form(loop, threaded=False) is None


def test_fallback_command_kernel_equals_numpy():
    rng = np.random.default_rng(11)
    out = np.empty(7)
    for _ in range(500):
        last = rng.normal(size=7) * rng.choice([0.0, 1e-4, 1.0], size=7)
        lower, upper = -rng.uniform(-0.2, 1.0, 7), rng.uniform(-0.2, 1.0, 7)
        lower[rng.random(7) < 0.1] = np.nan
        upper[rng.random(7) < 0.1] = np.nan
        cl._fallback_command(last, lower, upper, PANDA_LIMITS.qdd_max_rad_s2, 1e-3, out)
        ref = fallback_command(last, lower, upper, PANDA_LIMITS, 1e-3)
        assert np.array_equal(out, ref, equal_nan=True)


def test_solve_eq10_kernel_equals_the_python_one_on_the_stalls():
    """The problems where mju_boxQP stops short (tests/data/boxqp_stalls.npz): the same
    restarts and the same answer, called from the kernel as from Python."""
    data = np.load(Path(__file__).parent / "data" / "boxqp_stalls.npz")
    restarted = 0
    for i in range(len(data["P"])):
        answers = []
        for compiled in (False, True):
            W = np.zeros((kn.N_ROWS, 7))
            W[kn.C], W[kn.LO], W[kn.HI_QP] = data["c"][i], data["lower"][i], data["upper"][i]
            W[kn.X] = data["x0"][i]
            P, R = data["P"][i].copy(), np.zeros((7, 14))
            if compiled:
                rank, restarts = cl._solve_eq10(W, P, R, 7)
            else:
                rank, restarts = solve_eq10(W, P, R, W[kn.X], W[kn.C], W[kn.LO], W[kn.HI_QP])
            answers.append((rank, restarts, W.copy()))
        (r1, n1, w1), (r2, n2, w2) = answers
        assert (r1, n1) == (r2, n2) and np.array_equal(w1, w2)
        restarted += n1 > 0
    assert restarted > 0


def test_a_chunk_that_does_not_exist_is_refused():
    s = _variant("paper_fig6_work_nearby", 0.1)
    loop = runner.ClosedLoop(s)
    loop.sim.reset(loop.q0_rad, loop.human_poses(0.0))
    from safety_sim.ground_truth import HumanGroundTruth
    from safety_sim.human import HumanTimeline

    ix = loop.scene.index
    truth = HumanGroundTruth(loop.scene.model, ix.human_geoms, loop.workspace, loop.dt_s)
    engine = cl.CompiledSteps(loop, HumanTimeline(loop.humans, loop.dt_s), truth, 100, 10, 0.05, 20)
    for args in ((0, 0, True, True), (5, 3, False, False)):
        with pytest.raises(ValueError, match="no such chunk"):
            engine.run(*args)


def test_capped_distance_kernel_is_the_monitor(scene):
    """The kernel's capped distance, skip counters and running minimum equal ContactMonitor's
    at every step of a walk that dips between samples, leaves, comes back into contact and
    leaves again, with the runner's sampled distance every 20 steps in both."""
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    arrays = cl.contact_arrays(ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms))
    S = np.zeros(cl.N_STATE)
    S[cl.S_MIN_D], S[cl.S_MIN_SEP] = mon.min_distance_m, np.inf
    dip = 0.9 - 0.007 * np.r_[np.arange(11), np.arange(9, -1, -1)]
    xs = np.r_[dip, np.linspace(0.9, 2.5, 250), np.linspace(2.5, 0.0, 350), np.linspace(0, 2, 300)]
    assert np.abs(np.diff(xs)).max() <= CLOSING_M_PER_CALL
    min_sep, kinds = np.inf, set()
    for i, x in enumerate(xs):
        d.mocap_pos[:, 0] = x
        mujoco.mj_kinematics(m, d)
        kinds.add((mon._skip > 0, mon._skip_min > 0))
        a = mon.capped_distance(d, 0.05)
        b = cl._capped_distance(m._address, d._address, d.geom_xpos, d.geom_xmat, arrays, S, 0.05)
        if i % 20 == 0 and a >= 0.05:  # the runner's sample, and the kernel's
            d_far = mon.distance(d, min(min_sep, 10.0))
            min_sep = min(min_sep, d_far)
            mon.note_lower_bound(d_far, 0.05)
            cap = min(min(S[cl.S_MIN_SEP], 10.0), S[cl.S_MIN_D])
            lb = mon.lower_bounds(d)
            e_far = cl._exact(m._address, d._address, d.geom_xpos, d.geom_xmat, arrays, lb, cap)
            S[cl.S_MIN_SEP] = min(S[cl.S_MIN_SEP], e_far)
            S[cl.S_SKIP] = max(S[cl.S_SKIP], float(int((e_far - 0.05) / CLOSING_M_PER_CALL)))
            far = float(int((e_far - S[cl.S_MIN_D]) / CLOSING_M_PER_CALL))
            S[cl.S_SKIP_MIN] = max(S[cl.S_SKIP_MIN], far)
            assert d_far == e_far
        state = (S[cl.S_SKIP], S[cl.S_SKIP_MIN], S[cl.S_MIN_D])
        assert (a, mon._skip, mon._skip_min, mon.min_distance_m) == (b, *state)
    assert mon.min_distance_m < 0.0 and min_sep == mon.min_distance_m
    assert kinds == {(False, False), (True, False), (False, True), (True, True)}
