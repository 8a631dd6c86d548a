"""A scenario in the paper mode and in the preview mode through the FMUs, side by side: each
run against its bound, and the two wall times.

    python bench/preview_case2.py [--scenario scenarios/case2.toml] [--fmus results/fmus]
                                  [--workers 2]

Bounds every run first (morphsim.bounds.bound_scenario; from its cache where solved before),
then plans the scenario's morph (morphsim.plans.nominal_plan; the planning time is printed on
its own, about 0 from the cache), then runs the scenario in each mode
(morphsim.runner.run_scenario, the same workers) and prints per run: each mode's
max(max |dV|, max |dH|) and its ratio to the bound, and each run's wall time (s). Then the
wall time of each mode's runs and
their ratio (planning excluded). Exits 1 where a preview run fails or does not settle, where an
AISMC or LFR-H-infinity preview run is above 3x its bound, or where the preview mode takes more
than 2x the paper mode's time.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from morphsim.bounds import bound_scenario
from morphsim.plans import nominal_plan
from morphsim.runner import run_scenario
from morphsim.scenario import load_scenario

RATIO_LIMIT = 3.0
SPEED_LIMIT = 2.0


def _worst(record) -> float | None:
    m = record.get("metrics")
    return None if m is None else max(m["max_abs_dV_mps"], m["max_abs_dH_m"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="scenarios/case2.toml")
    parser.add_argument("--fmus", default="results/fmus")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    bounds = {r["name"]: r["bound"] for r in bound_scenario(scenario, workers=args.workers)["runs"]}
    run = scenario.overridden(mode="preview").runs()[0]
    plan_started = time.perf_counter()
    _, took = nominal_plan(run.schedule(), scenario.step_s)
    print(f"planning: {took:.1f} s ({time.perf_counter() - plan_started:.1f} s with the lookup)")
    walls, records = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("paper", "preview"):
            wall = time.perf_counter()
            out = run_scenario(scenario.overridden(mode=mode), args.fmus, Path(tmp) / mode,
                               args.workers, figures=False)  # fmt: skip
            walls[mode] = time.perf_counter() - wall
            records[mode] = {r["name"]: r for r in out}
    bad = []
    print(f"{'run':<14} {'bound':>10} {'paper':>10} {'ratio':>8} {'preview':>10} {'ratio':>7} "
          f"{'paper s':>8} {'preview s':>9}")  # fmt: skip
    for name, paper in records["paper"].items():
        preview = records["preview"][name]
        s = bounds.get(paper["variation"])
        a, b = _worst(paper), _worst(preview)
        ra = a / s if a is not None and s else float("nan")
        rb = b / s if b is not None and s else float("nan")
        times = [r.get("wall_time_s") or float("nan") for r in (paper, preview)]
        print(f"{name:<14} {s or float('nan'):>10.4g} {a or float('nan'):>10.4g} {ra:>8.1f} "
              f"{b or float('nan'):>10.4g} {rb:>7.3f} {times[0]:>8.2f} "
              f"{times[1]:>9.2f}")  # fmt: skip
        if preview["status"] != "ok":
            bad.append(f"{name}: preview {preview['status']}: {preview['error']}")
        elif not (preview.get("metrics") or {}).get("settled", False):
            bad.append(f"{name}: the preview run did not settle")
        elif preview["controller"] in ("aismc", "hinf") and not rb <= RATIO_LIMIT:
            bad.append(f"{name}: preview {rb:.2f}x its bound, above {RATIO_LIMIT:g}x")
    ratio = walls["preview"] / walls["paper"]
    print(f"wall time: paper {walls['paper']:.1f} s, preview {walls['preview']:.1f} s "
          f"(planning excluded): {ratio:.2f}x")  # fmt: skip
    if ratio > SPEED_LIMIT:
        bad.append(f"the preview mode takes {ratio:.2f}x the paper mode's time, above "
                   f"{SPEED_LIMIT:g}x")  # fmt: skip
    for line in bad:
        print("FAIL", line)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
