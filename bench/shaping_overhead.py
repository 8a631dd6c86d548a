"""Benchmark: what command shaping costs a run that commands nothing, and a commanded run's cost.

Run: ``python bench/shaping_overhead.py [--design DIR] [--repeats 7] [--target 1.05]``.

Every paper-mode law now flies through :class:`morphsim.control.command.ShapedLaw`, at rest
until a command moves. For each law, the 40-s case-1 run in-process (``run_closed_loop``),
the bare law against the law wrapped at rest, timed in pairs ``--repeats`` times, which of the
two goes first alternating; the ratio is the median of the pairs' ratios (the machine's speed
swings within minutes, so each pair runs back to back). The states of the two are compared
bit for bit. Beside it, the same run with a +50 m altitude step at 2 s (the shaped transitions
and feedforward), against the bare run. Exits 1 if a run at rest costs more than
``--target`` times the bare law's or differs from it.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from morphsim.aircraft.parameters import load_parameters
from morphsim.control.closed_loop import run_closed_loop
from morphsim.control.command import ShapedLaw
from morphsim.control.data import ControllerData
from morphsim.control.reference import Commands, channel_from_table
from morphsim.control.registry import LAWS, make_law
from morphsim.control.schedule import MorphingSchedule

ROOT = Path(__file__).resolve().parents[1]


def _timed(params, law, morph, commands=None):
    gc.collect()  # the collector's passes over an earlier run's garbage, not this run's
    t = time.perf_counter()
    run = run_closed_loop(params, law, morph, 40.0, 0.002, commands=commands)
    return time.perf_counter() - t, run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--design", type=Path, default=ROOT / "results" / "design")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--target", type=float, default=1.05, help="largest time ratio at rest")
    args = parser.parse_args()
    data = ControllerData.from_controller_artefact(args.design)
    params = load_parameters()
    morph = MorphingSchedule()
    step = {"kind": "step", "time_s": 2.0, "from": data.h0_m, "to": data.h0_m + 50.0}
    climb = Commands(data.V0_mps, data.h0_m, None, channel_from_table("h_ref_m", step))
    print(f"case 1 in-process, 40 s at 2 ms, {args.repeats} pairs in alternation:")
    print(f"{'law':8s} {'bare s':>8s} {'at rest s':>10s} {'ratio':>7s} {'same':>5s} "
          f"{'+50 m step s':>13s} {'ratio':>7s}")  # fmt: skip
    ok = True
    for key in LAWS:
        bare, rest, ratios, shaped = [], [], [], []
        same = True
        for i in range(args.repeats):
            order = [(0, make_law(key, data)), (1, ShapedLaw(make_law(key, data), params=params))]
            timed = dict((side, _timed(params, law, morph))
                         for side, law in (order if i % 2 == 0 else order[::-1]))  # fmt: skip
            (a, r0), (b, r1) = timed[0], timed[1]
            c, _ = _timed(params, ShapedLaw(make_law(key, data), params=params), morph, climb)
            bare.append(a), rest.append(b), shaped.append(c), ratios.append(b / a)
            same &= bool(np.array_equal(r0.states, r1.states))
        ratio = statistics.median(ratios)
        climb_ratio = statistics.median(s / a for s, a in zip(shaped, bare, strict=True))
        ok &= ratio <= args.target and same
        print(f"{key:8s} {statistics.median(bare):8.3f} {statistics.median(rest):10.3f} "
              f"{ratio:7.3f} {'yes' if same else 'NO':>5s} {statistics.median(shaped):13.3f} "
              f"{climb_ratio:7.3f}")  # fmt: skip
    print(
        f"at rest within {args.target:g}x of the bare law and bit for bit: {'ok' if ok else 'MISS'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
