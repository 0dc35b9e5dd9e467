import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety_sim.braking import PANDA_LIMITS
from safety_sim.robot import RateLimiter
from safety_sim.setup_ik import HOME_Q_RAD
from safety_sim.sim import Simulation


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.floats(-3, 3), min_size=7, max_size=7), min_size=2, max_size=30))
def test_rate_limiter_respects_table_one(commands):
    lim = PANDA_LIMITS
    rl = RateLimiter(lim, 0.001)
    prev_v, prev_a = np.zeros(7), np.zeros(7)
    for cmd in commands:
        for _ in range(5):
            v = rl(np.array(cmd))
            a = (v - prev_v) / 0.001
            assert np.all(np.abs(v) <= lim.qd_max_rad_s + 1e-12)
            assert np.all(np.abs(a) <= lim.qdd_max_rad_s2 + 1e-6)
            assert np.all(np.abs(a - prev_a) / 0.001 <= lim.qddd_max_rad_s3 * (1 + 1e-6) + 1e-3)
            prev_v, prev_a = v, a


def test_rate_limiter_counts_only_changed_commands():
    rl = RateLimiter(PANDA_LIMITS, 0.001)
    rl(np.zeros(7))
    assert rl.limited_count == 0
    rl(np.full(7, 1.0))  # a velocity step: infeasible, limited
    assert rl.limited_count == 1


def _sim(scene, mode):
    sim = Simulation(scene, robot_mode=mode)
    from safety_sim.human import BodyPose

    sim.reset(HOME_Q_RAD, {"human_root": BodyPose(np.array([3.0, 0, 0]), np.array([1.0, 0, 0, 0]))})
    return sim


def _run(sim, cmd, steps):
    for _ in range(steps):
        sim.begin_step()
        sim.robot.apply(cmd)
        sim.end_step()


def test_torque_mode_holds_still_against_gravity(scene):
    sim = _sim(scene, "torque")
    _run(sim, np.zeros(7), 500)
    assert np.max(np.abs(sim.robot.qd_rad_s)) < 1e-4
    np.testing.assert_allclose(sim.robot.q_rad, HOME_Q_RAD, atol=1e-4)


def test_torque_mode_tracks_a_velocity_command(scene):
    sim = _sim(scene, "torque")
    cmd = np.array([0.5, -0.3, 0.2, 0.4, -0.5, 0.3, 0.6])
    _run(sim, cmd, 400)
    np.testing.assert_allclose(sim.robot.qd_rad_s, cmd, atol=2e-3)
    assert np.all(np.abs(sim.data.ctrl) <= scene.index.tau_max_nm + 1e-9)


def test_torques_are_clipped_to_menagerie_ranges(scene):
    sim = _sim(scene, "torque")
    sim.robot.kv_per_s = 1e5  # demand absurd torques
    _run(sim, np.full(7, 2.0), 50)
    assert sim.robot.torque_saturated_count > 0
    assert np.all(np.abs(sim.data.ctrl) <= scene.index.tau_max_nm + 1e-9)


def test_ideal_mode_integrates_exactly(scene):
    sim = _sim(scene, "ideal")
    cmd = np.array([0.1, 0.2, -0.1, 0.3, 0.0, -0.2, 0.5])
    _run(sim, cmd, 100)
    np.testing.assert_allclose(sim.robot.q_rad, HOME_Q_RAD + 0.1 * cmd, atol=1e-12)
    np.testing.assert_allclose(sim.robot.qd_rad_s, cmd)
    assert sim.time_s == pytest.approx(0.1)


def test_measured_state_is_a_snapshot_not_a_view(scene):
    """The runner keeps q and qd of step k after stepping: they must not follow MjData."""
    sim = _sim(scene, "torque")
    q, qd = sim.robot.q_rad, sim.robot.qd_rad_s
    assert not np.shares_memory(q, sim.data.qpos) and not np.shares_memory(qd, sim.data.qvel)
    before = q.copy()
    sim.data.qpos[sim.robot.qpos_adr] += 0.1
    assert np.array_equal(q, before)
