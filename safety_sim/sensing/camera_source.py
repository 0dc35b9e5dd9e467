"""Separation from the simulated depth camera (paper Sec. IV) as a ``SeparationSource``.

Per frame: capture depth (only the pixels that can see the human by default), deproject to the
robot base frame, keep the human points (the idealised tracker: rays that first hit a human geom,
like the Kinect software of the paper; or the realistic classifier: background subtraction against
an empty-scene frame plus a robot self-filter), fit the minimum-area ellipse to their XY
projection and take its exact distance to the workspace circle.

Nobody seen. A frame without human points cannot tell an empty cell from a person hidden in a
blind zone (behind the robot, an obstacle, outside the field of view). Such a frame reports
d_s = ``unseen_distance_m``: the distance from the workspace circle to the nearest place a person
could be without being seen, which the integrator measures for the cell. The default is 0 m, so
an empty view stops the robot: safe, at the price of productivity when the cell really is empty.
Dropped frames and sensor outages produce no reading at all; the monitor then ages the last one
at v_h, so a dead sensor brings the robot to a stop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.ground_truth import Capsules, footprint_outline_xy, human_capsules
from safety_sim.sensing.depth_camera import (
    CameraIntrinsics,
    DepthFrame,
    RayCastDepthCamera,
    SensorFaults,
)
from safety_sim.sensing.frame_kernels import footprint_outline, human_points_world
from safety_sim.sensing.point_cloud import (
    BackgroundSubtractor,
    RobotSelfFilter,
    classify_human_mask,
    deproject,
    human_label_mask,
)
from safety_sim.separation import (
    SeparationFn,
    SeparationReading,
    ellipse_separation,
    ellipse_separation_distance,
    ellipse_separation_reference,
    grouped_separation,
    split_by_owner,
)
from safety_sim.workspace import WorkspaceCircle

FloatArray = NDArray[np.float64]

CLASSIFIERS = ("ideal", "realistic")
CAPTURE_MODES = ("human_only", "full")


# Rows per matrix product in to_world: above ~10 k rows OpenBLAS splits a product over threads,
# which on 2 busy cores costs more (2-4x) than the product itself.
_ROWS_PER_PRODUCT = 2048


def to_world(p_cam: FloatArray, rot: FloatArray, pos_m: FloatArray) -> FloatArray:
    """``p_cam @ rot.T + pos_m`` (as ``deproject``): camera-frame points (N, 3) [m] to the world,
    in row blocks (each element is the same 3-term product whatever the block)."""
    out = np.empty_like(p_cam)
    rot_t = rot.T
    for i in range(0, p_cam.shape[0], _ROWS_PER_PRODUCT):
        np.matmul(p_cam[i : i + _ROWS_PER_PRODUCT], rot_t, out=out[i : i + _ROWS_PER_PRODUCT])
    out += pos_m
    return out


@dataclass(frozen=True)
class CameraSourceConfig:
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    faults: SensorFaults = field(default_factory=SensorFaults)
    classifier: str = "ideal"
    capture: str = "human_only"
    unseen_distance_m: float = 0.0
    outages_s: tuple[tuple[float, float], ...] = ()
    n_threads: int = 2


@dataclass
class CameraStats:
    """Per-frame bookkeeping for the summary (lists of equal length)."""

    t_s: list[float] = field(default_factory=list)
    sensed_m: list[float] = field(default_factory=list)
    true_m: list[float] = field(default_factory=list)
    cost_ms: list[float] = field(default_factory=list)
    seen: list[bool] = field(default_factory=list)
    dropped: int = 0
    outage: int = 0


class CameraSource:
    """d_s from the depth camera; also computes the exact-geometry d_s of the same instant so the
    summary can report the sensing error (never used for control)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        camera_id: int,
        human_geoms: NDArray[np.int_],
        circle: WorkspaceCircle,
        config: CameraSourceConfig,
        latency_s: float,
        owner: NDArray[np.int_] | None = None,
    ) -> None:
        self.model, self.human_geoms, self.circle, self.config = model, human_geoms, circle, config
        self.rate_hz = config.intrinsics.rate_hz
        self.owner = np.zeros(len(human_geoms), dtype=int) if owner is None else owner
        self._owner_lut = np.zeros(model.ngeom, dtype=int)
        self._owner_lut[human_geoms] = self.owner
        # Person per geom, -1 for the others: the ideal tracker's labels, read per hit pixel.
        self._owner_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        self._owner_of_geom[human_geoms] = self.owner
        self._one_person = np.unique(self.owner).size == 1
        # footprint_outline_xy's n-gon around the unit disc: its outline of a unit-radius point.
        zero = np.zeros((1, 3))
        unit = footprint_outline_xy(Capsules(zero, zero, np.ones(1)))  # the ring at a, then b
        self._ring = np.ascontiguousarray(unit[: len(unit) // 2])
        # The person of each outline point (the a rings, then the b rings).
        self._outline_owner = np.repeat(np.concatenate([self.owner, self.owner]), len(self._ring))
        self.latency_s = latency_s
        self.camera = RayCastDepthCamera(
            model, camera_id, config.intrinsics, n_threads=config.n_threads
        )
        grid = self.camera._grid  # pixel (u, v)'s ray: (x_n[u], y_n[v], -1)
        self._grid_xy = (grid.x_n, grid.y_n)
        self.stats = CameraStats()
        self.last_frame: DepthFrame | None = None
        self._background: BackgroundSubtractor | None = None
        self._self_filter: RobotSelfFilter | None = None
        if config.classifier == "realistic":
            self._self_filter = RobotSelfFilter(
                model,
                camera_id,
                config.intrinsics,
                noise_std_at_1m_m=config.faults.depth_noise_std_at_1m_m,
            )

    def learn_background(self, data: mujoco.MjData, rng: np.random.Generator, n: int = 3) -> None:
        """Empty-scene background for the realistic classifier: the human moved far away."""
        saved = data.mocap_pos.copy()
        data.mocap_pos[:, 0] += 100.0
        mujoco.mj_kinematics(self.model, data)
        frames = [self.camera.capture(data, rng, self.config.faults) for _ in range(n)]
        self._background = BackgroundSubtractor.from_frames(frames, self.config.faults)
        data.mocap_pos[:] = saved
        mujoco.mj_kinematics(self.model, data)

    def _true_distance(self, data: mujoco.MjData) -> float:
        """d_s [m] of the human's exact footprint (:meth:`_true_distance_reference`, with the
        outline from one kernel)."""
        caps = human_capsules(self.model, data, self.human_geoms)
        ends = caps.ends_m if caps.ends_m is not None else caps.endpoints_m
        outline = footprint_outline(ends, caps.radius_m, self._ring)
        # grouped_separation's d_s (the first smallest), without building ellipses.
        if self._one_person:
            return ellipse_separation_distance(outline, self.circle)
        groups = split_by_owner(outline, self._outline_owner)
        return min(ellipse_separation_distance(g, self.circle) for g in groups if len(g))

    def _true_distance_reference(self, data: mujoco.MjData) -> float:
        """d_s [m] of ``footprint_outline_xy`` of the human's capsules, fitted by the public
        geometry API."""
        caps = human_capsules(self.model, data, self.human_geoms)
        return self._outline_distance(footprint_outline_xy(caps), ellipse_separation_reference)

    def _outline_distance(
        self, outline: FloatArray, separation: SeparationFn = ellipse_separation
    ) -> float:
        if self._one_person:  # split_by_owner would return the outline itself
            return separation(outline, self.circle)[0]
        n_ring = len(outline) // (2 * len(self.human_geoms))
        owner = np.repeat(np.concatenate([self.owner, self.owner]), n_ring)
        return grouped_separation(split_by_owner(outline, owner), self.circle, separation)[0]

    def _in_outage(self, t_s: float) -> bool:
        return any(t0 <= t_s < t1 for t0, t1 in self.config.outages_s)

    def capture(self, data: mujoco.MjData, rng: np.random.Generator) -> SeparationReading:
        t = float(data.time)
        cfg = self.config
        if cfg.outages_s and self._in_outage(t):
            self.stats.outage += 1
            return SeparationReading(t, self.latency_s, False, np.inf, dropped=True)
        t0 = time.perf_counter()
        full = cfg.capture == "full" or cfg.classifier == "realistic"
        hits = None
        if full:
            frame = self.camera.capture(data, rng, cfg.faults)
        else:
            frame, hits = self.camera.capture_human_frame(data, self.human_geoms, rng, cfg.faults)
        latency = self.latency_s + frame.latency_s
        if frame.dropped:
            self.stats.dropped += 1
            return SeparationReading(t, latency, False, np.inf, dropped=True)
        if hits is not None and cfg.classifier == "ideal":
            # The human points of the mask pixels alone: the same points, in the same order, as
            # deproject(frame, human_label_mask(frame)) over the whole image.
            # to_world(select_human_points(...)) and the XY copy, in one kernel.
            points, xy, owner = human_points_world(
                hits.pixel_index,
                hits.dist_m,
                hits.geom_id,
                self._owner_of_geom,
                self._grid_xy,
                frame.camera_rot,
                frame.camera_pos_m,
            )
        else:
            if cfg.classifier == "realistic":
                assert self._background is not None
                mask = classify_human_mask(frame, self._background, self._self_filter, data)
            else:
                mask = human_label_mask(frame, self.human_geoms)
            cloud = deproject(frame, pixel_mask=mask)
            points = cloud.points_m
            xy = np.ascontiguousarray(points[:, :2])  # the fit's checks are faster on it
            if cfg.classifier == "ideal":  # the tracker knows who is who: one ellipse per person
                owner = self._owner_lut[cloud.geom_id]
            else:  # one cluster: conservative for several people
                owner = np.zeros(len(points), dtype=int)
        self.last_frame = frame
        if len(points) == 0:
            cost = time.perf_counter() - t0
            reading = SeparationReading(t, latency, False, cfg.unseen_distance_m, cost_s=cost)
        else:
            one = self._one_person or cfg.classifier != "ideal"
            if one:
                d, ellipse, nearest = ellipse_separation(xy, self.circle)
            else:
                d, ellipse, nearest = grouped_separation(split_by_owner(xy, owner), self.circle)
            cost = time.perf_counter() - t0
            reading = SeparationReading(
                t, latency, True, d, ellipse, nearest_xy_m=nearest, points_m=points, cost_s=cost
            )
        self.stats.t_s.append(t)
        self.stats.sensed_m.append(reading.distance_m)
        self.stats.true_m.append(self._true_distance(data))
        self.stats.cost_ms.append(cost * 1e3)
        self.stats.seen.append(reading.human_seen)
        return reading

    def summary(self) -> dict[str, object]:
        s = self.stats
        sensed, true = np.array(s.sensed_m), np.array(s.true_m)
        seen = np.array(s.seen, dtype=bool)
        err = (sensed - true)[seen]
        over = err[err > 1e-9]
        return {
            "frames_captured": len(s.t_s),
            "frames_dropped": s.dropped,
            "frames_in_outage": s.outage,
            "frames_nobody_seen": int(np.sum(~seen)),
            "sensed_error_mean_m": float(np.mean(np.abs(err))) if err.size else None,
            "sensed_error_max_m": float(np.max(np.abs(err))) if err.size else None,
            "sensed_over_true_fraction": float(len(over) / err.size) if err.size else None,
            "sensed_over_true_max_m": float(np.max(over)) if over.size else 0.0,
            "sensing_cost_ms": {
                "median": float(np.median(s.cost_ms)) if s.cost_ms else None,
                "p99": float(np.percentile(s.cost_ms, 99)) if s.cost_ms else None,
            },
        }

    def close(self) -> None:
        self.camera.close()
        if self._self_filter is not None:
            self._self_filter.close()
