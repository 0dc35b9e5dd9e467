"""The step's plug-ins (``safety_sim.step``, ``safety_sim.plugins``): the built-in policies'
cfuncs against their formulas, a plain-Python policy end to end against the compiled
``braking_qp``, a failing plug-in's error, and the negative twin (no policy is unsafe)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np
import pytest

from safety_sim.braking import PANDA_LIMITS
from safety_sim.plugins import (
    BRAKING_MODELS,
    C_DOUBLE_P,
    POLICIES,
    StepFunction,
    python_step_function,
)
from safety_sim.policies import BrakingQpParams, IsoSsmParams, NoSafetyParams, ZonesParams
from safety_sim.policies.base import IN_BRAKE, IN_T, N_INPUTS, Policy, no_lead, policy_inputs
from safety_sim.runner import run_scenario
from safety_sim.scenario import ScenarioError, load_scenario, plugin_params
from tests.helpers import ColumnGrabber, with_mode

LIM = PANDA_LIMITS
N = LIM.n
V_H = 1.6
CTX = {"limits": LIM, "v_h_m_s": V_H, "dt_s": 0.001}
FRAME_S = 1.0 / 30.0  # the scenario's frame period [s]
T_REST_S = float(np.max(2.5 * LIM.qdd_max_rad_s2 / LIM.qddd_max_rad_s3))  # Eq. (3) at q̇ = 0


def _call(f: StepFunction, inputs: np.ndarray) -> np.ndarray:
    """Call a policy as the step does, f(params, state, inputs, out); returns out."""
    out, inputs = np.full(N, np.nan), np.ascontiguousarray(inputs, dtype=float)
    assert inputs.shape == (N_INPUTS,)
    status = f.pointer(*(a.ctypes.data_as(C_DOUBLE_P) for a in (f.params, f.state, inputs, out)))
    assert status == 0
    return out


def _vectors(seed: int = 0, k: int = 12):
    """(d_s, age, ee_speed, q̇, brake) tuples: random ones, and the edges (no frame yet:
    age = inf; a fresh frame: age 0; the robot at rest or at q̇_max)."""
    rng = np.random.default_rng(seed)
    out = [
        (2.0, 0.0, 0.0, np.zeros(N), LIM.qd_max_rad_s),
        (0.0, np.inf, 0.0, np.zeros(N), np.zeros(N)),
        (0.5, 0.05, 0.8, LIM.qd_max_rad_s, 0.5 * LIM.qd_max_rad_s),
        (0.29, 0.0, 0.0, -LIM.qd_max_rad_s, np.zeros(N)),
    ]
    for _ in range(k):
        out.append(
            (
                float(rng.uniform(0.0, 3.0)),
                float(rng.choice([0.0, rng.uniform(0.0, 0.3)])),
                float(rng.uniform(0.0, 1.5)),
                rng.uniform(-1, 1, N) * LIM.qd_max_rad_s,
                rng.uniform(0, 1, N) * LIM.qd_max_rad_s,
            )
        )
    return out


def _inputs(d_s, age, ee_speed, qd, brake, t=1.0):
    t_col = d_s / V_H
    t_avail = max(t_col - 0.001 - max(age, 0.03), 0.0)
    return policy_inputs(t, d_s, t_col, t_avail, age, age > 0.2, ee_speed, np.zeros(N), qd, brake)


# ---- (a) the built-in policies against their formulas ----------------------------------------


@pytest.mark.parametrize("lag", [True, False])
def test_braking_qp_is_the_braking_envelope(lag):
    """|q̇_bound| = the IN_BRAKE block (Eq. 5 at t'_stop − lead), the lead 2·t_slope with
    lag compensation, 0 without."""
    pol = POLICIES.make("braking_qp", BrakingQpParams(lag_compensation=lag), **CTX)
    assert isinstance(pol, Policy) and pol.function.compiled
    np.testing.assert_allclose(pol.brake_lead_s, 2.0 * LIM.t_slope_s if lag else 0.0)
    for d_s, age, ee, qd, brake in _vectors(1):
        np.testing.assert_array_equal(_call(pol.function, _inputs(d_s, age, ee, qd, brake)), brake)


def test_none_is_qd_max_whatever_the_inputs():
    pol = POLICIES.make("none", NoSafetyParams(), **CTX)
    np.testing.assert_array_equal(pol.brake_lead_s, np.zeros(N))
    for d_s, age, ee, qd, brake in _vectors(2):
        got = _call(pol.function, _inputs(d_s, age, ee, qd, brake))
        np.testing.assert_array_equal(got, LIM.qd_max_rad_s)


def _zones_expected(p: ZonesParams, d_s: float, age: float) -> np.ndarray:
    d = d_s - V_H * max(age, 0.0)  # the separation as it may be now
    scale = 0.0 if d < p.stop_radius_m else (p.slow_scale if d < p.slow_radius_m else 1.0)
    return scale * LIM.qd_max_rad_s


@pytest.mark.parametrize("params", [ZonesParams(), ZonesParams(0.5, 1.5, 0.5)])
def test_zones_stop_slow_and_full_speed(params):
    pol = POLICIES.make("zones", params, **CTX)
    seen = set()
    for d_s, age, ee, qd, brake in _vectors(3, k=40):
        got = _call(pol.function, _inputs(d_s, age, ee, qd, brake))
        np.testing.assert_allclose(got, _zones_expected(params, d_s, age), rtol=1e-15)
        seen.add(float(got[0] / LIM.qd_max_rad_s[0]))
    assert seen == {0.0, params.slow_scale, 1.0}  # every field was visited


def _iso_separation(p: IsoSsmParams, qd: np.ndarray, ee_speed: float, stopped: bool) -> float:
    """ISO/TS 15066 Eq. 1: S_p = v_h (T_r + T_s) + v_r T_r + v_r T_s / 2 + C + Z, T_s Eq. (3)
    at the measured q̇; once stopped, S_p of the robot at rest + the restart margin."""
    if stopped:
        s_p_rest = V_H * (p.reaction_time_s + T_REST_S) + p.intrusion_distance_m
        return s_p_rest + p.sensor_uncertainty_m + p.restart_margin_m
    t_s = float(np.max(np.abs(qd) / LIM.qdd_max_rad_s2 + 2.5 * LIM.t_slope_s))
    v_r, t_r = ee_speed, p.reaction_time_s
    s_s = 0.5 * v_r * t_s
    return V_H * (t_r + t_s) + v_r * t_r + s_s + p.intrusion_distance_m + p.sensor_uncertainty_m


def test_iso_ssm_against_the_protective_separation_distance():
    params = IsoSsmParams(intrusion_distance_m=0.02)
    seen = set()
    for d_s, age, ee, qd, brake in _vectors(4, k=40):
        pol = POLICIES.make("iso_ssm", params, **CTX)  # a fresh state: moving
        got = _call(pol.function, _inputs(d_s, age, ee, qd, brake))
        stop = d_s - V_H * max(age, 0.0) < _iso_separation(params, qd, ee, stopped=False)
        np.testing.assert_array_equal(got, np.zeros(N) if stop else LIM.qd_max_rad_s)
        assert pol.function.state[0] == (1.0 if stop else 0.0)
        seen.add(stop)
    assert seen == {True, False}


def test_iso_ssm_stop_and_restart_hysteresis():
    """At rest S_p is 0.218 m; stopped, the robot restarts only beyond S_p + 0.1 m."""
    params = IsoSsmParams()
    s_p = _iso_separation(params, np.zeros(N), 0.0, stopped=False)
    restart = _iso_separation(params, np.zeros(N), 0.0, stopped=True)
    assert s_p == pytest.approx(0.218) and restart == pytest.approx(s_p + 0.1)
    pol = POLICIES.make("iso_ssm", params, **CTX)
    # (d_s, stopped after it): approach, stop inside S_p, stay stopped between S_p and the
    # restart distance, restart beyond it, and a running robot does not stop in that band
    walk = [(1.0, False), (0.25, False), (0.2, True), (0.25, True), (0.31, True),
            (0.33, False), (0.25, False), (0.21, True)]  # fmt: skip
    for d_s, stopped in walk:
        got = _call(pol.function, _inputs(d_s, 0.0, 0.0, np.zeros(N), np.zeros(N)))
        assert (got == 0.0).all() == stopped and (stopped or (got == LIM.qd_max_rad_s).all())
        assert pol.function.state[0] == float(stopped), d_s


# ---- (b) a plain-Python policy end to end ------------------------------------------------------


@dataclass(frozen=True)
class EnvelopeParams:
    lag_compensation: bool = True


PY_ENVELOPE = "test_step_python_envelope"


@POLICIES.register(PY_ENVELOPE, EnvelopeParams)
def python_envelope(params: EnvelopeParams, limits, **_) -> Policy:
    """``braking_qp`` written as a plain-Python plug-in: the braking envelope as the bound."""
    n = limits.n

    def bound(p, state, inputs, out):
        out[:] = inputs[IN_BRAKE : IN_BRAKE + n]
        state[0] += 1.0  # calls: the state is the plug-in's and persists

    lead = 2.0 * limits.t_slope_s if params.lag_compensation else no_lead(n)
    return Policy(python_step_function(bound, [], [0.0], N_INPUTS, n, "python_envelope"), lead)


def _approach(duration_s: float = 3.5, source: str = "ground_truth"):
    """paper_fig5_approach cut to the human's walk in and first 0.5 s inside (entry 2.93 s)."""
    s = dataclasses.replace(load_scenario("paper_fig5_approach"), duration_s=duration_s)
    return dataclasses.replace(s, sensing=dataclasses.replace(s.sensing, source=source))


SAFETY = ("workspace_entry", "first_workspace_entry_s", "stopped_before_workspace_entry",
          "robot_max_joint_speed_at_workspace_entry_rad_s", "contact", "contact_while_moving",
          "min_separation_m", "min_footprint_distance_m", "min_sensed_separation_m",
          "path_progress_m", "frames_used")  # fmt: skip


def test_a_python_policy_gives_the_figures_of_the_compiled_braking_qp():
    runs = {}
    for mode in ("braking_qp", PY_ENVELOPE):
        grab = ColumnGrabber()
        runs[mode] = (run_scenario(with_mode(_approach(), mode), observers=[grab]), grab.columns)
    (compiled, c_cols), (python, p_cols) = runs["braking_qp"], runs[PY_ENVELOPE]
    assert python["plugins"]["policy"] == "python_envelope (python)"
    assert compiled["plugins"]["policy"] == "braking_qp (compiled)"
    assert python["plugins"]["braking_model"] == "constant (compiled)"
    assert python["workspace_entry"] and python["stopped_before_workspace_entry"]
    for key in SAFETY:
        want = compiled[key]
        assert python[key] == (pytest.approx(want, abs=1e-9) if type(want) is float else want), key
    for col in ("qd_bound_rad_s", "qd_meas_rad_s", "d_robot_human_m"):
        np.testing.assert_allclose(p_cols[col], c_cols[col], rtol=0, atol=1e-9, err_msg=col)


def test_a_python_policy_has_its_parameters_validated():
    assert plugin_params(POLICIES, PY_ENVELOPE, {"lag_compensation": False}, "controller.params")
    with pytest.raises(ScenarioError, match=r"controller\.params\.lag: unknown field"):
        plugin_params(POLICIES, PY_ENVELOPE, {"lag": False}, "controller.params")
    with pytest.raises(ScenarioError, match="expected true or false"):
        plugin_params(POLICIES, PY_ENVELOPE, {"lag_compensation": 1}, "controller.params")
    pol = POLICIES.make(PY_ENVELOPE, EnvelopeParams(), **CTX)
    brake = np.linspace(0.0, 1.0, N)
    np.testing.assert_array_equal(_call(pol.function, _inputs(1.0, 0.0, 0.0, brake, brake)), brake)
    assert pol.function.state[0] == 1.0


# ---- (c) a failing plug-in stops the run with its message, and the summary is kept --------


@dataclass(frozen=True)
class NoParams:
    pass


@POLICIES.register("test_step_raising_policy", NoParams)
def raising_policy(params: NoParams, limits, **_) -> Policy:
    def bound(p, state, inputs, out):
        if inputs[IN_T] >= 0.5:
            raise ValueError(f"the policy gave up at t={inputs[IN_T]:.3f} s")
        out[:] = 0.0

    return Policy(python_step_function(bound, [], [], N_INPUTS, limits.n, "gives_up"), no_lead())


@BRAKING_MODELS.register("test_step_raising_brake", NoParams)
def raising_brake(params: NoParams, limits, **_) -> StepFunction:
    def brake(p, state, inputs, out):  # called twice a step: the 600th call is at step 300
        state[0] += 1.0
        if state[0] >= 600:
            raise ZeroDivisionError("the braking table ran out")
        out[:] = 0.0

    return python_step_function(brake, [], [0.0], 3 * limits.n, limits.n, "runs_out")


@pytest.mark.parametrize(
    ("controller", "message", "t_fail"),
    [
        ({"mode": "test_step_raising_policy"},
         r"policy plug-in 'gives_up' failed: ValueError\('the policy gave up at t=0.500 s'\)",
         0.5),
        ({"braking_model": "test_step_raising_brake"},
         r"braking model plug-in 'runs_out' failed: ZeroDivisionError\('the braking table ran",
         0.299),
    ],
)  # fmt: skip
def test_a_raising_python_plugin_stops_the_run_and_leaves_a_summary(
    tmp_path, controller, message, t_fail
):
    s = _approach(1.0)
    s = dataclasses.replace(s, controller=dataclasses.replace(s.controller, **controller))
    grab = ColumnGrabber()
    finished = []
    grab.on_finish = finished.append
    with pytest.raises(RuntimeError, match=message):
        run_scenario(s, out_dir=tmp_path, observers=[grab])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["error"].startswith("RuntimeError: ") and message[:20] in summary["error"]
    assert summary["events"][-1]["kind"] == "error"
    assert summary["interrupted"] is False
    # the summary covers the steps logged before the failure (at least up to the frame before
    # it, see the test below), the observers saw those steps and got the same summary
    assert t_fail - FRAME_S < summary["sim_time_s"] <= t_fail + 1e-9
    assert len(grab.columns["t_s"]) == round(summary["sim_time_s"] * 1000)
    assert finished and finished[0]["error"] == summary["error"]


def test_the_steps_before_a_failing_plugin_are_all_kept():
    grab, finished = ColumnGrabber(), []
    grab.on_finish = finished.append
    with pytest.raises(RuntimeError, match="the policy gave up"):
        run_scenario(with_mode(_approach(1.0), "test_step_raising_policy"), observers=[grab])
    assert finished[0]["sim_time_s"] == pytest.approx(0.5, abs=1e-9)  # steps 0..499


# ---- (d) the negative twin: without a policy the same approach is unsafe ---------------------


def test_no_policy_is_unsafe_where_braking_qp_is_safe():
    """The scenario's own sensors, the human's walk in: braking_qp has the robot stopped when
    the human's true footprint enters the workspace; with ``none`` it is still moving."""
    s = _approach(3.5, source=load_scenario("paper_fig5_approach").sensing.source)
    safe, unsafe = (run_scenario(with_mode(s, mode)) for mode in ("braking_qp", "none"))
    for run in (safe, unsafe):  # the same human, into the workspace at 2.93 s
        assert run["workspace_entry"]
        assert run["first_workspace_entry_s"] == pytest.approx(2.93, abs=0.02)
    assert safe["stopped_before_workspace_entry"] is True
    assert safe["robot_max_joint_speed_at_workspace_entry_rad_s"] <= 0.01
    assert safe["contact_while_moving"] is False
    assert unsafe["stopped_before_workspace_entry"] is False
    assert unsafe["robot_max_joint_speed_at_workspace_entry_rad_s"] > 0.1
