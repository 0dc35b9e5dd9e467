import csv
import dataclasses
import json

import numpy as np
import pytest

from safety_sim.cli import main
from safety_sim.errors import ScenarioError
from safety_sim.scenario import HumanSpec, PhaseSpec, load_scenario
from safety_sim.sweep import report
from safety_sim.variants import (
    VariantRanges,
    enforce_speed_limit,
    make_variant,
    phase_peak_speeds,
    random_human,
)

SCENARIO = "walk_into_robot"  # ground-truth sensing: the cheapest library scenario
SWEEP = ["sweep", SCENARIO, "--seed", "7", "--duration", "2"]


def _runs(out):
    """The rows of sweep.json without their wall time (the only non-deterministic field)."""
    rows = json.loads((out / "sweep.json").read_text())["runs"]
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


@pytest.fixture(scope="module")
def local_two_jobs(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "jobs2"
    assert main([*SWEEP, "--n", "3", "--jobs", "2", "--out", str(out)]) == 0
    return out


def test_sweep_writes_json_csv_and_histograms(local_two_jobs):
    doc = json.loads((local_two_jobs / "sweep.json").read_text())
    assert doc["settings"]["n"] == 3 and doc["settings"]["seed"] == 7
    assert [r["index"] for r in doc["runs"]] == [0, 1, 2]
    assert doc["report"]["judged"] == 3 and doc["report"]["unsafe"] == 0
    assert all(r["human"]["phases"] for r in doc["runs"])
    with (local_two_jobs / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and "min_separation_m" in rows[0]
    assert (local_two_jobs / "sweep_hist.png").read_bytes()[:4] == b"\x89PNG"


def test_same_seed_same_results_with_one_or_two_jobs(local_two_jobs, tmp_path):
    out = tmp_path / "jobs1"
    assert main([*SWEEP, "--n", "3", "--jobs", "1", "--out", str(out)]) == 0
    assert _runs(out) == _runs(local_two_jobs)


def test_same_seed_same_results_on_ray(local_two_jobs, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    # Variant i does not depend on N: two Ray variants equal the first two local ones.
    assert main([*SWEEP, "--n", "2", "--jobs", "2", "--backend", "ray", "--out", str(out)]) == 0
    assert _runs(out) == _runs(local_two_jobs)[:2]


def test_variants_are_seeded_by_index_and_stay_near_the_base():
    base = load_scenario(SCENARIO)
    r = VariantRanges()
    v0, v0_again, v1 = make_variant(base, 7, 0), make_variant(base, 7, 0), make_variant(base, 7, 1)
    assert v0 == v0_again and v0.human != v1.human
    assert v0.human != make_variant(base, 8, 0).human
    for v in (v0, v1):
        start = np.subtract(v.human.start_xy_m, base.human.start_xy_m)
        assert np.all(np.abs(start) <= r.start_jitter_m)
        for p, q in zip(v.human.phases, base.human.phases, strict=True):
            assert p.kind == q.kind
            if p.kind == "walk":
                assert np.all(np.abs(np.subtract(p.to_m, q.to_m)) <= r.walk_target_jitter_m)
                assert 0 < p.speed_m_s <= base.controller.v_h_m_s
            else:
                assert 0.5 * q.duration_s <= p.duration_s <= 1.5 * q.duration_s + 1e-3


def test_heading_range_is_a_choice_up_to_360_deg(tmp_path):
    base = load_scenario(SCENARIO)
    v_h = base.controller.v_h_m_s
    # the default is the previous ±20°: the same variants as before the option
    assert VariantRanges() == VariantRanges(heading_jitter_deg=20.0)
    full = VariantRanges(heading_jitter_deg=180.0)

    def offsets(ranges):
        rngs = (np.random.default_rng([7, i]) for i in range(60))  # variants 0..59 of seed 7
        humans = [random_human(base.human, v_h, rng, ranges) for rng in rngs]
        return [(h.heading_deg - base.human.heading_deg + 180) % 360 - 180 for h in humans]

    assert min(offsets(full)) < -150 and max(offsets(full)) > 150  # any heading
    assert max(abs(d) for d in offsets(VariantRanges())) <= 20.0
    with pytest.raises(ScenarioError, match="heading_jitter_deg"):
        VariantRanges(heading_jitter_deg=181.0)
    out = tmp_path / "full"
    args = ["--n", "1", "--duration", "0.3", "--jobs", "1", "--heading-range-deg", "360"]
    assert main([*SWEEP, *args, "--out", str(out)]) == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["settings"]["ranges"]["heading_jitter_deg"] == 180.0
    expected = dataclasses.asdict(make_variant(base, 7, 0, full).human)
    assert doc["runs"][0]["human"] == json.loads(json.dumps(expected))


def test_variants_with_reaches_respect_v_h():
    base = load_scenario("paper_fig6_work_nearby")
    v_h = base.controller.v_h_m_s
    for i in range(2):
        assert max(phase_peak_speeds(make_variant(base, 3, i).human)) <= v_h * (1 + 1e-6)


def test_a_fast_reach_is_slowed_to_the_margin():
    fast = HumanSpec(
        start_xy_m=(1.5, 0.0),
        heading_deg=180.0,
        phases=(PhaseSpec(kind="reach", arm="left", target_m=(0.5, 0.0, 1.4), duration_s=0.2),),
    )
    assert phase_peak_speeds(fast)[0] > 3.0
    slowed = enforce_speed_limit(fast, 1.6, 0.9)
    assert slowed.phases[0].duration_s > 0.2
    assert phase_peak_speeds(slowed)[0] <= 0.9 * 1.6 * 1.01


def _row(index, **kw):
    row = {
        "index": index,
        "error": None,
        "human_respects_v_h": True,
        "workspace_entry": True,
        "contact": False,
        "unsafe": False,
        "unsafe_at_entry": False,
        "unsafe_at_contact": False,
        "min_separation_m": 0.3,
        "robot_max_joint_speed_at_workspace_entry_rad_s": 0.0,
    }
    return {**row, **kw}


def test_report_counts_unsafe_among_runs_within_v_h():
    rows = [
        _row(0),
        _row(1, unsafe=True, unsafe_at_entry=True),
        _row(2, unsafe=True, unsafe_at_contact=True, human_respects_v_h=False),
        _row(3, error="RuntimeError: x", unsafe=None, human_respects_v_h=None),
    ]
    rep = report(rows)
    assert (rep["runs"], rep["completed"], rep["crashed"]) == (4, 3, 1)
    assert (rep["over_v_h"], rep["over_v_h_unsafe"], rep["judged"]) == (1, 1, 2)
    assert (rep["unsafe"], rep["unsafe_at_entry"], rep["unsafe_at_contact"]) == (1, 1, 0)
    assert rep["unsafe_ids"] == [1] and rep["crashed_ids"] == [3] and rep["over_v_h_ids"] == [2]
    assert rep["distributions"]["min_separation_m"]["n"] == 2


@pytest.mark.parametrize(
    "args, needle",
    [
        (["sweep", SCENARIO, "--n", "0", "--seed", "1"], "--n"),
        (["sweep", SCENARIO, "--n", "2"], "--seed"),
        (["sweep", SCENARIO, "--n", "2", "--seed", "1", "--backend", "slurm"], "--backend"),
        (["sweep", SCENARIO, "--n", "2", "--seed", "1", "--mode", "fast"], "--mode"),
        (["sweep", SCENARIO, "--n", "2", "--seed", "1", "--heading-range-deg", "361"], "--heading"),
        (["sweep", SCENARIO, "--n", "2", "--seed", "1", "--heading-range-deg", "-5"], "--heading"),
        (["sweep", SCENARIO, "--n", "2", "--seed", "1", "--heading-range-deg", "x"], "--heading"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, needle, capsys):
    try:
        code = main(args)
    except SystemExit as err:
        code = err.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
