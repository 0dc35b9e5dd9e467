"""The runner's 1 kHz step as one compiled kernel: the same step, without Python in between.

At 1 kHz the Python loop's cost is its glue: ~10 objects' methods per step, each converting its
arguments for a compiled kernel or a MuJoCo binding (~100 µs a step here, about 4x the work they
wrap). :func:`_run_steps` runs the steps between two camera frames in one call: the human's
timeline rows, ``mj_step1``, the ground truth (footprint, human speed, capped 3D distance), the
separation monitor's timing rule, the braking policy (Eq. 5), the fast controller (Eqs. 7-10
with the inline limits and ``mju_boxQP``), the robot interface (rate limiter, torque loop),
the log row and ``mj_step2``. It calls the very kernels the Python objects call (and MuJoCo's
C functions through :mod:`safety_sim.mjc`), in the same order, so a run is bit-identical to
the Python loop's (``tests/test_compiled_loop.py`` compares every logged column).

Captures stay in Python: the kernel stops after a frame step's physics and ground truth, the
runner captures and pushes the reading, and the kernel resumes with that step's control.

Only the standard configuration has a compiled form (:func:`compiled_form`): torque-mode robot,
the fast controller with the three standard limits, the ``braking_qp`` policy with the constant
braking model, a shuttle or waypoint reference, the inline capture. Anything else (plug-in
limits, other policies, the teleop reference, ideal mode, threaded capture) runs the Python
loop, which stays the reference.
"""

from __future__ import annotations

from itertools import accumulate
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from safety_sim import mjc
from safety_sim.braking import ConstantBrakingModel
from safety_sim.control import kernels as kn
from safety_sim.control.controller import BOUND_TOL_RAD_S
from safety_sim.control.fast import MAX_RESTARTS, FastVelocityQpController
from safety_sim.ground_truth import (
    CLOSING_M_PER_CALL,
    ContactMonitor,
    HumanGroundTruth,
    _candidates_kernel,
    _human_step_kernel,
    _sphere_bounds_kernel,
)
from safety_sim.kernel_cache import refresh_dependent_cache
from safety_sim.policies.braking_qp import BrakingQpPolicy, _brake_bound_kernel
from safety_sim.records import DERIVED_FIELDS, STEP_FIELDS
from safety_sim.robot import _rate_limit_kernel, _torque_kernel
from safety_sim.trajectory import (
    TimeScaledReference,
    advance_into,
    packed_reference,
)

FloatArray = NDArray[np.float64]

# The kernels below inline kernels of these modules: their cache must follow those sources.
refresh_dependent_cache(
    __file__,
    (
        "control/kernels.py",
        "control/fast.py",
        "robot.py",
        "ground_truth.py",
        "trajectory.py",
        "policies/braking_qp.py",
        "mjc.py",
    ),
)

# Columns of a chunk's rows, in order: the StepLog fields (records.STEP_FIELDS) the loop writes;
# the derived ones are filled by the runner's derive_columns when a view asks for them.
ROW_FIELDS: tuple[tuple[str, int], ...] = tuple(
    (name, w) for name, w in STEP_FIELDS.items() if name not in DERIVED_FIELDS
)
_STARTS = list(accumulate((w for _, w in ROW_FIELDS), initial=0))
_OFFSETS = {name: _STARTS[k] for k, (name, _) in enumerate(ROW_FIELDS)}
ROW_WIDTH = _STARTS[-1]
C_T, C_Q, C_QD = _OFFSETS["t_s"], _OFFSETS["q_rad"], _OFFSETS["qd_meas_rad_s"]
C_CMD, C_LO, C_HI = _OFFSETS["qd_cmd_rad_s"], _OFFSETS["qd_lower_rad_s"], _OFFSETS["qd_upper_rad_s"]
C_BOUND, C_DS = _OFFSETS["qd_bound_rad_s"], _OFFSETS["d_sensed_m"]
C_DFP, C_D3 = _OFFSETS["d_footprint_m"], _OFFSETS["d_robot_human_m"]
C_TCOL, C_TAV, C_AGE = _OFFSETS["t_col_s"], _OFFSETS["t_stop_available_s"], _OFFSETS["frame_age_s"]
C_VDES, C_ERR = _OFFSETS["v_des_norm_m_s"], _OFFSETS["tracking_error_m"]
C_EE, C_EED, C_HSPEED = _OFFSETS["ee_pos_m"], _OFFSETS["ee_des_m"], _OFFSETS["human_speed_m_s"]
C_ALPHA, C_US, C_FB = _OFFSETS["alpha"], _OFFSETS["update_us"], _OFFSETS["fallback"]
C_RL, C_CONTACT = _OFFSETS["rate_limited"], _OFFSETS["contact"]

# Event codes of the kernel's event rows (step, code, a, b).
EV_STALE, EV_RECOVERED, EV_FALLBACK, EV_ENTRY, EV_CONTACT = range(5)
# Timing rules (SeparationMonitor.rule).
RULES = {"paper": 0, "conservative": 1, "held": 2}
# Slots of the loop's scalar state ``S`` (float64).
(S_MIN_SEP, S_ENTERED, S_TOUCHED, S_WAS_STALE, S_STALE_SEEN, S_DFP, S_HSPEED, S_D3,
 S_HAVE_PREV, S_SKIP, S_SKIP_MIN, S_MIN_D, S_HEAD, S_CURRENT, S_FRAMES_USED, S_FALLBACKS,
 S_RESTARTS, S_LIMITED, S_SATURATED, N_STATE) = range(20)  # fmt: skip
# Where the kernel's time goes [µs], accumulated in ``T``: the runner's profile sections.
T_HUMAN, T_PHYSICS, T_GROUND_TRUTH, T_POLICY, T_CONTROLLER, T_ROBOT, T_LOG, N_TIMERS = range(8)
TIMER_SECTIONS = (
    "human",
    "physics",
    "ground_truth",
    "safety_policy",
    "controller",
    "robot_interface_and_logging",
    "logging",
)
# Monitor parameters ``M``: v_h, Δt, t_acq, frame period, stale timeout, rule code.
M_VH, M_DT, M_TACQ, M_PERIOD, M_STALE, M_RULE = range(6)


def contact_arrays(contact: ContactMonitor) -> tuple[Any, ...]:
    """What :func:`_capped_distance` and :func:`_exact` read of a ContactMonitor."""
    c, pairs = contact, (np.asarray(p) for p in (contact._pair_h, contact._pair_r, contact._pair_e))
    return (c._hg, c._rg, c._rhr, c._hseg, c._rrad, *pairs, c._fromto, float(c.SKIP_SLACK_M))


def compiled_form(loop: Any, threaded: bool) -> str | None:
    """Why ``loop`` (a :class:`~safety_sim.runner.ClosedLoop`) must run in Python, or None when
    :class:`CompiledSteps` can run it."""
    if not mjc.AVAILABLE:
        return "libmujoco not found for compiled calls"
    if threaded:
        return "threaded capture"
    if loop.sim.robot.mode != "torque":
        return f"robot mode {loop.sim.robot.mode}"
    c = loop.controller
    if type(c) is not FastVelocityQpController or not c._inline:
        return "controller without a compiled form"
    p = loop.policy
    if type(p) is not BrakingQpPolicy or type(p.model) is not ConstantBrakingModel:
        return f"policy {getattr(p, 'name', type(p).__name__)}"
    if not isinstance(c.reference, TimeScaledReference) or packed_reference(c.reference) is None:
        return "reference without a compiled form"
    if type(loop.contact) is not ContactMonitor:
        return "contact monitor"
    return None


class CompiledSteps:
    """The state of a run for :func:`_run_steps`, taken from the Python objects of ``loop`` at
    the start and given back to them by :meth:`sync` (the summary reads them).

    Args:
        loop: the ClosedLoop (after ``sim.reset``).
        timeline: the run's :class:`~safety_sim.human.HumanTimeline`.
        human_truth: the run's :class:`~safety_sim.ground_truth.HumanGroundTruth`.
        n_steps: steps of the run; ``max_frames``: readings it can push.
        near_m, exact_every: the runner's CONTACT_NEAR_M and EXACT_DISTANCE_EVERY.
    """

    def __init__(
        self,
        loop: Any,
        timeline: Any,
        human_truth: HumanGroundTruth,
        n_steps: int,
        max_frames: int,
        near_m: float,
        exact_every: int,
    ) -> None:
        self.loop, self.timeline, self.human_truth = loop, timeline, human_truth
        sim, model = loop.sim, loop.scene.model
        data = sim.data
        self.data, self.model = data, model
        self.near_m, self.exact_every = near_m, exact_every
        robot, c, mon, policy = sim.robot, loop.controller, loop.monitor, loop.policy
        contact = loop.contact
        ids = [sim._mocap_ids[n] for n in timeline.names]
        self._sim = (
            model._address,
            data._address,
            float(loop.dt_s),
            data.mocap_pos,
            data.mocap_quat,
            np.asarray(ids, dtype=np.int64),
            data.qpos,
            data.qvel,
            np.ascontiguousarray(robot.qpos_adr, dtype=np.int64),
            robot._dof,
        )
        self._gt = (
            data.geom_xpos,
            data.geom_xmat,
            model.geom_size,
            human_truth.geoms,
            human_truth._centre,
            float(human_truth.circle.radius_m),
            human_truth._prev_ends,
            human_truth._prev_mat,
        )
        self._contact = contact_arrays(contact)
        rule = RULES[mon.rule]
        self._mon_params = np.array(
            [mon.v_h_m_s, mon.dt_s, mon.t_acq_s, mon.frame_period_s, mon.stale_timeout_s, rule]
        )
        self.readings: list[Any] = []  # pushed, in order; kernel rows of the same index
        self._readings = np.zeros((max(max_frames, 1), 3))  # t_usable, t_capture, d_s
        lim = policy.model.limits
        self._policy = (
            np.stack(
                [2.0 * lim.t_slope_s, 2.5 * lim.t_slope_s, lim.qdd_max_rad_s2, lim.qd_max_rad_s]
            ),
            bool(policy.lag_compensation),
        )
        ref = c.reference
        self._packed = packed_reference(ref)
        self._ref_state = ref.state_array()
        self._peek_twist = np.array(ref.peek().twist, dtype=float)
        self._quat_des = np.array(ref.peek().rot.wxyz, dtype=float)
        mode = kn.MODULATE if c.modulate else kn.FULL_SPEED
        self._ctrl = (
            int(c.site_id),
            data.site_xpos,
            data.site_xmat,
            c._jac,
            c._JJ,
            c._P,
            c._R,
            c._W,
            c._K,
            c.dof_adr,
            mode,
            np.ascontiguousarray(c.limits.qdd_max_rad_s2, dtype=float),
        )
        self._last_cmd = np.array(c.last_cmd_rad_s, dtype=float)
        rl = robot.rate_limiter
        dt = rl.dt_s
        self._rl_qd = np.array(rl.qd_rad_s, dtype=float)
        self._rl_qdd = np.array(rl.qdd_rad_s2, dtype=float)
        self._robot = (
            rl._lim3,
            float(dt),
            (1.5 * dt) ** 2,  # Python's pow, as RateLimiter.step passes it
            float(robot.kv_per_s),
            robot._nv_vec,
            robot._nv_res,
            data.qfrc_bias,
            robot.tau_max_nm,
            robot._act,
            data.ctrl,
        )
        self._robot_out = np.zeros((3, robot.limits.n))  # qd_cmd, qd_ref, tau of the last step
        S = np.zeros(N_STATE)
        S[S_MIN_SEP] = np.inf
        S[S_WAS_STALE] = 1.0  # the bring-up before the first frame is not a stale event
        S[S_HAVE_PREV] = float(human_truth._have_prev)
        S[S_SKIP], S[S_SKIP_MIN] = float(contact._skip), float(contact._skip_min)
        S[S_MIN_D] = contact.min_distance_m
        S[S_CURRENT] = -1.0
        self.state = S
        self._clock = np.zeros(2, dtype=np.int64)
        self.timers_us = np.zeros(N_TIMERS)  # per TIMER_SECTIONS, over the run so far [µs]
        self.chunk_rows = np.zeros((0, ROW_WIDTH))
        self.events = np.zeros((0, 4))

    def push(self, reading: Any) -> None:
        """A usable reading (not dropped), as ``SeparationMonitor.push``."""
        k = len(self.readings)
        if k == len(self._readings):
            self._readings = np.concatenate([self._readings, np.zeros_like(self._readings)])
        self._readings[k] = (reading.t_usable_s, reading.t_capture_s, reading.distance_m)
        self.readings.append(reading)

    def run(self, i0: int, i1: int, start_b: bool, end_a: bool) -> int:
        """Steps i0..i1 (part B only of i0 when ``start_b``; part A only of i1 when ``end_a``,
        else up to i1 - 1); their rows and events go to ``chunk_rows`` and ``events``.
        Returns the number of complete steps (rows)."""
        if i1 < i0 or (start_b and end_a and i1 == i0):
            raise ValueError(f"CompiledSteps.run({i0}, {i1}, {start_b}, {end_a}): no such chunk")
        last = i1 if end_a else i1 - 1
        blocks, same = self.timeline.window(i0, last)
        n_rows = last - i0 + 1 - (1 if end_a else 0)
        rows = np.empty((max(n_rows, 0), ROW_WIDTH))
        events = np.empty((2 * (last - i0 + 1) + 4, 4))
        n_ev = _run_steps(
            i0, i1, start_b, end_a, blocks, same, self._sim, self._gt, self._contact,
            self.near_m, self.exact_every, self._mon_params, self._readings,
            len(self.readings), self._policy, self._packed, self._ref_state, self._peek_twist,
            self._quat_des, self._ctrl, self._last_cmd, self._rl_qd, self._rl_qdd,
            self._robot, self._robot_out, self.state, rows, events, self._clock, self.timers_us,
        )  # fmt: skip
        self.chunk_rows, self.events = rows, events[:n_ev]
        return n_rows

    def sync(self) -> None:
        """Give the kernel's state back to the Python objects (what the summary and a later
        Python step read)."""
        loop, S = self.loop, self.state
        robot, c, mon = loop.sim.robot, loop.controller, loop.monitor
        rl = robot.rate_limiter
        rl.qd_rad_s, rl.qdd_rad_s2 = self._rl_qd.copy(), self._rl_qdd.copy()
        rl.limited_count += int(S[S_LIMITED])
        robot.torque_saturated_count += int(S[S_SATURATED])
        robot.qd_cmd_rad_s = self._robot_out[0].copy()
        robot.qd_ref_rad_s = self._robot_out[1].copy()
        robot.tau_nm = self._robot_out[2].copy()
        S[S_LIMITED] = S[S_SATURATED] = 0.0
        c.last_cmd_rad_s = self._last_cmd.copy()
        c.fallbacks += int(S[S_FALLBACKS])
        c.restarts += int(S[S_RESTARTS])
        S[S_FALLBACKS] = S[S_RESTARTS] = 0.0
        c.reference.load_state(self._ref_state)
        loop.contact._skip, loop.contact._skip_min = int(S[S_SKIP]), int(S[S_SKIP_MIN])
        loop.contact.min_distance_m = float(S[S_MIN_D])
        self.human_truth._have_prev = bool(S[S_HAVE_PREV])
        cur = int(S[S_CURRENT])
        head = int(S[S_HEAD])
        mon.current = self.readings[cur] if cur >= 0 else mon.current
        mon.frames_used += int(S[S_FRAMES_USED])
        S[S_FRAMES_USED] = 0.0
        mon._pending.clear()
        mon._pending.extend(self.readings[head:])
        loop.sim._last_poses = None

    @property
    def min_sep_m(self) -> float:
        return float(self.state[S_MIN_SEP])

    def columns(self) -> dict[str, FloatArray]:
        """The last chunk's rows as StepLog columns (views)."""
        rows = self.chunk_rows
        out = {}
        for name, w in ROW_FIELDS:
            o = _OFFSETS[name]
            out[name] = rows[:, o] if w == 1 else rows[:, o : o + w]
        return out


@njit(cache=True)
def _now_us(buf: NDArray[np.int64]) -> float:
    mjc.clock_gettime(mjc.CLOCK_MONOTONIC, mjc.ptr(buf.ctypes.data))  # type: ignore[call-overload, call-arg]
    return buf[0] * 1e6 + buf[1] * 1e-3


@njit(cache=True)
def _capped_distance(m, d, xpos, xmat, contact, S, cap_m):  # type: ignore[no-untyped-def]
    """ContactMonitor.capped_distance (CLOSING_M_PER_CALL), its skip counters and minimum in S."""
    low = S[S_MIN_D]
    need_cap, need_min = S[S_SKIP] <= 0.0, S[S_SKIP_MIN] <= 0.0
    if not need_cap:
        S[S_SKIP] -= 1.0
        need_min = need_min and low > cap_m
    if not need_min and S[S_SKIP_MIN] > 0.0:
        S[S_SKIP_MIN] -= 1.0
    if not (need_cap or need_min):
        return cap_m
    lb, bound = _sphere_bounds_kernel(xpos, contact[0], contact[1], contact[2])
    limit = ((low if low > cap_m else cap_m) if need_min else cap_m) if need_cap else low
    if bound < limit:
        bound = _exact(m, d, xpos, xmat, contact, lb, limit)
        if need_min:
            S[S_MIN_D] = bound if bound < low else low  # Python's min(low, bound)
    if need_cap and bound >= cap_m:
        S[S_SKIP] = float(int((bound - cap_m) / CLOSING_M_PER_CALL))
    if need_min and bound >= S[S_MIN_D]:
        S[S_SKIP_MIN] = float(int((bound - S[S_MIN_D]) / CLOSING_M_PER_CALL))
    return cap_m if (not need_cap or cap_m < bound) else bound  # min(bound, cap_m) if need_cap


@njit(cache=True)
def _exact(m, d, xpos, xmat, contact, lb, cap_m):  # type: ignore[no-untyped-def]
    """ContactMonitor._exact: mj_geomDistance − margin over the candidates, nearest first."""
    hg, rg, _, hseg, rrad, pair_h, pair_r, pair_e, fromto, slack = contact
    cand, tight = _candidates_kernel(xpos, xmat, hg, rg, hseg, rrad, lb, cap_m)
    best = cap_m
    for k in range(len(cand)):
        if tight[k] >= best + slack:
            break
        p = cand[k]
        e = pair_e[p]
        dist = mjc.mj_geomDistance(
            mjc.ptr(m), mjc.ptr(d), pair_h[p], pair_r[p], best + e, mjc.ptr(fromto.ctypes.data)
        )
        if dist < best + e:  # else dist = distmax: not nearer
            dist -= e
            best = dist if dist < best else best  # Python's min(best, d - e)
    return best


@njit(cache=True)
def _fallback_command(last_cmd, lower, upper, qdd_max, dt, out):  # type: ignore[no-untyped-def]
    """controller.fallback_command with numpy's operations (sign, maximum, where, clip)."""
    for i in range(len(out)):
        x = last_cmd[i]
        a = abs(x) - qdd_max[i] * dt
        a = a if (a >= 0.0 or a != a) else 0.0
        s = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else (0.0 if x == 0.0 else x))
        stop = s * a
        lo = -np.inf if lower[i] != lower[i] else min(lower[i], 0.0)
        hi = np.inf if upper[i] != upper[i] else max(upper[i], 0.0)
        v = stop if (stop >= lo or stop != stop) else lo
        v = v if (v <= hi or v != v) else hi
        out[i] = v


@njit(cache=True)
def _run_steps(  # type: ignore[no-untyped-def]
    i0, i1, start_b, end_a, blocks, same, sim, gt, contact, near_m, exact_every, mon,
    readings, n_readings, policy, packed, ref_state, peek_twist, quat_des, ctrl, last_cmd,
    rl_qd, rl_qdd, robot, robot_out, S, rows, events, clock, T,
):  # fmt: skip
    """The runner's step for i0..i1 (see :meth:`CompiledSteps.run`); returns the number of
    event rows written."""
    m, d, dt, mocap_pos, mocap_quat, mocap_rows, qpos, qvel, qpos_adr, dof = sim
    xpos, xmat, gsize, hgeoms, centre, circle_r, prev_ends, prev_mat = gt
    W = ctrl[7]
    lim3, rdt, h2, kv, nv_vec, nv_res, bias, tau_max, act, data_ctrl = robot
    consts, lag = policy
    n = len(dof)
    nb = mocap_rows.shape[0]
    n_ev = 0
    pos_des = np.empty(3)
    twist = np.empty(6)
    bound = np.empty(n)
    q = np.empty(n)
    qd = np.empty(n)
    last = i1 if end_a else i1 - 1
    for i in range(i0, last + 1):
        t = i * dt
        if not (start_b and i == i0):
            # ---- part A: the human, mj_step1, the ground truth
            c0 = _now_us(clock)
            k = i - i0
            if not same[k]:
                for b in range(nb):
                    r = mocap_rows[b]
                    for c in range(3):
                        mocap_pos[r, c] = blocks[k, b, c]
                    for c in range(4):
                        mocap_quat[r, c] = blocks[k, b, 3 + c]
            c1 = _now_us(clock)
            mjc.mj_step1(mjc.ptr(m), mjc.ptr(d))
            c2 = _now_us(clock)
            d_fp, h_speed = _human_step_kernel(
                xpos, xmat, gsize, hgeoms, centre, circle_r, prev_ends, prev_mat,
                S[S_HAVE_PREV] > 0.0, dt,
            )  # fmt: skip
            S[S_HAVE_PREV] = 1.0
            d3 = _capped_distance(m, d, xpos, xmat, contact, S, near_m)
            if i % exact_every == 0 and d3 >= near_m:
                # ContactMonitor.distance: min(cap, the distance now, the minimum so far)
                cap = min(min(S[S_MIN_SEP], 10.0), S[S_MIN_D])
                lb, _ = _sphere_bounds_kernel(xpos, contact[0], contact[1], contact[2])
                d_far = _exact(m, d, xpos, xmat, contact, lb, cap)
                S[S_MIN_SEP] = min(S[S_MIN_SEP], d_far)
                v = float(int((d_far - near_m) / CLOSING_M_PER_CALL))  # note_lower_bound
                S[S_SKIP] = v if v > S[S_SKIP] else S[S_SKIP]
                v = float(int((d_far - S[S_MIN_D]) / CLOSING_M_PER_CALL))
                S[S_SKIP_MIN] = v if v > S[S_SKIP_MIN] else S[S_SKIP_MIN]
            if d3 < near_m:
                S[S_MIN_SEP] = min(S[S_MIN_SEP], d3)
            S[S_DFP], S[S_HSPEED], S[S_D3] = d_fp, h_speed, d3
            c3 = _now_us(clock)
            T[T_HUMAN] += c1 - c0
            T[T_PHYSICS] += c2 - c1
            T[T_GROUND_TRUTH] += c3 - c2
            if end_a and i == i1:
                break
        d_fp, h_speed, d3 = S[S_DFP], S[S_HSPEED], S[S_D3]
        in_contact = d3 <= 0.0
        # ---- the separation monitor (SeparationMonitor.state)
        c4 = _now_us(clock)
        head = int(S[S_HEAD])
        newest = -1
        cur = int(S[S_CURRENT])
        while head < n_readings and readings[head, 0] <= t + 1e-12:
            if cur < 0 or readings[head, 1] >= readings[cur, 1]:
                newest = head
            head += 1
        S[S_HEAD] = head
        if newest >= 0:
            cur = newest
            S[S_CURRENT] = cur
            S[S_FRAMES_USED] += 1.0
        have = cur >= 0
        if not have:
            d_s, t_col, t_avail, age, stale = 0.0, 0.0, 0.0, np.inf, True
        else:
            d_s = readings[cur, 2]
            age = t - readings[cur, 1]
            stale = age > mon[M_STALE]
            t_col = d_s / mon[M_VH]
            rule = int(mon[M_RULE])
            if rule == 0 and not stale:
                sub = mon[M_TACQ]
            elif rule == 2:
                hold_age = mon[M_TACQ] + mon[M_PERIOD]
                sub = hold_age if hold_age > age else age  # Python's max(age, ...)
            else:
                sub = mon[M_TACQ] if mon[M_TACQ] > age else age
            x = t_col - mon[M_DT] - sub
            t_avail = x if x > 0.0 else 0.0  # available_stop_time: max(0.0, x)
        was_stale = S[S_WAS_STALE] > 0.0
        if stale != was_stale:
            if stale or S[S_STALE_SEEN] > 0.0:
                events[n_ev, 0], events[n_ev, 1] = i, EV_STALE if stale else EV_RECOVERED
                events[n_ev, 2], events[n_ev, 3] = age, 0.0
                n_ev += 1
                if stale:
                    S[S_STALE_SEEN] = 1.0
            S[S_WAS_STALE] = 1.0 if stale else 0.0
        for j in range(n):
            q[j] = qpos[qpos_adr[j]]
            qd[j] = qvel[dof[j]]
        # ---- the policy (BrakingQpPolicy) and the controller (FastVelocityQpController)
        if have:
            b = _brake_bound_kernel(t_avail, lag, consts)
            for j in range(n):
                bound[j] = b[j]
        else:
            bound[:] = 0.0
        c5 = _now_us(clock)
        T[T_POLICY] += c5 - c4
        cmd, lower, upper, alpha, err_m, fallback, rank, restarts, update_us = _control_step(
            m, d, dt, ctrl, packed, ref_state, peek_twist, quat_des, pos_des, twist,
            q, qd, bound, have, last_cmd, clock,
        )  # fmt: skip
        S[S_RESTARTS] += restarts
        if fallback:
            S[S_FALLBACKS] += 1.0
        # ---- the robot interface (FrankaVelocityInterface.apply, torque mode)
        c6 = _now_us(clock)
        T[T_CONTROLLER] += c6 - c5
        v, a, limited = _rate_limit_kernel(cmd, rl_qd, rl_qdd, lim3, rdt, h2, kv, qvel, dof, nv_vec)
        if limited:
            S[S_LIMITED] += 1.0
        for j in range(n):
            rl_qd[j], rl_qdd[j] = v[j], a[j]
        mjc.mj_mulM(
            mjc.ptr(m), mjc.ptr(d), mjc.ptr(nv_res.ctypes.data), mjc.ptr(nv_vec.ctypes.data)
        )
        tau, saturated = _torque_kernel(nv_res, bias, dof, tau_max, act, data_ctrl)
        if saturated:
            S[S_SATURATED] += 1.0
        for j in range(n):
            robot_out[0, j], robot_out[1, j], robot_out[2, j] = cmd[j], v[j], tau[j]
        # ---- events, in the Python loop's order
        c7 = _now_us(clock)
        T[T_ROBOT] += c7 - c6
        if fallback:
            events[n_ev, 0], events[n_ev, 1] = i, EV_FALLBACK
            events[n_ev, 2], events[n_ev, 3] = rank, restarts
            n_ev += 1
        if d_fp <= 0.0 and S[S_ENTERED] == 0.0:
            S[S_ENTERED] = 1.0
            events[n_ev, 0], events[n_ev, 1] = i, EV_ENTRY
            events[n_ev, 2], events[n_ev, 3] = np.max(np.abs(qd)), 0.0
            n_ev += 1
        if in_contact and S[S_TOUCHED] == 0.0:
            S[S_TOUCHED] = 1.0
            events[n_ev, 0], events[n_ev, 1] = i, EV_CONTACT
            events[n_ev, 2], events[n_ev, 3] = np.max(np.abs(qd)), 0.0
            n_ev += 1
        # ---- the log row
        out = rows[i - i0]  # step i0 is row 0 whether or not its part A ran earlier
        out[C_T] = t
        for j in range(n):
            out[C_Q + j] = q[j]
            out[C_QD + j] = qd[j]
            out[C_CMD + j] = cmd[j]
            out[C_LO + j] = lower[j]
            out[C_HI + j] = upper[j]
            out[C_BOUND + j] = bound[j]
        out[C_DS], out[C_DFP], out[C_D3] = d_s, d_fp, d3
        out[C_TCOL], out[C_TAV], out[C_AGE] = t_col, t_avail, age
        out[C_VDES] = W[kn.NORMS, kn.V_DES_NORM]
        out[C_ERR] = err_m
        for r in range(3):
            out[C_EE + r] = W[kn.EE_POS, r]
            out[C_EED + r] = pos_des[r]
        out[C_HSPEED], out[C_ALPHA], out[C_US] = h_speed, alpha, update_us
        out[C_FB] = 1.0 if fallback else 0.0
        out[C_RL] = 1.0 if limited else 0.0
        out[C_CONTACT] = 1.0 if in_contact else 0.0
        c8 = _now_us(clock)
        mjc.mj_step2(mjc.ptr(m), mjc.ptr(d))
        T[T_LOG] += c8 - c7
        T[T_PHYSICS] += _now_us(clock) - c8
    return n_ev


@njit(cache=True)
def _control_step(  # type: ignore[no-untyped-def]
    m, d, dt, ctrl, packed, ref_state, peek_twist, quat_des, pos_des, twist, q, qd,
    bound, have, last_cmd, clock,
):  # fmt: skip
    """FastVelocityQpController.update with the standard limits inline: the Jacobian, the time
    scaling α, the reference advanced by α·Δt, Eqs. (7)-(10) by mju_boxQP with the optimality
    check, the braking-stop fallback. Returns (command, lower, upper [rad/s] (n,), α, tracking
    error [m], fallback, rank, restarts, the update's time [µs]); ``pos_des``/``twist`` get the
    reference, ``last_cmd`` the command."""
    site, site_xpos, site_xmat, jac, JJ, P, R, W, K, cdof, mode, qdd_max = ctrl
    n = len(q)
    t0 = _now_us(clock)
    mjc.mj_jacSite(
        mjc.ptr(m), mjc.ptr(d), mjc.ptr(jac[0:3].ctypes.data), mjc.ptr(jac[3:6].ctypes.data), site
    )
    alpha = kn.jacobian_and_scaling(jac, cdof, peek_twist, bound, JJ, mode if have else kn.HOLD)
    advance_into(packed, ref_state, alpha, dt, pos_des, twist, peek_twist)  # and next peek()
    err_m = kn.qp_setup(
        JJ, site_xpos, site_xmat, site, pos_des, quat_des, twist, q, qd, bound, last_cmd,
        K, P, W, True,
    )  # fmt: skip
    rank, restarts = _solve_eq10(W, P, R, n)
    dev = W[kn.NORMS, kn.OUT_OF_BOX] if rank >= 0 else np.inf
    fallback = not (rank >= 0 and dev <= BOUND_TOL_RAD_S)
    cmd = W[kn.CMD, :n].copy()
    lower, upper = W[kn.LO, :n].copy(), W[kn.HI, :n].copy()
    if fallback:
        _fallback_command(last_cmd, lower, upper, qdd_max, dt, cmd)
    for j in range(n):
        last_cmd[j] = cmd[j]
    return cmd, lower, upper, alpha, err_m, fallback, rank, restarts, _now_us(clock) - t0


@njit(cache=True)
def _update_once(  # type: ignore[no-untyped-def]
    m, d, dt, ctrl, packed, ref_state, peek_twist, quat_des, q, qd, bound, last_cmd, clock,
):  # fmt: skip
    """One :func:`_control_step` from Python (the bench): the command and the update's time [µs],
    timed inside the kernel as the compiled loop times it."""
    pos, twist = np.empty(3), np.empty(6)
    out = _control_step(
        m, d, dt, ctrl, packed, ref_state, peek_twist, quat_des, pos, twist, q, qd,
        bound, True, last_cmd, clock,
    )  # fmt: skip
    return out[0], out[8]


class CompiledUpdate:
    """The compiled loop's controller update for one state at a time (the bench's figure a):
    ``update(data, q, qd, bound)`` advances ``controller``'s reference and last command as
    ``FastVelocityQpController.update`` does and returns (command [rad/s] (n,), time [µs])."""

    def __init__(self, controller: FastVelocityQpController) -> None:
        c = controller
        model = c.model
        self.controller, self.model = c, model
        mode = kn.MODULATE if c.modulate else kn.FULL_SPEED
        self._packed = packed_reference(c.reference)
        self._quat = np.array(c.reference.peek().rot.wxyz, dtype=float)
        self._clock = np.zeros(2, dtype=np.int64)
        self._mode, self._qdd = mode, np.ascontiguousarray(c.limits.qdd_max_rad_s2, dtype=float)

    def update(self, data: Any, q: FloatArray, qd: FloatArray, bound: FloatArray, dt_s: float):
        c = self.controller
        ctrl = (
            int(c.site_id), data.site_xpos, data.site_xmat, c._jac, c._JJ, c._P, c._R, c._W,
            c._K, c.dof_adr, self._mode, self._qdd,
        )  # fmt: skip
        state = c.reference.state_array()
        peek = np.array(c.reference.peek().twist, dtype=float)
        last = np.array(c.last_cmd_rad_s, dtype=float)
        cmd, us = _update_once(
            self.model._address, data._address, float(dt_s), ctrl, self._packed, state, peek,
            self._quat, np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(qd, dtype=float),
            np.ascontiguousarray(bound, dtype=float), last, self._clock,
        )  # fmt: skip
        c.reference.load_state(state)
        c.last_cmd_rad_s = last
        return cmd, us


@njit(cache=True)
def _solve_eq10(W, P, R, n):  # type: ignore[no-untyped-def]
    """fast.solve_eq10 with mju_boxQP called directly (the same C function, the same order)."""
    p = mjc.ptr
    x, c = W[kn.X, :n], W[kn.C, :n]
    lo, hi = W[kn.LO, :n], W[kn.HI_QP, :n]
    args = (p(x.ctypes.data), p(R.ctypes.data), p(0), p(P.ctypes.data), p(c.ctypes.data))
    rank = mjc.mju_boxQP(args[0], args[1], args[2], args[3], args[4], n,
                         p(lo.ctypes.data), p(hi.ctypes.data))  # fmt: skip
    restarts = 0
    while rank >= 0:
        residual = kn.check_answer(P, W, n)
        if residual <= kn.KKT_TOL:
            break
        if residual == np.inf:
            return -1, restarts
        if restarts == MAX_RESTARTS:
            return (rank if residual <= kn.KKT_ACCEPT else -1), restarts
        rank = mjc.mju_boxQP(args[0], args[1], args[2], args[3], args[4], n,
                             p(lo.ctypes.data), p(hi.ctypes.data))  # fmt: skip
        restarts += 1
    return rank, restarts
