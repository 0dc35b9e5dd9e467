"""A human's script as configuration: the phases a scripted person goes through, in order.

``walk`` (straight to a point at a constant speed, keeping the heading), ``pause``, ``turn`` (to
a heading, at constant yaw rate), ``reach`` (one arm swings, straight, from hanging to pointing
at a target) and ``retract`` (it swings back). Frames: x, y on the floor [m], heading 0 = facing
+x. :mod:`safety_sim.human` moves the capsule human by it.
"""

from __future__ import annotations

from dataclasses import dataclass

PHASE_KINDS = ("walk", "pause", "turn", "reach", "retract")
ARMS = ("left", "right")


@dataclass(frozen=True)
class Phase:
    """One step of the script. Fields not used by a kind keep their defaults."""

    kind: str
    to_m: tuple[float, float] | None = None  # walk target (x, y) [m]
    speed_m_s: float = 1.0  # walk speed [m/s]
    duration_s: float = 1.0  # pause / turn / reach / retract duration [s]
    heading_deg: float = 0.0  # turn target heading [deg], 0 = facing +x
    arm: str = "right"  # reach / retract
    target_m: tuple[float, float, float] | None = None  # reach target [m]


@dataclass(frozen=True)
class HumanScript:
    start_xy_m: tuple[float, float]
    heading_deg: float
    phases: tuple[Phase, ...]
