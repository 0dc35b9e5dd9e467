"""safety_sim.recording.columns and what the recorder sends with it, read back from the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from safety_sim.recording import RerunRecorder, columns, paths
from safety_sim.recording.readback import scalar_samples
from safety_sim.recording.series import SCALAR_SERIES
from safety_sim.recording.static_scene import FLOOR_Z_M
from safety_sim.records import STEP_FIELDS, FrameRecord
from tests.readback import read_entities

RNG = np.random.default_rng(7)


def _arrays(cols: rr.ComponentColumn | list[rr.ComponentColumn]) -> list[pa.Array]:
    return [c.as_arrow_array() for c in (cols if isinstance(cols, list) else [cols])]


def _same(ours: rr.ComponentColumn | list[rr.ComponentColumn], theirs: object) -> None:
    """Same descriptors, arrow types and values as rerun's own ``.columns()`` helpers."""
    theirs = list(theirs)  # type: ignore[call-overload]
    assert [c.component_descriptor() for c in (ours if isinstance(ours, list) else [ours])] == [
        c.component_descriptor() for c in theirs
    ]
    for a, b in zip(_arrays(ours), _arrays(theirs), strict=True):
        assert a.type == b.type
        assert a.equals(b)


@pytest.mark.parametrize("shape", [(6,), (6, 3), (0,)])
def test_scalars_match_rerun(shape: tuple[int, ...]) -> None:
    v = RNG.normal(size=shape)
    _same(columns.scalars(v), rr.Scalars.columns(scalars=v))


def test_body_transforms_match_rerun() -> None:
    p, q = RNG.normal(size=(2, 5, 3)), RNG.normal(size=(2, 5, 4))
    for k, ours in enumerate(columns.body_transforms(p, q)):
        _same(ours, rr.Transform3D.columns(translation=p[k], quaternion=q[k]))


def test_points_and_strips_match_rerun_with_empty_rows() -> None:
    pts = RNG.normal(size=(9, 3))
    lengths = [4, 0, 5]
    _same(
        columns.points(pts, columns.offsets(lengths)),
        rr.Points3D.columns(positions=pts).partition(lengths),
    )
    strips = [RNG.normal(size=(3, 3)), RNG.normal(size=(6, 3))]
    _same(
        columns.strips(np.vstack(strips), columns.offsets([3, 6]), columns.offsets([1, 0, 1])),
        rr.LineStrips3D.columns(strips=strips).partition([1, 0, 1]),
    )


def _steps(n: int, t0_s: float = 0.0) -> dict[str, np.ndarray]:
    cols = {
        k: RNG.normal(size=(n, w)) if w > 1 else RNG.normal(size=n) for k, w in STEP_FIELDS.items()
    }
    cols["t_s"] = t0_s + np.arange(n) * 1e-3
    return cols


def _static(path: Path, entity: str, component: str) -> list:
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/" + entity and chunk.is_static:
            batch = chunk.to_record_batch()
            if component in batch.schema.names:
                return batch.column(component).to_pylist()[-1]
    raise AssertionError(f"no static {component} on {entity}")


def test_joint_entity_holds_velocity_and_envelope_with_a_legend(tmp_path: Path) -> None:
    path = tmp_path / "joints.rrd"
    batches = [_steps(100, 0.1 * k) for k in range(3)]
    with RerunRecorder(path) as rec:
        for b in batches:
            rec.on_steps(b)
    cols = {k: np.concatenate([b[k] for b in batches]) for k in batches[0]}
    entities = read_entities(path)
    for j in range(1, paths.N_JOINTS + 1):
        entity = paths.joint_velocity(j)
        assert entities[entity].temporal_rows == 300
        assert _static(path, entity, "SeriesLines:names") == [
            f"q̇{j} [rad/s]",
            f"+|q̇{j},brake| [rad/s]",
            f"−|q̇{j},brake| [rad/s]",
            f"+|q̇{j},brake| Table I [rad/s]",
            f"−|q̇{j},brake| Table I [rad/s]",
        ]
        assert len(set(_static(path, entity, "SeriesLines:colors"))) == 3  # blue, red, grey
        t, qd = scalar_samples(path, paths.joint_qd(j))
        _, up = scalar_samples(path, paths.joint_brake_pos(j))
        _, lo = scalar_samples(path, paths.joint_brake_neg(j))
        np.testing.assert_allclose(t, cols["t_s"], atol=1e-9)
        np.testing.assert_array_equal(qd, cols["qd_meas_rad_s"][:, j - 1])
        np.testing.assert_array_equal(up, np.abs(cols["qd_brake_rad_s"][:, j - 1]))
        np.testing.assert_array_equal(lo, -up)
        _, table1 = scalar_samples(path, paths.instance(entity, paths.TABLE1_POS))
        np.testing.assert_array_equal(table1, cols["qd_brake_table1_rad_s"][:, j - 1])
    # A plain entity path reads its first line; a line that does not exist reads nothing.
    np.testing.assert_array_equal(
        scalar_samples(path, paths.joint_velocity(2))[1], cols["qd_meas_rad_s"][:, 1]
    )
    assert len(scalar_samples(path, paths.instance(paths.joint_velocity(2), 5))[0]) == 0
    # Each single-line series keeps its own legend entry.
    for spec in SCALAR_SERIES:
        assert len(_static(path, spec.path, "SeriesLines:names")) == len(spec.lines)


def test_a_non_finite_value_drops_its_whole_joint_row(tmp_path: Path) -> None:
    path = tmp_path / "nan.rrd"
    cols = _steps(10)
    cols["qd_brake_rad_s"][4, 2] = np.inf  # joint 3
    with RerunRecorder(path) as rec:
        rec.on_steps(cols)
    t3, _ = scalar_samples(path, paths.joint_qd(3))
    np.testing.assert_allclose(t3, np.delete(cols["t_s"], 4), atol=1e-9)
    assert len(scalar_samples(path, paths.joint_qd(2))[0]) == 10


def _positions(path: Path, entity: str) -> list[np.ndarray]:
    """Per temporal row, the (k, 3) points of ``Points3D:positions`` or line strip points."""
    rows: list[np.ndarray] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != "/" + entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        name = next(
            n for n in ("Points3D:positions", "LineStrips3D:strips") if n in batch.schema.names
        )
        for row in batch.column(name).to_pylist():
            if name == "LineStrips3D:strips":
                row = [p for strip in row for p in strip]
            rows.append(np.array(row, dtype=float).reshape(-1, 3))
    return rows


def test_frame_overlays_are_stored_per_frame(tmp_path: Path) -> None:
    path = tmp_path / "frames.rrd"
    human = RNG.normal(size=(11, 3))
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    frames = [
        FrameRecord(
            0.0,
            np.zeros((1, 3)),
            np.zeros((1, 4)),
            human,
            ellipse_xy_m=square,
            nearest_xy_m=np.ones(2),
        ),
        FrameRecord(1 / 30, np.zeros((1, 3)), np.zeros((1, 4))),  # nothing: clears the overlays
    ]
    with RerunRecorder(path, human_stride=4) as rec:
        for f in frames:
            rec.on_frame(f)
    pts = _positions(path, paths.HUMAN_POINTS)
    assert len(pts) == 2 and len(pts[1]) == 0
    np.testing.assert_allclose(pts[0], human[::4], rtol=1e-6)  # stored as float32
    outline = _positions(path, paths.ELLIPSE)
    assert len(outline) == 2 and len(outline[1]) == 0
    np.testing.assert_allclose(outline[0][:, :2], np.vstack([square, square[:1]]))  # closed
    np.testing.assert_allclose(outline[0][:, 2], FLOOR_Z_M, rtol=1e-6)
    nearest = _positions(path, paths.NEAREST_POINT)
    np.testing.assert_allclose(nearest[0], [[1.0, 1.0, FLOOR_Z_M]], rtol=1e-6)
    assert len(nearest[1]) == 0
