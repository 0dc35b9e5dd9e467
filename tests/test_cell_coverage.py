"""Cells: a script that walks through a wall is a one-line error; ``coverage`` draws the empty
cell and gives a verdict that follows from its two distances; ``run`` prints that line first."""

import json
import re
import tomllib

import pytest

from safety_sim.cli import main
from safety_sim.errors import ScenarioError
from safety_sim.scenario import SCENARIO_DIR, parse_scenario

LINE = re.compile(
    r"coverage (\S+): (full speed|slowed|stopped) \(nearest possibly occupied space "
    r"([\d.]+) m from the workspace circle; full speed needs ([\d.]+) m\)"
)


def _with_wall(x_m: float) -> dict:
    table = tomllib.loads((SCENARIO_DIR / "approach_front.toml").read_text())
    table.pop("cell", None)
    table["walls"] = [{"from_m": [x_m, -3.0], "to_m": [x_m, 3.0]}]
    return table


def test_a_walk_through_a_wall_is_a_one_line_error():
    with pytest.raises(ScenarioError) as err:
        parse_scenario(_with_wall(1.8))  # approach_front walks in along +x from 3 m
    msg = str(err.value)
    assert msg.startswith("human") and "wall" in msg and "\n" not in msg
    parse_scenario(_with_wall(-4.0))  # the twin: a wall off the path is accepted


@pytest.mark.parametrize("cell", ["cell_camera_scanners", "paper_fig5_approach"])
def test_coverage_draws_the_cell_and_its_verdict_follows_the_distances(cell, tmp_path, capsys):
    png = tmp_path / "cov.png"
    assert main(["coverage", cell, "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    m = LINE.search(capsys.readouterr().out)
    assert m and m.group(1) == cell
    verdict, d0, d_full = m.group(2), float(m.group(3)), float(m.group(4))
    assert (verdict == "full speed") == (d0 >= d_full)


def test_run_prints_the_coverage_line_first(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "cell_scanners", "--duration", "0.05", "--no-record", "--quiet"]
    assert main([*args, "--out", str(out)]) in (0, 1)  # 1: 0.05 s misses the progress expectation
    first = capsys.readouterr().out.splitlines()[0]
    assert LINE.fullmatch(first), first


def test_preview_draws_the_paths_and_warns_of_a_walk_through_unseen_space(tmp_path, capsys):
    """Issue 12 point 3: an approach from -y in a bare camera cell passes where the camera does
    not look, near the workspace: one warning line; the paper's fenced Fig. 5 gives none."""
    text = (SCENARIO_DIR / "paper_fig5_approach.toml").read_text().replace('cell = "paper"\n', "")
    text = text.replace("[controller]\n", '[sensing]\nsource = "camera"\n\n[controller]\n', 1)
    text = text.replace("start_xy_m = [3.2, 0.0]\nheading_deg = 180.0",
                        "start_xy_m = [0.3, -3.0]\nheading_deg = 90.0")  # fmt: skip
    text = text.replace("to_m = [0.75, 0.0]", "to_m = [0.3, -0.95]")
    text = text.replace("to_m = [3.2, 0.0]", "to_m = [0.3, -3.0]")
    path = tmp_path / "from_minus_y.toml"
    path.write_text(text)
    assert main(["preview", str(path), "--out", str(tmp_path / "a.png")]) == 0
    warnings = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and "human walks where no sensor sees" in warnings[0]
    assert (tmp_path / "a.png").stat().st_size > 20_000
    assert main(["preview", "paper_fig5_approach", "--out", str(tmp_path / "b.png")]) == 0
    assert "warning:" not in capsys.readouterr().out
    # the run says the same first, and its table counts the frames in which nobody was seen
    args = ["run", str(path), "--duration", "4", "--no-record", "--quiet"]
    main([*args, "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out.splitlines()
    assert out[1].startswith("warning: human walks where no sensor sees")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["frames_nobody_seen"] > 10
    assert any(line.split()[:2] == ["frames_nobody_seen", str(summary["frames_nobody_seen"])]
               for line in out)  # fmt: skip


def test_preview_of_a_scenario_without_sensors_draws_the_paths(tmp_path, capsys):
    """Ground-truth sensing has no coverage to show: the preview still draws the cell, the
    paths and the task, with no coverage line and no warnings; coverage itself refuses."""
    out = tmp_path / "gt.png"
    assert main(["preview", "torque_extended_dynamic_3kg", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "coverage" not in printed and "warning" not in printed
    assert out.stat().st_size > 20_000
    assert main(["coverage", "torque_extended_dynamic_3kg"]) == 2
