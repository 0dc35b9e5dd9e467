"""The compiled controller kernels against the straightforward numpy / mink formulation."""

from pathlib import Path

import mujoco
import numpy as np
import pytest
from mink.lie import SO3

from safety_sim.braking import PANDA_LIMITS
from safety_sim.control import kernels as kn
from safety_sim.control.controller import time_scaling
from safety_sim.control.fast import pack_constants, solve_eq10
from safety_sim.control.limits import (
    BrakingVelocityLimit,
    JointPositionLimit,
    LimitContext,
    MaxVelocityLimit,
    intersect,
)
from safety_sim.control.qp import build_qp
from safety_sim.control.task import TaskGains, pose_error, regularisation_velocity


def _random_rotations(rng, n):
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    # the branches of mat2quat: trace > 0 and each diagonal element largest, plus half turns
    extra = [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 1e-9, 0]]
    quats = np.vstack([quats, np.array(extra, float) / np.linalg.norm(extra, axis=1)[:, None]])
    mats = []
    for q in quats:
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q)
        mats.append(m)
    return quats, np.array(mats)


def test_mat2quat_is_mujocos():
    _, mats = _random_rotations(np.random.default_rng(0), 500)
    for m in mats:
        expected = np.zeros(4)
        mujoco.mju_mat2Quat(expected, m)
        np.testing.assert_allclose(kn._mat2quat(m), expected, atol=1e-12)


def test_rotation_error_is_minks_lminus():
    rng = np.random.default_rng(1)
    quats_des, _ = _random_rotations(rng, 300)
    quats, mats = _random_rotations(rng, 300)
    out = np.zeros(3)
    for qd_, q, m in zip(quats_des, quats, mats, strict=True):
        kn.rotation_error(m, qd_, out)
        # small rotations too: the error the controller sees near convergence
        expected = pose_error(np.zeros(3), SO3(wxyz=qd_), np.zeros(3), q)[3:]
        np.testing.assert_allclose(out, expected, atol=1e-9)
        near = q + 1e-4 * rng.normal(size=4)
        near /= np.linalg.norm(near)
        kn.rotation_error(m, near, out)
        expected = pose_error(np.zeros(3), SO3(wxyz=near), np.zeros(3), q)[3:]
        np.testing.assert_allclose(out, expected, atol=1e-12)


@pytest.mark.parametrize("brake_scale", [0.0, 0.05, 0.5, 5.0])
def test_jacobian_and_scaling_is_time_scaling(brake_scale):
    rng = np.random.default_rng(2)
    nv, dofs = 11, np.array([1, 2, 3, 4, 6, 7, 9])  # non-contiguous dofs on purpose
    JJ = np.zeros((13, 7))
    for _ in range(200):
        jac = rng.normal(size=(6, nv))
        twist = rng.normal(size=6) * rng.integers(0, 2, size=6)
        brake = brake_scale * rng.random(7)
        alpha = kn.jacobian_and_scaling(jac, dofs, twist, brake, JJ, kn.MODULATE)
        J = jac[:, dofs]
        np.testing.assert_allclose(JJ[:6], J, atol=0)
        np.testing.assert_allclose(JJ[6:], J.T @ J, atol=1e-12)
        # JᵀJ + 1e-6 I has a condition number ~1e6 (rank-6 J): Cholesky vs LU differ ~1e-9
        assert alpha == pytest.approx(time_scaling(J, twist, brake), rel=1e-7, abs=1e-12)
        assert kn.jacobian_and_scaling(jac, dofs, twist, brake, JJ, kn.HOLD) == 0.0
        assert kn.jacobian_and_scaling(jac, dofs, twist, brake, JJ, kn.FULL_SPEED) == 1.0


def test_qp_setup_is_eqs_7_9_10_and_the_limit_objects():
    rng = np.random.default_rng(3)
    lim, gains = PANDA_LIMITS, TaskGains()
    pos = JointPositionLimit(lim)
    objects = [MaxVelocityLimit(lim), pos, BrakingVelocityLimit()]
    K = pack_constants(lim, gains, pos)
    P, W, JJ = np.zeros((7, 7)), np.zeros((kn.N_ROWS, 7)), np.zeros((13, 7))
    for _ in range(300):
        # positions inside and beyond the joint limits, some bounds zero
        q = rng.uniform(lim.q_min_rad - 0.1, lim.q_max_rad + 0.1)
        brake = rng.random(7) * rng.integers(0, 2, size=7)
        J = rng.normal(size=(6, 7))
        JJ[:6], JJ[6:] = J, J.T @ J
        quat_site, mat_site = _random_rotations(rng, 1)
        quat_des, _ = _random_rotations(rng, 1)
        site = np.concatenate([rng.normal(size=3), mat_site[0]])
        ref = np.concatenate([rng.normal(size=3), quat_des[0], rng.normal(size=6)])
        last = rng.normal(size=7)
        qd = rng.normal(size=7)
        err_m = kn.qp_setup(
            JJ,
            site[None, :3],
            site[None, 3:],
            0,
            ref[:3],
            ref[3:7],
            ref[7:],
            q,
            qd,
            brake,
            last,
            K,
            P,
            W,
            True,
        )
        e = pose_error(ref[:3], SO3(wxyz=ref[3:7]), site[:3], quat_site[0])
        v_des = gains.kp_per_s * e + ref[7:]
        lo, hi = intersect(objects, LimitContext(q, np.zeros(7), brake, 1e-3), 7)
        qp = build_qp(
            J, v_des, regularisation_velocity(gains, lim.q_mid_rad, q), gains.w_reg, lo, hi
        )
        np.testing.assert_allclose(W[kn.ERR, :6], e, atol=1e-9)
        np.testing.assert_allclose(W[kn.V_DES, :6], v_des, atol=1e-8)
        np.testing.assert_allclose(W[kn.LO], lo, atol=1e-14)
        np.testing.assert_allclose(W[kn.HI], hi, atol=1e-14)
        np.testing.assert_allclose(P, qp.P, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(W[kn.C], qp.c, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(W[kn.X], np.clip(last, lo, hi), atol=0)
        assert np.all(W[kn.HI_QP] > W[kn.LO])
        assert err_m == pytest.approx(np.linalg.norm(e[:3]), rel=1e-12)
        norms = W[kn.NORMS, [kn.TRACKING_ERROR, kn.EE_SPEED, kn.V_DES_NORM]]
        expected = [err_m, np.linalg.norm(J[:3] @ qd), np.linalg.norm(v_des[:3])]
        np.testing.assert_allclose(norms, expected, rtol=1e-12)


def test_clip_command_reports_nan_and_violations():
    W = np.zeros((kn.N_ROWS, 7))
    W[kn.LO], W[kn.HI] = -1.0, 1.0
    W[kn.X] = np.linspace(-0.5, 0.5, 7)
    assert kn.clip_command(W, 7) == 0.0
    np.testing.assert_array_equal(W[kn.CMD], W[kn.X])
    W[kn.X, 3] = 1.25
    assert kn.clip_command(W, 7) == pytest.approx(0.25)
    assert W[kn.CMD, 3] == 1.0
    W[kn.X, 5] = np.nan
    assert kn.clip_command(W, 7) == np.inf


def _stalls():
    data = np.load(Path(__file__).parent / "data" / "boxqp_stalls.npz")
    return [{k: data[k][i] for k in data.files} for i in range(len(data["P"]))]


def test_kkt_residual_flags_answers_where_mju_boxqp_stopped_short():
    """Eq. (10) problems recorded in teleop_nearby where one mju_boxQP call returned a point
    0.1-0.8 rad/s from the optimum (bounded least squares, BVLS, gives the optimum)."""
    for p in _stalls():
        W = np.zeros((kn.N_ROWS, 7))
        W[kn.C], W[kn.LO], W[kn.HI_QP] = p["c"], p["lower"], p["upper"]
        W[kn.X] = p["x_raw"]
        assert kn.kkt_residual(p["P"], W, 7) > 1e3 * kn.KKT_TOL
        W[kn.X] = p["x_bvls"]
        assert kn.kkt_residual(p["P"], W, 7) < kn.KKT_TOL


def test_solve_eq10_restarts_to_the_optimum():
    restarted = 0
    for p in _stalls():
        W = np.zeros((kn.N_ROWS, 7))
        W[kn.C], W[kn.LO], W[kn.HI_QP], W[kn.X] = p["c"], p["lower"], p["upper"], p["x0"]
        x, c, lo, hi = W[kn.X], W[kn.C], W[kn.LO], W[kn.HI_QP]
        rank, restarts = solve_eq10(W, p["P"].copy(), np.zeros((7, 14)), x, c, lo, hi)
        assert rank >= 0
        np.testing.assert_allclose(x, p["x_bvls"], atol=1e-7)
        restarted += restarts > 0
    assert restarted > 0  # the recorded stalls still happen with one call


def test_a_nan_braking_bound_makes_the_update_fall_back():
    """np.minimum keeps a NaN; numba's min drops it: the kernels keep it explicitly."""
    W, P, JJ = np.zeros((kn.N_ROWS, 7)), np.zeros((7, 7)), np.zeros((13, 7))
    JJ[:6] = np.random.default_rng(4).normal(size=(6, 7))
    K = pack_constants(PANDA_LIMITS, TaskGains(), JointPositionLimit(PANDA_LIMITS))
    brake = np.full(7, 0.5)
    brake[2] = np.nan
    site = np.concatenate([np.zeros(3), np.eye(3).ravel()])
    ref = np.concatenate([np.zeros(3), [1.0, 0, 0, 0], np.zeros(6)])
    zeros = np.zeros(7)
    kn.qp_setup(
        JJ,
        site[None, :3],
        site[None, 3:],
        0,
        ref[:3],
        ref[3:7],
        ref[7:],
        zeros,
        zeros,
        brake,
        zeros,
        K,
        P,
        W,
        True,
    )
    assert np.isnan(W[kn.LO, 2]) and np.isnan(W[kn.HI, 2])
    assert kn.clip_command(W, 7) == np.inf
    twist = np.ones(6)
    jac = np.hstack([JJ[:6], np.zeros((6, 2))])
    assert kn.jacobian_and_scaling(jac, np.arange(7), twist, brake, JJ, kn.MODULATE) == 0.0
