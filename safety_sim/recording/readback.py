"""Read a recording back with rerun's own reader (``rerun.chunk.RrdReader``, rerun 0.41).

rerun 0.41 has no ``rerun.dataframe`` module any more; its chunk API reads an ``.rrd`` without a
viewer or a server: :func:`scalar_samples` reads a plotted series back (the README's figures).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from safety_sim.recording import paths
from safety_sim.recording.poses import FloatArray


def _split_instance(entity: str) -> tuple[str, int]:
    """``"a/b[#2]"`` → ``("/a/b", 2)``; a plain entity path is instance 0."""
    match = re.fullmatch(r"(.*)\[#(\d+)\]", entity)
    path, index = (match.group(1), int(match.group(2))) if match else (entity, 0)
    return "/" + path.lstrip("/"), index


def scalar_samples(path: Path | str, entity: str) -> tuple[FloatArray, FloatArray]:
    """Times [s] and values of the ``Scalars`` on ``entity``, sorted by time; shape (n,) each.

    ``entity`` may name one line of a multi-line entity with rerun's instance notation
    (``paths.joint_qd(3)`` is ``plots/joints/j3/qd[#0]``); a plain path reads instance 0.
    Rows without that instance are skipped.
    """
    times: list[np.ndarray] = []
    values: list[np.ndarray] = []
    target, index = _split_instance(entity)
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != target or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        lists = batch.column("Scalars:scalars")
        if isinstance(lists, pa.ChunkedArray):
            lists = lists.combine_chunks()
        starts = np.asarray(lists.offsets)[:-1]  # into lists.values, which ignores slicing
        lengths = np.asarray(lists.value_lengths().fill_null(0))
        present = np.asarray(lists.is_valid()) & (lengths > index)
        flat = np.asarray(lists.values.to_numpy(zero_copy_only=False), dtype=float)
        t_ns = batch.column(paths.TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False)
        times.append(t_ns[present] / 1e9)
        values.append(flat[starts[present] + index])
    if not times:
        return np.zeros(0), np.zeros(0)
    t, v = np.concatenate(times), np.concatenate(values)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]
