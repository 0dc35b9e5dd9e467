"""``python -m safety_sim bench`` runs end to end and reports every figure issue 6 asks for."""

import json

from safety_sim.bench import main


def test_bench_prints_and_writes_every_figure(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["--duration", "0.4", "--repeats", "1", "--stride", "40", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    c = r["controller"]
    for k in ("fast", "compiled", "reference", "mink"):
        assert c[k]["median_us"]["median"] > 0 and c[k]["p99_us"]["median"] > 0
    assert c["mink_over_fast"]["median"] > 0 and c["mink_over_compiled"]["median"] > 0
    assert c["compiled_vs_fast_max_cmd_diff_rad_s"] == 0.0  # the same update
    assert c["fast_vs_reference_max_cmd_diff_rad_s"] < 1e-4  # same commands
    loops = r["closed_loop"]
    assert set(loops) == {
        "camera_512x424_record",
        "kinect_scanner_record",
        "camera_512x424_record_python_loop",
        "camera_512x424_record_threaded",
        "camera_512x424_no_record",
        "camera_off_no_record",
        "camera_off_no_record_python_loop",
    }
    for k, v in loops.items():
        assert v["real_time_factor"]["median"] > 0
        assert {"physics", "controller", "sensing", "recording"} <= set(v["profile_s"])
        python = k.endswith("python_loop") or k.endswith("threaded")
        assert v["loop"].startswith("python") == python, (k, v["loop"])
    text = capsys.readouterr().out
    assert "mink / fast" in text and "where the time goes" in text and "targets" in text
    assert "compiled / python loop" in text
    sensing = r["sensing"]  # one fused frame per sensor set
    assert set(sensing) == {
        "kinect", "kinect_scanner", "paper_cell (kinect, ceiling camera, scanner)"
    }  # fmt: skip
    for v in sensing.values():
        assert 0 < v["median_ms"]["median"] <= v["p99_ms"]["median"]
    assert "one fused sensor frame" in text and "fused frame, Kinect + scanner" in text


def test_bench_rejects_bad_arguments(capsys):
    assert main(["--repeats", "0"]) == 2
    assert "--repeats" in capsys.readouterr().err
