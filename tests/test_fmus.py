"""The nine FMUs of build_fmus.py: FMI hygiene, isolation, state, bad input, co-simulation."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from fmu_helpers import Instance, closed_loop
from morphsim.aircraft.trim import trim
from morphsim.control.closed_loop import run_closed_loop
from morphsim.control.data import ControllerData
from morphsim.control.schedule import MorphingSchedule
from morphsim.scenario import CONTROLLER_FMUS as CONTROLLERS
from morphsim.scenario import MEASUREMENTS, SHAPE

MODELS = (
    "MorphingAircraft",
    "MorphingAircraftLPV",
    "MorphingSchedule",
    "Sensors",
    "ReferenceCommand",
    *CONTROLLERS.values(),
)


@pytest.mark.parametrize("model", MODELS)
def test_fmu_passes_fmpy_validation_with_units_and_descriptions(fmu_dir, model):
    fmu = fmu_dir / f"{model}.fmu"
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit and v.unit in units, v.name
        if v.causality == "output":
            assert v.initial == "exact" and v.start is not None, v.name
    outputs = md.outputs
    if model in (*CONTROLLERS.values(), "Sensors"):
        # Direct feedthrough: each command (each measurement) depends on every input.
        inputs = [v for v in md.modelVariables if v.causality == "input"]
        assert all(len(o.dependencies) == len(inputs) for o in outputs)
    else:
        assert all(o.dependencies == [] for o in outputs)


@pytest.mark.parametrize("model", MODELS)
def test_fmu_ships_linux64_only_documents_it_and_runs_its_default_experiment(fmu_dir, model):
    """The one binary is the linux64 one the build compiled (no untested win64 DLL), the FMU's
    documentation says so, and the DefaultExperiment's step runs in fmpy."""
    fmu = fmu_dir / f"{model}.fmu"
    with zipfile.ZipFile(fmu) as z:
        binaries = [n for n in z.namelist() if n.startswith("binaries/") and not n.endswith("/")]
        page = " ".join(z.read("documentation/index.html").decode().split())
    assert binaries == [f"binaries/linux64/{model}.so"]
    assert "Platform: linux64 only" in page and "There is no win64" in page
    experiment = read_model_description(str(fmu)).defaultExperiment
    start, stop, step = (
        float(v) for v in (experiment.startTime, experiment.stopTime, experiment.stepSize)
    )
    assert start == 0.0 and stop >= 2.0 and 0.0 < step <= 0.01
    if model in CONTROLLERS.values():
        assert step <= 0.002  # the default sample period: a longer step is discarded
    # As a tool runs the FMU alone: fmpy, given nothing but the FMU, reaches the stop time (a
    # discarded step would end the run early).
    result = simulate_fmu(str(fmu))
    assert result["time"][-1] == pytest.approx(stop)


def test_aircraft_start_values_are_the_trim(fmu_dir, params):
    md = read_model_description(str(fmu_dir / "MorphingAircraft.fmu"))
    start = {v.name: float(v.start) for v in md.modelVariables if v.start is not None}
    point = trim(params, 0.0, 0.8)
    assert start["elevator_deg"] == pytest.approx(math.degrees(point.elevator_rad), abs=1e-9)
    assert start["throttle_pct"] == pytest.approx(point.throttle_pct, abs=1e-9)
    assert start["alpha_deg"] == pytest.approx(math.degrees(point.alpha_rad), abs=1e-9)
    assert start["V_mps"] == pytest.approx(point.state[0])
    assert start["initial_span_ratio"] == 0.8 and start["span_ratio"] == 0.8


@pytest.mark.parametrize("model", MODELS)
def test_fmu_is_self_contained_and_names_its_modules_apart(fmu_dir, model, tmp_path):
    """The bundled slave imports in a clean interpreter that cannot see the host's morphsim."""
    where = extract(str(fmu_dir / f"{model}.fmu"), str(tmp_path / model))
    resources = Path(where) / "resources"
    module = (resources / "slavemodule.txt").read_text().strip()
    code = (
        "import importlib.abc, json, sys\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('morphsim', 'scipy', 'cvxpy'):\n"
        "            raise ImportError(f'the FMU imported the host module {name}')\n"
        "sys.meta_path.insert(0, Block())\n"
        f"sys.path.insert(0, {str(resources)!r})\n"
        f"import {module} as m\n"
        "print(json.dumps(sorted(k for k in sys.modules if '_morphsim_fmu_' in k)[:3]))\n"
    )
    done = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    bundled = json.loads(done.stdout)
    assert bundled and all(name.startswith("_morphsim_fmu_") for name in bundled)
    assert module.startswith("morphsim_") and module.endswith("_fmu")


_COMPILED = (
    "import importlib._bootstrap_external as be, json, sys\n"
    "compiled = []\n"
    "source_to_code = be.SourceLoader.source_to_code\n"
    "def counted(self, data, path, *args, **kwargs):\n"
    "    compiled.append(path)\n"
    "    return source_to_code(self, data, path, *args, **kwargs)\n"
    "be.SourceLoader.source_to_code = counted\n"
    "sys.path.insert(0, sys.argv[1])\n"
    "__import__(sys.argv[2])\n"
    "print(json.dumps(compiled))\n"
)


def test_fmu_loads_its_bundled_modules_from_hash_checked_bytecode(fmu_dir, tmp_path):
    """Nothing bundled is compiled at a load; a source edited after the build is (the bytecode
    is hash-checked, not trusted by time)."""
    where = extract(str(fmu_dir / "AISMC.fmu"), str(tmp_path / "AISMC"))
    resources = Path(where) / "resources"
    module = (resources / "slavemodule.txt").read_text().strip()
    sources = list(resources.rglob("*.py"))
    assert all(Path(importlib.util.cache_from_source(str(p))).is_file() for p in sources)

    def compiled() -> list[str]:
        done = subprocess.run([sys.executable, "-I", "-B", "-c", _COMPILED, str(resources),
                               module], capture_output=True, text=True)  # fmt: skip
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    assert compiled() == []
    laws = next(p for p in sources if p.name == "laws.py")
    laws.write_text(laws.read_text() + "\n# edited after the build\n")
    assert compiled() == [str(laws)]


def test_all_seven_in_one_process_with_two_instances_of_one_controller(fmu_dir, design_dir):
    """Each AISMC instance keeps its own state; every FMU loads beside the others."""
    units = {m: Instance(fmu_dir / f"{m}.fmu", m) for m in MODELS}
    twin = Instance(fmu_dir / "AISMC.fmu", "AISMC-2")
    try:
        modules = {(Path(u.dir) / "resources" / "slavemodule.txt").read_text() for u in
                   units.values()}  # fmt: skip
        assert len(modules) == len(MODELS)
        a, b = units["AISMC"], twin
        for u in (a, b):
            u.start()
            u.fmu.exitInitializationMode()
        data = ControllerData.from_controller_artefact(design_dir[1])
        alpha = math.degrees(data.trim(0.0, 0.8)[0])
        outputs = {id(a): [], id(b): []}
        for k in range(50):
            for u, dV in ((a, 1.0), (b, -2.0)):
                u.set(MEASUREMENTS, (data.V0_mps + dV, alpha, 0.0, alpha, data.h0_m))
                outputs[id(u)].append(u.get(("elevator_deg", "throttle_pct")))
                u.fmu.doStep(currentCommunicationPoint=k * 0.002, communicationStepSize=0.002)
        # The same law in process, fed the same measurements, gives the same commands.
        from morphsim.control.laws import AISMCLaw

        for u, dV in ((a, 1.0), (b, -2.0)):
            law = AISMCLaw(data)
            y = [data.V0_mps + dV, math.radians(alpha), 0.0, math.radians(alpha), data.h0_m]
            ref = [law.step(k * 0.002, 0.002, y, 0.0, 0.8)[:2] for k in range(50)]
            ref = np.array([[math.degrees(e), T] for e, T in ref])
            np.testing.assert_allclose(np.array(outputs[id(u)]), ref, rtol=1e-9, atol=1e-9)
        assert not np.allclose(outputs[id(a)], outputs[id(b)])
    finally:
        for u in (*units.values(), twin):
            u.fmu.freeInstance()


def _reference(params, design_dir, law: str, t_end: float):
    from morphsim.control.registry import make_law

    data = ControllerData.from_controller_artefact(design_dir[1])
    return run_closed_loop(params, make_law(law, data), MorphingSchedule(), t_end_s=t_end,
                           dt_s=0.002, data=data)  # fmt: skip


@pytest.mark.parametrize("law", ["aismc", "hinf"])
def test_fmu_closed_loop_reproduces_the_in_process_reference(fmu_dir, design_dir, params, law):
    """Schedule + aircraft + controller FMUs under fmpy against run_closed_loop, 25 s."""
    units = [Instance(fmu_dir / f"{m}.fmu", m) for m in
             ("MorphingSchedule", "MorphingAircraft", CONTROLLERS[law])]  # fmt: skip
    try:
        _times, Y, _U = closed_loop(*units, t_end=25.0, h=0.002)
    finally:
        for u in units:
            u.close()
    ref = _reference(params, design_dir, law, 25.0)
    data_V0, data_h0 = 170.15, 9144.0
    X = ref.states.copy()
    X[:, 1:4] = np.degrees(X[:, 1:4])
    # Within 5 % of the run's largest deviation (and 1e-3 m/s, 1e-3 m, 1e-2 deg at least; alpha
    # against the scheduled trim alpha). The FMU aircraft
    # integrates the shape extrapolated to second order within each step (an O(h^3) shape
    # error, test below) where the reference has the exact schedule; the capped design's large
    # throttle gains on alpha amplify it (measured on the coarse test design: aismc 3.9e-3 of
    # 0.093 m/s, 1.2e-3 of 0.044 m and 0.012 deg of alpha; with the earlier uncapped design
    # they were < 1e-3 m/s, 1e-3 m, 1e-2 deg).
    dV, dH = X[:, 0] - data_V0, X[:, 4] - data_h0
    assert np.abs(X[:, 0] - Y[:, 0]).max() < max(1e-3, 0.05 * np.abs(dV).max())  # m/s
    assert np.abs(X[:, 4] - Y[:, 4]).max() < max(1e-3, 0.05 * np.abs(dH).max())  # m
    dalpha = X[:, 1] - np.degrees(ref.trim_alpha_rad)
    assert np.abs(X[:, 1] - Y[:, 1]).max() < max(1e-2, 0.05 * np.abs(dalpha).max())  # deg


def test_aircraft_result_does_not_depend_on_the_communication_step(fmu_dir, params):
    """Open loop through the morphing, held trim controls: 1 ms vs 10 ms communication steps.

    Tolerance: the shape is extrapolated to second order within a step and sub-stepped at
    1 ms either way, so the difference is the O(h^3) shape error: 1e-4 of the state.
    """
    schedule = MorphingSchedule(start_s=0.5, duration_s=2.0)
    point = trim(params, 0.0, 0.8)
    results = {}
    for h in (0.001, 0.01):
        ac = Instance(fmu_dir / "MorphingAircraft.fmu", f"h{h}")
        ac.fmu.setReal([ac.vr["max_substep_s"]], [0.001])
        ac.start()
        ac.fmu.exitInitializationMode()
        out = []
        for k in range(round(3.0 / h)):
            t = k * h
            m = schedule(t)
            ac.set(SHAPE, (m.sweep_ratio, m.sweep_rate, m.sweep_accel, m.span_ratio,
                           m.span_rate, m.span_accel))  # fmt: skip
            ac.set(("elevator_deg", "throttle_pct"),
                   (math.degrees(point.elevator_rad), point.throttle_pct))  # fmt: skip
            ac.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            if abs((t + h) * 100 - round((t + h) * 100)) < 1e-6:
                out.append(ac.get(MEASUREMENTS))
        results[h] = np.array(out)
        ac.close()
    fine, coarse = results[0.001], results[0.01]
    scale = np.abs(fine).max(axis=0) + np.array([0, 1, 1, 1, 0])
    assert np.all(np.abs(fine - coarse).max(axis=0) <= 1e-4 * scale)


def test_fmu_state_round_trip_includes_integrators_and_estimates(fmu_dir, params, design_dir):
    units = [Instance(fmu_dir / f"{m}.fmu", m) for m in
             ("MorphingSchedule", "MorphingAircraft", "AISMC")]  # fmt: skip
    sch, ac, ct = units
    try:
        closed_loop(sch, ac, ct, t_end=12.0, h=0.002)  # into the morphing
        saved = [u.fmu.getFMUstate() for u in units]
        blobs = [u.fmu.serializeFMUstate(s) for u, s in zip(units, saved, strict=True)]

        def run_on(t0: float, n: int):
            rows = []
            for k in range(n):
                t = t0 + k * 0.002
                s = sch.get(SHAPE)
                ac.set(SHAPE, s)
                ct.set(("sweep_ratio", "span_ratio"), (s[0], s[3]))
                ct.set(MEASUREMENTS, ac.get(MEASUREMENTS))
                u = ct.get(("elevator_deg", "throttle_pct", "s_norm", "A_hat", "w_hat"))
                ac.set(("elevator_deg", "throttle_pct"), u[:2])
                rows.append(ac.get(MEASUREMENTS) + u)
                for unit in units:
                    unit.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=0.002)
            return np.array(rows)

        first = run_on(12.0, 300)
        for u, s in zip(units, saved, strict=True):
            u.fmu.setFMUstate(s)
        again = run_on(12.0, 300)
        np.testing.assert_array_equal(first, again)
        assert np.abs(first[:, 8] - first[0, 8]).max() > 0.0  # A_hat moved: state that counts
        for u, blob in zip(units, blobs, strict=True):
            u.fmu.setFMUstate(u.fmu.deSerializeFMUstate(blob))
        np.testing.assert_array_equal(run_on(12.0, 300), first)
    finally:
        for u in units:
            u.close()


@pytest.mark.parametrize(
    ("model", "name", "value", "expected"),
    [
        ("MorphingAircraft", "elevator_deg", math.nan, "elevator_deg = nan must be a finite"),
        ("MorphingAircraft", "sweep_ratio", 1.5, "sweep_ratio = 1.5 is outside [0, 1]"),
        ("MorphingAircraft", "throttle_pct", 120.0, "throttle_pct = 120.0 is outside [0, 100]"),
        ("MorphingAircraft", "delta_mass", 0.9, "delta_mass = 0.9 is outside [-0.5, 0.5]"),
        ("AISMC", "alpha_deg", math.inf, "alpha_deg = inf must be a finite number"),
        ("AISMC", "span_ratio", -0.1, "span_ratio = -0.1 is outside [0, 0.8]"),
        ("AISMC", "sample_period_s", 0.0, "sample_period_s = 0.0 is outside"),
        ("MorphingSchedule", "duration_s", -1.0, "duration_s = -1.0 is outside"),
    ],
)
def test_bad_input_is_an_fmi_error_that_names_the_variable(fmu_dir, model, name, value,
                                                           expected):  # fmt: skip
    """A refused value is logged at fmi2Error with the valid range; doStep is discarded."""
    unit = Instance(fmu_dir / f"{model}.fmu", model)
    try:
        causality = next(v.causality for v in unit.md.modelVariables if v.name == name)
        if causality == "input":
            unit.start()
            unit.fmu.exitInitializationMode()
        unit.set([name], [value])
        errors = [m for status, m in unit.messages if status == 3]
        assert any(expected in m for m in errors), unit.log_text()
        if causality != "input":
            unit.start()
            unit.fmu.exitInitializationMode()
        with pytest.raises(FMICallException) as info:
            unit.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.002)
        assert info.value.status == 2  # fmi2Discard
        assert f"discarded: rejected {name}" in unit.log_text()
        # The refused value never reached the model: every output is still finite.
        outputs = [v.name for v in unit.md.modelVariables if v.causality == "output"]
        assert all(math.isfinite(x) for x in unit.get(outputs))
        # A valid value clears the refusal and the step goes through.
        good = next(float(v.start) for v in unit.md.modelVariables if v.name == name)
        if causality == "input":
            unit.set([name], [good])
            unit.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.002)
    finally:
        unit.fmu.freeInstance()


def test_controller_rejects_a_step_longer_than_its_sample_period(fmu_dir):
    unit = Instance(fmu_dir / "ISMC.fmu", "ismc")
    try:
        unit.start()
        unit.fmu.exitInitializationMode()
        with pytest.raises(FMICallException) as info:
            unit.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
        assert info.value.status == 2  # fmi2Discard
        assert "exceeds the sample period" in unit.log_text()
    finally:
        unit.fmu.freeInstance()


def test_controller_with_a_corrupt_design_fails_at_instantiation(fmu_dir, tmp_path):
    where = Path(extract(str(fmu_dir / "SMC.fmu"), str(tmp_path / "smc")))
    design = where / "resources" / "controller_design.npz"
    design.write_bytes(b"not a design")
    messages: list = []
    with pytest.raises(Exception, match="instantiate"):
        Instance(fmu_dir / "SMC.fmu", "smc", unzip_dir=str(where), messages=messages)
    assert "controller_design.npz is corrupt or incompatible" in str(messages)
    design.unlink()
    messages.clear()
    with pytest.raises(Exception, match="instantiate"):
        Instance(fmu_dir / "SMC.fmu", "smc", unzip_dir=str(where), messages=messages)
    assert "controller_design.npz is missing" in str(messages)


def test_build_is_idempotent(fmu_dir, design_dir):
    from morphsim.paper import load_build_fmus

    build_fmus = load_build_fmus()
    before = {p.name: p.stat().st_mtime_ns for p in fmu_dir.glob("*.fmu")}
    records = build_fmus.build_all(fmu_dir, design_dir[1])
    assert {r["status"] for r in records} == {"up to date"}
    assert before == {p.name: p.stat().st_mtime_ns for p in fmu_dir.glob("*.fmu")}
    with zipfile.ZipFile(fmu_dir / "AISMC.fmu") as z:
        assert "resources/controller_design.npz" in z.namelist()
