"""The FMUs in hosts other than fmpy: a native C host (gcc-compiled here) and libcosim."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description

from morphsim.cosim.ssp import Component, write_ssp
from morphsim.scenario import CONTROLLER_FMUS as CONTROLLERS
from morphsim.scenario import connections

MODELS = ("MorphingAircraft", "MorphingAircraftLPV", "MorphingSchedule", *CONTROLLERS.values())
HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        pytest.fail("gcc is required for the native-host test (apt-get install gcc)")
    exe = tmp_path_factory.mktemp("host") / "fmi_host"
    subprocess.run([gcc, "-Wall", "-O1", "-o", str(exe), str(HERE / "fmi_host.c"), "-ldl"],
                   check=True)  # fmt: skip
    return exe


def _host_env() -> dict:
    """The documented native-host set-up (docs/fmus.md): nothing preloaded, no LD_PRELOAD.

    * The embedded interpreter finds its standard library from its build prefix; a virtual
      environment's site-packages (numpy) are not on that interpreter's path: PYTHONPATH.
    """
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    paths = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    env["PYTHONPATH"] = os.pathsep.join(sorted(paths))
    return env


#: Processes per FMU, and how each leaves: return from main, exit(), dlclose then return, or
#: return with the instances freed by an exit handler (as a C++ host's static destructors).
RUNS = 20
LEAVES = ("return", "exit", "unload", "atexit")
STEPS, STEP = 500, 0.002


def _instance(fmu_dir: Path, tmp_path: Path, model: str) -> tuple[list[str], list[str]]:
    """The host's five arguments for an instance of ``model`` (extracted once into
    ``tmp_path``) and the names of the outputs it reads (at most four)."""
    fmu = fmu_dir / f"{model}.fmu"
    md = read_model_description(str(fmu))
    where = tmp_path / model
    if not where.exists():
        extract(str(fmu), str(where))
    binary = where / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    outputs = [v for v in md.modelVariables if v.causality == "output"][:4]
    vrs = ",".join(str(v.valueReference) for v in outputs) or "-"
    args = [str(binary), md.coSimulation.modelIdentifier, md.guid, (where / "resources").as_uri()]
    return [*args, vrs], [v.name for v in outputs]


def _run_host(c_host: Path, order: str, leave: str, *instances: list[str]) -> list[list[float]]:
    """One host process over ``instances``; asserts that it exits 0 and returns each
    instance's output values."""
    done = subprocess.run(
        [str(c_host), str(STEPS), str(STEP), order, leave, *(a for i in instances for a in i)],
        capture_output=True, text=True, env=_host_env(), timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, f"{leave}, {order}: exit status {done.returncode}\n{done.stderr}"
    assert "undefined symbol" not in done.stderr
    lines = [line.split() for line in done.stdout.splitlines()]
    assert len(lines) == len(instances) and all(words[0] == "ok" for words in lines)
    values = [[float(w) for w in words[1:]] for words in lines]
    assert all(math.isfinite(v) for vs in values for v in vs)
    return values


@pytest.mark.parametrize("model", MODELS)
def test_fmu_runs_in_a_native_host_that_exits_normally(fmu_dir, c_host, tmp_path, model):
    """20 processes: instantiate, 500 steps, free, then leave normally (return from main,
    exit(), dlclose and return, or free from an exit handler), so that every exit handler and
    library destructor runs: each process exits 0 and gives the same outputs."""
    instance, names = _instance(fmu_dir, tmp_path, model)
    leaves = [LEAVES[run % len(LEAVES)] for run in range(RUNS)]
    results = [_run_host(c_host, "forward", leave, instance) for leave in leaves]
    assert all(r == results[0] for r in results)
    if model in ("MorphingAircraft", "MorphingAircraftLPV"):  # 1 s from trim: still at V0
        (values,) = results[0]
        assert abs(values[names.index("V_mps")] - 170.15) < 0.01


@pytest.mark.parametrize("order", ["forward", "reverse"])
def test_native_host_runs_two_fmus_and_two_instances_of_one(fmu_dir, c_host, tmp_path, order):
    """The aircraft twice (one binary, two instances) and AISMC in one process, freed in either
    order before the process leaves normally: exit status 0 every time, and each instance
    gives what a process of its own gives."""
    aircraft, _ = _instance(fmu_dir, tmp_path, "MorphingAircraft")
    aismc, _ = _instance(fmu_dir, tmp_path, "AISMC")
    (alone,), (aismc_alone,) = (_run_host(c_host, order, "return", i) for i in (aircraft, aismc))
    for leave in LEAVES:
        first, law, second = _run_host(c_host, order, leave, aircraft, aismc, aircraft)
        assert first == second == alone
        assert law == aismc_alone


def _closed_loop_system(fmu_dir: Path, law: str) -> tuple[list, list]:
    comps = [
        Component("schedule", fmu_dir / "MorphingSchedule.fmu", {"duration_s": 10.0}),
        Component("aircraft", fmu_dir / "MorphingAircraft.fmu"),
        Component("controller", fmu_dir / f"{CONTROLLERS[law]}.fmu", {"sample_period_s": 0.002}),
    ]
    return comps, connections()


@pytest.mark.parametrize("archive", [False, True])
def test_libcosim_runs_the_closed_loop_from_ssp(fmu_dir, tmp_path, params, design_dir, archive):
    """Schedule, aircraft and AISMC from an SSP folder or archive, in libcosim (Jacobi, 2 ms)."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    comps, conns = _closed_loop_system(fmu_dir, "aismc")
    ssp = write_ssp(tmp_path / ("loop.ssp" if archive else "loop"), "closed_loop", comps, conns,
                    0.0, 30.0)  # fmt: skip
    execution = CosimExecution.from_ssp_file(str(ssp), step_size=2_000_000)  # ns
    aircraft = execution.slave_index_from_instance_name("aircraft")
    refs = {v.name.decode(): v.reference for v in execution.slave_variables(aircraft)}
    observer = CosimObserver.create_time_series(buffer_size=20_000)
    execution.add_observer(observer)
    for name in ("V_mps", "h_m"):
        observer.start_time_series(aircraft, refs[name], CosimVariableType.REAL)
    assert execution.simulate_until(30 * 10**9)
    _, _, V = observer.time_series_real_samples(aircraft, refs["V_mps"], 1, 15_001)
    _, _, h = observer.time_series_real_samples(aircraft, refs["h_m"], 1, 15_001)
    V, h = np.array(V), np.array(h)
    assert len(V) > 14_000 and np.all(np.isfinite(V))
    assert np.abs(V - 170.15).max() < 0.5 and np.abs(h - 9144.0).max() < 0.5
    assert abs(V[-1] - 170.15) < 0.1 and abs(h[-1] - 9144.0) < 0.1


SHORT_RUNS = """
name = "short"
[system]
controllers = ["aismc", "hinf"]
[system.schedule]
start_time_s = 1.0
duration_s = 3.0
from = [0.0, 0.8]
to = [0.3, 0.6]
[experiment]
stop_time_s = 6.0
step_s = 0.002
[[variations]]
name = "C+20"
aircraft = { delta_CL = 0.2, delta_CD = 0.2, delta_CM = 0.2 }
"""


def _libcosim_run(ssp: Path, names: list[str], stop_s: float, step_s: float) -> dict:
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    n = round(stop_s / step_s)
    execution = CosimExecution.from_ssp_file(str(ssp), step_size=round(step_s * 1e9))
    observer = CosimObserver.create_time_series(buffer_size=n + 10)
    execution.add_observer(observer)
    where = {}
    for name in names:
        component, variable = name.split(".")
        index = execution.slave_index_from_instance_name(component)
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        where[name] = (index, refs[variable])
        observer.start_time_series(index, refs[variable], CosimVariableType.REAL)
    assert execution.simulate_until(round(stop_s * 1e9))
    return {name: np.array(observer.time_series_real_samples(i, r, 0, n + 1)[2])
            for name, (i, r) in where.items()}  # fmt: skip


SHORT_LPV = SHORT_RUNS.replace("[system]\n", '[system]\nplant = "lpv"\n', 1).replace(
    'name = "C+20"\naircraft = { delta_CL = 0.2, delta_CD = 0.2, delta_CM = 0.2 }',
    'name = "nominal"',
)


#: The same runs climbing 10 m from t = 0.5 s: the ReferenceCommand FMU in the archive.
SHORT_COMMANDED = SHORT_RUNS.replace(
    "[experiment]",
    '[system.reference]\nh_ref_m = { kind = "step", time_s = 0.5, from = 9144.0, to = 9154.0 }'
    "\n[experiment]",
)


@pytest.mark.parametrize(
    "scenario", [SHORT_RUNS, SHORT_LPV, SHORT_COMMANDED], ids=["nonlinear", "lpv", "commanded"]
)
def test_libcosim_runs_the_exported_archive_as_our_jacobi_master_does(fmu_dir, tmp_path, scenario):
    """An archive from `morphsim export-ssp`, unchanged, in libcosim and in our master.

    libcosim's fixed-step algorithm exchanges Jacobi-style (every output read, then every input
    set), so our master with ``algorithm="jacobi"`` must give the same trajectories, to
    rounding. (Our default Gauss-Seidel coupling differs from both by the controllers' one-step
    feedthrough lag; docs/scenarios.md gives the size of that difference.)
    """
    from morphsim.cosim.execution import run
    from morphsim.scenario import export_ssp, load_scenario

    path = tmp_path / "short.toml"
    path.write_text(scenario)
    # The aircraft's outputs, not the controllers' commands: libcosim's observer reads a
    # direct-feedthrough output right after doStep, before the exchange gives it new inputs,
    # while our recorder reads it after the exchange (identical loops, different sampling).
    names = [f"aircraft.{m}" for m in ("V_mps", "alpha_deg", "q_degps", "theta_deg", "h_m")]
    for _, ssp in export_ssp(load_scenario(path), fmu_dir, tmp_path / "ssp"):
        with zipfile.ZipFile(ssp) as z:
            lpv = "resources/MorphingAircraftLPV.fmu" in z.namelist()
            commanded = "resources/ReferenceCommand.fmu" in z.namelist()
        assert lpv == (scenario is SHORT_LPV) and commanded == (scenario is SHORT_COMMANDED)
        theirs = _libcosim_run(ssp, names, 6.0, 0.002)
        jacobi = run(ssp, step=0.002, algorithm="jacobi")
        assert jacobi.status == "ok"
        for name in names:
            # libcosim's observer holds t = 0 .. 5.998 s: the last point is not sampled.
            other = theirs[name]
            assert len(other) == 3000 and len(jacobi.times) == 3001
            ours = jacobi.column(name)[:3000]
            scale = max(np.ptp(ours), 1e-3)
            assert np.abs(ours - other).max() <= 1e-9 * scale + 1e-12, (ssp.name, name)
