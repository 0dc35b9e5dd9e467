import json
import math
import os
import subprocess
import sys

import pytest

from safety_sim.check import CheckOutcome, format_table, outcome, select_scenarios
from safety_sim.cli import main
from safety_sim.parallel import TaskFailure, run_local

# A human who stays 3 m away: every expectation holds after a second.
QUICK = """
name = "quick_far_human"
description = "test: the human stands far away"
seed = 1
duration_s = 1.0
tags = ["test"]
[human]
start_xy_m = [3.0, 0.0]
[[human.phases]]
kind = "pause"
duration_s = 5.0
[expect]
stopped_before_workspace_entry = true
contact = false
human_respects_v_h = true
"""
IMPOSSIBLE = QUICK.replace("quick_far_human", "impossible").replace(
    "[expect]", "[expect]\nmin_path_progress_m = 1000"
)


def _main(*args):
    """main() with argparse's SystemExit turned into its code."""
    try:
        return main(list(args))
    except SystemExit as err:
        return err.code


def test_check_two_scenarios_pass_and_print_a_table(tmp_path):
    quick = tmp_path / "quick.toml"
    quick.write_text(QUICK)
    out = tmp_path / "check"
    r = subprocess.run(
        [sys.executable, "-m", "safety_sim", "check", "reach_into_path", str(quick)]
        + ["--duration", "1", "--jobs", "2", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split()[:3] == ["scenario", "result", "expect"]
    assert any(line.split()[:3] == ["reach_into_path", "PASS", "3/3"] for line in lines)
    assert any(line.split()[:3] == ["quick_far_human", "PASS", "3/3"] for line in lines)
    assert "2/2 scenarios pass" in r.stdout
    progress = [line for line in r.stderr.splitlines() if line.startswith("[")]
    assert len(progress) == 2 and progress[-1].startswith("[2/2]")
    for name in ("reach_into_path", "quick_far_human"):
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["sim_time_s"] == pytest.approx(1.0) and summary["expectations_passed"]
    report = json.loads((out / "check.json").read_text())
    assert [o["status"] for o in report["outcomes"]] == ["PASS", "PASS"]


def test_impossible_expectation_exits_1_and_names_the_figure(tmp_path, capsys):
    bad = tmp_path / "impossible.toml"
    bad.write_text(IMPOSSIBLE)
    code = _main("check", str(bad), "--duration", "0.5", "--jobs", "1", "--out", str(tmp_path))
    assert code == 1
    row = next(line for line in capsys.readouterr().out.splitlines() if "impossible" in line)
    assert row.split()[:3] == ["impossible", "FAIL", "3/4"]
    assert "min_path_progress_m: path_progress_m = " in row and "expected >= 1000" in row


@pytest.mark.parametrize(
    "args, needle",
    [
        (["check", "no_such_scenario"], "no_such_scenario"),
        (["check", "--tag", "no_such_tag"], "--tag"),
        (["check", "--jobs", "0"], "--jobs"),
        (["check", "--duration", "-1"], "--duration"),
        (["check", "--sensing", "lidar"], "--sensing"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, needle, capsys):
    assert _main(*args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith("safety_sim: error:")


def test_a_crash_is_a_failure_in_the_table():
    crash = outcome("broken", TaskFailure("RuntimeError: solver exploded"))
    ok = CheckOutcome("fine", "PASS", 2, (), 1.0, 2.0)
    table = format_table([ok, crash])
    assert not crash.passed
    row = next(line for line in table.splitlines() if line.startswith("broken"))
    assert "CRASH" in row and "RuntimeError: solver exploded" in row
    assert table.splitlines()[-1] == "1/2 scenarios pass"


def test_summary_with_an_error_is_a_crash():
    summary = {"expectations": [], "sim_time_s": 0.2, "wall_time_s": 1.0, "error": "X: y"}
    assert outcome("s", summary).status == "CRASH"


def test_pool_reports_a_raising_task_and_a_dead_worker_without_losing_the_others():
    done = []
    results = run_local(math.sqrt, [4.0, -1.0, 9.0], jobs=2, on_done=lambda i, r: done.append(i))
    assert results[0] == 2.0 and results[2] == 3.0
    assert isinstance(results[1], TaskFailure) and "ValueError" in results[1].message
    assert sorted(done) == [0, 1, 2]
    (dead,) = run_local(os._exit, [3], jobs=1)
    assert isinstance(dead, TaskFailure) and "BrokenProcessPool" in dead.message


def test_tag_selects_a_subset_of_the_library(tmp_path):
    paper = select_scenarios([], "paper")
    assert paper and all("paper" in s.tags for s in paper)
    assert len(select_scenarios([], None)) > len(paper)
    quick = tmp_path / "quick.toml"
    quick.write_text(QUICK)
    named = select_scenarios([str(quick), "walk_into_robot", str(quick)], None)
    assert [s.name for s in named] == ["quick_far_human", "walk_into_robot"]
