"""``braking_qp``: the paper's braking bound |q̇_brake| = Eq. (5) at t'_stop (Eq. 4)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from safety_sim.braking import BrakingModel, ConstantBrakingModel
from safety_sim.policies.base import PolicyInput


@dataclass(frozen=True)
class BrakingQpPolicy:
    """Eq. (5) at the available stopping time, optionally compensated for the robot's lag.

    Eq. (6) bounds the *command*, but a jerk-limited robot realises a command late: a joint that
    accelerates toward a bound which starts to shrink needs 2·q̈_max/q⃛_max to turn its
    acceleration around, and its measured velocity overshoots the bound by up to 2·q̈_max²/q⃛_max
    (0.08 rad/s on joint 7 in the simulator). With ``lag_compensation`` the bound is Eq. (5) at
    t'_stop − 2·t_slope (per joint), i.e. the bound as it will be once the joint can follow it, so
    the *measured* velocity stays inside Eq. (6). It costs nothing while the bound is saturated at
    q̇_max and 2·q̈_max·t_slope of bound once it binds. ``False`` is the paper's constraint.
    """

    model: BrakingModel = field(default_factory=ConstantBrakingModel)
    lag_compensation: bool = True
    name: str = "braking_qp"
    # [t'_stop, bound] of the last call with the constant model: t'_stop stays the same between
    # frames (the held and paper rules), and the bound is a function of it alone.
    _last: list = field(default_factory=list, init=False, repr=False, compare=False)

    def velocity_bound(self, inp: PolicyInput) -> np.ndarray:
        """|q̇_bound| [rad/s] (n,), a new array; equals :meth:`velocity_bound_reference`."""
        t = inp.safety.t_stop_available_s
        if type(self.model) is not ConstantBrakingModel:  # another model may have state
            return self.velocity_bound_reference(inp)
        last = self._last
        if last and last[0] == t:
            return last[1].copy()
        lim = self.model.limits
        if not last or last[2] is not lim:  # the limits' constants, once per limits object
            consts = np.stack(
                [2.0 * lim.t_slope_s, 2.5 * lim.t_slope_s, lim.qdd_max_rad_s2, lim.qd_max_rad_s]
            )
            last[:] = [None, None, lim, consts]
        bound = _brake_bound_kernel(float(t), self.lag_compensation, last[3])
        last[0], last[1] = t, bound
        return bound.copy()

    def velocity_bound_reference(self, inp: PolicyInput) -> np.ndarray:
        """The straightforward formulation of :meth:`velocity_bound`."""
        t = inp.safety.t_stop_available_s
        if self.lag_compensation:
            lim = self.model.limits
            return self.model.brake_velocity(np.maximum(t - 2.0 * lim.t_slope_s, 0.0))
        return self.model.brake_velocity(t)


@njit(cache=True)
def _brake_bound_kernel(t_s: float, lag_compensation: bool, consts: np.ndarray) -> np.ndarray:
    """|q̇_bound| [rad/s] (n,) at t'_stop = ``t_s``: Eq. (5) at max(t − 2·t_slope, 0) with lag
    compensation, at t without; ``consts`` rows (2·t_slope, 2.5·t_slope, q̈_max, q̇_max) (4, n).
    numpy's operations of the reference in its order (np.maximum/np.minimum keep NaN)."""
    n = consts.shape[1]
    out = np.empty(n)
    for i in range(n):
        x = t_s
        if lag_compensation:
            x = t_s - consts[0, i]
            x = x if (x >= 0.0 or x != x) else 0.0
        v = (x - consts[1, i]) * consts[2, i]
        v = v if (v >= 0.0 or v != v) else 0.0
        v = v if (v <= consts[3, i] or v != v) else consts[3, i]
        out[i] = v
    return out
