"""Compare two sweeps of the same samples run by run, e.g. one spec on both plants::

    python tools/compare_sweeps.py results/sweeps/robustness results/sweeps/robustness_lpv

The rows of the two ``results.csv`` are joined on the sample id (the same spec, seed and axes give
the same ids). Per controller it prints how many samples both completed, in how many the two agree
on whether the run holds (|dV| < 1 m/s and |dH| < 1 m, as ``morphsim sweep`` counts), and the
ratio B / A of ``max_abs_dV_mps`` and ``max_abs_dH_m``: median, smallest and largest. Exits 1 when
the two tables share no sample, 0 otherwise.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from morphsim.sweep.runner import read_table
from morphsim.sweep.summary import BOUNDS, holds


def compare(a: dict[str, dict], b: dict[str, dict]) -> list[str]:
    """One line per controller over the samples both tables completed."""
    lines = []
    shared = [i for i in a if i in b]
    for law in dict.fromkeys(a[i]["controller"] for i in shared):
        ids = [i for i in shared if a[i]["controller"] == law]
        ok = [i for i in ids if a[i]["status"] == b[i]["status"] == "ok"]
        agree = sum(holds(a[i]) == holds(b[i]) for i in ok)
        cells = []
        for key in BOUNDS:
            ratios = [float(b[i][key]) / float(a[i][key]) for i in ok if float(a[i][key]) > 0]
            if ratios:
                cells.append(f"{key} B/A median {statistics.median(ratios):.3g} "
                             f"[{min(ratios):.3g}, {max(ratios):.3g}]")  # fmt: skip
        lines.append(f"{law}: {len(ok)} of {len(ids)} completed in both; hold verdicts agree in "
                     f"{agree} of {len(ok)}; {'; '.join(cells)}")  # fmt: skip
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="sweep folder A (holds results.csv)")
    parser.add_argument("b", type=Path, help="sweep folder B")
    args = parser.parse_args(argv)
    a, b = ({r["id"]: r for r in read_table(f / "results.csv")} for f in (args.a, args.b))
    lines = compare(a, b)
    if not lines:
        print(f"compare_sweeps: {args.a} and {args.b} share no sample", file=sys.stderr)
        return 1
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
