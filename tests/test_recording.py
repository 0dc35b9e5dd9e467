"""safety_sim.recording: a short run recorded to .rrd and read back with rerun's own reader."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from safety_sim.recording import RerunRecorder, default_blueprint, paths
from safety_sim.recording.meshes import robot_visual_meshes
from safety_sim.recording.poses import compose, quat_mul_wxyz, quat_rotate_wxyz, xyzw
from safety_sim.recording.readback import scalar_samples
from safety_sim.recording.series import SCALAR_SERIES
from safety_sim.recording.static_scene import _camera_model, human_body_capsules
from safety_sim.records import STEP_FIELDS, Event
from safety_sim.runner import run_scenario
from safety_sim.scenario import load_scenario
from tests.helpers import ColumnGrabber
from tests.readback import has_blueprint, read_entities

DURATION_S = 0.5
N_STEPS = 500  # 0.5 s at 1 kHz
ROBOT_LINKS = [f"link{i}" for i in range(8)]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory):
    """One 0.5 s run of paper_fig5_approach with a sensor outage (so that events happen),
    recorded, plus the records the runner produced."""
    path = tmp_path_factory.mktemp("recording") / "run.rrd"
    base = load_scenario("paper_fig5_approach")
    scenario = dataclasses.replace(
        base,
        duration_s=DURATION_S,
        sensing=dataclasses.replace(base.sensing, outages_s=((0.1, 0.4),)),
    )
    grab = ColumnGrabber()
    summary = run_scenario(scenario, observers=[RerunRecorder(path), grab])
    return path, summary, grab, read_entities(path)


def test_robot_meshes_static_and_bodies_posed_per_frame(recorded) -> None:
    _, _, grab, entities = recorded
    for link in ROBOT_LINKS:
        body = f"{paths.ROBOT}/{link}"
        assert entities[body].temporal_rows == len(grab.frames)
        assert "Transform3D:quaternion" in entities[body].temporal_components
        meshes = [e for e in entities if e.startswith(body + "/")]
        assert meshes, f"no mesh under {body}"
        for m in meshes:
            assert {"Mesh3D:vertex_positions", "Mesh3D:triangle_indices"} <= (
                entities[m].static_components
            )
            assert "Transform3D:translation" in entities[m].static_components
            assert not entities[m].temporal_components


def test_world_entities_exist(recorded) -> None:
    _, _, grab, entities = recorded
    human = [e for e in entities if e.startswith(paths.HUMAN + "/")]
    assert any("Capsules3D:radii" in entities[e].static_components for e in human)
    assert any(entities[e].temporal_rows == len(grab.frames) for e in human)
    assert "LineStrips3D:strips" in entities[paths.WORKSPACE_CIRCLE].static_components
    for path in (paths.ELLIPSE, paths.NEAREST_POINT, paths.HUMAN_POINTS):
        assert entities[path].temporal_rows == len(grab.frames), path
    assert "Pinhole:image_from_camera" in entities[paths.CAMERA].static_components
    assert "Transform3D:translation" in entities[paths.CAMERA].static_components
    # One ee path piece per runner batch of 100 steps.
    assert entities[paths.EE_ACTUAL].temporal_rows == N_STEPS // 100
    assert entities[paths.EE_DESIRED].temporal_rows == N_STEPS // 100
    assert "TextDocument:text" in entities["summary"].static_components


def test_possibly_occupied_space_and_scans_are_recorded(recorded) -> None:
    """What the robot slows for: the possibly occupied cells and the scanner's hits, per frame
    (the paper cell has a scanner; at t < 0.5 s the person stands outside the seen corridor's
    far end, which is possibly occupied)."""
    _, _, grab, entities = recorded
    for path in (paths.OCCUPIED, paths.SCAN):
        assert entities[path].temporal_rows == len(grab.frames), path
        assert "Points3D:colors" in entities[path].static_components, path
    assert any(f.occupied_xy_m is not None and len(f.occupied_xy_m) for f in grab.frames)
    assert any(f.scan_points_m is not None and len(f.scan_points_m) for f in grab.frames)


def test_only_the_sim_time_timeline(recorded) -> None:
    from rerun.chunk import RrdReader

    timelines = {t for c in RrdReader(recorded[0]).stream() for t in c.timeline_names}
    assert timelines == {paths.TIMELINE}


def test_every_series_has_one_sample_per_control_step(recorded) -> None:
    path, _, grab, entities = recorded
    cols = grab.columns
    for spec in SCALAR_SERIES:
        assert entities[spec.path].temporal_rows == N_STEPS, spec.path
    t, d_true = scalar_samples(path, paths.D_TRUE)
    assert len(t) == N_STEPS
    np.testing.assert_allclose(t, np.arange(N_STEPS) * 1e-3, atol=1e-9)
    np.testing.assert_array_equal(d_true, cols["d_footprint_m"])


def test_joint_envelopes_are_plus_minus_brake_bound(recorded) -> None:
    path, _, grab, _ = recorded
    cols = grab.columns
    for j in (1, 3):
        _, qd = scalar_samples(path, paths.joint_qd(j))
        _, up = scalar_samples(path, paths.joint_brake_pos(j))
        _, lo = scalar_samples(path, paths.joint_brake_neg(j))
        np.testing.assert_array_equal(qd, cols["qd_meas_rad_s"][:, j - 1])
        np.testing.assert_array_equal(up, np.abs(cols["qd_brake_rad_s"][:, j - 1]))
        np.testing.assert_array_equal(lo, -up)


def test_events_logged_with_markers(recorded) -> None:
    _, _, grab, entities = recorded
    assert grab.events, "the outage is expected to emit stale_sensor and sensor_recovered"
    assert entities[paths.EVENTS].temporal_rows == len(grab.events)
    for kind in {e.kind for e in grab.events}:
        assert entities[paths.event_marker(kind)].temporal_rows == sum(
            e.kind == kind for e in grab.events
        )


def test_blueprint_is_in_the_file(recorded) -> None:
    assert has_blueprint(recorded[0])
    assert default_blueprint() is not None


def _columns(n: int) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {
        k: np.zeros((n, w)) if w > 1 else np.zeros(n) for k, w in STEP_FIELDS.items()
    }
    cols["t_s"] = np.arange(n) * 1e-3
    return cols


def test_non_finite_samples_are_dropped(tmp_path: Path) -> None:
    path = tmp_path / "inf.rrd"
    cols = _columns(10)
    cols["t_col_s"][:3] = np.inf
    cols["d_sensed_m"][5] = np.nan
    with RerunRecorder(path) as rec:
        rec.on_steps(cols)
    t, v = scalar_samples(path, paths.T_COL)
    np.testing.assert_allclose(t, np.arange(3, 10) * 1e-3, atol=1e-9)
    assert np.isfinite(v).all()
    assert len(scalar_samples(path, paths.D_SENSED)[0]) == 9
    assert len(scalar_samples(path, paths.D_TRUE)[0]) == 10


def test_close_is_idempotent_and_later_records_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "closed.rrd"
    rec = RerunRecorder(path, flush_interval_s=10.0)
    rec.on_steps(_columns(5))
    rec.on_event(Event(0.001, "qp_fallback", "status 3"))
    rec.on_finish({"ok": True})
    rec.on_finish({"ok": True})
    rec.on_steps(_columns(5))
    rec.close()
    assert len(scalar_samples(path, paths.D_TRUE)[0]) == 5
    assert read_entities(path)[paths.EVENTS].temporal_rows == 1


def test_recording_survives_a_missing_on_finish(tmp_path: Path) -> None:
    """The atexit hook flushes buffered rows and closes the file when on_finish never comes."""
    path = tmp_path / "atexit.rrd"
    script = textwrap.dedent(
        f"""
        import numpy as np
        from safety_sim.records import STEP_FIELDS
        from safety_sim.recording import RerunRecorder
        cols = {{k: np.zeros((250, w)) if w > 1 else np.zeros(250) for k, w in STEP_FIELDS.items()}}
        cols["t_s"] = np.arange(250) * 1e-3
        rec = RerunRecorder({str(path)!r}, flush_interval_s=100.0)
        rec.on_steps(cols)
        """
    )
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", script], check=True, cwd=root, timeout=120)
    assert len(scalar_samples(path, paths.D_TRUE)[0]) == 250


def test_needs_a_path_or_a_viewer() -> None:
    with pytest.raises(ValueError, match="path"):
        RerunRecorder(None)


def test_quaternion_helpers_match_mujoco() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=4), rng.normal(size=4)
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    expected = np.zeros(4)
    mujoco.mju_mulQuat(expected, a, b)
    np.testing.assert_allclose(quat_mul_wxyz(a, b), expected, atol=1e-12)
    v, rotated = rng.normal(size=3), np.zeros(3)
    mujoco.mju_rotVecQuat(rotated, v, a)
    np.testing.assert_allclose(quat_rotate_wxyz(a, v), rotated, atol=1e-12)
    np.testing.assert_array_equal(xyzw(np.array([1.0, 2, 3, 4])), [2.0, 3, 4, 1])


def test_mesh_poses_in_body_reproduce_mujoco_geom_poses(scene) -> None:
    model, ix = scene.model, scene.index
    data = mujoco.MjData(model)
    data.qpos[ix.robot_qpos_adr] = [0.3, -0.5, 0.2, -2.0, 0.1, 1.6, 0.7]
    mujoco.mj_kinematics(model, data)
    meshes = robot_visual_meshes(model, ix.robot_visual_geoms)
    assert len(meshes) == len(ix.robot_visual_geoms)
    assert {m.body_name for m in meshes} == set(ROBOT_LINKS)
    for m in meshes:
        pos, quat = compose(
            data.xpos[m.body_id], data.xquat[m.body_id], m.pos_in_body_m, m.quat_in_body_wxyz
        )
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        np.testing.assert_allclose(pos, data.geom_xpos[m.geom_id], atol=1e-9)
        np.testing.assert_allclose(mat, data.geom_xmat[m.geom_id], atol=1e-9)
        assert m.faces.max() < len(m.vertices_m)
        np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-4)
        # Cleaning merges duplicate corners but keeps the shape: same bounding box.
        mesh_id = model.geom_dataid[m.geom_id]
        v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
        raw = model.mesh_vert[v0 : v0 + nv]
        np.testing.assert_allclose(m.vertices_m.min(0), raw.min(0), atol=1e-6)
        np.testing.assert_allclose(m.vertices_m.max(0), raw.max(0), atol=1e-6)


def test_camera_pose_matches_mujoco(scene) -> None:
    model, ix = scene.model, scene.index
    cam = _camera_model(model, ix, None)
    assert cam is not None and not cam.moving
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    pos, quat = cam.world_pose(data.xpos[cam.body_id], data.xquat[cam.body_id])
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    np.testing.assert_allclose(pos, data.cam_xpos[ix.camera], atol=1e-9)
    np.testing.assert_allclose(mat, data.cam_xmat[ix.camera], atol=1e-9)


def test_human_capsules_reproduce_mujoco_segments(scene) -> None:
    from safety_sim.ground_truth import human_capsules

    model, ix = scene.model, scene.index
    data = mujoco.MjData(model)
    data.mocap_quat[:] = [np.cos(0.4), 0.0, np.sin(0.4) * 0.6, np.sin(0.4) * 0.8]
    mujoco.mj_kinematics(model, data)
    truth = human_capsules(model, data, ix.human_geoms)
    groups = human_body_capsules(model, ix.human_geoms)
    assert sum(len(c.lengths_m) for c in groups) == len(ix.human_geoms)
    a, b, r = [], [], []
    for caps in groups:
        start, quat = compose(
            data.xpos[caps.body_id], data.xquat[caps.body_id], caps.starts_m, caps.quats_wxyz
        )
        axis = quat_rotate_wxyz(quat, np.array([0.0, 0.0, 1.0]))
        a.append(start)
        b.append(start + caps.lengths_m[:, None] * axis)
        r.append(caps.radii_m)
    # ground_truth orders the geoms as ix.human_geoms, grouped here by body in the same order.
    order = np.concatenate(
        [[g for g in ix.human_geoms if model.geom_bodyid[g] == c.body_id] for c in groups]
    )
    idx = [list(ix.human_geoms).index(g) for g in order]
    np.testing.assert_allclose(np.concatenate(a), truth.a_m[idx], atol=1e-9)
    np.testing.assert_allclose(np.concatenate(b), truth.b_m[idx], atol=1e-9)
    np.testing.assert_allclose(np.concatenate(r), truth.radius_m[idx])


def test_depth_image_from_frames(scene, tmp_path: Path) -> None:
    """Frames with a depth image (not produced by the ground-truth source)."""
    from rerun.chunk import RrdReader

    from safety_sim.records import FrameRecord, RunInfo
    from safety_sim.workspace import WorkspaceCircle

    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    info = RunInfo(
        scenario=None,
        model=model,
        scene_index=scene.index,
        workspace=WorkspaceCircle(np.zeros(2), 1.0, 0.9, 0.1),
    )
    depth = np.full((10, 12), 2.5)
    depth[0, 0] = np.inf  # no return: stored as 0
    path = tmp_path / "depth.rrd"
    with RerunRecorder(path, depth_every=2) as rec:
        rec.on_start(info)
        for k in range(3):
            rec.on_frame(
                FrameRecord(
                    t_s=k / 30,
                    body_pos_m=data.xpos.copy(),
                    body_quat_wxyz=data.xquat.copy(),
                    depth_frame=SimpleNamespace(depth_m=depth),
                )
            )
    entities = read_entities(path)
    assert entities[paths.CAMERA].temporal_rows == 2  # frames 0 and 2
    assert "DepthImage:buffer" in entities[paths.CAMERA].temporal_components
    meshes = [e for e in entities if e.startswith(paths.ROBOT + "/") and e.count("/") == 3]
    assert len(meshes) == len(scene.index.robot_visual_geoms)
    images = []
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/" + paths.CAMERA and "DepthImage:buffer" in batch.schema.names:
            for row in batch.column("DepthImage:buffer"):
                images.append(row.values.flatten().to_numpy(zero_copy_only=False).view(np.uint16))
    assert len(images) == 2
    for image in images:  # uint16 millimetres, no return stored as 0
        assert image.size == 120 and image[0] == 0 and set(image[1:].tolist()) == {2500}
