"""Which step columns (``safety_sim.records.STEP_FIELDS``) become which scalar time series.

Every series is sampled at the control rate (1 kHz): one sample per step. Non-finite samples
(e.g. an infinite t_col before the first sensor reading) are dropped, never sent as inf; in a
multi-line entity (a joint's q̇ and its envelope, all finite by construction) a row with any
non-finite value is dropped whole, since every row of an entity must hold all its lines.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from safety_sim.recording import paths
from safety_sim.recording.poses import FloatArray

Rgb = tuple[int, int, int]

BLUE: Rgb = (31, 119, 180)
ORANGE: Rgb = (255, 127, 14)
GREEN: Rgb = (44, 160, 44)
RED: Rgb = (214, 39, 40)
PURPLE: Rgb = (148, 103, 189)
GREY: Rgb = (127, 127, 127)


@dataclass(frozen=True)
class LineSpec:
    """One line of a plot: ``sign * |col[:, index]|`` (or without the abs).

    Attributes:
        column: key into the step columns.
        name: legend label, with the unit.
        color: line colour (RGB).
        index: column of a (n, 7) field, or ``None`` for a scalar field.
        absolute: take ``|value|`` first (the braking envelope is ±|q̇_brake|).
        sign: factor applied last (``-1`` for the lower envelope).
    """

    column: str
    name: str
    color: Rgb
    index: int | None = None
    absolute: bool = False
    sign: float = 1.0

    def values(self, columns: Mapping[str, FloatArray]) -> FloatArray:
        """The line's samples [its unit], shape (n,), float64 (may hold non-finite values)."""
        col = np.asarray(columns[self.column], dtype=float)
        v = col[:, self.index] if self.index is not None else col
        if self.absolute:
            v = np.abs(v)
        return self.sign * v if self.sign != 1.0 else v


@dataclass(frozen=True)
class SeriesSpec:
    """One scalar entity: its lines are sent together, a row of ``len(lines)`` scalars per step.

    Attributes:
        path: entity path.
        lines: the lines, in instance order (line ``k`` is ``paths.instance(path, k)``).
    """

    path: str
    lines: tuple[LineSpec, ...]

    @property
    def columns(self) -> frozenset[str]:
        return frozenset(line.column for line in self.lines)

    def values(self, columns: Mapping[str, FloatArray]) -> FloatArray:
        """Samples, shape (n,) for one line, (n, k) for k lines; float64, maybe non-finite."""
        if len(self.lines) == 1:
            return self.lines[0].values(columns)
        return np.column_stack([line.values(columns) for line in self.lines])


def _single(path: str, column: str, name: str, color: Rgb) -> SeriesSpec:
    return SeriesSpec(path, (LineSpec(column, name, color),))


def _joint_series(j: int) -> SeriesSpec:
    """q̇_j inside its braking envelope (the run's model) and Table I's beside it: instances
    ``paths.QD``, ``BRAKE_POS``, ``BRAKE_NEG``, ``TABLE1_POS``, ``TABLE1_NEG``."""
    i = j - 1
    lines = {
        paths.QD: LineSpec("qd_meas_rad_s", f"q̇{j} [rad/s]", BLUE, index=i),
        paths.BRAKE_POS: LineSpec(
            "qd_brake_rad_s", f"+|q̇{j},brake| [rad/s]", RED, index=i, absolute=True
        ),
        paths.BRAKE_NEG: LineSpec(
            "qd_brake_rad_s", f"−|q̇{j},brake| [rad/s]", RED, index=i, absolute=True, sign=-1.0
        ),
        paths.TABLE1_POS: LineSpec(
            "qd_brake_table1_rad_s", f"+|q̇{j},brake| Table I [rad/s]", GREY, index=i
        ),
        paths.TABLE1_NEG: LineSpec(
            "qd_brake_table1_rad_s", f"−|q̇{j},brake| Table I [rad/s]", GREY, index=i, sign=-1.0
        ),
    }
    return SeriesSpec(paths.joint_velocity(j), tuple(lines[k] for k in sorted(lines)))


SCALAR_SERIES: tuple[SeriesSpec, ...] = (
    _single(paths.D_SENSED, "d_sensed_m", "d_s [m]", BLUE),
    _single(paths.D_TRUE, "d_footprint_m", "d_true (footprint) [m]", GREY),
    _single(paths.T_COL, "t_col_s", "t_col [s]", BLUE),
    _single(paths.T_STOP, "t_stop_available_s", "t'_stop available [s]", ORANGE),
    _single(paths.T_STOP_REQUIRED, "t_stop_required_s", "t_stop required [s]", RED),
    _single(paths.V_DES, "v_des_norm_m_s", "‖v_des‖ [m/s]", GREEN),
    _single(paths.TRACKING_ERROR, "tracking_error_m", "tracking error [m]", PURPLE),
    _single(paths.ALPHA, "alpha", "α (time scaling) [-]", GREY),
    *(_joint_series(j) for j in range(1, paths.N_JOINTS + 1)),
)
