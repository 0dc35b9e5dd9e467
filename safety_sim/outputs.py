"""The output files of the batch commands: a matplotlib figure saved as PNG, a JSON document."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def figure(
    path: Path,
    nrows: int = 1,
    ncols: int = 1,
    figsize: tuple[float, float] = (6.4, 4.8),
    dpi: int = 100,
    **subplots_kw: Any,
) -> Iterator[tuple[Any, Any]]:
    """``plt.subplots(nrows, ncols, figsize=figsize [in], **subplots_kw)`` on the Agg backend,
    yielded as ``(fig, axes)``; when the block ends normally the figure is laid out tight and
    saved to ``path`` at ``dpi`` [dots per inch] (parent directories made); closed either way."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=figsize, **subplots_kw)
    try:
        yield fig, axes
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)


def write_json(path: Path, doc: Any, indent: int = 2) -> Path:
    """Write ``doc`` to ``path`` as JSON indented by ``indent`` (parent directories made);
    returns ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=indent))
    return path
