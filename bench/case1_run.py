"""Benchmark: one case-1 run (40 s, 2 ms, one controller) four ways, side by side in one process.

Run: ``python bench/case1_run.py [--fmus DIR] [--design DIR] [--controller aismc]
[--repeats 3] [--case2]``.

* in-process: the core model and law, no FMI (``run_closed_loop``), the reference;
* our master: ``morphsim.cosim.run`` on the run's SSP archive (``morphsim export-ssp``);
  both reuse the law's process-wide schedule cache (``morphsim.control.base._SCHEDULES``,
  which the FMUs' copies of the law share), warmed by two untimed runs of each (a shape is
  kept once computed twice);
* in-process, 1st run and our master, 1st run: the same with that cache empty, as in a fresh
  process, and restored after each, so that the warm runs stay warm (before, emptying it left
  the in-process loop's later "warm" runs cold);
* ``fmpy.ssp.simulation.simulate_ssp`` on the same archive;
* libcosim (libcosimpy) on the same archive.

Each is timed ``--repeats`` times in alternation and the median is kept; the ratios to the
in-process loop are printed against the targets (our master <= 1.5x in-process, warm against
warm and first run against first run, and faster than the other two; exit 1 on a miss). The
trajectories are compared too: our master against in-process, and libcosim against our master
with Jacobi coupling (libcosim's). ``--case2`` also times ``morphsim run scenarios/case2.toml``
with 1 and with 2 workers.

The runs share one process, whose state moves them: the same warm in-process run has taken
1.04 s before the fmpy and libcosim runs and 1.44 s after them (114 ms of it in the collector's
full passes over their heap). A run in a fresh process is the steadier measure
(``bench/speed_vs_commit.py``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGET = 1.5


def _as_first_run(fn):
    """``fn`` run as in a fresh process: with the law's process-wide schedule cache empty, and
    the cache restored after it, so that the warm runs timed beside it stay warm."""
    from morphsim.control import base

    def run():
        kept = {k: dict(v) for k, v in base._SCHEDULES.items()}
        base._SCHEDULES.clear()
        try:
            return fn()
        finally:
            base._SCHEDULES.clear()
            base._SCHEDULES.update(kept)

    return run


def _in_process(design: Path, law_name: str):
    """The in-process loop (its law built once, as an FMU builds it at each load)."""
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.control.closed_loop import run_closed_loop
    from morphsim.control.data import ControllerData
    from morphsim.control.registry import make_law
    from morphsim.control.schedule import MorphingSchedule

    params, data = load_parameters(), ControllerData.from_controller_artefact(design)
    law = make_law(law_name, data)

    def run():
        return run_closed_loop(params, law, MorphingSchedule(), 40.0, 0.002, data=data)

    return run


def _libcosim(ssp: Path):
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)

    def run():
        execution = CosimExecution.from_ssp_file(str(ssp), step_size=2_000_000)
        index = execution.slave_index_from_instance_name("aircraft")
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        observer = CosimObserver.create_time_series(buffer_size=20_010)
        execution.add_observer(observer)
        observer.start_time_series(index, refs["V_mps"], CosimVariableType.REAL)
        assert execution.simulate_until(40 * 10**9)
        return np.array(observer.time_series_real_samples(index, refs["V_mps"], 0, 20_001)[2])

    return run


def _fmpy_ssp(ssp: Path):
    """fmpy's own SSP loop (0.3.x), with two fixes, so that it can run the system at all:

    * it sets every connector to 0.0 before the first step, and our controllers refuse
      V = 0 m/s (fmi2Discard): the input connectors are seeded with the FMUs' start values (the
      trim) instead, as FMI intends;
    * ``get_connections`` wires an *unconnected* input (the controllers' V_ref_mps, h_ref_m) to
      the source of the input before it (a loop variable that is not reset): such pairs are
      dropped.

    Stepping and exchange stay fmpy's.
    """
    from fmpy.ssp import simulation
    from fmpy.ssp.simulation import simulate_ssp

    instantiate, connect = simulation.instantiate_fmu, simulation.get_connections

    def connected_only(system, connectors=None):
        ends = {(c.endElement, c.endConnector) for c in system.connections}
        return [(a, b) for a, b in connect(system, connectors)
                if (b.parent.name, b.name) in ends]  # fmt: skip

    def seeded(component, *args, **kwargs):
        instantiate(component, *args, **kwargs)
        for connector in component.connectors:
            start = component.variables[connector.name].start
            if connector.kind == "input" and start is not None:
                connector.value = float(start)

    def run():
        # simulate_ssp applies no ParameterBindings, so the FMUs run at their defaults: the
        # paper's morph, the nominal plant and a 2 ms controller, i.e. case 1 itself.
        simulation.instantiate_fmu, simulation.get_connections = seeded, connected_only
        try:
            return simulate_ssp(str(ssp), stop_time=40.0, step_size=0.002)
        finally:
            simulation.instantiate_fmu, simulation.get_connections = instantiate, connect

    return run


def _timed(runs: dict, repeats: int) -> tuple[dict, dict]:
    times: dict[str, list[float]] = {k: [] for k in runs}
    last = {}
    for _ in range(repeats):
        for name, fn in runs.items():
            t0 = time.perf_counter()
            last[name] = fn()
            times[name].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}, last


def _case2(fmus: Path, workers: int) -> float:
    from morphsim.runner import run_scenario
    from morphsim.scenario import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        runs = run_scenario(load_scenario(ROOT / "scenarios" / "case2.toml"), fmus, tmp,
                            workers=workers, progress=False, figures=False)  # fmt: skip
        wall = time.perf_counter() - t0
    done = sum(r["status"] == "ok" for r in runs)
    print(f"case 2, {workers} worker(s): {wall:.1f} s for {len(runs)} runs ({done} ok)")
    return wall


def main(argv: list[str] | None = None) -> int:
    from morphsim.control.registry import AISMC, LAWS

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmus", type=Path, help="folder of built FMUs (default: build now)")
    parser.add_argument("--design", type=Path, default=ROOT / "results" / "design")
    parser.add_argument("--controller", default=AISMC.key, choices=tuple(LAWS))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--case2", action="store_true", help="also time case 2, 1 and 2 workers")
    args = parser.parse_args(argv)
    from morphsim.cosim.execution import run as master_run
    from morphsim.scenario import export_ssp, load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        fmus = args.fmus
        if fmus is None:
            from morphsim.paper import load_build_fmus

            fmus = Path(tmp) / "fmus"
            load_build_fmus().build_all(fmus, args.design)
        case1 = load_scenario(ROOT / "scenarios" / "case1.toml")
        pairs = dict((r.controller, p) for r, p in export_ssp(case1, fmus, Path(tmp) / "ssp"))
        ssp = pairs[args.controller]

        def master():
            return master_run(ssp, step=0.002)

        runs = {
            "in-process": _in_process(args.design, args.controller),
            "our master": master,
            "in-process, 1st run": _as_first_run(_in_process(args.design, args.controller)),
            "our master, 1st run": _as_first_run(master),
            "fmpy simulate_ssp": _fmpy_ssp(ssp),
            "libcosim": _libcosim(ssp),
        }
        for name in ("in-process", "our master"):  # a shape is kept once computed twice
            runs[name]()
            runs[name]()
        medians, last = _timed(runs, args.repeats)
        base = medians["in-process"]
        print(f"case 1, {args.controller}, 40 s at 2 ms, median of {args.repeats}:")
        print(f"{'':<20}{'wall s':>9}{'x in-process':>14}")
        for name, wall in medians.items():
            print(f"{name:<20}{wall:>9.2f}{wall / base:>14.2f}")
        ours = medians["our master"]
        first = medians["our master, 1st run"] / medians["in-process, 1st run"]
        print(f"first runs in a process (each builds the law's schedule at every shape of the "
              f"morph): our master {first:.2f}x the in-process loop")  # fmt: skip
        checks = {
            f"our master <= {TARGET}x in-process, both warm": ours <= TARGET * base,
            f"our master <= {TARGET}x in-process, both first runs": first <= TARGET,
            "our master faster than fmpy simulate_ssp": ours < medians["fmpy simulate_ssp"],
            "our master faster than libcosim": ours < medians["libcosim"],
        }
        # Agreement: co-simulation against the in-process loop, libcosim against Jacobi.
        ref, cosim = last["in-process"], last["our master"]
        dV = np.abs(cosim.column("aircraft.V_mps") - ref.states[:, 0]).max()
        dh = np.abs(cosim.column("aircraft.h_m") - ref.states[:, 4]).max()
        print(f"our master vs in-process: max |V diff| {dV:.3g} m/s, max |h diff| {dh:.3g} m")
        jacobi = master_run(ssp, step=0.002, algorithm="jacobi").column("aircraft.V_mps")
        theirs = last["libcosim"]
        gap = np.abs(jacobi[: len(theirs)] - theirs)
        print(f"libcosim vs our Jacobi master: max |V diff| {gap.max():.3g} m/s "
              f"(before t = 12 s: {gap[:6000].max():.3g})")  # fmt: skip
        seidel = cosim.column("aircraft.V_mps")
        print(f"Jacobi vs Gauss-Seidel (one-step feedthrough lag): max |V diff| "
              f"{np.abs(jacobi - seidel).max():.3g} m/s")  # fmt: skip
        for text, ok in checks.items():
            print(f"{'ok  ' if ok else 'MISS'} {text}")
        if args.case2:
            one, two = _case2(fmus, 1), _case2(fmus, 2)
            print(f"case 2 speed-up with 2 workers: {one / two:.2f}x")
    sys.stdout.flush()
    os._exit(0 if all(checks.values()) else 1)  # skip the FMU teardown, as exit_now does


if __name__ == "__main__":
    main()
