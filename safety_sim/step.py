"""The 1 kHz step, written once: human, physics, ground truth, frame timing, policy, controller,
robot interface, events and the log row, as one compiled kernel over explicit state.

Each piece is a function of the module that owns its concept, called here in order:

=====================  =====================================  =================================
piece                  function                               state (owner)
=====================  =====================================  =================================
human pose             the timeline's rows → mocap            ``HumanTimeline`` (precomputed)
physics                ``mj_step1`` / ``mj_step2``            ``MjData``
ground truth           ``ground_truth.human_step``,           ``HumanGroundTruth`` arrays,
                       ``capped_distance_kernel``             ``Step.contact`` (skips, minimum)
frame timing (Eq. 4)   ``timing.frame_state``                 ``FrameTiming`` (readings, head)
braking model (Eq. 5)  plug-in (``plugins.BRAKING_MODELS``)   the plug-in's ``state``
safety policy          plug-in (``plugins.POLICIES``)         the plug-in's ``state``
controller (7-10)      ``control.controller.control_step``    ``Step.last_cmd``; reference
reference trajectory   plug-in (``plugins.REFERENCES``)       the plug-in's ``state`` (τ, ...)
robot interface        ``robot.rate_limit_kernel``, mulM,     ``RateLimiter`` arrays
                       ``robot.torque_kernel``
events, log row        here                                   ``Step.scalars``, the rows
=====================  =====================================  =================================

Plug-ins are C function pointers (:mod:`safety_sim.plugins`): compiled ones run at full speed,
plain-Python ones through a ctypes callback, in the same kernel. Captures stay in Python at the
frame rate: :meth:`Step.run` stops after a frame step's physics and ground truth (part A), the
runner captures and pushes the reading, and the next call resumes with that step's control
(part B). (Why not on a second thread beside the step: docs/performance.md.)
"""

from __future__ import annotations

from dataclasses import replace
from itertools import accumulate
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from safety_sim import ground_truth as truth
from safety_sim import mjc
from safety_sim.braking import BR_Q, BR_QD, available_stop_time
from safety_sim.control import kernels as kn
from safety_sim.control.controller import N_REF_OUT, REF_NOMINAL, control_step
from safety_sim.plugins import StepFunction, call_step_function
from safety_sim.policies import base as pb
from safety_sim.records import DERIVED_FIELDS, STEP_FIELDS, EventKind
from safety_sim.robot import rate_limit_kernel, torque_kernel
from safety_sim.timing import M_DT, M_TACQ, frame_state

FloatArray = NDArray[np.float64]

# Columns of a chunk's rows, in order: the StepLog fields the step writes.
ROW_FIELDS: tuple[tuple[str, int], ...] = tuple(
    (name, w) for name, w in STEP_FIELDS.items() if name not in DERIVED_FIELDS
)
_STARTS = list(accumulate((w for _, w in ROW_FIELDS), initial=0))
_OFFSETS = {name: _STARTS[k] for k, (name, _) in enumerate(ROW_FIELDS)}
ROW_WIDTH = _STARTS[-1]
C_T, C_Q, C_QD = _OFFSETS["t_s"], _OFFSETS["q_rad"], _OFFSETS["qd_meas_rad_s"]
C_CMD, C_LO, C_HI = _OFFSETS["qd_cmd_rad_s"], _OFFSETS["qd_lower_rad_s"], _OFFSETS["qd_upper_rad_s"]
C_BRAKE, C_BOUND = _OFFSETS["qd_brake_rad_s"], _OFFSETS["qd_bound_rad_s"]
C_DS, C_DFP, C_D3 = _OFFSETS["d_sensed_m"], _OFFSETS["d_footprint_m"], _OFFSETS["d_robot_human_m"]
C_TCOL, C_TAV, C_AGE = _OFFSETS["t_col_s"], _OFFSETS["t_stop_available_s"], _OFFSETS["frame_age_s"]
C_VDES, C_ERR = _OFFSETS["v_des_norm_m_s"], _OFFSETS["tracking_error_m"]
C_EE, C_EED, C_HSPEED = _OFFSETS["ee_pos_m"], _OFFSETS["ee_des_m"], _OFFSETS["human_speed_m_s"]
C_ALPHA, C_US, C_FB = _OFFSETS["alpha"], _OFFSETS["update_us"], _OFFSETS["fallback"]
C_RL, C_CONTACT = _OFFSETS["rate_limited"], _OFFSETS["contact"]

# Slots of the step's scalar state.
(S_MIN_SEP, S_ENTERED, S_TOUCHED, S_WAS_STALE, S_STALE_SEEN, S_DFP, S_HSPEED, S_D3,
 S_FALLBACKS, S_RESTARTS, S_LIMITED, S_SATURATED, S_EE_SPEED, S_FAILED,
 N_SCALARS) = range(15)  # fmt: skip
# Which plug-in failed (S_FAILED): none, the policy, the braking model, the reference.
FAILED = ("", "policy", "braking model", "reference")
# Where the kernel's time goes [µs]: the runner's profile sections.
TIMER_SECTIONS = ("human", "physics", "ground_truth", "safety_policy", "controller",
                  "robot_interface_and_logging", "logging")  # fmt: skip
T_HUMAN, T_PHYSICS, T_GROUND_TRUTH, T_POLICY, T_CONTROLLER, T_ROBOT, T_LOG = range(7)
# The events' codes in the kernel (numba takes the Enum's values as plain integers).
EV_STALE, EV_RECOVERED = int(EventKind.STALE_SENSOR), int(EventKind.SENSOR_RECOVERED)
EV_FALLBACK, EV_ENTRY = int(EventKind.QP_FALLBACK), int(EventKind.WORKSPACE_ENTRY)
EV_CONTACT = int(EventKind.CONTACT)
CONTACT_NEAR_M = 0.05  # exact 3D distance per step below this (contact is d <= 0)
EXACT_DISTANCE_EVERY = 20  # steps between uncapped 3D distance evaluations


def _fn(f: StepFunction) -> tuple[Any, FloatArray, FloatArray]:
    return f.pointer, f.params, f.state


class Step:
    """The state of one run and :meth:`run`, which advances it.

    Args:
        sim: the :class:`~safety_sim.sim.Simulation` (after ``reset``).
        timeline: the run's :class:`~safety_sim.human.HumanTimeline`; ``human_truth`` its
            :class:`~safety_sim.ground_truth.HumanGroundTruth`; ``contact`` the
            :class:`~safety_sim.ground_truth.ContactMonitor`.
        timing: the :class:`~safety_sim.timing.FrameTiming` readings are pushed to.
        policy, brake, task: the plug-ins (``policies.base.Policy``, a braking
            :class:`StepFunction`, a ``trajectory.Task``); ``controller`` the QpController.
    """

    def __init__(self, sim: Any, timeline: Any, human_truth: Any, contact: Any, timing: Any,
                 policy: Any, brake: StepFunction, task: Any, controller: Any) -> None:  # fmt: skip
        model, data, robot = sim.model, sim.data, sim.robot
        n = robot.limits.n
        self.model, self.data, self.timeline, self.timing = model, data, timeline, timing
        self.plugins = (policy.function, brake, task.function)
        ids = [sim.mocap_id(name) for name in timeline.names]
        self._sim = (model._address, data._address, float(sim.dt_s), data.mocap_pos,
                     data.mocap_quat, np.asarray(ids, dtype=np.int64), data.qpos, data.qvel,
                     np.ascontiguousarray(robot.qpos_adr, dtype=np.int64), robot.dof)  # fmt: skip
        self._gt = human_truth.arrays(data)
        self._contact = contact.arrays()
        self.contact = np.array([0.0, 0.0, truth.FAR_M])  # ground_truth's C_* slots
        self._lead = np.ascontiguousarray(policy.brake_lead_s, dtype=float)
        self._policy_in = np.zeros(pb.N_INPUTS)
        self._brake_io = np.zeros(4 * n)  # inputs (t, q, q̇) and output, n each
        self._ref_io = np.zeros(2 + N_REF_OUT)
        # the reference's nominal twist at its first τ: an advance by α = 0 on a copy of its state
        peek = replace(task.function, state=task.function.state.copy())
        out = call_step_function(peek, [0.0, float(sim.dt_s)], N_REF_OUT)
        self._ref_io[2 + REF_NOMINAL :] = out[REF_NOMINAL:]
        self._quat_des = np.ascontiguousarray(task.quat_wxyz, dtype=float)
        self._ctrl = controller.arrays(data)
        self.last_cmd = np.zeros(n)
        self._robot = robot.arrays(data)
        self._robot_out = np.zeros((3, n))  # qd_cmd, qd_ref, tau of the last step
        S = np.zeros(N_SCALARS)
        S[S_MIN_SEP] = np.inf
        S[S_WAS_STALE] = 1.0  # the bring-up before the first frame is not a stale event
        self.scalars = S
        self._clock = np.zeros(2, dtype=np.int64)
        self.timers_us = np.zeros(len(TIMER_SECTIONS))  # over the run so far [µs]
        self.chunk_rows = np.zeros((0, ROW_WIDTH))
        self.events = np.zeros((0, 4))

    def run(self, i0: int, i1: int, start_b: bool, end_a: bool) -> int:
        """Steps i0..i1 (part B only of i0 when ``start_b``; part A only of i1 when ``end_a``,
        else up to i1 − 1); their rows and events go to ``chunk_rows`` and ``events``. Returns
        the number of complete steps (rows). A failing plug-in raises RuntimeError with the
        plug-in's own exception as its cause (the rows before it are kept)."""
        if i1 < i0 or (start_b and end_a and i1 == i0):
            raise ValueError(f"Step.run({i0}, {i1}, {start_b}, {end_a}): no such chunk")
        last = i1 if end_a else i1 - 1
        blocks, same = self.timeline.window(i0, last)
        n_rows = last - i0 + 1 - (1 if end_a else 0)
        rows = np.empty((max(n_rows, 0), ROW_WIDTH))
        events = np.empty((2 * (last - i0 + 1) + 4, 4))
        tm = self.timing
        pol, brake, ref = (_fn(f) for f in self.plugins)
        n_ev, done = run_steps(
            i0, i1, start_b, end_a, blocks, same, self._sim, self._gt, self._contact,
            self.contact, (tm.params, tm.readings, tm.n, tm.state), pol, self._lead,
            self._policy_in, brake, self._brake_io, self._ctrl, ref, self._ref_io,
            self._quat_des, self.last_cmd, self._robot, self._robot_out, self.scalars, rows,
            events, self._clock, self.timers_us,
        )  # fmt: skip
        self.chunk_rows, self.events = rows[:done], events[:n_ev]
        failed = int(self.scalars[S_FAILED])
        if failed:
            f = self.plugins[failed - 1]
            cause = f.error[-1] if f.error else None
            msg = f"{FAILED[failed]} plug-in {f.name!r} failed"
            raise RuntimeError(msg + (f": {cause!r}" if cause else "")) from cause
        return n_rows

    @property
    def min_sep_m(self) -> float:
        """The exact minimum human-robot distance over the run so far [m]."""
        return float(min(self.scalars[S_MIN_SEP], self.contact[truth.C_MIN]))

    def columns(self) -> dict[str, FloatArray]:
        """The last chunk's rows as StepLog columns (views)."""
        rows, out = self.chunk_rows, {}
        for name, w in ROW_FIELDS:
            o = _OFFSETS[name]
            out[name] = rows[:, o] if w == 1 else rows[:, o : o + w]
        return out


@njit(cache=True)
def _event(events, n_ev, i, code, a, b):  # type: ignore[no-untyped-def]
    events[n_ev, 0], events[n_ev, 1], events[n_ev, 2], events[n_ev, 3] = i, code, a, b
    return n_ev + 1


@njit(cache=True)
def _part_a(i, k, blocks, same, sim, gt, contact, cstate, S, near_m, exact_every, clock, T):  # type: ignore[no-untyped-def]
    """The human's pose, mj_step1 and the ground truth of step i (row k of the window)."""
    m, d, dt, mocap_pos, mocap_quat, mocap_rows, _, _, _, _ = sim
    xpos, xmat = gt[0], gt[1]
    c0 = mjc.now_us(clock)
    if not same[k]:
        for b in range(mocap_rows.shape[0]):
            r = mocap_rows[b]
            mocap_pos[r, :] = blocks[k, b, :3]
            mocap_quat[r, :] = blocks[k, b, 3:]
    c1 = mjc.now_us(clock)
    mjc.mj_step1(mjc.ptr(m), mjc.ptr(d))
    c2 = mjc.now_us(clock)
    d_fp, h_speed = truth.human_step(gt, dt)
    d3 = truth.capped_distance_kernel(m, d, xpos, xmat, contact, cstate, near_m)
    if i % exact_every == 0 and d3 >= near_m:  # the minimum between the capped steps
        cap = min(min(S[S_MIN_SEP], truth.FAR_M), cstate[truth.C_MIN])
        lb, _ = truth._sphere_bounds_kernel(xpos, contact[0], contact[1], contact[2])
        d_far = truth.exact_kernel(m, d, xpos, xmat, contact, lb, cap)
        S[S_MIN_SEP] = min(S[S_MIN_SEP], d_far)
        truth.note_lower_bound(cstate, d_far, near_m)
    if d3 < near_m:
        S[S_MIN_SEP] = min(S[S_MIN_SEP], d3)
    S[S_DFP], S[S_HSPEED], S[S_D3] = d_fp, h_speed, d3
    c3 = mjc.now_us(clock)
    T[T_HUMAN] += c1 - c0
    T[T_PHYSICS] += c2 - c1
    T[T_GROUND_TRUTH] += c3 - c2


@njit(cache=True)
def run_steps(  # type: ignore[no-untyped-def]
    i0, i1, start_b, end_a, blocks, same, sim, gt, contact, cstate, timing, policy, lead,
    pin, brake, bio, ctrl, ref, ref_io, quat_des, last_cmd, robot, robot_out, S, rows, events,
    clock, T,
):  # fmt: skip
    """Steps i0..i1 of :meth:`Step.run`; returns (event rows written, rows written)."""
    m, d, dt, _, _, _, qpos, qvel, qpos_adr, dof = sim
    mon, readings, n_readings, mon_state = timing
    W = ctrl[7]
    lim3, h2, kv, nv_vec, nv_res, bias, tau_max, act, data_ctrl, rl_qd, rl_qdd = robot
    n = len(dof)
    n_ev = 0
    bound, brake_env = np.empty(n), np.empty(n)
    q, qd = np.empty(n), np.empty(n)
    last = i1 if end_a else i1 - 1
    for i in range(i0, last + 1):
        t = i * dt
        if not (start_b and i == i0):
            _part_a(i, i - i0, blocks, same, sim, gt, contact, cstate, S, CONTACT_NEAR_M,
                    EXACT_DISTANCE_EVERY, clock, T)  # fmt: skip
            if end_a and i == i1:
                break
        d_fp, h_speed, d3 = S[S_DFP], S[S_HSPEED], S[S_D3]
        in_contact = d3 <= 0.0
        # ---- the frame timing (Eq. 4), the braking model (Eq. 5) and the policy
        c4 = mjc.now_us(clock)
        have, d_s, t_col, t_avail, age, stale = frame_state(mon, readings, n_readings, mon_state, t)
        if stale != (S[S_WAS_STALE] > 0.0):
            if stale or S[S_STALE_SEEN] > 0.0:
                n_ev = _event(events, n_ev, i, EV_STALE if stale else EV_RECOVERED, age, 0.0)
                if stale:
                    S[S_STALE_SEEN] = 1.0
            S[S_WAS_STALE] = 1.0 if stale else 0.0
        for j in range(n):
            q[j] = qpos[qpos_adr[j]]
            qd[j] = qvel[dof[j]]
            bio[BR_Q * n + j], bio[BR_QD * n + j] = q[j], qd[j]
        # the envelope that holds whatever the rule: t'_stop at the frame's true age (a column)
        t_true = available_stop_time(t_col, mon[M_DT], max(age, mon[M_TACQ])) if have else 0.0
        for j in range(n):
            bio[j] = t_true
        status = brake[0](brake[1].ctypes, brake[2].ctypes, bio.ctypes, bio[3 * n :].ctypes)
        brake_env[:] = bio[3 * n :]
        for j in range(n):  # ... and the policy's, at the rule's t'_stop less its lead
            bio[j] = max(t_avail - lead[j], 0.0)
        status |= brake[0](brake[1].ctypes, brake[2].ctypes, bio.ctypes, bio[3 * n :].ctypes)
        if status != 0:
            S[S_FAILED] = 2.0
            return n_ev, i - i0
        pin[pb.IN_T], pin[pb.IN_DS], pin[pb.IN_TCOL], pin[pb.IN_TAVAIL] = t, d_s, t_col, t_avail
        pin[pb.IN_AGE], pin[pb.IN_EE_SPEED] = age, S[S_EE_SPEED]
        pin[pb.IN_STALE] = 1.0 if stale else 0.0
        for j in range(n):
            pin[pb.IN_Q + j], pin[pb.IN_QD + j], pin[pb.IN_BRAKE + j] = q[j], qd[j], bio[3 * n + j]
        if policy[0](policy[1].ctypes, policy[2].ctypes, pin.ctypes, bound.ctypes) != 0:
            S[S_FAILED] = 1.0
            return n_ev, i - i0
        if not have:  # sensor bring-up, in every mode: hold until a first frame is usable
            bound[:] = 0.0
        c5 = mjc.now_us(clock)
        T[T_POLICY] += c5 - c4
        cmd, lower, upper, alpha, err_m, fallback, rank, restarts, update_us, status = (
            control_step(m, d, dt, ctrl, ref, ref_io, quat_des, q, qd, bound, have, last_cmd,
                         clock)
        )  # fmt: skip
        if status != 0:
            S[S_FAILED] = 3.0
            return n_ev, i - i0
        S[S_RESTARTS] += restarts
        S[S_EE_SPEED] = W[kn.NORMS, kn.EE_SPEED]
        if fallback:
            S[S_FALLBACKS] += 1.0
        # ---- the robot interface: rate limiter, torque loop
        c6 = mjc.now_us(clock)
        T[T_CONTROLLER] += c6 - c5
        v, a, limited = rate_limit_kernel(cmd, rl_qd, rl_qdd, lim3, dt, h2, kv, qvel, dof, nv_vec)
        if limited:
            S[S_LIMITED] += 1.0
        rl_qd[:], rl_qdd[:] = v, a
        mjc.mj_mulM(
            mjc.ptr(m), mjc.ptr(d), mjc.ptr(nv_res.ctypes.data), mjc.ptr(nv_vec.ctypes.data)
        )
        tau, saturated = torque_kernel(nv_res, bias, dof, tau_max, act, data_ctrl)
        if saturated:
            S[S_SATURATED] += 1.0
        robot_out[0], robot_out[1], robot_out[2] = cmd, v, tau
        # ---- events and the log row
        c7 = mjc.now_us(clock)
        T[T_ROBOT] += c7 - c6
        if fallback:
            n_ev = _event(events, n_ev, i, EV_FALLBACK, rank, restarts)
        if d_fp <= 0.0 and S[S_ENTERED] == 0.0:
            S[S_ENTERED] = 1.0
            n_ev = _event(events, n_ev, i, EV_ENTRY, np.max(np.abs(qd)), 0.0)
        if in_contact and S[S_TOUCHED] == 0.0:
            S[S_TOUCHED] = 1.0
            n_ev = _event(events, n_ev, i, EV_CONTACT, np.max(np.abs(qd)), 0.0)
        out = rows[i - i0]  # step i0 is row 0 whether or not its part A ran earlier
        out[C_T] = t
        out[C_Q : C_Q + n], out[C_QD : C_QD + n], out[C_CMD : C_CMD + n] = q, qd, cmd
        out[C_LO : C_LO + n], out[C_HI : C_HI + n] = lower, upper
        out[C_BRAKE : C_BRAKE + n], out[C_BOUND : C_BOUND + n] = brake_env, bound
        out[C_DS], out[C_DFP], out[C_D3] = d_s, d_fp, d3
        out[C_TCOL], out[C_TAV], out[C_AGE] = t_col, t_avail, age
        out[C_VDES], out[C_ERR] = W[kn.NORMS, kn.V_DES_NORM], err_m
        out[C_EE : C_EE + 3], out[C_EED : C_EED + 3] = W[kn.EE_POS, :3], ref_io[2:5]
        out[C_HSPEED], out[C_ALPHA], out[C_US] = h_speed, alpha, update_us
        out[C_FB] = 1.0 if fallback else 0.0
        out[C_RL] = 1.0 if limited else 0.0
        out[C_CONTACT] = 1.0 if in_contact else 0.0
        c8 = mjc.now_us(clock)
        mjc.mj_step2(mjc.ptr(m), mjc.ptr(d))
        T[T_LOG] += c8 - c7
        T[T_PHYSICS] += mjc.now_us(clock) - c8
    return n_ev, len(rows)
