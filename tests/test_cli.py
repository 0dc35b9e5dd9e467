import json
import subprocess
import sys
from pathlib import Path

import pytest

from safety_sim.cli import main
from safety_sim.scenario import SCENARIO_DIR


def _cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "safety_sim", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_list_prints_one_line_per_scenario(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert any(line.startswith("paper_fig5_approach") for line in out)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["run", "no_such_scenario"], "no_such_scenario"),
        (["run", "paper_fig5_approach", "--duration", "-3"], "--duration"),
        (["run", "paper_fig5_approach", "--duration", "inf"], "--duration"),
        (["run", "/nowhere/paper_fig5_approach.toml"], "no such file"),
        (["run", "paper_fig5_approach", "--mode", "fast"], "--mode"),
        (["frobnicate"], "invalid choice"),
        (["acceptance"], "acceptance: name a SCENARIO (a cell) or give --tag"),
        (["acceptance", "paper_fig5_approach", "--kinds", "radial,spiral"], "--kinds"),
        (["acceptance", "paper_fig5_approach", "--every-deg", "0"], "--every-deg"),
        (["acceptance", "paper_fig5_approach", "--every-deg", "400"], "--every-deg"),
        (["acceptance", "paper_fig5_approach", "--delays", "0"], "--delays"),
        (["acceptance", "paper_fig5_approach", "--mode", "fast"], "--mode"),
        (["acceptance", "--tag", "no_such_tag"], "--tag 'no_such_tag'"),
        (["acceptance", "paper_fig5_approach", "--occupancy", "maybe"], "--occupancy"),
        (["compare", "walk_into_robot", "--jobs", "0"], "--jobs"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, needle):
    r = _cli(*args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr


def test_bad_scenario_file_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name="x"\ndescription="d"\nseed=1\nduration_s=1\n[controller]\nmode="magic"\n')
    r = _cli("run", str(bad))
    assert r.returncode == 2
    assert r.stderr.strip() == (
        "safety_sim: error: controller.mode = 'magic': allowed braking_qp, iso_ssm, none, zones"
    )


def test_run_writes_summary(tmp_path):
    """0.3 s cannot make fig. 5's path progress: the summary is written, and run exits 1 for
    the failed expectation, as check does."""
    out = tmp_path / "run"
    args = ["run", "paper_fig5_approach", "--duration", "0.3", "--out", str(out), "--quiet"]
    assert main(args) == 1
    s = json.loads((out / "summary.json").read_text())
    assert not s["expectations_passed"]
    required = [
        "scenario",
        "sim_time_s",
        "wall_time_s",
        "real_time_factor",
        "workspace_entry",
        "robot_max_joint_speed_at_workspace_entry_rad_s",
        "stopped_before_workspace_entry",
        "contact",
        "robot_max_joint_speed_at_contact_rad_s",
        "min_separation_m",
        "min_sensed_separation_m",
        "human_max_speed_m_s",
        "tracking_error_rms_m",
        "tracking_error_max_m",
        "path_progress",
        "controller_update_us",
        "qp_fallbacks",
        "rate_limited_commands",
        "events",
    ]
    assert not [k for k in required if k not in s]
    assert s["sim_time_s"] == pytest.approx(0.3)
    assert set(s["controller_update_us"]) == {"median", "p99"}
    assert Path(out / "summary.json").stat().st_size > 100


@pytest.mark.parametrize("flag", ["--out", "--rrd"])
def test_an_unwritable_output_is_one_line_before_any_run(tmp_path, capsys, flag):
    blocker = tmp_path / "file"
    blocker.write_text("")
    target = blocker / ("x.rrd" if flag == "--rrd" else "run")  # below a file: cannot exist
    out = [] if flag == "--out" else ["--out", str(tmp_path / "run")]
    assert main(["run", "paper_fig5_approach", flag, str(target), *out, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"safety_sim: error: {flag} ")


@pytest.mark.parametrize(
    "old, new, needle",
    [
        ("start_xy_m = [3.2, 0.0]", "start_xy_m = [0.1, 0.0]", "human.start_xy_m: a human starts"),
        ("length_m = 0.7", "length_m = -0.7", "task.length_m = -0.7: must be > 0"),
        ("start_m = [0.45, -0.35, 0.40]", "start_m = [1.6, 0, 0.4]", "out of the robot's reach"),
        ("start_xy_m = [3.2, 0.0]", "start_xy_m = [-0.85, 0.0]", "start_xy_m = (-0.85, 0.0)"),
    ],
)
def test_bad_human_or_task_placement_is_one_line(tmp_path, capsys, old, new, needle):
    """A human inside the robot or a wall, a negative shuttle length, a task out of reach: exit
    2, one line, no run
    (the paper cell has a wall behind the robot, at x = -0.85 m)."""
    text = (SCENARIO_DIR / "paper_fig5_approach.toml").read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new))
    assert main(["run", str(path), "--no-record", "--quiet", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "o" / "summary.json").exists()


def test_spawn_without_a_display_says_so_in_one_line_and_records(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "run"
    args = ["run", "walk_into_robot", "--duration", "0.05", "--spawn", "--quiet"]
    assert main([*args, "--out", str(out)]) in (0, 1)
    err = [line for line in capsys.readouterr().err.splitlines() if "--spawn" in line]
    assert len(err) == 1 and "no display" in err[0]
    assert (out / "recording.rrd").stat().st_size > 0


@pytest.mark.parametrize("command", [["check", "--tag", "no_such_tag"], ["sweep", "nope"]])
def test_every_simulating_command_says_first_that_it_compiles(
    tmp_path, capsys, monkeypatch, command
):
    """With an empty kernel cache the first line explains the wait, before anything else."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    main(command + (["--n", "1", "--seed", "0"] if command[0] == "sweep" else []))
    assert capsys.readouterr().err.splitlines()[0].startswith("safety_sim: compiling the numba")
