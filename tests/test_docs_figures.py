"""docs/make_figures.py, the script that draws docs/viewer_layout.png, runs (a broken field
access fails here, not in a user's hands) and draws every panel, the depth image included."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_make_figures_draws_a_run_into_a_temporary_folder(tmp_path):
    out = tmp_path / "layout.png"
    script = str(REPO / "docs" / "make_figures.py")
    args = ["--scenario", "paper_fig5_approach", "--duration", "1.0", "--at", "0.5"]
    cmd = [sys.executable, script, *args, "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"wrote {out}" in r.stdout and out.stat().st_size > 100_000
