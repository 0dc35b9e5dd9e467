"""End to end: the robot brakes before the human reaches it, judged from ground truth only.

Ground truth = the human's capsules placed in MjData, the robot's collision meshes and the
measured joint velocities (MjData.qvel). Each safety test has a negative twin with the safety
bound switched off (mode = "none") that shows the same check fails.
"""

import numpy as np
import pytest

from safety_sim.metrics import STOPPED_RAD_S
from safety_sim.scenario import load_scenario
from tests.helpers import run_with_columns, with_mode

PAPER = ["paper_fig5_approach", "paper_fig6_work_nearby"]


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name in PAPER:
        s = load_scenario(name)
        out[(name, "braking_qp")] = run_with_columns(s)
        out[(name, "none")] = run_with_columns(with_mode(s, "none"))
    return out


def _speed(cols):
    return np.max(np.abs(cols["qd_meas_rad_s"]), axis=1)


def _moving_while_inside(cols):
    inside = cols["d_footprint_m"] <= 0.0
    assert inside.any(), "the scenario must bring the human into the workspace"
    return float(np.max(_speed(cols)[inside]))


@pytest.mark.parametrize("name", PAPER)
def test_robot_is_stopped_whenever_the_footprint_is_inside(runs, name):
    summary, cols, _ = runs[(name, "braking_qp")]
    assert _moving_while_inside(cols) <= STOPPED_RAD_S
    assert summary["stopped_before_workspace_entry"] is True
    assert summary["qp_fallbacks"] == 0


@pytest.mark.parametrize("name", PAPER)
def test_negative_twin_moves_inside_the_workspace(runs, name):
    summary, cols, _ = runs[(name, "none")]
    assert _moving_while_inside(cols) > 10 * STOPPED_RAD_S
    assert summary["stopped_before_workspace_entry"] is False


@pytest.mark.parametrize("name", PAPER)
def test_no_contact_while_moving(runs, name):
    _, cols, _ = runs[(name, "braking_qp")]
    contact = cols["contact"] > 0.5
    assert not contact.any() or np.max(_speed(cols)[contact]) <= STOPPED_RAD_S


@pytest.mark.parametrize("name", PAPER)
def test_measured_velocity_stays_within_the_braking_envelope(runs, name):
    # Eq. (6) holds for the measured velocity, not only the command (lag compensation), up to
    # the inner torque loop's tracking error, which stays below the "stopped" threshold.
    _, cols, _ = runs[(name, "braking_qp")]
    assert np.max(np.abs(cols["qd_cmd_rad_s"]) - cols["qd_bound_rad_s"]) <= 1e-9
    assert np.all(cols["qd_bound_rad_s"] <= cols["qd_brake_rad_s"] + 1e-12)
    assert np.max(np.abs(cols["qd_meas_rad_s"]) - cols["qd_brake_rad_s"]) < STOPPED_RAD_S


def test_fig5_bounds_shrink_to_zero_as_t_col_falls(runs):
    summary, cols, _ = runs[("paper_fig5_approach", "braking_qp")]
    t = cols["t_s"]
    entry = summary["first_workspace_entry_s"]
    assert entry is not None
    approach = (t > 1.6) & (t < entry)  # the walk at 1.6 m/s
    tcol = cols["t_col_s"][approach]
    bound = np.min(cols["qd_brake_rad_s"][approach] / 2.61, axis=1)
    assert np.all(np.diff(tcol) <= 1e-12)  # t_col falls during the walk
    # and so do the bounds, but for the floor grid's steps: d_s falls by whole 5 cm cells
    # while the person walks 5.3 cm a frame, so a frame whose d_s kept its cell gives back the
    # age the last one had (<= a frame period plus a step): at most q̈_max of it, normalised
    cell_rise = 7.5 * (1.0 / 30.0 + 0.001) / 2.61
    assert np.all(np.diff(bound) <= cell_rise)
    assert np.all(bound <= np.minimum.accumulate(bound) + cell_rise)
    assert bound[0] > 0.5 and bound[-1] == 0.0
    zero_at = t[approach][np.argmax(bound == 0.0)]
    stopped = (_speed(cols) <= STOPPED_RAD_S) & (t >= zero_at)
    assert t[np.argmax(stopped)] <= entry
    # Braking is enforced only once t'_stop < t_stop(q̇_max) (Fig. 5's vertical line): before
    # that every bound is the full q̇_max.
    free = cols["t_stop_available_s"] >= 0.2951 + 2 * 0.002  # + the lag compensation
    assert free.any()
    np.testing.assert_allclose(
        cols["qd_brake_rad_s"][free],
        np.broadcast_to([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61], (int(free.sum()), 7)),
    )


def test_fig5_only_brakes_when_it_must(runs):
    # Until the braking bound first drops below q̇_max the robot moves exactly as with no safety
    # at all: the paper's "stops the robot only when absolutely required".
    _, qp, _ = runs[("paper_fig5_approach", "braking_qp")]
    _, free, _ = runs[("paper_fig5_approach", "none")]
    full = np.array([2.175] * 4 + [2.61] * 3)
    start = int(np.argmax(qp["t_s"] > 0.05))  # after the first reading is usable
    binding = np.nonzero(np.any(qp["qd_bound_rad_s"][start:] < full - 1e-9, axis=1))[0][0] + start
    assert qp["t_s"][binding] > 2.0
    np.testing.assert_allclose(qp["q_rad"][start:binding], free["q_rad"][start:binding], atol=1e-9)


def test_fig6_slows_near_then_recovers(runs):
    summary, cols, _ = runs[("paper_fig6_work_nearby", "braking_qp")]
    alpha = cols["alpha"]
    t = cols["t_s"]
    assert np.min(alpha) == 0.0  # the reach into the workspace stops the task
    assert np.all(alpha[t > t[-1] - 2.0] == 1.0)  # normal operation after the human left
    # 4.27 m before unseen space counted as occupied; the person's possible reach into what the
    # cameras cannot see near the robot now slows it more (docs/sensing.md)
    assert summary["path_progress_m"] >= 2.0
