"""Benchmark: where a case-1 run through the FMUs spends the time the in-process loop does not.

Run: ``python bench/cosim_overhead.py --fmus DIR --design DIR [--controller aismc]
[--repeats 5]``.

Every measure is a first run in a fresh process (the law's schedule cache empty), the
measures alternating, ``--repeats`` of each, medians kept:

* ``in-process``: ``run_closed_loop`` (the law built before the clock starts, as
  ``bench/case1_run.py`` times it);
* ``our master``: ``morphsim.cosim.run`` on the run's SSP archive, recorder on, split into
  the load (unpacking, instantiation, trims), the simulation and the close;
* ``kernels stubbed``: the same simulation with the kernels inside the FMUs replaced by
  constant-time stand-ins (the law returns its first sample, the stepper does not move,
  the derived outputs and the schedule return their first values): what the master, the
  FMI calls and the adapters cost on their own;
* ``attribution``: the same simulation with each kernel timed (the law's ``evaluate`` and
  ``commit``, the stepper's ``advance`` and ``derived_outputs``, the schedule), then the
  law's calls replayed, with the same arguments, on the same law object outside the loop:
  how much slower the law runs when every step interleaves it with the FMI path.

It then accounts for the gap: load + (kernels stubbed) + derived outputs + the law's
interleaving slowdown + the rest, against the 1.5x in-process target of issue 17. The
acceptance check itself is ``bench/case1_run.py``, which exits 1 on a miss; this one explains
the figure and always exits 0.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STEP_S, END_S = 0.002, 40.0
DERIVED = ("mach", "flight_path_angle_deg", "load_factor")  # the aircraft's, from a derivative
MODES = (
    "in-process",
    "our master",
    "our master, no derived outputs",
    "kernels stubbed",
    "in-process, timed",
    "our master, timed",
)


def _ssp(fmus: Path, controller: str, folder: str) -> Path:
    from morphsim.scenario import export_ssp, load_scenario

    case1 = load_scenario(ROOT / "scenarios" / "case1.toml")
    return dict((r.controller, p) for r, p in export_ssp(case1, fmus, folder))[controller]


def _fmu_module(suffix: str, prefix: str):
    """The FMU's own copy of a morphsim module (each FMU carries its package under a prefix)."""
    for name, module in sys.modules.items():
        if name.startswith(prefix) and name.endswith(suffix):
            return module
    raise LookupError(f"no module {prefix}*{suffix} loaded")


def _in_process(design: Path, controller: str) -> dict:
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.control.closed_loop import run_closed_loop
    from morphsim.control.data import ControllerData
    from morphsim.control.registry import make_law
    from morphsim.control.schedule import MorphingSchedule

    params, data = load_parameters(), ControllerData.from_controller_artefact(design)
    law = make_law(controller, data)
    t0 = time.perf_counter()
    run_closed_loop(params, law, MorphingSchedule(), END_S, STEP_S, data=data)
    return {"total": time.perf_counter() - t0}


def _loaded(fmus: Path, controller: str, folder: str):
    from morphsim.cosim import system

    ssp = _ssp(fmus, controller, folder)
    t0 = time.perf_counter()
    loaded = system.load(ssp)
    return loaded, time.perf_counter() - t0


def _our_master(fmus: Path, controller: str, folder: str, derived: bool = True) -> dict:
    from morphsim.cosim.execution import simulate
    from morphsim.cosim.observers import Recorder

    loaded, load_s = _loaded(fmus, controller, folder)
    observers = None  # the default: a recorder of every output
    if not derived:
        names = {f"{s.name}.{o}" for s in loaded.slaves for o in s.outputs}
        observers = [Recorder(names - {f"aircraft.{o}" for o in DERIVED})]
    t0 = time.perf_counter()
    simulate(loaded, stop_time=END_S, step=STEP_S, observers=observers)
    t1 = time.perf_counter()
    loaded.close()
    t2 = time.perf_counter()
    return {"load": load_s, "simulate": t1 - t0, "close": t2 - t1, "total": load_s + t2 - t0}


def _first(method):
    """``method`` returning its first result ever after (a constant-time stand-in)."""
    kept: dict = {}

    def stand_in(self, *args):
        if "value" not in kept:
            kept["value"] = method(self, *args)
        value = kept["value"]
        return dict(value) if isinstance(value, dict) else value

    return stand_in


def _kernels(fmus: Path, controller: str, folder: str):
    """The loaded system and its FMUs' copies of the law base, stepper and schedule modules."""
    loaded, _ = _loaded(fmus, controller, folder)
    return (
        loaded,
        _fmu_module("control.base", f"_morphsim_fmu_{controller}"),
        _fmu_module("aircraft.stepper", "_morphsim_fmu_aircraft"),
        _fmu_module("control.schedule", "_morphsim_fmu_schedule"),
    )


def _stubbed(fmus: Path, controller: str, folder: str) -> dict:
    from morphsim.cosim.execution import simulate

    loaded, base, stepper, schedule = _kernels(fmus, controller, folder)
    base.ControlLaw.evaluate = _first(base.ControlLaw.evaluate)
    base.ControlLaw.commit = lambda self, sample: None
    stepper.AircraftStepper.derived_outputs = _first(stepper.AircraftStepper.derived_outputs)

    def advance(self, h, elevator_rad, throttle_pct, morph):
        self.time_s += h

    stepper.AircraftStepper.advance = advance
    schedule.MorphingSchedule.__call__ = _first(schedule.MorphingSchedule.__call__)
    t0 = time.perf_counter()
    simulate(loaded, stop_time=END_S, step=STEP_S)
    return {"simulate": time.perf_counter() - t0}


def _timer(method, totals: dict, key: str, calls: list | None = None):
    clock = time.perf_counter

    def timed(self, *args):
        t0 = clock()
        out = method(self, *args)
        totals[key] = totals.get(key, 0.0) + clock() - t0
        if calls is not None:
            calls.append(args)
        return out

    return timed


def _attribution(fmus: Path, controller: str, folder: str) -> dict:
    from morphsim.cosim.execution import simulate

    loaded, base, stepper, schedule = _kernels(fmus, controller, folder)
    totals: dict[str, float] = {}
    calls: list = []
    evaluate, commit = base.ControlLaw.evaluate, base.ControlLaw.commit
    base.ControlLaw.evaluate = _timer(evaluate, totals, "law", calls)
    base.ControlLaw.commit = _timer(commit, totals, "law", calls)
    S = stepper.AircraftStepper
    S.advance = _timer(S.advance, totals, "aircraft step")
    S.derived_outputs = _timer(S.derived_outputs, totals, "derived outputs")
    M = schedule.MorphingSchedule
    M.__call__ = _timer(M.__call__, totals, "schedule")
    gc.disable()  # the recorded calls would set off collections inside the timed kernels
    t0 = time.perf_counter()
    simulate(loaded, stop_time=END_S, step=STEP_S)
    totals["total"] = time.perf_counter() - t0
    # The same calls on the same law, outside the loop, its schedule cache empty again.
    law = next(o for o in gc.get_objects() if isinstance(o, base.ControlLaw))
    base._SCHEDULES.clear()
    base.ControlLaw.evaluate, base.ControlLaw.commit = evaluate, commit
    law.reset()
    replay, sample, clock = 0.0, None, time.perf_counter
    for args in calls:
        t = clock()
        if len(args) == 1:  # commit(sample)
            law.commit(sample)
        else:
            sample = law.evaluate(*args)
        replay += clock() - t
    totals["law, its calls replayed alone"] = replay
    return totals


def _in_process_attribution(design: Path, controller: str) -> dict:
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.aircraft.stepper import AircraftStepper
    from morphsim.control import base, closed_loop
    from morphsim.control.data import ControllerData
    from morphsim.control.registry import make_law
    from morphsim.control.schedule import MorphingSchedule

    params, data = load_parameters(), ControllerData.from_controller_artefact(design)
    law = make_law(controller, data)
    totals: dict[str, float] = {}
    base.ControlLaw.evaluate = _timer(base.ControlLaw.evaluate, totals, "law")
    base.ControlLaw.commit = _timer(base.ControlLaw.commit, totals, "law")
    held, clock = closed_loop.rk4_held, time.perf_counter

    def rk4_held(*args):
        t0 = clock()
        out = held(*args)
        totals["aircraft step"] = totals.get("aircraft step", 0.0) + clock() - t0
        return out

    closed_loop.rk4_held = rk4_held
    AircraftStepper.terms = _timer(AircraftStepper.terms, totals, "aircraft step")
    MorphingSchedule.__call__ = _timer(MorphingSchedule.__call__, totals, "schedule")
    gc.disable()
    t0 = time.perf_counter()
    closed_loop.run_closed_loop(params, law, MorphingSchedule(), END_S, STEP_S, data=data)
    totals["total"] = time.perf_counter() - t0
    return totals


def _child(mode: str, fmus: Path, design: Path, controller: str) -> None:
    with tempfile.TemporaryDirectory() as folder:
        if mode == "in-process":
            out = _in_process(design, controller)
        elif mode == "our master":
            out = _our_master(fmus, controller, folder)
        elif mode == "our master, no derived outputs":
            out = _our_master(fmus, controller, folder, derived=False)
        elif mode == "kernels stubbed":
            out = _stubbed(fmus, controller, folder)
        elif mode == "in-process, timed":
            out = _in_process_attribution(design, controller)
        else:
            out = _attribution(fmus, controller, folder)
        print(json.dumps(out), flush=True)
    os._exit(0)  # the FMUs' interpreter state goes with the process


def _measure(mode: str, args) -> dict:
    command = [sys.executable, __file__, "--child", mode, "--fmus", str(args.fmus),
               "--design", str(args.design), "--controller", args.controller]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0 or not done.stdout.strip():
        raise SystemExit(f"{mode} failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmus", type=Path, required=True, help="folder of built FMUs")
    parser.add_argument("--design", type=Path, default=ROOT / "results" / "design")
    parser.add_argument("--controller", default="aismc")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--child", choices=MODES, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(args.child, args.fmus, args.design, args.controller)
    samples: dict[str, list[dict]] = {m: [] for m in MODES}
    for k in range(args.repeats):
        for mode in MODES if k % 2 == 0 else reversed(MODES):
            samples[mode].append(_measure(mode, args))
        print(f"repeat {k + 1}/{args.repeats} done", file=sys.stderr, flush=True)

    def median(mode: str, key: str) -> float:
        return statistics.median(s[key] for s in samples[mode])

    ip, master = median("in-process", "total"), median("our master", "total")
    load, stub = median("our master", "load"), median("kernels stubbed", "simulate")
    n = round(END_S / STEP_S)
    timed = {m: {k: median(m, k) for k in samples[m][0]} for m in MODES[4:]}
    lean = median("our master, no derived outputs", "total")
    ours, theirs = timed["our master, timed"], timed["in-process, timed"]
    print(f"{args.controller}, case 1 ({END_S:g} s at {STEP_S * 1e3:g} ms): first runs in fresh "
          f"processes, medians of {args.repeats}")  # fmt: skip
    print(f"  in-process loop                  {ip:6.3f} s")
    print(f"  our master                       {master:6.3f} s = {master / ip:.2f}x "
          f"(the target, 1.5x, is {1.5 * ip:.3f} s)")  # fmt: skip
    for key in ("load", "simulate", "close"):
        print(f"    {key:<30} {median('our master', key):6.3f} s")
    print(
        f"  our master, no derived outputs   {lean:6.3f} s = {lean / ip:.2f}x (recording what "
        "the in-process loop records: the aircraft's mach, flight_path_angle_deg and "
        "load_factor left out)"
    )
    print("with the kernels timed (the timers add their own cost; no collector)")
    print(f"  {'':<32} {'in-process':>10} {'our master':>11}")
    for key in ("law", "aircraft step", "schedule", "derived outputs", "total"):
        print(f"  {key:<32} {theirs.get(key, 0.0):9.3f} s {ours[key]:9.3f} s")
    print(f"  {'law, its calls replayed alone':<32} {'':>10} "
          f"{ours['law, its calls replayed alone']:9.3f} s")  # fmt: skip
    print("the gap, our master less the in-process loop")
    rows = {
        "load": load,
        "master, FMI and adapters": stub,
        "derived outputs": ours["derived outputs"],
        "law, slower inside the FMU": ours["law"] - theirs["law"],
        "aircraft step, its checks": ours["aircraft step"] - theirs["aircraft step"],
        "schedule": ours["schedule"] - theirs["schedule"],
    }
    for key, value in rows.items():
        print(f"  {key:<32} {value:6.3f} s")
    print(f"  {'the rest':<32} {master - ip - sum(rows.values()):6.3f} s")
    print(f"  {'the gap':<32} {master - ip:6.3f} s (the target allows {0.5 * ip:.3f} s)")
    print(
        f"  the master, FMI and adapters with the kernels stubbed: {stub / n * 1e6:.1f} us a "
        "macro step (issue 17's floor for a lean exchange over three FMUs: 17 us)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
