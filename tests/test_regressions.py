"""The approaches that were unsafe before unseen space counted as occupied, kept as regressions.

Before (commit 3eeacaa, the paper's Kinect alone on an open floor), `acceptance` found the robot
still moving at workspace entry for: radial approaches from 90°, 100° and 250° (a person seen
only in part), a re-entry from 90°, and a second person from behind while the first stood
visible (up to 1.21 rad/s). Each is run here, from the simulator's ground truth:

- on the cell that has the sensors to see them (`cell_camera_scanners`): stopped in time;
- on the old setting with the occupancy rule off (the negative twin): still unsafe.
"""

from __future__ import annotations

import dataclasses
import tomllib

import pytest

from safety_sim.approaches import ApproachSettings, generate_approaches
from safety_sim.runner import run_scenario
from safety_sim.scenario import load_scenario, parse_scenario

# The setting of the failures: the paper's Kinect alone, no walls, only its human points.
OLD = (
    'name = "old_open_kinect"\ndescription = "before the rule"\nseed = 5\nduration_s = 1.0\n'
    '[sensing]\nsource = "camera"\noccupancy = false\n'
)
CASES = [("radial", 90.0), ("radial", 100.0), ("radial", 250.0), ("reenter", 90.0),
         ("second", 180.0)]  # fmt: skip


def _cases(cell):
    settings = ApproachSettings(kinds=("radial", "reenter", "second"), every_deg=10.0)
    gen = generate_approaches(cell, settings)
    picked = {}
    for a in gen.approaches:
        key = (a.kind, round(a.bearing_deg % 360.0, 3))
        if key in {(k, b) for k, b in CASES} and key not in picked:
            picked[key] = a.scenario
    return picked


def _unsafe(summary) -> bool:
    moving = summary["workspace_entry"] and not summary["stopped_before_workspace_entry"]
    return bool(moving or summary["contact_while_moving"])


@pytest.mark.parametrize("kind,bearing", CASES)
def test_the_old_failures_stop_in_a_cell_that_sees_them(kind, bearing):
    cases = _cases(load_scenario("cell_camera_scanners"))
    s = run_scenario(cases[(kind, bearing)], warm=False)
    assert s["human_respects_v_h"] and s["workspace_entry"]
    assert s["stopped_before_workspace_entry"], s["robot_max_joint_speed_at_workspace_entry_rad_s"]
    assert not s["contact_while_moving"]


def test_the_negative_twin_without_the_rule_is_unsafe_again():
    old = parse_scenario(tomllib.loads(OLD))
    cases = _cases(old)
    assert len(cases) == len(CASES)
    unsafe = {key: _unsafe(run_scenario(sc, warm=False)) for key, sc in cases.items()}
    assert unsafe[("second", 180.0)]  # the unseen second person: full speed
    assert sum(unsafe.values()) >= 3, unsafe
    # ... and the same old setting with the rule on is safe (the robot holds: it cannot see)
    on = dataclasses.replace(old, sensing=dataclasses.replace(old.sensing, occupancy=True))
    for sc in _cases(on).values():
        assert not _unsafe(run_scenario(sc, warm=False))
