"""The paper's timing rule (Eq. 4 with t_acq only) versus the conservative rule (frame age).

With frames at 30 Hz, a reading is used until the next one arrives, up to t_acq + 33 ms after
capture; the paper's rule subtracts only t_acq, so a human approaching at exactly v_h is up to
1.6 m/s x 33 ms = 5.3 cm nearer than the bound assumes. With no workspace margin and no lag
compensation that is enough for the robot to be still moving at workspace entry; the
conservative rule, which subtracts the frame's age, stops it in time.
"""

import dataclasses as dc

import pytest

from safety_sim.metrics import STOPPED_RAD_S
from safety_sim.runner import run_scenario
from safety_sim.scenario import load_scenario


def _run(rule: str) -> dict:
    base = load_scenario("approach_front")
    s = dc.replace(
        base,
        duration_s=4.0,
        sensing=dc.replace(base.sensing, source="ground_truth", rate_hz=30.0),
        controller=dc.replace(
            base.controller, timing_rule=rule, workspace_margin_m=0.0, lag_compensation=False
        ),
    )
    return run_scenario(s)


@pytest.fixture(scope="module")
def by_rule():
    return {rule: _run(rule) for rule in ("paper", "conservative", "held")}


def test_paper_rule_can_leave_the_robot_moving_at_entry(by_rule):
    paper = by_rule["paper"]
    assert paper["workspace_entry"]
    assert paper["robot_max_joint_speed_at_workspace_entry_rad_s"] > 5 * STOPPED_RAD_S


@pytest.mark.parametrize("rule", ["conservative", "held"])
def test_conservative_rules_stop_in_time(by_rule, rule):
    cons = by_rule[rule]
    assert cons["workspace_entry"]
    assert cons["robot_max_joint_speed_at_workspace_entry_rad_s"] <= STOPPED_RAD_S
