"""A scenario's separation source and the static geometry its sensors see, built from specs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from safety_sim.cell import WallSpec, blocking_boxes, wall_box
from safety_sim.plugins import SOURCES
from safety_sim.scene import BoxObstacle, CameraPose
from safety_sim.sensing.specs import CameraSpec
from safety_sim.separation import GroundTruthSource, SeparationSource
from safety_sim.workspace import WorkspaceCircle


@dataclass(frozen=True)
class SourceParams:
    """The built-in sources take their settings from ``[sensing]`` itself."""


def make_source(
    sc: Any, model: mujoco.MjModel, data: mujoco.MjData, ix: Any, workspace: WorkspaceCircle
) -> SeparationSource:
    """The separation source ``sensing.source`` names in :data:`~safety_sim.plugins.SOURCES`."""
    return SOURCES.make(  # type: ignore[no-any-return]
        sc.sensing.source, scenario=sc, model=model, data=data, index=ix, workspace=workspace
    )


@SOURCES.register("ground_truth", SourceParams)
def ground_truth_source(
    params: SourceParams, scenario: Any, model: mujoco.MjModel, index: Any,
    workspace: WorkspaceCircle, **_: Any,
) -> SeparationSource:  # fmt: skip
    """The human's exact capsules, at the sensing rate and latency (no sensor)."""
    sn, ix = scenario.sensing, index
    return GroundTruthSource(
        model, ix.human_geoms, workspace, rate_hz=sn.rate_hz, latency_s=scenario.controller.t_acq_s,
        owner=ix.human_geom_owner,
    )  # fmt: skip


@SOURCES.register("camera", SourceParams)
@SOURCES.register("sensors", SourceParams)
def sensor_suite(
    params: SourceParams, scenario: Any, model: mujoco.MjModel, data: mujoco.MjData, index: Any,
    workspace: WorkspaceCircle, **_: Any,
) -> SeparationSource:  # fmt: skip
    """The sensors fused by :class:`~safety_sim.sensing.suite.SensorSuite` (``camera``: the one
    of the flat ``[sensing]`` fields; ``sensors``: the ``[[sensing.sensors]]`` list)."""
    from safety_sim.sensing.suite import SensorSuite, SuiteConfig

    sc, sn, c, ix = scenario, scenario.sensing, scenario.controller, index

    obstacles = tuple((o.pos_m, o.half_size_m) for o in sc.obstacles)
    starts = np.array([h.start_xy_m for h in (sc.human, *sc.other_humans)], dtype=float)
    config = SuiteConfig(
        sensors=sn.sensor_specs(c.t_acq_s),
        v_h_m_s=c.v_h_m_s,
        occupancy=sn.occupancy,
        classifier=sn.classifier,
    )
    return SensorSuite(
        model, data, ix.human_geoms, ix.robot_collision_geoms, workspace, config,
        blocking=blocking_boxes(sc.walls, obstacles), seeds_xy_m=starts,
        owner=ix.human_geom_owner,
    )  # fmt: skip


def recorded_camera_pose(sn: Any, t_acq_s: float) -> CameraPose:
    """The scene's MuJoCo camera (the one the recording shows): the first camera sensor's."""
    cams = [s for s in sn.sensor_specs(t_acq_s) if isinstance(s, CameraSpec)]
    if not cams:
        return CameraPose()
    return CameraPose(pos_m=cams[0].pos_m, target_m=cams[0].target_m, fovy_deg=cams[0].fov_y_deg)


def wall_obstacle(w: WallSpec) -> BoxObstacle:
    """A wall as a static box standing on the floor (the sensors see it)."""
    box = wall_box(w)
    return BoxObstacle(
        (box.center_xy_m[0], box.center_xy_m[1], w.height_m / 2),
        (box.half_xy_m[0], box.half_xy_m[1], w.height_m / 2),
        box.yaw_rad,
    )
