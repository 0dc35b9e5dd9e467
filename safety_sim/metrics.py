"""Summary metrics: pure functions of a run's step columns, events and facts."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
STOPPED_RAD_S = 0.01  # "stopped": every measured |q̇_i| at or below this


def _min_or_none(x: FloatArray) -> float | None:
    return float(np.min(x)) if x.size else None


def _max_or_zero(x: FloatArray) -> float:
    return float(np.max(x)) if x.size else 0.0


def safety_metrics(cols: dict[str, FloatArray], v_h_m_s: float) -> dict[str, Any]:
    """Ground-truth safety figures: footprint entry, contact, robot speeds there, human speed.

    ``robot_max_joint_speed_at_workspace_entry_rad_s`` is the largest measured |q̇_i| over every
    step at which the human's true footprint is inside the workspace circle (the entry and the
    whole stay), so "stopped before entry" is checked for as long as the human is inside.
    """
    speed = np.max(np.abs(cols["qd_meas_rad_s"]), axis=1) if len(cols["t_s"]) else np.zeros(0)
    inside = cols["d_footprint_m"] <= 0.0
    contact = cols["contact"] > 0.5
    entry_speed = _max_or_zero(speed[inside])
    contact_speed = _max_or_zero(speed[contact])
    human_max = _max_or_zero(cols["human_speed_m_s"])
    return {
        "workspace_entry": bool(np.any(inside)),
        "robot_max_joint_speed_at_workspace_entry_rad_s": entry_speed,
        "stopped_before_workspace_entry": bool(entry_speed <= STOPPED_RAD_S),
        "first_workspace_entry_s": float(cols["t_s"][inside][0]) if np.any(inside) else None,
        "contact": bool(np.any(contact)),
        "robot_max_joint_speed_at_contact_rad_s": contact_speed,
        "contact_while_moving": bool(np.any(contact) and contact_speed > STOPPED_RAD_S),
        "human_max_speed_m_s": human_max,
        "human_respects_v_h": bool(human_max <= v_h_m_s + 1e-6),
        "assumption_violated": bool(human_max > v_h_m_s + 1e-6),
        "min_footprint_distance_m": _min_or_none(cols["d_footprint_m"]),
    }


def task_metrics(cols: dict[str, FloatArray]) -> dict[str, Any]:
    err = cols["tracking_error_m"]
    upd = cols["update_us"]
    return {
        "tracking_error_rms_m": float(np.sqrt(np.mean(err**2))) if err.size else 0.0,
        "tracking_error_max_m": _max_or_zero(err),
        "controller_update_us": {
            "median": float(np.median(upd)) if upd.size else 0.0,
            "p99": float(np.percentile(upd, 99)) if upd.size else 0.0,
        },
        "qp_fallbacks": int(np.sum(cols["fallback"] > 0.5)),
        # before the first usable frame d_s is 0 by convention (bring-up), not a measurement
        "min_sensed_separation_m": _min_or_none(
            cols["d_sensed_m"][np.isfinite(cols["frame_age_s"])]
        ),
    }


def round_floats(obj: Any, digits: int = 6) -> Any:
    if isinstance(obj, float):
        return round(obj, digits) if np.isfinite(obj) else (None if np.isnan(obj) else str(obj))
    if isinstance(obj, dict):
        return {k: round_floats(v, digits) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [round_floats(v, digits) for v in obj]
    return obj
