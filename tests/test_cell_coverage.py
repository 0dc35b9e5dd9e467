"""Cells: a script that walks through a wall is a one-line error; ``coverage`` draws the empty
cell and gives a verdict that follows from its two distances; ``run`` prints that line first."""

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
