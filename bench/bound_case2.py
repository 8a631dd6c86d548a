"""All 17 bounds of case 2 with an empty cache: the wall time against the 30 min target.

    python bench/bound_case2.py [--workers 2] [--scenario scenarios/case2.toml]

Solves every run of the scenario (morphsim.bounds.bound_scenario) into a temporary
cache, so nothing is reused, and prints per run: s, the study's value where it has one and
the ratio of the two, replay/s, the guesses' values, the iterations and the solve time. Then
the wall time, the sum of the runs' times and their ratio (the parallel speed-up). Exits 1
where a run does not converge, replay/s exceeds 1.3, s is more than 5 % above the study's, or
the wall time exceeds 30 min.
"""

from __future__ import annotations

import argparse
import sys
import tempfile

from morphsim.bounds import bound_scenario
from morphsim.scenario import load_scenario

#: An independent study's bounds (CasADi multiple shooting, 0.1 s inputs; m-5 stopped early).
STUDY = {"nominal": 1.06e-4, "C-50": 0.979, "C+50": 0.117, "C-30": 0.107, "C+30": 0.0293,
         "C-10": 1.25e-3, "Q-25": 0.0495, "Q+25": 0.0118, "m-5": 7.7e-4, "m+5": 5.2e-4}  # fmt: skip
TARGET_S = 30 * 60.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scenario", default="scenarios/case2.toml")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        summary = bound_scenario(scenario, out, args.workers, cache_dir=cache)
    bad = []
    print(f"{'run':<8} {'s':>10} {'study':>9} {'s/study':>8} {'replay/s':>9} "
          f"{'blend 10ms':>10} {'path 10ms':>10} {'iter':>5} {'time s':>7}")  # fmt: skip
    for r in summary["runs"]:
        s, ref = r["bound"], STUDY.get(r["name"])
        g = r["guesses"]
        fmt = lambda v: "-" if v is None else f"{v:.4g}"  # noqa: E731
        ratio = "-" if s is None or ref is None else f"{s / ref:.3f}"
        print(f"{r['name']:<8} {fmt(s):>10} {fmt(ref):>9} {ratio:>8} "
              f"{fmt(r['replay_ratio']):>9} {fmt(g.get('blend (10 ms screen)')):>10} "
              f"{fmt(g.get('path_trim (10 ms screen)')):>10} {r['iterations']:>5} "
              f"{r['solve_time_s']:>7.0f}")  # fmt: skip
        if not r["converged"]:
            bad.append(f"{r['name']} did not converge ({r['status']})")
        elif r["replay_ratio"] is None or r["replay_ratio"] > 1.3:
            bad.append(f"{r['name']}: replay/s {r['replay_ratio']}")
        elif ref is not None and r["name"] != "m-5" and s > 1.05 * ref:
            bad.append(f"{r['name']}: s {s:.4g} is more than 5 % above the study's {ref:.4g}")
    wall = summary["wall_time_s"]
    total = sum(r["solve_time_s"] for r in summary["runs"])
    print(f"wall {wall / 60:.1f} min (target {TARGET_S / 60:.0f}) on {args.workers} workers; "
          f"runs' sum {total / 60:.1f} min; speed-up {total / wall:.2f}")  # fmt: skip
    if wall > TARGET_S:
        bad.append(f"wall time {wall / 60:.1f} min exceeds {TARGET_S / 60:.0f} min")
    for line in bad:
        print(f"FAIL {line}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
