"""runner: the step-by-step debugging driver gives the chunked run, bit for bit."""

import dataclasses as dc

import numpy as np

from safety_sim.runner import run_scenario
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


def test_the_step_by_step_driver_is_the_same_run():
    """single_steps calls the same kernel once per control period: the debugging driver."""
    s = dc.replace(load_scenario("sensor_dropout"), duration_s=0.3)
    runs = []
    for single in (False, True):
        grab = Columns()
        run_scenario(s, observers=[grab], single_steps=single)
        runs.append(grab.get())
    for k in runs[0]:
        if k != "update_us":
            np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)
