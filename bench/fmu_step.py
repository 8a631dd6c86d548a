"""Benchmark: one communication step of an FMU (through fmpy) against the same step in process.

Run: ``python bench/fmu_step.py [--fmus DIR] [--design DIR] [--steps N]``. FMUs come from
``build_fmus.py`` (built into a temporary folder if ``--fmus`` is not given). For the aircraft,
the step is ``doStep`` after setting its eight inputs against ``AircraftStepper.advance``; for
each controller, setting its nine inputs, reading its two commands and ``doStep`` against the
core law's ``step``. Both sides run the same 2 ms steps from the trim at (0, 0.8), interleaved
in one process, and the ratios are printed side by side against the 2x target.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
TARGET = 2.0
H = 0.002


def _paired(core, fmu, n: int, repeats: int = 15) -> tuple[float, float]:
    """Medians of the mean microseconds per call of ``core(k)`` and ``fmu(k)``, measured in
    alternating blocks of ``n`` calls so that both see the same machine state."""
    runs: dict = {core: [], fmu: []}
    for _ in range(repeats):
        for fn in (core, fmu):
            t0 = time.perf_counter()
            for k in range(n):
                fn(k)
            runs[fn].append((time.perf_counter() - t0) / n * 1e6)
    return float(np.median(runs[core])), float(np.median(runs[fmu]))


def _raw_io(inst, inputs: list[int], values: list[float], outputs: list[int] = ()):
    """Set/get through the FMI functions with ctypes arrays built once, as a native master
    does (fmpy's convenience wrappers rebuild them on every call)."""
    from ctypes import c_double, c_uint

    vr_in = (c_uint * len(inputs))(*inputs)
    val_in = (c_double * len(values))(*values)
    vr_out = (c_uint * max(1, len(outputs)))(*outputs)
    val_out = (c_double * max(1, len(outputs)))()
    f, c = inst.fmu, inst.fmu.component

    def set_inputs():
        f.fmi2SetReal(c, vr_in, len(inputs), val_in)

    def get_outputs():
        f.fmi2GetReal(c, vr_out, len(outputs), val_out)

    return set_inputs, get_outputs


def bench_aircraft(fmus: Path, n: int) -> tuple[float, float]:
    from fmu_helpers import Instance
    from morphsim.aircraft.dynamics import MorphingState
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.aircraft.stepper import AircraftStepper
    from morphsim.scenario import SHAPE

    params = load_parameters()
    stepper, point = AircraftStepper.trimmed(params, 0.0, 0.8)
    morph = MorphingState(0.0, 0.8)
    e, T = point.elevator_rad, point.throttle_pct
    x0 = stepper.state.copy()

    def core(k):
        stepper.advance(H, e, T, morph)

    ac = Instance(fmus / "MorphingAircraft.fmu", "bench")
    ac.start()
    ac.fmu.exitInitializationMode()
    inputs = [ac.vr[n] for n in ("elevator_deg", "throttle_pct", *SHAPE)]
    values = [math.degrees(e), T, 0.0, 0.0, 0.0, 0.8, 0.0, 0.0]
    t = [0.0]

    set_inputs, _ = _raw_io(ac, inputs, values)

    def fmu(k):
        set_inputs()
        ac.fmu.fmi2DoStep(ac.fmu.component, t[0], H, 1)
        t[0] += H

    core_us, fmu_us = _paired(core, fmu, n)
    stepper.state = x0
    ac.close()
    return core_us, fmu_us


def bench_controller(fmus: Path, design: Path, law_name: str, n: int) -> tuple[float, float]:
    from fmu_helpers import Instance
    from morphsim.control.data import ControllerData
    from morphsim.control.registry import make_law
    from morphsim.scenario import CONTROLLER_FMUS as CONTROLLERS
    from morphsim.scenario import MEASUREMENTS

    data = ControllerData.from_controller_artefact(design)
    law = make_law(law_name, data)
    alpha = data.trim(0.0, 0.8)[0]
    y = [data.V0_mps + 0.5, alpha, 0.0, alpha, data.h0_m - 1.0]

    def core(k):
        law.step(k * H, H, y, 0.0, 0.8, data.V0_mps, data.h0_m)

    ct = Instance(fmus / f"{CONTROLLERS[law_name]}.fmu", "bench")
    ct.start()
    ct.fmu.exitInitializationMode()
    inputs = [
        ct.vr[n] for n in (*MEASUREMENTS, "sweep_ratio", "span_ratio", "V_ref_mps", "h_ref_m")
    ]
    values = [y[0], math.degrees(y[1]), 0.0, math.degrees(y[3]), y[4], 0.0, 0.8, data.V0_mps,
              data.h0_m]  # fmt: skip
    outputs = [ct.vr["elevator_deg"], ct.vr["throttle_pct"]]
    t = [0.0]

    set_inputs, get_outputs = _raw_io(ct, inputs, values, outputs)

    def fmu(k):
        set_inputs()
        get_outputs()
        ct.fmu.fmi2DoStep(ct.fmu.component, t[0], H, 1)
        t[0] += H

    core_us, fmu_us = _paired(core, fmu, n)
    ct.close()
    return core_us, fmu_us


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmus", type=Path, help="folder of built FMUs (default: build now)")
    parser.add_argument("--design", type=Path, default=ROOT / "results" / "design")
    parser.add_argument("--steps", type=int, default=500, help="steps per timed block")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        fmus = args.fmus
        if fmus is None:
            from morphsim.paper import load_build_fmus

            fmus = Path(tmp)
            load_build_fmus().build_all(fmus, args.design)
        rows = [("MorphingAircraft", *bench_aircraft(fmus, args.steps))]
        from morphsim.control.registry import LAWS

        for law in LAWS:
            rows.append((law, *bench_controller(fmus, args.design, law, args.steps)))
    print(f"{'unit':<18}{'core us/step':>14}{'FMU us/step':>14}{'ratio':>8}  target <= {TARGET}")
    worst = 0.0
    for name, core, fmu in rows:
        ratio = fmu / core
        worst = max(worst, ratio)
        verdict = "ok" if ratio <= TARGET else "MISS"
        print(f"{name:<18}{core:>14.1f}{fmu:>14.1f}{ratio:>8.2f}  {verdict}")
    return 0 if worst <= TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
