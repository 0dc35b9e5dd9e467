"""What recording costs: the same scenario with and without ``RerunRecorder``, side by side.

Runs alternate (off, on, on, off, ...) in one process so that machine noise and warm caches hit
both sides alike. Besides the wall times, the time spent inside the recorder's callbacks is
measured directly (it excludes rerun's background threads, which the wall times include).

``python -m safety_sim.recording.bench [duration_s]`` prints the figures.
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safety_sim.recording.recorder import RerunRecorder


class _TimedRecorder:
    """Forwards to a recorder and adds up the time spent in it [s]."""

    def __init__(self, recorder: RerunRecorder) -> None:
        self.recorder = recorder
        self.seconds: dict[str, float] = {}
        self.static_bytes = 0

    def _timed(self, name: str, call: Callable[[], None]) -> None:
        t0 = time.perf_counter()
        call()
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0

    def on_start(self, info: Any) -> None:
        self._timed("on_start", lambda: self.recorder.on_start(info))
        # Not timed: only to tell the static part of the file (meshes) from the per-second part.
        self.recorder.stream.flush()
        path = self.recorder.path
        self.static_bytes = path.stat().st_size if path is not None else 0

    def on_steps(self, columns: dict[str, Any]) -> None:
        self._timed("on_steps", lambda: self.recorder.on_steps(columns))

    def on_frame(self, frame: Any) -> None:
        self._timed("on_frame", lambda: self.recorder.on_frame(frame))

    def on_event(self, event: Any) -> None:
        self._timed("on_event", lambda: self.recorder.on_event(event))

    def on_finish(self, summary: dict[str, Any]) -> None:
        self._timed("on_finish", lambda: self.recorder.on_finish(summary))


@dataclass(frozen=True)
class OverheadResult:
    """Wall times [s] of runs without and with the recorder, and the recordings' sizes.

    Attributes:
        duration_s: simulated time per run [s].
        wall_off_s / wall_on_s: whole ``run_scenario`` call (setup, loop, summary, observers),
            plus the recorder's construction for ``on`` runs.
        loop_off_s / loop_on_s: the 1 kHz loop only (the runner's ``loop_wall_time_s``).
        cpu_off_s / cpu_on_s: CPU time of the whole process (all threads, rerun's included)
            over the same span as the wall times: less sensitive to other load on the machine.
        recorder_s: time inside the recorder's callbacks per recorded run, by callback name.
        file_bytes: size of each recording [B]; static_bytes: its static part (meshes, ...).
    """

    duration_s: float
    wall_off_s: tuple[float, ...]
    wall_on_s: tuple[float, ...]
    loop_off_s: tuple[float, ...]
    loop_on_s: tuple[float, ...]
    cpu_off_s: tuple[float, ...]
    cpu_on_s: tuple[float, ...]
    recorder_s: tuple[dict[str, float], ...]
    file_bytes: tuple[int, ...]
    static_bytes: tuple[int, ...]

    @property
    def ratio(self) -> float:
        """median wall time with / without the recorder."""
        return statistics.median(self.wall_on_s) / statistics.median(self.wall_off_s)

    @property
    def min_ratio(self) -> float:
        """fastest wall time with / fastest without: the least noisy estimate on a busy machine."""
        return min(self.wall_on_s) / min(self.wall_off_s)

    @property
    def loop_ratio(self) -> float:
        return statistics.median(self.loop_on_s) / statistics.median(self.loop_off_s)

    @property
    def cpu_ratio(self) -> float:
        return statistics.median(self.cpu_on_s) / statistics.median(self.cpu_off_s)

    @property
    def overhead_fraction(self) -> float:
        """(with − without) / with, from median wall times: the recorder's share of a run."""
        on, off = statistics.median(self.wall_on_s), statistics.median(self.wall_off_s)
        return (on - off) / on

    @property
    def callback_fraction(self) -> float:
        """Time inside the recorder's callbacks / wall time of the recorded run (median)."""
        return statistics.median(
            sum(r.values()) / w for r, w in zip(self.recorder_s, self.wall_on_s, strict=True)
        )

    @property
    def mb_per_sim_s(self) -> float:
        """Time-varying part of the recording [MB per simulated second]."""
        sizes = [f - s for f, s in zip(self.file_bytes, self.static_bytes, strict=True)]
        return statistics.median(sizes) / 1e6 / self.duration_s

    @property
    def static_mb(self) -> float:
        return statistics.median(self.static_bytes) / 1e6

    @property
    def total_mb_per_sim_s(self) -> float:
        """Whole file [MB] / simulated time [s] (static meshes included)."""
        return statistics.median(self.file_bytes) / 1e6 / self.duration_s

    def report(self) -> str:
        def fmt(xs: tuple[float, ...]) -> str:
            return ", ".join(f"{x:.3f}" for x in xs)

        per_cb: dict[str, float] = {}
        for r in self.recorder_s:
            for k, v in r.items():
                per_cb[k] = per_cb.get(k, 0.0) + v / len(self.recorder_s)
        cbs = ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in per_cb.items())
        return "\n".join(
            [
                f"simulated {self.duration_s:.2f} s per run",
                f"wall without recorder [s]: {fmt(self.wall_off_s)}",
                f"wall with recorder [s]:    {fmt(self.wall_on_s)}",
                f"loop without [s]: {fmt(self.loop_off_s)}; with [s]: {fmt(self.loop_on_s)}",
                f"process CPU without [s]: {fmt(self.cpu_off_s)}; with [s]: {fmt(self.cpu_on_s)}",
                f"ratio (median wall) {self.ratio:.3f}, fastest-run ratio {self.min_ratio:.3f}, "
                f"loop ratio {self.loop_ratio:.3f}, "
                f"CPU ratio {self.cpu_ratio:.3f}; "
                f"overhead {100 * self.overhead_fraction:.1f} % of the recorded run's wall time",
                f"inside recorder callbacks: {100 * self.callback_fraction:.1f} % ({cbs})",
                f"file: {self.static_mb:.2f} MB static + {self.mb_per_sim_s:.3f} MB per simulated "
                f"second ({self.total_mb_per_sim_s:.2f} MB/s overall)",
            ]
        )


def recorder_overhead(
    duration_s: float = 3.0,
    scenario: str = "paper_fig5_approach",
    pairs: int = 2,
    out_dir: Path | None = None,
    warmup_s: float = 0.2,
) -> OverheadResult:
    """Run ``scenario`` for ``duration_s`` [s] ``pairs`` times without and with the recorder.

    The order alternates (off, on, on, off, ...), after an untimed ``warmup_s`` run without the
    recorder (the first run in a process pays imports and first-call costs). The recorder's
    one-off cost per process (cleaning the meshes, ≈ 0.4 s) stays in the first recorded run.
    Recordings go to ``out_dir`` (a temporary folder, deleted afterwards, by default).
    """
    from safety_sim.runner import run_scenario
    from safety_sim.scenario import load_scenario

    sc = dataclasses.replace(load_scenario(scenario), duration_s=duration_s)
    if warmup_s > 0:
        run_scenario(dataclasses.replace(sc, duration_s=warmup_s))
    order = [on for i in range(pairs) for on in ((False, True) if i % 2 == 0 else (True, False))]
    wall: dict[bool, list[float]] = {False: [], True: []}
    loop: dict[bool, list[float]] = {False: [], True: []}
    cpu: dict[bool, list[float]] = {False: [], True: []}
    recorder_s: list[dict[str, float]] = []
    sizes: list[int] = []
    static: list[int] = []
    with tempfile.TemporaryDirectory(prefix="safety_sim_bench_") as tmp:
        folder = out_dir or Path(tmp)
        for k, on in enumerate(order):
            t0, c0 = time.perf_counter(), time.process_time()
            observers: list[Any] = []
            timed = None
            path = folder / f"bench_{k}.rrd"
            if on:
                timed = _TimedRecorder(RerunRecorder(path))
                observers.append(timed)
            summary = run_scenario(sc, observers=observers)
            wall[on].append(time.perf_counter() - t0)
            cpu[on].append(time.process_time() - c0)
            loop[on].append(float(summary["loop_wall_time_s"]))
            if timed is not None:
                recorder_s.append(dict(timed.seconds))
                sizes.append(path.stat().st_size)
                static.append(timed.static_bytes)
    return OverheadResult(
        duration_s=duration_s,
        wall_off_s=tuple(wall[False]),
        wall_on_s=tuple(wall[True]),
        loop_off_s=tuple(loop[False]),
        loop_on_s=tuple(loop[True]),
        cpu_off_s=tuple(cpu[False]),
        cpu_on_s=tuple(cpu[True]),
        recorder_s=tuple(recorder_s),
        file_bytes=tuple(sizes),
        static_bytes=tuple(static),
    )


if __name__ == "__main__":
    print(recorder_overhead(float(sys.argv[1]) if len(sys.argv) > 1 else 3.0).report())
