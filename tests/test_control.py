import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mink.lie import SO3
from scipy.optimize import lsq_linear

from safety_sim.braking import PANDA_LIMITS
from safety_sim.control import (
    BrakingVelocityLimit,
    JointPositionLimit,
    LimitContext,
    MaxVelocityLimit,
    PiqpBoxSolver,
    PoseTask,
    VelocityQpController,
    build_qp,
)
from safety_sim.control.controller import time_scaling
from safety_sim.control.limits import intersect
from safety_sim.control.qp import QpSolution
from safety_sim.control.task import pose_error
from safety_sim.setup_ik import HOME_Q_RAD, site_rotation
from safety_sim.trajectory import ShuttleTrajectory, TimeScaledReference

LIM = PANDA_LIMITS


def _data_at(scene, q):
    d = mujoco.MjData(scene.model)
    d.qpos[:] = q
    mujoco.mj_kinematics(scene.model, d)
    mujoco.mj_comPos(scene.model, d)
    return d


def test_pose_error_recovers_small_rotations_and_offsets():
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = SO3.exp(rng.normal(size=3))
        w = rng.normal(size=3) * 0.3
        des = SO3.exp(w) @ r
        dp = rng.normal(size=3)
        err = pose_error(np.zeros(3) + dp, des, np.zeros(3), r.wxyz)
        np.testing.assert_allclose(err[:3], dp)
        np.testing.assert_allclose(err[3:], w, atol=1e-9)


def test_jacobian_matches_finite_differences(scene):
    ix = scene.index
    task = PoseTask(scene.model, ix.ee_site, ix.robot_dof_adr)
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = HOME_Q_RAD + rng.normal(size=7) * 0.3
        pos, quat, jac = task.read(_data_at(scene, q))
        jac = jac.copy()
        eps = 1e-6
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = eps
            pos2, quat2, _ = task.read(_data_at(scene, q + dq))
            np.testing.assert_allclose((pos2 - pos) / eps, jac[:3, j], atol=1e-5)
            rot = SO3(wxyz=quat2).lminus(SO3(wxyz=quat)) / eps
            np.testing.assert_allclose(rot, jac[3:, j], atol=1e-5)


def test_qp_matches_box_least_squares_reference():
    rng = np.random.default_rng(2)
    solver = PiqpBoxSolver(7)
    for _ in range(30):
        J = rng.normal(size=(6, 7))
        v = rng.normal(size=6)
        qd_reg = rng.normal(size=7)
        b = rng.uniform(0.05, 1.5, size=7)
        qp = build_qp(J, v, qd_reg, 1e-7, -b, b)
        sol = solver.solve(qp)
        assert sol.found
        A = np.vstack([J, np.sqrt(1e-7) * np.eye(7)])
        y = np.concatenate([v, np.sqrt(1e-7) * qd_reg])
        ref = lsq_linear(A, y, bounds=(-b, b), method="bvls", tol=1e-14).x

        def cost(x, J=J, v=v, qd_reg=qd_reg):
            return np.sum((v - J @ x) ** 2) + 1e-7 * np.sum((qd_reg - x) ** 2)

        assert cost(sol.x) <= cost(ref) * (1 + 1e-7) + 1e-14
        assert np.all(np.abs(sol.x) <= b + 1e-9)
        np.testing.assert_allclose(J @ sol.x, J @ ref, atol=1e-5)
        np.testing.assert_allclose(sol.x, ref, atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-4, 4), min_size=7, max_size=7))
def test_limits_always_contain_zero_and_stop_at_position_limits(q):
    q = np.array(q)
    ctx = LimitContext(q, np.zeros(7), np.full(7, 0.5), 0.001)
    lo, hi = intersect(
        [MaxVelocityLimit(LIM), JointPositionLimit(LIM), BrakingVelocityLimit()], ctx, 7
    )
    assert np.all(lo <= 0) and np.all(hi >= 0)
    past_hi = q >= LIM.q_max_rad - 0.02
    past_lo = q <= LIM.q_min_rad + 0.02
    assert np.all(hi[past_hi] == 0) and np.all(lo[past_lo] == 0)
    assert np.all(hi <= 0.5) and np.all(lo >= -0.5)


def test_time_scaling_limits():
    J = np.random.default_rng(3).normal(size=(6, 7))
    twist = np.array([0, 0.6, 0, 0, 0, 0.0])
    assert time_scaling(J, twist, np.full(7, 10.0)) == 1.0
    assert time_scaling(J, twist, np.zeros(7)) == 0.0
    assert 0 < time_scaling(J, twist, np.full(7, 0.01)) < 1
    assert time_scaling(J, np.zeros(6), np.zeros(7)) == 1.0


def _controller(scene):
    ix = scene.index
    rot = site_rotation(scene.model, "panda/ee_site", HOME_Q_RAD)
    ref = TimeScaledReference(ShuttleTrajectory((0.45, -0.35, 0.4), 0.7, rot))
    limits = [MaxVelocityLimit(LIM), JointPositionLimit(LIM), BrakingVelocityLimit()]
    return VelocityQpController(scene.model, ix.ee_site, ix.robot_dof_adr, ref, LIM, limits)


def test_regularisation_target_is_the_middle_of_the_range(scene):
    c = _controller(scene)
    assert np.all(c.q_reg_rad > LIM.q_min_rad) and np.all(c.q_reg_rad < LIM.q_max_rad)
    assert c.q_reg_rad[3] == pytest.approx((-3.0718 - 0.0698) / 2)


def test_controller_respects_braking_bound(scene):
    c = _controller(scene)
    d = _data_at(scene, HOME_Q_RAD)
    bound = np.full(7, 0.05)
    out = c.update(d, HOME_Q_RAD, np.zeros(7), bound, 0.001)
    assert not out.fallback
    assert np.all(np.abs(out.qd_cmd_rad_s) <= bound + 1e-12)


@pytest.mark.parametrize("bad", ["not_found", "nan", "out_of_bounds"])
def test_solver_failure_commands_a_braking_stop(scene, monkeypatch, bad):
    c = _controller(scene)
    d = _data_at(scene, HOME_Q_RAD)
    c.last_cmd_rad_s = np.array([0.5, -0.5, 0.2, 0.0, 0.1, -0.1, 1.0])
    x = {"not_found": np.zeros(7), "nan": np.full(7, np.nan), "out_of_bounds": np.full(7, 5.0)}[bad]
    monkeypatch.setattr(
        c.solver, "solve", lambda qp: QpSolution(bad != "not_found", x, 0.0, "test")
    )
    out = c.update(d, HOME_Q_RAD, np.zeros(7), np.full(7, 2.0), 0.001)
    assert out.fallback and c.fallbacks == 1
    assert np.all(np.isfinite(out.qd_cmd_rad_s))
    expected = np.sign([0.5, -0.5, 0.2, 0, 0.1, -0.1, 1.0]) * np.maximum(
        np.abs([0.5, -0.5, 0.2, 0, 0.1, -0.1, 1.0]) - LIM.qdd_max_rad_s2 * 0.001, 0
    )
    np.testing.assert_allclose(out.qd_cmd_rad_s, expected)
