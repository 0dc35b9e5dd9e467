"""``safety_sim brake-test``: the command's outputs, and the scoring on rows with known answers."""

from __future__ import annotations

import json

import numpy as np

from safety_sim.brake_test import summarise
from safety_sim.cli import main


def _row(payload, measured, constant, dynamic):
    return {
        "payload_kg": payload, "qd_rad_s": [1.0] * 7, "measured_s": measured,
        "measured_rad": [0.05] * 7, "constant_s": [constant] * 7, "dynamic_s": [dynamic] * 7,
    }  # fmt: skip


def test_summary_counts_optimistic_joint_stops_and_their_worst_excess():
    rows = [_row(0.0, [0.10] * 6 + [0.30], 0.2, np.inf), _row(0.0, [0.10] * 7, 0.05, 0.4)]
    s = summarise(rows)["0"]
    assert s["pairs"] == 14
    # Table I: row 1 joint 7 (0.30 > 0.2) and all of row 2 (0.10 > 0.05)
    assert s["constant"]["optimistic_fraction"] == 8 / 14
    assert np.isclose(s["constant"]["worst_excess_s"], 0.10)
    assert s["dynamic"]["optimistic_fraction"] == 0.0
    assert s["dynamic"]["refused_fraction"] == 0.5
    assert np.isclose(s["dynamic"]["median_slack_s"], 0.3)
    assert np.isclose(s["constant"]["worst_excess_rad"], 0.0)  # 0.05 rad < 1 rad/s x 0.05 s


def test_command_writes_the_table_json_and_png(tmp_path, capsys):
    args = ["brake-test", "--n", "1", "--jobs", "1", "--seed", "3", "--out", str(tmp_path)]
    assert main(args) == 0
    out = capsys.readouterr()
    assert "payload" in out.out and "[3/3]" in out.err  # the table and the progress lines
    doc = json.loads((tmp_path / "brake_test.json").read_text())
    assert set(doc["summary"]) == {"0", "1.5", "3"}
    assert len(doc["rows"]) == 3 * 3  # payloads x speeds
    assert all(0.0 < max(r["measured_s"]) < 2.0 for r in doc["rows"])  # every stop ended
    assert (tmp_path / "brake_test.png").stat().st_size > 10_000
