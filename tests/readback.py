"""Test helpers that read an ``.rrd`` back with rerun's chunk reader: what each entity holds,
and whether the file carries a blueprint (safety_sim.recording.readback reads the series)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
from rerun.chunk import RrdReader

from safety_sim.recording import paths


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


def has_blueprint(path: Path | str) -> bool:
    """Whether the file carries a blueprint store (the default layout)."""
    return len(RrdReader(path).blueprints()) > 0
