"""The controller's update (control.controller.control_step) as the step calls it: its
Jacobian, pose error, velocity bounds, time scaling, regularisation target, the modes (hold,
no modulation) and the braking-stop fallback when a solve fails."""

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mink.lie import SO3

from safety_sim.braking import PANDA_LIMITS
from safety_sim.control import kernels as kn
from safety_sim.control.controller import (
    N_REF_OUT,
    REF_NOMINAL,
    REF_POS,
    REF_TWIST,
    QpController,
    TaskGains,
    control_step,
)
from safety_sim.scene import EE_SITE
from safety_sim.setup_ik import HOME_Q_RAD, site_rotation
from safety_sim.trajectory import (
    REFERENCES,
    STATE_PROGRESS,
    STATE_TAU,
    ShuttleParams,
    sample,
)

LIM = PANDA_LIMITS
DT = 0.001


class Update:
    """control_step on its own MjData, with the shuttle reference; ``__call__`` is one update
    at (q, q̇, |q̇_brake|) returning (command, lower, upper, α, tracking error, fallback, rank)."""

    def __init__(self, scene, **controller) -> None:
        self.m, ix = scene.model, scene.index
        self.qpos_adr, self.dof_adr = ix.robot_qpos_adr, ix.robot_dof_adr
        self.d = mujoco.MjData(self.m)
        rot = site_rotation(self.m, EE_SITE, HOME_Q_RAD)
        p = ShuttleParams()
        self.task = REFERENCES.make("shuttle", p, rot=rot)
        self.rot = rot
        self.ctl = QpController(self.m, ix.ee_site, self.dof_adr, LIM, **controller)
        self.ctrl = self.ctl.arrays(self.d)
        f = self.task.function
        self.ref = (f.pointer, f.params, f.state)
        self.ref_io = np.zeros(2 + N_REF_OUT)
        self.seek(0.0)
        self.last_cmd = np.zeros(7)
        self.clock = np.zeros(2, dtype=np.int64)

    def seek(self, tau: float) -> None:
        """The reference at τ (its state, and its nominal twist there in ref_io)."""
        s = sample(self.task.packed, self.rot, tau)
        self.task.function.state[STATE_TAU], self.task.function.state[2:5] = tau, s.pos_m
        self.ref_io[2 + REF_NOMINAL :] = s.twist

    def set_q(self, q) -> None:
        self.d.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_comPos(self.m, self.d)

    def __call__(self, q, bound, qd=None, have=True):
        self.set_q(q)
        qd = np.zeros(7) if qd is None else qd
        out = control_step(
            self.m._address, self.d._address, DT, self.ctrl, self.ref, self.ref_io,
            np.ascontiguousarray(self.task.quat_wxyz), q, qd, np.asarray(bound, float), have,
            self.last_cmd, self.clock,
        )  # fmt: skip
        assert out[-1] == 0  # the reference plug-in's status
        return out[:7]


@pytest.fixture(scope="module")
def update(scene):
    return Update(scene)


def test_pose_error_recovers_small_rotations_and_offsets():
    """Eq. (7)'s error: p_d − p and the world-frame rotation vector w with R_d = exp(w) R."""
    rng = np.random.default_rng(0)
    out, mat = np.zeros(3), np.zeros(9)
    for _ in range(50):
        r = SO3.exp(rng.normal(size=3))
        w = rng.normal(size=3) * 0.3
        des = SO3.exp(w) @ r
        mujoco.mju_quat2Mat(mat, r.wxyz)
        kn.rotation_error(mat, des.wxyz, out)
        np.testing.assert_allclose(out, w, atol=1e-9)
        kn.rotation_error(mat, r.wxyz, out)  # no rotation: no error
        np.testing.assert_allclose(out, 0.0, atol=1e-12)


def test_jacobian_matches_finite_differences(update):
    """The Jacobian the update uses (QpController.JJ rows 0-5) is d(site pose)/dq."""
    rng = np.random.default_rng(1)

    def pose(q):
        update.set_q(q)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, update.d.site_xmat[update.ctl.site_id])
        return update.d.site_xpos[update.ctl.site_id].copy(), SO3(wxyz=quat)

    for _ in range(3):
        q = HOME_Q_RAD + rng.normal(size=7) * 0.3
        update(q, np.full(7, 1.0))
        jac = update.ctl.JJ[:6].copy()
        np.testing.assert_allclose(update.ctl.JJ[6:], jac.T @ jac, atol=1e-12)
        pos, rot = pose(q)
        eps = 1e-6
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = eps
            pos2, rot2 = pose(q + dq)
            np.testing.assert_allclose((pos2 - pos) / eps, jac[:3, j], atol=1e-5)
            np.testing.assert_allclose(rot2.lminus(rot) / eps, jac[3:, j], atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(-4, 4), min_size=7, max_size=7),
    st.lists(st.floats(0, 3), min_size=7, max_size=7),
)
def test_bounds_contain_zero_and_stop_at_position_limits(update, q, brake):
    """Eq. (10)'s box: Table I's q̇_max ∩ the joint-position look-ahead ∩ |q̇_brake| always
    contains 0 (stopping is allowed), is closed toward a limit within the margin, and never
    exceeds |q̇_brake| or q̇_max."""
    q, brake = np.array(q), np.array(brake)
    cmd, lo, hi, _, _, _, _ = update(q, brake)
    assert np.all(lo <= 0) and np.all(hi >= 0)
    past_hi = q >= LIM.q_max_rad - 0.02
    past_lo = q <= LIM.q_min_rad + 0.02
    assert np.all(hi[past_hi] == 0) and np.all(lo[past_lo] == 0)
    assert np.all(hi <= np.minimum(brake, LIM.qd_max_rad_s))
    assert np.all(-lo <= np.minimum(brake, LIM.qd_max_rad_s))
    # the look-ahead: the speed toward a limit reaches it in no less than 50 ms
    gap_hi = np.maximum(LIM.q_max_rad - 0.02 - q, 0)
    assert np.all(hi <= gap_hi / 0.05 + 1e-12)
    # the command (the QP's answer, or the braking stop: mju_boxQP fails on bounds ~1e-246)
    # stays in the box
    assert np.all(cmd >= lo) and np.all(cmd <= hi)


def test_time_scaling_slows_and_holds_the_reference(update):
    """α: 1 with slack bounds, 0 with zero bounds, in between with tight ones, 1 while the
    reference is at rest; the reference advances by α·Δt and its twist is scaled by α."""
    q = HOME_Q_RAD
    tau = 0.9  # cruising: the nominal twist is 0.6 m/s along Y
    for bound, expect in ((np.full(7, 10.0), 1.0), (np.zeros(7), 0.0)):
        update.seek(tau)
        alpha = update(q, bound)[3]
        assert alpha == expect
        assert update.task.function.state[STATE_TAU] == pytest.approx(tau + expect * DT)
    update.seek(tau)
    nominal = update.ref_io[2 + REF_NOMINAL :].copy()
    alpha = update(q, np.full(7, 0.01))[3]
    assert 0 < alpha < 1
    assert update.task.function.state[STATE_TAU] == pytest.approx(tau + alpha * DT, abs=1e-15)
    twist = update.ref_io[2 + REF_TWIST : 2 + REF_NOMINAL]
    np.testing.assert_allclose(twist, alpha * update.ref_io[2 + REF_NOMINAL :], rtol=1e-15)
    np.testing.assert_allclose(update.ref_io[2 + REF_NOMINAL :], nominal, atol=1e-12)
    update.seek(0.0)  # at rest at the start: nothing to slow
    assert update(q, np.zeros(7))[3] == 1.0


def test_modes_hold_and_full_speed(scene):
    """No frame yet (``have`` False): the reference holds whatever the bounds; without the
    modulation the reference runs at full speed however tight the bounds."""
    u = Update(scene)
    u.seek(0.9)
    progress = u.task.function.state[STATE_PROGRESS]
    cmd, _, _, alpha, _, fallback, _ = u(HOME_Q_RAD, np.full(7, 10.0), have=False)
    assert alpha == 0.0 and not fallback
    assert u.task.function.state[STATE_TAU] == 0.9
    assert u.task.function.state[STATE_PROGRESS] == progress
    assert not np.any(u.ref_io[2 + REF_TWIST : 2 + REF_NOMINAL])
    fixed = Update(scene, modulate=False)
    fixed.seek(0.9)
    cmd, _, _, alpha, _, _, _ = fixed(HOME_Q_RAD, np.full(7, 0.01))
    assert alpha == 1.0 and np.all(np.abs(cmd) <= 0.01)
    assert fixed.task.function.state[STATE_TAU] == pytest.approx(0.9 + DT)


def test_regularisation_target_is_the_middle_of_the_range(update):
    """Eq. (9)'s q_reg: the paper's (q_max − q_min)/2 is half the range's width (for joint 4
    outside the range); the controller pulls toward the middle."""
    K = update.ctl.K
    q_reg = K[kn.KP_REG_Q_REG] / K[kn.KP_REG]
    assert np.all(q_reg > LIM.q_min_rad) and np.all(q_reg < LIM.q_max_rad)
    assert q_reg[3] == pytest.approx((-3.0718 - 0.0698) / 2)


def test_controller_respects_braking_bound_and_reports(update):
    update.seek(0.9)
    update.last_cmd[:] = 0.0
    bound = np.full(7, 0.05)
    cmd, lo, hi, alpha, err_m, fallback, rank = update(HOME_Q_RAD, bound)
    assert not fallback and rank >= 0
    assert np.all(np.abs(cmd) <= bound + 1e-12)
    assert np.any(np.abs(cmd) > 0.01)  # it moves (toward the reference, 0.2 m away)
    np.testing.assert_array_equal(update.last_cmd, cmd)  # kept for the next update
    pos_des = update.ref_io[2 + REF_POS : 2 + REF_TWIST]
    pos = update.d.site_xpos[update.ctl.site_id]
    assert err_m == pytest.approx(np.linalg.norm(pos_des - pos), rel=1e-12)
    assert update.ctl.W[kn.NORMS, kn.TRACKING_ERROR] == err_m


LAST = np.array([0.5, -0.5, 0.2, 0.0, 0.1, -0.1, 1.0])


def _braking_stop(last, lo, hi):
    stop = np.sign(last) * np.maximum(np.abs(last) - LIM.qdd_max_rad_s2 * DT, 0.0)
    lo = np.where(np.isnan(lo), -np.inf, np.minimum(lo, 0.0))
    hi = np.where(np.isnan(hi), np.inf, np.maximum(hi, 0.0))
    return np.clip(stop, lo, hi)


@pytest.mark.parametrize("bad", ["solver_failure", "nan_bound"])
def test_a_failed_solve_commands_the_braking_stop(scene, bad):
    """When mju_boxQP fails (here: an indefinite Hessian, ω_reg < 0) or the problem holds a
    NaN (a NaN |q̇_brake|), the update sends each joint's maximum-deceleration stop from the
    last command, within the bounds widened to contain 0 (a NaN bound constrains nothing)."""
    gains = TaskGains(w_reg=-1.0) if bad == "solver_failure" else TaskGains()
    u = Update(scene, gains=gains)
    u.seek(0.9)
    u.last_cmd[:] = LAST
    bound = np.full(7, 2.0)
    if bad == "nan_bound":
        bound[3] = np.nan
    cmd, lo, hi, alpha, _, fallback, rank = u(HOME_Q_RAD, bound)
    assert fallback and rank == -1
    if bad == "nan_bound":
        assert alpha == 0.0 and np.isnan(lo[3]) and np.isnan(hi[3])  # the reference holds
    assert np.all(np.isfinite(cmd))
    np.testing.assert_allclose(cmd, _braking_stop(LAST, lo, hi), atol=1e-15)
    # the bounds (2 rad/s) do not clip it: every joint slowed by exactly q̈_max·Δt
    np.testing.assert_allclose(np.sign(cmd), np.sign(LAST))
    np.testing.assert_allclose(np.abs(cmd), np.abs(LAST) - LIM.qdd_max_rad_s2 * DT * (LAST != 0))
    np.testing.assert_array_equal(u.last_cmd, cmd)
    for _ in range(200):  # failing on, it brakes to a standstill and stays there
        cmd = u(HOME_Q_RAD, bound)[0]
    assert not np.any(cmd)


def test_the_braking_stop_stays_inside_tight_bounds(scene):
    """A fallback never leaves the (widened) box: with |q̇_brake| below the stop's speed the
    command is clipped to it."""
    u = Update(scene, gains=TaskGains(w_reg=-1.0))
    u.seek(0.9)
    u.last_cmd[:] = LAST
    bound = np.full(7, 0.05)
    cmd, lo, hi, _, _, fallback, _ = u(HOME_Q_RAD, bound)
    assert fallback
    assert np.all(np.abs(cmd) <= 0.05 + 1e-15)
    np.testing.assert_allclose(cmd, _braking_stop(LAST, lo, hi), atol=1e-15)
