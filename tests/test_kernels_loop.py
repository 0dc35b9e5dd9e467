"""The 1 kHz loop's optimised pieces equal their straightforward formulations, float for float.

Each optimised function (plain-float human poses, numba kernels, caches, skipped work) is
compared with the reference formulation kept next to it, on random inputs and on every
scenario's script; equality is exact (np.array_equal / ==), not a tolerance.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from safety_sim.braking import PANDA_LIMITS, JointLimits
from safety_sim.ground_truth import (
    Capsules,
    ContactMonitor,
    footprint_distance,
    footprint_distance_reference,
    human_capsules,
    human_capsules_reference,
)
from safety_sim.human import BodyPose, BodyPoses, HumanMotion, HumanScript, Phase
from safety_sim.policies import BrakingQpPolicy, PolicyInput
from safety_sim.robot import FrankaVelocityInterface, RateLimiter
from safety_sim.scenario import SCENARIO_DIR, load_scenario
from safety_sim.separation import SafetyState
from safety_sim.setup_ik import HOME_Q_RAD
from safety_sim.sim import Simulation
from safety_sim.workspace import WorkspaceCircle


def _same_poses(fast: dict, ref: dict) -> bool:
    return list(fast) == list(ref) and all(
        np.array_equal(fast[k].pos_m, ref[k].pos_m)
        and np.array_equal(fast[k].quat_wxyz, ref[k].quat_wxyz)
        for k in ref
    )


def _random_script(rng: np.random.Generator) -> HumanScript:
    phases = []
    for _ in range(int(rng.integers(1, 9))):
        kind = str(rng.choice(["walk", "pause", "turn", "reach", "retract"]))
        arm = str(rng.choice(["left", "right"]))
        if kind == "walk":
            phases.append(
                Phase("walk", to_m=tuple(rng.uniform(-3, 3, 2)), speed_m_s=0.3 + rng.random())
            )
        elif kind == "reach":
            # targets anywhere, including straight below a shoulder (the slerp's ω ≈ 0)
            target = tuple(rng.uniform(-3, 3, 3)) if rng.random() < 0.8 else (0.0, 0.21, 0.2)
            phases.append(Phase("reach", arm=arm, target_m=target, duration_s=rng.uniform(0, 1.5)))
        else:
            phases.append(
                Phase(
                    kind,
                    arm=arm,
                    duration_s=rng.uniform(0, 1.5),
                    heading_deg=rng.uniform(-400, 400),
                )
            )
    return HumanScript(tuple(rng.uniform(-3, 3, 2)), float(rng.uniform(-360, 360)), tuple(phases))


def _scenario_scripts() -> list[HumanScript]:
    out = []
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        s = load_scenario(str(path))
        out += [h.script() for h in (s.human, *s.other_humans)]
    return out


def test_body_poses_equal_the_reference_formulation():
    rng = np.random.default_rng(0)
    scripts = _scenario_scripts() + [_random_script(rng) for _ in range(40)]
    for script in scripts:
        fast, ref = HumanMotion(script), HumanMotion(script)
        # random times, every phase's start and end, and the exact ends' neighbours
        bounds = [t0 + dt for t0, dt, _ in fast._starts] + [t0 for t0, _, _ in fast._starts]
        ts = np.concatenate(
            [rng.uniform(-0.1, fast.duration_s + 0.3, 150), bounds, np.nextafter(bounds, -1.0)]
        )
        for t in ts:
            for prefix in ("human_", "human2_"):
                poses = fast.body_poses(float(t), prefix)
                assert _same_poses(poses, ref._poses(ref.state(float(t)), prefix)), (script, t)


def test_body_poses_block_is_their_storage():
    m = HumanMotion(HumanScript((3.0, 0.0), 180.0, (Phase("walk", to_m=(1.0, 0.0)),)))
    poses = m.body_poses(0.3, "human_")
    assert isinstance(poses, BodyPoses) and list(poses) == list(poses.names)
    for i, pose in enumerate(poses.values()):
        assert isinstance(pose, BodyPose)
        assert np.array_equal(poses.block[i], np.r_[pose.pos_m, pose.quat_wxyz])
    assert m.body_poses(0.3, "human_").block is not poses.block  # never shared between calls


def test_set_human_writes_a_changed_body_poses_body_by_body(scene):
    m = HumanMotion(HumanScript((3.0, 0.0), 180.0, (Phase("walk", to_m=(1.0, 0.0)),)))
    moved = BodyPose(np.array([0.5, 0.5, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    changes = [
        lambda p: p.__setitem__("human_root", moved),
        lambda p: p.update(human_root=moved),
        lambda p: p.__ior__({"human_root": moved}),
        lambda p: (p.pop("human_root"), p.setdefault("human_root", moved)),
    ]
    for change in changes:
        poses = m.body_poses(0.3)
        change(poses)
        assert poses.block is None
        sim = Simulation(scene)
        sim.set_human(poses)
        mid = scene.index.human_mocap["human_root"]
        assert np.array_equal(sim.data.mocap_pos[mid], moved.pos_m)
        assert np.array_equal(sim.data.mocap_quat[mid], moved.quat_wxyz)


def test_set_human_block_path_writes_what_the_per_body_path_writes(scene):
    fast, slow = Simulation(scene), Simulation(scene)
    m = HumanMotion(_scenario_scripts()[0])
    for t in np.linspace(0.0, m.duration_s, 40):
        poses = m.body_poses(float(t))
        fast.set_human(poses)
        slow.set_human(dict(poses))  # a plain dict takes the per-body path
        assert np.array_equal(fast.data.mocap_pos, slow.data.mocap_pos)
        assert np.array_equal(fast.data.mocap_quat, slow.data.mocap_quat)
    assert np.any(fast.data.mocap_pos != 0.0)


def test_capsules_and_footprint_equal_the_reference_on_random_inputs():
    rng = np.random.default_rng(1)
    for _ in range(300):
        ngeom = int(rng.integers(3, 30))
        quat = rng.normal(size=(ngeom, 4))
        xmat = np.zeros((ngeom, 9))
        for g in range(ngeom):
            mujoco.mju_quat2Mat(xmat[g], quat[g] / np.linalg.norm(quat[g]))
        data = SimpleNamespace(geom_xpos=rng.uniform(-2, 2, (ngeom, 3)), geom_xmat=xmat)
        model = SimpleNamespace(geom_size=rng.uniform(0.0, 0.5, (ngeom, 3)))
        k = int(rng.integers(1, ngeom))
        contiguous = rng.random() < 0.5
        start = int(rng.integers(0, ngeom - k + 1))
        geoms = np.arange(start, start + k) if contiguous else rng.choice(ngeom, k, replace=False)
        fast, ref = human_capsules(model, data, geoms), human_capsules_reference(model, data, geoms)
        assert np.array_equal(fast.a_m, ref.a_m) and np.array_equal(fast.b_m, ref.b_m)
        assert np.array_equal(fast.radius_m, ref.radius_m)
        assert np.array_equal(fast.endpoints_m, ref.endpoints_m)
        assert fast.endpoints_m is not fast.endpoints_m  # a new array, as concatenate gave
        if rng.random() < 0.2:  # degenerate segments (a == b) and centres on a segment
            fast = Capsules(fast.a_m, fast.a_m.copy(), fast.radius_m)
        circle = WorkspaceCircle(rng.uniform(-1, 1, 2), float(rng.uniform(0.1, 1.5)), 0.0, 0.0)
        if rng.random() < 0.1:
            circle = WorkspaceCircle(fast.a_m[0, :2].copy(), circle.radius_m, 0.0, 0.0)
        assert footprint_distance(fast, circle) == footprint_distance_reference(fast, circle)


def _random_state(m, d, rng):
    d.qpos[:7] = rng.uniform(PANDA_LIMITS.q_min_rad, PANDA_LIMITS.q_max_rad)
    d.mocap_pos[:, 0] = rng.uniform(0.0, 1.6)
    d.mocap_pos[:, 1] = rng.uniform(-0.8, 0.8)
    yaw = rng.uniform(-np.pi, np.pi)
    d.mocap_quat[0] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    mujoco.mj_kinematics(m, d)


def test_contact_distance_equals_every_pair_in_index_order(scene):
    """Sorted visiting with skipped pairs gives the minimum of evaluating every pair."""
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    rng = np.random.default_rng(2)
    near = 0
    for _ in range(150):
        _random_state(m, d, rng)
        assert np.array_equal(mon.lower_bounds(d), mon.lower_bounds_reference(d))
        for cap in (10.0, 0.5, 0.05, 0.01):
            fast, ref = mon.distance(d, cap), mon.distance_reference(d, cap)
            assert fast == ref
            near += ref < cap
    assert near > 50  # the exact path was exercised, contacts included


def test_segment_bounds_are_lower_bounds_tighter_than_spheres(scene):
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    rng = np.random.default_rng(7)
    gain = 0.0
    for _ in range(60):
        _random_state(m, d, rng)
        seg, sphere = mon.segment_bounds(d), mon.lower_bounds(d)
        assert np.all(seg >= sphere - 1e-12)
        true = np.array(
            [
                [mujoco.mj_geomDistance(m, d, int(h), int(r), 10.0, None) for r in mon.robot_geoms]
                for h in mon.human_geoms
            ]
        )
        assert np.all(true >= seg - 1e-6)
        gain += float(np.mean(seg - sphere))
    assert gain / 60 > 0.05  # tighter on average by centimetres, or it is not worth a kernel


def test_capped_distance_skips_only_provably_far_steps(scene):
    """Along a walk (≤ 8 mm per call), capped_distance equals min(true distance, cap)."""
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    d.qpos[:7] = HOME_Q_RAD
    skipped = 0
    for x in np.linspace(2.0, 0.1, 600):  # 3.2 mm per call, into the robot
        d.mocap_pos[:, 0] = x
        mujoco.mj_kinematics(m, d)
        skipped += mon._skip > 0
        assert mon.capped_distance(d, 0.05) == mon.distance_reference(d, 0.05)
    assert skipped > 100


def test_rate_limiter_kernel_equals_the_reference():
    rng = np.random.default_rng(3)
    slow = JointLimits(
        *(
            np.asarray(a) * 0.01
            for a in (
                PANDA_LIMITS.q_min_rad,
                PANDA_LIMITS.q_max_rad,
                PANDA_LIMITS.qd_max_rad_s,
                PANDA_LIMITS.qdd_max_rad_s2,
                PANDA_LIMITS.qddd_max_rad_s3,
            )
        )
    )
    for limits in (PANDA_LIMITS, slow):
        fast, ref = RateLimiter(limits, 0.001), RateLimiter(limits, 0.001)
        cmd = np.zeros(7)
        for i in range(3000):
            if i % int(rng.integers(1, 60)) == 0:  # steps, holds and tiny changes
                cmd = rng.uniform(-3, 3, 7) * rng.choice([0.0, 1e-12, 0.1, 1.0])
            v, v_ref = fast(cmd), ref.reference_call(cmd)
            assert np.array_equal(v, v_ref) and np.array_equal(fast.qdd_rad_s2, ref.qdd_rad_s2)
            assert fast.limited_count == ref.limited_count
        assert 0 < fast.limited_count < 3000


@pytest.mark.parametrize("kv", [300.0, 1e5])  # 1e5: saturating torques
def test_apply_equals_the_reference(scene, kv):
    from safety_sim.human import BodyPose

    sims = [Simulation(scene) for _ in range(2)]
    human = {"human_root": BodyPose(np.array([3.0, 0, 0]), np.array([1.0, 0, 0, 0]))}
    for sim in sims:
        sim.reset(HOME_Q_RAD, human)
        sim.robot.kv_per_s = kv
    rng = np.random.default_rng(4)
    cmd = np.zeros(7)
    for i in range(400):
        if i % 40 == 0:
            cmd = rng.uniform(-1, 1, 7)
        fast, ref = sims
        for sim in sims:
            sim.begin_step()
        fast.robot.apply(cmd)
        ref.robot.apply_reference(cmd)
        assert np.array_equal(fast.data.ctrl, ref.data.ctrl)
        assert np.array_equal(fast.robot.tau_nm, ref.robot.tau_nm)
        assert np.array_equal(fast.robot.qd_ref_rad_s, ref.robot.qd_ref_rad_s)
        assert fast.robot.torque_saturated_count == ref.robot.torque_saturated_count
        assert fast.robot.rate_limited_commands == ref.robot.rate_limited_commands
        for sim in sims:
            sim.end_step()
        assert np.array_equal(fast.data.qpos, ref.data.qpos)
    assert (fast.robot.torque_saturated_count > 0) == (kv > 1e3)


def _int32_interface(scene):
    """Addresses of another integer type (int32) reach the kernels as int64."""
    ix = scene.index
    d = mujoco.MjData(scene.model)
    return FrankaVelocityInterface(
        scene.model,
        d,
        ix.robot_qpos_adr,
        ix.robot_dof_adr.astype(np.int32),
        ix.robot_actuators.astype(np.int32),
        PANDA_LIMITS,
        ix.tau_max_nm,
    )


def test_apply_accepts_int32_addresses(scene):
    robot = _int32_interface(scene)
    mujoco.mj_forward(scene.model, robot.data)
    robot.apply(np.full(7, 0.1))
    assert np.all(np.isfinite(robot.data.ctrl))


@pytest.mark.parametrize("lag", [True, False])
def test_braking_bound_cache_equals_the_reference(lag):
    rng = np.random.default_rng(6)
    fast, ref = BrakingQpPolicy(lag_compensation=lag), BrakingQpPolicy(lag_compensation=lag)
    t = 0.0
    for i in range(3000):
        if i % int(rng.integers(1, 40)) == 0:  # held between frames, new at frames
            t = float(
                rng.choice([0.0, -0.1, math.inf, math.nan, rng.uniform(0, 0.02), rng.uniform(0, 1)])
            )
        inp = PolicyInput(SafetyState(1.0, 1.0, t, 0.0, False, None), np.zeros(7), 0.0)
        a = fast.velocity_bound(inp)
        assert np.array_equal(a, ref.velocity_bound_reference(inp), equal_nan=True)
        a[:] = -1.0  # the caller owns the array: the cache is not affected


@pytest.mark.parametrize(
    ("cls", "args"),
    [
        (BodyPose, (np.zeros(3), np.ones(4))),
        (SafetyState, (1.0, 2.0, 3.0, 4.0, False, None)),
        (PolicyInput, (None, np.zeros(7), 0.5)),
        (Capsules, (np.zeros((2, 3)), np.ones((2, 3)), np.ones(2))),
    ],
)
def test_per_step_records_are_immutable_typed_records(cls, args):
    """The 1 kHz records are NamedTuples (built every step; a frozen dataclass's generated
    __init__ pays an object.__setattr__ per field): the fields in the constructor's order,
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


def test_human_ground_truth_step_equals_its_reference_over_random_walks():
    from safety_sim.ground_truth import HumanGroundTruth

    rng = np.random.default_rng(7)
    for _ in range(40):
        ngeom = int(rng.integers(3, 20))
        k = int(rng.integers(1, ngeom))
        geoms = rng.choice(ngeom, k, replace=False)
        model = SimpleNamespace(geom_size=rng.uniform(0.0, 0.5, (ngeom, 3)))
        circle = WorkspaceCircle(rng.uniform(-1, 1, 2), float(rng.uniform(0.1, 1.5)), 0.0, 0.0)
        truth = HumanGroundTruth(model, geoms, circle, dt_s=1e-3)
        xpos = rng.uniform(-2, 2, (ngeom, 3))
        xmat = np.tile(np.eye(3).ravel(), (ngeom, 1))
        speeds = []
        for _step in range(30):
            xpos = xpos + rng.normal(scale=1e-3, size=xpos.shape) * (rng.random() < 0.8)
            data = SimpleNamespace(geom_xpos=xpos, geom_xmat=xmat)
            fast, ref = truth.step(data), truth.step_reference(data)
            assert fast == ref
            speeds.append(fast[1])
        assert speeds[0] == 0.0 and max(speeds) > 0.0
