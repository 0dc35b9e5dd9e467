"""The compiled reference (trajectory.sample_into / advance_into) against the trapezoidal
profile written out below in plain Python from its definition (rest-to-rest, accelerate at
a_max to v_max, cruise, brake at a_max; the shuttle there and back, the waypoint cycle segment
by segment with a dwell at each point), within rounding. The shuttle is the reference plug-in
``trajectory.shuttle`` builds (a two-waypoint cycle), checked against its own oracle."""

import math

import numpy as np
import pytest
from mink.lie import SO3
from numba import njit

from safety_sim.trajectory import (
    PACKED_LAYOUT,
    REFERENCES,
    ShuttleParams,
    WaypointTrajectory,
    advance_into,
    sample,
    sample_into,
)

ROT = SO3.from_rpy_radians(0.3, -0.2, 1.1)
PICK = ((0.45, -0.3, 0.25), (0.55, 0.25, 0.45), (0.35, 0.1, 0.2), (0.5, 0.0, 0.6))
POS_TOL_M, SPEED_TOL_M_S = 1e-12, 1e-11


# --- The oracle --------------------------------------------------------------------------------


def trapezoid(length_m: float, v_max: float, a_max: float, t_s: float) -> tuple[float, float]:
    """(distance [m], speed [m/s]) at ``t_s`` along a rest-to-rest profile over ``length_m``,
    held at its ends outside [0, duration]."""
    t_acc = min(v_max / a_max, math.sqrt(length_m / a_max))  # triangular when short
    v_top = a_max * t_acc
    d_acc = 0.5 * a_max * t_acc**2  # covered while accelerating (and again while braking)
    t_cruise = (length_m - 2 * d_acc) / v_top
    total = 2 * t_acc + t_cruise
    t = min(max(t_s, 0.0), total)
    if t <= t_acc:
        return 0.5 * a_max * t * t, a_max * t
    if t <= t_acc + t_cruise:
        return d_acc + v_top * (t - t_acc), v_top
    left = total - t  # braking: the acceleration phase mirrored in time
    return length_m - 0.5 * a_max * left * left, a_max * left


def duration(length_m: float, v_max: float, a_max: float) -> float:
    """The profile's duration [s]: accelerate, cruise, brake."""
    t_acc = min(v_max / a_max, math.sqrt(length_m / a_max))
    return 2 * t_acc + (length_m - a_max * t_acc**2) / (a_max * t_acc)


def shuttle_oracle(traj: ShuttleParams, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position, twist of the shuttle: there along ±Y, dwell, back, dwell, repeated."""
    L, v, a = abs(traj.length_m), traj.v_max_m_s, traj.a_max_m_s2
    leg = duration(L, v, a) + traj.dwell_s
    t = tau_s - 2 * leg * math.floor(tau_s / (2 * leg))
    sign = 1.0 if traj.length_m >= 0 else -1.0
    pos, twist = np.array(traj.start_m, float), np.zeros(6)
    if t < leg:
        s, speed = trapezoid(L, v, a, t)
        pos[1] += sign * s
        twist[1] = sign * speed
    else:
        s, speed = trapezoid(L, v, a, t - leg)
        pos[1] += sign * (L - s)
        twist[1] = -sign * speed
    return pos, twist


def waypoint_oracle(traj: WaypointTrajectory, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position, twist of the waypoint cycle: each segment a profile, then a dwell."""
    pts = [np.array(p, float) for p in traj.waypoints_m]
    v, a = traj.v_max_m_s, traj.a_max_m_s2
    legs = []
    for k, p0 in enumerate(pts):
        p1 = pts[(k + 1) % len(pts)]
        length = float(np.linalg.norm(p1 - p0))
        legs.append((p0, p1, length, duration(length, v, a) + traj.dwell_s))
    period = sum(leg[3] for leg in legs)
    t = tau_s - period * math.floor(tau_s / period)
    for k, (p0, p1, length, leg) in enumerate(legs):
        if t < leg or k == len(legs) - 1:
            s, speed = trapezoid(length, v, a, t)
            direction = (p1 - p0) / length
            return p0 + direction * s, np.concatenate([direction * speed, np.zeros(3)])
        t -= leg
    raise AssertionError("unreachable")


def oracle(traj, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
    f = shuttle_oracle if isinstance(traj, ShuttleParams) else waypoint_oracle
    return f(traj, tau_s)


def packed(traj: ShuttleParams | WaypointTrajectory) -> np.ndarray:
    """The case packed for the kernels (a shuttle by its reference plug-in)."""
    if isinstance(traj, ShuttleParams):
        return REFERENCES.make("shuttle", traj, rot=ROT).packed
    return traj.packed()


def period_s(traj: ShuttleParams | WaypointTrajectory) -> float:
    return float(packed(traj)[0])  # PACKED_LAYOUT: [0] period_s


# --- The cases ---------------------------------------------------------------------------------

TRAJ = {
    "shuttle": ShuttleParams((0.45, -0.35, 0.4), 0.7),
    "shuttle_neg_dwell": ShuttleParams((0.45, 0.35, 0.4), -0.7, dwell_s=0.25),
    "shuttle_triangular": ShuttleParams((0, -0.1, 1), 0.2, 0.6, 0.8, 0.1),
    "shuttle_neg_triangular": ShuttleParams((0.3, 0.1, 0.5), -0.13, 0.35, 1.7),
    "waypoints": WaypointTrajectory(PICK, ROT),
    "waypoints_no_dwell": WaypointTrajectory(PICK[:3], ROT, 0.45, 1.3, 0.0),
    "waypoints_two": WaypointTrajectory(PICK[:2], ROT, dwell_s=0.05),
}


def _phase_taus(traj) -> np.ndarray:
    """τ at and just around every phase change (end of acceleration, start of braking,
    arrival, end of dwell) over several periods, negative τ included, plus random τ."""
    v, a = traj.v_max_m_s, traj.a_max_m_s2
    if isinstance(traj, ShuttleParams):
        L = abs(traj.length_m)
        lengths = [L, L]
    else:
        pts = traj.waypoints_m
        lengths = [math.dist(p, pts[(k + 1) % len(pts)]) for k, p in enumerate(pts)]
    starts, t0 = [], 0.0
    for length in lengths:
        ta, T = min(v / a, math.sqrt(length / a)), duration(length, v, a)
        starts += [t0, t0 + ta, t0 + T - ta, t0 + T]
        t0 += T + traj.dwell_s
    period = t0
    assert period == pytest.approx(period_s(traj), rel=1e-14)
    base = np.array(starts)
    taus = np.concatenate([base + m * period for m in (-2, -1, 0, 1, 2, 7)])
    taus = np.concatenate([taus, taus + 1e-9, taus - 1e-9])
    rng = np.random.default_rng(7)
    return np.concatenate([taus, rng.uniform(-3 * period, 5 * period, 2000), [0.0, -0.0]])


@pytest.mark.parametrize("name", list(TRAJ))
def test_sample_into_is_the_trapezoid(name):
    traj = TRAJ[name]
    p = packed(traj)
    taus = _phase_taus(traj).tolist()
    pos, twist = np.empty((len(taus), 3)), np.empty((len(taus), 6))
    for k, tau in enumerate(taus):
        sample_into(p, tau, pos[k], twist[k])
    expected = [oracle(traj, tau) for tau in taus]
    np.testing.assert_allclose(pos, [e[0] for e in expected], rtol=0, atol=POS_TOL_M)
    np.testing.assert_allclose(twist, [e[1] for e in expected], rtol=0, atol=SPEED_TOL_M_S)
    for k in range(0, len(taus), 50):  # the Python entry point is the same kernel
        r = sample(p, ROT, taus[k])
        np.testing.assert_array_equal(r.pos_m, pos[k])
        np.testing.assert_array_equal(r.twist, twist[k])


def test_a_nan_time_gives_no_valid_pose():
    for traj in (TRAJ["shuttle"], TRAJ["waypoints"]):
        pos, twist = np.empty(3), np.empty(6)
        sample_into(packed(traj), math.nan, pos, twist)
        assert np.isnan(pos).any() and np.isnan(twist).any()


@njit(cache=True)
def _run_chunk(packed, state, alphas, dt_s, pos, twist, nominal, states):
    """What the compiled step does: many advance_into calls without returning to Python."""
    for k in range(alphas.shape[0]):
        advance_into(packed, state, alphas[k], dt_s, pos[k], twist[k], nominal[k])
        states[k] = state


def _alphas(n: int, seed: int) -> np.ndarray:
    """Random α in [0, 1] with runs at full speed and at rest."""
    rng = np.random.default_rng(seed)
    alphas = rng.random(n)
    pick = rng.random(n)
    alphas[pick < 0.2] = 0.0
    alphas[pick > 0.8] = 1.0
    alphas[: n // 20] = 1.0
    alphas[n // 20 : n // 10] = 0.0
    return alphas


@pytest.mark.parametrize("name", list(TRAJ))
def test_advance_into_moves_tau_by_alpha_dt_and_sums_the_path(name):
    """τ grows by α·Δt; the position and the nominal twist are the trajectory's at τ, the
    twist is α times the nominal one; the progress is the sum of the steps' lengths. Over about
    3.5 periods of random α (the rounding of τ and the sum stay within tolerances)."""
    traj = TRAJ[name]
    dt_s = 0.004
    n = int(3.5 * period_s(traj) / dt_s / 0.5)  # α averages ~0.5
    alphas = _alphas(n, seed=len(name))
    packed_traj = packed(traj)
    p0, _ = oracle(traj, 0.0)
    state = np.array([0.0, 0.0, *p0])
    pos, twist, nominal = np.empty((n, 3)), np.empty((n, 6)), np.empty((n, 6))
    states = np.empty((n, 5))
    _run_chunk(packed_traj, state, alphas, dt_s, pos, twist, nominal, states)

    taus = np.cumsum(alphas * dt_s)
    assert taus[-1] > 3 * period_s(traj)
    np.testing.assert_allclose(states[:, 0], taus, rtol=1e-12, atol=1e-15)
    expected = [oracle(traj, float(t)) for t in states[:, 0]]
    np.testing.assert_allclose(pos, [e[0] for e in expected], rtol=0, atol=POS_TOL_M)
    np.testing.assert_allclose(nominal, [e[1] for e in expected], rtol=0, atol=SPEED_TOL_M_S)
    np.testing.assert_allclose(twist, alphas[:, None] * nominal, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(states[:, 2:], pos)  # the last position, for the next step
    steps = np.linalg.norm(np.diff(np.vstack([p0, pos]), axis=0), axis=1)
    np.testing.assert_allclose(states[:, 1], np.cumsum(steps), rtol=1e-12)
    assert np.all(steps[alphas == 0.0] == 0.0)  # α = 0 holds the reference

    # Called one step at a time from Python, it continues where the chunk stopped.
    p, tw, nom = np.empty(3), np.empty(6), np.empty(6)
    advance_into(packed_traj, state, 0.5, dt_s, p, tw, nom)
    ep, etw = oracle(traj, taus[-1] + 0.5 * dt_s)
    np.testing.assert_allclose(p, ep, atol=POS_TOL_M)
    np.testing.assert_allclose(nom, etw, atol=SPEED_TOL_M_S)
    assert state[1] == pytest.approx(states[-1, 1] + np.linalg.norm(p - pos[-1]), rel=1e-15)


def test_packed_layout():
    """The layout documented in PACKED_LAYOUT; the shuttle is a two-segment cycle."""
    assert "segment" in PACKED_LAYOUT
    sh = TRAJ["shuttle_neg_dwell"]
    p = packed(sh)
    assert p.dtype == np.float64 and p.shape == (6 + 15 * 2,)
    assert p[0] == pytest.approx(2 * (duration(0.7, 0.6, 0.8) + 0.25))
    np.testing.assert_array_equal(p[1:5], ROT.wxyz)
    assert p[5] == 2
    ends = np.array([sh.start_m, (0.45, 0.35 - 0.7, 0.4)])
    for k, direction in enumerate(([0.0, -1.0, 0.0], [0.0, 1.0, 0.0])):
        seg = p[6 + 15 * k : 6 + 15 * (k + 1)]
        assert seg[0] == pytest.approx(duration(0.7, 0.6, 0.8) + 0.25)
        np.testing.assert_allclose(seg[1:6], [0.7, 0.8, 0.75, 0.6, duration(0.7, 0.6, 0.8)])
        np.testing.assert_array_equal(seg[6:9], ends[k])
        np.testing.assert_array_equal(seg[9:12], ends[1 - k])
        np.testing.assert_array_equal(seg[12:15], direction)
    wp = TRAJ["waypoints"]
    p = wp.packed()
    assert p[0] == pytest.approx(wp.period_s) and p[5] == 4 and p.shape == (6 + 15 * 4,)
    for k in range(4):
        seg = p[6 + 15 * k : 6 + 15 * (k + 1)]
        p0, p1 = np.array(PICK[k]), np.array(PICK[(k + 1) % 4])
        length = float(np.linalg.norm(p1 - p0))
        assert seg[0] == pytest.approx(duration(length, 0.6, 0.8) + wp.dwell_s)
        assert seg[1] == pytest.approx(length) and seg[2] == 0.8
        np.testing.assert_array_equal(seg[6:9], p0)
        np.testing.assert_array_equal(seg[9:12], p1)
        np.testing.assert_allclose(seg[12:15], (p1 - p0) / length)


def test_zero_length_raises():
    """A zero-length profile has no duration: packing (and so sampling) refuses it, a shuttle
    of zero length as a cycle through a repeated waypoint."""
    with pytest.raises(ZeroDivisionError):
        packed(ShuttleParams((0.4, 0.0, 0.4), 0.0, dwell_s=0.3))
    traj = WaypointTrajectory((PICK[0], PICK[0], PICK[1]), ROT)
    with pytest.raises(ZeroDivisionError):
        traj.packed()
    with pytest.raises(ZeroDivisionError):
        traj.sample(0.1)
