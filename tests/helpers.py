"""Test helpers: run a scenario and keep its step columns."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from safety_sim.runner import run_scenario
from safety_sim.scenario import Scenario, load_scenario


class ColumnGrabber:
    """A RunObserver that keeps every step column (test-only)."""

    def __init__(self) -> None:
        self.chunks: list[dict[str, np.ndarray]] = []
        self.frames: list[Any] = []
        self.events: list[Any] = []

    def on_start(self, info: Any) -> None:
        self.info = info

    def on_steps(self, columns: dict[str, np.ndarray]) -> None:
        self.chunks.append({k: v.copy() for k, v in columns.items()})

    def on_frame(self, frame: Any) -> None:
        self.frames.append(frame)

    def on_event(self, event: Any) -> None:
        self.events.append(event)

    def on_finish(self, summary: dict[str, Any]) -> None:
        pass

    @property
    def columns(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate([c[k] for c in self.chunks]) for k in self.chunks[0]}


def with_mode(s: Scenario, mode: str, **controller: Any) -> Scenario:
    return dataclasses.replace(
        s, controller=dataclasses.replace(s.controller, mode=mode, **controller)
    )


def run_with_columns(name_or_scenario: str | Scenario, **replace: Any):
    s = load_scenario(name_or_scenario) if isinstance(name_or_scenario, str) else name_or_scenario
    if replace:
        s = dataclasses.replace(s, **replace)
    grab = ColumnGrabber()
    summary = run_scenario(s, observers=[grab])
    return summary, grab.columns, grab
