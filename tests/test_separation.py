from types import SimpleNamespace

import numpy as np
import pytest

from safety_sim.separation import GroundTruthSource, SeparationReading
from safety_sim.timing import FrameTiming, frame_state


class SeparationMonitor:
    """The step's frame timing (timing.frame_state over a FrameTiming) driven from Python."""

    def __init__(self, v_h_m_s=1.6, dt_s=0.001, t_acq_s=0.03, rule="held",
                 stale_timeout_s=0.2, frame_period_s=1.0 / 30.0):  # fmt: skip
        self.timing = FrameTiming(v_h_m_s, dt_s, t_acq_s, rule, stale_timeout_s, frame_period_s)
        self.pushed = []  # the reading objects, rows of the timing's readings

    def push(self, reading):
        self.timing.push(reading)
        self.pushed.append(reading)

    def state(self, t_s):
        tm = self.timing
        have, d, t_col, t_avail, age, stale = frame_state(tm.params, tm.readings, tm.n,
                                                          tm.state, t_s)  # fmt: skip
        cur = int(tm.state[1])
        return SimpleNamespace(
            reading=self.pushed[cur] if have else None, distance_m=d, t_col_s=t_col,
            t_stop_available_s=t_avail, frame_age_s=age, stale=stale,
        )  # fmt: skip


def _reading(t, d, latency=0.03):
    return SeparationReading(t_capture_s=t, latency_s=latency, human_seen=True, distance_m=d)


def test_reading_usable_only_after_acquisition_time():
    mon = SeparationMonitor(t_acq_s=0.03)
    mon.push(_reading(0.0, 1.6))
    assert mon.state(0.029).reading is None
    s = mon.state(0.030)
    assert s.reading is not None and s.distance_m == 1.6


def test_newest_usable_frame_wins():
    mon = SeparationMonitor()
    for k in range(3):
        mon.push(_reading(k / 30, 2.0 - k * 0.1))
    s = mon.state(2 / 30 + 0.03)
    assert s.distance_m == pytest.approx(1.8)


def test_paper_rule_is_eq4_and_conservative_subtracts_age():
    cases = (
        ("paper", 1.0 - 0.001 - 0.03),
        ("conservative", 1.0 - 0.001 - 0.05),
        ("held", 1.0 - 0.001 - (0.03 + 1 / 30)),  # the age the frame reaches before the next
    )
    for rule, expected in cases:
        mon = SeparationMonitor(rule=rule)
        mon.push(_reading(0.0, 1.6))
        s = mon.state(0.05)
        assert s.t_col_s == pytest.approx(1.0)
        assert s.t_stop_available_s == pytest.approx(expected)


def test_held_rule_is_constant_between_frames_and_ages_late_frames():
    mon = SeparationMonitor(rule="held")
    mon.push(_reading(0.0, 1.6))
    a, b = mon.state(0.031).t_stop_available_s, mon.state(0.063).t_stop_available_s
    assert a == b
    late = mon.state(0.1)
    assert late.t_stop_available_s == pytest.approx(1.0 - 0.001 - 0.1)


def test_dead_sensor_drives_available_time_to_zero_under_every_rule():
    for rule in ("paper", "conservative", "held"):
        mon = SeparationMonitor(rule=rule, stale_timeout_s=0.2)
        mon.push(_reading(0.0, 1.6))
        assert not mon.state(0.1).stale
        late = mon.state(1.2)
        assert late.stale and late.t_stop_available_s == 0.0


def test_no_reading_yet_means_no_motion():
    assert SeparationMonitor().state(0.0).t_stop_available_s == 0.0


def test_ground_truth_source_is_conservative_wrt_footprint(scene):
    import mujoco

    from safety_sim.ground_truth import footprint_distance, human_capsules
    from safety_sim.workspace import WorkspaceCircle

    circle = WorkspaceCircle(np.zeros(2), 0.8, 0.7, 0.1)
    src = GroundTruthSource(scene.model, scene.index.human_geoms, circle)
    d = mujoco.MjData(scene.model)
    rng = np.random.default_rng(0)
    for x in (3.0, 2.0, 1.2):
        d.mocap_pos[:, 0] = x
        mujoco.mj_kinematics(scene.model, d)
        r = src.capture(d, rng)
        fp = footprint_distance(human_capsules(scene.model, d, scene.index.human_geoms), circle)
        assert 0.0 <= r.distance_m <= fp + 1e-9
        assert r.ellipse.contains(r.points_m[:, :2], 1e-9).all()


def test_ellipse_separation_is_a_lower_bound_of_the_points_distance():
    """d_s is the fitted ellipse's distance to the circle: never above the nearest point's,
    0 exactly when the ellipse reaches the circle, and the nearest point is on the ellipse."""
    from safety_sim.sensing.ellipse import GeometryError
    from safety_sim.separation import ellipse_separation, grouped_separation
    from safety_sim.workspace import WorkspaceCircle

    rng = np.random.default_rng(11)
    circle = WorkspaceCircle(np.array([0.2, -0.1]), 0.6, 0.5, 0.1)
    for _ in range(200):
        n = int(rng.integers(1, 400))
        pts = rng.normal(size=(n, 2)) * rng.uniform(0.05, 0.5, 2) + rng.uniform(-3, 3, 2)
        d, ellipse, nearest = ellipse_separation(pts, circle)
        true = np.min(np.linalg.norm(pts - circle.center_xy_m, axis=1)) - circle.radius_m
        assert 0.0 <= d <= max(true, 0.0) + 1e-12
        assert ellipse.contains(pts, tol=0.0).all() and ellipse.contains(nearest, tol=1e-9)
        gap = np.linalg.norm(nearest - circle.center_xy_m) - circle.radius_m
        assert d == pytest.approx(max(gap, 0.0), abs=1e-9)
    two = [rng.normal(size=(30, 2)) + 3.0, rng.normal(size=(30, 2)) * 0.1 + [1.2, 0.0]]
    assert grouped_separation(two, circle)[0] == ellipse_separation(two[1], circle)[0]
    for bad in (np.zeros((0, 2)), np.array([[0.0, np.nan], [1.0, 1.0], [0.0, 1.0]])):
        with pytest.raises(GeometryError):
            ellipse_separation(bad, circle)
