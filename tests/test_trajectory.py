"""The task's reference (paper Sec. IV) as the controller sees it: the trapezoidal profile's
limits, the shuttle's geometry, and the reference plug-ins' time scaling and path progress,
called through their C function pointers as the compiled step calls them."""

import math

import numpy as np
import pytest
from mink.lie import SO3

from safety_sim.plugins import C_DOUBLE_P
from safety_sim.trajectory import (
    N_OUT,
    REFERENCES,
    STATE_PROGRESS,
    STATE_TAU,
    PickPlaceParams,
    ShuttleParams,
    TeleopParams,
    Trapezoid1D,
    WaypointTrajectory,
    sample,
)

ROT = SO3.from_rpy_radians(0.3, -0.2, 1.1)
PICK = ((0.45, -0.3, 0.25), (0.55, 0.25, 0.45), (0.35, 0.1, 0.2))


class Shuttle:
    """The shuttle reference as ``trajectory.shuttle`` builds it, sampled as the kernels do."""

    def __init__(self, rot: SO3 = ROT, **params) -> None:
        self.params, self.rot = ShuttleParams(**params), rot
        self.packed = REFERENCES.make("shuttle", self.params, rot=rot).packed
        p = self.params
        self.profile = Trapezoid1D(abs(p.length_m), p.v_max_m_s, p.a_max_m_s2)
        self.period_s = float(self.packed[0])

    def sample(self, tau_s: float):
        return sample(self.packed, self.rot, tau_s)


def _speed_along(traj: Shuttle, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance from the start along Y [m], signed speed along Y [m/s]) at the times ``ts``."""
    samples = [traj.sample(float(t)) for t in ts]
    y = np.array([r.pos_m[1] for r in samples]) - traj.params.start_m[1]
    v = np.array([r.twist[1] for r in samples])
    return y, v


@pytest.mark.parametrize("length", [0.7, 0.2])  # trapezoidal; triangular (never reaches v_max)
def test_profile_respects_its_limits_and_integrates_to_the_length(length):
    traj = Shuttle(SO3.identity(), start_m=(0.45, -0.35, 0.4), length_m=length)
    prof = traj.profile
    ts = np.linspace(0.0, prof.duration_s, 4001)
    s, v = _speed_along(traj, ts)
    assert s[0] == 0 and v[0] == 0
    assert s[-1] == pytest.approx(length, abs=1e-12) and v[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.all(v >= 0) and np.max(v) <= 0.6 + 1e-12
    assert np.max(np.abs(np.diff(v) / np.diff(ts))) <= 0.8 + 1e-6
    # the position is the integral of the speed (trapezoid rule, error ~ a·dt²)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(ts))])
    np.testing.assert_allclose(integral, s, atol=1e-6)
    if length == 0.7:
        assert np.max(v) == pytest.approx(0.6) and prof.v_peak_m_s == 0.6
        assert prof.duration_s == pytest.approx(2 * 0.75 + (0.7 - 0.8 * 0.75**2) / 0.6)
    else:  # triangular: accelerates for half the length, then brakes
        assert prof.v_peak_m_s < 0.6
        assert prof.t_acc_s == pytest.approx(math.sqrt(0.2 / 0.8))
        assert prof.duration_s == pytest.approx(2 * prof.t_acc_s)


def test_trapezoid_phases():
    p = Trapezoid1D(0.7, 0.6, 0.8)
    assert p.t_acc_s == pytest.approx(0.75) and p.v_peak_m_s == pytest.approx(0.6)
    q = Trapezoid1D(0.2, 0.6, 0.8)
    assert q.v_peak_m_s == pytest.approx(0.8 * math.sqrt(0.25))


def test_shuttle_goes_there_and_back_parallel_to_y():
    traj = Shuttle(SO3.identity(), start_m=(0.45, -0.35, 0.4), length_m=0.7, dwell_s=0.1)
    half = traj.period_s / 2
    assert half == pytest.approx(traj.profile.duration_s + 0.1)
    np.testing.assert_allclose(traj.sample(traj.profile.duration_s).pos_m, [0.45, 0.35, 0.4])
    np.testing.assert_allclose(traj.sample(half).pos_m, [0.45, 0.35, 0.4])
    np.testing.assert_allclose(traj.sample(traj.period_s).pos_m, [0.45, -0.35, 0.4], atol=1e-15)
    for t_end, end in ((half, [0.45, 0.35, 0.4]), (traj.period_s, [0.45, -0.35, 0.4])):
        dwell = traj.sample(t_end - 0.05)  # at rest at each end
        np.testing.assert_allclose(dwell.pos_m, end, atol=1e-15)
        assert not np.any(dwell.twist)
    for tau in np.linspace(0, 3 * traj.period_s, 150):
        r = traj.sample(float(tau))
        assert r.pos_m[0] == 0.45 and r.pos_m[2] == 0.4
        assert -0.35 - 1e-12 <= r.pos_m[1] <= 0.35 + 1e-12
        assert r.twist[0] == 0 and r.twist[2] == 0 and not np.any(r.twist[3:])
        assert r.rot is traj.rot
        # there with positive speed along Y, back with negative
        t = float(tau) % traj.period_s
        assert r.twist[1] >= 0 if t < half else r.twist[1] <= 0
    # a negative length runs the other way
    back = Shuttle(SO3.identity(), start_m=(0.45, 0.35, 0.4), length_m=-0.7)
    assert back.period_s == pytest.approx(2 * Trapezoid1D(0.7).duration_s)
    np.testing.assert_allclose(back.sample(back.period_s / 2).pos_m, [0.45, -0.35, 0.4])
    assert back.sample(1.0).twist[1] < 0


def test_waypoint_cycle_visits_each_point_and_dwells():
    traj = WaypointTrajectory(PICK, ROT, dwell_s=0.2)
    t = 0.0
    for k, p in enumerate(PICK):
        r = traj.sample(t)
        np.testing.assert_allclose(r.pos_m, p, atol=1e-12)
        seg = Trapezoid1D(math.dist(p, PICK[(k + 1) % 3]))
        arrive = traj.sample(t + seg.duration_s)
        np.testing.assert_allclose(arrive.pos_m, PICK[(k + 1) % 3], atol=1e-12)
        dwell = traj.sample(t + seg.duration_s + 0.1)  # at rest during the dwell
        np.testing.assert_allclose(dwell.pos_m, PICK[(k + 1) % 3], atol=1e-12)
        assert not np.any(dwell.twist)
        # half-way along the segment: on the straight line, moving along it
        mid = traj.sample(t + seg.duration_s / 2)
        d = np.subtract(PICK[(k + 1) % 3], p) / seg.length_m
        np.testing.assert_allclose(mid.pos_m, np.add(p, d * seg.length_m / 2), atol=1e-12)
        np.testing.assert_allclose(mid.twist[:3], d * seg.v_peak_m_s, atol=1e-12)
        t += seg.duration_s + 0.2
    assert traj.period_s == pytest.approx(t)


# --- The reference plug-ins, called through their pointers -------------------------------------


def _advance(fn, alpha: float, dt_s: float) -> np.ndarray:
    """One call of a reference plug-in (inputs [α, Δt]); returns its output (N_OUT,)."""
    io = np.zeros(2 + N_OUT)
    io[0], io[1] = alpha, dt_s
    ptrs = [a.ctypes.data_as(C_DOUBLE_P) for a in (fn.params, fn.state, io[:2], io[2:])]
    assert fn.pointer(*ptrs) == 0
    return io[2:]


def test_shuttle_plugin_freezes_and_scales_with_alpha():
    p = ShuttleParams()
    traj = Shuttle(ROT)
    task = REFERENCES.make("shuttle", p, rot=ROT)
    fn = task.function
    assert fn.compiled
    np.testing.assert_array_equal(task.quat_wxyz, ROT.wxyz)
    np.testing.assert_allclose(task.points_m[0], p.start_m)
    for _ in range(500):
        out = _advance(fn, 1.0, 0.001)
    tau = fn.state[STATE_TAU]
    assert tau == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_allclose(out[0:3], traj.sample(tau).pos_m, atol=1e-12)
    np.testing.assert_allclose(out[9:15], traj.sample(tau).twist, atol=1e-12)
    before, progress = out[0:3].copy(), fn.state[STATE_PROGRESS]
    for _ in range(500):  # α = 0: the reference holds, its nominal twist is kept
        out = _advance(fn, 0.0, 0.001)
    np.testing.assert_array_equal(out[0:3], before)
    assert not np.any(out[3:9]) and out[10] > 0
    assert fn.state[STATE_TAU] == tau and fn.state[STATE_PROGRESS] == progress
    out = _advance(fn, 0.5, 0.001)
    assert fn.state[STATE_TAU] == pytest.approx(tau + 0.0005, abs=1e-12)
    np.testing.assert_allclose(out[3:9], 0.5 * out[9:15], rtol=1e-15)
    np.testing.assert_allclose(out[9:15], traj.sample(tau + 0.0005).twist, atol=1e-12)


@pytest.mark.parametrize("kind", ["shuttle", "pick_place"])
def test_path_progress_is_the_distance_travelled(kind):
    """At α = 1 over one period the progress is the path's length (the shuttle's two legs,
    the cycle's perimeter); at a random α it is the sum of the steps' lengths."""
    if kind == "shuttle":
        params, length = ShuttleParams(length_m=0.5, dwell_s=0.1), 2 * 0.5
        traj = Shuttle(ROT, length_m=0.5, dwell_s=0.1)
    else:
        params = PickPlaceParams(PICK, dwell_s=0.1)
        length = sum(math.dist(PICK[k], PICK[(k + 1) % 3]) for k in range(3))
        traj = WaypointTrajectory(PICK, ROT, dwell_s=0.1)
    dt = 0.002
    fn = REFERENCES.make(kind, params, rot=ROT).function
    steps = int(traj.period_s / dt)  # ends in the last dwell, at rest
    for _ in range(steps):
        _advance(fn, 1.0, dt)
    assert traj.period_s - dt < fn.state[STATE_TAU] <= traj.period_s
    assert fn.state[STATE_PROGRESS] == pytest.approx(length, abs=1e-6)

    fn = REFERENCES.make(kind, params, rot=ROT).function
    rng = np.random.default_rng(0)
    last, total, tau = np.asarray(fn.state[2:5]).copy(), 0.0, 0.0
    for a in rng.random(2000):
        out = _advance(fn, float(a), dt)
        tau += a * dt
        total += float(np.linalg.norm(out[0:3] - last))
        last = out[0:3].copy()
        np.testing.assert_allclose(out[0:3], traj.sample(tau).pos_m, atol=1e-12)
    assert fn.state[STATE_TAU] == pytest.approx(tau, rel=1e-12)
    assert fn.state[STATE_PROGRESS] == pytest.approx(total, rel=1e-12)


def test_teleop_plugin_is_deterministic_and_respects_its_box_and_speed():
    p = TeleopParams()
    lo, hi = np.array(p.box_min_m), np.array(p.box_max_m)
    dt = 0.001

    def run(seed: int, n: int = 10000):
        task = REFERENCES.make("teleop", p, rot=ROT, rng=np.random.default_rng(seed))
        assert not task.function.compiled  # a plain-Python plug-in
        alphas = np.random.default_rng(99).random(n)  # ignored: the operator is not slowed
        outs = np.array([_advance(task.function, float(a), dt).copy() for a in alphas])
        return task, outs

    task, a = run(3)
    _, b = run(3)
    _, c = run(4)
    np.testing.assert_array_equal(a, b)  # the same seed, the same operator
    assert np.max(np.abs(a[:, 0:3] - c[:, 0:3])) > 0.05  # another seed, another path
    assert len(task.points_m) == 9  # the start and the box's corners (for the workspace)
    np.testing.assert_array_equal(task.points_m[0], p.start_m)
    for outs in (a, c):
        pos, vel = outs[:, 0:3], outs[:, 9:12]
        assert np.max(np.linalg.norm(vel, axis=1)) <= p.speed_m_s + 1e-12
        np.testing.assert_array_equal(outs[:, 3:6], vel)  # α ignored: the twist is the nominal
        assert not np.any(outs[:, 6:9]) and not np.any(outs[:, 12:15])
        steps = np.diff(np.vstack([p.start_m, pos]), axis=0)
        assert np.max(np.linalg.norm(steps, axis=1)) <= p.speed_m_s * dt + 1e-15
        np.testing.assert_allclose(steps, vel * dt, atol=1e-15)
        # goals are drawn in the box; the smoothing's lag may carry the target past a goal by
        # at most speed × smoothing time
        slack = p.speed_m_s * p.smoothing_s
        assert np.all(pos >= lo - slack) and np.all(pos <= hi + slack)
        # it keeps moving between goals (covers a good part of the box)
        assert np.all(np.ptp(pos, axis=0) > 0.1)
    fn = task.function
    assert fn.state[STATE_TAU] == pytest.approx(10000 * dt)
    steps = np.diff(np.vstack([p.start_m, a[:, 0:3]]), axis=0)
    assert fn.state[STATE_PROGRESS] == pytest.approx(np.linalg.norm(steps, axis=1).sum(), rel=1e-9)


def test_a_failing_python_plugin_returns_nonzero_and_keeps_its_error():
    task = REFERENCES.make(
        "teleop", TeleopParams(smoothing_s=0.0), rot=ROT, rng=np.random.default_rng(0)
    )
    io = np.zeros(2 + N_OUT)
    io[1] = 0.001
    fn = task.function
    ptrs = [a.ctypes.data_as(C_DOUBLE_P) for a in (fn.params, fn.state, io[:2], io[2:])]
    with np.errstate(divide="raise"):  # dt / smoothing_s = 0.001 / 0
        assert fn.pointer(*ptrs) != 0
    assert isinstance(fn.error[-1], FloatingPointError)
