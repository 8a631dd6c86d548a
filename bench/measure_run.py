"""Benchmark: the scheduled trims a run's metrics need, per sample and vectorized, side by side.

Run: ``python bench/measure_run.py [--design DIR] [--samples 20001] [--repeats 5]``.

``runner.measure`` needs the trim (alpha, elevator, throttle) at every recorded sample of a run
(20,001 for a 40 s case-1 run at 2 ms). It used to call ``ControllerData.trim`` once per sample;
it now calls ``ControllerData.trims`` once. Both are timed in alternation on the same shapes (a
case-1 morph, and points scattered over and beyond the envelope), the medians are printed with
their ratio, and the two results are compared to the last bit (exit 1 if they differ).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _shapes(samples: int) -> tuple[np.ndarray, np.ndarray]:
    """A case-1 morph (lambda 0 -> 1, xi 0.8 -> 0 from 10 s to 20 s of 40 s), then scatter."""
    from morphsim.control.schedule import MorphingSchedule

    schedule = MorphingSchedule()
    times = np.linspace(0.0, 40.0, samples)
    morph = [schedule(float(t)) for t in times]
    rng = np.random.default_rng(0)
    lam = np.concatenate([[m.sweep_ratio for m in morph], rng.uniform(-0.1, 1.1, samples)])
    xi = np.concatenate([[m.span_ratio for m in morph], rng.uniform(-0.1, 0.9, samples)])
    return lam, xi


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--design", default=str(ROOT / "results" / "design"))
    parser.add_argument("--samples", type=int, default=20001)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)

    from morphsim.control.data import ControllerData

    data = ControllerData.from_controller_artefact(args.design)
    lam, xi = _shapes(args.samples)
    timings: dict[str, list[float]] = {"per sample": [], "vectorized": []}
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        each = np.array([data.trim(a, b) for a, b in zip(lam, xi, strict=True)])
        t1 = time.perf_counter()
        at_once = data.trims(lam, xi)
        t2 = time.perf_counter()
        timings["per sample"].append(t1 - t0)
        timings["vectorized"].append(t2 - t1)
    loop, vector = (statistics.median(timings[k]) for k in ("per sample", "vectorized"))
    same = np.array_equal(each, at_once)
    print(f"{lam.size} shapes, median of {args.repeats}:")
    print(f"  per sample  {loop * 1e3:8.2f} ms")
    print(f"  vectorized  {vector * 1e3:8.2f} ms   ({loop / vector:.0f}x faster)")
    print(f"  bit-identical: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
