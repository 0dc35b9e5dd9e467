"""Issue 12 point 4's fuzz test: mutated library scenarios (a field deleted, its type swapped, a
non-finite or out-of-range value) either run (exit 0 or 1, with a complete summary) or are
refused in one line with exit 2 and no traceback; nothing else. Deterministic (seeded)."""

from __future__ import annotations

import copy
import json
import math
import tomllib
from typing import Any

import numpy as np

from safety_sim.cli import main
from safety_sim.scenario import SCENARIO_DIR

N_CASES = 300
RUN_S = "0.02"  # the accepted cases run this long: enough to build, step, judge and write
SUMMARY_KEYS = ("scenario", "sim_time_s", "stopped_before_workspace_entry", "expectations")


def _leaves(table: Any, path: tuple = ()) -> list[tuple]:
    """Paths to every scalar (or list of scalars) in a TOML table."""
    out = []
    if isinstance(table, dict):
        for k, v in table.items():
            out += _leaves(v, (*path, k))
    elif isinstance(table, list) and table and isinstance(table[0], dict):
        for i, v in enumerate(table):
            out += _leaves(v, (*path, i))
    else:
        out.append(path)
    return out


def _get(table: Any, path: tuple) -> Any:
    for k in path:
        table = table[k]
    return table


def _mutate(table: dict, rng: np.random.Generator) -> tuple[dict, str]:
    t = copy.deepcopy(table)
    leaves = [p for p in _leaves(t) if p and p[0] not in ("name", "description")]
    path = leaves[rng.integers(len(leaves))]
    parent, key, old = _get(t, path[:-1]), path[-1], _get(t, path)
    kind = ["delete", "type", "nan", "inf", "negative", "huge", "empty"][rng.integers(7)]
    number = math.nan if kind == "nan" else math.inf if kind == "inf" else None
    if kind == "delete":
        del parent[key]
    elif kind == "type":
        parent[key] = "text" if not isinstance(old, str) else 3
    elif kind in ("nan", "inf"):
        parent[key] = [number] * len(old) if isinstance(old, list) else number
    elif kind == "negative" and isinstance(old, int | float) and not isinstance(old, bool):
        parent[key] = -abs(old) - 1
    elif kind == "huge" and isinstance(old, int | float) and not isinstance(old, bool):
        parent[key] = old * 1e6 + 1e6
    else:
        parent[key] = [] if isinstance(old, list) else ""
    return t, f"{kind} {'.'.join(map(str, path))}"


def _toml(value: Any, key: str = "") -> str:
    """A minimal TOML writer for the scenario tables (nan/inf spelt as TOML does)."""

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        return repr(v)

    lines, tables = [], []
    for k, v in value.items():
        if isinstance(v, dict):
            tables.append(f"\n[{key}{k}]\n" + _toml(v, f"{key}{k}."))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            tables += [f"\n[[{key}{k}]]\n" + _toml(item, f"{key}{k}.") for item in v]
        else:
            lines.append(f"{k} = {scalar(v)}")
    return "\n".join(lines) + "".join(tables)


def _cases(n: int) -> list[tuple[str, dict, str]]:
    rng = np.random.default_rng(2026)
    names = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
    out = []
    for i in range(n):
        name = names[i % len(names)]
        table = tomllib.loads((SCENARIO_DIR / f"{name}.toml").read_text())
        out.append((name, *_mutate(table, rng)))
    return out


def _run_cases(cases, tmp_path, capsys) -> dict[str, int]:
    counts = {"exit 0/1": 0, "exit 2": 0}
    for k, (name, table, what) in enumerate(cases):
        path = tmp_path / f"case{k}.toml"
        path.write_text(_toml(table))
        out = tmp_path / f"out{k}"
        code = main(["run", str(path), "--duration", RUN_S, "--no-record", "--quiet",
                     "--out", str(out)])  # fmt: skip
        err = capsys.readouterr().err.strip().splitlines()
        label = f"{name}: {what}"
        if code == 2:
            assert len(err) == 1 and err[0].startswith("safety_sim: error: "), (label, err)
            assert "Traceback" not in "\n".join(err), label
            counts["exit 2"] += 1
        else:
            assert code in (0, 1), (label, code, err)
            summary = json.loads((out / "summary.json").read_text())
            assert all(key in summary for key in SUMMARY_KEYS) and not summary.get("error"), (
                label, summary.get("error"))  # fmt: skip
            counts["exit 0/1"] += 1
    return counts


def test_mutated_scenarios_run_or_are_refused_in_one_line(tmp_path, capsys):
    counts = _run_cases(_cases(N_CASES), tmp_path, capsys)
    with capsys.disabled():
        print(f"\nfuzz: {N_CASES} cases, {counts}")
    assert sum(counts.values()) == N_CASES
    assert counts["exit 2"] > 0 and counts["exit 0/1"] > 0  # both kinds were exercised
