"""Compare every metric of every run of two ``morphsim paper`` (or ``morphsim run``) outputs.

Use it to show that a change leaves the results alone::

    python tools/compare_results.py BEFORE/results AFTER/results  # case1, case1_1ms, case2
    python tools/compare_results.py BEFORE/results AFTER/results --cases case2 --tolerance 1e-9

A metric differs when ``|a - b| > tolerance * max(1, |a|)``; statuses and error texts must be the
same, and NaN equals NaN. Prints one summary line (and the first differences) and exits 1 when
anything differs or a run is missing on one side, 0 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def _runs(folder: Path, case: str) -> dict[str, dict]:
    path = folder / case / "results.json"
    try:
        return {r["name"]: r for r in json.loads(path.read_text("utf-8"))["runs"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        sys.exit(f"compare_results: {path} is not a results file: {exc}")


def _differs(a, b, tolerance: float) -> bool:
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool):
        if math.isnan(a) or math.isnan(b):
            return not (math.isnan(a) and math.isnan(b))
        return abs(a - b) > tolerance * max(1.0, abs(a))
    return a != b


def compare(before: Path, after: Path, cases: list[str], tolerance: float) -> list[str]:
    """Differences between the two outputs, one line each (empty: identical to ``tolerance``)."""
    out, n_values, n_runs, largest = [], 0, 0, 0.0
    for case in cases:
        a, b = _runs(before, case), _runs(after, case)
        out += [f"{case}/{name}: only in {before}" for name in sorted(a.keys() - b.keys())]
        out += [f"{case}/{name}: only in {after}" for name in sorted(b.keys() - a.keys())]
        for name in sorted(a.keys() & b.keys()):
            n_runs += 1
            ra, rb = a[name], b[name]
            for key in ("status", "error"):
                if ra.get(key) != rb.get(key):
                    out.append(f"{case}/{name}: {key} {ra.get(key)!r} -> {rb.get(key)!r}")
            ma, mb = ra.get("metrics") or {}, rb.get("metrics") or {}
            for key in sorted(ma.keys() | mb.keys()):
                x, y = ma.get(key), mb.get(key)
                n_values += 1
                if isinstance(x, float) and isinstance(y, float) and math.isfinite(x + y):
                    largest = max(largest, abs(x - y) / max(1.0, abs(x)))
                if _differs(x, y, tolerance):
                    out.append(f"{case}/{name}: {key} {x!r} -> {y!r}")
    print(
        f"{n_values} metric values of {n_runs} runs in {', '.join(cases)}: largest difference "
        f"{largest:.3g} (relative to max(1, |value|)); {len(out)} beyond {tolerance:g}"
    )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path, help="results folder before the change")
    parser.add_argument("after", type=Path, help="results folder after the change")
    parser.add_argument(
        "--cases", nargs="+", default=["case1", "case1_1ms", "case2"], help="scenario folders"
    )
    parser.add_argument("--tolerance", type=float, default=1e-12, help="relative tolerance")
    args = parser.parse_args(argv)
    differences = compare(args.before, args.after, args.cases, args.tolerance)
    for line in differences[:20]:
        print("  " + line)
    return 1 if differences else 0


if __name__ == "__main__":
    sys.exit(main())
