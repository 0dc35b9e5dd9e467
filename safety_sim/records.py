"""Typed records the runner produces; the recorder and the metrics consume them.

Per-step data is columnar (one preallocated array per field, filled row by row) so that metrics
are vectorised and the recorder can send whole batches with ``rr.send_columns``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# name -> width (1 = scalar per step)
STEP_FIELDS: dict[str, int] = {
    "t_s": 1,
    "q_rad": 7,
    "qd_meas_rad_s": 7,  # measured (simulator state)
    "qd_cmd_rad_s": 7,  # controller output
    "qd_lower_rad_s": 7,  # bounds the controller respected
    "qd_upper_rad_s": 7,
    "qd_brake_rad_s": 7,  # |q̇_brake| of Eq. (5) at the frame's true age: the braking envelope
    "qd_bound_rad_s": 7,  # the bound the safety policy gave the QP (mode-dependent)
    "d_sensed_m": 1,  # d_s in use by the controller
    "d_footprint_m": 1,  # true footprint-to-circle distance (negative inside)
    "d_robot_human_m": 1,  # true 3D distance, capped (see ContactMonitor)
    "t_col_s": 1,
    "t_stop_available_s": 1,  # Eq. (4) as applied
    "t_stop_required_s": 1,  # Eq. (3) at the measured velocity
    "qd_brake_table1_rad_s": 7,  # Table I's |q̇_brake| (Eq. 5) beside the model's, same age
    "frame_age_s": 1,
    "v_des_norm_m_s": 1,
    "tracking_error_m": 1,
    "ee_pos_m": 3,
    "ee_des_m": 3,
    "human_speed_m_s": 1,
    "alpha": 1,
    "update_us": 1,
    "fallback": 1,
    "rate_limited": 1,
    "contact": 1,
}
# Fields computed from the others per batch (runner.derive_columns), not written per step.
DERIVED_FIELDS = ("t_stop_required_s", "qd_brake_table1_rad_s")


class EventKind(IntEnum):
    """The kinds of run events, once; the step writes their values, :class:`Event` their
    lower-case names (``workspace_entry``)."""

    STALE_SENSOR = 0
    SENSOR_RECOVERED = 1
    QP_FALLBACK = 2
    WORKSPACE_ENTRY = 3
    CONTACT = 4
    INTERRUPTED = 5
    ERROR = 6

    @property
    def label(self) -> str:
        return self.name.lower()


class StepLog:
    """Columns for ``capacity`` steps; ``n`` rows are filled, a chunk of the step's rows at a
    time (:meth:`extend`); the derived columns are filled when a view asks for them."""

    def __init__(self, capacity: int, derive: Callable[[dict[str, FloatArray]], None]) -> None:
        self.derive = derive  # fills derived columns of a freshly written batch, in place
        self.n = 0
        self.columns: dict[str, FloatArray] = {
            k: np.zeros((capacity, w)) if w > 1 else np.zeros(capacity)
            for k, w in STEP_FIELDS.items()
        }
        self._derived = 0  # rows whose derived columns are filled

    def _materialise(self) -> None:
        if self._derived < self.n:
            lo, hi = self._derived, self.n
            self.derive({k: v[lo:hi] for k, v in self.columns.items()})
        self._derived = self.n

    def extend(self, columns: dict[str, FloatArray], n_rows: int) -> None:
        """Append ``n_rows`` rows given as columns (a chunk of the step's rows)."""
        start, stop = self.n, self.n + n_rows
        for k, v in columns.items():
            self.columns[k][start:stop] = v
        self.n = stop

    def view(self, start: int = 0, stop: int | None = None) -> dict[str, FloatArray]:
        self._materialise()
        stop = self.n if stop is None else stop
        return {k: v[start:stop] for k, v in self.columns.items()}


@dataclass(frozen=True)
class Event:
    t_s: float
    kind: str  # an EventKind's label: qp_fallback, stale_sensor, workspace_entry, contact, ...
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"t_s": round(self.t_s, 4), "kind": self.kind, "detail": self.detail}


@dataclass(frozen=True)
class FrameRecord:
    """3D state at the display/camera rate."""

    t_s: float
    body_pos_m: FloatArray  # (nbody, 3)
    body_quat_wxyz: FloatArray  # (nbody, 4)
    human_points_m: FloatArray | None = None  # (N, 3)
    ellipse_xy_m: FloatArray | None = None  # (K, 2) outline
    nearest_xy_m: FloatArray | None = None  # (2,)
    occupied_xy_m: FloatArray | None = None  # (M, 2) possibly occupied accessible cell centres
    scan_points_m: FloatArray | None = None  # (S, 3) laser scanner hits
    # The sensing source's frame itself, or None: its full-size depth image [m] (H, W),
    # ``depth_frame.depth_m`` (None without one), is assembled only when read (a recorder keeps
    # one frame in ten).
    depth_frame: Any = None


@dataclass(frozen=True)
class RunInfo:
    """Static facts about a run, given to observers at the start."""

    scenario: Any
    model: Any  # mujoco.MjModel
    scene_index: Any
    workspace: Any  # WorkspaceCircle
    camera: Any = None  # the CameraIntrinsics when a camera is used (its pose is in the model)


class RunObserver(Protocol):
    def on_start(self, info: RunInfo) -> None: ...

    def on_steps(self, columns: dict[str, FloatArray]) -> None: ...

    def on_frame(self, frame: FrameRecord) -> None: ...

    def on_event(self, event: Event) -> None: ...

    def on_finish(self, summary: dict[str, Any]) -> None: ...


def frame_record(t_s: float, data: Any, source: Any, reading: Any) -> FrameRecord:
    """The observers' view of a capture (body poses at the capture instant)."""
    frame = getattr(source, "last_frame", None)
    return FrameRecord(
        t_s=t_s,
        body_pos_m=data.xpos.copy(),
        body_quat_wxyz=data.xquat.copy(),
        human_points_m=reading.points_m,
        depth_frame=frame,  # its depth image is assembled only if an observer reads it
        ellipse_xy_m=None if reading.ellipse is None else reading.ellipse.boundary(64),
        nearest_xy_m=reading.nearest_xy_m,
        occupied_xy_m=getattr(frame, "occupied_xy_m", None),
        scan_points_m=getattr(frame, "scan_points_m", None),
    )
