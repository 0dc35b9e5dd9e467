"""The runner's warm-up: kernels load outside the timed loop, and the run does not change."""

from __future__ import annotations

import dataclasses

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
    assert runner._warm_key(s) in runner._WARM
    assert runner.warm_up(s) == 0.0
    other = dataclasses.replace(s, controller=dataclasses.replace(s.controller, mode="none"))
    assert runner._warm_key(other) != runner._warm_key(s)
    assert runner.warm_up(other) > 0.0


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
    for k in cold_cols:
        if k != "update_us":
            assert np.array_equal(cold_cols[k], warm_cols[k], equal_nan=True), k
    assert _untimed(cold) == _untimed(warm)


def _untimed(summary: dict) -> dict:
    """The summary without its wall-clock figures."""
    out = {k: v for k, v in summary.items() if k not in TIMING | {"controller_update_us"}}
    out["sensing"] = {k: v for k, v in out["sensing"].items() if k != "sensing_cost_ms"}
    return out


def test_a_failing_warm_up_leaves_the_error_to_the_run(monkeypatch):
    monkeypatch.setattr(runner, "_WARM", set())

    def broken(*_a, **_k):
        raise RuntimeError("scene exploded")

    monkeypatch.setattr(runner, "ClosedLoop", broken)
    s = _short_camera_run()
    runner.warm_up(s)
    assert runner._warm_key(s) not in runner._WARM
    with pytest.raises(RuntimeError, match="scene exploded"):
        runner.run_scenario(s)
