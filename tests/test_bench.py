"""``python -m safety_sim bench`` runs end to end and reports every figure (no timed assertions:
only that the figures are produced and formatted)."""

import json
from pathlib import Path

import safety_sim
from safety_sim import bench
from safety_sim.bench import main

ROOT = Path(safety_sim.__file__).resolve().parents[1]


def test_bench_prints_and_writes_every_figure(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["--duration", "0.3", "--repeats", "1", "--stride", "40", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    loops = r["closed_loop"]
    assert set(loops) == set(bench.LOOPS)
    for k, v in loops.items():
        assert v["real_time_factor"]["median"] > 0
        upd = v["controller_update_median_us"]["median"]
        assert 0 < upd <= v["controller_update_p99_us"]["max"]
        assert {"physics", "controller", "sensing", "recording"} <= set(v["profile_s"])
        assert "baseline_real_time_factor" not in v
        python = k.endswith("python_policy")
        assert v["plugins"]["policy"] == (
            "bench_python_braking_qp (python)" if python else "braking_qp (compiled)"
        )
    mink = r["mink"]
    assert mink["states"] > 0 and mink["mink_us"]["median"] > 0 and mink["ratio"]["median"] > 0
    sensing = r["sensing"]  # one fused frame per sensor set
    cell = "paper_cell (kinect, ceiling camera, scanner)"
    assert set(sensing) == {"kinect", "kinect_scanner", cell}
    for v in sensing.values():
        assert 0 < v["median_ms"]["median"] <= v["p99_ms"]["median"]
    assert r["machine"]["cores"] and len(r["machine"]["load_average_before"]) == 3
    text = capsys.readouterr().out
    for phrase in ("load average", "this / baseline", "python / compiled policy", "mink / kernel",
                   "where the time goes", "one fused sensor frame", "targets (issues 15 and 11)",
                   "controller update, kernel-timed", "python policy plug-in"):  # fmt: skip
        assert phrase in text, phrase
    assert "/ baseline  " not in text  # no baseline target without --baseline


def test_baseline_and_current_runs_alternate(tmp_path, monkeypatch, capsys):
    """With --baseline, each repeat runs the baseline and the current code in turn (baseline
    first on even repeats) and reports both, the paired ratios and the target."""
    (tmp_path / "base" / "safety_sim").mkdir(parents=True)
    (tmp_path / "base" / "safety_sim" / "runner.py").write_text("")
    calls = []
    run = {"real_time_factor": 10.0, "controller_update_us": {"median": 2.0, "p99": 9.0},
           "profile_s": {"sensing": 0.3, "physics": 0.1}, "plugins": {"policy": "p"}}  # fmt: skip
    mink = {"states": 3, "kernel_us": 2.0, "mink_us": 200.0, "ratio": 100.0}
    sensing = {"kinect": {"median_ms": 1.0, "p99_ms": 2.0}}

    def current(setting, duration_s):
        calls.append(("current", setting))
        return run

    def base(baseline, setting, duration_s):
        assert baseline == tmp_path / "base"
        calls.append(("baseline", setting))
        return {"real_time_factor": 8.0}

    monkeypatch.setattr(bench, "run_current", current)
    monkeypatch.setattr(bench, "run_baseline", base)
    monkeypatch.setattr(bench, "bench_mink", lambda *_: mink)
    monkeypatch.setattr(bench, "bench_sensing", lambda: sensing)
    out = tmp_path / "bench.json"
    argv = ["--repeats", "3", "--baseline", str(tmp_path / "base"), "--out", str(out)]
    assert main(argv) == 0
    cam = [who for who, k in calls if k == "paper_cell_record"]
    assert cam == ["baseline", "current", "current", "baseline", "baseline", "current"]
    assert [k for who, k in calls if who == "baseline"].count("kinect_scanner_record") == 3
    assert ("baseline", "paper_cell_record_python_policy") not in calls
    r = json.loads(out.read_text())
    cam = r["closed_loop"]["paper_cell_record"]
    assert cam["over_baseline"]["median"] == 1.25 and cam["baseline_runs"] == [8.0] * 3
    assert "over_baseline" not in r["closed_loop"]["paper_cell_record_python_policy"]
    assert r["settings"]["baseline"] == str(tmp_path / "base")
    text = capsys.readouterr().out
    assert "1.25 / 1.25 / 1.25" in text and "8.00 / 8.00 / 8.00" in text
    assert "paper_cell_record / baseline" in text and "kinect_scanner_record / baseline" in text


def test_baseline_run_uses_the_code_in_dir():
    """A real baseline run, with this checkout as DIR (its own runner, in a subprocess)."""
    run = bench.run_baseline(ROOT, "kinect_scanner_record", 0.2)
    assert run["real_time_factor"] > 0


def test_bench_rejects_bad_arguments(tmp_path, capsys):
    assert main(["--repeats", "0"]) == 2
    assert "--repeats" in capsys.readouterr().err
    assert main(["--baseline", str(tmp_path)]) == 2
    assert "no safety_sim there" in capsys.readouterr().err
