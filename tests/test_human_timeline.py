"""HumanMotion.pose_blocks: every row bit-identical to body_poses, which the closed loop used."""

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safety_sim.human as human
from safety_sim.errors import SafetySimError
from safety_sim.human import HumanMotion, HumanScript, Phase
from safety_sim.scenario import list_scenarios, load_scenario
from safety_sim.scene import PHYSICS_TIMESTEP_S

DT_S = PHYSICS_TIMESTEP_S


def _motion(*phases, start=(3.0, 0.0), heading=180.0):
    return HumanMotion(HumanScript(start, heading, tuple(phases)))


def _rows(poses) -> np.ndarray:
    """What Simulation.set_human writes: the BodyPoses' block, or the plain dict's rows."""
    block = getattr(poses, "block", None)
    if block is not None:
        return block
    return np.array([np.concatenate(p) for p in poses.values()])


def _reference(motion: HumanMotion, t_s) -> np.ndarray:
    """body_poses at every time, as the loop calls it (Python floats)."""
    return np.array([_rows(motion.body_poses(float(t))) for t in t_s]).reshape(-1, 5, 7)


def _loop_times(n_steps: int) -> np.ndarray:
    """The runner's times ``i * dt`` (the same floats as numpy's int * float)."""
    return np.arange(n_steps) * DT_S


def _assert_identical(motion: HumanMotion, t_s, reference: HumanMotion | None = None) -> None:
    """pose_blocks of ``motion`` equals body_poses of a separate instance (own caches)."""
    blocks = motion.pose_blocks(np.asarray(t_s, dtype=float))
    expected = _reference(reference or HumanMotion(motion.script), t_s)
    assert blocks.shape == expected.shape
    bad = np.flatnonzero(~(blocks == expected).all(axis=(1, 2)))
    assert bad.size == 0, (
        f"{bad.size} times differ, first t = {np.asarray(t_s)[bad[:3]]}, "
        f"max |diff| = {np.abs(blocks - expected).max():.3g}"
    )


def _scenario_humans():
    for scenario in list_scenarios():
        for k, spec in enumerate((scenario.human, *scenario.other_humans)):
            yield pytest.param(scenario, spec, id=f"{scenario.name}-{k}")


@pytest.mark.parametrize(("scenario", "spec"), list(_scenario_humans()))
def test_every_step_of_every_library_human(scenario, spec):
    motion = HumanMotion(spec.script())  # as ClosedLoop builds it
    # the run's steps, and half a second past the script when the run stops before it ends
    n_steps = int(round(max(scenario.duration_s, motion.duration_s + 0.5) / DT_S))
    t_s = _loop_times(n_steps)
    blocks = motion.pose_blocks(t_s)
    reference = HumanMotion(spec.script())
    for i in range(n_steps):
        assert np.array_equal(blocks[i], _rows(reference.body_poses(i * DT_S))), i * DT_S


# Scripts covering each branch of _fast_poses / _arm_geometry / _arm_rows.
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
    ends = [t0 + duration for t0, duration, _ in motion._starts]
    around = [np.nextafter(e, d) for e in ends for d in (-np.inf, np.inf)]
    extra = [0.0, -0.0, -1.0, *ends, *around, motion.duration_s + 1e6]
    _assert_identical(motion, np.concatenate([steps, extra]))


def test_times_in_any_order_and_repeated():
    motion = _EDGE_SCRIPTS["walk_and_turn_with_raised_arms"]
    t_s = np.random.default_rng(3).uniform(-0.5, motion.duration_s + 0.5, 2000)
    _assert_identical(motion, np.concatenate([t_s, t_s[::-1], t_s[:10]]))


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
    ends = [t0 + duration for t0, duration, _ in motion._starts]
    _assert_identical(motion, [*t_s, *ends, 0.0])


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


def test_body_poses_unchanged_after_pose_blocks():
    motion = _EDGE_SCRIPTS["walk_and_turn_with_raised_arms"]
    t_s = _loop_times(1500)
    before = _reference(HumanMotion(motion.script), t_s)
    motion.pose_blocks(t_s)
    assert np.array_equal(_reference(motion, t_s), before)


# Negative twins: the comparisons above can fail.


def test_a_perturbed_phase_gives_different_rows():
    """A walk target 1 nm off changes the rows: the exact comparison sees such a difference."""
    original = _EDGE_SCRIPTS["walk_and_turn_with_raised_arms"]
    phases = list(original.script.phases)
    x, y = phases[2].to_m
    phases[2] = Phase("walk", to_m=(x + 1e-9, y), speed_m_s=phases[2].speed_m_s)
    perturbed = HumanMotion(HumanScript(original.script.start_xy_m, 180.0, tuple(phases)))
    t_s = _loop_times(int(original.duration_s / DT_S))
    with pytest.raises(AssertionError, match="times differ"):
        _assert_identical(perturbed, t_s, reference=HumanMotion(original.script))


@pytest.mark.skipif(human._dot_order() != 1, reason="numpy's dot is not fused on this host")
def test_the_norm_needs_numpys_fused_dot():
    """Summing the norm's squares plainly (as the Python floats would) misses body_poses by an
    ulp at some steps of a walk with raised arms: the kernel's FMA is what makes it exact."""
    motion = _EDGE_SCRIPTS["walk_and_turn_with_raised_arms"]
    t_s = _loop_times(int(round(motion.duration_s / DT_S)))
    ends, table, kinds, arms, end_rows = motion._timeline_arrays()
    offsets = human._SHOULDER_OFFSETS_M
    out = {}
    for fused in (True, False):
        out[fused] = np.empty((t_s.size, 5, 7))
        human._pose_blocks_kernel(
            t_s, ends, table, kinds, arms, offsets, end_rows, fused, out[fused]
        )
    expected = _reference(HumanMotion(motion.script), t_s)
    assert np.array_equal(out[True], expected)
    differ = ~(out[False] == expected).all(axis=(1, 2))
    assert differ.any()
    assert np.abs(out[False] - expected).max() < 1e-14  # an ulp or so, not a bug


def test_fallback_without_a_matching_dot(monkeypatch):
    monkeypatch.setattr(human, "_DOT_ORDER", [-1])
    _assert_identical(_EDGE_SCRIPTS["walk_and_turn_with_raised_arms"], _loop_times(400))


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
    assert np.array_equal(blocks[-1], _rows(rows[-1]))


@pytest.mark.parametrize("name", ["two_humans", "paper_fig6_work_nearby", "reach_into_path"])
@pytest.mark.parametrize("chunk_steps", [7, 1000])
def test_timeline_writes_what_the_loop_wrote_per_step(name, chunk_steps):
    """HumanTimeline (what the runner writes) against body_poses per step, through a Simulation:
    the mocap state after every step is the same, and a skipped write (None) is a pause."""
    from safety_sim.human import HumanTimeline
    from safety_sim.runner import ClosedLoop

    loop = ClosedLoop(load_scenario(name))
    fresh = ClosedLoop(load_scenario(name))  # body_poses caches per object: keep them apart
    tl = HumanTimeline(loop.humans, loop.dt_s, chunk_steps=chunk_steps)
    sim_a, sim_b = loop.sim, fresh.sim
    sim_a.reset(loop.q0_rad, loop.human_poses(0.0))
    sim_b.reset(fresh.q0_rad, fresh.human_poses(0.0))
    skipped = 0
    for i in range(3000):
        block = tl.block(i)
        if block is None:
            skipped += 1
            p, q = fresh.human_poses(i * DT_S), fresh.human_poses((i - 1) * DT_S)
            assert all(np.array_equal(np.r_[p[n]], np.r_[q[n]]) for n in tl.names)
        else:
            sim_a.set_human_block(tl.names, block)
        sim_b.set_human(fresh.human_poses(i * DT_S))
        assert np.array_equal(sim_a.data.mocap_pos, sim_b.data.mocap_pos), i
        assert np.array_equal(sim_a.data.mocap_quat, sim_b.data.mocap_quat), i
    if name == "reach_into_path":  # it pauses before reaching: the skip path is exercised
        assert skipped > 0
