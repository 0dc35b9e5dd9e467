"""Command-line overrides of a scenario (duration, sensing source, controller mode, occupancy).

Every command that runs scenarios builds one from its options; the batch commands pass it to
their worker processes, which load the scenario themselves and apply it there.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from safety_sim.errors import ScenarioError
from safety_sim.scenario import CONTROLLER_MODES, SENSING_SOURCES, Scenario


@dataclass(frozen=True)
class Overrides:
    """Fields replaced in a loaded scenario; ``None`` keeps the scenario's value.

    Attributes:
        duration_s: run length [s] (``duration_s``).
        sensing_source: ``sensing.source``, one of ``SENSING_SOURCES``; ``"ground_truth"`` is much
            cheaper than ``"camera"`` (no ray-cast depth image per frame).
        mode: ``controller.mode``, one of ``CONTROLLER_MODES``.
        occupancy: ``sensing.occupancy`` (False: only the human points count, the negative twin
            of the unseen-space rule).
    """

    duration_s: float | None = None
    sensing_source: str | None = None
    mode: str | None = None
    occupancy: bool | None = None

    def __post_init__(self) -> None:
        if self.duration_s is not None and not self.duration_s > 0:
            raise ScenarioError(f"--duration {self.duration_s}: must be > 0")
        for flag, value, allowed in (("--sensing", self.sensing_source, SENSING_SOURCES),
                                     ("--mode", self.mode, CONTROLLER_MODES)):  # fmt: skip
            if value is not None and value not in allowed:
                raise ScenarioError(f"{flag} {value!r}: allowed {', '.join(allowed)}")

    def apply(self, scenario: Scenario) -> Scenario:
        """The scenario with the overridden fields replaced (the input is not modified)."""
        if self.duration_s is not None:
            scenario = dataclasses.replace(scenario, duration_s=self.duration_s)
        if self.sensing_source is not None:
            sensing = dataclasses.replace(scenario.sensing, source=self.sensing_source)
            scenario = dataclasses.replace(scenario, sensing=sensing)
        if self.mode is not None:
            controller = dataclasses.replace(scenario.controller, mode=self.mode)
            scenario = dataclasses.replace(scenario, controller=controller)
        if self.occupancy is not None:
            sensing = dataclasses.replace(scenario.sensing, occupancy=self.occupancy)
            scenario = dataclasses.replace(scenario, sensing=sensing)
        return scenario

    def describe(self) -> str:
        """One line for progress output, e.g. ``"duration 2 s, sensing ground_truth"``."""
        parts = {
            "duration": None if self.duration_s is None else f"{self.duration_s:g} s",
            "sensing": self.sensing_source,
            "mode": self.mode,
            "occupancy": None if self.occupancy is None else ("on" if self.occupancy else "off"),
        }
        return ", ".join(f"{k} {v}" for k, v in parts.items() if v is not None) or "no overrides"
