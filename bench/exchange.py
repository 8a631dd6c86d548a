"""Benchmark: the exchange and record of one communication point, before and after the lean path,
side by side in one process on case 1 (schedule, aircraft, AISMC through the FMUs).

Run: ``python bench/exchange.py [--fmus DIR] [--design DIR] [--points 5000] [--repeats 5]
[--runs 1]``.

Three ways, each timed ``--repeats`` times in alternation over ``--points`` exchanges and
records at a point 1 s into the run (the median is kept):

* before: the master as it was, one fmpy get/set pair per batch of consecutive connections
  between two FMUs (fmpy's wrappers: ctypes arrays built and the status checked at every call),
  the recorder reading every output again through fmpy, and pythonfmu's per-variable
  ``Fmi2Slave.get_real``/``set_real`` in the FMUs;
* lean master, per-variable adapter: :mod:`morphsim.cosim.exchange` (one prebuilt ctypes call
  per FMU, the record copied from what the exchange fetched), pythonfmu's get/set in the FMUs;
* after: the lean master and ``MorphsimSlave``'s get/set plans.

Then ``--runs`` 40-s case-1 runs (``morphsim.cosim.simulate``) before and after, with the
tables compared bit for bit.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

_GETTERS = {"Real": "getReal", "Integer": "getInteger", "Boolean": "getBoolean"}
_SETTERS = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean"}


# Before: the master's exchange and recorder as they were ---------------------------------------
def _old_batches(system, connections, merge_self: bool) -> list:
    """(get, source vrs, set, target vrs) per run of consecutive connections of one type
    between the same two components, as the master batched them."""
    groups: list[list] = []
    last = None
    for c in connections:
        key = (c.source, c.target, c.type)
        if key == last and (merge_self or c.source != c.target):
            groups[-1].append(c)
        else:
            groups.append([c])
        last = key
    out = []
    for members in groups:
        first = members[0]
        get = getattr(system.slaves[first.source].fmu, _GETTERS[first.type])
        if any((c.factor, c.offset) != (1.0, 0.0) for c in members):
            raw, fo = get, [(c.factor, c.offset) for c in members]

            def get(vrs, raw=raw, fo=fo):
                return [f * v + o for (f, o), v in zip(fo, raw(vrs), strict=True)]

        put = getattr(system.slaves[first.target].fmu, _SETTERS[first.type])
        out.append((get, [c.source_vr for c in members], put, [c.target_vr for c in members]))
    return out


class OldGaussSeidel:
    """The Gauss-Seidel exchange as it was: a get/set pair per batch, through fmpy."""

    name = "Gauss-Seidel in dependency order (batches through fmpy)"

    def __init__(self, system, record: bool = False) -> None:
        from morphsim.cosim.algorithms import GaussSeidel, dependency_order
        from morphsim.cosim.exchange import Readings

        self.system = system
        self._batches = _old_batches(system, dependency_order(system), merge_self=False)
        self.readings = Readings()  # nothing in it: the old recorder asks the FMUs
        self._step = GaussSeidel.step

    def exchange(self) -> None:
        for get, svrs, put, dvrs in self._batches:
            put(dvrs, get(svrs))

    def step(self, t: float, h: float):
        return self._step(self, t, h)


def _old_recorder():
    from morphsim.cosim.observers import Recorder

    class OldRecorder(Recorder):
        """Every output read again through fmpy at every point, one get per component and
        type, as the recorder did."""

        def start(self, system, points, readings=None) -> None:
            self.columns, self.types, self._gets = [], [], []
            for s in system.slaves:
                for kind in ("Real", "Integer", "Boolean", "Enumeration"):
                    names = [o for o in s.outputs if s.types.get(o) == kind]
                    if names:
                        get = getattr(s.fmu, _GETTERS.get(kind, "getInteger"))
                        a = len(self.columns)
                        self._gets.append((get, [s.vr[o] for o in names], a, a + len(names)))
                        self.columns += [f"{s.name}.{o}" for o in names]
                        self.types += [kind] * len(names)
            self.times = np.full(points, math.nan)
            self.values = np.full((points, len(self.columns)), math.nan)
            self.texts, self.text_columns, self.count = [], [], 0

        def observe(self, t: float) -> None:
            k = self.count
            self.times[k] = t
            for get, vrs, a, b in self._gets:
                self.values[k, a:b] = get(vrs)
            self.count += 1

    return OldRecorder()


@contextlib.contextmanager
def _per_variable_adapters() -> Iterator[None]:
    """The loaded FMUs' MorphsimSlave with pythonfmu's per-variable get_real/set_real."""
    from pythonfmu import Fmi2Slave

    adapters = [m.MorphsimSlave for n, m in sys.modules.items() if n.endswith(".fmu_common")]
    saved = [(a, a.__dict__["get_real"], a.__dict__["set_real"]) for a in adapters]
    for a in adapters:
        a.get_real, a.set_real = Fmi2Slave.get_real, Fmi2Slave.set_real
    try:
        yield
    finally:
        for a, get, put in saved:
            a.get_real, a.set_real = get, put


# Timing ------------------------------------------------------------------------------------------
def _ready(ssp: Path, seconds: float):
    """The system loaded, initialized and run ``seconds`` with the lean master."""
    from morphsim.cosim.algorithms import GaussSeidel
    from morphsim.cosim.system import load

    system = load(ssp)
    coupling = GaussSeidel(system)
    for s in system.slaves:
        s.fmu.setupExperiment(startTime=0.0, stopTime=40.0)
        s.fmu.enterInitializationMode()
    coupling.exchange()
    for s in system.slaves:
        s.fmu.exitInitializationMode()
    t, h = 0.0, 0.002
    for _ in range(round(seconds / h)):
        coupling.exchange()
        coupling.step(t, h)
        t += h
    return system, t


def _per_point(system, t: float, points: int, old_master: bool) -> Callable[[], float]:
    """A timer of ``points`` exchanges and records at ``t``: µs per point."""
    from morphsim.cosim.algorithms import GaussSeidel
    from morphsim.cosim.observers import Recorder

    if old_master:
        coupling, recorder = OldGaussSeidel(system), _old_recorder()
        recorder.start(system, points)
    else:
        coupling, recorder = GaussSeidel(system, record=True), Recorder()
        recorder.start(system, points, coupling.readings)

    def timed() -> float:
        recorder.count = 0
        start = time.perf_counter()
        for _ in range(points):
            coupling.exchange()
            recorder.observe(t)
        return (time.perf_counter() - start) / points * 1e6

    return timed


def _bench_points(ssp: Path, points: int, repeats: int) -> dict[str, float]:
    system, t = _ready(ssp, 1.0)
    try:
        ways = {
            "before (batches via fmpy, recorder re-reads, per-variable adapter)": (True, False),
            "lean master, per-variable adapter": (False, False),
            "after (lean master, adapter plans)": (False, True),
        }
        timers = {name: _per_point(system, t, points, old) for name, (old, _) in ways.items()}
        times: dict[str, list[float]] = {name: [] for name in ways}
        for _ in range(repeats):
            for name, (_, plans) in ways.items():
                with contextlib.nullcontext() if plans else _per_variable_adapters():
                    times[name].append(timers[name]())
        return {name: statistics.median(v) for name, v in times.items()}
    finally:
        system.close()


def _run(ssp: Path, old: bool):
    from morphsim.cosim import algorithms
    from morphsim.cosim.execution import simulate
    from morphsim.cosim.system import load

    system = load(ssp)
    try:
        start = time.perf_counter()
        if old:
            algorithms.ALGORITHMS["before"] = OldGaussSeidel
            try:
                with _per_variable_adapters():
                    result = simulate(system, step=0.002, algorithm="before",
                                      observers=[_old_recorder()])  # fmt: skip
            finally:
                del algorithms.ALGORITHMS["before"]
        else:
            result = simulate(system, step=0.002)
        return time.perf_counter() - start, result
    finally:
        system.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmus", type=Path, help="folder of built FMUs (default: build now)")
    parser.add_argument("--design", type=Path, default=ROOT / "results" / "design")
    parser.add_argument("--points", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--runs", type=int, default=1, help="40-s runs each way (0: none)")
    args = parser.parse_args(argv)
    from morphsim.scenario import export_ssp, load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        fmus = args.fmus
        if fmus is None:
            from morphsim.paper import load_build_fmus

            fmus = Path(tmp) / "fmus"
            load_build_fmus().build_all(fmus, args.design)
        case1 = load_scenario(ROOT / "scenarios" / "case1.toml")
        ssp = dict((r.controller, p) for r, p in export_ssp(case1, fmus, Path(tmp) / "ssp"))
        ssp = ssp["aismc"]
        medians = _bench_points(ssp, args.points, args.repeats)
        print(f"case 1, AISMC: exchange + record per communication point, "
              f"median of {args.repeats} x {args.points} points")  # fmt: skip
        base = next(iter(medians.values()))
        for name, us in medians.items():
            print(f"  {name:<68}{us:>8.1f} us {base / us:>6.2f}x")
        ok = True
        if args.runs:
            walls: dict[str, list[float]] = {"before": [], "after": []}
            tables = {}
            for _ in range(args.runs):
                for way in walls:
                    wall, result = _run(ssp, old=way == "before")
                    walls[way].append(wall)
                    tables[way] = result
            before, after = (statistics.median(walls[w]) for w in ("before", "after"))
            same = tables["before"].columns == tables["after"].columns and np.array_equal(
                tables["before"].values.view(np.uint64), tables["after"].values.view(np.uint64)
            )
            ok = same and tables["after"].status == "ok"
            print(f"case 1, AISMC, 40 s at 2 ms (simulate), median of {args.runs}: "
                  f"before {before:.2f} s, after {after:.2f} s ({before / after:.2f}x); "
                  f"tables bit-identical: {same}")  # fmt: skip
    sys.stdout.flush()
    os._exit(0 if ok else 1)  # skip the FMU teardown, as exit_now does


if __name__ == "__main__":
    main()
