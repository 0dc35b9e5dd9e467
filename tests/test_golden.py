"""Golden summaries: every scenario still behaves as it did at the commit in tests/golden/README.md.

Runs each scenario with today's package through the top-level entry only
(``run_scenario(load_scenario(name))``), so it keeps working while the loop's internals change,
and compares the behaviour fields of its summary (tests/golden/extract.py) with the golden file.
The scenarios tagged ``ci`` run by default; the rest are ``slow`` (``pytest -m slow``).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from tests.golden.extract import FIELDS, SAFETY_EVENTS, behaviour, dumps

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"
GOLDEN_NAMES = sorted(p.stem for p in GOLDEN_DIR.glob("*.json"))

Row = tuple[str, Any, Any, str, bool]  # field, golden, actual, tolerance, ok

# field -> (kind, tolerance); every other field of FIELDS must be equal.
TOLERANCES: dict[str, tuple[str, float]] = {
    "path_progress_m": ("rel", 0.01),
    "min_separation_m": ("abs", 0.005),
    "min_footprint_distance_m": ("abs", 0.005),
    "first_workspace_entry_s": ("abs", 0.0025),  # two 1 kHz steps and rounding
    "human_max_speed_m_s": ("abs", 1e-3),
    "sim_time_s": ("abs", 1e-9),
    "robot_max_joint_speed_at_workspace_entry_rad_s": ("abs", 1e-3),
    "robot_max_joint_speed_at_contact_rad_s": ("abs", 1e-3),
}


def _tags(name: str) -> list[str]:
    path = SCENARIO_DIR / f"{name}.toml"
    if not path.exists():  # the run reports the missing scenario
        return []
    return list(tomllib.loads(path.read_text()).get("tags", []))


def _param(name: str) -> Any:
    marks = () if "ci" in _tags(name) else (pytest.mark.slow,)
    return pytest.param(name, id=name, marks=marks)


def _describe(kind: str, tol: float) -> str:
    if kind == "eq":
        return "equal"
    return f"±{tol:g} rel" if kind == "rel" else f"±{tol:g}"


def _matches(golden: Any, actual: Any, kind: str, tol: float) -> bool:
    if kind == "eq" or golden is None or actual is None or isinstance(golden, bool | str):
        return golden == actual
    if not isinstance(actual, int | float) or isinstance(actual, bool):
        return False
    if math.isnan(golden) or math.isnan(actual):
        return math.isnan(golden) and math.isnan(actual)
    scale = abs(golden) if kind == "rel" else 1.0
    return abs(actual - golden) <= tol * scale + 1e-12


def compare(golden: dict[str, Any], actual: dict[str, Any]) -> list[Row]:
    """One row (field, golden, actual, tolerance, ok) per compared figure."""
    rows = []
    for field in FIELDS:
        kind, tol = TOLERANCES.get(field, ("eq", 0.0))
        g, a = golden.get(field), actual.get(field)
        rows.append((field, g, a, _describe(kind, tol), _matches(g, a, kind, tol)))
    g_exp = [(r["key"], r["passed"]) for r in golden.get("expectations", [])]
    a_exp = [(r["key"], r["passed"]) for r in actual.get("expectations", [])]
    keys = [k for k, _ in g_exp] + [k for k, _ in a_exp if k not in dict(g_exp)]
    for key in keys:
        g, a = dict(g_exp).get(key, "absent"), dict(a_exp).get(key, "absent")
        rows.append((f"expect.{key}.passed", g, a, "equal", g == a))
    g_ev, a_ev = golden.get("event_counts", {}), actual.get("event_counts", {})
    for kind in sorted(set(SAFETY_EVENTS) | set(g_ev)):
        g, a = g_ev.get(kind, 0), a_ev.get(kind, 0)
        rows.append((f"events.{kind}", g, a, "equal", g == a))
    return rows


def format_rows(name: str, rows: list[Row]) -> str:
    """The comparison as a table, mismatches marked, for the assertion message."""
    bad = sum(not ok for *_, ok in rows)
    cells = [("field", "golden", "actual", "tolerance", "")]
    cells += [
        (f, json.dumps(g), json.dumps(a), t, "" if ok else "MISMATCH") for f, g, a, t, ok in rows
    ]
    widths = [max(len(c[i]) for c in cells) for i in range(4)]
    lines = [
        "  ".join(c.ljust(w) for c, w in zip(r[:4], widths, strict=True)) + "  " + r[4]
        for r in cells
    ]
    head = f"{name}: {bad} of {len(rows)} figures differ from tests/golden/{name}.json"
    return "\n".join([head, *(line.rstrip() for line in lines)])


@pytest.mark.parametrize("name", [_param(n) for n in GOLDEN_NAMES])
def test_scenario_matches_golden(name: str) -> None:
    from safety_sim.runner import run_scenario
    from safety_sim.scenario import load_scenario

    golden = json.loads((GOLDEN_DIR / f"{name}.json").read_text())
    actual = behaviour(run_scenario(load_scenario(name)))
    rows = compare(golden, actual)
    if not all(ok for *_, ok in rows):
        pytest.fail(format_rows(name, rows), pytrace=False)


def test_every_scenario_has_a_golden_file() -> None:
    names = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
    missing = [n for n in names if n not in GOLDEN_NAMES]
    assert not missing, f"no golden summary for {missing}: make one as tests/golden/README.md says"


def test_golden_files_are_in_canonical_form() -> None:
    for name in GOLDEN_NAMES:
        text = (GOLDEN_DIR / f"{name}.json").read_text()
        golden = json.loads(text)
        assert golden["scenario"] == name
        assert set(golden) == {*FIELDS, "expectations", "event_counts"}, name
        assert text == dumps(golden), f"{name}.json: not written by tests/golden/extract.py"


def test_compare_flags_each_kind_of_mismatch() -> None:
    golden = json.loads((GOLDEN_DIR / "sensor_dropout.json").read_text())
    assert all(ok for *_, ok in compare(golden, golden))
    near = dict(golden, path_progress_m=golden["path_progress_m"] * 1.009)
    near["min_separation_m"] += 0.004
    assert all(ok for *_, ok in compare(golden, near))
    off = dict(golden, path_progress_m=golden["path_progress_m"] * 1.02, contact=True)
    off["min_separation_m"] += 0.006
    off["robot_max_joint_speed_at_workspace_entry_rad_s"] = 0.002
    off["expectations"] = [dict(golden["expectations"][0], passed=False)]
    off["event_counts"] = dict(golden["event_counts"], qp_fallback=1)
    rows = compare(golden, off)
    bad = {f for f, *_, ok in rows if not ok}
    assert bad == {
        "path_progress_m",
        "contact",
        "min_separation_m",
        "robot_max_joint_speed_at_workspace_entry_rad_s",
        f"expect.{golden['expectations'][0]['key']}.passed",
        *(f"expect.{r['key']}.passed" for r in golden["expectations"][1:]),  # now absent
        "events.qp_fallback",
    }
    table = format_rows("sensor_dropout", rows)
    assert "MISMATCH" in table and table.splitlines()[0].startswith("sensor_dropout: ")
