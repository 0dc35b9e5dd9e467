"""Sensor frames captured on a worker thread while the control loop goes on.

Why: a reading is not usable before t_capture + t_acq (the :class:`SeparationMonitor` holds it
until then), so the loop does not need it for the ⌊t_acq/Δt⌋ control steps after the capture.
The capture runs on a snapshot of the simulation state (``mj_copyData`` at the capture step) on a
second thread and is joined at the latest one step before it could be used: the readings, their
order, the random draws (one frame in flight at a time, so the sensor's generator is drawn in the
same order) and hence the whole run are exactly those of capturing in line
(``tests/test_pipeline.py`` compares them).

Measured on the 2-core reference machine it loses (``python -m safety_sim bench`` shows threaded
and inline side by side: 3.74× against 4.48× real time with camera and recording): every MuJoCo
call of the loop thread
(``mj_step1``/``mj_step2``, ``mj_jacSite``, ``mju_boxQP``, ...) releases the GIL, the worker
takes it for its numpy glue between compiled sections, and the loop thread waits to get it back
(its physics went from ~16 to ~75 µs per step) while the worker runs at half speed. An
interrupted threaded run drops the frame in flight (an inline run has delivered it). So the
runner captures in line by default; the threaded path is there for interpreters without a GIL
(free-threaded CPython 3.13t+), where it should pay off, and a process-based pipeline is the
way to gain on a GIL build.
"""

from __future__ import annotations

import math
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from safety_sim.records import FrameRecord
from safety_sim.separation import SeparationReading, SeparationSource

# While a frame is in flight the worker must get the GIL back quickly after each GIL-free section;
# Python's default switch interval (5 ms) would make it wait up to that long each time.
SWITCH_INTERVAL_S = 1e-4


@dataclass(frozen=True)
class Captured:
    """One capture: the reading, the frame record for observers, the worker's wall time [s]."""

    reading: SeparationReading
    record: FrameRecord
    cost_s: float


def frame_record(t_s: float, data: mujoco.MjData, source: Any, reading: SeparationReading) -> Any:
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


def lead_steps(t_acq_s: float, dt_s: float) -> int:
    """Control steps a capture may run behind the loop: one fewer than the steps before its
    reading can become usable (t_acq), so it is always pushed before the monitor could use it."""
    return max(0, math.floor(t_acq_s / dt_s + 1e-9) - 1)


class InlineCapture:
    """Captures at the capture step, on the loop's thread (the reference behaviour)."""

    def __init__(self, source: SeparationSource, rng: np.random.Generator) -> None:
        self.source, self.rng = source, rng
        self._ready: Captured | None = None

    def submit(self, step: int, t_s: float, data: mujoco.MjData) -> None:
        t0 = time.perf_counter()
        reading = self.source.capture(data, self.rng)
        record = frame_record(t_s, data, self.source, reading)
        self._ready = Captured(reading, record, time.perf_counter() - t0)

    def collect(self, step: int, final: bool = False) -> Captured | None:
        ready, self._ready = self._ready, None
        return ready

    def close(self) -> None: ...


class ThreadedCapture:
    """Captures on a worker thread from a snapshot of ``data``; see the module docstring.

    ``submit`` at the capture step; ``collect`` every step returns the capture once it is due
    (``lead_steps`` after its capture step, or at the next submit, or when ``final``). It sets
    the process-wide ``sys.setswitchinterval`` while it lives: run one threaded loop at a time
    per process.
    """

    def __init__(
        self,
        source: SeparationSource,
        rng: np.random.Generator,
        model: mujoco.MjModel,
        lead: int,
    ) -> None:
        self.source, self.rng, self.model, self.lead = source, rng, model, lead
        self._snap = mujoco.MjData(model)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="sensor")
        self._pending: tuple[int, Future[Captured]] | None = None
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)

    def _capture(self, t_s: float) -> Captured:
        t0 = time.perf_counter()
        reading = self.source.capture(self._snap, self.rng)
        record = frame_record(t_s, self._snap, self.source, reading)
        return Captured(reading, record, time.perf_counter() - t0)

    def submit(self, step: int, t_s: float, data: mujoco.MjData) -> None:
        assert self._pending is None, "collect the previous capture first"
        mujoco.mj_copyData(self._snap, self.model, data)
        self._pending = (step, self._pool.submit(self._capture, t_s))

    def collect(self, step: int, final: bool = False) -> Captured | None:
        if self._pending is None:
            return None
        submitted, future = self._pending
        if not final and step < submitted + self.lead:
            return None
        self._pending = None
        return future.result()

    def close(self) -> None:
        """Wait for a capture still in flight (its result is dropped) and stop the worker."""
        self._pending = None
        self._pool.shutdown(wait=True)
        sys.setswitchinterval(self._switch)


def make_capture(
    source: SeparationSource,
    rng: np.random.Generator,
    model: mujoco.MjModel,
    t_acq_s: float,
    dt_s: float,
    threaded: bool,
) -> InlineCapture | ThreadedCapture:
    lead = lead_steps(t_acq_s, dt_s)
    if threaded and lead > 0:
        return ThreadedCapture(source, rng, model, lead)
    return InlineCapture(source, rng)
