"""The robot interface of the step: the rate limiter (``robot.rate_limit_kernel``) and the
velocity-tracking torque loop (``mj_mulM`` + ``robot.torque_kernel``), driven here from Python
in the step's order (mj_step1, rate limiter, τ = M·q̈ + bias clipped, mj_step2)."""

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety_sim.braking import PANDA_LIMITS, JointLimits
from safety_sim.human import BodyPose
from safety_sim.robot import FrankaVelocityInterface, RateLimiter, rate_limit_kernel, torque_kernel
from safety_sim.setup_ik import HOME_Q_RAD
from safety_sim.sim import Simulation

DT_S = 0.001
_NO_F, _NO_I = np.zeros(0), np.zeros(0, dtype=np.int64)  # no torque loop


def _limit(rl: RateLimiter, cmd) -> tuple[np.ndarray, bool]:
    """One rate-limiter step on ``rl``'s state, as the step does it; (v, limited)."""
    h2 = (1.5 * rl.dt_s) ** 2
    v, a, limited = rate_limit_kernel(
        np.asarray(cmd, float), rl.qd_rad_s, rl.qdd_rad_s2, rl.lim3, rl.dt_s, h2, 0.0, _NO_F,
        _NO_I, _NO_F,
    )  # fmt: skip
    rl.qd_rad_s[:], rl.qdd_rad_s2[:] = v, a
    return v, bool(limited)


def _reference(lim: JointLimits, dt: float, qd, qdd, cmd) -> tuple[np.ndarray, np.ndarray, bool]:
    """The rate limiter as numpy: the acceleration toward the command kept to what can still
    be ramped to zero before reaching it (x²/(2 q⃛) + 1.5·x·Δt ≤ |Δv|), within one jerk step of
    the last acceleration and ±q̈_max; the velocity within ±q̇_max. Returns (v, a, limited)."""
    dv = cmd - qd
    j = lim.qddd_max_rad_s3
    a_nov = j * (np.sqrt((1.5 * dt) ** 2 + 2.0 * np.abs(dv) / j) - 1.5 * dt)
    a = np.clip(dv / dt, -a_nov, a_nov)
    a = np.clip(a, qdd - j * dt, qdd + j * dt)
    a = np.clip(a, -lim.qdd_max_rad_s2, lim.qdd_max_rad_s2)
    v = np.clip(qd + a * dt, -lim.qd_max_rad_s, lim.qd_max_rad_s)
    return v, (v - qd) / dt, bool(np.abs(v - cmd).max() > 1e-9)


def _slow_limits() -> JointLimits:
    lim = PANDA_LIMITS
    rows = (lim.q_min_rad, lim.q_max_rad, lim.qd_max_rad_s, lim.qdd_max_rad_s2, lim.qddd_max_rad_s3)
    return JointLimits(*(np.asarray(a) * 0.01 for a in rows))


@pytest.mark.parametrize("limits", [PANDA_LIMITS, _slow_limits()], ids=["panda", "slow"])
def test_rate_limiter_agrees_with_the_numpy_formula(limits):
    """Steps, holds and tiny changes: the kernel's velocity and acceleration follow the
    formula (each step from the kernel's own state, so errors cannot accumulate unseen)."""
    rng = np.random.default_rng(3)
    rl = RateLimiter(limits, DT_S)
    cmd, limited = np.zeros(7), 0
    for i in range(3000):
        if i % int(rng.integers(1, 60)) == 0:
            cmd = rng.uniform(-3, 3, 7) * rng.choice([0.0, 1e-12, 0.1, 1.0])
        v_ref, a_ref, lim_ref = _reference(limits, DT_S, rl.qd_rad_s, rl.qdd_rad_s2, cmd)
        v, got_limited = _limit(rl, cmd)
        np.testing.assert_allclose(v, v_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rl.qdd_rad_s2, a_ref, rtol=1e-9, atol=1e-6)
        assert got_limited == lim_ref or abs(np.abs(v_ref - cmd).max() - 1e-9) < 1e-11
        limited += got_limited
    assert 0 < limited < 3000


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.floats(-3, 3), min_size=7, max_size=7), min_size=2, max_size=30))
def test_rate_limiter_respects_table_one(commands):
    lim = PANDA_LIMITS
    rl = RateLimiter(lim, DT_S)
    prev_v, prev_a = np.zeros(7), np.zeros(7)
    for cmd in commands:
        for _ in range(5):
            v, _ = _limit(rl, cmd)
            a = (v - prev_v) / DT_S
            assert np.all(np.abs(v) <= lim.qd_max_rad_s + 1e-12)
            assert np.all(np.abs(a) <= lim.qdd_max_rad_s2 + 1e-6)
            assert np.all(np.abs(a - prev_a) / DT_S <= lim.qddd_max_rad_s3 * (1 + 1e-6) + 1e-3)
            prev_v, prev_a = v.copy(), a


def test_rate_limiter_reaches_a_held_command_without_overshoot():
    rl = RateLimiter(PANDA_LIMITS, DT_S)
    cmd = np.array([1.0, -0.5, 0.8, -1.2, 2.0, -2.5, 0.3])
    vs = np.array([_limit(rl, cmd)[0] for _ in range(600)])
    assert np.all(np.sign(cmd) * vs <= np.abs(cmd) + 1e-9)  # never beyond the command
    np.testing.assert_allclose(vs[-1], cmd, atol=1e-9)
    assert not _limit(rl, cmd)[1]  # reached: no longer limited


def test_rate_limiter_flags_only_changed_commands():
    rl = RateLimiter(PANDA_LIMITS, DT_S)
    assert not _limit(rl, np.zeros(7))[1]
    assert _limit(rl, np.full(7, 1.0))[1]  # a velocity step: infeasible, limited
    rl.reset()
    assert np.all(rl.qd_rad_s == 0.0) and np.all(rl.qdd_rad_s2 == 0.0)


def _sim(scene):
    sim = Simulation(scene)
    far = {"human_root": BodyPose(np.array([3.0, 0, 0]), np.array([1.0, 0, 0, 0]))}
    sim.reset(HOME_Q_RAD, far)
    return sim


def _run(sim, cmd, steps):
    """The step's robot interface for ``steps`` steps of the command ``cmd``; returns how
    many steps saturated a torque."""
    m, d, robot = sim.model, sim.data, sim.robot
    lim3, h2, kv, nv_vec, nv_res, bias, tau_max, act, ctrl, rl_qd, rl_qdd = robot.arrays(d)
    saturated = 0
    for _ in range(steps):
        mujoco.mj_step1(m, d)
        v, a, _ = rate_limit_kernel(
            np.asarray(cmd, float), rl_qd, rl_qdd, lim3, sim.dt_s, h2, kv, d.qvel, robot.dof,
            nv_vec,
        )  # fmt: skip
        rl_qd[:], rl_qdd[:] = v, a
        mujoco.mj_mulM(m, d, nv_res, nv_vec)
        _, sat = torque_kernel(nv_res, bias, robot.dof, tau_max, act, ctrl)
        saturated += sat
        mujoco.mj_step2(m, d)
    return saturated


def test_torque_loop_holds_still_against_gravity(scene):
    sim = _sim(scene)
    assert _run(sim, np.zeros(7), 500) == 0
    assert np.max(np.abs(sim.robot.qd_rad_s)) < 1e-4
    np.testing.assert_allclose(sim.robot.q_rad, HOME_Q_RAD, atol=1e-4)


def test_torque_loop_tracks_a_velocity_command(scene):
    sim = _sim(scene)
    cmd = np.array([0.5, -0.3, 0.2, 0.4, -0.5, 0.3, 0.6])
    _run(sim, cmd, 400)
    np.testing.assert_allclose(sim.robot.qd_rad_s, cmd, atol=2e-3)
    assert np.all(np.abs(sim.data.ctrl) <= scene.index.tau_max_nm + 1e-9)


def test_torques_are_clipped_to_menagerie_ranges(scene):
    sim = _sim(scene)
    sim.robot.kv_per_s = 1e5  # demand absurd torques
    assert _run(sim, np.full(7, 2.0), 50) > 0
    assert np.all(np.abs(sim.data.ctrl) <= scene.index.tau_max_nm + 1e-9)


def test_int32_addresses_reach_the_kernels_as_int64(scene):
    ix = scene.index
    d = mujoco.MjData(scene.model)
    robot = FrankaVelocityInterface(
        scene.model, d, ix.robot_qpos_adr, ix.robot_dof_adr.astype(np.int32),
        ix.robot_actuators.astype(np.int32), PANDA_LIMITS, ix.tau_max_nm,
    )  # fmt: skip
    assert robot.dof.dtype == np.int64 and robot.arrays(d)[7].dtype == np.int64
    mujoco.mj_forward(scene.model, d)
    _, _, _, _, nv_res, bias, tau_max, act, ctrl, _, _ = robot.arrays(d)
    tau, _ = torque_kernel(nv_res, bias, robot.dof, tau_max, act, ctrl)
    assert np.all(np.isfinite(tau)) and np.array_equal(ctrl[act], tau)


def test_measured_state_is_a_snapshot_not_a_view(scene):
    sim = _sim(scene)
    q, qd = sim.robot.q_rad, sim.robot.qd_rad_s
    assert not np.shares_memory(q, sim.data.qpos) and not np.shares_memory(qd, sim.data.qvel)
    before = q.copy()
    sim.data.qpos[sim.robot.qpos_adr] += 0.1
    assert np.array_equal(q, before)


def _torque_limited(payload_kg):
    from safety_sim.scene import SceneConfig, build_scene

    sim = Simulation(build_scene(SceneConfig(payload_kg=payload_kg)), plant="torque_limited")
    far = {"human_root": BodyPose(np.array([3.0, 0, 0]), np.array([1.0, 0, 0, 0]))}
    sim.reset(HOME_Q_RAD, far)
    return sim


@pytest.mark.parametrize("payload_kg", [0.0, 3.0])
def test_torque_limited_plant_tracks_within_torque_and_torque_rate_limits(payload_kg):
    """No Table I clamp, only τ_max and τ̇_max: the wrist accelerates beyond Table I's
    20 rad/s², every torque stays in range and changes at most τ̇_max·Δt per step, and the
    command is reached and held (gravity with the payload compensated)."""
    from safety_sim.braking import PANDA_TAU_RATE_MAX_NM_S

    sim = _torque_limited(payload_kg)
    tau_max = sim.scene.index.tau_max_nm
    cmd = np.array([0.5, -0.3, 0.2, 0.4, -0.5, 0.3, 1.5])
    prev, qd7 = sim.data.ctrl[sim.robot.actuators].copy(), []
    for _ in range(400):
        _run(sim, cmd, 1)
        tau = sim.data.ctrl[sim.robot.actuators]
        assert np.all(np.abs(tau) <= tau_max + 1e-9)
        assert np.all(np.abs(tau - prev) <= PANDA_TAU_RATE_MAX_NM_S * sim.dt_s + 1e-9)
        prev = tau.copy()
        qd7.append(sim.robot.qd_rad_s[6])
    assert np.max(np.diff(qd7)) / sim.dt_s > PANDA_LIMITS.qdd_max_rad_s2[6]
    np.testing.assert_allclose(sim.robot.qd_rad_s, cmd, atol=2e-3)


def test_torque_limited_stop_brakes_along_the_velocity_without_overshoot():
    """The plant's stop (command 0) from a uniform 0.8 rad/s: every joint reaches rest with
    no sign change beyond the stopped band, and q̈ points against q̇ while braking."""
    sim = _torque_limited(0.0)
    qd0 = np.full(7, 0.8)
    sim.data.qvel[sim.robot.dof_adr] = qd0
    mujoco.mj_forward(sim.model, sim.data)
    sim.robot.hold()
    speeds = []
    for _ in range(400):
        _run(sim, np.zeros(7), 1)
        speeds.append(sim.robot.qd_rad_s)
    speeds = np.array(speeds)
    assert np.all(np.abs(speeds[-1]) <= 0.01)
    assert np.all(speeds >= -0.01)  # no reversal past the stopped band
    ratio = speeds[50] / qd0  # braking along q̇'s own direction: one ratio for every joint
    assert np.ptp(ratio) < 0.05 and ratio.max() < 1.0
