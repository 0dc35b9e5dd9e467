"""The ``dynamic`` braking model (safety_sim.braking_dynamic) and the torque-limited plant it
bounds: Eq. 13's polytope against brute-force sampling, the bound against simulated stops (never
optimistic), and the twins that show the stop check can fail."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.optimize import linprog

from safety_sim.brake_test import _plant, measure_stop, run_state, summarise, task_direction
from safety_sim.braking import PANDA_LIMITS, PANDA_TAU_MAX_NM, PANDA_TAU_RATE_MAX_NM_S
from safety_sim.braking_dynamic import eq13_vertices
from safety_sim.plugins import call_step_function

Q_TASK = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.78)


def _in_hull(vertices: np.ndarray, x: np.ndarray) -> bool:
    """x in conv(vertices): a feasible λ ≥ 0, Σλ = 1, Vᵀλ = x."""
    k = len(vertices)
    a_eq = np.vstack([vertices.T, np.ones(k)])
    res = linprog(np.zeros(k), A_eq=a_eq, b_eq=np.r_[x, 1.0], bounds=(0, None), method="highs")
    return bool(res.status == 0)


@pytest.mark.parametrize("q", [Q_TASK, (0.3, 0.6, 0.0, -1.2, 0.0, 1.8, 0.78)])
def test_eq13_polytope_holds_every_sampled_torque_and_its_vertices_are_extreme(q):
    sim, _ = _plant(3.0)
    d = sim.data
    sim.reset(np.asarray(q), {})
    d.qvel[:7] = 0.5
    mujoco.mj_forward(sim.model, d)
    mass = np.zeros((sim.model.nv, sim.model.nv))
    mujoco.mj_fullM(sim.model, d, mass)
    bias, tau = d.qfrc_bias[:7].copy(), d.qfrc_bias[:7] + 3.0
    dt = 0.004
    verts = eq13_vertices(mass, bias, tau, PANDA_TAU_MAX_NM, PANDA_TAU_RATE_MAX_NM_S, dt)
    rng = np.random.default_rng(0)
    lo = np.maximum(-PANDA_TAU_MAX_NM, tau - PANDA_TAU_RATE_MAX_NM_S * dt)
    hi = np.minimum(PANDA_TAU_MAX_NM, tau + PANDA_TAU_RATE_MAX_NM_S * dt)
    for t in rng.uniform(lo, hi, (40, 7)):
        assert _in_hull(verts, np.linalg.solve(mass, t - bias))
    outside = np.linalg.solve(mass, hi + 0.05 * (hi - lo) - bias)  # beyond a corner
    assert not _in_hull(verts, outside)
    for i in rng.choice(len(verts), 6, replace=False):  # each vertex is no mix of the others
        assert not _in_hull(np.delete(verts, i, axis=0), verts[i])


@pytest.fixture(scope="module")
def rows():
    out = []
    for payload in (0.0, 3.0):
        for k in range(3):
            out += run_state(_task(payload, k))
    return out


def _task(payload, k):
    from safety_sim.brake_test import BrakeTask

    return BrakeTask(payload, Q_TASK, k, seed=1)


def test_dynamic_is_never_optimistic_on_sampled_stops(rows):
    summary = summarise(rows)
    for payload in ("0", "3"):
        assert summary[payload]["dynamic"]["optimistic_fraction"] == 0.0, summary[payload]
    assert any(np.isfinite(r["dynamic_s"][0]) for r in rows)  # it did predict some stops


def test_the_check_catches_a_bound_10_percent_beyond_what_the_plant_does(rows):
    """The check's power: a model promising stops 10 % shorter than the plant's measured ones
    (a bound 10 % above the plant's capability) is flagged on every stop that lasts over 10 ms."""
    inflated = [dict(r, dynamic_s=[0.9 * max(r["measured_s"])] * 7) for r in rows]
    summary = summarise(inflated)
    for payload in ("0", "3"):
        assert summary[payload]["dynamic"]["optimistic_fraction"] > 0.5, summary[payload]
        assert summary[payload]["dynamic"]["worst_excess_s"] > 0.005


def test_the_stop_check_fails_for_table_i_and_for_an_inflated_dynamic_bound():
    """The twins: from the box's edge (|q̇| at the bound for t'_stop), the plant stops within
    t'_stop; at 1.1x Table I's bound for a heavy payload it does not. The dynamic bound's slack
    is larger than 10 % (the brake-test's median slack), so 1.1x of it still stops in time: the
    check is shown to fail once the inflation uses up the slack."""
    sim, model = _plant(3.0)
    q = np.asarray(Q_TASK)
    direction = task_direction(sim, q, 1.0)
    unit = direction / np.max(np.abs(direction))

    def stop_time(qd):
        return float(np.max(measure_stop(sim, q, qd)[0]))

    def box(t_s):
        sim.reset(q, {})
        mujoco.mj_forward(sim.model, sim.data)
        return call_step_function(model, np.r_[np.full(7, t_s), q, np.zeros(7)], 7)

    t_stop = 0.25
    edge = np.min(box(t_stop)) * unit
    assert stop_time(edge) <= t_stop  # the real check
    # Table I's Eq. 5 box, 10 % above, at a short t'_stop: the plant needs longer
    t_short = 0.08
    qd_table = 1.1 * np.min(PANDA_LIMITS.qdd_max_rad_s2 * (t_short - 2.5 * PANDA_LIMITS.t_slope_s))
    assert stop_time(qd_table * unit) > t_short
    # the dynamic box inflated: some factor makes it optimistic (the check is not blind)
    factors = [f for f in (1.1, 2.0, 4.0, 8.0, 12.0) if stop_time(f * edge) > t_stop]
    assert factors, "no inflation of the dynamic bound was caught"


def test_dynamic_bound_grows_with_the_available_time():
    sim, model = _plant(0.0)
    q = np.asarray(Q_TASK)
    sim.reset(q, {})
    mujoco.mj_forward(sim.model, sim.data)
    boxes = [call_step_function(model, np.r_[np.full(7, t), q, np.zeros(7)], 7)
             for t in (0.0, 0.1, 0.2, 0.4, 0.8, 2.0)]  # fmt: skip
    assert np.all(boxes[0] == 0.0)
    assert all(np.all(b1 >= b0) for b0, b1 in zip(boxes, boxes[1:], strict=False))
    assert np.all(boxes[-1] <= PANDA_LIMITS.qd_max_rad_s)


def test_table_i_leaves_the_loaded_extended_arm_moving_where_dynamic_stops_it():
    """Point 4's twin, judged on the simulator (the measured joint speeds when the human's
    footprint first meets the workspace): with 3 kg on an extended arm, the torque-limited plant
    cannot brake as Table I promises; the dynamic model stops it; the franka plant (Table I
    true by construction) stops under Table I too."""
    import dataclasses

    from safety_sim.metrics import STOPPED_RAD_S
    from safety_sim.runner import run_scenario
    from safety_sim.scenario import load_scenario

    def entry_speed(scenario):
        s = run_scenario(scenario)
        assert s["workspace_entry"] and not s.get("error")
        return s["robot_max_joint_speed_at_workspace_entry_rad_s"]

    table1 = load_scenario("torque_extended_tableI_3kg")
    assert entry_speed(table1) > 10 * STOPPED_RAD_S
    assert entry_speed(load_scenario("torque_extended_dynamic_3kg")) <= STOPPED_RAD_S
    franka = dataclasses.replace(table1, robot=dataclasses.replace(table1.robot, plant="franka"))
    assert entry_speed(franka) <= STOPPED_RAD_S


def test_dynamic_on_the_franka_plant_is_a_one_line_error(tmp_path):
    from safety_sim.cli import main

    text = (Path(__file__).parents[1] / "scenarios" / "torque_fig5_dynamic_0kg.toml").read_text()
    path = tmp_path / "franka_dynamic.toml"
    path.write_text(text.replace('plant = "torque_limited"', 'plant = "franka"'))
    assert main(["run", str(path), "--no-record", "--out", str(tmp_path / "o")]) == 2
