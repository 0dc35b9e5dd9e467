"""The 1 kHz step's ground-truth kernels against straightforward formulations.

The step (``safety_sim.step``) calls compiled kernels for the human's capsules, the footprint
distance, the human's speed and the human-robot distance; each is compared here with the oracle
in ``tests/oracles/ground_truth_oracle.py`` (plain numpy, or every pair by ``mj_geomDistance``)
on random inputs and along walks, within a tolerance of rounding (the kernels' operations are
in another order). The robot interface's kernels are tested in ``tests/test_robot.py``.
"""

from __future__ import annotations

from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from safety_sim.braking import PANDA_LIMITS
from safety_sim.ground_truth import (
    FAR_M,
    Capsules,
    ContactMonitor,
    HumanGroundTruth,
    _candidates_kernel,
    _sphere_bounds_kernel,
    capped_distance_kernel,
    footprint_distance,
    human_capsules,
)
from safety_sim.human import BodyPose, HumanMotion, HumanScript, Phase
from safety_sim.setup_ik import HOME_Q_RAD
from safety_sim.sim import Simulation
from safety_sim.workspace import WorkspaceCircle
from tests.oracles.ground_truth_oracle import (
    HumanStepOracle,
    distance_reference,
    footprint_distance_reference,
    human_capsules_reference,
    lower_bounds_reference,
)

TOL = 1e-12  # [m] a few ulps of the numpy formulation's arithmetic
DIST_TOL_M = 1e-9  # mj_geomDistance's result in another visiting order


def _lower_bounds(mon, data):
    """The monitor's sphere lower bounds of every pair's distance [m], shape (h, r)."""
    return _sphere_bounds_kernel(data.geom_xpos, mon._hg, mon._rg, mon._rhr)[0]


def _segment_bounds(mon, data):
    """The monitor's segment lower bounds of every pair's distance [m], shape (h, r), at least
    the sphere bounds: |c_r − segment_h| − radius_h − rbound_r − margin_r."""
    everyone = np.full((len(mon._hg), len(mon._rg)), -np.inf)
    idx, bound = _candidates_kernel(
        data.geom_xpos, data.geom_xmat, mon._hg, mon._rg, mon._hseg, mon._rrad, everyone, np.inf
    )
    out = np.empty(everyone.size)
    out[idx] = bound
    return out.reshape(everyone.shape)


def _random_data(rng, ngeom):
    quat = rng.normal(size=(ngeom, 4))
    xmat = np.zeros((ngeom, 9))
    for g in range(ngeom):
        mujoco.mju_quat2Mat(xmat[g], quat[g] / np.linalg.norm(quat[g]))
    return SimpleNamespace(geom_xpos=rng.uniform(-2, 2, (ngeom, 3)), geom_xmat=xmat)


def test_capsules_and_footprint_agree_with_the_oracle_on_random_inputs():
    rng = np.random.default_rng(1)
    for _ in range(300):
        ngeom = int(rng.integers(3, 30))
        data = _random_data(rng, ngeom)
        model = SimpleNamespace(geom_size=rng.uniform(0.0, 0.5, (ngeom, 3)))
        k = int(rng.integers(1, ngeom))
        start = int(rng.integers(0, ngeom - k + 1))
        contiguous = rng.random() < 0.5
        geoms = np.arange(start, start + k) if contiguous else rng.choice(ngeom, k, replace=False)
        fast, ref = human_capsules(model, data, geoms), human_capsules_reference(model, data, geoms)
        np.testing.assert_allclose(fast.a_m, ref.a_m, rtol=0, atol=TOL)
        np.testing.assert_allclose(fast.b_m, ref.b_m, rtol=0, atol=TOL)
        np.testing.assert_array_equal(fast.radius_m, ref.radius_m)
        np.testing.assert_allclose(fast.endpoints_m, np.r_[ref.a_m, ref.b_m], rtol=0, atol=TOL)
        assert fast.endpoints_m is not fast.endpoints_m  # a new array each time
        if rng.random() < 0.2:  # degenerate segments (a == b) and centres on a segment
            fast = Capsules(fast.a_m, fast.a_m.copy(), fast.radius_m)
        circle = WorkspaceCircle(rng.uniform(-1, 1, 2), float(rng.uniform(0.1, 1.5)), 0.0, 0.0)
        if rng.random() < 0.1:
            circle = WorkspaceCircle(fast.a_m[0, :2].copy(), circle.radius_m, 0.0, 0.0)
        expected = footprint_distance_reference(fast, circle)
        assert footprint_distance(fast, circle) == pytest.approx(expected, abs=TOL)


def test_human_ground_truth_agrees_with_the_oracle_over_random_walks():
    """Footprint distance and the surface-speed bound per step, 0 at the first step."""
    rng = np.random.default_rng(7)
    for _ in range(40):
        ngeom = int(rng.integers(3, 20))
        k = int(rng.integers(1, ngeom))
        geoms = rng.choice(ngeom, k, replace=False)
        model = SimpleNamespace(geom_size=rng.uniform(0.0, 0.5, (ngeom, 3)))
        circle = WorkspaceCircle(rng.uniform(-1, 1, 2), float(rng.uniform(0.1, 1.5)), 0.0, 0.0)
        truth = HumanGroundTruth(model, geoms, circle, dt_s=1e-3)
        oracle = HumanStepOracle(model, geoms, circle, dt_s=1e-3)
        data = _random_data(rng, ngeom)
        speeds = []
        for _step in range(30):
            moving = rng.random() < 0.8
            data.geom_xpos = data.geom_xpos + rng.normal(scale=1e-3, size=(ngeom, 3)) * moving
            if rng.random() < 0.3:  # and turn a little
                data.geom_xmat = _random_data(rng, ngeom).geom_xmat * 1e-3 + data.geom_xmat
            (d_fp, speed), (d_ref, s_ref) = truth.step(data), oracle.step(data)
            assert d_fp == pytest.approx(d_ref, abs=TOL)
            assert speed == pytest.approx(s_ref, rel=1e-9, abs=1e-9)
            speeds.append(speed)
        assert speeds[0] == 0.0 and max(speeds) > 0.0


def _random_state(m, d, rng):
    d.qpos[:7] = rng.uniform(PANDA_LIMITS.q_min_rad, PANDA_LIMITS.q_max_rad)
    d.mocap_pos[:, 0] = rng.uniform(0.0, 1.6)
    d.mocap_pos[:, 1] = rng.uniform(-0.8, 0.8)
    yaw = rng.uniform(-np.pi, np.pi)
    d.mocap_quat[0] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    mujoco.mj_kinematics(m, d)


def test_contact_distance_agrees_with_every_pair_in_index_order(scene):
    """Culled, sorted visiting with skipped pairs gives the minimum over every pair."""
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    rng = np.random.default_rng(2)
    near = 0
    for _ in range(80):
        _random_state(m, d, rng)
        np.testing.assert_allclose(
            _lower_bounds(mon, d), lower_bounds_reference(mon, d), rtol=0, atol=TOL
        )
        every = distance_reference(mon, d)
        for cap in (FAR_M, 0.5, 0.05, 0.01):
            assert mon.distance(d, cap) == pytest.approx(min(every, cap), abs=DIST_TOL_M)
            near += every < cap
    assert near > 30  # the exact path was exercised, contacts included


def test_segment_bounds_are_lower_bounds_tighter_than_spheres(scene):
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    rng = np.random.default_rng(7)
    gain = 0.0
    for _ in range(60):
        _random_state(m, d, rng)
        seg, sphere = _segment_bounds(mon, d), _lower_bounds(mon, d)
        assert np.all(seg >= sphere - 1e-12)
        true = np.array(
            [
                [mujoco.mj_geomDistance(m, d, int(h), int(r), 10.0, None) for r in mon.robot_geoms]
                for h in mon.human_geoms
            ]
        )
        assert np.all(true - mon.margin_m[None, :] >= seg - 1e-6)
        gain += float(np.mean(seg - sphere))
    assert gain / 60 > 0.05  # tighter on average by centimetres, or it is not worth a kernel


def test_capped_distance_skips_only_provably_far_steps(scene):
    """Along a walk (≤ 8 mm per call) the step's capped distance is min(true distance, cap)
    at every call, though most far calls are skipped."""
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    contact, state = mon.arrays(), np.array([0.0, 0.0, FAR_M])
    d.qpos[:7] = HOME_Q_RAD
    skipped = 0
    for x in np.linspace(2.0, 0.1, 600):  # 3.2 mm per call, into the robot
        d.mocap_pos[:, 0] = x
        mujoco.mj_kinematics(m, d)
        skipped += state[0] > 0  # C_SKIP: calls left that return the cap without work
        got = capped_distance_kernel(
            m._address, d._address, d.geom_xpos, d.geom_xmat, contact, state, 0.05
        )
        assert got == pytest.approx(min(distance_reference(mon, d), 0.05), abs=DIST_TOL_M)
    assert skipped > 100


def test_body_poses_are_the_pose_block_row_and_set_human_writes_them(scene):
    m = HumanMotion(HumanScript((3.0, 0.0), 180.0, (Phase("walk", to_m=(1.0, 0.0)),)))
    poses, block = m.body_poses(0.3, "human_"), m.pose_blocks([0.3])[0]
    for pose, row in zip(poses.values(), block, strict=True):
        assert isinstance(pose, BodyPose)
        assert np.array_equal(row, np.r_[pose.pos_m, pose.quat_wxyz])
    moved = BodyPose(np.array([0.5, 0.5, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    poses["human_root"] = moved
    sim = Simulation(scene)
    sim.set_human(poses)
    for name, pose in poses.items():
        mid = sim.mocap_id(name)
        assert np.array_equal(sim.data.mocap_pos[mid], pose.pos_m)
        assert np.array_equal(sim.data.mocap_quat[mid], pose.quat_wxyz)


@pytest.mark.parametrize(
    ("cls", "args"),
    [
        (BodyPose, (np.zeros(3), np.ones(4))),
        (Capsules, (np.zeros((2, 3)), np.ones((2, 3)), np.ones(2))),
    ],
)
def test_per_step_records_are_immutable_typed_records(cls, args):
    """Records built per step are NamedTuples: the fields in the constructor's order,
    immutable, replaceable, with a readable repr."""
    import inspect

    names = list(cls._fields)
    assert list(inspect.signature(cls).parameters) == names
    obj = cls(*args)
    assert [getattr(obj, n) for n in names[: len(args)]] == list(args)
    with pytest.raises(AttributeError):
        setattr(obj, names[0], None)
    other = obj._replace(**{names[0]: "x"})
    assert getattr(other, names[0]) == "x" and type(other) is cls
    assert repr(obj).startswith(cls.__name__ + "(")
