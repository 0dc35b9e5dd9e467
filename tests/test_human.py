import math

import numpy as np
import pytest

from safety_sim.human import HumanMotion, HumanScript, Phase


def _motion(*phases, start=(3.0, 0.0), heading=180.0):
    return HumanMotion(HumanScript(start, heading, tuple(phases)))


def _root_xy(m: HumanMotion, t: float) -> np.ndarray:
    return m.body_poses(t)["human_root"].pos_m[:2]


def _heading(m: HumanMotion, t: float) -> float:
    """The root's yaw [rad] from its quaternion (a rotation about z)."""
    w, _, _, z = m.body_poses(t)["human_root"].quat_wxyz
    return 2 * math.atan2(z, w)


def _arm_direction(m: HumanMotion, t: float, side: str) -> tuple[np.ndarray, np.ndarray]:
    """(shoulder [m], unit direction of the upper arm) of arm ``side`` ("l" or "r")."""
    poses = m.body_poses(t)
    shoulder = poses[f"human_upper_arm_{side}"].pos_m
    arm = poses[f"human_lower_arm_{side}"].pos_m - shoulder
    return shoulder, arm / np.linalg.norm(arm)


def test_walk_reaches_target_at_speed():
    m = _motion(Phase("walk", to_m=(1.0, 0.0), speed_m_s=1.6))
    assert m.duration_s == pytest.approx(2.0 / 1.6)
    np.testing.assert_allclose(_root_xy(m, 0.5), [3.0 - 0.8, 0.0])
    np.testing.assert_allclose(_root_xy(m, 10.0), [1.0, 0.0])


def test_phases_in_order_pause_turn():
    m = _motion(Phase("pause", duration_s=1.0), Phase("turn", heading_deg=0.0, duration_s=2.0))
    assert _heading(m, 0.5) == pytest.approx(np.pi)
    assert abs(np.cos(_heading(m, 3.5)) - 1.0) < 1e-9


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
    np.testing.assert_allclose(_arm_direction(m, 1.0, "l")[1], [0, 0, -1], atol=1e-12)  # hangs
    shoulder, direction = _arm_direction(m, 0.5, "l")  # fully reached: points at the target
    to_target = np.subtract((2.0, 1.0, 1.0), shoulder)
    np.testing.assert_allclose(direction, to_target / np.linalg.norm(to_target), atol=1e-9)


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
    hang = np.array([0.0, 0.0, -1.0])
    for t in (0.2, 0.7):  # part way up, part way down: toward the target, in its plane
        shoulder, direction = _arm_direction(m, t, "l")
        normal = np.cross(hang, np.subtract(target, shoulder))
        assert np.linalg.norm(np.cross(hang, direction)) > 0.1
        assert abs(direction @ normal) < 1e-12
        np.testing.assert_allclose(_arm_direction(m, t, "r")[1], hang, atol=1e-12)
    for t in (-1.0, 5.0):  # before (the first phase's start) and after: both arms hang
        for side in ("l", "r"):
            np.testing.assert_allclose(_arm_direction(m, t, side)[1], hang, atol=1e-12)


def test_after_the_script_the_human_stands_still():
    m = _motion(Phase("walk", to_m=(1.0, 0.0), speed_m_s=1.0))
    after = m.body_poses(2.5)
    for name, pose in m.body_poses(100.0).items():
        assert np.array_equal(np.concatenate(pose), np.concatenate(after[name])), name
    np.testing.assert_allclose(after["human_root"].pos_m, [1.0, 0.0, 0.0], atol=1e-12)
