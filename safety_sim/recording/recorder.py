"""``RerunRecorder``: a ``RunObserver`` that turns the runner's typed records into a recording.

Only this package imports rerun; the runner hands over plain records. Everything time-varying is
buffered and sent columnar (``send_columns``) every ``flush_interval_s`` of simulated time. Each
``send_columns`` call has a fixed cost whatever its length, so a flush makes as few as it can:
one per scalar entity (8 series, and one per joint holding q̇ and its ±|q̇_brake| envelope), per
posed body and per 3D overlay, with columns built straight from numpy (``columns.py``).

Depth images are buffered too: a logged frame's depth [m] is converted to uint16 mm in one
compiled pass straight into a block of images (``depth.py``), and a flush sends each block of up
to 8 with one ``send_columns`` (same ``DepthImage`` buffer, format and meter per row, same
values). Human points go straight into one float32 buffer per flush (``points.py``), outlines are
closed and lifted for all frames at once, body poses converted for all bodies at once. What each
of these saves: docs/performance.md ("The recorder").

Lifecycle: ``on_finish`` sends what is buffered, flushes the stream and closes the file. If it
is never called (a crash outside the runner's ``finally``), an ``atexit`` hook does the same,
so a recording is never lost.
"""

from __future__ import annotations

import atexit
import json
import uuid
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from safety_sim.recording import columns, paths
from safety_sim.recording.blueprint import default_blueprint
from safety_sim.recording.columns import time_column
from safety_sim.recording.depth import DEPTH_METER, DepthBlocks
from safety_sim.recording.points import PointRows
from safety_sim.recording.poses import FloatArray, xyzw
from safety_sim.recording.series import SCALAR_SERIES, SeriesSpec
from safety_sim.recording.static_scene import FLOOR_Z_M, SceneLayout, log_static_scene
from safety_sim.records import Event, FrameRecord, RunInfo

FILE_FLUSH_INTERVAL_S = 2.0  # [s]; what other intervals cost: docs/performance.md
SPAWN_FLUSH_INTERVAL_S = 0.2
CLOSE_TIMEOUT_S = 30.0  # at most this long [s] is waited for the stream to drain on close
_POINTS_CAPACITY = 1 << 16  # human points buffered per flush at first (grows as needed)
# rerun's standard log levels (``rr.TextLogLevel``), which the viewer colours; others are INFO
_EVENT_LEVELS = {
    **dict.fromkeys(("qp_fallback", "stale_sensor", "workspace_entry", "interrupted"), "WARN"),
    **dict.fromkeys(("contact", "error"), "ERROR"),
}
_SERIES_KEYS = sorted({c for s in SCALAR_SERIES for c in s.columns})
_STEP_KEYS = ("t_s", "ee_pos_m", "ee_des_m", *_SERIES_KEYS)
_POINT_ENTITIES = (
    paths.HUMAN_POINTS,
    paths.OCCUPIED,
    paths.SCAN,
    paths.NEAREST_POINT,
)


class RerunRecorder:
    """Record a run to an ``.rrd`` file and/or a spawned viewer, with its own ``RecordingStream``.

    Args:
        path: ``.rrd`` file to write (parent folders are created), or ``None`` for viewer only.
        spawn: also start a rerun viewer and stream to it live.
        flush_interval_s: simulated time [s] buffered between sends; larger is cheaper, smaller
            makes a live viewer lag less. Default: 2 s for a file only, 0.2 s with ``spawn``.
            Whatever it is, ``on_finish``, ``close`` or the ``atexit`` hook sends the rest; only
            a process killed outright (SIGKILL) loses up to this much of the end of its run.
        depth_every: log every n-th depth image (1 = all of them; they cost ≈ 0.4 MB each).
        human_stride: keep every n-th human point (``human_points_m``; 10-20 k per frame at
            512x424, 0.2 MB, the largest part of a recording at 30 Hz).

    Raises:
        ValueError: neither a path nor ``spawn`` was given.
    """

    def __init__(
        self,
        path: Path | str | None,
        spawn: bool = False,
        *,
        flush_interval_s: float | None = None,
        depth_every: int = 1,
        human_stride: int = 1,
    ) -> None:
        if path is None and not spawn:
            raise ValueError("RerunRecorder: give a path to an .rrd file, spawn=True, or both")
        if flush_interval_s is None:
            flush_interval_s = SPAWN_FLUSH_INTERVAL_S if spawn else FILE_FLUSH_INTERVAL_S
        if flush_interval_s < 0 or depth_every < 1:
            raise ValueError("RerunRecorder: flush_interval_s must be >= 0, depth_every >= 1")
        self.path = None if path is None else Path(path)
        self.flush_interval_s = flush_interval_s
        self.depth_every = depth_every
        self.human_stride = max(1, int(human_stride))
        # application id: the viewer keys blueprints by it; a fresh recording id: runs never merge
        self.stream = rr.RecordingStream("safety_sim", recording_id=str(uuid.uuid4()))
        # One timeline: the only rr.log calls on a timeline (depth images) must not add
        # log_time / log_tick.
        self.stream.set_log_time_enabled(False)
        self.stream.set_log_tick_enabled(False)
        sinks: list[Any] = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.path)))
        if spawn:
            rr.spawn(connect=False, recording=self.stream)
            sinks.append(rr.GrpcSink())
        self.stream.set_sinks(*sinks, default_blueprint=default_blueprint())
        for spec in SCALAR_SERIES:  # legends: one name and colour per line of an entity
            self.stream.log(
                spec.path,
                rr.SeriesLines(
                    names=[line.name for line in spec.lines],
                    colors=[line.color for line in spec.lines],
                    widths=[1.5] * len(spec.lines),
                ),
                static=True,
            )
        self.layout: SceneLayout | None = None
        self._steps: list[dict[str, FloatArray]] = []
        self._frames = _Frames(_POINTS_CAPACITY)
        self._depth = DepthBlocks()
        self._body_ids: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._events: list[Event] = []
        self._ee_last: dict[str, FloatArray] = {}
        self._event_kinds: set[str] = set()
        self._had_rows: set[str] = set()
        self._depth_frames = 0
        self._dt_s = 0.0
        self._depth_shape: tuple[int, int] | None = None
        self._closed = False
        atexit.register(self._close_at_exit)

    # --- RunObserver -------------------------------------------------------------------------

    def on_start(self, info: RunInfo) -> None:
        """Log the static scene (meshes, capsules, camera, workspace circle)."""
        name = getattr(info.scenario, "name", None)
        if name:
            self.stream.send_recording_name(str(name))
        self.layout = log_static_scene(self.stream, info)
        self._body_ids = np.array([b.body_id for b in self.layout.posed_bodies], dtype=np.intp)

    def on_steps(self, columns: Mapping[str, FloatArray]) -> None:
        """Buffer a batch of per-step rows; send once ``flush_interval_s`` is buffered."""
        t = columns.get("t_s")
        if t is None or len(t) == 0:
            return
        self._steps.append({k: np.array(columns[k]) for k in _STEP_KEYS if k in columns})
        if len(t) > 1:
            self._dt_s = float(t[1] - t[0])
        covered_s = float(t[-1]) + self._dt_s - float(self._steps[0]["t_s"][0])
        if covered_s + 1e-9 >= self.flush_interval_s:
            self.flush()

    def on_frame(self, frame: FrameRecord) -> None:
        """Buffer a frame (poses, points, ellipse) and, one frame in ``depth_every``, its depth
        image (as uint16 mm: its float image is read only for those frames).

        Only what is recorded is kept (the posed bodies, every n-th point), not the frame.
        """
        self._frames.add(frame, self._body_ids, self.human_stride)
        if frame.depth_frame is not None:
            if self._depth_frames % self.depth_every == 0:
                depth = frame.depth_frame.depth_m
                if depth is not None:
                    self._buffer_depth(frame.t_s, depth)
            self._depth_frames += 1

    def on_event(self, event: Event) -> None:
        self._events.append(event)

    def on_finish(self, summary: dict[str, Any]) -> None:
        """Send the rest, store the summary as a text document, then close the recording."""
        if self._closed:
            return
        try:
            self.flush()
            text = json.dumps(summary, indent=2, default=str)
            self.stream.log(
                "summary",
                rr.TextDocument(f"```json\n{text}\n```", media_type=rr.MediaType.MARKDOWN),
                static=True,
            )
        finally:
            self.close()

    # --- sending -----------------------------------------------------------------------------

    def flush(self) -> None:
        """Send everything buffered (does not wait for it to reach the file)."""
        if self._closed:
            return
        steps, self._steps = self._steps, []
        frames = self._frames  # the next buffer is as large as this one had to grow
        self._frames = _Frames(frames.point_rows[paths.HUMAN_POINTS].capacity)
        depth = self._depth.take()
        events, self._events = self._events, []
        if steps:
            self._send_steps(steps)
        if frames.t_s:
            self._send_frames(frames)
        for block in depth:  # a block's images, one row each, in one send_columns
            images = block.images[: len(block.times_s)]
            cols = columns.depth_images(images, block.width, block.height, DEPTH_METER)
            self._send(paths.CAMERA, time_column(block.times_s), cols)
        if events:
            self._send_events(events)

    def close(self) -> None:
        """Flush, wait up to ``CLOSE_TIMEOUT_S`` for the data to be written, close the sinks.

        Idempotent; afterwards the recorder ignores further records.
        """
        if self._closed:
            return
        try:
            self.flush()
        finally:
            self._closed = True
            atexit.unregister(self._close_at_exit)
            try:
                self.stream.flush(timeout_sec=CLOSE_TIMEOUT_S)
            except RuntimeError as err:  # e.g. a spawned viewer that never came up
                warnings.warn(f"RerunRecorder: flushing the recording failed: {err}", stacklevel=2)
            finally:
                self.stream.disconnect()

    def __enter__(self) -> RerunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _close_at_exit(self) -> None:
        try:
            self.close()
        except Exception as err:  # at interpreter exit there is no one left to raise to
            warnings.warn(f"RerunRecorder: closing {self.path} at exit failed: {err}", stacklevel=1)

    def _send(self, path: str, times: rr.TimeColumn, cols: Any) -> None:
        self.stream.send_columns(path, indexes=[times], columns=cols)

    def _send_scalars(
        self, spec: SeriesSpec, t: FloatArray, tc: rr.TimeColumn, v: FloatArray
    ) -> None:
        finite = np.isfinite(v)
        if finite.all():
            self._send(spec.path, tc, [columns.scalars(v)])
            return
        rows = finite if v.ndim == 1 else finite.all(axis=1)
        if rows.any():
            self._send(spec.path, time_column(t[rows]), [columns.scalars(v[rows])])

    def _send_steps(self, batches: list[dict[str, FloatArray]]) -> None:
        cols = {k: np.concatenate([b[k] for b in batches]) for k in batches[0]}
        t = cols["t_s"]
        tc = time_column(t)
        for spec in SCALAR_SERIES:
            if spec.columns <= cols.keys():
                self._send_scalars(spec, t, tc, spec.values(cols))
        # One path piece per runner batch (100 ms), joined to the previous piece; the blueprint
        # shows all pieces up to the time cursor.
        batch_ends = time_column([b["t_s"][-1] for b in batches])
        for key, path in (("ee_des_m", paths.EE_DESIRED), ("ee_pos_m", paths.EE_ACTUAL)):
            if key not in cols:
                continue
            pieces, prev = [], self._ee_last.get(key)
            for b in batches:
                pieces.append(b[key] if prev is None else np.vstack([prev, b[key]]))
                prev = b[key][-1]
            self._ee_last[key] = batches[-1][key][-1]
            lengths = columns.offsets([len(p) for p in pieces])
            strips = columns.strips(np.concatenate(pieces), lengths)  # one piece per row
            self._send(path, batch_ends, [strips])

    def _send_frames(self, frames: _Frames) -> None:
        layout = self.layout
        tc = time_column(frames.t_s)
        n_bodies = 0 if layout is None else len(layout.posed_bodies)
        posed = [k for k, p in enumerate(frames.body_pos_m) if len(p) == n_bodies > 0]
        if layout is not None and posed:  # frames after on_start
            ptc = time_column([frames.t_s[k] for k in posed])
            # (n_bodies, n_frames, 3 | 4): one conversion for all bodies, sliced per body
            pos = np.stack([frames.body_pos_m[k] for k in posed], axis=1)
            quat = np.stack([frames.body_quat_wxyz[k] for k in posed], axis=1)
            cam = layout.camera
            for k, body in enumerate(layout.posed_bodies):
                if body.path == paths.CAMERA and cam is not None:
                    pos[k], quat[k] = cam.world_pose(pos[k], quat[k])
            for body, cols in zip(
                layout.posed_bodies, columns.body_transforms(pos, xyzw(quat)), strict=True
            ):
                self._send(body.path, ptc, cols)
        for path, rows in frames.point_rows.items():
            self._send_points(path, tc, rows)
        ellipses = frames.ellipse_xy_m
        if self._needs_send(paths.ELLIPSE, any(e is not None for e in ellipses)):
            outlines, lengths = _closed_outlines(ellipses)
            per_frame = columns.offsets([e is not None for e in ellipses])
            strips = columns.strips(outlines, columns.offsets(lengths), per_frame)
            self._send(paths.ELLIPSE, tc, [strips])

    def _needs_send(self, path: str, present: bool) -> bool:
        """Whether ``path`` needs sending: it has data now, or had some that must be cleared."""
        if present:
            self._had_rows.add(path)
        return path in self._had_rows

    def _send_points(self, path: str, tc: rr.TimeColumn, rows: PointRows) -> None:
        """One row of points per frame; a frame without points clears the previous ones."""
        if self._needs_send(path, rows.present):
            self._send(path, tc, [columns.points(rows.points(), columns.offsets(rows.lengths))])

    def _send_events(self, events: list[Event]) -> None:
        self._send(
            paths.EVENTS,
            time_column([e.t_s for e in events]),
            rr.TextLog.columns(
                text=[f"{e.kind}: {e.detail}" if e.detail else e.kind for e in events],
                level=[_EVENT_LEVELS.get(e.kind, "INFO") for e in events],
            ),
        )
        by_kind: dict[str, list[float]] = {}
        for e in events:
            by_kind.setdefault(e.kind, []).append(e.t_s)
        for kind, times in by_kind.items():
            path = paths.event_marker(rr.escape_entity_path_part(kind))
            if kind not in self._event_kinds:
                self._event_kinds.add(kind)
                self.stream.log(
                    path,
                    rr.SeriesPoints(names=kind, markers="diamond", marker_sizes=4.0),
                    static=True,
                )
            self._send(path, time_column(times), rr.Scalars.columns(scalars=np.ones(len(times))))

    def _buffer_depth(self, t_s: float, depth_m: FloatArray) -> None:
        height, width = depth_m.shape[:2]
        shape = (int(width), int(height))
        cam = self.layout.camera if self.layout is not None else None
        if cam is not None and shape != self._depth_shape and shape != cam.resolution_px:
            self.stream.log(paths.CAMERA, cam.pinhole(shape), static=True)
        self._depth_shape = shape
        self._depth.add(t_s, depth_m)


class _Frames:
    """What the recorder keeps of the ``FrameRecord``s until the next flush (see ``on_frame``).

    Every field has one entry per frame: the layout's posed bodies in its order, the outline
    (``None`` when the frame had none) and a row of each point entity: every
    ``human_stride``-th human point, the possibly occupied cells and the nearest point on the
    floor, the scan (empty rows when the frame had none).
    """

    def __init__(self, human_capacity: int) -> None:
        self.t_s: list[float] = []
        self.body_pos_m: list[FloatArray] = []  # (n_posed, 3) each
        self.body_quat_wxyz: list[FloatArray] = []  # (n_posed, 4) each
        self.ellipse_xy_m: list[FloatArray | None] = []  # (K, 2) each
        self.point_rows = {  # only the human's buffer starts large
            p: PointRows(human_capacity if p == paths.HUMAN_POINTS else 0) for p in _POINT_ENTITIES
        }

    def add(self, frame: FrameRecord, body_ids: NDArray[np.intp], human_stride: int) -> None:
        self.t_s.append(frame.t_s)
        self.body_pos_m.append(frame.body_pos_m[body_ids])
        self.body_quat_wxyz.append(frame.body_quat_wxyz[body_ids])
        self.ellipse_xy_m.append(frame.ellipse_xy_m)
        occupied, nearest = frame.occupied_xy_m, frame.nearest_xy_m
        rows = self.point_rows
        rows[paths.HUMAN_POINTS].add(frame.human_points_m, human_stride)
        rows[paths.OCCUPIED].add(None if occupied is None else _on_floor([occupied]), 1)
        rows[paths.SCAN].add(frame.scan_points_m, 1)
        rows[paths.NEAREST_POINT].add(None if nearest is None else _on_floor([nearest]), 1)


def _closed_outlines(outlines_xy_m: Sequence[FloatArray | None]) -> tuple[FloatArray, list[int]]:
    """The frames' 2D outlines (K, 2), each closed (its first point repeated at the end if it
    is not already), lifted to the floor and stacked: (points (N, 3), points per outline)."""
    present = [np.asarray(o, dtype=float).reshape(-1, 2) for o in outlines_xy_m if o is not None]
    closed = [np.vstack([o, o[:1]]) if len(o) > 1 and (o[0] != o[-1]).any() else o for o in present]
    return _on_floor(closed), [len(o) for o in closed]


def _on_floor(xy_m: list[FloatArray]) -> FloatArray:
    """2D points [m], stacked, lifted to the floor overlay height ``FLOOR_Z_M``: (N, 3)."""
    xy = np.concatenate(xy_m).reshape(-1, 2) if xy_m else np.zeros((0, 2))
    return np.column_stack([xy, np.full(len(xy), FLOOR_Z_M)])
