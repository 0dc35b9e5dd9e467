"""The runner's warm-up: kernels load outside the timed loop, and the run does not change."""

from __future__ import annotations

import dataclasses
import numbers

import numpy as np
import pytest

from safety_sim import runner
from safety_sim.scenario import load_scenario
from tests.helpers import ColumnGrabber

TIMING = {"wall_time_s", "loop_wall_time_s", "real_time_factor", "profile_s", "warm_up_s"}


def _short_camera_run(duration_s: float = 0.4):
    return dataclasses.replace(load_scenario("paper_fig6_work_nearby"), duration_s=duration_s)


def test_warm_up_runs_once_per_configuration(monkeypatch):
    monkeypatch.setattr(runner, "_WARM", set())
    s = _short_camera_run()
    assert runner.warm_up(s) > 0.0
    assert len(runner._WARM) == 1
    assert runner.warm_up(s) == 0.0
    assert runner.warm_up(dataclasses.replace(s, duration_s=0.2)) == 0.0  # same configuration
    other = dataclasses.replace(s, controller=dataclasses.replace(s.controller, mode="none"))
    assert runner.warm_up(other) > 0.0  # another policy: other compiled code
    assert len(runner._WARM) == 2


def test_warm_up_does_not_change_the_run(monkeypatch):
    s = _short_camera_run()
    results = []
    for warm in (False, True):
        monkeypatch.setattr(runner, "_WARM", set())
        grab = ColumnGrabber()
        summary = runner.run_scenario(s, observers=[grab], warm=warm)
        results.append((summary, grab.columns))
    (cold, cold_cols), (warm, warm_cols) = results
    assert cold["warm_up_s"] == 0.0 and warm["warm_up_s"] > 0.0
    assert set(cold_cols) == set(warm_cols)
    for k in cold_cols:
        if k != "update_us":  # wall-clock
            np.testing.assert_allclose(cold_cols[k], warm_cols[k], rtol=0, atol=1e-12, err_msg=k)
    _assert_close(_untimed(cold), _untimed(warm))


def _untimed(summary: dict) -> dict:
    """The summary without its wall-clock figures."""
    out = {k: v for k, v in summary.items() if k not in TIMING | {"controller_update_us"}}
    out["sensing"] = {k: v for k, v in out["sensing"].items() if k != "sensing_cost_ms"}
    return out


def _assert_close(a, b, path="summary"):
    """Equal structure and strings; numbers within 1e-9 (the summary's floats are rounded)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _assert_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close(x, y, f"{path}[{i}]")
    elif isinstance(a, numbers.Number) and not isinstance(a, bool):
        assert a == pytest.approx(b, abs=1e-9), path
    else:
        assert a == b, path


def test_a_failing_warm_up_leaves_the_error_to_the_run(monkeypatch):
    monkeypatch.setattr(runner, "_WARM", set())

    def broken(*_a, **_k):
        raise RuntimeError("scene exploded")

    monkeypatch.setattr(runner, "ClosedLoop", broken)
    s = _short_camera_run()
    runner.warm_up(s)
    assert not runner._WARM  # not marked warm: the next run tries again
    with pytest.raises(RuntimeError, match="scene exploded"):
        runner.run_scenario(s)


def test_the_summary_says_which_path_each_plugin_ran():
    s = _short_camera_run(0.1)
    s = dataclasses.replace(s, sensing=dataclasses.replace(s.sensing, source="ground_truth"))
    summary = runner.run_scenario(s)
    assert summary["plugins"] == {
        "policy": "braking_qp (compiled)",
        "braking_model": "constant (compiled)",
        "reference": "packed (compiled)",
    }
    assert summary["sim_time_s"] == pytest.approx(0.1)
