import json

import pytest

from safety_sim.cli import main
from safety_sim.compare import format_table, mode_row, parse_modes
from safety_sim.parallel import TaskFailure
from safety_sim.sweep import conditional


def test_compare_two_modes_writes_png_and_table(tmp_path, capsys):
    out = tmp_path / "cmp"
    args = ["compare", "walk_into_robot", "--modes", "braking_qp,none", "--duration", "1"]
    assert main([*args, "--jobs", "2", "--out", str(out)]) == 0
    png = (out / "compare.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("mode") and "task time [s/m]" in lines[0]
    assert [line.split()[0] for line in lines[1:3]] == ["braking_qp", "none"]
    report = json.loads((out / "compare.json").read_text())
    assert [m["mode"] for m in report["modes"]] == ["braking_qp", "none"]
    for m in report["modes"]:
        summary = json.loads((out / m["mode"] / "summary.json").read_text())
        assert summary["controller_mode"] == m["mode"]
        assert m["task_time_s_per_m"] == pytest.approx(
            summary["sim_time_s"] / summary["path_progress_m"]
        )


def test_mode_rows_define_task_time_and_blank_events_that_did_not_happen():
    summary = {
        "sim_time_s": 4.0,
        "path_progress_m": 2.0,
        "tracking_error_rms_m": 0.001,
        "min_separation_m": 0.4,
        "workspace_entry": False,
        "robot_max_joint_speed_at_workspace_entry_rad_s": 0.0,
        "contact": True,
        "robot_max_joint_speed_at_contact_rad_s": 0.0,
        "stopped_before_workspace_entry": True,
        "contact_while_moving": False,
    }
    f = mode_row("braking_qp", summary)
    assert f["mode"] == "braking_qp" and f["task_time_s_per_m"] == 2.0 and not f["unsafe"]
    assert conditional(f, "robot_max_joint_speed_at_workspace_entry_rad_s") is None
    assert conditional(f, "robot_max_joint_speed_at_contact_rad_s") == 0.0
    still = mode_row("none", {**summary, "path_progress_m": 0.0})
    assert still["task_time_s_per_m"] is None
    crashed = mode_row("zones", TaskFailure("RuntimeError: boom"))
    assert crashed["error"] == "RuntimeError: boom" and crashed["unsafe"] is None
    table = format_table([f, still, crashed])
    assert "n/a" in table.splitlines()[1] and table.splitlines()[1].endswith("yes")
    assert "CRASH: RuntimeError: boom" in table


@pytest.mark.parametrize("text", ["fast", "braking_qp,,fast", "none,none", ","])
def test_bad_modes_exit_2_with_one_line(text, capsys):
    assert main(["compare", "walk_into_robot", "--modes", text]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--modes" in err[0]


def test_parse_modes_keeps_order():
    assert parse_modes("zones, braking_qp") == ("zones", "braking_qp")
