"""The notebooks in ``notebooks/`` run top to bottom, headless, and are committed without outputs.

The kernel is always an ipykernel on *this* interpreter (``sys.executable``): a user-level
``python3`` kernelspec pointing at another Python, or none at all in a fresh venv, must not
change what runs. Notebook execution uses ``MPLBACKEND=Agg`` (no display) and puts the
repository first on ``PYTHONPATH`` so that ``import safety_sim`` finds this checkout even when
the package is not installed into the venv.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpec, KernelSpecManager
from jupyter_client.manager import KernelManager
from nbclient import NotebookClient

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = REPO / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = {"paper_figures.ipynb", "braking_capabilities.ipynb"}
CELL_TIMEOUT_S = 600


class ThisInterpreterKernels(KernelSpecManager):
    """Resolves every kernel name to an ipykernel on ``sys.executable`` with a fixed env."""

    def __init__(self, env: dict[str, str], **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._env = env

    def get_kernel_spec(self, kernel_name: str) -> KernelSpec:
        return KernelSpec(
            argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            display_name=f"Python 3 ({sys.executable})",
            language="python",
            env=self._env,
            resource_dir=str(NOTEBOOK_DIR),
        )


def _kernel_env(scratch: Path) -> dict[str, str]:
    """Added to the inherited environment (which carries MENAGERIE_ROOT) of the kernel."""
    path = [str(REPO), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    return {
        "MPLBACKEND": "Agg",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "disable"),
        "PYTHONPATH": os.pathsep.join(path),
        "IPYTHONDIR": str(scratch / "ipython"),  # leave the user's ~/.ipython alone
    }


def _execute(nb: nbformat.NotebookNode, scratch: Path) -> nbformat.NotebookNode:
    scratch.mkdir(parents=True, exist_ok=True)
    km = KernelManager(
        kernel_name="python3",
        kernel_spec_manager=ThisInterpreterKernels(_kernel_env(scratch)),
        connection_file=str(scratch / "kernel.json"),
        transport="ipc",  # local sockets in the scratch dir, not TCP ports
        ip=str(scratch / "kernel-ipc"),
    )
    client = NotebookClient(
        nb,
        km=km,
        kernel_name="python3",
        timeout=CELL_TIMEOUT_S,
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},  # the kernel's working directory
    )
    try:
        return client.execute()
    finally:  # nbclient only shuts down kernels it created itself
        if km.has_kernel:
            km.shutdown_kernel(now=True)


def _stdout(nb: nbformat.NotebookNode) -> str:
    return "".join(
        o.get("text", "")
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.outputs
        if o.output_type == "stream" and o.name == "stdout"
    )


def test_the_notebooks_are_there() -> None:
    assert {p.name for p in NOTEBOOKS} >= EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_without_outputs(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, "a notebook without code"
    with_outputs = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" and c.outputs]
    counted = [i for i, c in enumerate(nb.cells) if c.get("execution_count") is not None]
    assert not with_outputs, f"cells with outputs: {with_outputs} (clear them before committing)"
    assert not counted, f"cells with execution counts: {counted}"
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3"


def test_the_kernel_runs_on_this_interpreter_headless(tmp_path: Path) -> None:
    nb = nbformat.v4.new_notebook(
        cells=[
            nbformat.v4.new_code_cell(
                "import os, sys\n"
                "import matplotlib\n"
                "print(sys.executable)\n"
                "print(matplotlib.get_backend().lower())\n"
                "print(os.environ.get('MENAGERIE_ROOT'))"
            )
        ]
    )
    exe, backend, menagerie = _stdout(_execute(nb, tmp_path)).splitlines()
    assert Path(exe).resolve() == Path(sys.executable).resolve()
    assert backend == "agg"
    assert menagerie == str(os.environ.get("MENAGERIE_ROOT"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path: Path, tmp_path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    t0 = time.perf_counter()
    executed = _execute(nb, tmp_path)  # raises CellExecutionError on the first failing cell
    wall_s = time.perf_counter() - t0
    errors = [
        o
        for c in executed.cells
        if c.cell_type == "code"
        for o in c.outputs
        if o.output_type == "error"
    ]
    assert not errors
    print(f"{path.name}: executed in {wall_s:.1f} s")
    # The committed file is untouched: nbclient works on the in-memory copy.
    assert not any(c.outputs for c in nbformat.read(path, as_version=4).cells if "outputs" in c)


def test_the_readme_notebook_command_is_installed():
    """The README's ``jupyter nbconvert --execute`` works on a dev install: nbconvert is there
    and sees this interpreter's kernel machinery."""
    import subprocess

    r = subprocess.run([sys.executable, "-m", "nbconvert", "--version"], capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0 and r.stdout.strip()[0].isdigit(), r.stderr
    assert "jupyter nbconvert --to notebook --execute" in (REPO / "README.md").read_text()
