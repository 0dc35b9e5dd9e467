"""Read a recording back with rerun's own reader (``rerun.chunk.RrdReader``, rerun 0.41).

rerun 0.41 has no ``rerun.dataframe`` module any more; its chunk API reads an ``.rrd`` without a
viewer or a server. Used by the tests and handy to inspect what a run wrote.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from safety_sim.recording import paths
from safety_sim.recording.poses import FloatArray


@dataclass
class EntityContents:
    """What one entity holds in a recording.

    Attributes:
        static_components: component names logged as static (e.g. ``Mesh3D:vertex_positions``).
        temporal_components: component names logged on a timeline.
        temporal_rows: number of rows on the ``sim_time`` timeline (over all its chunks).
    """

    static_components: set[str] = field(default_factory=set)
    temporal_components: set[str] = field(default_factory=set)
    temporal_rows: int = 0


def _components(batch: pa.RecordBatch) -> set[str]:
    out = set()
    for f in batch.schema:
        kind = (f.metadata or {}).get(b"rerun:kind", b"")
        if kind == b"data":
            out.add(f.name)
    return out


def read_entities(path: Path | str) -> dict[str, EntityContents]:
    """Entity path (without the leading ``/``) → what it holds."""
    out: dict[str, EntityContents] = {}
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.lstrip("/")
        contents = out.setdefault(entity, EntityContents())
        comps = _components(chunk.to_record_batch())
        if chunk.is_static:
            contents.static_components |= comps
        else:
            contents.temporal_components |= comps
            if paths.TIMELINE in chunk.timeline_names:
                contents.temporal_rows += chunk.num_rows
    return out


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


def has_blueprint(path: Path | str) -> bool:
    """Whether the file carries a blueprint store (the default layout)."""
    return len(RrdReader(path).blueprints()) > 0
