"""The compiled controller update (control.controller.control_step, mju_boxQP) against the
test oracle (tests/oracles/piqp_controller.py: numpy, mink.lie and piqp) on generated states:
a kinematic closed loop through a braking approach (the bounds shrink to zero and recover) and
random states across the joint ranges. α, the bounds, Eq. (7) and the reports agree to
rounding, the commands within 1e-6 rad/s (piqp alone is within ~4e-7 rad/s of the optimum of
Eq. 10; the oracle's active-set polish brings it to ~1e-8)."""

from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from safety_sim.braking import PANDA_LIMITS, brake_velocity
from safety_sim.control import kernels as kn
from safety_sim.control.controller import (
    MAX_RESTARTS,
    N_REF_OUT,
    REF_NOMINAL,
    REF_POS,
    REF_TWIST,
    QpController,
    control_step,
    solve_eq10,
)
from safety_sim.scene import EE_SITE
from safety_sim.setup_ik import HOME_Q_RAD, site_rotation, solve_pose
from safety_sim.trajectory import REFERENCES, STATE_TAU, ShuttleParams, sample
from tests.oracles.piqp_controller import RefPose, VelocityQpController
from tests.oracles.piqp_qp import BoxQp, PiqpBoxSolver, build_qp

LIM = PANDA_LIMITS
DT = 0.001
CMD_TOL_RAD_S = 1e-6  # the oracle's accuracy on Eq. (10): test_the_oracle_is_bounded_least_squares
STALLS = Path(__file__).parent / "data" / "boxqp_stalls.npz"


class Rig:
    """The package's controller and the oracle on one MjData, with the shuttle reference."""

    def __init__(self, scene) -> None:
        self.m, ix = scene.model, scene.index
        self.qpos_adr, self.dof_adr = ix.robot_qpos_adr, ix.robot_dof_adr
        self.d = mujoco.MjData(self.m)
        rot = site_rotation(self.m, EE_SITE, HOME_Q_RAD)
        p = ShuttleParams()
        self.task = REFERENCES.make("shuttle", p, rot=rot)
        self.rot = rot
        self.q0 = solve_pose(self.m, EE_SITE, self.task.points_m[0], rot, HOME_Q_RAD)
        self.ctl = QpController(self.m, ix.ee_site, self.dof_adr, LIM)
        self.ctrl = self.ctl.arrays(self.d)
        f = self.task.function
        self.ref = (f.pointer, f.params, f.state)
        self.ref_io = np.zeros(2 + N_REF_OUT)
        self.ref_io[2 + REF_NOMINAL :] = sample(self.task.packed, self.rot, 0.0).twist
        self.quat = np.ascontiguousarray(self.task.quat_wxyz)
        self.last_cmd = np.zeros(7)
        self.clock = np.zeros(2, dtype=np.int64)
        self.oracle = VelocityQpController(self.m, ix.ee_site, self.dof_adr, LIM)

    def set_state(self, q, qd, tau=None) -> None:
        self.d.qpos[self.qpos_adr], self.d.qvel[self.dof_adr] = q, qd
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_comPos(self.m, self.d)
        if tau is not None:  # move the reference to τ (its nominal twist there on entry)
            state = self.task.function.state
            state[STATE_TAU] = tau
            state[2:5] = sample(self.task.packed, self.rot, tau).pos_m
            self.ref_io[2 + REF_NOMINAL :] = sample(self.task.packed, self.rot, tau).twist

    def step(self, q, qd, bound, have=True):
        """control_step; returns (command, lower, upper, α, tracking error, fallback, rank,
        restarts)."""
        out = control_step(
            self.m._address, self.d._address, DT, self.ctrl, self.ref, self.ref_io, self.quat,
            q, qd, bound, have, self.last_cmd, self.clock,
        )  # fmt: skip
        assert out[-1] == 0  # the reference plug-in's status
        assert out[-2] >= 0  # the update's time [µs]
        return out[:8]

    def oracle_step(self, q, qd, bound, tau, nominal, last_cmd, have=True):
        """The oracle's update from the same state: its own α, the reference at τ + α·Δt."""
        alpha = self.oracle.alpha(self.d, nominal, bound, hold=not have)
        s = sample(self.task.packed, self.rot, tau + alpha * DT)
        self.oracle.last_cmd_rad_s = last_cmd.copy()
        ref = RefPose(s.pos_m, self.quat, alpha * s.twist)
        return self.oracle.update(self.d, q, qd, bound, DT, ref, alpha)

    def compare(self, q, qd, bound, have=True):
        """One control_step and the oracle's update from the same state; asserts they agree
        (all but the command) and returns (package output, oracle output, the commands'
        largest difference [rad/s])."""
        tau = float(self.task.function.state[STATE_TAU])
        nominal = self.ref_io[2 + REF_NOMINAL :].copy()
        last = self.last_cmd.copy()
        pkg = self.step(q, qd, bound, have)
        cmd, lo, hi, alpha, err_m, fallback = pkg[:6]
        o = self.oracle_step(q, qd, bound, tau, nominal, last, have)
        assert alpha == pytest.approx(o.alpha, rel=1e-7, abs=1e-9)
        assert fallback == o.fallback
        np.testing.assert_allclose(lo, o.lower_rad_s, rtol=0, atol=1e-12)
        np.testing.assert_allclose(hi, o.upper_rad_s, rtol=0, atol=1e-12)
        # the reference the plug-in advanced to, and Eq. (7) on it
        np.testing.assert_allclose(self.ref_io[2 + REF_POS : 2 + REF_TWIST], o.ee_des_m, atol=1e-9)
        np.testing.assert_allclose(self.ctl.W[kn.V_DES, :6], o.v_des, rtol=0, atol=1e-8)
        assert err_m == pytest.approx(o.tracking_error_m, rel=1e-9, abs=1e-12)
        norms = self.ctl.W[kn.NORMS]
        assert norms[kn.EE_SPEED] == pytest.approx(o.ee_speed_m_s, rel=1e-12, abs=1e-15)
        assert norms[kn.V_DES_NORM] == pytest.approx(o.v_des_norm_m_s, rel=1e-9, abs=1e-12)
        np.testing.assert_array_equal(self.last_cmd, cmd)
        return pkg, o, float(np.max(np.abs(cmd - o.qd_cmd_rad_s)))


@pytest.fixture(scope="module")
def rig(scene):
    return Rig(scene)


def test_the_oracle_is_bounded_least_squares():
    """The oracle's accuracy, which sets the comparison's tolerance: piqp with its settings,
    and with the active-set polish, against scipy's BVLS on random Eq. (10) problems (boxes of
    non-zero width)."""
    rng = np.random.default_rng(2)
    polished, raw = PiqpBoxSolver(7), PiqpBoxSolver(7, polish=False)
    worst_polished = worst_raw = 0.0
    for _ in range(100):
        J, v, qd_reg = rng.normal(size=(6, 7)), rng.normal(size=6), rng.normal(size=7)
        b = rng.uniform(0.05, 1.5, size=7)
        qp = build_qp(J, v, qd_reg, 1e-7, -b, b)
        a, r = polished.solve(qp), raw.solve(qp)
        assert a.found and a.polished and r.found and not r.polished
        A = np.vstack([J, np.sqrt(1e-7) * np.eye(7)])
        y = np.concatenate([v, np.sqrt(1e-7) * qd_reg])
        ref = lsq_linear(A, y, bounds=(-b, b), method="bvls", tol=1e-15).x
        worst_polished = max(worst_polished, float(np.max(np.abs(a.x - ref))))
        worst_raw = max(worst_raw, float(np.max(np.abs(r.x - ref))))
    assert worst_raw < CMD_TOL_RAD_S
    assert worst_polished < 0.1 * CMD_TOL_RAD_S


def _approach(rig):
    """A kinematic closed loop (q += q̇_cmd Δt, the measured q̇ the last command) from a pose
    3 cm off the reference, through an approach: the available stopping time falls from 1 s to
    0 (Eq. 5's bounds shrink from q̇_max to zero), stays at 0, and recovers. Every second step
    is compared with the oracle (which keeps its own α and reference time). Returns per step
    (α, |command − oracle's| [rad/s] or NaN, mju_boxQP restarts, a bound binding the command)."""
    rng = np.random.default_rng(0)
    q = rig.q0 + 0.03 * rng.normal(size=7)
    qd = np.zeros(7)
    rig.set_state(q, qd, tau=0.0)
    rig.last_cmd[:] = 0.0
    t_avail = np.interp(np.arange(2500) * DT, [0, 0.5, 1.3, 1.6, 1.9, 2.5], [1, 0.2, 0, 0, 0.2, 1])
    rows = []
    for k, t_stop in enumerate(t_avail):
        bound = brake_velocity(float(t_stop), LIM)
        rig.set_state(q, qd)
        dev = np.nan
        if k % 2 == 0:
            pkg, _, dev = rig.compare(q, qd, bound)
        else:
            pkg = rig.step(q, qd, bound)
        cmd, _, _, alpha, _, fallback, rank, restarts = pkg
        assert not fallback and rank >= 0
        assert np.all(np.abs(cmd) <= bound + 1e-12)
        assert kn.kkt_residual(rig.ctl.P, rig.ctl.W, 7) <= kn.KKT_ACCEPT
        binding = np.any(np.isclose(np.abs(cmd), bound, rtol=0, atol=1e-9) & (bound > 0))
        rows.append((alpha, dev, restarts, binding))
        q, qd = q + cmd * DT, cmd.copy()
    pos = rig.d.site_xpos[rig.ctl.site_id].copy()
    return np.array(rows), np.linalg.norm(rig.ref_io[2 + REF_POS : 2 + REF_TWIST] - pos)


def test_control_step_is_the_oracle_through_a_braking_approach(rig):
    rows, final_error_m = _approach(rig)
    alpha, dev, restarts, binding = rows.T
    compared = ~np.isnan(dev)
    converged = compared & (restarts < MAX_RESTARTS)
    assert np.max(dev[converged]) <= CMD_TOL_RAD_S
    # answers accepted when mju_boxQP's restarts ran out (see the xfail test below): rare
    assert np.sum(compared & ~converged) <= 3
    # the comparison covers full speed, slowed, held, and bounds binding the command
    assert np.sum(compared & (alpha == 1.0)) > 300
    assert np.sum(compared & (alpha > 0) & (alpha < 1)) > 100
    assert np.sum(compared & (alpha == 0.0)) > 100
    assert np.sum(compared & (binding > 0)) > 20  # α keeps the feed-forward inside the bounds
    assert final_error_m < 1e-3  # the loop tracked the reference: the initial 3 cm are gone


def test_control_step_is_the_oracle_on_random_states(rig):
    """States across (and just past) the joint ranges, random velocities, bounds (some zero),
    previous commands and reference times: large pose errors, the joint-position look-ahead
    binding, and the hold mode (no frame yet: α = 0)."""
    rng = np.random.default_rng(1)
    period = float(rig.task.packed[0])  # PACKED_LAYOUT: [0] period_s
    devs, binding, below_cap = [], 0, 0
    for k in range(300):
        q = rng.uniform(LIM.q_min_rad - 0.05, LIM.q_max_rad + 0.05)
        qd = rng.normal(size=7)
        bound = LIM.qd_max_rad_s * rng.random(7) * (rng.random(7) > 0.15)
        rig.set_state(q, qd, tau=float(rng.uniform(0, 2 * period)))
        rig.last_cmd[:] = rng.normal(size=7)
        have = k % 10 != 0
        pkg, _, dev = rig.compare(q, qd, bound, have)
        cmd, lo, hi, alpha, _, fallback, _, restarts = pkg
        assert not fallback
        assert alpha == 0.0 if not have else 0.0 <= alpha <= 1.0
        assert np.all(lo <= 0) and np.all(hi >= 0)
        binding += np.sum(np.isclose(cmd, lo, rtol=0, atol=1e-12) & (lo < 0))
        binding += np.sum(np.isclose(cmd, hi, rtol=0, atol=1e-12) & (hi > 0))
        below_cap += np.sum(np.minimum(hi, -lo) < np.minimum(bound, LIM.qd_max_rad_s) - 1e-9)
        if restarts < MAX_RESTARTS:
            devs.append(dev)
    assert len(devs) >= 295 and max(devs) <= CMD_TOL_RAD_S
    assert binding > 300 and below_cap > 50  # bounds bind; the position look-ahead narrows them


@pytest.mark.parametrize("bad_joint", [0, 3, 6])
def test_a_nan_bound_falls_back_as_the_oracle_does(rig, bad_joint):
    """A NaN |q̇_brake| (a broken policy) never reaches the robot: both controllers hold the
    reference and send the same braking stop from the last command."""
    last = np.array([0.5, -0.5, 0.2, 0.0, 0.1, -0.1, 1.0])
    rig.set_state(rig.q0, np.zeros(7), tau=0.3)
    rig.last_cmd[:] = last
    bound = np.full(7, 2.0)
    bound[bad_joint] = np.nan
    pkg, o, dev = rig.compare(rig.q0, np.zeros(7), bound)
    cmd, _, _, alpha, _, fallback, rank, _ = pkg
    assert fallback and o.fallback and alpha == 0.0 and rank == -1
    assert dev <= 1e-15 and np.all(np.isfinite(cmd))
    stop = np.sign(last) * np.maximum(np.abs(last) - LIM.qdd_max_rad_s2 * DT, 0.0)
    np.testing.assert_allclose(cmd, stop, atol=1e-15)


# An Eq. (10) problem from the braking approach above, at t'_stop = 6 ms (the box is ±q̈_max·1 ms),
# and the answer mju_boxQP stopped at: joint 1 clamped at its upper bound although the gradient
# there (3.5e-10) points into the box. P's upper triangle, row by row.
STALL_C = [-0.00557813808923773, -0.00013976663380144277, -0.005624204157155745,
           -0.0007925121964803109, -0.00044646536701014146, -0.00028909740064834874,
           -1.7016684000460099e-06]  # fmt: skip
STALL_X = [0.01500000000000008, 0.004292897913889204, -0.0018471916030979303,
           0.004405844528878538, -0.0007794054864518845, -0.00013482779575854994,
           0.013697672895606037]  # fmt: skip
STALL_P = [2.4264187284664263, -0.003522058458286747, 2.381540976787823, 0.028421454429953495,
           -1.1112491579350083, -0.0011231953253292015, -1.9999999999999867, 2.434015008916951,
           0.0018448689493280302, -2.3771395606664427, 0.07448157295251574, -2.0647344332033724,
           1.7994584409612498e-07, 2.4329334144646264, -0.0003852187399978474,
           -1.440395567114024, -0.021829248824363833, -1.9519107034962568, 2.539544893094833,
           0.00056771473066544, 2.134471092441468, -0.024114694145719845, 2.002781864450959,
           -1.662960965331071e-15, 1.1456874740880445, 2.038386199999995,
           -2.9051351265866373e-15, 2.000000199999991]  # fmt: skip


def _stalled_problem(x0):
    P = np.zeros((7, 7))
    P[np.triu_indices(7)] = STALL_P
    P = P + np.triu(P, 1).T
    hi = brake_velocity(0.006, LIM)
    W = np.zeros((kn.N_ROWS, 7))
    W[kn.C], W[kn.LO], W[kn.HI], W[kn.HI_QP], W[kn.X] = STALL_C, -hi, hi, hi, x0
    return W, P, PiqpBoxSolver(7).solve(BoxQp(P, np.array(STALL_C), -hi, hi))


def test_the_stalled_problem_has_an_interior_optimum():
    W, P, sol = _stalled_problem(np.zeros(7))
    assert sol.found and sol.polished
    assert np.all(np.abs(sol.x) < W[kn.HI] - 5e-4)  # no joint at a bound
    rank, restarts = solve_eq10(W, P.copy(), np.zeros((7, 14)), 7)  # from a cold start
    assert rank == 7 and restarts == 0
    np.testing.assert_allclose(W[kn.CMD], sol.x, atol=1e-12)


def test_an_answer_accepted_when_the_restarts_ran_out_is_the_optimum():
    W, P, sol = _stalled_problem(STALL_X)
    rank, restarts = solve_eq10(W, P.copy(), np.zeros((7, 14)), 7)
    assert rank >= 0
    np.testing.assert_allclose(W[kn.CMD], sol.x, atol=CMD_TOL_RAD_S)


def test_the_recorded_stalls_solve_to_the_oracles_answer():
    """tests/data/boxqp_stalls.npz: Eq. (10) problems on which one mju_boxQP call stopped
    0.1-0.8 rad/s short; with its restarts solve_eq10 reaches piqp's answer."""
    data = np.load(STALLS)
    solver = PiqpBoxSolver(7)
    for i in range(len(data["P"])):
        P, c, lo, hi = data["P"][i], data["c"][i], data["lower"][i], data["upper"][i]
        W = np.zeros((kn.N_ROWS, 7))
        W[kn.C], W[kn.LO], W[kn.HI], W[kn.HI_QP], W[kn.X] = c, lo, hi, hi, data["x0"][i]
        rank, _ = solve_eq10(W, P.copy(), np.zeros((7, 14)), 7)
        sol = solver.solve(BoxQp(P, c, lo, hi))
        assert rank >= 0 and sol.found
        np.testing.assert_allclose(W[kn.CMD], np.clip(sol.x, lo, hi), atol=CMD_TOL_RAD_S)
        assert np.max(np.abs(data["x_raw"][i] - sol.x)) > 0.05  # one call alone is far off
