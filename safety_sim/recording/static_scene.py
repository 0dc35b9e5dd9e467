"""What is logged once, as static data: robot meshes, human capsules, camera, workspace circle.

The robot and the human are drawn as static geometry in their body frames; only the bodies'
poses change over time (``world/robot/<body>`` and ``world/human/<body>`` get a
``Transform3D`` per frame), which keeps the per-frame data to 7 numbers per body.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import rerun as rr

from safety_sim.recording import paths
from safety_sim.recording.meshes import entity_name, geom_rgba, robot_visual_meshes
from safety_sim.recording.poses import FloatArray, circle_xy, compose, quat_rotate_wxyz, xyzw

DEFAULT_RESOLUTION_PX = (512, 424)  # Kinect v2, used when the run gives no intrinsics
FLOOR_Z_M = 0.002  # floor overlays sit just above z = 0 so that they are not hidden by a floor
# Styles of the per-frame entities (path, archetype, colour (RGB), radius [m]): logged static, so
# that frames carry positions only. An occupied cell's centre is drawn as a dot the cell's size;
# possibly occupied (red) means no sensor saw it free.
_STYLES = (
    (paths.HUMAN_POINTS, rr.Points3D, (230, 60, 160), 0.02),
    (paths.ELLIPSE, rr.LineStrips3D, (230, 60, 160), 0.008),
    (paths.NEAREST_POINT, rr.Points3D, (140, 60, 200), 0.04),
    (paths.OCCUPIED, rr.Points3D, (230, 70, 70), 0.025),
    (paths.SCAN, rr.Points3D, (40, 200, 40), 0.015),
    (paths.EE_DESIRED, rr.LineStrips3D, (60, 180, 75), 0.003),
    (paths.EE_ACTUAL, rr.LineStrips3D, (255, 140, 0), 0.003),
)


@dataclass(frozen=True)
class PosedBody:
    """A body whose world pose is logged per frame at ``path``."""

    body_id: int
    path: str


@dataclass(frozen=True)
class CameraModel:
    """The depth camera as logged: pose source and pinhole parameters.

    Attributes:
        body_id: MuJoCo body carrying the camera.
        pos_in_body_m: camera position in that body [m], shape (3,).
        quat_in_body_wxyz: camera orientation in that body (MuJoCo: looks along −z, +y up).
        fov_y_deg: vertical field of view [deg].
        fov_x_deg: horizontal field of view [deg], or ``None`` for square pixels.
        resolution_px: (width, height) [px] of the pinhole.
        moving: the body is not welded to the world, so its pose is logged per frame.
    """

    body_id: int
    pos_in_body_m: FloatArray
    quat_in_body_wxyz: FloatArray
    fov_y_deg: float
    fov_x_deg: float | None
    resolution_px: tuple[int, int]
    moving: bool

    def pinhole(self, resolution_px: tuple[int, int] | None = None) -> rr.Pinhole:
        """The pinhole at ``resolution_px`` (default: the camera's); another resolution keeps
        the vertical field of view, with square pixels."""
        w, h = resolution_px or self.resolution_px
        same_shape = resolution_px in (None, self.resolution_px)
        fov_x = self.fov_x_deg if same_shape else None
        fy = 0.5 * h / np.tan(np.radians(self.fov_y_deg) / 2)
        fx = fy if fov_x is None else 0.5 * w / np.tan(np.radians(fov_x) / 2)
        return rr.Pinhole(
            resolution=[w, h],
            focal_length=[fx, fy],
            camera_xyz=rr.ViewCoordinates.RUB,
            image_plane_distance=0.3,
        )

    def world_pose(
        self, body_pos_m: FloatArray, body_quat_wxyz: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Camera pose in the world from its body's pose: (pos [m], quat wxyz)."""
        return compose(body_pos_m, body_quat_wxyz, self.pos_in_body_m, self.quat_in_body_wxyz)


@dataclass(frozen=True)
class SceneLayout:
    """What the recorder needs per frame, resolved once at the start of a run."""

    posed_bodies: tuple[PosedBody, ...]
    camera: CameraModel | None


def _transform(pos_m: FloatArray, quat_wxyz: FloatArray) -> rr.Transform3D:
    return rr.Transform3D(translation=pos_m, quaternion=rr.Quaternion(xyzw=xyzw(quat_wxyz)))


def _log_robot(stream: rr.RecordingStream, model: mujoco.MjModel, ix: Any) -> list[PosedBody]:
    """Static meshes; returns the posed bodies."""
    bodies: dict[int, str] = {}
    for m in robot_visual_meshes(model, ix.robot_visual_geoms):
        body_path = f"{paths.ROBOT}/{m.body_name}"
        bodies[m.body_id] = body_path
        stream.log(
            f"{body_path}/{m.name}",
            _transform(m.pos_in_body_m, m.quat_in_body_wxyz),
            rr.Mesh3D(
                vertex_positions=m.vertices_m,
                triangle_indices=m.faces,
                vertex_normals=m.normals,
                albedo_factor=m.rgba,
            ),
            static=True,
        )
    return [PosedBody(b, p) for b, p in bodies.items()]


@dataclass(frozen=True)
class BodyCapsules:
    """The human's capsules on one body, in that body's frame, as rerun draws them.

    A rerun capsule runs from its origin along its +z by ``length``; a MuJoCo capsule is centred
    on its geom frame, so ``starts_m`` is the geom position minus half the length along its axis.

    Attributes:
        body_id: MuJoCo body id.
        name: entity name of the body.
        lengths_m: segment lengths [m], shape (k,) (0 for spheres).
        radii_m: radii [m], shape (k,).
        starts_m: segment start points in the body frame [m], shape (k, 3).
        quats_wxyz: capsule orientations in the body frame, shape (k, 4).
        rgba: colours in [0, 1], shape (k, 4).
    """

    body_id: int
    name: str
    lengths_m: FloatArray
    radii_m: FloatArray
    starts_m: FloatArray
    quats_wxyz: FloatArray
    rgba: FloatArray


_CAPSULE_LIKE = (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_SPHERE))


def human_body_capsules(model: mujoco.MjModel, geoms: Any) -> list[BodyCapsules]:
    """Group the capsule (and sphere) geoms in ``geoms`` by body; other geom types are skipped."""
    per_body: dict[int, list[int]] = {}
    for g in (int(x) for x in geoms):
        if int(model.geom_type[g]) in _CAPSULE_LIKE:
            per_body.setdefault(int(model.geom_bodyid[g]), []).append(g)
    out = []
    for body, gs in per_body.items():
        capsule = model.geom_type[gs] == mujoco.mjtGeom.mjGEOM_CAPSULE
        half = np.where(capsule, model.geom_size[gs, 1], 0.0)  # spheres: length 0
        quats = model.geom_quat[gs]
        to_start = quat_rotate_wxyz(quats, np.column_stack([np.zeros((len(gs), 2)), -half]))
        out.append(
            BodyCapsules(
                body_id=body,
                name=entity_name(model.body(body).name, f"body_{body}"),
                lengths_m=2 * half,
                radii_m=model.geom_size[gs, 0].copy(),
                starts_m=model.geom_pos[gs] + to_start,
                quats_wxyz=quats.copy(),
                rgba=np.array([geom_rgba(model, g) for g in gs]),
            )
        )
    return out


def _log_human(stream: rr.RecordingStream, model: mujoco.MjModel, ix: Any) -> list[PosedBody]:
    out = []
    for caps in human_body_capsules(model, ix.human_geoms):
        body_path = f"{paths.HUMAN}/{caps.name}"
        stream.log(
            f"{body_path}/capsules",
            rr.Capsules3D(
                lengths=caps.lengths_m,
                radii=caps.radii_m,
                translations=caps.starts_m,
                quaternions=xyzw(caps.quats_wxyz),
                colors=caps.rgba,
            ),
            static=True,
        )
        out.append(PosedBody(caps.body_id, body_path))
    return out


def _camera_model(model: mujoco.MjModel, ix: Any, camera_info: Any) -> CameraModel | None:
    if model.ncam == 0:
        return None
    cam = int(ix.camera)
    if camera_info is None:  # no intrinsics: the model's camera, at the default resolution
        resolution, fov_y, fov_x = DEFAULT_RESOLUTION_PX, float(model.cam_fovy[cam]), None
    else:  # a CameraSpec
        resolution = (int(camera_info.width_px), int(camera_info.height_px))
        fov_y, fov_x = float(camera_info.fov_y_deg), float(camera_info.fov_x_deg)
    body = int(model.cam_bodyid[cam])
    return CameraModel(
        body_id=body,
        pos_in_body_m=model.cam_pos[cam].copy(),
        quat_in_body_wxyz=model.cam_quat[cam].copy(),
        fov_y_deg=fov_y,
        fov_x_deg=fov_x,
        resolution_px=resolution,
        moving=int(model.body_weldid[body]) != 0,
    )


def log_static_scene(stream: rr.RecordingStream, info: Any) -> SceneLayout:
    """Log the static part of the 3D scene of a run (``info``: a ``safety_sim.records.RunInfo``).

    Returns the bodies whose poses the recorder must log per frame and the camera model.
    """
    model: mujoco.MjModel = info.model
    ix = info.scene_index
    stream.log(paths.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    robot = _log_robot(stream, model, ix)
    human = _log_human(stream, model, ix)
    ws = info.workspace
    if ws is not None:
        stream.log(
            paths.WORKSPACE_CIRCLE,
            rr.LineStrips3D(
                [circle_xy(ws.center_xy_m, float(ws.radius_m), FLOOR_Z_M)],
                colors=(40, 120, 220),
                radii=0.006,
                labels="workspace circle",
            ),
            static=True,
        )
    camera = _camera_model(model, ix, info.camera)
    posed = robot + human
    if camera is not None:
        stream.log(paths.CAMERA, camera.pinhole(), static=True)
        if camera.moving:
            posed.append(PosedBody(camera.body_id, paths.CAMERA))
        else:
            data = mujoco.MjData(model)
            mujoco.mj_kinematics(model, data)
            pos, quat = camera.world_pose(data.xpos[camera.body_id], data.xquat[camera.body_id])
            stream.log(paths.CAMERA, _transform(pos, quat), static=True)
    for path, kind, rgb, radius in _STYLES:
        stream.log(path, kind.from_fields(colors=rgb, radii=radius), static=True)
    return SceneLayout(tuple(posed), camera)
