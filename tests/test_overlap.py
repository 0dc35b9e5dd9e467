"""runner: the overlapped capture and the step-by-step driver give the inline run, bit for bit."""

import dataclasses as dc
from concurrent.futures import Future
from types import SimpleNamespace

import numpy as np
import pytest

from safety_sim import runner
from safety_sim.runner import Overlap, run_scenario
from safety_sim.scenario import load_scenario


class Columns:
    """An observer that keeps every step column."""

    def __init__(self):
        self.parts: dict[str, list[np.ndarray]] = {}

    def on_start(self, info): ...
    def on_frame(self, frame): ...
    def on_event(self, event): ...
    def on_finish(self, summary): ...

    def on_steps(self, columns):
        for k, v in columns.items():
            self.parts.setdefault(k, []).append(np.array(v))

    def get(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate(v) for k, v in self.parts.items()}


@pytest.mark.parametrize("name", ["cell_camera_scanners", "sensor_dropout"])
def test_overlapped_capture_is_the_inline_run(name, monkeypatch):
    monkeypatch.setattr(runner, "_cores", lambda: 2)  # overlap even on a one-core runner
    s = dc.replace(load_scenario(name), duration_s=1.5)
    runs = {}
    for overlap in (False, True):
        grab = Columns()
        summary = run_scenario(s, observers=[grab], overlap_capture=overlap)
        assert summary["overlap_capture"] is overlap
        runs[overlap] = (grab.get(), summary)
    (a, sa), (b, sb) = runs[False], runs[True]
    for k in a:
        if k != "update_us":  # the controller's wall time per update
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for k in ("min_separation_m", "path_progress_m", "frames_used", "event_counts"):
        assert sa[k] == sb[k], k


def test_the_worker_stops_before_the_reading_can_be_used():
    """lead = ⌊min latency / Δt⌋ − 1 (30 ms: 29 steps), and a reading usable within the steps
    the worker ran is an error, not a silently different run."""
    loop = runner.ClosedLoop(load_scenario("cell_camera_scanners"))
    ov = Overlap(loop, 0.001, period=33)
    try:
        assert ov.lead == 29
        done: Future[int] = Future()
        done.set_result(0)
        ov._future, ov._end = done, 29
        late = SimpleNamespace(dropped=False, t_usable_s=0.029)
        assert ov.join(late) == 29
        with pytest.raises(RuntimeError, match="usable before"):
            ov.join(SimpleNamespace(dropped=False, t_usable_s=0.028))
    finally:
        ov.close()


def test_the_step_by_step_driver_is_the_same_run():
    """single_steps calls the same kernel once per control period: the debugging driver."""
    s = dc.replace(load_scenario("sensor_dropout"), duration_s=0.3)
    runs = []
    for single in (False, True):
        grab = Columns()
        run_scenario(s, observers=[grab], single_steps=single, overlap_capture=False)
        runs.append(grab.get())
    for k in runs[0]:
        if k != "update_us":
            np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)
