import numpy as np
import pytest

from safety_sim.human import HumanMotion, HumanScript, Phase


def _motion(*phases, start=(3.0, 0.0), heading=180.0):
    return HumanMotion(HumanScript(start, heading, tuple(phases)))


def test_walk_reaches_target_at_speed():
    m = _motion(Phase("walk", to_m=(1.0, 0.0), speed_m_s=1.6))
    assert m.duration_s == pytest.approx(2.0 / 1.6)
    mid = m.state(0.5)
    np.testing.assert_allclose(mid.root_xy_m, [3.0 - 0.8, 0.0])
    np.testing.assert_allclose(m.state(10.0).root_xy_m, [1.0, 0.0])


def test_phases_in_order_pause_turn():
    m = _motion(Phase("pause", duration_s=1.0), Phase("turn", heading_deg=0.0, duration_s=2.0))
    assert m.state(0.5).heading_rad == pytest.approx(np.pi)
    assert abs(np.cos(m.state(3.5).heading_rad) - 1.0) < 1e-9


def test_reach_points_the_arm_at_the_target():
    target = (2.5, 0.0, 1.2)
    m = _motion(Phase("reach", arm="right", target_m=target, duration_s=1.0))
    poses = m.body_poses(1.0)
    shoulder = poses["human_upper_arm_r"].pos_m
    elbow = poses["human_lower_arm_r"].pos_m
    direction = (elbow - shoulder) / np.linalg.norm(elbow - shoulder)
    expected = (np.array(target) - shoulder) / np.linalg.norm(np.array(target) - shoulder)
    np.testing.assert_allclose(direction, expected, atol=1e-9)
    hang = m.body_poses(0.0)
    np.testing.assert_allclose(
        hang["human_lower_arm_r"].pos_m - hang["human_upper_arm_r"].pos_m, [0, 0, -0.3], atol=1e-12
    )


def test_retract_returns_arm():
    m = _motion(
        Phase("reach", arm="left", target_m=(2.0, 1.0, 1.0), duration_s=0.5),
        Phase("retract", arm="left", duration_s=0.5),
    )
    assert m.state(1.0).reach["left"] == pytest.approx(0.0)
    assert m.state(0.5).reach["left"] == pytest.approx(1.0)


def test_quaternions_are_unit():
    m = _motion(Phase("reach", arm="left", target_m=(3.0, 2.0, 0.2), duration_s=0.7))
    for t in np.linspace(0, 0.7, 8):
        for pose in m.body_poses(float(t)).values():
            assert np.linalg.norm(pose.quat_wxyz) == pytest.approx(1.0)


def test_a_reach_keeps_its_target_through_the_retract_and_after():
    target = (2.0, 1.0, 1.0)
    m = _motion(
        Phase("reach", arm="left", target_m=target, duration_s=0.5),
        Phase("retract", arm="left", duration_s=0.5),
    )
    for t in (0.2, 0.7, 5.0):
        state = m.state(t)
        assert state.targets["left"].tolist() == list(target) and state.targets["right"] is None
    assert m.state(-1.0).targets["left"].tolist() == list(target)  # the first phase's
    assert m.state(5.0).reach == {"left": 0.0, "right": 0.0}


def test_after_the_script_the_human_stands_still():
    m = _motion(Phase("walk", to_m=(1.0, 0.0), speed_m_s=1.0))
    after = m.body_poses(2.5)
    for name, pose in m.body_poses(100.0).items():
        assert np.array_equal(np.concatenate(pose), np.concatenate(after[name])), name
    np.testing.assert_allclose(after["human_root"].pos_m, [1.0, 0.0, 0.0], atol=1e-12)
