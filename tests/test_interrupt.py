"""A run that is cut short (Ctrl-C, or an exception mid-loop) still leaves its summary and a
recording that rerun's own reader opens, holding one scalar sample per step that ran."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import pytest

from safety_sim.recording import RerunRecorder, paths
from safety_sim.recording.readback import scalar_samples
from safety_sim.runner import run_scenario
from safety_sim.scenario import load_scenario
from tests.readback import read_entities

SCENARIO = "paper_fig5_approach"
STARTUP_TIMEOUT_S = 240.0  # scene build + the first simulated second, on a loaded 2-core machine
EXIT_TIMEOUT_S = 120.0


def _d_true_samples(rrd: Path) -> int:
    """Samples of the 1 kHz ``d_true`` series; raises while the file ends mid-message."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer/manifest" while the file is being written
        t, _ = scalar_samples(rrd, paths.D_TRUE)
    return len(t)


def _wait_until_the_loop_has_run(proc: subprocess.Popen[str], rrd: Path) -> None:
    """Poll until the recording holds step samples, i.e. the 1 kHz loop has run ≥ 1 s.

    With ``--quiet`` the CLI prints nothing before the end, and a fixed sleep is either too short
    on a loaded machine (SIGINT during the scene build is a plain KeyboardInterrupt, not an
    interrupted run) or too long on a fast one (the run has finished). The recorder sends the
    step series every FILE_FLUSH_INTERVAL_S (2 s) of simulated time, so their presence in the
    file is the signal.
    """
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the run ended before it was interrupted ({proc.returncode}):\n{err}")
        if rrd.exists():
            try:
                if _d_true_samples(rrd) > 0:
                    return
            except RuntimeError:  # the writer is mid-message: not ready, poll again
                pass
        time.sleep(0.3)
    proc.kill()
    proc.communicate()
    pytest.fail(f"no step samples in {rrd} after {STARTUP_TIMEOUT_S} s")


def _reset_sigint() -> None:
    # A child of a non-interactive shell's background job inherits SIGINT ignored, and Python
    # then installs no KeyboardInterrupt handler; give the child the default disposition.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_sigint_ends_the_run_with_a_summary_and_a_readable_recording(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rrd = out / "recording.rrd"
    # Long enough that the 0.3 s polling cannot miss the window between the first flush and the
    # end, at the compiled loop's 10-25x real time on any machine.
    full_s = 120.0
    args = ["run", SCENARIO, "--out", str(out), "--quiet", "--duration", str(full_s)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "safety_sim", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_reset_sigint,
    )
    try:
        _wait_until_the_loop_has_run(proc, rrd)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=EXIT_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()

    assert proc.returncode == 130, stderr  # 128 + SIGINT, as a shell reports Ctrl-C
    assert "Traceback" not in stderr, stderr
    assert "summary:" in stdout and "recording:" in stdout

    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert "error" not in summary
    assert 0.0 < summary["sim_time_s"] < full_s
    assert any(e["kind"] == "interrupted" for e in summary["events"])

    n_steps = summary["sim_time_s"] * 1000.0
    assert abs(_d_true_samples(rrd) - n_steps) <= 1
    entities = read_entities(rrd)
    assert entities["events"].temporal_rows >= 1  # the "interrupted" event is in the log


class _RaiseOnFrame:
    """A RunObserver whose ``on_frame`` raises on frame ``after`` (0-based)."""

    def __init__(self, after: int) -> None:
        self.after = after
        self.frames = 0
        self.raised_at_s: float | None = None
        self.finished: dict[str, Any] | None = None

    def on_start(self, info: Any) -> None:
        pass

    def on_steps(self, columns: Any) -> None:
        pass

    def on_frame(self, frame: Any) -> None:
        if self.frames == self.after:
            self.raised_at_s = frame.t_s
            raise ValueError(f"observer failure at t={frame.t_s:.3f} s")
        self.frames += 1

    def on_event(self, event: Any) -> None:
        pass

    def on_finish(self, summary: dict[str, Any]) -> None:
        self.finished = summary


def test_a_crash_mid_loop_leaves_an_error_summary_and_a_readable_recording(
    tmp_path: Path,
) -> None:
    s = load_scenario(SCENARIO)
    s = dataclasses.replace(
        s, duration_s=1.0, sensing=dataclasses.replace(s.sensing, source="ground_truth")
    )
    out, rrd = tmp_path / "run", tmp_path / "run" / "recording.rrd"
    raiser = _RaiseOnFrame(after=6)  # frames every 33 steps at 30 Hz: the 7th is at t = 0.198 s
    with pytest.raises(RuntimeError, match="ValueError: observer failure at t=") as raised:
        # a frame reaches the observers at its capture step, before that step's control runs
        run_scenario(s, out_dir=out, observers=[RerunRecorder(rrd), raiser])
    t_fail = raiser.raised_at_s
    assert t_fail is not None and 0.1 < t_fail < 0.3

    summary = json.loads((out / "summary.json").read_text())
    assert summary["error"] == str(raised.value)
    assert summary["interrupted"] is False
    assert summary["sim_time_s"] == pytest.approx(t_fail, abs=1e-9)  # the failing step is not kept
    assert [e["kind"] for e in summary["events"]][-1] == "error"
    assert raiser.finished is not None and raiser.finished["error"] == summary["error"]

    assert abs(_d_true_samples(rrd) - summary["sim_time_s"] * 1000.0) <= 1
    t_err, v_err = scalar_samples(rrd, paths.event_marker("error"))
    assert list(v_err) == [1.0] and t_err[0] == pytest.approx(t_fail)
    assert "summary" in read_entities(rrd)  # on_finish ran: the summary document is stored


@pytest.mark.parametrize("command", ["check", "sweep"])
def test_ctrl_c_stops_a_batch_and_keeps_what_finished(tmp_path, command):
    """Issue 12 point 6: Ctrl-C during check or sweep stops the workers within seconds, writes
    check.json / sweep.json with every finished entry, marks the rest interrupted (never as
    passing) and exits 130."""
    out = tmp_path / "batch"
    if command == "check":
        names = ["walk_into_robot", "tangential_pass", "fast_intrusion", "stop_and_go"]
        args = ["check", *names, "--jobs", "1", "--sensing", "ground_truth"]
    else:
        args = ["sweep", "tangential_pass", "--n", "6", "--seed", "1", "--jobs", "1",
                "--sensing", "ground_truth"]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "safety_sim", *args, "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    assert proc.stderr is not None
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    for line in proc.stderr:  # the first finished run's progress line
        if line.startswith("[1/"):
            break
        assert time.monotonic() < deadline, "no run finished"
    import os

    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    t0 = time.monotonic()
    proc.communicate(timeout=EXIT_TIMEOUT_S)
    assert proc.returncode == 130
    assert time.monotonic() - t0 < 10.0
    doc = json.loads((out / f"{command}.json").read_text())
    if command == "check":
        status = [o["status"] for o in doc["outcomes"]]
        assert status[0] in ("PASS", "FAIL") and "INTERRUPTED" in status
        assert "PASS" not in status[status.index("INTERRUPTED") :]
    else:
        rep = doc["report"]
        assert rep["interrupted"] >= 1 and rep["completed"] >= 1
        assert rep["completed"] + rep["crashed"] == 6
