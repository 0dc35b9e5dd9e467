"""Which step columns (``safety_sim.records.STEP_FIELDS``) become which scalar time series.

Every series is sampled at the control rate (1 kHz): one sample per step. Non-finite samples
(e.g. an infinite t_col before the first sensor reading) are dropped, never sent as inf.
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
class SeriesSpec:
    """One scalar series: ``sign * |col[:, index]|`` (or without the abs) on ``path``.

    Attributes:
        path: entity path.
        column: key into the step columns.
        name: legend label, with the unit.
        color: line colour (RGB).
        index: column of a (n, 7) field, or ``None`` for a scalar field.
        absolute: take ``|value|`` first (the braking envelope is ±|q̇_brake|).
        sign: factor applied last (``-1`` for the lower envelope).
    """

    path: str
    column: str
    name: str
    color: Rgb
    index: int | None = None
    absolute: bool = False
    sign: float = 1.0

    def values(self, columns: Mapping[str, FloatArray]) -> FloatArray:
        """The series' samples [its unit], shape (n,), float64 (may hold non-finite values)."""
        col = np.asarray(columns[self.column], dtype=float)
        v = col[:, self.index] if self.index is not None else col
        if self.absolute:
            v = np.abs(v)
        return self.sign * v if self.sign != 1.0 else v


def _joint_series(j: int) -> tuple[SeriesSpec, ...]:
    i = j - 1
    return (
        SeriesSpec(paths.joint_qd(j), "qd_meas_rad_s", f"q̇{j} [rad/s]", BLUE, index=i),
        SeriesSpec(
            paths.joint_brake_pos(j),
            "qd_brake_rad_s",
            f"+|q̇{j},brake| [rad/s]",
            RED,
            index=i,
            absolute=True,
        ),
        SeriesSpec(
            paths.joint_brake_neg(j),
            "qd_brake_rad_s",
            f"−|q̇{j},brake| [rad/s]",
            RED,
            index=i,
            absolute=True,
            sign=-1.0,
        ),
    )


SCALAR_SERIES: tuple[SeriesSpec, ...] = (
    SeriesSpec(paths.D_SENSED, "d_sensed_m", "d_s [m]", BLUE),
    SeriesSpec(paths.D_TRUE, "d_footprint_m", "d_true (footprint) [m]", GREY),
    SeriesSpec(paths.T_COL, "t_col_s", "t_col [s]", BLUE),
    SeriesSpec(paths.T_STOP, "t_stop_available_s", "t'_stop available [s]", ORANGE),
    SeriesSpec(paths.T_STOP_REQUIRED, "t_stop_required_s", "t_stop required [s]", RED),
    SeriesSpec(paths.V_DES, "v_des_norm_m_s", "‖v_des‖ [m/s]", GREEN),
    SeriesSpec(paths.TRACKING_ERROR, "tracking_error_m", "tracking error [m]", PURPLE),
    SeriesSpec(paths.ALPHA, "alpha", "α (time scaling) [-]", GREY),
    *(s for j in range(1, paths.N_JOINTS + 1) for s in _joint_series(j)),
)
