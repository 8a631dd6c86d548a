"""Compare every metric of every run of two ``morphsim paper`` (or ``morphsim run``) outputs.

Use it to show that a change leaves the results alone::

    python tools/compare_results.py BEFORE/results AFTER/results  # case1, case1_1ms, case2
    python tools/compare_results.py BEFORE/results AFTER/results --cases case2 --tolerance 1e-9
    python tools/compare_results.py BEFORE/results AFTER/results --cases case1 --tables 1e-9

A metric differs when ``|a - b| > tolerance * max(1, |a|)``; statuses and error texts must be the
same, and NaN equals NaN. With ``--tables TOL`` every run's table (``runs/<run>.csv`` or
``.npz``) is compared too, column by column: the same columns, the same number of samples, and
``max |a - b| <= TOL * max(1, max |a|)`` in each. Prints one summary line per check (and the
first differences) and exits 1 when anything differs or a run is missing on one side, 0
otherwise.
"""

from __future__ import annotations

import argparse
import csv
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


def _table(folder: Path, case: str, name: str) -> tuple[list[str], list[list[float]]]:
    """A run table's columns (``time`` first) and its columns of numbers."""
    runs = folder / case / "runs"
    npz = runs / f"{name}.npz"
    if npz.is_file():
        import numpy as np

        with np.load(npz) as z:
            columns = ["time", *(str(c) for c in z["columns"])]
            data = np.column_stack([z["time"], z["values"]])
        return columns, data.T.tolist()
    with (runs / f"{name}.csv").open(encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[0], [list(map(float, col)) for col in zip(*rows[1:], strict=True)]


def compare_tables(before: Path, after: Path, cases: list[str], tolerance: float) -> list[str]:
    """Differences between the run tables of the two outputs, one line each."""
    out, n_tables, largest = [], 0, 0.0
    for case in cases:
        for name in sorted(_runs(before, case).keys() & _runs(after, case).keys()):
            (ca, a), (cb, b) = _table(before, case, name), _table(after, case, name)
            n_tables += 1
            if ca != cb:
                out.append(f"{case}/{name}: columns {sorted(set(ca) ^ set(cb))} on one side only")
                continue
            for column, x, y in zip(ca, a, b, strict=True):
                if len(x) != len(y):
                    out.append(f"{case}/{name}: {column} has {len(x)} samples, then {len(y)}")
                    continue
                scale = max([1.0, *(abs(v) for v in x if math.isfinite(v))])
                diff = max((abs(u - v) for u, v in zip(x, y, strict=True)), default=0.0)
                largest = max(largest, diff / scale)
                if not diff <= tolerance * scale:
                    out.append(f"{case}/{name}: {column} differs by {diff:.3g} (scale {scale:g})")
    print(
        f"{n_tables} run tables in {', '.join(cases)}: largest difference {largest:.3g} "
        f"(relative to max(1, max |column|)); {len(out)} beyond {tolerance:g}"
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
    parser.add_argument(
        "--tables", type=float, default=None, metavar="TOL", help="compare the run tables too"
    )
    args = parser.parse_args(argv)
    differences = compare(args.before, args.after, args.cases, args.tolerance)
    if args.tables is not None:
        differences += compare_tables(args.before, args.after, args.cases, args.tables)
    for line in differences[:20]:
        print("  " + line)
    return 1 if differences else 0


if __name__ == "__main__":
    sys.exit(main())
