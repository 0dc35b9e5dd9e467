"""Tests of the braking model (paper Sec. II, Eqs. 3-6, Table I) in ``safety_sim.braking``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from safety_sim.braking import (
    BR_Q,
    BR_QD,
    BR_T,
    PANDA_LIMITS,
    JointLimits,
    available_stop_time,
    brake_velocity,
    eq5_brake_speed,
    joint_stopping_times,
    stopping_time,
)
from safety_sim.plugins import (
    BRAKING_MODELS,
    C_DOUBLE_P,
    StepFunction,
    python_step_function,
)
from safety_sim.setup_ik import HOME_Q_RAD

SETTINGS = settings(max_examples=200, deadline=None)
N_PANDA = PANDA_LIMITS.n
SIM_DT_S = 1e-5
V_ZERO_TOL = 1e-9
T_TOL_S = 1e-6

# ---------------------------------------------------------------------------------------------
# Strategies
# ---------------------------------------------------------------------------------------------

_pos = st.floats(min_value=1e-2, max_value=1e2, allow_nan=False, allow_infinity=False)


@st.composite
def random_limits(draw: st.DrawFn) -> JointLimits:
    """Arbitrary positive velocity/acceleration/jerk limits (positions are irrelevant here)."""
    n = draw(st.integers(min_value=1, max_value=7))
    qd = np.array([draw(_pos) for _ in range(n)])
    qdd = np.array([draw(_pos) for _ in range(n)])
    # Jerk as a multiple of the acceleration keeps t_slope in a realistic range [1e-4, 0.1] s.
    qddd = qdd * np.array([draw(st.floats(min_value=10.0, max_value=1e4)) for _ in range(n)])
    return JointLimits(
        q_min_rad=-np.ones(n),
        q_max_rad=np.ones(n),
        qd_max_rad_s=qd,
        qdd_max_rad_s2=qdd,
        qddd_max_rad_s3=qddd,
    )


any_limits = st.one_of(st.just(PANDA_LIMITS), random_limits())
t_avail_s = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
joint_index = st.integers(min_value=0, max_value=N_PANDA - 1)

# ---------------------------------------------------------------------------------------------
# 1. Table I / Eq. (3): the paper's 0.295 s worst-case stopping time
# ---------------------------------------------------------------------------------------------


def test_joint2_worst_case_stopping_time_is_0_295s_and_the_argmax() -> None:
    per_joint = joint_stopping_times(PANDA_LIMITS.qd_max_rad_s, PANDA_LIMITS)
    assert round(float(per_joint[1]), 3) == 0.295
    assert int(np.argmax(per_joint)) == 1
    # Strictly the argmax: every other joint stops earlier.
    assert np.all(np.delete(per_joint, 1) < per_joint[1])


def test_stopping_time_of_qd_max_vector_is_0_295s() -> None:
    qd_max = PANDA_LIMITS.qd_max_rad_s
    assert stopping_time(qd_max, PANDA_LIMITS) == pytest.approx(0.295, abs=1e-12)
    # Eq. (3) uses absolute velocities: direction does not matter.
    assert stopping_time(-qd_max, PANDA_LIMITS) == pytest.approx(0.295, abs=1e-12)
    signs = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
    assert stopping_time(signs * qd_max, PANDA_LIMITS) == pytest.approx(0.295, abs=1e-12)


def test_stopping_time_at_rest_is_the_jerk_limited_ramp() -> None:
    # Eq. (3) at q̇ = 0: max_i 2.5 q̈_i,max / q⃛_i,max (= 2.5 * 2 ms for every Panda joint).
    expected = float(np.max(2.5 * PANDA_LIMITS.qdd_max_rad_s2 / PANDA_LIMITS.qddd_max_rad_s3))
    assert stopping_time(np.zeros(N_PANDA), PANDA_LIMITS) == pytest.approx(expected)
    assert expected == pytest.approx(0.005)


# ---------------------------------------------------------------------------------------------
# 2. Eq. (4): available stopping time with the clamp at 0
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("t_col", "dt", "t_acq", "expected"),
    [
        (1.0, 0.001, 0.033, 0.966),
        (0.5, 0.0, 0.0, 0.5),
        (0.034, 0.001, 0.033, 0.0),  # exactly consumed
        (0.01, 0.001, 0.033, 0.0),  # clamped
        (0.0, 0.001, 0.033, 0.0),
    ],
)
def test_available_stop_time_examples(t_col: float, dt: float, t_acq: float, expected: float):
    assert available_stop_time(t_col, dt, t_acq) == pytest.approx(expected, abs=1e-15)


@SETTINGS
@given(
    t_col=st.floats(min_value=-1.0, max_value=10.0),
    dt=st.floats(min_value=0.0, max_value=0.1),
    t_acq=st.floats(min_value=0.0, max_value=0.1),
)
def test_available_stop_time_matches_eq4(t_col: float, dt: float, t_acq: float) -> None:
    t = available_stop_time(t_col, dt, t_acq)
    assert t == max(0.0, t_col - dt - t_acq)
    assert t >= 0.0
    if t_col <= dt + t_acq:
        assert t == pytest.approx(0.0, abs=1e-15)
    else:
        assert t == pytest.approx(t_col - dt - t_acq)


# ---------------------------------------------------------------------------------------------
# 3. Eq. (5): properties of brake_velocity
# ---------------------------------------------------------------------------------------------


@SETTINGS
@given(limits=any_limits, t1=t_avail_s, t2=t_avail_s)
def test_brake_velocity_monotone_in_available_time(limits: JointLimits, t1: float, t2: float):
    lo, hi = sorted((t1, t2))
    assert np.all(brake_velocity(lo, limits) <= brake_velocity(hi, limits))


@SETTINGS
@given(limits=any_limits, t=st.floats(min_value=-1.0, max_value=10.0))
def test_brake_velocity_within_zero_and_qd_max(limits: JointLimits, t: float) -> None:
    b = brake_velocity(t, limits)
    assert b.shape == (limits.n,)
    assert np.all(b >= 0.0)
    assert np.all(b <= limits.qd_max_rad_s)


@SETTINGS
@given(limits=any_limits, data=st.data())
def test_brake_velocity_zero_at_and_below_ramp_time(limits: JointLimits, data: st.DataObject):
    i = data.draw(st.integers(min_value=0, max_value=limits.n - 1), label="joint")
    t_zero = 2.5 * limits.t_slope_s[i]
    assert brake_velocity(t_zero, limits)[i] == 0.0
    # Evaluated in another order, 2.5·q̈_max/q⃛_max may round 1 ulp above; only round-off remains.
    t_zero_alt = 2.5 * limits.qdd_max_rad_s2[i] / limits.qddd_max_rad_s3[i]
    round_off = 4 * np.finfo(float).eps * t_zero_alt * limits.qdd_max_rad_s2[i]
    assert brake_velocity(t_zero_alt, limits)[i] <= round_off
    t = data.draw(st.floats(min_value=0.0, max_value=t_zero), label="t")
    assert brake_velocity(t, limits)[i] == 0.0
    # ...and strictly positive just above it.
    assert brake_velocity(t_zero * (1 + 1e-6) + 1e-9, limits)[i] > 0.0


def test_panda_brake_velocity_exactly_zero_at_ramp_time() -> None:
    for i in range(N_PANDA):
        t_zero = 2.5 * PANDA_LIMITS.qdd_max_rad_s2[i] / PANDA_LIMITS.qddd_max_rad_s3[i]
        assert brake_velocity(t_zero, PANDA_LIMITS)[i] == 0.0
        assert brake_velocity(0.005, PANDA_LIMITS)[i] == 0.0


@SETTINGS
@given(limits=any_limits, t=st.floats(min_value=0.0, max_value=2.0))
def test_brake_velocity_inverts_eq3(limits: JointLimits, t: float) -> None:
    b = brake_velocity(t, limits)
    t_stop = joint_stopping_times(b, limits)
    inner = (b > 0.0) & (b < limits.qd_max_rad_s)
    for i in np.flatnonzero(inner):
        assert t_stop[i] == pytest.approx(t, rel=1e-9, abs=1e-12)
    # Outside the linear region, Eq. (3) at the bound still never exceeds t when b = q̇_max,
    # and b = 0 only when even a joint at rest needs at least t to settle.
    for i in np.flatnonzero(b == limits.qd_max_rad_s):
        assert t_stop[i] <= t * (1 + 1e-12) + 1e-12
    for i in np.flatnonzero(b == 0.0):
        assert t <= t_stop[i] * (1 + 1e-12) + 1e-12


def test_brake_velocity_panda_examples() -> None:
    b = brake_velocity(0.1, PANDA_LIMITS)
    # (0.1 − 0.005) q̈_max, below q̇_max for every joint at t = 0.1 s.
    np.testing.assert_allclose(b, 0.095 * PANDA_LIMITS.qdd_max_rad_s2, rtol=1e-12)
    np.testing.assert_array_equal(brake_velocity(0.295, PANDA_LIMITS), PANDA_LIMITS.qd_max_rad_s)
    np.testing.assert_array_equal(brake_velocity(0.0, PANDA_LIMITS), np.zeros(N_PANDA))


# ---------------------------------------------------------------------------------------------
# 4. The braking guarantee, simulated (Fig. 2)
# ---------------------------------------------------------------------------------------------


def stop_profile(speed: float, acc_max: float, jerk_max: float) -> list[tuple[float, float]]:
    """Time-optimal stop of one joint from (|v| = speed, a = +acc_max in the direction of motion).

    Returns the piecewise-constant jerk profile [(duration [s], jerk [rad/s^3]), ...] in the
    frame in which the motion is positive: jerk −J until the acceleration reaches −a_p, hold,
    then jerk +J so that velocity and acceleration reach zero together. a_p = q̈_max when the
    speed allows a hold phase (speed ≥ q̈_max t_slope / 2, the case of Fig. 2); otherwise the
    peak deceleration a_p < q̈_max is the one for which the two ramps alone stop the joint.
    """
    A, J = acc_max, jerk_max
    a_peak = min(A, math.sqrt(J * speed + 0.5 * A * A))
    t_down = (A + a_peak) / J
    t_hold = max(0.0, (speed + A * A / (2 * J) - a_peak * a_peak / J) / a_peak)
    t_up = a_peak / J
    return [(t_down, -J), (t_hold, 0.0), (t_up, J)]


def simulate(
    v0: float, a0: float, profile: list[tuple[float, float]], dt: float = SIM_DT_S
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Integrate a piecewise-constant jerk profile exactly, sampled every ``dt`` and at switches.

    Returns (t, v, a, jerk) sample arrays; jerk[k] is the jerk applied on the step ending at t[k].
    """
    ts, vs, as_, js = [np.array([0.0])], [np.array([v0])], [np.array([a0])], [np.array([0.0])]
    t_k, v_k, a_k = 0.0, v0, a0
    for duration, jerk in profile:
        if duration <= 0.0:
            continue
        tau = np.append(np.arange(dt, duration, dt), duration)
        ts.append(t_k + tau)
        as_.append(a_k + jerk * tau)
        vs.append(v_k + a_k * tau + 0.5 * jerk * tau**2)
        js.append(np.full_like(tau, jerk))
        t_k, v_k, a_k = t_k + duration, vs[-1][-1], as_[-1][-1]
    return np.concatenate(ts), np.concatenate(vs), np.concatenate(as_), np.concatenate(js)


def worst_case_stop(v0: float, i: int, limits: JointLimits = PANDA_LIMITS):
    """Simulate the worst case of Fig. 2 for joint ``i``: velocity v0, a = +q̈_max·sign(v0)."""
    A, J = float(limits.qdd_max_rad_s2[i]), float(limits.qddd_max_rad_s3[i])
    s = math.copysign(1.0, v0)
    profile = [(d, s * j) for d, j in stop_profile(abs(v0), A, J)]
    return simulate(v0, s * A, profile)


def first_stop_time(t: np.ndarray, v: np.ndarray) -> float:
    stopped = np.flatnonzero(np.abs(v) < V_ZERO_TOL)
    return float(t[stopped[0]]) if stopped.size else math.inf


def test_simulated_full_speed_stop_of_joint2_takes_0_295s() -> None:
    # Fig. 2 with q̇ = −q̇_max, q̈ = −q̈_max: the simulation reproduces Eq. (3) exactly.
    t, v, a, _ = worst_case_stop(-float(PANDA_LIMITS.qd_max_rad_s[1]), 1)
    assert first_stop_time(t, v) == pytest.approx(0.295, abs=T_TOL_S)
    assert abs(a[-1]) < 1e-9


@SETTINGS
@given(
    i=joint_index,
    # Over [0, 1] s, biased towards the unsaturated region (bound < q̇_max, t_avail ≲ 0.3 s) and
    # towards the bound itself, where a too generous Eq. (5) would show.
    t_avail=st.one_of(t_avail_s, st.floats(min_value=0.0, max_value=0.3)),
    frac=st.one_of(
        st.just(1.0),
        st.floats(min_value=0.99, max_value=1.0),
        st.floats(min_value=0.0, max_value=1.0),
    ),
    sign=st.sampled_from([-1.0, 1.0]),
)
def test_braking_guarantee_simulated(i: int, t_avail: float, frac: float, sign: float) -> None:
    bound = float(brake_velocity(t_avail, PANDA_LIMITS)[i])
    v0 = sign * frac * bound
    # v = 0: the joint is at rest, there is no direction of motion to brake against.
    assume(v0 != 0.0)
    A, J = float(PANDA_LIMITS.qdd_max_rad_s2[i]), float(PANDA_LIMITS.qddd_max_rad_s3[i])
    t, v, a, jerk = worst_case_stop(v0, i)

    t_stop = first_stop_time(t, v)
    assert t_stop <= t_avail + T_TOL_S
    # Never slower than Eq. (3) predicts (equal when there is a hold phase).
    eq3_s = float(joint_stopping_times(np.array([v0]), _single(PANDA_LIMITS, i))[0])
    assert t_stop <= eq3_s + T_TOL_S
    # Stays stopped: acceleration is zero too, and the velocity never reversed on the way.
    assert abs(v[-1]) < V_ZERO_TOL
    assert abs(a[-1]) < 1e-9
    assert np.all(np.sign(v0) * v >= -V_ZERO_TOL)
    # Within the limits at all times.
    assert np.max(np.abs(a)) <= A * (1 + 1e-12)
    assert np.max(np.abs(jerk)) <= J
    # The sampled accelerations are consistent with the applied jerk (finite differences).
    assert np.all(np.abs(np.diff(a)) <= J * np.diff(t) * (1 + 1e-9) + 1e-12)


@SETTINGS
@given(i=joint_index, r=st.floats(min_value=0.0, max_value=1.0, exclude_max=True))
def test_velocity_above_bound_does_not_stop_in_time(i: int, r: float) -> None:
    A = float(PANDA_LIMITS.qdd_max_rad_s2[i])
    ts = float(PANDA_LIMITS.t_slope_s[i])
    qd_max = float(PANDA_LIMITS.qd_max_rad_s[i])
    # Available times for which 0.5 q̈_max t_slope ≤ bound < q̇_max: there Eq. (3) is exact (a hold
    # phase exists), so Eq. (5) is tight. Below that speed Eq. (3) is a conservative bound and a
    # slightly larger velocity may still stop in time (see the test below).
    t_lo, t_hi = 3.0 * ts, qd_max / A + 2.5 * ts
    t_avail = t_lo + r * (t_hi - t_lo)
    bound = float(brake_velocity(t_avail, PANDA_LIMITS)[i])
    assume(0.0 < bound < qd_max)
    t, v, _, _ = worst_case_stop(1.05 * bound, i)
    assert first_stop_time(t, v) > t_avail + T_TOL_S


def test_eq3_is_conservative_at_low_speed() -> None:
    # Just above 2.5 t_slope the bound is tiny; the time-optimal stop from a = +q̈_max then needs
    # only (1 + √2) t_slope < 2.5 t_slope, so Eq. (3) over-estimates (safe side).
    i = 1
    ts = float(PANDA_LIMITS.t_slope_s[i])
    t, v, _, _ = worst_case_stop(1e-6, i)
    assert first_stop_time(t, v) == pytest.approx((1 + math.sqrt(2)) * ts, rel=1e-3)
    assert first_stop_time(t, v) < stopping_time(np.full(1, 1e-6), _single(PANDA_LIMITS, i))


def _single(limits: JointLimits, i: int) -> JointLimits:
    """The one-joint JointLimits of joint ``i``."""
    return JointLimits(
        **{f.name: getattr(limits, f.name)[i : i + 1] for f in dataclasses.fields(limits)}
    )


# ---------------------------------------------------------------------------------------------
# 5. Eq. (6): safe velocity bounds
# ---------------------------------------------------------------------------------------------


def test_safe_velocity_box_collapses_when_time_is_used_up() -> None:
    """Eq. (6) from Eqs. (4)-(5): t_col below Δt + t_acq leaves no velocity at all."""
    upper = brake_velocity(available_stop_time(0.03, 0.001, 0.033), PANDA_LIMITS)
    np.testing.assert_array_equal(upper, np.zeros(N_PANDA))


# ---------------------------------------------------------------------------------------------
# 6. JointLimits
# ---------------------------------------------------------------------------------------------

_FIELDS = [f.name for f in dataclasses.fields(JointLimits)]


@pytest.mark.parametrize("field", _FIELDS)
@pytest.mark.parametrize("length", [N_PANDA - 1, N_PANDA + 1])
def test_joint_limits_rejects_mismatched_lengths(field: str, length: int) -> None:
    kwargs = {name: getattr(PANDA_LIMITS, name) for name in _FIELDS}
    kwargs[field] = np.resize(kwargs[field], length)
    with pytest.raises(ValueError):
        JointLimits(**kwargs)


def test_panda_limits_shapes() -> None:
    assert PANDA_LIMITS.n == 7
    for name in _FIELDS:
        assert getattr(PANDA_LIMITS, name).shape == (7,)
    assert np.all(PANDA_LIMITS.q_min_rad < PANDA_LIMITS.q_max_rad)
    np.testing.assert_allclose(PANDA_LIMITS.t_slope_s, 0.002)


def test_q_mid_is_the_middle_of_each_range() -> None:
    q_mid = PANDA_LIMITS.q_mid_rad
    np.testing.assert_allclose(q_mid, 0.5 * (PANDA_LIMITS.q_min_rad + PANDA_LIMITS.q_max_rad))
    np.testing.assert_allclose(q_mid - PANDA_LIMITS.q_min_rad, PANDA_LIMITS.q_max_rad - q_mid)
    assert np.all(PANDA_LIMITS.q_min_rad <= q_mid)
    assert np.all(q_mid <= PANDA_LIMITS.q_max_rad)
    # Joint 4's range [−3.0718, −0.0698] excludes 0; its middle is ≈ −π/2.
    assert q_mid[3] == pytest.approx(-1.5708, abs=1e-4)
    assert PANDA_LIMITS.q_min_rad[3] < q_mid[3] < PANDA_LIMITS.q_max_rad[3] < 0.0
    # Joint 6's range [−0.0175, 3.7525] is asymmetric as well.
    assert q_mid[5] == pytest.approx(1.8675, abs=1e-4)


# ---------------------------------------------------------------------------------------------
# 7. The braking-model plug-in (plugins.BRAKING_MODELS) the step calls
# ---------------------------------------------------------------------------------------------


def _call(f: StepFunction, inputs: np.ndarray, n_out: int) -> tuple[int, np.ndarray]:
    """Call a plug-in as the step does: f(params, state, inputs, out)."""
    out, inputs = np.zeros(n_out), np.ascontiguousarray(inputs, dtype=float)
    ptrs = [a.ctypes.data_as(C_DOUBLE_P) for a in (f.params, f.state, inputs, out)]
    return int(f.pointer(*ptrs)), out


def _brake_inputs(t_stop_s, q, qd) -> np.ndarray:
    n = PANDA_LIMITS.n
    inputs = np.zeros(3 * n)
    inputs[BR_T * n : (BR_T + 1) * n] = t_stop_s
    inputs[BR_Q * n : (BR_Q + 1) * n] = q
    inputs[BR_QD * n : (BR_QD + 1) * n] = qd
    return inputs


@SETTINGS
@given(
    t=st.lists(st.floats(min_value=-0.1, max_value=1.0), min_size=N_PANDA, max_size=N_PANDA),
    qd=st.lists(st.floats(min_value=-3.0, max_value=3.0), min_size=N_PANDA, max_size=N_PANDA),
)
def test_constant_braking_plugin_is_eq5_per_joint(t: list[float], qd: list[float]) -> None:
    """The ``constant`` model: Eq. (5) of each joint at that joint's t'_stop, whatever q, q̇."""
    f = BRAKING_MODELS.make("constant", limits=PANDA_LIMITS)
    assert f.compiled and f.name == "constant"
    status, out = _call(f, _brake_inputs(t, HOME_Q_RAD, qd), N_PANDA)
    assert status == 0
    expected = np.array([brake_velocity(ti, PANDA_LIMITS)[i] for i, ti in enumerate(t)])
    np.testing.assert_allclose(out, expected, rtol=1e-15, atol=0.0)
    _, at_rest = _call(f, _brake_inputs(t, np.zeros(N_PANDA), np.zeros(N_PANDA)), N_PANDA)
    np.testing.assert_array_equal(out, at_rest)


def test_eq5_ufunc_keeps_nan_and_clamps() -> None:
    lim = PANDA_LIMITS
    args = (lim.t_slope_s[0], lim.qdd_max_rad_s2[0], lim.qd_max_rad_s[0])
    assert math.isnan(eq5_brake_speed(math.nan, *args))  # NaN is not read as "safe"
    assert eq5_brake_speed(-1.0, *args) == 0.0
    assert eq5_brake_speed(math.inf, *args) == lim.qd_max_rad_s[0]


def test_a_python_braking_model_runs_through_the_same_convention() -> None:
    """A plain-Python model (Eq. 5 halved, reading q̇) called as the step calls the compiled
    one: its ``out`` is what the function wrote, its ``state`` persists across calls."""
    lim, n = PANDA_LIMITS, PANDA_LIMITS.n

    def halved(params, state, inputs, out):
        out[:] = 0.5 * brake_velocity(inputs[:n], lim)
        state[0] += 1.0
        state[1] = np.max(np.abs(inputs[BR_QD * n : (BR_QD + 1) * n]))

    f = python_step_function(halved, [], [0.0, 0.0], 3 * n, n, "halved")
    assert not f.compiled and f.name == "halved"
    t = np.linspace(0.0, 0.3, n)
    for k in range(3):
        status, out = _call(f, _brake_inputs(t, HOME_Q_RAD, np.full(n, -0.25)), n)
        assert status == 0 and f.state[0] == k + 1 and f.state[1] == 0.25
        np.testing.assert_allclose(out, 0.5 * brake_velocity(t, lim), rtol=1e-15)


def test_a_raising_python_braking_model_returns_nonzero_and_keeps_the_error() -> None:
    def broken(params, state, inputs, out):
        raise ValueError("no braking data")

    f = python_step_function(broken, [], [], 3 * N_PANDA, N_PANDA, "broken")
    status, _ = _call(f, _brake_inputs(np.zeros(N_PANDA), HOME_Q_RAD, np.zeros(N_PANDA)), N_PANDA)
    assert status != 0
    assert [str(e) for e in f.error] == ["no braking data"]
