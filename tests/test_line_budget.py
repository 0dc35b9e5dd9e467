"""The line-budget checker (.ci/line_budget.py) on made-up trees, never on the real one."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / ".ci" / "line_budget.py"


def _write(root: Path, rel: str, n_lines: int) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("x = 1\n" * n_lines)


def _run(root: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--root", str(root), *args],
        capture_output=True,
        text=True,
        check=False,
    )


@pytest.fixture
def under(tmp_path: Path) -> Path:
    _write(tmp_path, "safety_sim/__init__.py", 10)
    _write(tmp_path, "safety_sim/runner.py", 600)  # at the file limit, not over
    _write(tmp_path, "safety_sim/control/qp.py", 8390)
    _write(tmp_path, "safety_sim/sensing/ellipse.py", 3000)
    _write(tmp_path, "safety_sim/notes.txt", 50_000)  # not Python
    _write(tmp_path, "tests/test_big.py", 50_000)  # not the package
    return tmp_path


def test_under_budget_exits_0(under: Path) -> None:
    res = _run(under)
    assert res.returncode == 0, res.stdout + res.stderr
    core, sensing = res.stdout.splitlines()[1:3]
    assert core.split()[-3:] == ["9000", "9000", "ok"]
    assert sensing.split()[-3:] == ["3000", "3000", "ok"]
    listed = [line.split() for line in res.stdout.splitlines() if line.startswith("  ")]
    assert listed == [
        ["safety_sim/control/qp.py", "8390"],
        ["safety_sim/sensing/ellipse.py", "3000"],
    ]
    assert "runner.py" not in res.stdout


def test_core_over_budget_exits_1(under: Path) -> None:
    _write(under, "safety_sim/extra.py", 1)
    res = _run(under)
    assert res.returncode == 1
    assert "OVER by 1" in res.stdout.splitlines()[1]


def test_sensing_over_budget_exits_1(under: Path) -> None:
    _write(under, "safety_sim/sensing/more/deep.py", 1)  # nested: still sensing
    res = _run(under)
    assert res.returncode == 1
    assert "OVER by 1" in res.stdout.splitlines()[2]
    assert "ok" in res.stdout.splitlines()[1]


def test_report_only_exits_0_over_budget(under: Path) -> None:
    _write(under, "safety_sim/extra.py", 5000)
    res = _run(under, "--report-only")
    assert res.returncode == 0
    assert "OVER by 5000" in res.stdout and "report only" in res.stdout


def test_last_line_without_newline_counts(tmp_path: Path) -> None:
    (tmp_path / "safety_sim").mkdir()
    (tmp_path / "safety_sim" / "a.py").write_text("x = 1\n" * 9000 + "y = 2")
    assert _run(tmp_path).returncode == 1


def test_no_package_is_an_error(tmp_path: Path) -> None:
    assert _run(tmp_path).returncode == 2
