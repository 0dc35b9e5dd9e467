"""Depth frame -> world point cloud, and the two ways of finding the human's points in it.

* Idealised tracker (:func:`human_points`): the points whose ray first hit a human geom (the
  ray caster's labels); a perfect segmentation.
* Realistic pipeline (:func:`classify_human`): background subtraction against an empty-scene
  depth image (:class:`BackgroundSubtractor`) followed by a robot self-filter
  (:class:`RobotSelfFilter`) that removes the foreground pixels explained by the robot at its
  current, known joint state. The self-filter ray-casts the robot's collision geometry alone, only
  for the foreground pixels and along the very rays of the frame, and drops a pixel when its
  measured depth is not nearer than the robot's surface by more than a margin; like the depth-image
  self-filters used on real robots (which render the robot model from the joint state), this
  costs a few ms and needs no per-point distance query. :func:`score_classification` compares the
  result with the idealised labels.

All points are in the world frame, which is the robot base frame in this cell.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from safety_sim.errors import ScenarioError
from safety_sim.sensing.depth_camera import (
    NO_FAULTS,
    ROBOT_COLLISION_GEOMGROUP,
    CameraIntrinsics,
    DepthFrame,
    RayCaster,
    SensorFaults,
    interleave_chunks,
    max_ray_length_m,
    pixel_rays_camera,
    world_rays,
)

FloatArray = npt.NDArray[np.float64]
BoolImage = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class PointCloud:
    """Points of one depth frame.

    Attributes:
        points_m: Points in the world (= robot base) frame [m], shape (N, 3) float64.
        geom_id: Geom hit by each point's ray, shape (N,) int32 (simulation label).
        pixel_index: Flat pixel index ``v * W + u`` of each point, shape (N,) int64.
    """

    points_m: FloatArray
    geom_id: npt.NDArray[np.int32]
    pixel_index: npt.NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.pixel_index.shape[0])


def deproject(
    frame: DepthFrame,
    intrinsics: CameraIntrinsics | None = None,
    pixel_mask: BoolImage | None = None,
) -> PointCloud:
    """Back-project the valid pixels of a frame to world points (vectorised).

    Args:
        frame: Depth frame (depth along the optical axis).
        intrinsics: Intrinsics of the frame; default ``frame.intrinsics`` (must match it).
        pixel_mask: Optional (H, W) selection; only pixels that are also valid are returned.

    Returns:
        The point cloud of the pixels with a finite depth.
    """
    intr = intrinsics or frame.intrinsics
    shape = (intr.height_px, intr.width_px)
    if frame.depth_m.shape != shape:
        raise ScenarioError(
            f"frame of shape {frame.depth_m.shape} deprojected with {shape} intrinsics"
        )
    depth = frame.depth_m.reshape(-1)
    valid = np.isfinite(depth)
    if pixel_mask is not None:
        valid &= pixel_mask.reshape(-1)
    pix = np.flatnonzero(valid)
    z = depth[pix].astype(np.float64)
    p_cam = pixel_rays_camera(intr)[pix] * z[:, None]
    points = p_cam @ frame.camera_rot.T + frame.camera_pos_m
    return PointCloud(
        points_m=points,
        geom_id=frame.geom_id.reshape(-1)[pix].astype(np.int32),
        pixel_index=pix.astype(np.int64),
    )


def human_label_mask(frame: DepthFrame, human_geom_ids: Sequence[int] | npt.ArrayLike) -> BoolImage:
    """Idealised labels, (H, W): valid pixels whose ray first hit a human geom."""
    return np.isin(frame.geom_id, np.asarray(human_geom_ids)) & np.isfinite(frame.depth_m)


def human_points(cloud: PointCloud, human_geom_ids: Sequence[int] | npt.ArrayLike) -> FloatArray:
    """Idealised tracker: the points whose ray first hit a human geom [m], shape (M, 3)."""
    return cloud.points_m[np.isin(cloud.geom_id, np.asarray(human_geom_ids))]


class BackgroundSubtractor:
    """Per-pixel background depth and the foreground test against it.

    A pixel is foreground when it has a return and its depth is nearer than the background's by
    more than ``margin_m + n_sigma * sigma``, with ``sigma`` the standard deviation of the
    difference under the noise model ``k * z**2`` (k = ``noise_std_at_1m_m``; the background is the
    median of ``n_frames`` frames, counted as ``sqrt(1 + 1 / n_frames)`` times one frame's sigma). A
    pixel without background return (beyond range, or never seen) is foreground whenever it has a
    return.

    Args:
        background_depth_m: Background depth [m], shape (H, W), NaN where no return.
        noise_std_at_1m_m: k of the noise model [m].
        margin_m: Fixed part of the threshold [m].
        n_sigma: Multiple of the noise sigma added to the threshold.
        n_frames: Frames the background was averaged over.
    """

    def __init__(
        self,
        background_depth_m: npt.ArrayLike,
        noise_std_at_1m_m: float = 0.0,
        margin_m: float = 0.05,
        n_sigma: float = 3.0,
        n_frames: int = 1,
    ) -> None:
        self.background_depth_m = np.asarray(background_depth_m, dtype=np.float64)
        self.noise_std_at_1m_m = float(noise_std_at_1m_m)
        self.margin_m = float(margin_m)
        self.n_sigma = float(n_sigma)
        z = self.background_depth_m
        sigma = self.noise_std_at_1m_m * z * z * np.sqrt(1.0 + 1.0 / max(n_frames, 1))
        # Foreground iff depth < background - threshold; +inf where there is no background.
        self._limit_m = np.where(np.isfinite(z), z - (self.margin_m + self.n_sigma * sigma), np.inf)

    @classmethod
    def from_frames(
        cls,
        frames: Sequence[DepthFrame],
        faults: SensorFaults = NO_FAULTS,
        margin_m: float = 0.05,
        n_sigma: float = 3.0,
    ) -> BackgroundSubtractor:
        """Background from frames of the empty scene (human moved away), dropped ones skipped.

        Args:
            frames: Frames of the empty cell; their per-pixel median is the background.
            faults: The camera's faults (only the noise model is used).
            margin_m: Fixed part of the threshold [m].
            n_sigma: Multiple of the noise sigma added to the threshold.
        """
        kept = [f.depth_m for f in frames if not f.dropped]
        if not kept:
            raise ScenarioError("background needs at least one frame that was not dropped")
        stack = np.stack(kept).astype(np.float64)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels: no background
            depth = np.nanmedian(stack, axis=0)
        return cls(depth, faults.depth_noise_std_at_1m_m, margin_m, n_sigma, len(kept))

    def foreground_mask(self, frame: DepthFrame) -> BoolImage:
        """Foreground pixels of ``frame``, shape (H, W)."""
        if frame.depth_m.shape != self.background_depth_m.shape:
            raise ScenarioError(
                f"frame {frame.depth_m.shape} vs background {self.background_depth_m.shape}"
            )
        with np.errstate(invalid="ignore"):
            return np.isfinite(frame.depth_m) & (frame.depth_m < self._limit_m)


class RobotSelfFilter:
    """Remove the pixels the robot explains, from its collision geometry at the known state.

    For each candidate pixel the frame's own ray (same origin and direction) is cast against the
    robot collision geoms alone; the pixel belongs to the robot when that ray hits the robot at
    depth ``z_r`` and the measured depth is not nearer than ``z_r - margin_m - n_sigma *
    sigma(z_r)`` (``sigma = k z**2``). A human point in front of a link by more than the margin is
    kept; one hidden behind the robot is not in the frame at all. Silhouette pixels next to the
    robot are not inflated: the simulated camera sees the very collision meshes the filter uses.

    Args:
        model: Compiled model.
        camera_id: Camera whose body is excluded from the rays.
        intrinsics: Intrinsics of the frames to filter.
        geomgroup: Geom groups of the robot collision geometry.
        margin_m: Depth margin [m].
        noise_std_at_1m_m: k of the camera's noise model [m].
        n_sigma: Multiple of the noise sigma added to the margin.
        n_threads: Threads the rays are split over.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera_id: int,
        intrinsics: CameraIntrinsics,
        geomgroup: Sequence[int] = ROBOT_COLLISION_GEOMGROUP,
        margin_m: float = 0.03,
        noise_std_at_1m_m: float = 0.0,
        n_sigma: float = 3.0,
        n_threads: int = 1,
    ) -> None:
        self.model = model
        self.intrinsics = intrinsics
        self.margin_m = float(margin_m)
        self.noise_std_at_1m_m = float(noise_std_at_1m_m)
        self.n_sigma = float(n_sigma)
        self.n_threads = int(n_threads)
        self._rays_cam = pixel_rays_camera(intrinsics)
        self._caster = RayCaster(
            model,
            geomgroup,
            int(model.cam_bodyid[camera_id]),
            max_ray_length_m(intrinsics),
            self.n_threads,
        )

    def close(self) -> None:
        """Stop the worker threads."""
        self._caster.close()

    def robot_depth(
        self, frame: DepthFrame, data: mujoco.MjData, pixel_index: npt.NDArray[np.int64]
    ) -> FloatArray:
        """Depth [m] of the robot alone along the frame's rays ``pixel_index`` (N,), NaN: miss."""
        pixel_index = np.asarray(pixel_index, dtype=np.int64)
        perm, chunks = interleave_chunks(np.arange(pixel_index.shape[0]), self.n_threads)
        vec = world_rays(self._rays_cam[pixel_index[perm]], frame.camera_rot)
        dist_i, _ = self._caster.cast(data, frame.camera_pos_m, vec, chunks)
        out = np.empty(pixel_index.shape[0])
        out[perm] = dist_i
        out[out < 0.0] = np.nan
        return out

    def robot_mask(
        self, frame: DepthFrame, data: mujoco.MjData, candidates: BoolImage | None = None
    ) -> BoolImage:
        """Pixels explained by the robot, shape (H, W), among ``candidates`` (default: all valid).

        Args:
            frame: The depth frame.
            data: State at ``frame.t_capture_s`` (robot geom poses current, after
                ``mj_kinematics``): the joint state the real system would read.
            candidates: Pixels to test, e.g. the foreground.
        """
        valid = np.isfinite(frame.depth_m)
        if candidates is not None:
            valid &= candidates
        pix = np.flatnonzero(valid.reshape(-1))
        z_r = self.robot_depth(frame, data, pix)
        z = frame.depth_m.reshape(-1)[pix].astype(np.float64)
        sigma = self.noise_std_at_1m_m * z_r * z_r
        with np.errstate(invalid="ignore"):
            is_robot = np.isfinite(z_r) & (z >= z_r - self.margin_m - self.n_sigma * sigma)
        mask = np.zeros(frame.depth_m.size, dtype=bool)
        mask[pix[is_robot]] = True
        return mask.reshape(frame.depth_m.shape)


def classify_human_mask(
    frame: DepthFrame,
    background: BackgroundSubtractor,
    robot_filter: RobotSelfFilter | None = None,
    data: mujoco.MjData | None = None,
) -> BoolImage:
    """Realistic human segmentation, (H, W): foreground minus the robot's pixels.

    Args:
        frame: Depth frame.
        background: Background model of the empty cell.
        robot_filter: Self-filter; None keeps the robot's moving links in the foreground.
        data: State at ``frame.t_capture_s``; required with ``robot_filter``.
    """
    fg = background.foreground_mask(frame)
    if robot_filter is not None:
        if data is None:
            raise ScenarioError("the robot self-filter needs the MjData of the capture instant")
        fg &= ~robot_filter.robot_mask(frame, data, fg)
    return fg


def classify_human(
    frame: DepthFrame,
    background: BackgroundSubtractor,
    robot_filter: RobotSelfFilter | None = None,
    data: mujoco.MjData | None = None,
) -> FloatArray:
    """Realistic human points [m], shape (M, 3); see :func:`classify_human_mask`."""
    mask = classify_human_mask(frame, background, robot_filter, data)
    return deproject(frame, pixel_mask=mask).points_m


@dataclass(frozen=True)
class ClassificationScore:
    """Pixel-level agreement of a human segmentation with the idealised labels.

    Attributes:
        precision: True positives / predicted (1 when nothing is predicted).
        recall: True positives / labelled human pixels (1 when there are none).
        n_true: Labelled human pixels.
        n_predicted: Predicted human pixels.
        n_true_positive: Pixels in both.
    """

    precision: float
    recall: float
    n_true: int
    n_predicted: int
    n_true_positive: int


def score_classification(
    frame: DepthFrame, predicted_mask: BoolImage, human_geom_ids: Sequence[int] | npt.ArrayLike
) -> ClassificationScore:
    """Precision and recall of ``predicted_mask`` (H, W) against :func:`human_label_mask`."""
    truth = human_label_mask(frame, human_geom_ids)
    pred = np.asarray(predicted_mask, dtype=bool) & np.isfinite(frame.depth_m)
    n_true, n_pred = int(truth.sum()), int(pred.sum())
    n_tp = int((truth & pred).sum())
    return ClassificationScore(
        precision=n_tp / n_pred if n_pred else 1.0,
        recall=n_tp / n_true if n_true else 1.0,
        n_true=n_true,
        n_predicted=n_pred,
        n_true_positive=n_tp,
    )
