"""The frame timing of Sec. IV: which reading is in use, and the stopping time it leaves (Eq. 4).

``paper``: t'_stop = t_col − Δt − t_acq (Eq. 4), with the reading's d_s as if it were current.
``conservative``: t'_stop = t_col − Δt − age, age = t − t_capture ≥ t_acq: the human may have
approached at v_h since the frame was captured. Between frames the bound then falls and jumps
back up at every new frame, a 30 Hz sawtooth that makes the joints chatter when it binds.
``held`` (default): t'_stop = t_col − Δt − max(age, t_acq + T_frame), T_frame the frame
period: the age a frame reaches just before the next one is due. It is never less conservative
than ``conservative`` (the subtracted time is at least the age), stays constant between frames
that arrive on time, and ages like ``conservative`` once frames are late. Under every rule a
reading older than ``stale_timeout_s`` is aged conservatively, so a dead sensor drives the
bounds to zero. Before the first usable reading the robot holds.

:class:`FrameTiming` holds the parameters and the readings pushed so far (the step reads them
through :func:`frame_state`, which owns the monitor's slots of the step's state).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from safety_sim.braking import available_stop_time
from safety_sim.scenario import TIMING_RULES

# Parameters: v_h [m/s], Δt [s], t_acq [s], frame period [s], stale timeout [s], rule (index).
M_VH, M_DT, M_TACQ, M_PERIOD, M_STALE, M_RULE = range(6)
# Columns of the readings: t_usable, t_capture [s], d_s [m].
R_USABLE, R_CAPTURE, R_DS = range(3)
# The monitor's state: next unread reading, the reading in use (−1: none), frames used.
T_HEAD, T_CURRENT, T_USED = range(3)


class FrameTiming:
    """The readings of a run in the order pushed and the rule's parameters."""

    def __init__(
        self, v_h_m_s: float, dt_s: float, t_acq_s: float, rule: str, stale_timeout_s: float,
        frame_period_s: float, capacity: int = 64,
    ) -> None:  # fmt: skip
        if rule not in TIMING_RULES:
            raise ValueError(f"timing rule {rule!r}: allowed {', '.join(TIMING_RULES)}")
        self.params = np.array([v_h_m_s, dt_s, t_acq_s, frame_period_s, stale_timeout_s,
                                TIMING_RULES.index(rule)], dtype=float)  # fmt: skip
        self.readings = np.zeros((max(capacity, 1), 3))
        self.n = 0
        self.state = np.array([0.0, -1.0, 0.0])

    def push(self, reading: Any) -> None:
        """A usable reading (not dropped): its t_usable_s, t_capture_s, distance_m."""
        if self.n == len(self.readings):
            self.readings = np.concatenate([self.readings, np.zeros_like(self.readings)])
        self.readings[self.n] = (reading.t_usable_s, reading.t_capture_s, reading.distance_m)
        self.n += 1

    @property
    def frames_used(self) -> int:
        return int(self.state[T_USED])


@njit(cache=True)
def frame_state(mon, readings, n_readings, state, t):  # type: ignore[no-untyped-def]
    """Take every reading usable at ``t`` [s] (the newest capture wins) and return
    (have, d_s [m], t_col [s], t'_stop [s], age [s], stale) for the reading in use."""
    head, cur = int(state[T_HEAD]), int(state[T_CURRENT])
    newest = -1
    while head < n_readings and readings[head, R_USABLE] <= t + 1e-12:
        if cur < 0 or readings[head, R_CAPTURE] >= readings[cur, R_CAPTURE]:
            newest = head
        head += 1
    state[T_HEAD] = head
    if newest >= 0:
        cur = newest
        state[T_CURRENT] = cur
        state[T_USED] += 1.0
    if cur < 0:
        return False, 0.0, 0.0, 0.0, np.inf, True
    d_s = readings[cur, R_DS]
    age = t - readings[cur, R_CAPTURE]
    stale = age > mon[M_STALE]
    t_col = d_s / mon[M_VH]
    rule = int(mon[M_RULE])
    if rule == 2 and not stale:  # paper
        sub = mon[M_TACQ]
    elif rule == 0:  # held
        sub = max(age, mon[M_TACQ] + mon[M_PERIOD])
    else:
        sub = max(age, mon[M_TACQ])
    return True, d_s, t_col, available_stop_time(t_col, mon[M_DT], sub), age, stale
