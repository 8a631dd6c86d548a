"""Benchmark: the batch engine against the FMU engine on a robustness sweep, side by side.

Run: ``python bench/sweep_engines.py [--fmus DIR] [--samples 1000] [--fmu-samples 1000]
[--compare 24] [--workers 2] [--plant nonlinear|lpv]``.

The sweep is ``scenarios/sweeps/robustness.toml`` widened to ``--samples`` Latin-hypercube
samples (half AISMC, half LFR-H-infinity; 40 s runs on the paper's morph):

* the batch engine runs all of them (``--engine batch``: vectorized lanes of the FMUs' kernels,
  a random 2 % re-run through the FMUs and compared, inside the timed wall);
* the FMU engine runs the first ``--fmu-samples`` of them (every sample through the FMU
  co-simulation); the time for ``--samples`` is that wall scaled by the run count when fewer;
* the first ``--compare`` samples of each engine are compared metric by metric.

Targets (issue 17, the nonlinear plant): 1000 runs on 2 workers in <= 1 min with the batch
engine and <= 15 min with the FMU engine; every compared metric within the validation
tolerance. Exits 1 on a miss. ``--plant lpv`` flies the same samples on the LPV plant against
the same targets.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BATCH_TARGET_S, FMU_TARGET_S = 60.0, 900.0


def _spec(samples: int, controllers: list[str], plant: str = "nonlinear"):
    import tomllib

    from morphsim.sweep.spec import parse_sweep

    data = tomllib.loads((ROOT / "scenarios" / "sweeps" / "robustness.toml").read_text())
    data["sampling"]["samples"] = math.ceil(samples / len(controllers))
    data["controllers"] = controllers
    data["plant"] = plant
    return parse_sweep(data)


def main(argv: list[str] | None = None) -> int:
    from morphsim.analysis.metrics import METRIC_KEYS
    from morphsim.sweep.runner import VALIDATION_TOLERANCE, read_table, run_sweep

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmus", type=Path, default=ROOT / "results" / "fmus")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--fmu-samples", type=int, default=1000)
    parser.add_argument("--compare", type=int, default=24)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--plant", choices=("nonlinear", "lpv"), default="nonlinear")
    args = parser.parse_args(argv)
    spec = _spec(args.samples, ["aismc", "hinf"], args.plant)
    print(f"the robustness sweep on the {args.plant} plant")
    samples = spec.draw()
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        batch = run_sweep(spec, args.fmus, tmp / "batch", workers=args.workers, progress=False,
                          engine="batch")  # fmt: skip
        batch_s = time.perf_counter() - t0
        check = batch["validation"]
        verdict = "agree" if check["passed"] else "DISAGREE"
        print(
            f"batch engine: {len(samples)} runs of 40 s on {args.workers} workers in "
            f"{batch_s:.1f} s (validation included: {check['runs']} FMU runs, {verdict}); "
            f"{batch['failed']} failed"
        )
        for line in check["ill_conditioned"]:
            print(f"  beyond the tolerance on an ill-conditioned run: {line}")
        for line in check["mismatches"]:
            print(f"  mismatch: {line}")
        ok &= check["passed"] and batch_s <= BATCH_TARGET_S
        hit = "ok" if batch_s <= BATCH_TARGET_S else "MISS"
        print(f"  target <= {BATCH_TARGET_S:.0f} s: {hit}")

        # The FMU engine on the first samples of each controller, in the spec's order.
        n = min(args.fmu_samples, len(samples))
        head = {s.id for s in samples[: n // 2]} | {
            s.id for s in [s for s in samples if s.controller == "hinf"][: n - n // 2]
        }
        sub = _subset(spec, head)
        t0 = time.perf_counter()
        fmu = run_sweep(sub, args.fmus, tmp / "fmu", workers=args.workers, progress=False)
        fmu_s = time.perf_counter() - t0
        scaled = fmu_s * len(samples) / max(fmu["ran"], 1)
        note = " (scaled)" if fmu["ran"] < len(samples) else ""
        print(
            f"FMU engine: {fmu['ran']} runs on {args.workers} workers in {fmu_s:.1f} s "
            f"({60 * fmu['ran'] / fmu_s:.1f} runs/min); {len(samples)} runs: "
            f"{scaled / 60:.1f} min{note}"
        )
        ok &= scaled <= FMU_TARGET_S
        hit = "ok" if scaled <= FMU_TARGET_S else "MISS"
        print(f"  target <= {FMU_TARGET_S / 60:.0f} min: {hit}")
        print(f"  batch engine {scaled / batch_s:.1f}x the FMU engine's throughput")

        rows = {r["id"]: r for r in read_table(tmp / "batch" / "results.csv")}
        ref = {r["id"]: r for r in read_table(tmp / "fmu" / "results.csv")}
        ids = [s.id for s in samples if s.id in ref][: args.compare]
        rtol, atol = VALIDATION_TOLERANCE["rtol"], VALIDATION_TOLERANCE["atol"]
        worst: dict[str, float] = dict.fromkeys(METRIC_KEYS, 0.0)
        misses = 0
        for sid in ids:
            a, b = rows[sid], ref[sid]
            misses += a["status"] != b["status"]
            for key in METRIC_KEYS:
                if a[key] in ("", None) or b[key] in ("", None):
                    continue
                x, y = float(a[key]), float(b[key])
                worst[key] = max(worst[key], abs(x - y) / max(abs(y), atol))
                misses += not abs(x - y) <= rtol * abs(y) + atol
        print(f"agreement on {len(ids)} runs (tolerance rtol {rtol:g}, atol {atol:g}): "
              f"{misses} beyond it")  # fmt: skip
        for key, value in worst.items():
            print(f"  {key:<22} largest relative difference {value:.2e}")
        ok &= misses == 0 and len(ids) == min(args.compare, len(ref))
    return 0 if ok else 1


def _subset(spec, ids: set[str]):
    """``spec`` restricted to the samples ``ids`` (the same ids, so the rows compare)."""
    picked = [s for s in spec.draw() if s.id in ids]

    class Subset(type(spec)):
        def draw(self):
            return picked

    return Subset(**{f: getattr(spec, f) for f in spec.__dataclass_fields__})


if __name__ == "__main__":
    sys.exit(main())
