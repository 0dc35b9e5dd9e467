"""Expectations written in scenario files, checked against a run's summary.

``key = true/false`` asserts a boolean summary field; ``min_<field> = x`` and ``max_<field> = x``
bound a numeric one (``min_path_progress_m = 1.5`` means path_progress_m ≥ 1.5).
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Any

from safety_sim.errors import ScenarioError

BOOL_FIELDS = (
    "workspace_entry",
    "stopped_before_workspace_entry",
    "contact",
    "contact_while_moving",
    "human_respects_v_h",
    "assumption_violated",
)
NUMERIC_FIELDS = (
    "path_progress_m",
    "tracking_error_rms_m",
    "tracking_error_max_m",
    "min_separation_m",
    "min_sensed_separation_m",
    "robot_max_joint_speed_at_workspace_entry_rad_s",
    "robot_max_joint_speed_at_contact_rad_s",
    "human_max_speed_m_s",
    "qp_fallbacks",
    "real_time_factor",
    "sensed_error_max_m",
    "stale_events",
)
# The bounds on a numeric field by key prefix: the test (actual, expected) and its symbol.
BOUNDS = {"min": (operator.ge, ">="), "max": (operator.le, "<=")}


def split_key(key: str) -> tuple[str, str]:
    """``("min" | "max", field)`` of a bound's key, ``("eq", key)`` of a boolean's; raises
    ScenarioError for any other key."""
    prefix, _, name = key.partition("_")
    if prefix in BOUNDS and name in NUMERIC_FIELDS:
        return prefix, name
    if key in BOOL_FIELDS:
        return "eq", key
    allowed = list(BOOL_FIELDS) + [f"min_/max_{f}" for f in NUMERIC_FIELDS]
    raise ScenarioError(f"expect.{key}: unknown expectation; allowed {', '.join(allowed)}")


def validate_expectations(expect: dict[str, Any]) -> None:
    for key, value in expect.items():
        op, _ = split_key(key)
        if op == "eq" and not isinstance(value, bool):
            raise ScenarioError(f"expect.{key}: expected true or false, got {value!r}")
        if op != "eq" and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise ScenarioError(f"expect.{key}: expected a number, got {value!r}")


@dataclass(frozen=True)
class ExpectationResult:
    key: str
    expected: Any
    actual: Any
    passed: bool


def check_expectations(expect: dict[str, Any], summary: dict[str, Any]) -> list[ExpectationResult]:
    """One result per expectation; a figure missing from the summary (None) fails."""
    results = []
    for key, expected in expect.items():
        op, name = split_key(key)
        actual = summary.get(name)
        if actual is None:
            passed = False
        elif op == "eq":
            passed = bool(actual) == expected
        else:
            passed = BOUNDS[op][0](actual, expected)
        results.append(ExpectationResult(key, expected, actual, passed))
    return results
