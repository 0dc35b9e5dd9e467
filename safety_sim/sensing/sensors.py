"""The cell's sensors: Kinect-like depth cameras and 2D safety laser scanners.

Both are a fixed origin with a fixed bundle of rays, cast by :mod:`safety_sim.sensing.rays`
(static scene cached, moving capsules per frame), with their own rate and faults. A frame is a
:class:`RayFrame`: the hit distance per ray (``inf`` for no return within range, NaN where a
fault removed the return) and the geom hit. What a frame says about free space is the job of
:mod:`safety_sim.sensing.occupancy`.

Camera (paper Sec. IV): pinhole rays ``(x_n, y_n, -1)`` in the camera frame (MuJoCo convention,
looking along -z with +y up), so distances are depths along the optical axis; depth noise
``sigma(z) = k z^2``; returns beyond ``max_range_m`` are no return.

Scanner (the paper's footnote: "a 2D laser ranger ... more robust"): horizontal unit rays at
``height_m`` over ``fov_deg`` around ``heading_deg`` every ``resolution_deg``; modelled on common
safety laser scanners (275 deg field, 0.1-0.5 deg, 25-40 Hz, 5.5 m protective range, mounted
0.1-0.3 m above the floor); range noise ``noise_std_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.sensing.rays import MovingCapsules, cast_capsules, restore_written, static_hits
from safety_sim.sensing.specs import CameraSpec, Faults, ScannerSpec, SensorSpec

__all__ = ["CameraSpec", "Faults", "ScannerSpec", "SensorSpec", "DepthCamera", "LaserScanner"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def look_at_rotation(pos_m: FloatArray, target_m: FloatArray) -> FloatArray:
    """World-from-camera rotation (3, 3), columns the camera's x, y, z axes (looking along -z,
    +y up, x horizontal)."""
    fwd = np.asarray(target_m, float) - np.asarray(pos_m, float)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    return np.column_stack([right, np.cross(right, fwd), -fwd])


@dataclass(frozen=True)
class RayFrame:
    """One frame of one sensor.

    Attributes:
        sensor: the sensor's name.
        t_capture_s: simulation time of the imaged state [s].
        latency_s: capture to usable [s] (nominal latency plus jitter).
        dist: hit distance per ray in ray units, shape (H, W): depth [m] for a camera, range [m]
            for a scanner; inf = no return within range, NaN = return lost. Without faults
            it is the sensor's buffer, valid until its next capture.
        geom: geom hit per ray, shape (H, W), -1 for none (likewise).
        dropped: the whole frame was lost.
    """

    sensor: str
    t_capture_s: float
    latency_s: float
    dist: FloatArray
    geom: IntArray
    dropped: bool = False


class RaySensor:
    """A fixed ray bundle with its static hits; subclasses give the rays and their rectangles."""

    spec: SensorSpec
    origin_m: FloatArray
    rays: FloatArray  # (N, 3) world
    shape: tuple[int, int]

    def _setup(self, model: mujoco.MjModel, data: mujoco.MjData, capsules: MovingCapsules) -> None:
        self.capsules = capsules
        self.max_range_m = self.spec.max_range_m
        # The static geoms' world poses: a private MjData with its kinematics done (the caller's
        # may not have run any yet; static geoms do not depend on the joints).
        scratch = mujoco.MjData(model)
        mujoco.mj_kinematics(model, scratch)
        t, g = static_hits(model, scratch, self.origin_m, self.rays)
        g[t > self.max_range_m] = -1
        t[t > self.max_range_m] = np.inf
        self.static_t, self.static_geom = t, g
        self._t, self._g = t.copy(), g.copy()
        # the rays the last cast changed from the static hits, listed once each
        self._mark = np.zeros(len(t), dtype=bool)
        self.written = np.zeros(len(t), dtype=np.int64)
        self.n_written = 0
        self.version = 0  # casts so far: a frame's buffers are valid while it is unchanged
        self.last_rects = np.zeros((0, 4), dtype=np.int64)

    @property
    def rate_hz(self) -> float:
        return self.spec.rate_hz

    def rects(self, a: FloatArray, b: FloatArray, r: FloatArray) -> IntArray:
        """Half-open ray rectangles (v0, v1, u0, u1) per capsule, shape (K, 4)."""
        h, w = self.shape
        return np.tile(np.array([0, h, 0, w], dtype=np.int64), (len(r), 1))

    def cast(
        self, data: mujoco.MjData, ends: tuple[FloatArray, FloatArray] | None = None
    ) -> tuple[FloatArray, IntArray]:
        """Hit distances (N,) and geoms (N,) at ``data``'s poses within range, before faults.
        The arrays are the sensor's buffers, overwritten by the next cast. ``ends``: the moving
        capsules' world end points at ``data`` (:meth:`MovingCapsules.world`), when the caller
        has them already (one computation for all the sensors of a frame)."""
        t, g = self._t, self._g
        # the static hits back where the previous cast wrote (faults work on copies)
        restore_written(
            t, g, self.static_t, self.static_geom, self._mark, self.written, self.n_written
        )
        a, b = self.capsules.world(data) if ends is None else ends
        r = self.capsules.radius_m
        self.last_rects = self.rects(a, b, r)
        self.n_written = cast_capsules(
            self.origin_m, self.rays, self.shape[1], self.last_rects, a, b, r,
            self.capsules.geom_id, self.max_range_m, t, g, self._mark, self.written, 0,
        )  # fmt: skip
        self.version += 1
        return t, g

    def noise_std(self, t: FloatArray) -> FloatArray | float:
        return self.spec.faults.noise_std_at_1m_m

    def capture(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator,
        ends: tuple[FloatArray, FloatArray] | None = None,
    ) -> RayFrame:
        spec, faults = self.spec, self.spec.faults
        t_s = float(data.time)
        h, w = self.shape
        dropped = faults.frame_drop_prob > 0.0 and rng.random() < faults.frame_drop_prob
        jitter = rng.uniform(0.0, faults.latency_jitter_s) if faults.latency_jitter_s > 0 else 0.0
        if dropped or any(t0 <= t_s < t1 for t0, t1 in faults.outages_s):
            empty = np.full((h, w), np.nan)
            return RayFrame(spec.name, t_s, spec.latency_s + jitter, empty,
                            np.full((h, w), -1, dtype=np.int64), dropped=True)  # fmt: skip
        t, g = self.cast(data, ends)
        if faults.noise_std_at_1m_m > 0.0:
            t = t.copy()
            g = g.copy()
            finite = np.isfinite(t)
            t[finite] += rng.standard_normal(int(finite.sum())) * self.noise_std(t[finite])
        if faults.dropout_prob > 0.0:
            if np.shares_memory(t, self._t):  # faults never write into the sensor's buffers
                t, g = t.copy(), g.copy()
            lost = rng.random(t.shape) < faults.dropout_prob
            t[lost] = np.nan
            g[lost] = -1
        return RayFrame(spec.name, t_s, spec.latency_s + jitter, t.reshape(h, w), g.reshape(h, w))


class DepthCamera(RaySensor):
    """A pinhole depth camera (:class:`CameraSpec`)."""

    spec: CameraSpec

    def __init__(
        self, spec: CameraSpec, model: mujoco.MjModel, data: mujoco.MjData, caps: MovingCapsules
    ) -> None:
        self.spec = spec
        self.shape = (spec.height_px, spec.width_px)
        self.fx_px = spec.width_px / (2.0 * math.tan(math.radians(spec.fov_x_deg) / 2.0))
        self.fy_px = spec.height_px / (2.0 * math.tan(math.radians(spec.fov_y_deg) / 2.0))
        self.cx_px, self.cy_px = spec.width_px / 2.0, spec.height_px / 2.0
        self.origin_m = np.asarray(spec.pos_m, dtype=float)
        self.rot = look_at_rotation(self.origin_m, np.asarray(spec.target_m, float))
        x_n = (np.arange(spec.width_px) + 0.5 - self.cx_px) / self.fx_px
        y_n = (self.cy_px - np.arange(spec.height_px) - 0.5) / self.fy_px
        cam = np.empty((spec.height_px, spec.width_px, 3))
        cam[..., 0], cam[..., 1], cam[..., 2] = x_n[None, :], y_n[:, None], -1.0
        self.rays_cam = cam.reshape(-1, 3)
        self.rays = np.ascontiguousarray(self.rays_cam @ self.rot.T)
        self._setup(model, data, caps)

    def noise_std(self, t: FloatArray) -> FloatArray | float:
        return self.spec.faults.noise_std_at_1m_m * t * t

    def project(self, points_m: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Image coordinates (u, v) [px, continuous] and depth z [m] of world points (N, 3)."""
        pc = (np.asarray(points_m, float) - self.origin_m) @ self.rot
        z = -pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.cx_px + self.fx_px * pc[:, 0] / z
            v = self.cy_px - self.fy_px * pc[:, 1] / z
        return u, v, z

    def rects(self, a: FloatArray, b: FloatArray, r: FloatArray) -> IntArray:
        """Each capsule's pixel rectangle: the projection of the 16 corners of the cubes around
        its two end spheres (the capsule lies in their convex hull, whose image is the hull of
        the corners' images), one pixel of slack; the whole image when a corner is not in front
        of the camera."""
        offsets = np.array(list(np.ndindex(2, 2, 2)), dtype=float) * 2.0 - 1.0  # (8, 3)
        cube = offsets[None, :, :] * r[:, None, None]  # (K, 8, 3)
        corners = np.concatenate([a[:, None, :] + cube, b[:, None, :] + cube], axis=1)
        u, v, z = self.project(corners.reshape(-1, 3))
        u, v, z = (x.reshape(-1, 16) for x in (u, v, z))
        h, w = self.shape
        out = np.empty((len(r), 4), dtype=np.int64)
        behind = np.any(z <= 1e-3, axis=1)
        out[:, 0] = np.clip(np.floor(v.min(axis=1)) - 1, 0, h)
        out[:, 1] = np.clip(np.ceil(v.max(axis=1)) + 2, 0, h)
        out[:, 2] = np.clip(np.floor(u.min(axis=1)) - 1, 0, w)
        out[:, 3] = np.clip(np.ceil(u.max(axis=1)) + 2, 0, w)
        out[behind] = (0, h, 0, w)
        return out


class LaserScanner(RaySensor):
    """A 2D laser scanner (:class:`ScannerSpec`): one row of horizontal unit rays."""

    spec: ScannerSpec

    def __init__(
        self, spec: ScannerSpec, model: mujoco.MjModel, data: mujoco.MjData, caps: MovingCapsules
    ) -> None:
        self.spec = spec
        n = int(math.floor(spec.fov_deg / spec.resolution_deg + 1e-9)) + 1
        self.angles_rad = np.radians(
            spec.heading_deg - spec.fov_deg / 2.0 + spec.resolution_deg * np.arange(n)
        )
        self.shape = (1, n)
        self.origin_m = np.array([spec.pos_m[0], spec.pos_m[1], spec.height_m], dtype=float)
        self.rays = np.column_stack([np.cos(self.angles_rad), np.sin(self.angles_rad), np.zeros(n)])
        self._setup(model, data, caps)

    def rects(self, a: FloatArray, b: FloatArray, r: FloatArray) -> IntArray:
        """Capsules that cannot reach the scan plane test no ray (an empty rectangle)."""
        out = super().rects(a, b, r)
        z = self.origin_m[2]
        off = (np.minimum(a[:, 2], b[:, 2]) - r > z) | (np.maximum(a[:, 2], b[:, 2]) + r < z)
        out[off] = (0, 0, 0, 0)
        return out


def build_sensor(
    spec: SensorSpec, model: mujoco.MjModel, data: mujoco.MjData, caps: MovingCapsules
) -> RaySensor:
    """The sensor of a spec (each spec class names its kind)."""
    if isinstance(spec, CameraSpec):
        return DepthCamera(spec, model, data, caps)
    return LaserScanner(spec, model, data, caps)
