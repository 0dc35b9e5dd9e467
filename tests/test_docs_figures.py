"""docs/make_figures.py, the script that draws docs/viewer_layout.png, runs (a broken field
access fails here, not in a user's hands) and draws every panel, the depth image included."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_make_figures_draws_a_run_into_a_temporary_folder(tmp_path):
    out = tmp_path / "layout.png"
    script = str(REPO / "docs" / "make_figures.py")
    args = ["--scenario", "paper_fig5_approach", "--duration", "1.0", "--at", "0.5"]
    cmd = [sys.executable, script, *args, "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"wrote {out}" in r.stdout and out.stat().st_size > 100_000


@pytest.mark.slow  # about 40 s: a viewer server and a headless browser
@pytest.mark.skipif(
    not any(shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome")),
    reason="no chromium here: the real-viewer screenshot needs one",
)
def test_the_real_web_viewer_shows_the_joint_panel_with_its_envelope(tmp_path):
    """Issue 12 point 11: rerun's web viewer in headless Chromium (software rasterizer) opens a
    paper_fig6 recording with the default blueprint; its Fig. 5 tab (the first, active) shows
    joint 3's q̇ (blue) and its ±|q̇_brake| envelope (red) in the right half."""
    out, shot = tmp_path / "layout.png", tmp_path / "viewer.png"
    script = str(REPO / "docs" / "make_figures.py")
    cmd = [sys.executable, script, "--duration", "2.0", "--at", "1.0", "--out", str(out),
           "--viewer", str(shot)]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    spec = importlib.util.spec_from_file_location("make_figures", script)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    pixels = mod.viewer_pixels(shot)
    assert pixels["blue"] > 200 and pixels["red"] > 200, pixels
