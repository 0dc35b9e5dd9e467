"""Simulated Kinect-v2-like depth camera (paper Sec. IV), by ray casting.

One ray per pixel is cast with ``mujoco.mj_multiRay`` from the camera origin through the pixel
centre (pinhole model; a MuJoCo camera looks along its -z axis with +y up). Only the collision
geometry is tested (geom groups 0 world, 1 human, 3 robot collision; the heavy robot visual meshes
of group 2 are skipped), which is what a safety evaluation needs and is 2x cheaper.

Depth is reported as a Kinect does: the distance along the optical axis (z), not the ray length.
The ray direction of pixel (u, v) in the camera frame is ``(x_n, y_n, -1)`` with
``x_n = (u + 0.5 - cx) / fx`` and ``y_n = (cy - v - 0.5) / fy``; since ``mj_multiRay`` returns the
distance in units of the (non-normalised) direction vector, the returned distance *is* the z depth.

What the caller must keep current: ``data.geom_xpos``/``geom_xmat``/``geom_xquat`` and the camera
body's ``xpos``/``xmat``, i.e. capture after ``mj_kinematics`` (or ``mj_step1``/``mj_forward``) for
the instant being imaged. The camera pose is computed from its body pose and ``model.cam_pos``
/ ``cam_quat`` for fixed cameras (``mj_kinematics`` does not fill ``data.cam_xpos``); for the other
camera modes ``data.cam_xpos``/``cam_xmat`` are read and ``mj_camlight`` must have run too.

Threading: ``mj_multiRay`` releases the GIL, so a frame is split over ``n_threads`` threads. The
call allocates scratch memory on the ``mjData`` stack, so two threads must not share one
``mjData``: every worker thread owns a private ``MjData`` into which the body and geom poses are
copied before each frame (the calling thread uses the caller's ``data``). Rays are dealt to
threads interleaved (pixel i to thread i mod n) so the threads get equal work.

Speed: the hits of static geoms (welded to the world: floor, obstacles, robot base) are cached, and
each frame casts only the pixels that can see a moving geom (:class:`RayCastDepthCamera`,
``cache_static``); both give bit-identical depths to casting every pixel.
:meth:`RayCastDepthCamera.capture_human_points` images only the pixels that can see the human;
by default (``method="analytic"``) it starts from the cached static hits, intersects the moving
primitives (the human's capsules) in numpy (:mod:`safety_sim.sensing.analytic_rays`) and casts
``mj_multiRay`` over the robot's collision meshes only on the rays that can meet them in front of
what is already hit, which gives the same hits as casting every masked pixel (``"raycast"``)
several times faster.

Faults (:class:`SensorFaults`) draw random numbers only from the ``numpy.random.Generator`` passed
to ``capture``, in a fixed order: frame drop, latency jitter, depth noise, pixel dropout (each draw
only when that fault is enabled).
"""

from __future__ import annotations

import functools
import math
import os
import statistics
import time
import weakref
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

from safety_sim.errors import ResourceError, ScenarioError
from safety_sim.sensing import kernels, rect_kernels, scene_kernels
from safety_sim.sensing.analytic_rays import PrimitiveRayScene, half_open, pixel_grid

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: World (0) + human (1) + robot collision (3); not the robot visual meshes (2).
COLLISION_GEOMGROUP: tuple[int, ...] = (1, 1, 0, 1, 0, 0)
#: Robot collision meshes only (used by the robot self-filter).
ROBOT_COLLISION_GEOMGROUP: tuple[int, ...] = (0, 0, 0, 1, 0, 0)
#: How :meth:`RayCastDepthCamera.capture_human_points` finds the hits (first = default).
HUMAN_CAPTURE_METHODS: tuple[str, ...] = ("analytic", "raycast")
# Fewer fallback rays than this are cast on the calling thread alone (thread hand-off costs more).
_MIN_THREADED_RAYS = 256


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics and range limits of a Kinect-v2-like depth camera.

    Attributes:
        width_px: Image width [px].
        height_px: Image height [px].
        fov_x_deg: Full horizontal field of view [deg].
        fov_y_deg: Full vertical field of view [deg].
        min_range_m: Nearest measurable depth (z along the optical axis) [m].
        max_range_m: Farthest measurable depth [m].
        rate_hz: Frame rate [Hz].
    """

    width_px: int = 512
    height_px: int = 424
    fov_x_deg: float = 70.6
    fov_y_deg: float = 60.0
    min_range_m: float = 0.5
    max_range_m: float = 4.5
    rate_hz: float = 30.0

    def __post_init__(self) -> None:
        if self.width_px < 1 or self.height_px < 1:
            raise ScenarioError(
                f"camera size {self.width_px}x{self.height_px}: width_px and height_px must be >= 1"
            )
        for name in ("fov_x_deg", "fov_y_deg"):
            value = getattr(self, name)
            if not 0.0 < value < 180.0:
                raise ScenarioError(f"camera.{name} = {value}: allowed 0 < {name} < 180")
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise ScenarioError(
                f"camera range [{self.min_range_m}, {self.max_range_m}] m: need "
                "0 <= min_range_m < max_range_m"
            )
        if self.rate_hz <= 0.0:
            raise ScenarioError(f"camera.rate_hz = {self.rate_hz}: must be > 0")

    @property
    def fx_px(self) -> float:
        """Horizontal focal length [px]."""
        return self.width_px / (2.0 * math.tan(math.radians(self.fov_x_deg) / 2.0))

    @property
    def fy_px(self) -> float:
        """Vertical focal length [px]."""
        return self.height_px / (2.0 * math.tan(math.radians(self.fov_y_deg) / 2.0))

    @property
    def cx_px(self) -> float:
        """Principal point column [px] (image centre; pixel u spans [u, u + 1))."""
        return self.width_px / 2.0

    @property
    def cy_px(self) -> float:
        """Principal point row [px] (image centre; row 0 is the top of the image)."""
        return self.height_px / 2.0

    @property
    def period_s(self) -> float:
        """Frame period [s]."""
        return 1.0 / self.rate_hz

    @property
    def n_pixels(self) -> int:
        """Number of pixels H * W."""
        return self.width_px * self.height_px

    def scaled(self, width_px: int, height_px: int) -> CameraIntrinsics:
        """The same optics and ranges at another resolution (e.g. 64 x 53 for quick tests)."""
        return CameraIntrinsics(
            width_px=width_px,
            height_px=height_px,
            fov_x_deg=self.fov_x_deg,
            fov_y_deg=self.fov_y_deg,
            min_range_m=self.min_range_m,
            max_range_m=self.max_range_m,
            rate_hz=self.rate_hz,
        )


@functools.lru_cache(maxsize=16)
def pixel_rays_camera(intrinsics: CameraIntrinsics) -> FloatArray:
    """Per-pixel ray directions in the MuJoCo camera frame, computed once per intrinsics.

    Args:
        intrinsics: Camera intrinsics.

    Returns:
        Read-only array, shape (H * W, 3), row-major pixel order (index = v * W + u, v = 0 the top
        row): ``(x_n, y_n, -1)``, i.e. scaled so that the camera-frame z component is -1. A point
        at depth z [m] on pixel i is ``z * rays[i]`` in the camera frame.
    """
    w, h = intrinsics.width_px, intrinsics.height_px
    x_n = (np.arange(w, dtype=np.float64) + 0.5 - intrinsics.cx_px) / intrinsics.fx_px
    y_n = (intrinsics.cy_px - np.arange(h, dtype=np.float64) - 0.5) / intrinsics.fy_px
    grid = np.empty((h, w, 3), dtype=np.float64)
    grid[..., 0] = x_n[None, :]
    grid[..., 1] = y_n[:, None]
    grid[..., 2] = -1.0
    rays: FloatArray = grid.reshape(h * w, 3)
    rays.flags.writeable = False
    return rays


@dataclass(frozen=True)
class SensorFaults:
    """Sensor imperfections; all default to none.

    Attributes:
        depth_noise_std_at_1m_m: k [m] in the axial noise model ``sigma(z) = k * z**2`` (z [m]),
            i.e. the standard deviation at 1 m; Gaussian, added to the depth of every return.
        pixel_dropout_prob: Probability that a pixel with a return reports none (NaN), i.i.d.
        frame_drop_prob: Probability that a whole frame is lost (``DepthFrame.dropped``).
        latency_jitter_s: Upper bound [s] of the extra delivery delay, drawn uniformly in
            ``[0, latency_jitter_s]`` per frame (on top of the nominal processing latency, which
            the integrator adds).
    """

    depth_noise_std_at_1m_m: float = 0.0
    pixel_dropout_prob: float = 0.0
    frame_drop_prob: float = 0.0
    latency_jitter_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("depth_noise_std_at_1m_m", "latency_jitter_s"):
            if not getattr(self, name) >= 0.0:
                raise ScenarioError(f"faults.{name} = {getattr(self, name)}: must be >= 0")
        for name in ("pixel_dropout_prob", "frame_drop_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ScenarioError(f"faults.{name} = {getattr(self, name)}: allowed [0, 1]")

    @property
    def any_random(self) -> bool:
        """True when capturing needs random draws."""
        return (
            self.depth_noise_std_at_1m_m > 0.0
            or self.pixel_dropout_prob > 0.0
            or self.frame_drop_prob > 0.0
            or self.latency_jitter_s > 0.0
        )

    def noise_std_m(self, depth_m: npt.ArrayLike) -> FloatArray:
        """Axial noise standard deviation [m] at depth(s) ``depth_m`` [m]: ``k * z**2``."""
        z = np.asarray(depth_m, dtype=np.float64)
        return self.depth_noise_std_at_1m_m * z * z


NO_FAULTS = SensorFaults()


@dataclass(frozen=True)
class DepthFrame:
    """One depth image (its arrays are read-only).

    Attributes:
        t_capture_s: Simulation time of the imaged state, ``data.time`` [s].
        depth_m: Depth along the optical axis [m], shape (H, W) float32; NaN for no return, out of
            range, dropout, outside the human mask (``human_only``) or a dropped frame.
        geom_id: Geom first hit by each pixel's ray, shape (H, W) int32; -1 wherever ``depth_m``
            is NaN (the label of the measurement, so ground truth for the idealised tracker).
        camera_pos_m: Camera origin in the world (= robot base) frame [m], shape (3,).
        camera_rot: World-from-camera rotation, shape (3, 3) (columns: camera x, y, z axes).
        dropped: The whole frame was lost (frame-drop fault); depth is all NaN.
        latency_s: The latency jitter drawn for this frame [s] (0 without jitter); the nominal
            acquisition/processing latency is not included.
        intrinsics: Intrinsics the frame was taken with.
        human_only: Only the pixels that can see a human geom were cast (others are NaN / -1).
    """

    t_capture_s: float
    depth_m: npt.NDArray[np.float32]
    geom_id: npt.NDArray[np.int32]
    camera_pos_m: FloatArray
    camera_rot: FloatArray
    dropped: bool
    latency_s: float
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    human_only: bool = False

    def __post_init__(self) -> None:
        for array in (self.depth_m, self.geom_id, self.camera_pos_m, self.camera_rot):
            array.flags.writeable = False

    @classmethod
    def from_pixels(
        cls,
        intrinsics: CameraIntrinsics,
        t_s: float,
        pos: FloatArray,
        rot: FloatArray,
        hits: PixelHits,
        latency_s: float,
    ) -> DepthFrame:
        """A human-only frame holding the values of some pixels (``hits``: depth, NaN for no
        return, and geom id, -1 there); its (H, W) ``depth_m`` and ``geom_id`` are filled on
        first read (``kernels.scatter_pixels``, ~0.1 ms at 512 x 424), not when nobody reads
        them. The hits' arrays are made read-only: they are the frame's content."""
        frame = object.__new__(cls)
        values = {
            "t_capture_s": t_s,
            "camera_pos_m": pos,
            "camera_rot": rot,
            "dropped": False,
            "latency_s": latency_s,
            "intrinsics": intrinsics,
            "human_only": True,
        }
        for array in (pos, rot, hits.pixel_index, hits.dist_m, hits.geom_id):
            array.flags.writeable = False
        for name, value in values.items():
            object.__setattr__(frame, name, value)
        object.__setattr__(frame, "_pixels", (hits.pixel_index, hits.dist_m, hits.geom_id))
        return frame

    def __getattr__(self, name: str) -> object:
        # Only reached for attributes not set: the image arrays of a from_pixels frame.
        pixels = self.__dict__.get("_pixels")
        if pixels is None or name not in ("depth_m", "geom_id"):
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        i = self.intrinsics
        depth, geom = kernels.scatter_pixels(i.n_pixels, *pixels)
        shape = (i.height_px, i.width_px)
        for key, array in (("depth_m", depth), ("geom_id", geom)):
            array = array.reshape(shape)
            array.flags.writeable = False
            object.__setattr__(self, key, array)
        return self.__dict__[name]


@dataclass(frozen=True)
class PixelHits:
    """Noiseless first hits of some pixels' rays (before faults and range gating).

    Attributes:
        pixel_index: Row-major pixel indices (v * W + u), ascending, shape (N,) int64.
        dist_m: Ray distance in units of the pixel ray ``(x_n, y_n, -1)``, i.e. the depth along
            the optical axis [m], shape (N,) float64; NaN for no hit.
        geom_id: Geom hit, shape (N,) int32; -1 for no hit.
        n_cast: How many of these rays were cast with ``mj_multiRay`` (the rest were found
            analytically or in the static cache).
    """

    pixel_index: IntArray
    dist_m: FloatArray
    geom_id: npt.NDArray[np.int32]
    n_cast: int = 0


def camera_pose(
    model: mujoco.MjModel, data: mujoco.MjData, camera_id: int
) -> tuple[FloatArray, FloatArray]:
    """Camera origin [m] (3,) and world-from-camera rotation (3, 3).

    Fixed cameras are posed from their body (``data.xpos``/``xmat``, current after
    ``mj_kinematics``); other modes read ``data.cam_xpos``/``cam_xmat`` (after ``mj_camlight``).
    """
    if int(model.cam_mode[camera_id]) != int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED):
        return (
            np.array(data.cam_xpos[camera_id], dtype=np.float64),
            np.array(data.cam_xmat[camera_id], dtype=np.float64).reshape(3, 3),
        )
    body = int(model.cam_bodyid[camera_id])
    body_rot = np.asarray(data.xmat[body], dtype=np.float64).reshape(3, 3)
    local = np.empty(9)
    mujoco.mju_quat2Mat(local, np.asarray(model.cam_quat[camera_id], dtype=np.float64))
    pos = data.xpos[body] + body_rot @ model.cam_pos[camera_id]
    return np.asarray(pos, dtype=np.float64), body_rot @ local.reshape(3, 3)


def world_rays(rays_cam: FloatArray, rot: FloatArray) -> FloatArray:
    """Rotate camera-frame rays ``(x_n, y_n, -1)`` (N, 3) to the world frame, C-contiguous (N, 3).

    Args:
        rays_cam: Camera-frame rays with z component -1, shape (N, 3).
        rot: World-from-camera rotation, shape (3, 3).
    """
    x = np.ascontiguousarray(rays_cam[:, 0])
    y = np.ascontiguousarray(rays_cam[:, 1])
    out = np.empty((x.shape[0], 3), dtype=np.float64)
    for k in range(3):
        col = out[:, k]
        np.multiply(x, rot[k, 0], out=col)
        col += y * rot[k, 1]
        col -= rot[k, 2]
    return out


def interleave_chunks(pixel_index: IntArray, n_chunks: int) -> tuple[IntArray, list[slice]]:
    """Reorder pixels so that contiguous chunk k holds pixels k, k + n, k + 2n, ..."""
    if n_chunks == 1 or pixel_index.size < 2 * n_chunks:
        return pixel_index, [slice(0, pixel_index.size)]
    parts = [pixel_index[k::n_chunks] for k in range(n_chunks)]
    bounds = np.cumsum([0] + [p.size for p in parts]).tolist()
    chunks = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    return np.concatenate(parts), chunks


# The mjData fields the ray test reads (MuJoCo 4 mesh rays use geom_xquat); copied to the workers.
_POSE_FIELDS = tuple(
    name
    for name in (
        "geom_xpos",
        "geom_xmat",
        "geom_xquat",
        "xpos",
        "xmat",
        "xquat",
        "xipos",
        "ximat",
    )
    if hasattr(mujoco.MjData, name)
)


class RayCaster:
    """``mj_multiRay`` from one point, split over threads each with a private ``MjData``.

    ``mj_multiRay`` takes scratch memory from the ``mjData`` stack, so threads must not share one
    ``mjData``: chunk 0 runs on the calling thread with the caller's data, chunk k > 0 on a worker
    with a private ``MjData`` into which the pose fields (``_POSE_FIELDS``) are copied first.

    Args:
        model: Compiled model.
        geomgroup: Six 0/1 geom-group flags.
        body_exclude: Body whose geoms are skipped (the camera's own body).
        cutoff_m: Geoms farther than this [m] (beyond their bounding radius) are skipped.
        n_threads: Threads, including the calling one.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        geomgroup: Sequence[int],
        body_exclude: int,
        cutoff_m: float,
        n_threads: int,
    ) -> None:
        if len(geomgroup) != mujoco.mjNGROUP:
            raise ScenarioError(f"geomgroup {tuple(geomgroup)}: need {mujoco.mjNGROUP} flags")
        if n_threads < 1:
            raise ScenarioError(f"n_threads = {n_threads}: must be >= 1")
        self.model = model
        self.geomgroup = np.array([1 if g else 0 for g in geomgroup], dtype=np.uint8)
        self.body_exclude = int(body_exclude)
        self.cutoff_m = float(cutoff_m)
        self.n_threads = int(n_threads)
        self._scratch = [mujoco.MjData(model) for _ in range(self.n_threads - 1)]
        self._pool: ThreadPoolExecutor | None = None
        if self.n_threads > 1:
            self._pool = ThreadPoolExecutor(self.n_threads - 1, thread_name_prefix="raycast")
            weakref.finalize(self, self._pool.shutdown, wait=False)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _cast(
        self,
        data: mujoco.MjData,
        pnt: FloatArray,
        vec: FloatArray,
        geom: npt.NDArray[np.int32],
        dist: FloatArray,
        cutoff_m: float,
    ) -> None:
        n = dist.shape[0]
        if n:
            mujoco.mj_multiRay(
                self.model,
                data,
                pnt,
                vec.reshape(-1),
                self.geomgroup,
                1,
                self.body_exclude,
                geom,
                dist,
                None,
                n,
                cutoff_m,
            )

    def cast(
        self,
        data: mujoco.MjData,
        pnt: FloatArray,
        vec: FloatArray,
        chunks: list[slice],
        cutoff_m: float | None = None,
    ) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        """Cast rays ``vec`` (N, 3) from ``pnt`` (3,); chunk k on thread k.

        ``cutoff_m`` overrides the caster's cutoff for this call.

        Returns:
            Distance in units of each ray vector (-1 for no hit), shape (N,), and hit geom (N,).
        """
        n = vec.shape[0]
        cutoff = self.cutoff_m if cutoff_m is None else float(cutoff_m)
        dist = np.empty(n, dtype=np.float64)
        geom = np.empty(n, dtype=np.int32)
        if self._pool is None or len(chunks) == 1:
            self._cast(data, pnt, vec, geom, dist, cutoff)
            return dist, geom
        futures = []
        for k, sl in enumerate(chunks[1:]):
            scratch = self._scratch[k]
            for name in _POSE_FIELDS:
                getattr(scratch, name)[:] = getattr(data, name)
            futures.append(
                self._pool.submit(self._cast, scratch, pnt, vec[sl], geom[sl], dist[sl], cutoff)
            )
        s0 = chunks[0]
        self._cast(data, pnt, vec[s0], geom[s0], dist[s0], cutoff)
        for fut in futures:
            fut.result()
        return dist, geom


def max_ray_length_m(intrinsics: CameraIntrinsics) -> float:
    """Euclidean length [m] of the longest ray that can still return a depth <= max range."""
    rays = pixel_rays_camera(intrinsics)
    return float(intrinsics.max_range_m * np.sqrt((rays * rays).sum(axis=1)).max() * (1 + 1e-9))


def _apply_faults(
    depth_m: FloatArray,
    intrinsics: CameraIntrinsics,
    rng: np.random.Generator | None,
    faults: SensorFaults,
) -> FloatArray:
    """Noise, range gate and dropout on true depths (N,) [m] (NaN = no return), in place."""
    hit = np.flatnonzero(np.isfinite(depth_m))
    if rng is not None and faults.depth_noise_std_at_1m_m > 0.0 and hit.size:
        z = depth_m[hit]
        depth_m[hit] = z + faults.noise_std_m(z) * rng.standard_normal(hit.size)
    with np.errstate(invalid="ignore"):
        out = (depth_m < intrinsics.min_range_m) | (depth_m > intrinsics.max_range_m)
    depth_m[out] = np.nan
    if rng is not None and faults.pixel_dropout_prob > 0.0:
        hit = np.flatnonzero(np.isfinite(depth_m))
        lost = rng.random(hit.size) < faults.pixel_dropout_prob
        depth_m[hit[lost]] = np.nan
    return depth_m


def _frame_faults(rng: np.random.Generator | None, faults: SensorFaults) -> tuple[bool, float]:
    """Draw (dropped, latency jitter [s]) for one frame; checks that an rng is given if needed."""
    if rng is None:
        if faults.any_random:
            raise ScenarioError("sensor faults are enabled: capture needs a numpy.random.Generator")
        return False, 0.0
    dropped = faults.frame_drop_prob > 0.0 and bool(rng.random() < faults.frame_drop_prob)
    jitter = float(rng.uniform(0.0, faults.latency_jitter_s)) if faults.latency_jitter_s else 0.0
    return dropped, jitter


def _empty_frame(
    intrinsics: CameraIntrinsics,
    t_s: float,
    pos: FloatArray,
    rot: FloatArray,
    dropped: bool,
    latency_s: float,
    human_only: bool,
) -> DepthFrame:
    shape = (intrinsics.height_px, intrinsics.width_px)
    return DepthFrame(
        t_capture_s=t_s,
        depth_m=np.full(shape, np.nan, dtype=np.float32),
        geom_id=np.full(shape, -1, dtype=np.int32),
        camera_pos_m=pos,
        camera_rot=rot,
        dropped=dropped,
        latency_s=latency_s,
        intrinsics=intrinsics,
        human_only=human_only,
    )


def _sphere_tangents(
    centers_cam: FloatArray, radii_m: FloatArray, intrinsics: CameraIntrinsics
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Tangents of the spheres' angular extents (K, 2) (x, y: low, high), clipped far outside
    the image, and visibility per axis (K, 2): the transcendental part of the projection (numpy's
    SIMD functions, which round differently from a compiled libm call)."""
    c = np.asarray(centers_cam, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radii_m, dtype=np.float64).reshape(-1, 1)
    fwd = -c[:, 2:3]
    lateral = c[:, :2]  # x and y handled together, (K, 2)
    half_pi = np.pi / 2.0
    # tan(+-pi/2) is huge but finite; clip far outside the image before any rounding.
    big = 4.0 * (intrinsics.width_px + intrinsics.height_px)
    d = np.hypot(lateral, fwd)
    inside = d <= r
    alpha = np.arctan2(lateral, fwd)
    beta = np.arcsin(np.minimum(np.maximum(r / np.maximum(d, 1e-300), 0.0), 1.0))
    visible = inside | (np.abs(alpha) - beta < half_pi)
    lo = np.where(inside, -half_pi, np.maximum(alpha - beta, -half_pi))
    hi = np.where(inside, half_pi, np.minimum(alpha + beta, half_pi))
    t_lo = np.minimum(np.maximum(np.tan(lo), -big), big)  # columns: x, y
    t_hi = np.minimum(np.maximum(np.tan(hi), -big), big)
    return t_lo, t_hi, visible


def _sphere_pixel_extents(
    centers_cam: FloatArray, radii_m: FloatArray, intrinsics: CameraIntrinsics
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Unrounded pixel-coordinate extents (u_lo, u_hi, v_lo, v_hi) (K, 4) and visibility (K,)."""
    t_lo, t_hi, visible = _sphere_tangents(centers_cam, radii_m, intrinsics)
    # Pixel u's centre ray has x_n = (u + 0.5 - cx) / fx; row v's has y_n = (cy - v - 0.5) / fy.
    i = intrinsics
    extents = np.empty((t_lo.shape[0], 4))
    extents[:, 0] = t_lo[:, 0] * i.fx_px + i.cx_px - 0.5
    extents[:, 1] = t_hi[:, 0] * i.fx_px + i.cx_px - 0.5
    extents[:, 2] = i.cy_px - 0.5 - t_hi[:, 1] * i.fy_px
    extents[:, 3] = i.cy_px - 0.5 - t_lo[:, 1] * i.fy_px
    return extents, np.asarray(visible.all(axis=1), dtype=bool)


def _round_extents(
    extents: FloatArray, intrinsics: CameraIntrinsics, inflate_px: int | npt.ArrayLike
) -> npt.NDArray[np.int64]:
    """Inclusive integer pixel bounds (u0, u1, v0, v1) (K, 4) of extents, clipped to the image.

    ``inflate_px`` may be one margin per row, shape (K,).
    """
    w, h = intrinsics.width_px, intrinsics.height_px
    pad = np.asarray(inflate_px).reshape(-1, 1)
    out = np.empty(extents.shape)
    out[:, 0::2] = np.minimum(np.maximum(np.ceil(extents[:, 0::2]) - pad, 0), (w, h))
    out[:, 1::2] = np.minimum(np.maximum(np.floor(extents[:, 1::2]) + pad, -1), (w - 1, h - 1))
    return out.astype(np.int64)


def sphere_pixel_bounds(
    centers_cam: FloatArray, radii_m: FloatArray, intrinsics: CameraIntrinsics, inflate_px: int = 1
) -> npt.NDArray[np.int64]:
    """Pixel rectangles whose pixel-centre rays can hit the given spheres.

    The bound is exact for a pinhole camera: in the camera's xz plane the sphere is a disc of
    centre (X, Z) and radius r whose tangent rays from the origin make angles
    ``atan2(X, Z) +- asin(r / |(X, Z)|)`` with the optical axis (likewise in yz); a pixel-centre
    ray can meet the sphere only if it lies inside both angular intervals. The rectangle is then
    inflated by ``inflate_px`` to absorb rounding. A sphere around the camera gives the whole
    image; one behind it gives an empty rectangle.

    Args:
        centers_cam: Sphere centres in the camera frame (x right, y up, looking along -z) [m],
            shape (K, 3).
        radii_m: Sphere radii [m], shape (K,).
        intrinsics: Camera intrinsics.
        inflate_px: Safety margin [px].

    Returns:
        Inclusive bounds ``(u0, u1, v0, v1)`` per sphere, shape (K, 4); empty when u0 > u1 or
        v0 > v1.
    """
    extents, visible = _sphere_pixel_extents(centers_cam, radii_m, intrinsics)
    bounds = _round_extents(extents, intrinsics, inflate_px)
    bounds[~visible] = (1, 0, 1, 0)
    return bounds


def geom_pixel_rects(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    geom_ids: Sequence[int] | npt.ArrayLike,
    camera_pos_m: FloatArray,
    camera_rot: FloatArray,
    intrinsics: CameraIntrinsics,
    inflate_px: int | npt.ArrayLike = 1,
) -> npt.NDArray[np.int64]:
    """Conservative pixel rectangle of each geom, inclusive ``(u0, u1, v0, v1)``, shape (K, 4).

    :func:`geom_pixel_rects_reference` (see there) with its element-wise arithmetic in kernels
    around the numpy transcendental functions: the same rectangles, bit for bit.
    """
    ids = np.asarray(geom_ids, dtype=np.int64).reshape(-1)
    k = ids.size
    if k == 0:
        return np.empty((0, 4), dtype=np.int64)
    pad = np.broadcast_to(np.asarray(inflate_px, dtype=np.float64), (k,))
    return _geom_rects(
        model,
        data,
        ids,
        np.asarray(camera_pos_m, dtype=np.float64),
        np.asarray(camera_rot, dtype=np.float64),
        model.geom_type == int(mujoco.mjtGeom.mjGEOM_CAPSULE),
        _camera_row(intrinsics),
        np.ascontiguousarray(pad),
    )


def _camera_row(intrinsics: CameraIntrinsics) -> FloatArray:
    """(fx, fy, cx, cy, width, height) [px], the intrinsics as ``rect_kernels`` take them."""
    i = intrinsics
    return np.array([i.fx_px, i.fy_px, i.cx_px, i.cy_px, i.width_px, i.height_px], dtype=np.float64)


def _geom_rects(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    ids: IntArray,
    camera_pos_m: FloatArray,
    camera_rot: FloatArray,
    is_capsule: npt.NDArray[np.bool_],
    camera: FloatArray,
    pad_px: FloatArray,
) -> npt.NDArray[np.int64]:
    """:func:`geom_pixel_rects` of k >= 1 geoms with its constants prepared: the capsule flag
    per geom id, :func:`_camera_row` and the inflation per geom (k,) float64.

    :func:`_sphere_tangents` with its element-wise steps compiled: numpy's hypot, arctan2,
    arcsin and tan see arrays of the same shapes and layouts as there.
    """
    centers, radii = rect_kernels.bounding_spheres(
        data.geom_xpos,
        data.geom_xmat,
        ids,
        camera_pos_m,
        camera_rot,
        model.geom_size,
        model.geom_rbound,
        is_capsule,
    )
    fwd = -centers[:, 2:3]
    lateral = centers[:, :2]
    d = np.hypot(lateral, fwd)
    alpha = np.arctan2(lateral, fwd)
    beta = np.arcsin(rect_kernels.arcsin_argument(d, radii))
    lo, hi, visible = rect_kernels.tangent_angles(d, alpha, beta, radii)
    return rect_kernels.rects_from_tan(np.tan(lo), np.tan(hi), visible, camera, pad_px)


def geom_pixel_rects_reference(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    geom_ids: Sequence[int] | npt.ArrayLike,
    camera_pos_m: FloatArray,
    camera_rot: FloatArray,
    intrinsics: CameraIntrinsics,
    inflate_px: int | npt.ArrayLike = 1,
) -> npt.NDArray[np.int64]:
    """Conservative pixel rectangle of each geom, inclusive ``(u0, u1, v0, v1)``, shape (K, 4).

    Each geom is bounded by its bounding sphere (``model.geom_rbound`` about ``data.geom_xpos``),
    projected with :func:`sphere_pixel_bounds`. A capsule lying wholly in front of the camera is
    bounded more tightly by the bounding box of its two end-cap spheres' extents: the ray slopes
    x/z and y/z are quasi-linear there, so their extremes over the (convex) capsule are attained at
    extreme points, which all lie on the end caps. A geom that cannot be seen gets an empty
    rectangle (u0 > u1). ``inflate_px`` may be one margin per geom, shape (K,). Each row is
    computed on its own (element-wise, no BLAS), so a geom's rectangle does not depend on which
    other geoms are asked for in the same call.
    """
    ids = np.asarray(geom_ids, dtype=np.int64).reshape(-1)
    k = ids.size
    if k == 0:
        return np.empty((0, 4), dtype=np.int64)
    pos_cam = _rows_times(data.geom_xpos[ids] - camera_pos_m, camera_rot)  # (k, 3)
    axis_cam = _rows_times(data.geom_xmat[ids][:, 2::3], camera_rot)  # capsule axes (z columns)
    half_len = model.geom_size[ids, 1]
    cap_radius = model.geom_size[ids, 0]
    ends = np.stack(
        [pos_cam + half_len[:, None] * axis_cam, pos_cam - half_len[:, None] * axis_cam], axis=1
    )  # (k, 2, 3)
    use_caps = (model.geom_type[ids] == int(mujoco.mjtGeom.mjGEOM_CAPSULE)) & np.all(
        -ends[:, :, 2] - cap_radius[:, None] > 1e-6, axis=1
    )
    # Two spheres per geom: the end caps of a capsule in front, else the bounding sphere twice.
    centers = np.where(use_caps[:, None, None], ends, pos_cam[:, None, :]).reshape(2 * k, 3)
    radii = np.repeat(np.where(use_caps, cap_radius, model.geom_rbound[ids]), 2)
    extents, visible = _sphere_pixel_extents(centers, radii, intrinsics)
    extents = extents.reshape(k, 2, 4)
    box = np.stack(
        [
            extents[:, :, 0].min(axis=1),
            extents[:, :, 1].max(axis=1),
            extents[:, :, 2].min(axis=1),
            extents[:, :, 3].max(axis=1),
        ],
        axis=1,
    )
    pad = np.broadcast_to(np.asarray(inflate_px), (k,))
    bounds = _round_extents(box, intrinsics, pad)
    # A sphere behind the camera is invisible (capsules only use end caps when in front).
    bounds[~visible.reshape(k, 2).all(axis=1)] = (1, 0, 1, 0)
    return bounds


def _rows_times(vectors: FloatArray, rot: FloatArray) -> FloatArray:
    """``vectors @ rot`` for (k, 3) rows, element-wise so every row rounds the same way."""
    v = np.asarray(vectors, dtype=np.float64)
    return v[:, 0:1] * rot[0] + v[:, 1:2] * rot[1] + v[:, 2:3] * rot[2]


def geom_pixel_mask(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    geom_ids: Sequence[int] | npt.ArrayLike,
    camera_pos_m: FloatArray,
    camera_rot: FloatArray,
    intrinsics: CameraIntrinsics,
    inflate_px: int = 1,
) -> npt.NDArray[np.bool_]:
    """Conservative mask of the pixels whose rays can hit any of ``geom_ids``, shape (H, W).

    The union of the rectangles of :func:`geom_pixel_rects`.
    """
    mask = np.zeros((intrinsics.height_px, intrinsics.width_px), dtype=bool)
    rects = geom_pixel_rects(
        model, data, geom_ids, camera_pos_m, camera_rot, intrinsics, inflate_px
    )
    for u0, u1, v0, v1 in rects:
        if u0 <= u1 and v0 <= v1:
            mask[v0 : v1 + 1, u0 : u1 + 1] = True
    return mask


def _make_frame(
    intrinsics: CameraIntrinsics,
    t_s: float,
    pos: FloatArray,
    rot: FloatArray,
    dist: FloatArray,
    geom: npt.NDArray[np.int32],
    rng: np.random.Generator | None,
    faults: SensorFaults,
    latency_s: float,
    human_only: bool,
) -> DepthFrame:
    """Frame from per-pixel ray distances (H * W,) in pixel order (-1 or NaN = no hit)."""
    dist[dist < 0.0] = np.nan
    depth = _apply_faults(dist, intrinsics, rng, faults)
    geom[~np.isfinite(depth)] = -1
    return _assemble_frame(intrinsics, t_s, pos, rot, depth, geom, latency_s, human_only)


def _assemble_frame(
    intrinsics: CameraIntrinsics,
    t_s: float,
    pos: FloatArray,
    rot: FloatArray,
    depth: npt.NDArray[np.floating],
    geom: npt.NDArray[np.int32],
    latency_s: float,
    human_only: bool,
) -> DepthFrame:
    """A frame from per-pixel depth and geom ids in pixel order, shape (H * W,)."""
    shape = (intrinsics.height_px, intrinsics.width_px)
    return DepthFrame(
        t_capture_s=t_s,
        depth_m=depth.astype(np.float32, copy=False).reshape(shape),
        geom_id=geom.reshape(shape),
        camera_pos_m=pos,
        camera_rot=rot,
        dropped=False,
        latency_s=latency_s,
        intrinsics=intrinsics,
        human_only=human_only,
    )


class RayCastDepthCamera:
    """Depth camera by ``mj_multiRay``, one ray per pixel, over the collision geometry.

    Static-geometry cache (``cache_static=True``, the default): geoms welded to the world (floor,
    obstacles, the robot base) never move, so their per-pixel hits are cast once (per camera pose
    and static-geom pose) and kept. Each frame then casts, with every geom group, only the pixels
    whose rays can meet a moving geom (human, robot links; their bounding spheres projected
    conservatively by :func:`geom_pixel_mask`); elsewhere only static geoms can be hit and the
    cached hit is used. The result is bit-identical to casting every pixel (``cache_static=False``;
    checked in the tests), at a fraction of the cost. The cache is disabled automatically when a
    moving geom is a plane (unbounded).

    Human-only capture (:meth:`capture_human_points`, default ``method="analytic"``) uses the same
    cache (its first frame casts it, like the first :meth:`capture`): on the human-mask pixels the
    static hits are read from it, the moving primitives (the human's capsules) are intersected
    in numpy and only rays that can meet a moving non-primitive geom (the robot links' collision
    meshes) in front of that are cast. Without the cache every primitive, the floor included, is
    intersected analytically.

    Args:
        model: Compiled model.
        camera_id: Id of the MuJoCo camera (its body must hold no geoms that should be seen:
            the camera body is excluded from the ray test).
        intrinsics: Resolution, field of view and range limits (the model's ``fovy`` is ignored).
        geomgroup: Six 0/1 flags of the geom groups the rays test; default world + human + robot
            collision.
        n_threads: Threads a frame is split over (the calling thread is one of them).
        cache_static: Reuse the static geoms' hits between frames (see above).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera_id: int,
        intrinsics: CameraIntrinsics | None = None,
        geomgroup: Sequence[int] = COLLISION_GEOMGROUP,
        n_threads: int = 2,
        cache_static: bool = True,
    ) -> None:
        if not 0 <= camera_id < model.ncam:
            raise ScenarioError(f"camera_id = {camera_id}: model has {model.ncam} cameras")
        self.model = model
        self.camera_id = int(camera_id)
        self.intrinsics = intrinsics or CameraIntrinsics()
        self.n_threads = int(n_threads)
        self._rays_cam = pixel_rays_camera(self.intrinsics)
        camera_body = int(model.cam_bodyid[camera_id])
        self._caster = RayCaster(
            model, geomgroup, camera_body, max_ray_length_m(self.intrinsics), self.n_threads
        )
        n_px = self.intrinsics.n_pixels
        # Full frame: pixels dealt to threads interleaved; rays stored in that order.
        self._full_order, self._full_chunks = interleave_chunks(
            np.arange(n_px, dtype=np.int64), self.n_threads
        )
        # World-frame rays, recomputed only when the camera rotates (a mounted camera: once).
        # Every capture indexes these same arrays, so a pixel's ray is bit-identical in all.
        self._rot_key: bytes | None = None
        self._vec_pixel = np.empty((0, 3))
        self._vec_full = np.empty((0, 3))
        # Geoms the rays can see, split into static (welded to the world) and moving ones.
        group_on = self._caster.geomgroup[np.clip(model.geom_group, 0, mujoco.mjNGROUP - 1)] > 0
        seen = group_on & (model.geom_bodyid != camera_body)
        static = model.body_weldid[model.geom_bodyid] == 0
        self._static_geoms = np.flatnonzero(seen & static)
        self._moving_geoms = np.flatnonzero(seen & ~static)
        unbounded = np.isin(
            model.geom_type[self._moving_geoms],
            [int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_HFIELD)],
        )
        self.cache_static = bool(cache_static and not unbounded.any())
        self._static_key: bytes | None = None
        self._static_dist = np.empty(0)
        self._static_geom = np.empty(0, dtype=np.int32)
        self._static_data = mujoco.MjData(model) if self.cache_static else None
        # Analytic human-only capture: moving primitives in numpy, the other moving geoms by
        # mj_multiRay, on top of the cached static hits (everything per frame without the cache).
        self._primitives = PrimitiveRayScene(
            model, geomgroup, camera_body, self._moving_geoms if self.cache_static else None
        )
        self._scene_ids: list[int] = self._primitives.geoms.tolist()
        self._static_base_key: bytes | None = None
        self._static_base: tuple[FloatArray, npt.NDArray[np.int32]] | None = None
        i = self.intrinsics
        self._grid = pixel_grid(i.width_px, i.height_px, i.fx_px, i.fy_px, i.cx_px, i.cy_px)
        self._project = functools.partial(sphere_pixel_bounds, intrinsics=i, inflate_px=1)
        self._fallback_casters: dict[tuple[int, ...], RayCaster] = {}
        # Per-frame constants of the human-only capture (see _analytic_human_hits).
        self._camera_body = camera_body
        self._fixed_camera = int(model.cam_mode[camera_id]) == int(
            mujoco.mjtCamLight.mjCAMLIGHT_FIXED
        )
        self._pose_key: bytes | None = None
        self._pose: tuple[FloatArray, FloatArray] = (np.zeros(3), np.eye(3))
        self._rot_seen: FloatArray | None = None
        self._is_capsule = np.ascontiguousarray(
            model.geom_type == int(mujoco.mjtGeom.mjGEOM_CAPSULE)
        )
        self._camera_row = _camera_row(i)
        self._grid_xy = (self._grid.x_n, self._grid.y_n)
        self._rect_ids_key: tuple[bytes, object] | None = None
        self._rect_ids = (np.empty(0, dtype=np.int64), np.empty(0))
        #: The human-only capture's compiled set-up (False: the numpy/Python reference path).
        self.fused = True

    def close(self) -> None:
        """Stop the worker threads (also done when the camera is garbage collected)."""
        self._caster.close()
        for caster in self._fallback_casters.values():
            caster.close()

    def __enter__(self) -> RayCastDepthCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def pose(self, data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """Camera origin [m] (3,) and world-from-camera rotation (3, 3) for ``data``
        (:func:`camera_pose`; read-only arrays, the same objects while the pose is unchanged)."""
        m, cid, body = self.model, self.camera_id, self._camera_body
        if self._fixed_camera:
            parts = (data.xpos[body], data.xmat[body], m.cam_pos[cid], m.cam_quat[cid])
        else:
            parts = (data.cam_xpos[cid], data.cam_xmat[cid])  # type: ignore[assignment]
        key = b"".join([a.tobytes() for a in parts])
        if key != self._pose_key:
            pos, rot = camera_pose(m, data, cid)
            pos.flags.writeable = False
            rot.flags.writeable = False
            self._pose, self._pose_key = (pos, rot), key
        return self._pose

    def _world_rays(self, rot: FloatArray) -> None:
        if rot is self._rot_seen:
            return
        key = rot.tobytes()
        self._rot_seen = rot
        if key != self._rot_key:
            self._vec_pixel = world_rays(self._rays_cam, rot)
            self._vec_full = self._vec_pixel[self._full_order]
            self._rot_key = key

    def _cast_all(
        self, data: mujoco.MjData, pos: FloatArray
    ) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        """Every pixel's ray; distance and geom (H * W,) in pixel order."""
        dist_i, geom_i = self._caster.cast(data, pos, self._vec_full, self._full_chunks)
        dist = np.empty_like(dist_i)
        geom = np.empty_like(geom_i)
        dist[self._full_order] = dist_i
        geom[self._full_order] = geom_i
        return dist, geom

    def _cast_into(
        self,
        data: mujoco.MjData,
        pos: FloatArray,
        pixel_mask: npt.NDArray[np.bool_],
        dist: FloatArray,
        geom: npt.NDArray[np.int32],
    ) -> None:
        """Cast the pixels of ``pixel_mask`` (H, W), writing into ``dist``/``geom`` (H * W,)."""
        pixels, chunks = interleave_chunks(np.flatnonzero(pixel_mask.reshape(-1)), self.n_threads)
        dist_i, geom_i = self._caster.cast(data, pos, self._vec_pixel[pixels], chunks)
        dist[pixels] = dist_i
        geom[pixels] = geom_i

    def _static_hits(
        self, data: mujoco.MjData, pos: FloatArray, rot: FloatArray
    ) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        """Per-pixel hits of the static geoms alone, cast again only when their pose changed."""
        key = b"".join(
            a.tobytes()
            for a in (
                pos,
                rot,
                data.geom_xpos[self._static_geoms],
                data.geom_xmat[self._static_geoms],
            )
        )
        if key != self._static_key:
            sd = self._static_data
            assert sd is not None
            for name in _POSE_FIELDS:
                getattr(sd, name)[:] = getattr(data, name)
            # Park the moving geoms 1e6 m behind the camera: no pixel ray can reach them.
            sd.geom_xpos[self._moving_geoms] = pos + 1e6 * rot[:, 2]
            self._static_dist, self._static_geom = self._cast_all(sd, pos)
            self._static_key = key
        return self._static_dist, self._static_geom

    def capture(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator | None = None,
        faults: SensorFaults = NO_FAULTS,
    ) -> DepthFrame:
        """Image the state in ``data`` (after ``mj_kinematics``): every pixel.

        Args:
            data: State to image; ``geom_xpos``/``geom_xmat`` and body poses must be current.
            rng: Source of all random draws; required when ``faults`` has any fault enabled.
            faults: Sensor faults to apply.

        Returns:
            The frame; on a dropped frame no ray is cast and the depth is all NaN.
        """
        dropped, jitter = _frame_faults(rng, faults)
        pos, rot = self.pose(data)
        t_s = float(data.time)
        if dropped:
            return _empty_frame(self.intrinsics, t_s, pos, rot, True, jitter, False)
        self._world_rays(rot)
        if self.cache_static:
            static_dist, static_geom = self._static_hits(data, pos, rot)
            dist, geom = static_dist.copy(), static_geom.copy()
            moving = geom_pixel_mask(
                self.model, data, self._moving_geoms, pos, rot, self.intrinsics
            )
            self._cast_into(data, pos, moving, dist, geom)
        else:
            dist, geom = self._cast_all(data, pos)
        return _make_frame(self.intrinsics, t_s, pos, rot, dist, geom, rng, faults, jitter, False)

    def human_mask(
        self,
        data: mujoco.MjData,
        human_geom_ids: Sequence[int] | npt.ArrayLike,
        inflate_px: int = 1,
    ) -> npt.NDArray[np.bool_]:
        """Conservative (H, W) mask of the pixels whose rays can hit a human geom."""
        pos, rot = self.pose(data)
        return geom_pixel_mask(
            self.model, data, human_geom_ids, pos, rot, self.intrinsics, inflate_px
        )

    def capture_human_points(
        self,
        data: mujoco.MjData,
        human_geom_ids: Sequence[int] | npt.ArrayLike,
        rng: np.random.Generator | None = None,
        faults: SensorFaults = NO_FAULTS,
        inflate_px: int = 1,
        method: str = "analytic",
    ) -> DepthFrame:
        """Like :meth:`capture`, computing only the rays of pixels that can see a human geom.

        The human geoms' bounding spheres are projected into the image (:func:`geom_pixel_mask`,
        inflated by ``inflate_px``) and only those pixels get a ray. The rays still test every
        geom group of the camera (world + human + robot collision), because the robot or an
        obstacle can occlude the human: on the masked pixels depth and geom id are those of
        :meth:`capture` without noise, so the human points equal the full frame's. Pixels outside
        the mask are NaN / -1 and the frame has ``human_only=True``.

        Methods (:meth:`human_hits`): ``"raycast"`` casts every masked pixel with
        ``mj_multiRay``; ``"analytic"`` (default, ~5x faster) intersects the primitives (floor,
        boxes, capsules) in numpy and casts with ``mj_multiRay`` only the masked rays that can
        meet another geom (the robot's meshes). Both give the same hits (to ~1e-15 m, equal geom
        ids; a ray grazing a surface to within ~1e-9 m may go either way), hence the same float32
        frame, and the faults draw the same random numbers in the same order: with one seed the
        two methods return identical frames.
        """
        if method == "analytic":
            return self.capture_human_frame(data, human_geom_ids, rng, faults, inflate_px)[0]
        if method not in HUMAN_CAPTURE_METHODS:
            raise ScenarioError(
                f"capture method {method!r}: allowed {', '.join(HUMAN_CAPTURE_METHODS)}"
            )
        dropped, jitter = _frame_faults(rng, faults)
        pos, rot = self.pose(data)
        t_s = float(data.time)
        if dropped:
            return _empty_frame(self.intrinsics, t_s, pos, rot, True, jitter, True)
        self._world_rays(rot)
        if method == "raycast":
            mask = geom_pixel_mask(
                self.model, data, human_geom_ids, pos, rot, self.intrinsics, inflate_px
            )
            n_px = self.intrinsics.n_pixels
            dist = np.full(n_px, np.nan)
            geom = np.full(n_px, -1, dtype=np.int32)
            self._cast_into(data, pos, mask, dist, geom)
            return _make_frame(
                self.intrinsics, t_s, pos, rot, dist, geom, rng, faults, jitter, True
            )
        raise AssertionError("unreachable")  # "analytic" returned above

    def capture_human_frame(
        self,
        data: mujoco.MjData,
        human_geom_ids: Sequence[int] | npt.ArrayLike,
        rng: np.random.Generator | None = None,
        faults: SensorFaults = NO_FAULTS,
        inflate_px: int = 1,
    ) -> tuple[DepthFrame, PixelHits | None]:
        """:meth:`capture_human_points` (``method="analytic"``), and the frame's values on the
        mask pixels (None for a dropped frame).

        The hits carry what the frame holds there after the faults and the range gate: depth
        [m] (float64, NaN for no return) and geom id (-1 there), so a consumer of the human
        points can work on the mask pixels instead of the whole (H, W) image.
        """
        dropped, jitter = _frame_faults(rng, faults)
        pos, rot = self.pose(data)
        t_s = float(data.time)
        if dropped:
            return _empty_frame(self.intrinsics, t_s, pos, rot, True, jitter, True), None
        self._world_rays(rot)
        hits = self._analytic_human_hits(data, pos, rot, human_geom_ids, inflate_px)
        return _frame_from_hits(self.intrinsics, t_s, pos, rot, hits, rng, faults, jitter)

    def human_hits(
        self,
        data: mujoco.MjData,
        human_geom_ids: Sequence[int] | npt.ArrayLike,
        inflate_px: int = 1,
        method: str = "analytic",
    ) -> PixelHits:
        """Noiseless float64 hits of the pixels of :meth:`human_mask` (no faults, no range gate).

        What :meth:`capture_human_points` images; see there for ``method``.
        """
        if method not in HUMAN_CAPTURE_METHODS:
            raise ScenarioError(
                f"capture method {method!r}: allowed {', '.join(HUMAN_CAPTURE_METHODS)}"
            )
        pos, rot = self.pose(data)
        self._world_rays(rot)
        if method == "analytic":
            return self._analytic_human_hits(data, pos, rot, human_geom_ids, inflate_px)
        mask = geom_pixel_mask(
            self.model, data, human_geom_ids, pos, rot, self.intrinsics, inflate_px
        )
        pixels = np.flatnonzero(mask.reshape(-1))
        dist, geom = self._caster.cast(data, pos, self._vec_pixel[pixels], [slice(0, pixels.size)])
        dist[dist < 0.0] = np.nan
        return PixelHits(pixels, dist, geom, int(pixels.size))

    def _analytic_human_hits(
        self,
        data: mujoco.MjData,
        pos: FloatArray,
        rot: FloatArray,
        human_geom_ids: Sequence[int] | npt.ArrayLike,
        inflate_px: int,
    ) -> PixelHits:
        """Hits of the human-mask pixels: primitives analytically, the rest by ``mj_multiRay``.

        Only the bounding box of the mask is worked on: the mask itself is the union of the
        human geoms' rectangles, so its pixels come out in ascending order.
        """
        intr = self.intrinsics
        # One projection for the mask (inflate_px) and for the scene's moving geoms (1 px).
        human = np.asarray(human_geom_ids, dtype=np.int64).reshape(-1)
        if self.fused and self._primitives.fused:
            return self._fused_human_hits(data, pos, rot, human, inflate_px)
        scene = self._primitives.geoms
        pads = np.concatenate([np.full(human.size, inflate_px), np.ones(scene.size, dtype=int)])
        bounds = geom_pixel_rects(
            self.model, data, np.concatenate([human, scene]), pos, rot, intr, pads
        )
        # Python ints from here on: the per-geom loops below index with them (numpy scalars
        # cost ~1 us per operation there).
        scene_bounds = bounds[human.size :].tolist()
        known = {g: half_open(b) for g, b in zip(self._scene_ids, scene_bounds, strict=True)}
        rects = [r for r in bounds[: human.size].tolist() if r[0] <= r[1] and r[2] <= r[3]]
        if not rects:
            return PixelHits(np.empty(0, dtype=np.int64), np.empty(0), np.empty(0, dtype=np.int32))
        box = (
            min(r[2] for r in rects),
            max(r[3] for r in rects) + 1,
            min(r[0] for r in rects),
            max(r[1] for r in rects) + 1,
        )
        in_box = np.zeros((box[1] - box[0], box[3] - box[2]), dtype=bool)
        for u0, u1, v0, v1 in rects:
            in_box[v0 - box[0] : v1 + 1 - box[0], u0 - box[2] : u1 + 1 - box[2]] = True
        base = None
        if self.cache_static:
            static_dist, static_geom = self._static_image(data, pos, rot)
            base = (
                static_dist[box[0] : box[1], box[2] : box[3]],
                static_geom[box[0] : box[1], box[2] : box[3]],
            )
        hits = self._primitives.nearest_hits(
            data, pos, rot, self._grid, box, self._project, self._caster.cutoff_m, base, known
        )
        pixels, dist, geom, cast = kernels.gather_mask(  # ascending pixels
            in_box,
            (hits.dist, hits.geom_id, hits.cast_mask),
            np.array(box, dtype=np.int64),
            intr.width_px,
        )
        if cast.size:
            self._cast_fallback(data, pos, hits.fallback_geoms, pixels[cast], cast, dist, geom)
        np.putmask(dist, np.isinf(dist), np.nan)
        return PixelHits(pixels, dist, geom, int(cast.size))

    def _fused_human_hits(
        self,
        data: mujoco.MjData,
        pos: FloatArray,
        rot: FloatArray,
        human: IntArray,
        inflate_px: int,
    ) -> PixelHits:
        """:meth:`_analytic_human_hits` with the mask, the scene's set-up and the gather in
        kernels (``scene_kernels``, ``PrimitiveRayScene.mask_hits``): the same hits."""
        key = (human.tobytes(), inflate_px)
        if key != self._rect_ids_key:
            scene = self._primitives.geoms
            ids = np.concatenate([human, scene]).astype(np.int64)
            pads = np.concatenate([np.full(human.size, inflate_px), np.ones(scene.size, dtype=int)])
            self._rect_ids = (ids, np.ascontiguousarray(pads, dtype=np.float64))
            self._rect_ids_key = key
        ids, pads = self._rect_ids
        if ids.size == 0:
            return PixelHits(np.empty(0, dtype=np.int64), np.empty(0), np.empty(0, dtype=np.int32))
        bounds = _geom_rects(
            self.model, data, ids, pos, rot, self._is_capsule, self._camera_row, pads
        )
        box, in_box = scene_kernels.mask_box(bounds, human.size)
        if box[1] == box[0]:
            return PixelHits(np.empty(0, dtype=np.int64), np.empty(0), np.empty(0, dtype=np.int32))
        base = None
        if self.cache_static:
            static_dist, static_geom = self._static_image(data, pos, rot)
            v0, v1, u0, u1 = box.tolist()
            base = (static_dist[v0:v1, u0:u1], static_geom[v0:v1, u0:u1])
        pixels, dist, geom, cast, fallback = self._primitives.mask_hits(
            data,
            pos,
            rot,
            self._grid_xy,
            box,
            self._caster.cutoff_m,
            base,
            bounds[human.size :],
            in_box,
        )
        if cast.size:
            self._cast_fallback(data, pos, fallback, pixels[cast], cast, dist, geom)
        np.putmask(dist, np.isinf(dist), np.nan)
        return PixelHits(pixels, dist, geom, int(cast.size))

    def _static_image(
        self, data: mujoco.MjData, pos: FloatArray, rot: FloatArray
    ) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        """The static geoms' hits as (H, W) images, +inf / -1 where none (cached with them)."""
        static_dist, static_geom = self._static_hits(data, pos, rot)
        if self._static_base is None or self._static_base_key != self._static_key:
            shape = (self.intrinsics.height_px, self.intrinsics.width_px)
            dist = np.where(static_dist >= 0.0, static_dist, np.inf).reshape(shape)
            geom = static_geom.reshape(shape).copy()
            for array in (dist, geom):
                array.flags.writeable = False
            self._static_base = (dist, geom)
            self._static_base_key = self._static_key
        return self._static_base

    def _cast_fallback(
        self,
        data: mujoco.MjData,
        pos: FloatArray,
        geoms: IntArray,
        pixels: IntArray,
        index: IntArray,
        dist: FloatArray,
        geom: npt.NDArray[np.int32],
    ) -> None:
        """Cast ``mj_multiRay`` over the groups of ``geoms`` for ``pixels``; keep nearer hits.

        ``dist[index]``/``geom[index]`` hold the primitives' hits of those pixels (+inf / -1 for
        none). The cutoff drops a geom whose bounding sphere lies beyond every primitive hit of
        the batch (it cannot be nearer on any of these rays); per ray the nearer hit wins, an
        exact tie the lower geom id, as within ``mj_multiRay``.
        """
        t_near, g_near = dist[index], geom[index]
        cutoff = self._caster.cutoff_m
        if np.all(np.isfinite(t_near)):
            length = np.sqrt(self._grid.dd.reshape(-1)[pixels])  # |ray| per unit distance
            cutoff = min(cutoff, float((t_near * length).max()) * (1.0 + 1e-9) + 1e-9)
        groups = np.zeros(mujoco.mjNGROUP, dtype=int)
        groups[np.clip(self.model.geom_group[geoms], 0, mujoco.mjNGROUP - 1)] = 1
        caster = self._fallback_caster(tuple(groups.tolist()))
        n_chunks = self.n_threads if pixels.size >= _MIN_THREADED_RAYS else 1
        order, chunks = interleave_chunks(np.arange(pixels.size), n_chunks)
        d_cast, g_cast = caster.cast(data, pos, self._vec_pixel[pixels[order]], chunks, cutoff)
        d_r = np.empty_like(d_cast)
        g_r = np.empty_like(g_cast)
        d_r[order], g_r[order] = d_cast, g_cast
        nearer = (d_r >= 0.0) & ((d_r < t_near) | ((d_r == t_near) & (g_r < g_near)))
        dist[index[nearer]] = d_r[nearer]
        geom[index[nearer]] = g_r[nearer]

    def _fallback_caster(self, geomgroup: tuple[int, ...]) -> RayCaster:
        caster = self._fallback_casters.get(geomgroup)
        if caster is None:
            caster = RayCaster(
                self.model,
                geomgroup,
                self._caster.body_exclude,
                self._caster.cutoff_m,
                self.n_threads,
            )
            self._fallback_casters[geomgroup] = caster
        return caster


def _frame_from_hits(
    intrinsics: CameraIntrinsics,
    t_s: float,
    pos: FloatArray,
    rot: FloatArray,
    hits: PixelHits,
    rng: np.random.Generator | None,
    faults: SensorFaults,
    latency_s: float,
) -> tuple[DepthFrame, PixelHits]:
    """Human-only frame from the hits of some pixels (NaN / -1 elsewhere), and those pixels'
    final values (faults and range gate applied, as
    :meth:`RayCastDepthCamera.capture_human_frame` returns them).

    The faults see the hit pixels in ascending pixel order, as :func:`_make_frame` sees the
    non-NaN pixels of a full-size array, so they draw the same numbers for the same pixels.
    Without depth noise and dropout no fault work is done (``_apply_faults`` would draw
    nothing): the range gate and the labels in one kernel; the frame's (H, W) arrays are filled
    when first read (:meth:`DepthFrame.from_pixels`).
    """
    depth = hits.dist_m
    per_pixel = faults.depth_noise_std_at_1m_m > 0.0 or faults.pixel_dropout_prob > 0.0
    if rng is not None and per_pixel:  # else _apply_faults would draw nothing
        depth = _apply_faults(depth.copy(), intrinsics, rng, faults)
    depth_c, geom_c = kernels.range_gate(
        depth, hits.geom_id, intrinsics.min_range_m, intrinsics.max_range_m
    )
    final = PixelHits(hits.pixel_index, depth_c, geom_c, hits.n_cast)
    return DepthFrame.from_pixels(intrinsics, t_s, pos, rot, final, latency_s), final


def _frame_from_hits_reference(
    intrinsics: CameraIntrinsics,
    t_s: float,
    pos: FloatArray,
    rot: FloatArray,
    hits: PixelHits,
    rng: np.random.Generator | None,
    faults: SensorFaults,
    latency_s: float,
) -> tuple[DepthFrame, PixelHits]:
    """:func:`_frame_from_hits` as numpy calls and an eager full-size frame (the tests'
    reference): the same frame, hits and random draws."""
    depth_c = _apply_faults(hits.dist_m.copy(), intrinsics, rng, faults)
    geom_c = hits.geom_id.copy()
    depth, geom = kernels.scatter_frame(intrinsics.n_pixels, hits.pixel_index, depth_c, geom_c)
    frame = _assemble_frame(intrinsics, t_s, pos, rot, depth, geom, latency_s, True)
    return frame, PixelHits(hits.pixel_index, depth_c, geom_c, hits.n_cast)


class GLDepthCamera:
    """Optional OpenGL depth backend (``mujoco.Renderer``), same output as the ray caster.

    Only constructed when ``MUJOCO_GL`` is ``egl`` or ``osmesa`` and a context can be made;
    otherwise :class:`~safety_sim.errors.ResourceError`. Only the geom groups in ``geomgroup`` are
    drawn. ``mujoco.Renderer`` already converts the (reversed-z) OpenGL depth buffer into metric
    depth along the optical axis; pixels at the far clipping plane are reported as no return.
    The model copy used for drawing gets the camera's intrinsics (``cam_sensorsize`` /
    ``cam_intrinsic``) so that fx != fy is honoured. ``geom_id`` comes from a second
    (segmentation) pass when ``with_geom_id`` is set, else it is -1 everywhere.

    Unlike the ray caster this backend reads ``data.cam_xpos``/``cam_xmat``: call it after
    ``mj_forward`` (or ``mj_kinematics`` + ``mj_camlight``). With EGL on llvmpipe it agrees with
    the ray caster to < 1 um median (float32 depth buffer) and a few mm at silhouette pixels.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera_id: int,
        intrinsics: CameraIntrinsics | None = None,
        geomgroup: Sequence[int] = COLLISION_GEOMGROUP,
        with_geom_id: bool = True,
    ) -> None:
        backend = os.environ.get("MUJOCO_GL", "").lower()
        if backend not in ("egl", "osmesa"):
            raise ResourceError(
                f"GLDepthCamera needs MUJOCO_GL=egl or osmesa (got {backend or 'unset'!r})"
            )
        self.intrinsics = intrinsics or CameraIntrinsics()
        self.camera_id = int(camera_id)
        self.with_geom_id = with_geom_id
        self.model = model
        gl_model = model.__copy__()
        i = self.intrinsics
        pitch = 1e-5  # [m/px], any value: only ratios matter
        gl_model.cam_sensorsize[camera_id] = (i.width_px * pitch, i.height_px * pitch)
        gl_model.cam_intrinsic[camera_id] = (i.fx_px * pitch, i.fy_px * pitch, 0.0, 0.0)
        gl_model.cam_resolution[camera_id] = (i.width_px, i.height_px)
        gl_model.vis.global_.offwidth = max(gl_model.vis.global_.offwidth, i.width_px)
        gl_model.vis.global_.offheight = max(gl_model.vis.global_.offheight, i.height_px)
        self._gl_model = gl_model
        try:
            self._renderer = mujoco.Renderer(gl_model, i.height_px, i.width_px)
        except Exception as err:  # no GL libraries, no display, ...
            raise ResourceError(
                f"cannot create an OpenGL context ({type(err).__name__}: {err})"
            ) from err
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = [1 if g else 0 for g in geomgroup]
        self._far_m = float(gl_model.vis.map.zfar * gl_model.stat.extent)

    def close(self) -> None:
        """Free the OpenGL context."""
        self._renderer.close()

    def capture(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator | None = None,
        faults: SensorFaults = NO_FAULTS,
    ) -> DepthFrame:
        """Render the state in ``data`` (after ``mj_forward``), else as the ray-cast ``capture``."""
        dropped, jitter = _frame_faults(rng, faults)
        pos, rot = camera_pose(self.model, data, self.camera_id)
        if dropped:
            return _empty_frame(self.intrinsics, float(data.time), pos, rot, True, jitter, False)
        r = self._renderer
        r.update_scene(data, camera=self.camera_id, scene_option=self._option)
        r.enable_depth_rendering()
        depth = r.render().astype(np.float64).reshape(-1)
        r.disable_depth_rendering()
        depth[depth >= 0.999 * self._far_m] = np.nan
        geom = np.full(depth.shape, -1, dtype=np.int32)
        if self.with_geom_id:
            r.enable_segmentation_rendering()
            seg = r.render().reshape(-1, 2)
            r.disable_segmentation_rendering()
            is_geom = seg[:, 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            geom[is_geom] = seg[is_geom, 0]
        depth = _apply_faults(depth, self.intrinsics, rng, faults)
        geom[~np.isfinite(depth)] = -1
        shape = (self.intrinsics.height_px, self.intrinsics.width_px)
        return DepthFrame(
            t_capture_s=float(data.time),
            depth_m=depth.astype(np.float32).reshape(shape),
            geom_id=geom.reshape(shape),
            camera_pos_m=pos,
            camera_rot=rot,
            dropped=False,
            latency_s=jitter,
            intrinsics=self.intrinsics,
        )


def _median_ms(fns: dict[str, Callable[[], object]], n_frames: int) -> dict[str, float]:
    """Median wall time [ms] of each function, timed round robin (frame k of every variant
    back to back) so that a change of machine load affects all variants alike."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(n_frames):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: statistics.median(t) for name, t in times.items()}


def benchmark_capture(
    n_frames: int = 20,
    n_threads: Sequence[int] = (1, 2),
    intrinsics: CameraIntrinsics | None = None,
    human_xy_m: Sequence[tuple[float, float]] = ((1.5, 0.0), (0.9, 0.2)),
) -> dict[str, dict[str, float]]:
    """Median per-frame cost [ms] of full-frame and human-only capture on the real cell.

    For each human position (the robot at its zero configuration, no faults): the full frame
    with the static-geometry cache (warm, the steady state of a mounted camera) and without it
    (every pixel cast every frame), and the human-only capture by both methods
    (:meth:`RayCastDepthCamera.capture_human_points`), all timed round robin in one run.

    Args:
        n_frames: Frames timed per variant.
        n_threads: Thread counts to time.
        intrinsics: Camera intrinsics; default Kinect v2 (512 x 424).
        human_xy_m: Where the human's root stands [m], one entry per scene.

    Returns:
        Per position, keyed ``"x,y"`` (e.g. ``"1.5,0"``): for each thread count n
        ``"full_<n>t_ms"`` (static cache), ``"full_nocache_<n>t_ms"``, ``"human_raycast_<n>t_ms"``,
        ``"human_analytic_<n>t_ms"``; plus ``"human_pixel_fraction"`` (share of the image in the
        human mask), ``"cast_fraction"`` (share of the masked pixels the analytic method still
        ray casts), ``"moving_pixel_fraction"`` (share cast by the cached full capture),
        ``"width_px"`` and ``"height_px"``. :func:`format_benchmark` prints it as a table.
    """
    from safety_sim.scene import build_scene  # the cell needs Menagerie; import on demand

    scene = build_scene()
    model, index = scene.model, scene.index
    intr = intrinsics or CameraIntrinsics()
    humans = index.human_geoms
    root = index.human_mocap["human_root"]
    results: dict[str, dict[str, float]] = {}
    cameras = {
        (n, cache): RayCastDepthCamera(model, index.camera, intr, n_threads=n, cache_static=cache)
        for n in n_threads
        for cache in (True, False)
    }
    try:
        for x, y in human_xy_m:
            data = mujoco.MjData(model)
            delta = np.array([x, y, 0.0]) - data.mocap_pos[root]
            delta[2] = 0.0
            data.mocap_pos[:] = data.mocap_pos + delta  # every human segment moves with the root
            mujoco.mj_kinematics(model, data)
            res: dict[str, float] = {"width_px": intr.width_px, "height_px": intr.height_px}
            fns: dict[str, Callable[[], object]] = {}
            for n in n_threads:
                cam, cam_nc = cameras[(n, True)], cameras[(n, False)]
                fns[f"full_{n}t_ms"] = functools.partial(cam.capture, data)
                fns[f"full_nocache_{n}t_ms"] = functools.partial(cam_nc.capture, data)
                for method in ("raycast", "analytic"):
                    fns[f"human_{method}_{n}t_ms"] = functools.partial(
                        cam.capture_human_points, data, humans, method=method
                    )
            for fn in fns.values():
                fn()  # warm-up: fills the static caches
            res.update(_median_ms(fns, n_frames))
            cam = cameras[(n_threads[0], True)]
            hits = cam.human_hits(data, humans)
            res["human_pixel_fraction"] = hits.pixel_index.size / intr.n_pixels
            res["cast_fraction"] = hits.n_cast / max(hits.pixel_index.size, 1)
            pos, rot = cam.pose(data)
            res["moving_pixel_fraction"] = float(
                geom_pixel_mask(model, data, cam._moving_geoms, pos, rot, intr).mean()
            )
            results[f"{x:g},{y:g}"] = res
    finally:
        for camera in cameras.values():
            camera.close()
    return results


def format_benchmark(results: dict[str, dict[str, float]]) -> str:
    """:func:`benchmark_capture`'s result as a text table, one column per human position."""
    positions = list(results)
    rows = [k for k in results[positions[0]] if k not in ("width_px", "height_px")]
    first = results[positions[0]]
    head = f"{int(first['width_px'])}x{int(first['height_px'])}"
    lines = [f"{head:<24}" + "".join(f"{'human at ' + p:>18}" for p in positions)]
    for key in rows:
        lines.append(f"{key:<24}" + "".join(f"{results[p][key]:>18.3f}" for p in positions))
    return "\n".join(lines)
