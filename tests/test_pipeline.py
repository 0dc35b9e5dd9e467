"""Capturing frames on a worker thread gives exactly the run of capturing in line."""

import dataclasses as dc

import numpy as np
import pytest

from safety_sim import pipeline, runner
from safety_sim.pipeline import lead_steps
from safety_sim.runner import run_scenario
from safety_sim.scenario import load_scenario
from tests.helpers import ColumnGrabber

IGNORED = {"update_us"}  # wall time
WALL_TIME_KEYS = {
    "wall_time_s",
    "loop_wall_time_s",
    "real_time_factor",
    "controller_update_us",
    "profile_s",
    "sensing_cost_ms",
    "warm_up_s",
    "loop",  # the threaded run is the Python loop, the inline one the compiled loop
}


def _without_wall_times(summary):
    if isinstance(summary, dict):
        return {k: _without_wall_times(v) for k, v in summary.items() if k not in WALL_TIME_KEYS}
    return summary


def _run(s, threaded):
    grab = ColumnGrabber()
    summary = run_scenario(s, observers=[grab], threaded_sensing=threaded)
    return summary, grab


@pytest.fixture(autouse=True)
def two_cores(monkeypatch):
    """The threaded path is taken only with two cores: make sure it is, and count its use."""
    monkeypatch.setattr(runner, "_cores", lambda: 2)
    built = []
    original = pipeline.ThreadedCapture.__init__

    def init(self, *a, **k):
        built.append(self)
        original(self, *a, **k)

    monkeypatch.setattr(pipeline.ThreadedCapture, "__init__", init)
    return built


def _noisy_camera_run():
    """A camera run whose frames are noisy, drop pixels and frames, jitter and stop (outage):
    every random draw of the sensor's generator is exercised."""
    s = load_scenario("sensor_dropout")
    sensing = dc.replace(
        s.sensing,
        noise_std_at_1m_m=0.004,
        pixel_dropout_prob=1e-4,  # lost returns free nothing: more would hide the approach
        frame_drop_prob=0.1,
        latency_jitter_s=0.004,
        outages_s=((0.4, 0.6),),
    )
    return dc.replace(s, duration_s=1.5, sensing=sensing)


@pytest.mark.parametrize("sensing", ["camera", "ground_truth"])
def test_threaded_capture_gives_the_inline_run(sensing, two_cores):
    s = _noisy_camera_run()
    if sensing == "ground_truth":
        s = dc.replace(s, sensing=dc.replace(s.sensing, source="ground_truth"))
    sum_a, a = _run(s, threaded=False)
    sum_b, b = _run(s, threaded=True)
    assert len(two_cores) == 1  # the second run was threaded
    ca, cb = a.columns, b.columns
    for k in ca:
        if k not in IGNORED:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)
    assert [(e.t_s, e.kind, e.detail) for e in a.events] == [
        (e.t_s, e.kind, e.detail) for e in b.events
    ]
    assert [f.t_s for f in a.frames] == [f.t_s for f in b.frames]
    for fa, fb in zip(a.frames, b.frames, strict=True):
        np.testing.assert_array_equal(fa.body_pos_m, fb.body_pos_m)
        assert fa.has_depth == fb.has_depth
        for name in ("human_points_m", "ellipse_xy_m", "nearest_xy_m", "depth"):
            va, vb = getattr(fa, name), getattr(fb, name)
            va, vb = (va(), vb()) if name == "depth" else (va, vb)
            assert (va is None) == (vb is None), name
            if va is not None:
                np.testing.assert_array_equal(va, vb, err_msg=name)
    assert _without_wall_times(sum_a) == _without_wall_times(sum_b)
    # the comparison covers frames that reached the controller and frames that did not
    assert np.isfinite(ca["d_sensed_m"]).any()
    assert sensing == "ground_truth" or len(a.frames) > 0


def test_the_comparison_can_fail(monkeypatch):
    """Delivering frames late (a lead past t_acq) changes the run: equality above is not
    vacuous, it holds because frames arrive before they are usable."""
    s = _noisy_camera_run()
    _, a = _run(s, threaded=False)
    monkeypatch.setattr(pipeline, "lead_steps", lambda t_acq_s, dt_s: 45)
    _, b = _run(s, threaded=True)
    assert not np.array_equal(a.columns["d_sensed_m"], b.columns["d_sensed_m"])


def test_lead_steps_never_reach_the_usable_step():
    assert lead_steps(0.03, 0.001) == 29
    assert lead_steps(0.0, 0.001) == 0
    assert lead_steps(0.001, 0.001) == 0
    for t_acq in np.linspace(0.0, 0.1, 101):
        lead = lead_steps(float(t_acq), 0.001)
        assert lead * 0.001 < t_acq or lead == 0
