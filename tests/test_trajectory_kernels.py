"""The compiled reference (trajectory.sample_into / advance_into) against the Python one: every
float the same, bit for bit (signed zeros included), over long time-scaled runs."""

import math
import time

import numpy as np
import pytest
from mink.lie import SO3
from numba import njit

from safety_sim.trajectory import (
    ShuttleTrajectory,
    TimeScaledReference,
    WaypointTrajectory,
    advance_into,
    packed_reference,
    sample_into,
)

ROT = SO3.from_rpy_radians(0.3, -0.2, 1.1)
PICK = ((0.45, -0.3, 0.25), (0.55, 0.25, 0.45), (0.35, 0.1, 0.2), (0.5, 0.0, 0.6))


def _waypoints_with_rest_segment() -> WaypointTrajectory:
    """A cycle whose second segment has zero length. As a Python object it cannot be sampled
    (the zero-length profile's duration divides 0 by 0: see test_zero_length_raises_as_python),
    so its profile is given the duration 0 a valid one would have, to reach sample()'s at-rest
    branch (return p0, zero twist) in both implementations."""
    pts = (PICK[0], PICK[1], PICK[1], PICK[2])
    traj = WaypointTrajectory(pts, ROT, dwell_s=0.2)
    traj._segments[1][2].__dict__["duration_s"] = 0.0
    return traj


def _trajectories() -> dict[str, ShuttleTrajectory | WaypointTrajectory]:
    return {
        "shuttle": ShuttleTrajectory((0.45, -0.35, 0.4), 0.7, ROT),
        "shuttle_neg_dwell": ShuttleTrajectory((0.45, 0.35, 0.4), -0.7, ROT, dwell_s=0.25),
        "shuttle_triangular": ShuttleTrajectory((0, -0.1, 1), 0.2, ROT, 0.6, 0.8, 0.1),
        "shuttle_neg_triangular": ShuttleTrajectory((0.3, 0.1, 0.5), -0.13, ROT, 0.35, 1.7),
        "waypoints": WaypointTrajectory(PICK, ROT),
        "waypoints_no_dwell": WaypointTrajectory(PICK[:3], ROT, 0.45, 1.3, 0.0),
        "waypoints_two": WaypointTrajectory(PICK[:2], ROT, dwell_s=0.05),
        "waypoints_rest_segment": _waypoints_with_rest_segment(),
    }


TRAJ = _trajectories()


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def _same(a, b) -> bool:
    """Bit-for-bit equality (tells -0.0 from 0.0)."""
    return np.array_equal(_bits(a), _bits(b))


def _boundary_taus(traj) -> np.ndarray:
    """τ at and one ulp around every phase change (acceleration end, deceleration start, arrival,
    dwell end) over several periods, both signs, plus random τ."""
    packed = traj.packed()
    period = packed[1]
    starts, t0 = [], 0.0
    if packed[0] == 1:
        prof = packed[11:16]
        seg = packed[6]
        for half in (0.0, seg):
            ta, T = prof[2], prof[4]
            starts += [half, half + ta, half + T - ta, half + T]
    else:
        for k in range(int(packed[6])):
            j = 7 + 15 * k
            ta, T = packed[j + 3], packed[j + 5]
            starts += [t0, t0 + ta, t0 + T - ta, t0 + T]
            t0 += packed[j]
    base = np.array(starts)
    taus = np.concatenate([base + m * period for m in (-2, -1, 0, 1, 2, 7)] + [[period * 3]])
    taus = np.concatenate([taus, np.nextafter(taus, np.inf), np.nextafter(taus, -np.inf)])
    rng = np.random.default_rng(7)
    return np.concatenate([taus, rng.uniform(-3 * period, 5 * period, 3000), [0.0, -0.0]])


@njit(cache=True)
def _mod(x, y):
    return x % y


def test_numba_float_mod_is_pythons():
    rng = np.random.default_rng(1)
    ys = [5.287330834, 2.0, 0.1, 3.0]
    xs = [0.0, -0.0, 1e-300, -1e-300, 5e-324, -5e-324, 1e300, -1e300, math.inf, -math.inf]
    xs += [math.nan, *rng.uniform(-50, 50, 2000), *np.arange(-20, 20) * 0.1]
    for y in ys:
        xs_y = [*xs, *(k * y for k in range(-4, 5)), *(math.nextafter(k * y, 0) for k in (-3, 3))]
        for x in xs_y:
            x = float(x)
            with np.errstate(invalid="ignore"):  # inf % y
                py, nb, npy = x % y, _mod(x, y), np.float64(x) % np.float64(y)
            assert _same(py, nb) or (math.isnan(py) and math.isnan(nb)), (x, y)
            assert _same(py, npy) or (math.isnan(py) and math.isnan(npy)), (x, y)


@pytest.mark.parametrize("name", list(TRAJ))
def test_sample_into_is_sample_bit_for_bit(name):
    traj = TRAJ[name]
    packed = traj.packed()
    pos, twist = np.empty(3), np.empty(6)
    for tau in _boundary_taus(traj):
        ref = traj.sample(float(tau))
        sample_into(packed, float(tau), pos, twist)
        assert _same(pos, ref.pos_m) and _same(twist, ref.twist), (name, tau)
    ref = traj.sample(math.nan)
    sample_into(packed, math.nan, pos, twist)
    assert np.array_equal(pos, ref.pos_m, equal_nan=True)
    assert np.array_equal(twist, ref.twist, equal_nan=True)


@njit(cache=True)
def _run_chunk(packed, state, alphas, dt_s, pos, twist, states):
    """What a compiled control loop does: many advance_into calls without returning."""
    nominal = np.empty(6)
    for k in range(alphas.shape[0]):
        advance_into(packed, state, alphas[k], dt_s, pos[k], twist[k], nominal)
        states[k] = state


def _alphas(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    alphas = rng.random(n)
    pick = rng.random(n)
    alphas[pick < 0.2] = 0.0
    alphas[pick > 0.8] = 1.0
    alphas[: n // 20] = 1.0  # a stretch at full speed, one at rest
    alphas[n // 20 : n // 10] = 0.0
    return alphas


def _python_run(traj, alphas, dt_s):
    ref = TimeScaledReference(traj)
    n = len(alphas)
    pos, twist, states = np.empty((n, 3)), np.empty((n, 6)), np.empty((n, 5))
    peeks = np.empty((n, 6))
    for k, a in enumerate(alphas.tolist()):
        r = ref.advance(a, dt_s)
        pos[k], twist[k] = r.pos_m, r.twist
        states[k] = (ref.tau_s, ref.path_progress_m, *ref._last_pos_m)
        peeks[k] = ref.peek().twist
    return ref, pos, twist, states, peeks


@pytest.mark.parametrize("name", list(TRAJ))
def test_advance_into_is_advance_bit_for_bit(name):
    traj = TRAJ[name]
    dt_s = 0.001 if name == "shuttle" else 0.004
    n = int(3.5 * traj.period_s / dt_s / 0.5)  # α averages ~0.5: about 3.5 periods
    alphas = _alphas(n, seed=len(name))
    ref, pos, twist, states, peeks = _python_run(traj, alphas, dt_s)
    assert ref.tau_s > 3 * traj.period_s

    packed = packed_reference(TimeScaledReference(traj))
    state = TimeScaledReference(traj).state_array()
    kpos, ktwist, kstates = np.empty((n, 3)), np.empty((n, 6)), np.empty((n, 5))
    _run_chunk(packed, state, alphas, dt_s, kpos, ktwist, kstates)
    assert _same(kpos, pos) and _same(ktwist, twist) and _same(kstates, states)

    # One call at a time from Python (np.float64 α); the nominal twist is what peek() returns.
    state = TimeScaledReference(traj).state_array()
    p, tw, peek_tw = np.empty(3), np.empty(6), np.empty(6)
    for k in range(0, min(n, 3000)):
        advance_into(packed, state, alphas[k], dt_s, p, tw, peek_tw)
        assert _same(p, pos[k]) and _same(tw, twist[k]) and _same(state, states[k])
        assert _same(peek_tw, peeks[k])


def test_chunk_then_python_continues_identically():
    """advance_into for a chunk, load_state, then Python advance: the same floats as all-Python."""
    for traj in (TRAJ["shuttle_neg_dwell"], TRAJ["waypoints"]):
        alphas = _alphas(6000, seed=3)
        dt_s = 0.002
        all_python, pos, twist, states, _ = _python_run(traj, alphas, dt_s)

        ref = TimeScaledReference(traj)
        state = ref.state_array()
        assert _same(state, [0.0, 0.0, *traj.sample(0.0).pos_m])
        kpos, ktwist, kstates = np.empty((4000, 3)), np.empty((4000, 6)), np.empty((4000, 5))
        _run_chunk(ref.trajectory.packed(), state, alphas[:4000], dt_s, kpos, ktwist, kstates)
        ref.load_state(state)
        assert _same(ref.state_array(), states[3999])
        assert _same(ref.peek().pos_m, pos[3999])
        assert _same(ref.peek().twist, traj.sample(states[3999, 0]).twist)
        for k in range(4000, 6000):
            r = ref.advance(float(alphas[k]), dt_s)
            assert _same(r.pos_m, pos[k]) and _same(r.twist, twist[k])
        assert _same(ref.state_array(), all_python.state_array())


def test_every_used_packed_value_matters():
    """A packed value off by a relative 1e-12 changes some sample: the kernel reads each value
    the Python sampler uses (so a wrongly packed one cannot pass the bit-for-bit tests)."""
    for name in ("shuttle_neg_dwell", "waypoints"):
        traj = TRAJ[name]
        packed = traj.packed()
        taus = _boundary_taus(traj)
        unused = set(range(2, 6))  # rot: constant, not the sampler's
        if packed[0] == 2:
            n = int(packed[6])
            unused |= {7 + 15 * k + m for k in range(n) for m in range(9, 12)}  # p1
            unused |= {7 + 15 * (n - 1)}  # the last segment's time: nothing follows it
            # v_peak of a triangular profile: only its (empty) cruise phase reads it
            unused |= {
                7 + 15 * k + 4
                for k, (_, _, pr) in enumerate(traj._segments)
                if pr.t_acc_s < pr.v_max_m_s / pr.a_max_m_s2
            }
            structural = {0, 6}
        else:
            structural = {0}
        pos, twist = np.empty(3), np.empty(6)
        for i in sorted(set(range(len(packed))) - unused - structural):
            bad = packed.copy()
            bad[i] = packed[i] * (1 + 1e-12) if packed[i] else 1e-12
            differs = False
            for tau in taus:
                ref = traj.sample(float(tau))
                sample_into(bad, float(tau), pos, twist)
                if not (_same(pos, ref.pos_m) and _same(twist, ref.twist)):
                    differs = True
                    break
            assert differs, (name, i)


def test_packed_layout():
    sh = ShuttleTrajectory((0.45, 0.35, 0.4), -0.7, ROT, dwell_s=0.25)
    p = sh.packed()
    assert p.dtype == np.float64 and p.shape == (16,)
    assert p[0] == 1 and p[1] == sh.period_s and _same(p[2:6], ROT.wxyz)
    assert p[6] == sh.profile.duration_s + 0.25 and _same(p[7:10], sh.start_m) and p[10] == -1.0
    prof = sh.profile
    assert _same(p[11:16], [0.7, 0.8, prof.t_acc_s, prof.v_peak_m_s, prof.duration_s])
    wp = TRAJ["waypoints"]
    p = wp.packed()
    assert p[0] == 2 and p[6] == 4 and p.shape == (7 + 15 * 4,)
    for k, (p0, p1, prof) in enumerate(wp._segments):
        seg = p[7 + 15 * k : 7 + 15 * (k + 1)]
        assert seg[0] == prof.duration_s + wp.dwell_s and seg[1] == prof.length_m
        assert _same(seg[6:9], p0) and _same(seg[9:12], p1)
        assert _same(seg[12:15], (p1 - p0) / prof.length_m)


def test_packed_reference_none_without_compiled_form():
    class Still:
        def sample(self, tau_s):
            return TRAJ["shuttle"].sample(0.0)

    assert packed_reference(TimeScaledReference(Still())) is None
    assert _same(
        packed_reference(TimeScaledReference(TRAJ["waypoints"])), TRAJ["waypoints"].packed()
    )


def test_zero_length_raises_as_python():
    for traj in (
        ShuttleTrajectory((0.4, 0.0, 0.4), 0.0, ROT, dwell_s=0.3),
        WaypointTrajectory((PICK[0], PICK[0], PICK[1]), ROT),
    ):
        with pytest.raises(ZeroDivisionError):
            traj.sample(0.1)
        with pytest.raises(ZeroDivisionError):
            traj.packed()


def test_benchmark_advance(capsys):
    """Printed, not asserted: per-call cost of the Python and the compiled advance."""
    traj = TRAJ["waypoints"]
    n = 20000
    alphas = _alphas(n, seed=5)
    ref = TimeScaledReference(traj)
    packed, state = packed_reference(ref), ref.state_array()
    pos, twist = np.empty(3), np.empty(6)
    kpos, ktwist, kstates = np.empty((n, 3)), np.empty((n, 6)), np.empty((n, 5))
    nominal = np.empty(6)
    advance_into(packed, state.copy(), 0.5, 0.001, pos, twist, nominal)  # compiled / cached
    _run_chunk(packed, state.copy(), alphas[:10], 0.001, kpos, ktwist, kstates)
    a_list = alphas.tolist()

    t0 = time.perf_counter()
    for a in a_list:
        ref.advance(a, 0.001)
    t_python = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for a in a_list:
        advance_into(packed, state, a, 0.001, pos, twist, nominal)
    t_call = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    _run_chunk(packed, state, alphas, 0.001, kpos, ktwist, kstates)
    t_loop = (time.perf_counter() - t0) / n
    with capsys.disabled():
        print(
            f"\nreference advance per call: Python {t_python * 1e6:.2f} µs, advance_into from "
            f"Python {t_call * 1e6:.2f} µs, in a compiled loop {t_loop * 1e9:.0f} ns"
        )
