"""Time the minimax bound (morphsim.optimal.bound) of case-2 plants, side by side.

    python bench/bound_solve.py                      # nominal, C-10
    python bench/bound_solve.py nominal C-50 --hold 0.1 0.05

Prints one line per (plant, hold): the bound s (m/s and m), IPOPT's status and iterations,
and the wall time of the solve. The plants are case 2's (eq. 72) by name.
"""

from __future__ import annotations

import argparse
import time

from morphsim.aircraft.dynamics import PAPER_CASE2
from morphsim.aircraft.parameters import load_parameters
from morphsim.control.schedule import MorphingSchedule
from morphsim.optimal.bound import BoundProblem, solve_bound


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plants", nargs="*", default=["nominal", "C-10"])
    parser.add_argument("--hold", nargs="+", type=float, default=[0.1], help="input hold, s")
    args = parser.parse_args()
    params = load_parameters()
    for name in args.plants:
        if name not in PAPER_CASE2:
            raise SystemExit(f"plant {name!r} is not one of {sorted(PAPER_CASE2)}")
        for hold in args.hold:
            problem = BoundProblem(params, MorphingSchedule(), PAPER_CASE2[name], hold_s=hold)
            wall = time.perf_counter()
            r = solve_bound(problem)
            s = "none" if r.s is None else f"{r.s:.4g}"
            print(f"{name:>8} hold {hold:g} s: s = {s}, {r.status}, {r.iterations} iterations, "
                  f"{time.perf_counter() - wall:.0f} s")  # fmt: skip


if __name__ == "__main__":
    main()
