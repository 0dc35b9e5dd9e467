"""The camera in the loop: faults, outages, occlusion and the realistic classifier, judged from
ground truth."""

import dataclasses as dc

import numpy as np
import pytest

from safety_sim.metrics import STOPPED_RAD_S
from safety_sim.scenario import load_scenario
from tests.helpers import run_with_columns


@pytest.fixture(scope="module")
def dropout():
    return run_with_columns("sensor_dropout")


def test_dead_sensor_brings_the_robot_to_a_stop_then_it_resumes(dropout):
    summary, cols, _ = dropout
    assert summary["stale_events"] >= 1
    assert summary["sensing"]["frames_in_outage"] > 0
    t = cols["t_s"]
    speed = np.max(np.abs(cols["qd_meas_rad_s"]), axis=1)
    # The last frame (t = 2.0 s) saw the human about 1.7 m away: aged at v_h, the bound reaches 0
    # about 1.06 s later, so the robot is still by 3.2 s, before the outage ends at 3.5 s.
    late_outage = (t > 3.2) & (t < 3.5)
    assert np.max(speed[late_outage]) <= STOPPED_RAD_S
    assert np.all(cols["qd_bound_rad_s"][late_outage] == 0.0)
    assert np.max(speed[(t > 3.6) & (t < 4.6)]) > 0.1  # frames again: back to work
    assert summary["stopped_before_workspace_entry"]


def test_occluded_human_is_handled_safely():
    summary, cols, _ = run_with_columns("occluded_approach")
    assert summary["sensing"]["frames_nobody_seen"] > 0
    assert summary["stopped_before_workspace_entry"]
    unseen = np.isclose(cols["d_sensed_m"], 0.9)
    assert unseen.any()


def test_all_faults_at_once_stay_safe_and_are_counted():
    base = load_scenario("approach_front")
    s = dc.replace(
        base,
        duration_s=4.5,
        sensing=dc.replace(
            base.sensing,
            noise_std_at_1m_m=0.004,
            pixel_dropout_prob=0.05,
            frame_drop_prob=0.2,
            latency_jitter_s=0.02,
        ),
    )
    summary, _, _ = run_with_columns(s)
    sens = summary["sensing"]
    assert sens["frames_dropped"] > 0
    assert sens["sensed_error_max_m"] > 0
    assert summary["stopped_before_workspace_entry"]
    assert 0.0 <= sens["sensed_over_true_fraction"] <= 1.0


def test_realistic_classifier_close_to_idealised():
    base = load_scenario("paper_fig5_approach")
    out = {}
    for classifier in ("ideal", "realistic"):
        s = dc.replace(
            base, duration_s=3.0, sensing=dc.replace(base.sensing, classifier=classifier)
        )
        out[classifier] = run_with_columns(s)[0]["sensing"]
    assert out["realistic"]["frames_nobody_seen"] == 0
    assert out["realistic"]["sensed_error_max_m"] < 0.05
    assert out["ideal"]["sensed_error_max_m"] < 0.05
