"""The paper's timing rule (Eq. 4 with t_acq only) versus the age-aware rules (frame age).

With frames at 30 Hz, a reading is used until the next one arrives, up to t_acq + 33 ms after
capture; the paper's rule subtracts only t_acq, so a human approaching at exactly v_h is up to
1.6 m/s x 33 ms = 5.3 cm nearer than the bound assumes. On the Fig. 5 approach with ground-truth
sensing at 30 Hz and the default settings (the 0.1 m workspace margin, lag compensation on) that
is enough for the robot to be still moving when the human's true footprint enters the workspace
(0.20 rad/s); the conservative and held rules, which subtract the frame's age, stop it in time.
"""

import dataclasses as dc

import numpy as np
import pytest

from safety_sim.metrics import STOPPED_RAD_S
from safety_sim.policies import BrakingQpParams
from safety_sim.scenario import load_scenario
from tests.helpers import run_with_columns


def _run(rule: str) -> tuple[dict, dict]:
    base = load_scenario("paper_fig5_approach")
    assert base.controller.workspace_margin_m == 0.1 and BrakingQpParams().lag_compensation
    assert "lag_compensation" not in base.controller.params  # the default: on
    s = dc.replace(
        base,
        duration_s=4.0,  # the approach and the first second at the workspace edge
        sensing=dc.replace(base.sensing, source="ground_truth", rate_hz=30.0),
        controller=dc.replace(base.controller, timing_rule=rule),
    )
    summary, cols, _ = run_with_columns(s)
    return summary, cols


@pytest.fixture(scope="module")
def by_rule():
    return {rule: _run(rule) for rule in ("paper", "conservative", "held")}


def _speed_while_inside(cols: dict) -> float:
    """The largest measured |q̇_i| [rad/s] over the steps at which the human's true footprint is
    inside the workspace circle, straight from the logged ground truth."""
    inside = cols["d_footprint_m"] <= 0.0
    assert inside.any()
    return float(np.abs(cols["qd_meas_rad_s"][inside]).max())


def test_paper_rule_leaves_the_robot_moving_at_entry(by_rule):
    summary, cols = by_rule["paper"]
    assert summary["workspace_entry"] and summary["human_respects_v_h"]
    speed = _speed_while_inside(cols)
    assert summary["robot_max_joint_speed_at_workspace_entry_rad_s"] == pytest.approx(
        speed, abs=1e-6
    )
    assert speed > 10 * STOPPED_RAD_S


@pytest.mark.parametrize("rule", ["conservative", "held"])
def test_age_aware_rules_stop_in_time(by_rule, rule):
    summary, cols = by_rule[rule]
    assert summary["workspace_entry"] and summary["human_respects_v_h"]
    speed = _speed_while_inside(cols)
    assert summary["robot_max_joint_speed_at_workspace_entry_rad_s"] == pytest.approx(
        speed, abs=1e-6
    )
    assert speed <= STOPPED_RAD_S
