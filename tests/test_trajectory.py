import math

import numpy as np
import pytest
from mink.lie import SO3

from safety_sim.trajectory import ShuttleTrajectory, TimeScaledReference, Trapezoid1D


def test_trapezoid_limits_and_endpoints():
    p = Trapezoid1D(0.7, 0.6, 0.8)
    ts = np.linspace(0, p.duration_s, 5001)
    s, v = np.array([p.sample(t) for t in ts]).T
    assert s[0] == 0 and s[-1] == pytest.approx(0.7)
    assert v[0] == 0 and v[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.max(v) == pytest.approx(0.6)
    acc = np.diff(v) / np.diff(ts)
    assert np.max(np.abs(acc)) <= 0.8 + 1e-6
    np.testing.assert_allclose(np.gradient(s, ts)[5:-5], v[5:-5], atol=2e-3)


def test_triangular_profile_when_short():
    p = Trapezoid1D(0.2, 0.6, 0.8)
    assert p.v_peak_m_s < 0.6
    assert p.sample(p.duration_s)[0] == pytest.approx(0.2)


def test_shuttle_goes_there_and_back_parallel_to_y():
    traj = ShuttleTrajectory((0.45, -0.35, 0.4), 0.7, SO3.identity())
    half = traj.period_s / 2
    np.testing.assert_allclose(traj.sample(half).pos_m, [0.45, 0.35, 0.4])
    np.testing.assert_allclose(traj.sample(traj.period_s).pos_m, [0.45, -0.35, 0.4])
    for tau in np.linspace(0, traj.period_s, 50):
        r = traj.sample(tau)
        assert r.pos_m[0] == 0.45 and r.pos_m[2] == 0.4
        assert r.twist[0] == 0 and r.twist[2] == 0 and not np.any(r.twist[3:])


def test_time_scaling_freezes_and_scales():
    traj = ShuttleTrajectory((0.45, -0.35, 0.4), 0.7, SO3.identity())
    ref = TimeScaledReference(traj)
    for _ in range(500):
        ref.advance(1.0, 0.001)
    before = ref.peek().pos_m.copy()
    for _ in range(500):
        r = ref.advance(0.0, 0.001)
    np.testing.assert_allclose(r.pos_m, before)
    assert not np.any(r.twist)
    r = ref.advance(0.5, 0.001)
    assert r.twist[1] == pytest.approx(0.5 * traj.sample(ref.tau_s).twist[1])
    assert ref.path_progress_m == pytest.approx(abs(r.pos_m[1] - (-0.35)), abs=1e-9)


def test_path_progress_sums_step_lengths_and_state_round_trips():
    """Path progress is Σ sqrt(dx² + dy² + dz²) over the steps, summed in that order (the
    formula the compiled advance_into reproduces bit for bit); load_state(state_array())
    restores τ, the progress and peek()."""
    traj = ShuttleTrajectory((0.45, -0.35, 0.4), -0.7, SO3.identity(), dwell_s=0.2)
    ref = TimeScaledReference(traj)
    rng = np.random.default_rng(0)
    last, total, total_dist = traj.sample(0.0).pos_m, 0.0, 0.0
    for a in rng.random(3000).tolist():
        p = ref.advance(a, 0.002).pos_m
        dx, dy, dz = (p - last).tolist()
        total += math.sqrt(dx * dx + dy * dy + dz * dz)
        total_dist += math.dist(p.tolist(), last.tolist())
        last = p
    assert ref.path_progress_m == total
    assert ref.path_progress_m == pytest.approx(total_dist, rel=1e-13)  # math.dist's, to ulps
    state = ref.state_array()
    assert state.tolist() == [ref.tau_s, ref.path_progress_m, *ref.peek().pos_m.tolist()]
    other = TimeScaledReference(traj)
    other.load_state(state)
    assert other.tau_s == ref.tau_s and other.path_progress_m == ref.path_progress_m
    assert np.array_equal(other.peek().pos_m, ref.peek().pos_m)
    assert np.array_equal(other.peek().twist, traj.sample(ref.tau_s).twist)
    r1, r2 = ref.advance(0.7, 0.002), other.advance(0.7, 0.002)
    assert np.array_equal(r1.pos_m, r2.pos_m) and np.array_equal(r1.twist, r2.twist)
    assert other.path_progress_m == ref.path_progress_m
