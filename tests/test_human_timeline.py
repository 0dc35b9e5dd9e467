"""HumanMotion's poses (pose_blocks, body_poses, HumanTimeline) against a numpy oracle.

The package computes every pose with one kernel; the oracle below is the straightforward
formulation (each phase in turn from the script's start, a rotation matrix, a slerp, a
shortest-arc quaternion in numpy). They agree within ``ATOL`` (1e-12 m and 1e-12 in the
quaternions); what shares the kernel (body_poses, the timeline) agrees bit for bit.
"""

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safety_sim.human as human
from safety_sim.errors import SafetySimError
from safety_sim.human import ARMS, HumanMotion, HumanScript, Phase
from safety_sim.scenario import list_scenarios, load_scenario
from safety_sim.scene import PHYSICS_TIMESTEP_S

DT_S = PHYSICS_TIMESTEP_S
ATOL = 1e-12
HANG = np.array([0.0, 0.0, -1.0])
SHOULDER_M = {"left": np.array([0.0, 0.21, 1.42]), "right": np.array([0.0, -0.21, 1.42])}
ARM_M = 0.30


# The oracle. Scalar trigonometry is math's (libm's, as the kernel's): numpy's float64 sin/cos
# may be its own SIMD code on some hosts, and the slerp of a target straight above a shoulder
# (ω = π, sin ω ≈ 1e-16) turns an ulp of it into a different arm.


def _smooth(s: float) -> float:
    return 0.5 - 0.5 * math.cos(math.pi * min(max(s, 0.0), 1.0))


def _oracle_state(script: HumanScript, t_s: float):
    """(root xy, heading, reach per arm, target per arm) at ``t_s``: the phases before it
    completed, the one running at it a fraction of the way."""
    xy = np.array(script.start_xy_m, dtype=float)
    heading = math.radians(script.heading_deg)
    reach = dict.fromkeys(ARMS, 0.0)
    targets: dict = dict.fromkeys(ARMS)
    t0 = 0.0
    for p in script.phases:
        if p.kind == "walk":  # the package's rounding of the length, so that a phase boundary
            dx, dy = p.to_m[0] - xy[0], p.to_m[1] - xy[1]  # falls on the very same float
            duration = math.sqrt(dx * dx + dy * dy) / p.speed_m_s
        else:
            duration = p.duration_s
        running = t_s < t0 + duration
        s = 1.0 if not running or duration <= 0 else min(1.0, max(0.0, t_s - t0) / duration)
        if p.kind == "walk":
            xy = xy + s * (np.asarray(p.to_m) - xy)
        elif p.kind == "turn":
            delta = (math.radians(p.heading_deg) - heading + math.pi) % (2 * math.pi) - math.pi
            heading = heading + s * delta
        elif p.kind == "reach":
            targets[p.arm] = np.asarray(p.target_m, dtype=float)
            reach[p.arm] += _smooth(s) * (1.0 - reach[p.arm])
        elif p.kind == "retract":
            reach[p.arm] *= 1.0 - _smooth(s)
        if running:
            break
        t0 += duration
    return xy, heading, reach, targets


def _slerp(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    omega = math.acos(max(-1.0, min(1.0, float(a @ b))))
    if omega < 1e-9:
        return b
    return (math.sin((1 - s) * omega) * a + math.sin(s * omega) * b) / math.sin(omega)


def _quat_from_to(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c = float(a @ b)
    if c < -1.0 + 1e-9:  # opposite: half a turn about an axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return np.r_[0.0, axis / np.linalg.norm(axis)]
    q = np.r_[1.0 + c, np.cross(a, b)]
    return q / np.linalg.norm(q)


def oracle_rows(script: HumanScript, t_s: float) -> np.ndarray:
    """(5, 7) rows (x y z qw qx qy qz): root, upper and lower left arm, upper and lower right."""
    xy, heading, reach, targets = _oracle_state(script, t_s)
    c, s = math.cos(heading), math.sin(heading)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    root = np.array([xy[0], xy[1], 0.0])
    rows = [np.r_[root, math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)]]
    for arm in ARMS:
        shoulder = root + rot @ SHOULDER_M[arm]
        direction = HANG
        if targets[arm] is not None and reach[arm] > 0.0:
            to_target = targets[arm] - shoulder
            norm = np.linalg.norm(to_target)
            if norm > 1e-6:
                direction = _slerp(HANG, to_target / norm, reach[arm])
        q = _quat_from_to(HANG, direction)
        rows += [np.r_[shoulder, q], np.r_[shoulder + ARM_M * direction, q]]
    return np.array(rows)


def _motion(*phases, start=(3.0, 0.0), heading=180.0):
    return HumanMotion(HumanScript(start, heading, tuple(phases)))


def _loop_times(n_steps: int) -> np.ndarray:
    """The runner's times ``i * dt`` (the same floats as numpy's int * float)."""
    return np.arange(n_steps) * DT_S


def _ends(motion: HumanMotion) -> list[float]:
    return motion.ends_s.tolist()


def _assert_matches_oracle(motion: HumanMotion, t_s, script: HumanScript | None = None) -> None:
    """pose_blocks of ``motion`` within ATOL of the oracle for ``script`` (its own)."""
    t_s = np.asarray(t_s, dtype=float)
    blocks = motion.pose_blocks(t_s)
    expected = np.array([oracle_rows(script or motion.script, t) for t in t_s.tolist()])
    assert blocks.shape == expected.shape == (len(t_s), 5, 7)
    diff = np.abs(blocks - expected).max(axis=(1, 2)) if len(t_s) else np.zeros(0)
    bad = np.flatnonzero(~(diff <= ATOL))
    assert bad.size == 0, (
        f"{bad.size} times differ, first t = {t_s[bad[:3]]}, max |diff| = {diff.max():.3g}"
    )


def _scenario_humans():
    for scenario in list_scenarios():
        for k, spec in enumerate((scenario.human, *scenario.other_humans)):
            yield pytest.param(scenario, spec, id=f"{scenario.name}-{k}")


@pytest.mark.parametrize(("scenario", "spec"), list(_scenario_humans()))
def test_every_library_human_against_the_oracle(scenario, spec):
    motion = HumanMotion(spec.script())  # as ClosedLoop builds it
    # the run's steps, and half a second past the script when the run stops before it ends
    n_steps = int(round(max(scenario.duration_s, motion.duration_s + 0.5) / DT_S))
    t_s = _loop_times(n_steps)
    ends = _ends(motion)
    around = [np.nextafter(e, d) for e in ends for d in (-np.inf, np.inf)]
    _assert_matches_oracle(motion, np.concatenate([t_s[::4], ends, around]))
    blocks = motion.pose_blocks(t_s)  # body_poses is the same kernel: bit for bit
    fresh = HumanMotion(spec.script())
    for i in range(0, n_steps, 97):
        rows = [np.concatenate(p) for p in fresh.body_poses(i * DT_S).values()]
        assert np.array_equal(blocks[i], rows), i * DT_S


# Scripts covering each branch of the kernels.
_EDGE_SCRIPTS = {
    "walk_turn_wrap": _motion(
        Phase("walk", to_m=(1.0, 0.4), speed_m_s=1.3),
        Phase("turn", heading_deg=-170.0, duration_s=0.4),  # 180 -> -170 the short way
        Phase("turn", heading_deg=540.0, duration_s=0.3),
    ),
    "zero_durations": _motion(
        Phase("walk", to_m=(3.0, 0.0)),  # already there: 0 s
        Phase("pause", duration_s=0.0),
        Phase("reach", arm="left", target_m=(2.0, 1.0, 1.0), duration_s=0.0),
        Phase("pause", duration_s=0.2),
    ),
    "walk_and_turn_with_raised_arms": _motion(
        Phase("reach", arm="right", target_m=(2.2, 0.3, 1.1), duration_s=0.3),
        Phase("reach", arm="left", target_m=(2.4, 0.9, 1.6), duration_s=0.2),
        Phase("walk", to_m=(1.2, -0.7), speed_m_s=0.9),  # shoulders move: a norm per step
        Phase("turn", heading_deg=35.0, duration_s=0.5),
        Phase("retract", arm="right", duration_s=0.25),
        Phase("walk", to_m=(0.5, 0.5), speed_m_s=1.7),
        Phase("retract", arm="left", duration_s=0.15),
    ),
    "partial_retract_then_reach_again": _motion(
        Phase("reach", arm="left", target_m=(2.5, 0.5, 0.6), duration_s=0.4),
        Phase("pause", duration_s=0.1),
        Phase("reach", arm="left", target_m=(2.5, -0.5, 1.9), duration_s=0.3),
        Phase("retract", arm="left", duration_s=0.3),
    ),
    # straight down from the right shoulder (3, -0.21, 1.42) facing -x: omega = 0
    "target_below_shoulder": _motion(
        Phase("reach", arm="right", target_m=(3.0, 0.21, 0.5), duration_s=0.2),
    ),
    # straight up: omega = pi, sin(omega) ~ 1e-16, the opposite-vectors quaternion at the end
    "target_above_shoulder": _motion(
        Phase("reach", arm="right", target_m=(3.0, 0.21, 2.5), duration_s=0.2),
    ),
    "target_at_shoulder": _motion(  # norm < 1e-6: the arm keeps hanging
        Phase("reach", arm="left", target_m=(3.0, -0.21, 1.42), duration_s=0.2),
    ),
    "no_phases": _motion(),
}


@pytest.mark.parametrize("name", list(_EDGE_SCRIPTS))
def test_edge_scripts_every_step_and_boundaries(name):
    motion = _EDGE_SCRIPTS[name]
    steps = _loop_times(int(round((motion.duration_s + 0.1) / DT_S)) + 1)
    ends = _ends(motion)
    around = [np.nextafter(e, d) for e in ends for d in (-np.inf, np.inf)]
    extra = [0.0, -0.0, -1.0, *ends, *around, motion.duration_s + 1e6]
    _assert_matches_oracle(motion, np.concatenate([steps, extra]))


def test_a_row_depends_on_its_time_only():
    motion = _EDGE_SCRIPTS["walk_and_turn_with_raised_arms"]
    t_s = np.random.default_rng(3).uniform(-0.5, motion.duration_s + 0.5, 2000)
    shuffled = np.concatenate([t_s, t_s[::-1], t_s[:10]])
    blocks = motion.pose_blocks(shuffled)
    one_by_one = np.array([motion.pose_blocks([t])[0] for t in shuffled[:50]])
    assert np.array_equal(blocks[:2000], blocks[2000:4000][::-1])
    assert np.array_equal(blocks[:10], blocks[4000:]) and np.array_equal(blocks[:50], one_by_one)
    _assert_matches_oracle(motion, t_s[:300])


_phases = st.one_of(
    st.builds(
        lambda x, y, v: Phase("walk", to_m=(x, y), speed_m_s=v),
        st.floats(-3, 3),
        st.floats(-3, 3),
        st.floats(0.2, 2.5),
    ),
    st.builds(lambda d: Phase("pause", duration_s=d), st.floats(0, 0.5)),
    st.builds(
        lambda h, d: Phase("turn", heading_deg=h, duration_s=d),
        st.floats(-720, 720),
        st.floats(0, 0.5),
    ),
    st.builds(
        lambda arm, x, y, z, d: Phase("reach", arm=arm, target_m=(x, y, z), duration_s=d),
        st.sampled_from(("left", "right")),
        st.floats(-3, 3),
        st.floats(-3, 3),
        st.floats(0, 2.5),
        st.floats(0, 0.5),
    ),
    st.builds(
        lambda arm, d: Phase("retract", arm=arm, duration_s=d),
        st.sampled_from(("left", "right")),
        st.floats(0, 0.5),
    ),
)


@settings(max_examples=60, deadline=None)
@given(
    phases=st.lists(_phases, max_size=6),
    start=st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
    heading=st.floats(-360, 360),
    t_s=st.lists(st.floats(-1, 12), min_size=1, max_size=40),
)
def test_random_scripts_at_random_times(phases, start, heading, t_s):
    motion = HumanMotion(HumanScript(start, heading, tuple(phases)))
    _assert_matches_oracle(motion, [*t_s, *_ends(motion), 0.0])


def test_shape_order_and_input_checks():
    motion = _EDGE_SCRIPTS["partial_retract_then_reach_again"]
    blocks = motion.pose_blocks([0.0, 0.5])  # a list is accepted
    assert blocks.shape == (2, 5, 7) and blocks.dtype == np.float64
    poses = motion.body_poses(0.5)
    for row, name in enumerate(human._BODY_NAMES):  # the rows follow the body names
        assert np.array_equal(blocks[1, row], np.concatenate(poses[name]))
    assert motion.pose_blocks(np.empty(0)).shape == (0, 5, 7)
    with pytest.raises(SafetySimError, match="shape"):
        motion.pose_blocks(np.zeros((3, 2)))


def test_body_poses_is_the_kernels_row():
    motion = _EDGE_SCRIPTS["partial_retract_then_reach_again"]
    t_s = _loop_times(int(round((motion.duration_s + 0.2) / DT_S)))
    blocks = motion.pose_blocks(t_s)
    for i, t in enumerate(t_s.tolist()):
        poses = motion.body_poses(t, "human2_")
        assert list(poses) == [n.replace("human_", "human2_") for n in human._BODY_NAMES]
        assert np.array_equal([np.concatenate(p) for p in poses.values()], blocks[i])


def test_body_poses_hold_the_oracles_state():
    """The root at the oracle's position and heading, each arm turned from hanging toward its
    target by the oracle's reach (the slerp's fraction of the angle), every row within ATOL of
    the oracle's, as body_poses and pose_blocks give them."""
    motion = _EDGE_SCRIPTS["walk_and_turn_with_raised_arms"]
    for t in np.linspace(-0.1, motion.duration_s + 0.1, 37).tolist():
        xy, heading, reach, targets = _oracle_state(motion.script, t)
        poses = motion.body_poses(t)
        rows = np.array([np.concatenate(p) for p in poses.values()])
        assert np.array_equal(rows, motion.pose_blocks([t])[0])
        np.testing.assert_allclose(rows, oracle_rows(motion.script, t), rtol=0, atol=ATOL)
        root = poses["human_root"]
        np.testing.assert_allclose(root.pos_m, [*xy, 0.0], rtol=0, atol=ATOL)
        half = heading / 2
        expected_quat = [math.cos(half), 0.0, 0.0, math.sin(half)]
        np.testing.assert_allclose(root.quat_wxyz, expected_quat, rtol=0, atol=ATOL)
        for arm, side in zip(ARMS, "lr", strict=True):
            shoulder = poses[f"human_upper_arm_{side}"].pos_m
            direction = (poses[f"human_lower_arm_{side}"].pos_m - shoulder) / ARM_M
            if targets[arm] is None or reach[arm] == 0.0:
                np.testing.assert_allclose(direction, HANG, rtol=0, atol=ATOL)
                continue
            full = _angle(HANG, targets[arm] - shoulder)
            assert _angle(HANG, direction) == pytest.approx(reach[arm] * full, abs=1e-9)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """The angle [rad] between two vectors (atan2: accurate near 0 and π)."""
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))


# Negative twin: the comparison above can fail.


def test_a_perturbed_phase_is_seen_by_the_oracle_comparison():
    """A walk target 1 nm off moves the rows by far more than ATOL: the comparison sees it."""
    original = _EDGE_SCRIPTS["walk_and_turn_with_raised_arms"]
    phases = list(original.script.phases)
    x, y = phases[2].to_m
    phases[2] = Phase("walk", to_m=(x + 1e-9, y), speed_m_s=phases[2].speed_m_s)
    perturbed = HumanMotion(HumanScript(original.script.start_xy_m, 180.0, tuple(phases)))
    t_s = _loop_times(int(original.duration_s / DT_S))[::5]
    with pytest.raises(AssertionError, match="times differ"):
        _assert_matches_oracle(perturbed, t_s, script=original.script)


def test_benchmark_pose_blocks_vs_body_poses():
    """Not timed: prints the per-time cost of both over one 6000-step run (``pytest -s``)."""
    spec = load_scenario("paper_fig6_work_nearby").human
    t_s = _loop_times(6000)
    HumanMotion(spec.script()).pose_blocks(t_s[:2])  # numba's cache load: once per process
    ahead, motion = HumanMotion(spec.script()), HumanMotion(spec.script())
    c0 = time.perf_counter()
    blocks = ahead.pose_blocks(t_s)  # a fresh motion: with its one-off setup
    c1 = time.perf_counter()
    rows = [motion.body_poses(i * DT_S) for i in range(t_s.size)]
    c2 = time.perf_counter()
    per_block, per_call = (c1 - c0) / t_s.size * 1e6, (c2 - c1) / t_s.size * 1e6
    print(
        f"\nhuman poses over {t_s.size} steps: pose_blocks {per_block:.3f} us/step, "
        f"body_poses {per_call:.2f} us/step ({per_call / per_block:.0f}x)"
    )
    assert np.array_equal(blocks[-1], [np.concatenate(p) for p in rows[-1].values()])


@pytest.mark.parametrize("name", ["two_humans", "paper_fig6_work_nearby", "reach_into_path"])
@pytest.mark.parametrize("chunk_steps", [7, 1000])
def test_timeline_rows_are_the_body_poses_of_every_step(name, chunk_steps):
    """HumanTimeline (what the step writes to the mocap bodies) against body_poses per step, as
    the runner builds the humans, read in windows of 37 steps: the same rows in the order of its
    names, and a row marked the same is one equal to the step before."""
    from safety_sim.human import HumanTimeline
    from safety_sim.scene import human_prefix

    scenario = load_scenario(name)
    specs = (scenario.human, *scenario.other_humans)
    humans = [(human_prefix(i), HumanMotion(h.script())) for i, h in enumerate(specs)]
    fresh = [(prefix, HumanMotion(m.script)) for prefix, m in humans]
    tl = HumanTimeline(humans, DT_S, chunk_steps=chunk_steps)
    assert len(tl.names) == 5 * len(humans)
    previous, skipped = None, 0
    for first in range(0, 2997, 37):
        rows, same = tl.window(first, first + 36)
        for i, row, unchanged in zip(range(first, first + 37), rows, same, strict=True):
            poses = {k: v for p, m in fresh for k, v in m.body_poses(i * DT_S, p).items()}
            expected = np.array([np.concatenate(poses[n]) for n in tl.names])
            assert np.array_equal(row, expected), i
            assert unchanged == (previous is not None and np.array_equal(expected, previous)), i
            skipped += unchanged
            previous = expected
    if name == "reach_into_path":  # it pauses before reaching: the same rows are marked
        assert skipped > 0
    rows, same = HumanTimeline(humans, DT_S, chunk_steps=chunk_steps).window(100, 2099)
    blocks = np.concatenate([m.pose_blocks(np.arange(100, 2100) * DT_S) for _, m in humans], 1)
    assert np.array_equal(rows, blocks)
    assert np.array_equal(same[1:], (blocks[1:] == blocks[:-1]).all(axis=(1, 2)))
