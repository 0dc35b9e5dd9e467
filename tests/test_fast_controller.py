"""The fused controller gives the reference formulation's commands on recorded states."""

import dataclasses as dc

import mujoco
import numpy as np
import pytest

from safety_sim.control.fast import FastVelocityQpController
from safety_sim.runner import ClosedLoop
from safety_sim.scenario import load_scenario
from safety_sim.trajectory import TimeScaledReference
from tests.helpers import run_with_columns


@pytest.fixture(scope="module")
def recorded():
    base = load_scenario("paper_fig5_approach")
    s = dc.replace(
        base,
        duration_s=4.5,
        sensing=dc.replace(base.sensing, source="ground_truth"),
        controller=dc.replace(base.controller, implementation="reference"),
    )
    _, cols, _ = run_with_columns(s)
    return s, cols


def test_fast_equals_reference_on_recorded_states(recorded):
    s, cols = recorded
    loop = ClosedLoop(s)
    ref_ctrl = loop.controller
    ix = loop.scene.index
    fast = FastVelocityQpController(
        loop.scene.model,
        ix.ee_site,
        ix.robot_dof_adr,
        TimeScaledReference(loop.reference.trajectory),
        loop.limits,
        ref_ctrl.velocity_limits,
    )
    m, d = loop.scene.model, loop.sim.data
    diffs, active = [], 0
    for i in range(1, len(cols["t_s"]), 5):
        q, qd = cols["q_rad"][i], cols["qd_meas_rad_s"][i]
        bound = cols["qd_bound_rad_s"][i]
        d.qpos[:7], d.qvel[:7] = q, qd
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        tau = 0.9 * cols["t_s"][i]  # any reference time: both see the same
        for c in (ref_ctrl, fast):
            c.reference.seek(tau)
            c.last_cmd_rad_s = cols["qd_cmd_rad_s"][i - 1].copy()
        a = ref_ctrl.update(d, q, qd, bound, 0.001)
        b = fast.update(d, q, qd, bound, 0.001)
        assert a.alpha == pytest.approx(b.alpha, abs=1e-9)
        assert a.ee_speed_m_s == pytest.approx(b.ee_speed_m_s, rel=1e-12, abs=1e-15)
        assert a.v_des_norm_m_s == pytest.approx(b.v_des_norm_m_s, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(a.v_des, b.v_des, atol=1e-9)
        np.testing.assert_allclose(a.lower_rad_s, b.lower_rad_s, atol=1e-12)
        np.testing.assert_allclose(a.upper_rad_s, b.upper_rad_s, atol=1e-12)
        diffs.append(np.max(np.abs(a.qd_cmd_rad_s - b.qd_cmd_rad_s)))
        active += bool(np.any(np.isclose(np.abs(b.qd_cmd_rad_s), bound)))
    assert max(diffs) < 1e-6  # piqp's own accuracy on this problem is ~4e-7 rad/s
    assert active > 10  # the comparison covers states where the braking bound is active


def test_fast_controller_falls_back_on_failure(recorded, monkeypatch):
    s, _ = recorded
    loop = ClosedLoop(dc.replace(s, controller=dc.replace(s.controller, implementation="fast")))
    c = loop.controller
    assert isinstance(c, FastVelocityQpController)
    d = loop.sim.data
    d.qpos[:7] = loop.q0_rad
    mujoco.mj_kinematics(loop.scene.model, d)
    mujoco.mj_comPos(loop.scene.model, d)
    c.last_cmd_rad_s = np.full(7, 0.5)
    monkeypatch.setattr(mujoco, "mju_boxQP", lambda *a: -1)
    out = c.update(d, loop.q0_rad, np.zeros(7), np.full(7, 2.0), 0.001)
    assert out.fallback and c.fallbacks == 1
    np.testing.assert_allclose(out.qd_cmd_rad_s, 0.5 - loop.limits.qdd_max_rad_s2 * 0.001)


def test_a_nan_bound_falls_back_to_the_braking_stop(recorded):
    s, _ = recorded
    loop = ClosedLoop(dc.replace(s, controller=dc.replace(s.controller, implementation="fast")))
    c, d = loop.controller, loop.sim.data
    d.qpos[:7] = loop.q0_rad
    mujoco.mj_kinematics(loop.scene.model, d)
    mujoco.mj_comPos(loop.scene.model, d)
    c.last_cmd_rad_s = np.full(7, 0.5)
    bound = np.full(7, 2.0)
    bound[3] = np.nan
    out = c.update(d, loop.q0_rad, np.zeros(7), bound, 0.001)
    assert out.fallback and out.alpha == 0.0
    assert np.all(np.isfinite(out.qd_cmd_rad_s))
