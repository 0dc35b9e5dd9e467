"""The compiled controller kernels (control.kernels, control.controller) against the
straightforward numpy / mink formulation of the test oracle (tests/oracles/), within rounding."""

from pathlib import Path

import mujoco
import numpy as np
import pytest
from mink.lie import SO3
from scipy.optimize import lsq_linear

from safety_sim.braking import PANDA_LIMITS
from safety_sim.control import kernels as kn
from safety_sim.control.controller import (
    MAX_RESTARTS,
    TaskGains,
    fallback_command,
    pack_constants,
    solve_eq10,
)
from tests.oracles import piqp_controller as oracle
from tests.oracles.piqp_qp import PiqpBoxSolver, build_qp
from tests.oracles.pose_task import pose_error, regularisation_velocity
from tests.oracles.velocity_limits import LimitContext, intersect

LIM = PANDA_LIMITS
STALLS = Path(__file__).parent / "data" / "boxqp_stalls.npz"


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
        expected = pose_error(np.zeros(3), SO3(wxyz=qd_), np.zeros(3), q)[3:]
        np.testing.assert_allclose(out, expected, atol=1e-9)
        # small rotations too: the error the controller sees near convergence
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
        np.testing.assert_array_equal(JJ[:6], J)
        np.testing.assert_allclose(JJ[6:], J.T @ J, atol=1e-12)
        # JᵀJ + 1e-6 I has a condition number ~1e6 (rank-6 J): Cholesky vs LU differ ~1e-9
        expected = oracle.time_scaling(J, twist, brake)
        assert alpha == pytest.approx(expected, rel=1e-7, abs=1e-12)
        assert kn.jacobian_and_scaling(jac, dofs, twist, brake, JJ, kn.HOLD) == 0.0
        assert kn.jacobian_and_scaling(jac, dofs, twist, brake, JJ, kn.FULL_SPEED) == 1.0


def test_pack_constants_are_the_gains_and_table_i():
    gains = TaskGains()
    K = pack_constants(LIM, gains)
    np.testing.assert_array_equal(K[kn.KP, :6], gains.kp_per_s)
    np.testing.assert_array_equal(K[kn.KP_REG], gains.kp_reg_per_s)
    np.testing.assert_allclose(K[kn.KP_REG_Q_REG] / K[kn.KP_REG], LIM.q_mid_rad, rtol=1e-15)
    np.testing.assert_array_equal(K[kn.CAP], LIM.qd_max_rad_s)
    np.testing.assert_array_equal(K[kn.TWO_A], 2 * LIM.qdd_max_rad_s2)
    assert K[kn.SCALARS, kn.W_REG] == gains.w_reg


def test_qp_setup_is_eqs_7_9_10_and_the_limit_objects():
    rng = np.random.default_rng(3)
    gains = TaskGains()
    objects = oracle.default_limits(LIM)
    K = pack_constants(LIM, gains)
    P, W, JJ = np.zeros((7, 7)), np.zeros((kn.N_ROWS, 7)), np.zeros((13, 7))
    for _ in range(300):
        # positions inside and beyond the joint limits, some bounds zero
        q = rng.uniform(LIM.q_min_rad - 0.1, LIM.q_max_rad + 0.1)
        brake = rng.random(7) * rng.integers(0, 2, size=7)
        J = rng.normal(size=(6, 7))
        JJ[:6], JJ[6:] = J, J.T @ J
        quat_site, mat_site = _random_rotations(rng, 1)
        quat_des, _ = _random_rotations(rng, 1)
        site = np.concatenate([rng.normal(size=3), mat_site[0]])
        ref = np.concatenate([rng.normal(size=3), quat_des[0], rng.normal(size=6)])
        last, qd = rng.normal(size=7), rng.normal(size=7)
        err_m = kn.qp_setup(
            JJ, site[None, :3], site[None, 3:], 0, ref[:3], ref[3:7], ref[7:], q, qd, brake,
            last, K, P, W,
        )  # fmt: skip
        e = pose_error(ref[:3], SO3(wxyz=ref[3:7]), site[:3], quat_site[0])
        v_des = gains.kp_per_s * e + ref[7:]
        lo, hi = intersect(objects, LimitContext(q, np.zeros(7), brake, 1e-3), 7)
        qd_reg = regularisation_velocity(gains, LIM.q_mid_rad, q)
        qp = build_qp(J, v_des, qd_reg, gains.w_reg, lo, hi)
        np.testing.assert_allclose(W[kn.ERR, :6], e, atol=1e-9)
        np.testing.assert_allclose(W[kn.V_DES, :6], v_des, atol=1e-8)
        np.testing.assert_allclose(W[kn.LO], lo, atol=1e-14)
        np.testing.assert_allclose(W[kn.HI], hi, atol=1e-14)
        np.testing.assert_allclose(P, qp.P, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(W[kn.C], qp.c, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(W[kn.X], np.clip(last, lo, hi), atol=0)
        assert np.all(W[kn.HI_QP] > W[kn.LO])  # mju_boxQP needs a non-empty interior
        assert np.all(W[kn.HI_QP] - W[kn.HI] <= kn.BOX_WIDEN)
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


def test_fallback_command_is_the_braking_stop():
    """The kernel's fallback is the oracle's: each joint slowed by q̈_max·Δt toward zero, kept
    in the bounds widened to contain 0; a NaN bound constrains nothing."""
    rng = np.random.default_rng(5)
    out = np.zeros(7)
    for _ in range(500):
        last = rng.normal(size=7) * rng.integers(0, 2, size=7)  # some joints at rest
        lo = -rng.random(7) * rng.integers(0, 2, size=7) + 0.2 * rng.normal(size=7)
        hi = lo + rng.random(7)
        lo[rng.random(7) < 0.1] = np.nan
        hi[rng.random(7) < 0.1] = np.nan
        dt = float(rng.choice([0.001, 0.01, 0.5]))  # 0.5 s: every joint reaches zero
        fallback_command(last, lo, hi, LIM.qdd_max_rad_s2, dt, out)
        expected = oracle.fallback_command(last, lo, hi, LIM, dt)
        np.testing.assert_allclose(out, expected, rtol=1e-15, atol=1e-15)
        assert np.all(np.isfinite(out))
        assert np.all(np.abs(out) <= np.abs(last) + 1e-15)  # never speeds a joint up


def _stalls():
    data = np.load(STALLS)
    return [{k: data[k][i] for k in data.files} for i in range(len(data["P"]))]


def _stall_work(p, x):
    W = np.zeros((kn.N_ROWS, 7))
    W[kn.C], W[kn.LO], W[kn.X] = p["c"], p["lower"], x
    W[kn.HI] = W[kn.HI_QP] = p["upper"]
    return W


def test_the_stall_data_is_the_bounded_least_squares_optimum():
    """tests/data/boxqp_stalls.npz: Eq. (10) problems recorded in teleop_nearby where one
    mju_boxQP call returned x_raw, 0.1-0.8 rad/s from the optimum x_bvls; x_bvls is checked
    here against scipy's BVLS on the same problem (P = 2 AᵀA)."""
    for p in _stalls():
        A = np.linalg.cholesky(p["P"] / 2).T
        y = np.linalg.solve(A.T, -p["c"] / 2)
        ref = lsq_linear(A, y, bounds=(p["lower"], p["upper"]), method="bvls", tol=1e-15).x
        np.testing.assert_allclose(p["x_bvls"], ref, atol=1e-7)
        assert np.max(np.abs(p["x_raw"] - p["x_bvls"])) > 0.05


def test_kkt_residual_flags_answers_where_mju_boxqp_stopped_short():
    for p in _stalls():
        assert kn.kkt_residual(p["P"], _stall_work(p, p["x_raw"]), 7) > 1e3 * kn.KKT_TOL
        assert kn.kkt_residual(p["P"], _stall_work(p, p["x_bvls"]), 7) < kn.KKT_TOL


def test_solve_eq10_restarts_to_the_optimum():
    restarted = 0
    for p in _stalls():
        W = _stall_work(p, p["x0"])
        rank, restarts = solve_eq10(W, p["P"].copy(), np.zeros((7, 14)), 7)
        assert rank >= 0 and restarts < MAX_RESTARTS  # converged, not accepted as is
        np.testing.assert_allclose(W[kn.X], p["x_bvls"], atol=1e-7)
        np.testing.assert_allclose(W[kn.CMD], p["x_bvls"], atol=1e-7)  # clipped into the box
        assert W[kn.NORMS, kn.OUT_OF_BOX] <= 1e-7
        restarted += restarts > 0
    assert restarted > 0  # the recorded stalls still happen with one call


def test_solve_eq10_is_optimal_on_random_problems():
    """Eq. (10) on random Jacobians and boxes (some joints pinned at zero width), against the
    piqp oracle: the answer is the optimum within 1e-6 rad/s, its optimality residual below
    KKT_ACCEPT. Rare exception: an answer accepted when the restarts ran out can be further off
    (1.5e-2 rad/s in one of these 200 problems, at residual 9e-10). (Scipy's BVLS is no
    reference here: it returns non-optimal points on zero-width boxes.)"""
    rng = np.random.default_rng(6)
    w, off = 1e-7, 0
    solver = PiqpBoxSolver(7)
    for _ in range(200):
        J, v, qd_reg = rng.normal(size=(6, 7)), rng.normal(size=6), rng.normal(size=7)
        b = rng.uniform(0.05, 1.5, size=7) * (rng.random(7) > 0.1)
        qp = build_qp(J, v, qd_reg, w, -b, b)
        W = np.zeros((kn.N_ROWS, 7))
        W[kn.C], W[kn.LO], W[kn.HI] = qp.c, -b, b
        W[kn.HI_QP] = np.maximum(b, -b + kn.BOX_WIDEN)
        W[kn.X] = np.clip(rng.normal(size=7), -b, b)
        rank, restarts = solve_eq10(W, qp.P.copy(), np.zeros((7, 14)), 7)
        assert rank >= 0
        assert kn.kkt_residual(qp.P, W, 7) <= kn.KKT_ACCEPT
        x = W[kn.CMD]
        assert np.all(np.abs(x) <= b)
        ref = solver.solve(qp)
        assert ref.found
        if np.max(np.abs(x - ref.x)) > 1e-6:
            assert restarts == MAX_RESTARTS
            off += 1
            continue

        def cost(x, J=J, v=v, qd_reg=qd_reg):
            return np.sum((v - J @ x) ** 2) + w * np.sum((qd_reg - x) ** 2)

        assert cost(x) <= cost(np.clip(ref.x, -b, b)) * (1 + 1e-9) + 1e-15
    assert off <= 2


def test_a_nan_braking_bound_makes_the_update_fall_back():
    """np.minimum keeps a NaN; numba's min drops it: the kernels keep it explicitly, so the
    box, the answer check and the time scaling all see it."""
    W, P, JJ = np.zeros((kn.N_ROWS, 7)), np.zeros((7, 7)), np.zeros((13, 7))
    JJ[:6] = np.random.default_rng(4).normal(size=(6, 7))
    K = pack_constants(LIM, TaskGains())
    brake = np.full(7, 0.5)
    brake[2] = np.nan
    site = np.concatenate([np.zeros(3), np.eye(3).ravel()])
    zeros = np.zeros(7)
    quat = np.array([1.0, 0, 0, 0])
    kn.qp_setup(
        JJ, site[None, :3], site[None, 3:], 0, np.zeros(3), quat, np.zeros(6), zeros, zeros,
        brake, zeros, K, P, W,
    )  # fmt: skip
    assert np.isnan(W[kn.LO, 2]) and np.isnan(W[kn.HI, 2])
    assert kn.clip_command(W, 7) == np.inf
    jac = np.hstack([JJ[:6], np.zeros((6, 2))])
    assert kn.jacobian_and_scaling(jac, np.arange(7), np.ones(6), brake, JJ, kn.MODULATE) == 0.0
