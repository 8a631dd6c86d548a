"""Is the input grid fine enough? The bound of case-2 plants at two input holds, side by side.

    python bench/bound_solve.py                          # nominal, C-10 and C-50
    python bench/bound_solve.py C+30 --holds 0.1 0.05 0.025

For each plant (case 2's, eq. 72, by name) it solves the pinned problem of
morphsim.optimal.bound at each hold (0.1 s, the default, and 0.05 s): the first as
`morphsim bound` does (morphsim.bounds.solve_job: both guesses screened, then the FMU's
plant), each finer grid warm-started from the coarser solution (which it contains where the
grids nest). It prints s, the
change against the first hold in %, IPOPT's status and iterations and the wall time. A finer
grid can only lower s; the bound is trusted where halving the hold moves it by < 5 %.
Exits 1 where a solve does not converge or a halving moves s by 5 % or more.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

from morphsim.aircraft.dynamics import PAPER_CASE2
from morphsim.aircraft.parameters import load_parameters
from morphsim.bounds import BoundJob, solve_job
from morphsim.control.schedule import MorphingSchedule
from morphsim.optimal.bound import BoundProblem, BoundResult, resampled_guess, solve_bound


def _staged(name: str, problem: BoundProblem) -> BoundResult:
    """The bound as ``morphsim bound`` solves it, as a :class:`BoundResult`."""
    run, a = solve_job(BoundJob(name, "nonlinear", problem))
    if not run.converged:
        return BoundResult(None, run.status, False, np.zeros(0), np.zeros(0), np.zeros(0),
                           run.iterations, run.solve_time_s)  # fmt: skip
    return BoundResult(run.bound, run.status, True, a["t"], a["x"], a["u"], run.iterations,
                       run.solve_time_s, run.guess)  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plants", nargs="*", default=["nominal", "C-10", "C-50"])
    parser.add_argument("--holds", nargs="+", type=float, default=[0.1, 0.05], help="s")
    args = parser.parse_args()
    params, bad = load_parameters(), []
    for name in args.plants:
        if name not in PAPER_CASE2:
            raise SystemExit(f"plant {name!r} is not one of {sorted(PAPER_CASE2)}")
        base = BoundProblem(params, MorphingSchedule(), PAPER_CASE2[name])
        first = previous = None
        for hold in args.holds:
            problem = replace(base, hold_s=hold)
            wall = time.perf_counter()
            if previous is None:
                r = _staged(name, problem)
            else:
                r = solve_bound(problem, resampled_guess(problem, previous))
            if not r.converged:
                bad.append(f"{name} at {hold:g} s: {r.status}")
                print(f"{name:>8} hold {hold:<6g} s: not converged ({r.status})", flush=True)
                break
            first = first or r
            change = 100 * (r.s - first.s) / first.s
            print(f"{name:>8} hold {hold:<6g} s: s = {r.s:.5g}  change {change:+.2f} %  "
                  f"{r.status}, {r.iterations} iterations, {time.perf_counter() - wall:.0f} s",
                  flush=True)  # fmt: skip
            if previous is not None and abs(r.s - previous.s) >= 0.05 * previous.s:
                bad.append(f"{name}: halving to {hold:g} s moved s by {change:+.1f} %")
            previous = r
    for line in bad:
        print(f"FAIL {line}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
