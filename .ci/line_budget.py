#!/usr/bin/env python3
"""Line budget of the package: physical lines (as ``wc -l`` counts them) of its .py files.

    python .ci/line_budget.py [--root DIR] [--report-only]

Budgets: safety_sim/ outside safety_sim/sensing/ 9000 lines, safety_sim/sensing/ 3000; every
file over 600 lines is listed. Exits 1 when a budget is exceeded unless --report-only is given.
The per-file limit is reported, not enforced. Stdlib only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

PACKAGE = "safety_sim"
SENSING = "sensing"
CORE_BUDGET = 9000
SENSING_BUDGET = 3000
FILE_LIMIT = 600


def count_lines(path: Path) -> int:
    data = path.read_bytes()
    return data.count(b"\n") + (1 if data and not data.endswith(b"\n") else 0)


def measure(root: Path) -> tuple[int, int, list[tuple[str, int]]]:
    """(lines outside sensing/, lines in sensing/, [(file, lines) over FILE_LIMIT])."""
    package = root / PACKAGE
    core = sensing = 0
    long_files = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package)
        n = count_lines(path)
        if rel.parts[0] == SENSING:
            sensing += n
        else:
            core += n
        if n > FILE_LIMIT:
            long_files.append((path.relative_to(root).as_posix(), n))
    return core, sensing, long_files


def report(core: int, sensing: int, long_files: list[tuple[str, int]]) -> tuple[str, bool]:
    """The table, and whether every budget is met."""
    rows = [
        (f"{PACKAGE}/ outside {SENSING}/", core, CORE_BUDGET),
        (f"{PACKAGE}/{SENSING}/", sensing, SENSING_BUDGET),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [f"{'lines of':<{width}}  {'count':>6}  {'budget':>6}  status"]
    for label, n, budget in rows:
        status = "ok" if n <= budget else f"OVER by {n - budget}"
        lines.append(f"{label:<{width}}  {n:>6}  {budget:>6}  {status}")
    if long_files:
        lines.append(f"files over {FILE_LIMIT} lines:")
        w = max(len(name) for name, _ in long_files)
        lines.extend(f"  {name:<{w}}  {n:>6}" for name, n in long_files)
    else:
        lines.append(f"no file over {FILE_LIMIT} lines")
    return "\n".join(lines), all(n <= budget for _, n, budget in rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--root",
        type=Path,
        default=Path(__file__).resolve().parent.parent,
        help="the checkout holding safety_sim/ (default: this script's repository)",
    )
    parser.add_argument(
        "--report-only", action="store_true", help="print the table, exit 0 even if over budget"
    )
    args = parser.parse_args(argv)
    if not (args.root / PACKAGE).is_dir():
        print(f"line_budget: no {PACKAGE}/ under {args.root}", file=sys.stderr)
        return 2
    table, met = report(*measure(args.root))
    print(table)
    if met:
        return 0
    print("line budget exceeded" + (" (report only)" if args.report_only else ""))
    return 0 if args.report_only else 1


if __name__ == "__main__":
    raise SystemExit(main())
