"""Joint-velocity bounds of Eq. (10), one small object per constraint.

Each limit returns (lower, upper) bounds on q̇ [rad/s], shape (7,). The controller intersects
them; every limit here contains q̇ = 0, so the intersection is never empty.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from safety_sim.braking import JointLimits

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LimitContext:
    """What a limit may look at in one control step."""

    q_rad: FloatArray  # measured positions, (7,)
    qd_rad_s: FloatArray  # measured velocities, (7,)
    qd_brake_rad_s: FloatArray  # |q̇_brake| of Eq. (5), (7,)
    dt_s: float


class VelocityBoundLimit(Protocol):
    def bounds(self, ctx: LimitContext) -> tuple[FloatArray, FloatArray]: ...


@dataclass(frozen=True)
class MaxVelocityLimit:
    """|q̇| ≤ q̇_max (Table I)."""

    limits: JointLimits

    def bounds(self, ctx: LimitContext) -> tuple[FloatArray, FloatArray]:
        return -self.limits.qd_max_rad_s, self.limits.qd_max_rad_s


@dataclass(frozen=True)
class BrakingVelocityLimit:
    """q̇ ∈ [q̇_safe] = [−|q̇_brake|, |q̇_brake|], Eq. (6), with |q̇_brake| from the safety policy."""

    def bounds(self, ctx: LimitContext) -> tuple[FloatArray, FloatArray]:
        return -ctx.qd_brake_rad_s, ctx.qd_brake_rad_s


@dataclass(frozen=True)
class JointPositionLimit:
    """q ∈ [q_min, q_max] of Eq. (10) turned into velocity bounds by a look-ahead.

    The velocity toward a limit is bounded both by what reaches the (margin-shrunk) limit in
    ``lookahead_s`` and by what can still be braked at q̈_max before it: the smaller of
    gap / lookahead and sqrt(2 q̈_max gap). Past a limit the bound toward it is 0.
    """

    limits: JointLimits
    margin_rad: float = 0.02
    lookahead_s: float = 0.05

    def bounds(self, ctx: LimitContext) -> tuple[FloatArray, FloatArray]:
        lim = self.limits
        gap_hi = np.maximum(lim.q_max_rad - self.margin_rad - ctx.q_rad, 0.0)
        gap_lo = np.maximum(ctx.q_rad - (lim.q_min_rad + self.margin_rad), 0.0)
        a = lim.qdd_max_rad_s2
        upper = np.minimum(gap_hi / self.lookahead_s, np.sqrt(2.0 * a * gap_hi))
        lower = -np.minimum(gap_lo / self.lookahead_s, np.sqrt(2.0 * a * gap_lo))
        return lower, upper


def intersect(
    limits: list[VelocityBoundLimit], ctx: LimitContext, n: int
) -> tuple[FloatArray, FloatArray]:
    """Intersection of the limits' boxes [rad/s], each of shape (n,)."""
    lower = np.full(n, -np.inf)
    upper = np.full(n, np.inf)
    for limit in limits:
        lo, hi = limit.bounds(ctx)
        lower = np.maximum(lower, lo)
        upper = np.minimum(upper, hi)
    return lower, upper
