"""The behaviour fields of a run's summary, as kept in the golden files.

Stdlib only and independent of safety_sim's internals, so the same extraction serves the
golden files (made from an old commit's summaries) and tests/test_golden.py (today's runs).

    python tests/golden/extract.py RUNS_DIR   # RUNS_DIR/<scenario>/summary.json -> <scenario>.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

# The safety-relevant event kinds (safety_sim/runner.py); counts are kept zero-filled, so an
# event that newly appears (say a qp_fallback) is a mismatch too.
SAFETY_EVENTS = ("contact", "qp_fallback", "sensor_recovered", "stale_sensor", "workspace_entry")

# Copied as they are: what the run was (a changed scenario file makes the golden file stale,
# not the loop wrong), the verdicts, and the figures compared with a tolerance.
FIELDS = (
    "scenario",
    "controller_mode",
    "sensing_source",
    "timing_rule",
    "seed",
    "sim_time_s",
    "interrupted",
    "workspace_entry",
    "stopped_before_workspace_entry",
    "contact",
    "contact_while_moving",
    "human_respects_v_h",
    "assumption_violated",
    "expectations_passed",
    "qp_fallbacks",
    "stale_events",
    "path_progress_m",
    "min_separation_m",
    "min_footprint_distance_m",
    "first_workspace_entry_s",
    "human_max_speed_m_s",
    "robot_max_joint_speed_at_workspace_entry_rad_s",
    "robot_max_joint_speed_at_contact_rad_s",
)


def behaviour(summary: dict[str, Any]) -> dict[str, Any]:
    """The golden subset of a summary: no wall times, real-time factors, profile or loop."""
    out = {k: summary.get(k) for k in FIELDS}
    out["expectations"] = [
        {"key": row["key"], "passed": row["passed"]} for row in summary.get("expectations", [])
    ]
    counts = summary.get("event_counts", {})
    out["event_counts"] = {k: int(counts.get(k, 0)) for k in SAFETY_EVENTS}
    return out


def dumps(golden: dict[str, Any]) -> str:
    return json.dumps(golden, indent=1, sort_keys=True) + "\n"


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[-1].strip(), file=sys.stderr)
        return 2
    here = Path(__file__).resolve().parent
    for path in sorted(Path(argv[0]).glob("*/summary.json")):
        summary = json.loads(path.read_text())
        (here / f"{summary['scenario']}.json").write_text(dumps(behaviour(summary)))
        print(f"{summary['scenario']}.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
