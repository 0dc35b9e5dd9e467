"""The cell's sensors as one separation source: d_s from fused free space (Sec. IV, extended).

Per tick (``rate_hz``, the fastest sensor's rate) each sensor whose next frame is due captures
one; its free space (:mod:`occupancy`) replaces that sensor's previous one. The reading is

    d_s = min(d_ellipse, d_occupied)

- ``d_ellipse``: the paper's separation: the circumscribed ellipse of the human points the
  cameras see, projected on the floor, to the workspace circle (one ellipse per tracked person
  with the ``ideal`` classifier; one around all points with ``realistic``). None seen: no term.
- ``d_occupied``: the distance from the circle to the nearest accessible cell that no sensor saw
  free recently enough (:func:`occupancy.fuse`), capped at ``cap_m``.

The reading's capture time is the newest fused frame's; it becomes usable when the last of the
fused frames does (each after its own latency); older frames entered the fusion already aged to
the newest. With ``occupancy = False`` the second term is dropped and a
frame with no human point reads d_s = 0 (the testbed's behaviour before the free-space rule,
kept as the negative twin of the coverage tests: a person no camera sees does not count).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.cell import Box2D
from safety_sim.ground_truth import human_capsules
from safety_sim.sensing.ellipse import Ellipse2D
from safety_sim.sensing.occupancy import (
    LOW_SLAB_TOP_M,
    CellMap,
    FloorGrid,
    FreeSpace,
    SensorView,
    fuse,
    iso13855_intrusion_m,
    separation_to_occupied,
)
from safety_sim.sensing.rays import MovingCapsules, rect_points
from safety_sim.sensing.sensors import (
    DepthCamera,
    RayFrame,
    RaySensor,
    ScannerSpec,
    SensorSpec,
    build_sensor,
)
from safety_sim.sensing.specs import CameraSpec
from safety_sim.separation import SeparationReading, grouped_separation, split_by_owner
from safety_sim.workspace import WorkspaceCircle

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
BACKGROUND_TOL_M = 0.05  # realistic classifier: nearer than the empty cell by this much


@dataclass(frozen=True)
class SuiteConfig:
    """How the sensors' frames become d_s."""

    sensors: tuple[SensorSpec, ...]
    v_h_m_s: float = 1.6
    occupancy: bool = True
    classifier: str = "ideal"
    # d_s beyond cap_m reads as cap_m: Eq. (5)'s bounds saturate from about 0.6 m (Table I's
    # 0.295 s worst stop at v_h plus the latencies), so a lower bound of 1.5 m changes nothing
    # until a reading is ~0.6 s old, long past the stale timeout (0.2 s).
    cap_m: float = 1.5
    cell_m: float = 0.05


@dataclass
class SuiteStats:
    t_s: list[float] = field(default_factory=list)
    sensed_m: list[float] = field(default_factory=list)
    true_m: list[float] = field(default_factory=list)
    cost_ms: list[float] = field(default_factory=list)
    seen: list[bool] = field(default_factory=list)
    dropped: int = 0


@dataclass(frozen=True)
class OccupancyView:
    """What the recorder shows of a fused frame: possibly occupied accessible cells within the
    band it matters [m] (N, 2), the newest camera depth image and the scanners' hits."""

    occupied_xy_m: FloatArray
    depth_source: Callable[[], FloatArray | None] | None
    scan_points_m: FloatArray | None = None  # (S, 3) the scanners' newest hits

    @property
    def depth_m(self) -> FloatArray | None:
        """The first camera's depth image [m] (H, W) float32, made when read (a recorder keeps
        one frame in ten); None once that camera has taken a newer frame."""
        return None if self.depth_source is None else self.depth_source()


def _depth_reader(sensor: RaySensor, frame: RayFrame) -> Callable[[], FloatArray | None]:
    """A frame's depth image as float32 when asked, while the sensor's buffer still holds it."""
    if not np.shares_memory(frame.dist, sensor._t):  # a fault's own copy: it stays valid
        return lambda: frame.dist.astype(np.float32)
    version = sensor.version
    return lambda: frame.dist.astype(np.float32) if sensor.version == version else None


class SensorSuite:
    """A :class:`~safety_sim.separation.SeparationSource` over any number of cameras and
    scanners."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        human_geoms: NDArray[np.int_],
        robot_geoms: NDArray[np.int_],
        circle: WorkspaceCircle,
        config: SuiteConfig,
        blocking: tuple[Box2D, ...] = (),
        seeds_xy_m: FloatArray | None = None,
        owner: NDArray[np.int_] | None = None,
    ) -> None:
        if not config.sensors:
            raise ValueError("a sensor suite needs at least one sensor")
        self.model, self.circle, self.config = model, circle, config
        self.human_geoms = np.asarray(human_geoms)
        self.owner = np.zeros(len(human_geoms), int) if owner is None else np.asarray(owner)
        self._owner_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        self._owner_of_geom[self.human_geoms] = self.owner
        self._robot = np.zeros(model.ngeom, dtype=bool)
        self._robot[np.asarray(robot_geoms)] = True
        caps = MovingCapsules.build(model, self.human_geoms, np.asarray(robot_geoms))
        self._caps = caps
        self.sensors: list[RaySensor] = [build_sensor(s, model, data, caps) for s in config.sensors]
        # The grid covers the band where d_s is resolved plus the longest reach, so that every
        # possibly occupied cell that can matter has its sources on the grid.
        reach = max(
            [iso13855_intrusion_m(LOW_SLAB_TOP_M)]
            + [
                iso13855_intrusion_m(s.height_m)
                for s in config.sensors
                if isinstance(s, ScannerSpec)
            ]
        )
        self.grid = FloorGrid.around(
            circle.center_xy_m, circle.radius_m + config.cap_m + reach + 0.2, config.cell_m
        )
        self.cells = CellMap.build(
            self.grid, circle.center_xy_m, circle.radius_m, blocking, seeds_xy_m, config.cap_m
        )
        used = (self.cells.ring_m > 0.0) & self.cells.open_floor
        self.free_space = [FreeSpace(s, self.grid, used) for s in self.sensors]
        self._n_human_caps = len(self.human_geoms)
        self.rate_hz = max(s.rate_hz for s in self.sensors)
        cams = [s for s in config.sensors if isinstance(s, CameraSpec)]
        self.camera_spec: CameraSpec | None = cams[0] if cams else None  # the recorder's view
        self.latency_s = max(s.spec.latency_s for s in self.sensors)
        self._next_due = [0.0] * len(self.sensors)
        self._latest: list[tuple[float, SensorView] | None] = [None] * len(self.sensors)
        self._human_points: list[tuple[FloatArray, IntArray] | None] = [None] * len(self.sensors)
        self.stats = SuiteStats()
        self.last_frame: OccupancyView | None = None
        self._depth: Callable[[], FloatArray | None] | None = None
        self._depth_sensor: int | None = None  # the first camera's images go to the recorder
        self._scan: dict[int, FloatArray] = {}
        self._xy = self.grid.centers()

    # --- per frame -----------------------------------------------------------------------
    def _points_of(self, sensor: RaySensor, frame: RayFrame) -> tuple[FloatArray, IntArray]:
        """The human points of a camera frame [m] (N, 3) and their owners (N,).

        ``ideal``: the rays whose first hit is a person's capsule, searched only in the pixel
        rectangle of the humans' capsules (a human pixel lies in one). ``realistic``: the rays
        that return nearer than the empty cell (background subtraction) and not on the robot,
        whose pose is known (a self-filter); one cluster, owner 0."""
        h, w = sensor.shape
        if self.config.classifier == "ideal":
            rects = sensor.last_rects[: self._n_human_caps]
            rects = rects[(rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2])]
            if not len(rects):
                return np.empty((0, 3)), np.empty(0, dtype=np.int64)
            box = np.array([rects[:, 0].min(), rects[:, 1].max(), rects[:, 2].min(),
                            rects[:, 3].max()], dtype=np.int64)  # fmt: skip
            return rect_points(
                frame.dist.ravel(), frame.geom.ravel(), sensor.rays, sensor.origin_m,
                self._owner_of_geom, box, w,
            )  # fmt: skip
        dist, g = frame.dist.ravel(), frame.geom.ravel()
        with np.errstate(invalid="ignore"):
            mask = dist < sensor.static_t - BACKGROUND_TOL_M
        mask &= ~self._robot[np.maximum(g, 0)] | (g < 0)
        pts = sensor.origin_m + dist[mask][:, None] * sensor.rays[mask]
        return pts, np.zeros(len(pts), dtype=np.int64)

    def _ellipse(self) -> tuple[float, Ellipse2D | None, FloatArray | None, FloatArray | None]:
        pts = [p for p in self._human_points if p is not None and len(p[0])]
        if not pts:
            return np.inf, None, None, None
        xyz = np.concatenate([p[0] for p in pts])
        owner = np.concatenate([p[1] for p in pts])
        xy = np.ascontiguousarray(xyz[:, :2])
        several = bool((owner != owner[0]).any())  # linear: no sort of the pixels' owners
        groups = split_by_owner(xy, owner) if several else [xy]
        d, ellipse, nearest = grouped_separation(groups, self.circle)
        return d, ellipse, nearest, xyz

    def capture(self, data: mujoco.MjData, rng: np.random.Generator) -> SeparationReading:
        t = float(data.time)
        c0 = time.perf_counter()
        got_any = False
        ends = None
        for k, sensor in enumerate(self.sensors):
            # due from half a tick before its period is up: a sensor at the tick rate takes
            # every tick, a slower one its own rate to within a tick
            if t + 0.5 / self.rate_hz < self._next_due[k]:
                continue
            self._next_due[k] = t + 1.0 / sensor.rate_hz
            if ends is None:  # the capsules' poses, once for every sensor of this tick
                ends = self._caps.world(data)
            frame = sensor.capture(data, rng, ends)
            if frame.dropped:
                self.stats.dropped += 1
                continue
            got_any = True
            self._latest[k] = (frame.latency_s, self.free_space[k].view(frame))
            if not isinstance(sensor, DepthCamera):
                hit = np.isfinite(frame.dist.ravel())
                self._scan[k] = sensor.origin_m + frame.dist.ravel()[hit, None] * sensor.rays[hit]
            else:
                self._human_points[k] = self._points_of(sensor, frame)
                if self._depth_sensor in (None, k):
                    self._depth_sensor = k
                    self._depth = _depth_reader(sensor, frame)
        if not got_any or any(x is None for x in self._latest):
            # nothing new, or a sensor without a first frame: no reading (the monitor ages the
            # last one; before the first full set it holds the robot)
            return SeparationReading(t, self.latency_s, False, np.inf, dropped=True)
        latest = [x for x in self._latest if x is not None]
        t_new = max(x[1].t_s for x in latest)
        # usable once every fused frame is: no frame is used before its own latency is over
        latency = max(x[1].t_s + x[0] for x in latest) - t_new
        d_ell, ellipse, nearest, points = self._ellipse()
        d_occ, nearest_cell = np.inf, -1
        occupied = None
        if self.config.occupancy:
            occupied = fuse([x[1] for x in latest], t_new, self.config.v_h_m_s, self.cells)
            d_occ, nearest_cell = separation_to_occupied(self.cells, occupied, self.config.cap_m)
        seen = points is not None
        d = min(d_ell, d_occ) if self.config.occupancy else (d_ell if seen else 0.0)
        if d == d_occ and nearest_cell >= 0:
            nearest = self._xy[nearest_cell]
        cost = time.perf_counter() - c0
        self._record(occupied)
        self.stats.t_s.append(t)
        self.stats.sensed_m.append(float(d))
        self.stats.true_m.append(self._true_distance(data))
        self.stats.cost_ms.append(cost * 1e3)
        self.stats.seen.append(seen)
        return SeparationReading(
            t_new, latency, seen, float(d), ellipse, nearest_xy_m=nearest, points_m=points,
            cost_s=cost,
        )  # fmt: skip

    def _record(self, occupied: BoolArray | None) -> None:
        xy = np.empty((0, 2)) if occupied is None else self._xy[occupied & self.cells.band]
        scan = np.concatenate(list(self._scan.values())) if self._scan else None
        self.last_frame = OccupancyView(xy, self._depth, scan)

    def _true_distance(self, data: mujoco.MjData) -> float:
        """The exact footprint's distance to the workspace circle [m] (the summary's sensing
        error; never used for control): each capsule's floor projection is the hull of two
        discs, so its distance is the centre's distance to the projected segment minus the
        radius and the circle's radius."""
        caps = human_capsules(self.model, data, self.human_geoms)
        c = np.asarray(self.circle.center_xy_m, dtype=float)
        a, b = caps.a_m[:, :2] - c, caps.b_m[:, :2] - c
        ab = b - a
        den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
        u = np.clip(-np.einsum("ij,ij->i", a, ab) / den, 0.0, 1.0)
        d = np.linalg.norm(a + u[:, None] * ab, axis=1) - caps.radius_m - self.circle.radius_m
        return float(max(np.min(d), 0.0))

    def summary(self) -> dict[str, object]:
        s = self.stats
        sensed, true = np.array(s.sensed_m), np.array(s.true_m)
        seen = np.array(s.seen, dtype=bool)
        err = sensed - true
        over = err[err > 1e-9]
        err_seen = np.abs(err[seen]) if seen.size else np.empty(0)
        return {
            "sensors": [f"{x.spec.kind}:{x.spec.name}" for x in self.sensors],
            "occupancy": self.config.occupancy,
            "frames_fused": len(s.t_s),
            "frames_dropped": s.dropped,
            "frames_nobody_seen": int(np.sum(~seen)),
            "sensed_error_mean_m": float(np.mean(err_seen)) if err_seen.size else None,
            "sensed_error_max_m": float(np.max(err_seen)) if err_seen.size else None,
            "sensed_over_true_fraction": float(len(over) / err.size) if err.size else None,
            "sensed_over_true_max_m": float(np.max(over)) if over.size else 0.0,
            "sensed_under_true_mean_m": float(np.mean(-err[err < 0])) if (err < 0).any() else 0.0,
            "sensing_cost_ms": {
                "median": float(np.median(s.cost_ms)) if s.cost_ms else None,
                "p99": float(np.percentile(s.cost_ms, 99)) if s.cost_ms else None,
            },
        }

    def close(self) -> None:
        pass
