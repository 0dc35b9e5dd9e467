import dataclasses
import json
import math
import tomllib

import numpy as np
import pytest

from safety_sim import approaches
from safety_sim.approaches import (
    ApproachSettings,
    bearings,
    front_reach_m,
    generate_approaches,
    parse_kinds,
    top_speed_times,
)
from safety_sim.cli import main
from safety_sim.errors import ScenarioError
from safety_sim.human import HumanMotion
from safety_sim.scenario import list_scenarios, parse_scenario
from safety_sim.variants import (
    first_entry_s,
    footprint_distance_m,
    peak_speed_m_s,
    phase_peak_speeds,
)

CELL = "paper_fig5_approach"
R = 0.7565  # the default shuttle's workspace circle [m] (the runner computes it at run time)
# An open cell (no walls or obstacles, the default shuttle and camera pose): the generator's
# unit tests do not depend on how the library's cells are fenced.
OPEN = 'name = "open_cell"\ndescription = "no walls"\nseed = 1\nduration_s = 1.0\n'


@pytest.fixture(scope="module")
def cell():
    return parse_scenario(tomllib.loads(OPEN))


@pytest.fixture(scope="module")
def generated(cell):
    return generate_approaches(cell, workspace_radius_m=R)


def _of(gen, kind):
    return [a for a in gen.approaches if a.kind == kind]


def _bearing(xy):
    b = math.degrees(math.atan2(xy[1], xy[0])) % 360.0
    return 0.0 if b > 359.99 else b


def _times(spec):
    return np.arange(0.0, HumanMotion(spec.script()).duration_s + 1e-3, 1e-3)


@pytest.mark.parametrize("step", [10.0, 45.0, 7.5])
def test_radial_approaches_cover_360_deg_at_the_step_asked(cell, step):
    st = ApproachSettings(kinds=("radial",), every_deg=step)
    radial = generate_approaches(cell, st, workspace_radius_m=R).approaches
    assert len(radial) == round(360 / step)
    starts = [_bearing(a.scenario.human.start_xy_m) for a in radial]
    assert starts == pytest.approx(list(bearings(step)), abs=0.01)
    assert [a.bearing_deg for a in radial] == [i * step for i in range(len(radial))]
    for a in radial:
        h = a.scenario.human
        assert math.hypot(*h.start_xy_m) == pytest.approx(st.start_radius_m, abs=1e-3)
        walk_in = h.phases[1]  # after the opening pause: straight at the base, facing it
        assert walk_in.kind == "walk" and math.hypot(*walk_in.to_m) == pytest.approx(0.45, 1e-3)
        assert _bearing(walk_in.to_m) == pytest.approx(a.bearing_deg, abs=0.01)
        assert h.heading_deg == pytest.approx((a.bearing_deg + 180.0) % 360.0)


def test_the_other_kinds_take_every_30_deg(generated):
    assert [(a.bearing_deg, a.offset_deg) for a in _of(generated, "diagonal")] == [
        (b, o) for b in bearings(30.0) for o in (45.0, -45.0)
    ]
    assert [a.bearing_deg for a in _of(generated, "reenter")] == list(bearings(30.0))
    # the standing person is at 0° (toward the camera's target): 25° apart at least
    assert [a.bearing_deg for a in _of(generated, "second")] == list(bearings(30.0))[1:]
    assert not generated.skipped


def test_every_script_respects_v_h(cell, generated):
    v_h = cell.controller.v_h_m_s
    for a in generated.approaches:
        for h in (a.scenario.human, *a.scenario.other_humans):
            assert all(p.speed_m_s <= v_h for p in h.phases if p.kind == "walk")
            assert peak_speed_m_s(h) <= v_h * (1 + 1e-6)
    for kind in approaches.KINDS:  # the sweep's own (slower) predictor agrees, one of each
        h = _of(generated, kind)[1].scenario.other_humans or (
            _of(generated, kind)[1].scenario.human,
        )
        assert max(phase_peak_speeds(h[-1])) <= v_h * (1 + 1e-6)


def test_generation_is_deterministic(cell, generated):
    again = generate_approaches(cell, workspace_radius_m=R)
    assert again == generated
    assert len({a.name for a in generated.approaches}) == len(generated.approaches)


def _timed_human(a):
    sc = a.scenario
    return sc.other_humans[0] if a.kind == "second" else sc.human


def test_entries_are_timed_for_the_robot_at_top_speed(cell, generated):
    windows = top_speed_times(cell)
    assert windows[:3] == pytest.approx([0.958, 2.875, 4.792], abs=0.003)  # mid-cruise
    for a in generated.approaches:
        h = _timed_human(a)
        assert h.phases[0].kind == "pause" and h.phases[0].duration_s >= 1.0
        assert first_entry_s(h, R) == pytest.approx(a.target_entry_s, abs=1.5e-3)
        assert min(abs(w - a.target_entry_s) for w in windows) < 1e-6
        fp = footprint_distance_m(h, R, _times(h))
        assert fp[-1] > 0.5  # out of the circle again when the script ends
        assert a.scenario.duration_s == pytest.approx(_times(h)[-1] + 0.5, abs=2e-3)


def test_delays_take_successive_top_speed_windows(cell):
    st = ApproachSettings(kinds=("radial",), every_deg=90.0, delays=3)
    radial = generate_approaches(cell, st, workspace_radius_m=R).approaches
    assert len(radial) == 12
    entries = [a.target_entry_s for a in radial if a.bearing_deg == 0.0]
    assert entries == pytest.approx(top_speed_times(cell)[1:4], abs=1e-3)
    names = ["open_cell-radial-000", "open_cell-radial-000-d1", "open_cell-radial-000-d2"]
    assert [a.name for a in radial[:3]] == names


def _cross(u, v):
    return float(u[0] * v[1] - u[1] * v[0])


def test_diagonals_cross_the_circle_45_deg_off_the_radial_line_and_come_back(generated):
    for a in _of(generated, "diagonal"):
        h = a.scenario.human
        start, near = np.array(h.start_xy_m), np.array(h.phases[1].to_m)
        d = (near - start) / np.linalg.norm(near - start)
        b = math.radians(a.bearing_deg)
        radial = np.array([math.cos(b), math.sin(b)])
        assert _cross(radial * R - start, d) == pytest.approx(0, abs=1e-3)  # through the circle
        angle = math.degrees(math.atan2(_cross(-radial, d), float(-radial @ d)))
        assert angle == pytest.approx(a.offset_deg, abs=0.01)
        assert np.linalg.norm(start) == pytest.approx(3.5, abs=1e-3)
        # in to the line's point nearest the base, out again along the same line
        assert np.linalg.norm(near) == pytest.approx(R * math.sin(math.radians(45)), abs=1e-3)
        assert [p.kind for p in h.phases] == ["pause", "walk", "pause", "turn", "walk"]
        out = np.array(h.phases[4].to_m)
        assert _cross(out - start, d) == pytest.approx(0, abs=1e-3)
        assert np.linalg.norm(out) == pytest.approx(R + 0.15 + 1.0, abs=1e-3)


def test_the_second_person_stands_visible_near_the_circle(cell, generated):
    second = _of(generated, "second")
    assert second
    for a in second:
        sc = a.scenario
        standing, walking = sc.human, sc.other_humans
        assert len(walking) == 1 and walking[0].phases and not standing.phases
        assert standing.start_xy_m == second[0].scenario.human.start_xy_m
        gap = footprint_distance_m(standing, R, np.zeros(1))[0]
        assert gap == pytest.approx(0.6, abs=1e-3)
        assert _bearing(standing.start_xy_m) == 0.0  # toward the camera's target
        assert cell.sensing.camera_target_m[1] == 0.0
        assert _bearing(walking[0].start_xy_m) == pytest.approx(a.bearing_deg, abs=0.01)


def test_the_reversal_approaches_twice_and_enters_on_the_second(generated):
    for a in _of(generated, "reenter"):
        h = a.scenario.human
        kinds = [p.kind for p in h.phases[:4]]
        assert kinds == ["pause", "walk", "walk", "walk"]
        assert all(p.speed_m_s == 1.6 for p in h.phases[1:4])
        t = _times(h)
        fp = footprint_distance_m(h, R, t)
        ends = [HumanMotion(dataclasses.replace(h, phases=h.phases[: k + 1]).script()).duration_s
                for k in range(4)]  # fmt: skip
        first, second = fp[t <= ends[1]], fp[(t > ends[2]) & (t <= ends[3])]
        assert first.min() == pytest.approx(0.1, abs=2e-3)  # just outside: no entry
        assert second.min() < -0.3  # the second approach enters
        # two approaches up to the pause inside: a turning point outside, then the entry
        d = fp[t <= ends[3]]
        minima = np.flatnonzero((d[1:-1] < d[:-2]) & (d[1:-1] <= d[2:]))
        assert len(minima) == 1 and d[minima[0] + 1] > 0 and d[-1] == d.min() < 0
        assert first_entry_s(h, R) > ends[2]


def test_rejected_candidates_are_skipped_and_counted(cell, monkeypatch):
    def reject(s):
        if "radial-090" in s.name:
            raise ScenarioError("human: walk 1 passes through walls[0]")

    monkeypatch.setattr(approaches, "validate", reject)
    st = ApproachSettings(kinds=("radial",), every_deg=90.0)
    gen = generate_approaches(cell, st, workspace_radius_m=R)
    assert [a.bearing_deg for a in gen.approaches] == [0.0, 180.0, 270.0]
    assert gen.skipped == (
        ("radial", "open_cell-radial-090", "human: walk 1 passes through walls[0]"),
    )


def test_bad_settings_raise_one_line():
    with pytest.raises(ScenarioError, match="--kinds 'radial,spiral'"):
        parse_kinds("radial,spiral")
    with pytest.raises(ScenarioError, match="every_deg"):
        ApproachSettings(every_deg=0.0)
    with pytest.raises(ScenarioError, match="--kinds"):
        ApproachSettings(kinds=())
    assert parse_kinds(" second,radial,second ") == ("second", "radial")
    assert front_reach_m() == pytest.approx(0.15)  # the torso's radius


def _acceptance(tmp_path, cell, *args):
    out = tmp_path / "acc"
    code = main(["acceptance", cell, "--jobs", "2", "--out", str(out), *args])
    return code, json.loads((out / "acceptance.json").read_text())


def test_braking_stops_for_approaches_from_four_sides_with_exact_sensing(tmp_path, capsys):
    path = tmp_path / "open_cell.toml"
    path.write_text(OPEN + '[sensing]\nsource = "ground_truth"\n')
    code, doc = _acceptance(tmp_path, str(path), "--kinds", "radial", "--every-deg", "90")
    rep = doc["cells"]["open_cell"]
    assert code == 0 and not doc["failed"]
    assert (rep["all"]["runs"], rep["all"]["entries"], rep["all"]["unsafe"]) == (4, 4, 0)
    for r in doc["runs"]:
        assert r["workspace_radius_m"] == pytest.approx(rep["workspace_radius_m"])
        assert r["first_workspace_entry_s"] == pytest.approx(r["target_entry_s"], abs=2e-3)
        assert r["human_respects_v_h"] and r["humans"][0]["phases"]
    assert rep["workspace_radius_m"] == pytest.approx(R, abs=1e-3)
    out = capsys.readouterr().out
    assert "cell open_cell: workspace circle r = 0.756 m" in out and "verdict: PASS" in out


def test_negative_twin_without_a_safety_bound_is_unsafe(tmp_path, capsys):
    """The approaches (all four kinds, every 90°) on the paper's cell with mode = "none"."""
    code, doc = _acceptance(tmp_path, CELL, "--every-deg", "90", "--mode", "none")
    rep = doc["cells"][CELL]
    assert code == 1 and doc["failed"]
    assert rep["kinds"]["radial"]["runs"] > 0
    for kind in approaches.KINDS:  # a fenced cell may leave some kinds without a free path
        c = rep["kinds"][kind]
        assert c["unsafe"] == c["unsafe_at_entry"] == c["entries"] == c["runs"], kind
        assert c["crashed"] == c["over_v_h"] == 0
    assert "verdict: FAIL" in capsys.readouterr().out


@pytest.mark.slow
def test_every_cell_stops_for_every_approach(tmp_path):
    cells = [s for s in list_scenarios() if "cell" in s.tags]
    if not cells:
        pytest.skip("no scenario in scenarios/ is tagged 'cell' yet (tag the cells to test)")
    from safety_sim.overrides import Overrides

    doc = approaches.run_acceptance(cells, ApproachSettings(), Overrides(), 2, tmp_path)
    for name, rep in doc["cells"].items():
        a = rep["all"]
        assert a["runs"] > 0 and a["crashed"] == a["over_v_h"] == 0, name
        assert a["unsafe"] == 0, (name, a["unsafe_ids"])
