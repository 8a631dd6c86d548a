"""Build the project's nine FMI 2.0 co-simulation FMUs (pythonfmu's builder, our FMI binary).

``python build_fmus.py [--out DIR] [--design DIR] [--force]`` builds

========================  =====================================  ==========================
FMU (model identifier)    adapter                                bundled package
========================  =====================================  ==========================
MorphingAircraft          fmus/aircraft/aircraft_slave.py         _morphsim_fmu_aircraft
MorphingAircraftLPV       fmus/aircraft/aircraft_slave.py         _morphsim_fmu_aircraft_lpv
MorphingSchedule          fmus/schedule/schedule_slave.py         _morphsim_fmu_schedule
Sensors                   fmus/sensors/sensors_slave.py           _morphsim_fmu_sensors
ReferenceCommand          fmus/reference/reference_slave.py       _morphsim_fmu_reference
AISMC, ISMC, SMC,         fmus/controller/controller_slave.py     _morphsim_fmu_<law>
LFRHinf
========================  =====================================  ==========================

A controller FMU's slave class sets ``law`` (the unit's ``body``), and the shared adapter
registers that law's tuning parameters and only the outputs that law computes.

Each FMU is self-contained: its resources hold a copy of the numpy-only core modules it needs,
under a package name of its own (``morphsim`` imports rewritten), because the FMUs in one
process share one interpreter and one ``sys.modules``; a controller FMU also holds the design
artefact ``controller_design.npz``, and the LPV aircraft that and ``design_model.npz`` (the
design's LPV samples and TP model). After pythonfmu has written an FMU, the build

* writes units (``UnitDefinitions`` and ``unit=``) and the ModelStructure dependencies into
  ``modelDescription.xml`` (pythonfmu writes neither): the aircraft's (both plants') and the
  schedule's outputs depend on no input, controller commands depend on every input (direct
  feedthrough);
* replaces pythonfmu's prebuilt binaries with morphsim's own FMI 2.0 export layer,
  ``fmus/native/fmi2_python.c``, compiled here with gcc for linux64 only (pythonfmu's prebuilt
  binary corrupts the heap at process exit: docs/fmus.md); the binary links ``libpython``
  (with an rpath to it), which pythonfmu's leaves unlinked, and ``fmus/native/pyglobal.c``,
  which promotes libpython to the global symbol scope, so that a native FMI host that does not
  embed Python can load the FMU with plain ``dlopen(RTLD_LOCAL)`` and exit normally;
* writes ``documentation/index.html``: the one platform (linux64) and what a host needs;
* adds the bundled modules' hash-checked bytecode for the building Python, so that a load does
  not compile them again (another Python compiles the sources);
* declares ``canGetAndSetFMUstate`` and ``canSerializeFMUstate`` true: the adapters save their
  whole internal state (integrators, surfaces, adaptive estimates), not just the variables.

The build is idempotent: an FMU whose inputs (sources, design artefact, Python) are unchanged is
kept. The design artefact comes from ``--design DIR`` (default ``results/design``); when it is
missing, the design pipeline runs and writes it there (its LPV samples are cached).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import py_compile
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from morphsim.control.registry import LAWS
from morphsim.errors import ComputationError
from morphsim.util import FMU_CORE

ROOT = Path(__file__).resolve().parent
SRC = ROOT / "src" / "morphsim"
FMUS = ROOT / "fmus"

#: Core modules the FMUs carry: the package's own list (numpy and the standard library only).
CORE_MODULES = FMU_CORE


class Unit:
    """One FMU to build: its model identifier, adapter, slave class and resources."""

    def __init__(
        self,
        key: str,
        model: str,
        adapter: str,
        base: str,
        body: str = "pass",
        resources: tuple[str, ...] = (),
        feedthrough: bool = False,
        generated: tuple[str, ...] = (),
    ) -> None:
        self.key, self.model, self.adapter, self.base = key, model, adapter, base
        #: Files of the design folder the FMU carries in its resources, and whether its outputs
        #: depend directly on its inputs (a controller's do; a plant's do not).
        self.body, self.resources, self.feedthrough = body, resources, feedthrough
        #: Resources the build computes from the design (:data:`GENERATORS`).
        self.generated = generated

    @property
    def design(self) -> bool:
        """Whether the FMU carries files of the design."""
        return bool(self.resources)

    @property
    def package(self) -> str:
        return f"_morphsim_fmu_{self.key}"

    @property
    def script(self) -> str:
        return f"morphsim_{self.key}_fmu"


#: The aircraft, the schedule, then one controller per law of the registry: the law's key names
#: the unit and is the slave's ``law``, its FMU model names the FMU.
UNITS = (
    Unit("aircraft", "MorphingAircraft", "aircraft/aircraft_slave.py", "MorphingAircraftSlave"),
    Unit(
        "aircraft_lpv",
        "MorphingAircraftLPV",
        "aircraft/aircraft_slave.py",
        "MorphingAircraftLPVSlave",
        resources=("design_model.npz", "controller_design.npz"),
        generated=("lpv_parts.npz",),
    ),
    Unit("schedule", "MorphingSchedule", "schedule/schedule_slave.py", "MorphingScheduleSlave"),
    Unit("sensors", "Sensors", "sensors/sensors_slave.py", "SensorsSlave", feedthrough=True),
    Unit("reference", "ReferenceCommand", "reference/reference_slave.py", "ReferenceCommandSlave"),
    *(
        Unit(
            law.key,
            law.fmu_model,
            "controller/controller_slave.py",
            "ControllerSlave",
            f'law = "{law.key}"',
            resources=("controller_design.npz",),
            feedthrough=True,
        )
        for law in LAWS.values()
    ),
)

_IMPORT = re.compile(r"\bmorphsim\b")

#: The slave script (resources/slavemodule.txt names it). The FMU binary
#: (fmus/native/fmi2_python.c) imports it and instantiates its one class, the subclass of the
#: unit's adapter; it imports it afresh when the cached module came from another folder.
SCRIPT = '''"""FMU {model}: see {module}."""

import sys as _sys

# Loaded again from another folder in the same process (hosts unpack FMUs into fresh temporary
# folders and delete them), the modules cached by the first load point to a folder that may be
# gone: reload the bundled package from the folder being instantiated, which the FMU binary has
# just put first on sys.path.
_cached = _sys.modules.get("{package}")
if _cached is not None and not str(_cached.__file__).startswith(_sys.path[0]):
    for _name in [n for n in _sys.modules if n.split(".")[0] == "{package}"]:
        del _sys.modules[_name]

from {module} import {base}  # noqa: E402


class {model}({base}):
    {body}
'''


def _rewrite(text: str, package: str) -> str:
    return _IMPORT.sub(package, text)


def stage(unit: Unit, where: Path, design_file: Path | None) -> Path:
    """Lay out the slave script, the renamed core package and resources; returns the script."""
    pkg = where / unit.package
    for rel in CORE_MODULES:
        src, dst = SRC / rel, pkg / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if rel == "__init__.py":
            # The bundled copy is not an installed distribution: carry the builder's version.
            from morphsim import __version__

            dst.write_text(
                f'"""morphsim {__version__}, bundled in an FMU."""\n\n'
                f'__version__ = "{__version__}"\n'
            )
        elif rel.endswith(".py"):
            dst.write_text(_rewrite(src.read_text(), unit.package))
        else:
            shutil.copy2(src, dst)
    (pkg / "fmu_common.py").write_text(_rewrite((FMUS / "common.py").read_text(), unit.package))
    adapter = Path(unit.adapter).name
    (pkg / adapter).write_text(_rewrite((FMUS / unit.adapter).read_text(), unit.package))
    module = f"{unit.package}.{adapter[:-3]}"
    script = where / f"{unit.script}.py"
    script.write_text(
        SCRIPT.format(
            model=unit.model, module=module, base=unit.base, package=unit.package, body=unit.body
        )
    )
    for name in unit.resources:
        shutil.copy2(design_file.with_name(name), where / name)
    for name in unit.generated:
        GENERATORS[name](design_file, where / name)
    return script


def _lpv_parts(design_file: Path, out: Path) -> None:
    """The LPV model's perturbation parts at the design's nodes (eq. 72; about 3 s)."""
    import numpy as np

    from morphsim.aircraft.linearize import grid_perturbation_parts
    from morphsim.aircraft.parameters import load_parameters

    with np.load(design_file) as design:
        parts = grid_perturbation_parts(
            load_parameters(), design["sweep_grid"], design["span_grid"],
            design["trim_alpha_rad"],
        )  # fmt: skip
    np.savez(out, **parts)


#: Generated resource -> the function that writes it from the design artefact.
GENERATORS = {"lpv_parts.npz": _lpv_parts}


def _fingerprint(unit: Unit, design_file: Path | None) -> str:
    h = hashlib.sha256()
    files = [SRC / r for r in CORE_MODULES] + [
        FMUS / "common.py",
        FMUS / unit.adapter,
        *NATIVE_SOURCES,
        *sorted(_fmi_headers().glob("fmi2*.h")),
        DOCUMENTATION,
        Path(__file__),
    ]
    files += [design_file.with_name(name) for name in unit.resources]
    if unit.generated:  # what the generators compute with
        files += [SRC / "aircraft" / "linearize.py"]
    for f in files:
        h.update(f.read_bytes())
    h.update(f"{unit.key}|{sys.version}|{_libpython()}".encode())
    return h.hexdigest()[:16]


def _libpython() -> Path | None:
    """The shared libpython of this interpreter, if it has one."""
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    libdir = sysconfig.get_config_var("LIBDIR")
    if not name or not libdir or ".so" not in name:  # a static build has no libpython.so
        return None
    path = Path(libdir) / name
    return path if path.exists() else None


def annotate(xml: bytes, units: dict[str, str], feedthrough: bool) -> bytes:
    """Units, unit definitions and output dependencies in a pythonfmu modelDescription."""
    root = ET.fromstring(xml)
    variables = root.find("ModelVariables")
    used: list[str] = []
    inputs, outputs = [], []
    for i, sv in enumerate(variables.findall("ScalarVariable"), start=1):
        name = sv.get("name")
        if sv.get("causality") == "input":
            inputs.append(i)
        if sv.get("causality") == "output":
            outputs.append(i)
        real = sv.find("Real")
        unit = units.get(name, "")
        if real is not None and unit:
            real.set("unit", unit)
            if unit not in used:
                used.append(unit)
    if used:
        defs = ET.Element("UnitDefinitions")
        for u in used:
            ET.SubElement(defs, "Unit", name=u)
        # UnitDefinitions precede TypeDefinitions/LogCategories/DefaultExperiment/ModelVariables.
        position = list(root).index(root.find("CoSimulation")) + 1
        root.insert(position, defs)
    structure = root.find("ModelStructure")
    outs = structure.find("Outputs")
    if outs is not None:
        depends = " ".join(map(str, inputs)) if feedthrough else ""
        for unknown in outs.findall("Unknown"):
            unknown.set("dependencies", depends)
            if depends:
                unknown.set("dependenciesKind", " ".join("dependent" for _ in inputs))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


#: morphsim's FMI 2.0 export layer (written here: it calls the Python slave through pythonfmu's
#: Fmi2Slave protocol) and the libpython shim linked with it; docs/fmus.md describes both.
NATIVE = FMUS / "native"
LAYER_SOURCE = NATIVE / "fmi2_python.c"
PYGLOBAL_SOURCE = NATIVE / "pyglobal.c"
NATIVE_SOURCES = (LAYER_SOURCE, PYGLOBAL_SOURCE)
#: The pythonfmu releases whose Python side (``Fmi2Slave``: method names, arguments, log queue)
#: the layer calls.
PYTHONFMU_SERIES = "0.7."
#: The only platform the build compiles (and the tests run) a binary for.
PLATFORM = "linux64"


def _check_platform() -> None:
    """The build compiles a linux64 binary only: refuse another platform or pythonfmu."""
    import pythonfmu

    if not (sys.platform.startswith("linux") and sys.maxsize > 2**32):
        raise ComputationError(
            f"build_fmus.py builds FMU binaries for {PLATFORM} only, not for sys.platform = "
            f"{sys.platform!r} ({'64' if sys.maxsize > 2**32 else '32'}-bit)"
        )
    if not pythonfmu.__version__.startswith(PYTHONFMU_SERIES):
        raise ComputationError(
            f"pythonfmu {pythonfmu.__version__} is installed; fmus/native/fmi2_python.c calls "
            f"the Fmi2Slave of pythonfmu {PYTHONFMU_SERIES}x (pip install -c constraints.txt)"
        )


def _compiler() -> str:
    """The C compiler (gcc) that builds the FMU binary."""
    exe = shutil.which("gcc") or shutil.which("cc")
    if exe is None:
        raise ComputationError(
            "no C compiler (gcc or cc on PATH): build_fmus.py compiles the FMU binary from "
            "fmus/native/fmi2_python.c (apt-get install gcc)"
        )
    return exe


def _python_include() -> Path:
    """This interpreter's C headers, where ``Python.h`` is."""
    include = Path(sysconfig.get_paths()["include"])
    if not (include / "Python.h").is_file():
        raise ComputationError(
            f"{include / 'Python.h'} does not exist: the FMU binary needs this interpreter's "
            "development headers (apt-get install python3-dev, or a Python built from source)"
        )
    return include


def _fmi_headers() -> Path:
    """The FMI 2.0 standard headers (``fmi2Functions.h`` and the two it includes), as fmpy, a
    dependency of morphsim, ships them."""
    import fmpy

    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (folder / "fmi2Functions.h").is_file():
        raise ComputationError(
            f"{folder / 'fmi2Functions.h'} does not exist: the FMU binary is compiled against "
            "the FMI 2.0 headers that fmpy ships (pip install -c constraints.txt fmpy)"
        )
    return folder


def compile_command(compiler: str, out: Path, libpython: Path | None) -> list[str]:
    """The gcc command that builds the FMU binary ``out``.

    Parameters
    ----------
    compiler
        The C compiler (``gcc``).
    out
        The shared library to write.
    libpython
        The interpreter's shared libpython, linked with an rpath to its folder and promoted to
        the global scope by ``pyglobal.c``; ``None`` for a static interpreter (the binary then
        loads in Python hosts only, which provide the Python symbols).

    Returns
    -------
    list of str
        The command line.
    """
    # The interpreter the binary starts in a native host: its standard library and
    # site-packages are found from this prefix, not from whichever python3 is first on the
    # host's PATH (PYTHONHOME, if the host sets it, still wins).
    home = json.dumps(sys.base_prefix)  # a C string literal: quotes and backslashes escaped
    command = [
        compiler,
        "-std=c11",
        "-shared",
        "-fPIC",
        "-O2",
        "-Wall",
        "-Wextra",
        "-fvisibility=hidden",  # only the fmi2 functions (FMI2_Export) are exported
        f"-I{_python_include()}",
        f"-I{_fmi_headers()}",
        f"-DMORPHSIM_PYTHON_HOME={home}",
        "-o",
        str(out),
        str(LAYER_SOURCE),
    ]
    if libpython is not None:
        command += [
            f'-DMORPHSIM_LIBPYTHON="{libpython.name}"',
            str(PYGLOBAL_SOURCE),
            f"-L{libpython.parent}",
            f"-l:{libpython.name}",
            f"-Wl,-rpath,{libpython.parent}",
            "-Wl,--no-undefined",  # every symbol resolved here, none left to the host
        ]
    # nodelete: the interpreter lives as long as the process (dlclose must not unload the code
    # that finalizes it at exit, nor let the next load start a second interpreter).
    return [*command, "-Wl,-z,nodelete", "-lpthread", "-lm", "-ldl"]


def compile_binary(where: Path) -> Path:
    """Compile the FMU binary (the same for every FMU of a build) into ``where``.

    Parameters
    ----------
    where
        A folder for the library.

    Returns
    -------
    Path
        ``where/fmi2_python.so``.

    Raises
    ------
    ComputationError
        Another platform or pythonfmu release, no compiler, no Python or FMI headers, or the
        compiler failed (its messages included).
    """
    _check_platform()
    out = where / "fmi2_python.so"
    command = compile_command(_compiler(), out, _libpython())
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode == 0 and done.stderr.strip():
        # The sources are -Wall -Wextra clean here (tested); another compiler's new warning is
        # shown, not fatal.
        print(f"build_fmus.py: the compiler warned:\n{done.stderr.strip()}", file=sys.stderr)
    if done.returncode != 0:
        raise ComputationError(
            f"compiling fmus/native/fmi2_python.c failed (exit {done.returncode}):\n"
            f"{' '.join(command)}\n{done.stderr.strip()}"
        )
    return out


#: The template of every FMU's ``documentation/index.html`` (``str.format`` fields: model,
#: description, version, pythonfmu, libpython).
DOCUMENTATION = FMUS / "documentation.html"


def documentation(model: str, description: str, libpython: Path | None) -> str:
    """The FMU's ``documentation/index.html``: what it is, its one platform, what a host needs."""
    import html

    import pythonfmu

    from morphsim import __version__

    where = f"<code>{html.escape(str(libpython))}</code>" if libpython else "a static CPython"
    return DOCUMENTATION.read_text("utf-8").format(
        model=html.escape(model),
        description=html.escape(description.rstrip(".")),
        version=__version__,
        pythonfmu=pythonfmu.__version__,
        libpython=where,
    )


def _bytecode(name: str, source: bytes) -> tuple[str, bytes]:
    """The ``__pycache__`` entry of a bundled module for this Python: hash-checked bytecode.

    A host unpacks the FMU into a fresh folder at each load, so without it every load compiles
    the bundled package again (about 50 ms of a three-FMU system's load). A hash-checked pyc
    stays valid whatever the unpacked files' times, and Python compiles the source as before
    where the source differs or the host's Python is another version (another cache tag).
    """
    with tempfile.TemporaryDirectory(prefix="morphsim_pyc_") as tmp:
        src, pyc = Path(tmp) / "module.py", Path(tmp) / "module.pyc"
        src.write_bytes(source)
        py_compile.compile(
            str(src),
            cfile=str(pyc),
            dfile=name,
            doraise=True,
            invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH,
        )
        return importlib.util.cache_from_source(name), pyc.read_bytes()


def _postprocess(fmu: Path, unit: Unit, units: dict[str, str], binary: Path) -> None:
    """Rewrite the FMU archive: annotated modelDescription, ``binary`` as its only binary
    (pythonfmu's prebuilt ones, win64 included, are dropped: they carry the teardown defect and
    nothing here builds or tests them), the bundled modules' bytecode (:func:`_bytecode`) and
    ``documentation/index.html``."""
    tmp = fmu.with_name(fmu.name + ".tmp")
    description = unit.model
    # Stored, not deflated: a host unpacks an FMU at every load, and the modules' bytecode and
    # the binary would add 0.2 MB unpacked to the 1 MB archive but cost zlib time at each load.
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            if info.filename.startswith(("binaries/", "documentation/")):
                continue
            data = src.read(info.filename)
            if info.filename == "modelDescription.xml":
                data = annotate(data, units, feedthrough=unit.feedthrough)
                description = ET.fromstring(data).get("description") or unit.model
            dst.writestr(info, data)
            if info.filename.startswith("resources/") and info.filename.endswith(".py"):
                dst.writestr(*_bytecode(info.filename, data))
        dst.write(binary, f"binaries/{PLATFORM}/{unit.model}.so")
        page = documentation(unit.model, description, _libpython())
        dst.writestr("documentation/index.html", page)
    tmp.replace(fmu)


def _check_isolated(script: Path, unit: Unit) -> dict[str, str]:
    """Import the staged slave in a clean interpreter without the project on its path: it must
    not reach for the host's morphsim, scipy or cvxpy. Returns the slave's variable units."""
    code = (
        "import json, sys\n"
        f"sys.path.insert(0, {str(script.parent)!r})\n"
        f"import {unit.script} as m\n"
        f"s = m.{unit.model}(instance_name='check', resources={str(script.parent)!r})\n"
        "top = {k.split('.')[0] for k in sys.modules}\n"
        "bad = sorted(top & {'morphsim', 'scipy', 'cvxpy'})\n"
        "print(json.dumps({'bad': bad, 'units': s.units}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run(
        [sys.executable, "-I", "-c", code],
        capture_output=True,
        text=True,
        env=env,
        cwd=script.parent,
    )
    if done.returncode != 0:
        raise RuntimeError(f"{unit.model}: the staged slave does not import:\n{done.stderr}")
    report = json.loads(done.stdout.strip().splitlines()[-1])
    if report["bad"]:
        raise RuntimeError(f"{unit.model}: the staged slave imports {report['bad']}")
    return report["units"]


def _forget(unit: Unit, where: str) -> None:
    """Undo what pythonfmu's builder leaves in this process: the staged modules (imported from
    a folder about to be deleted) and that folder on sys.path. Otherwise an FMU loaded later in
    the same process would find the stale build-time modules instead of its own."""
    for name in list(sys.modules):
        if name == unit.script or name.split(".")[0] == unit.package:
            del sys.modules[name]
    while where in sys.path:
        sys.path.remove(where)


def ensure_design(design_dir: Path) -> Path:
    """The controller artefact in ``design_dir``, designing it first if it is missing."""
    path = design_dir / "controller_design.npz"
    if path.exists():
        return path
    print(f"build_fmus.py: no design artefact in {design_dir}; running the design (~2 min)")
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.design.controllers import design_controllers, design_key, save_controller_design

    design_dir.mkdir(parents=True, exist_ok=True)
    parameters = load_parameters()
    key = design_key(parameters)  # so that morphsim design and paper can reuse it
    save_controller_design(design_controllers(parameters), design_dir, key=key)
    return path


def build_all(
    out: Path, design_dir: Path, force: bool = False, only: tuple[str, ...] | None = None
) -> list[dict]:
    """Build (or keep) every FMU in ``out``; returns one record per FMU."""
    from pythonfmu.builder import FmuBuilder

    out.mkdir(parents=True, exist_ok=True)
    units = [u for u in UNITS if only is None or u.key in only]
    design_file = ensure_design(design_dir) if any(u.design for u in units) else None
    stale = [u for u in units if force or not _up_to_date(u, out, design_file)]
    if stale:
        with tempfile.TemporaryDirectory(prefix="morphsim_native_") as shared:
            binary = compile_binary(Path(shared))  # once for the whole build
            for unit in stale:
                _build_one(unit, out, design_file, binary, FmuBuilder)
    if design_file is not None:
        # Which design the folder's controllers carry, so a later check knows what "stale" means.
        (out / BUILD_RECORD).write_text(json.dumps({"design": str(design_dir.resolve())}))
    return [
        {"fmu": str(out / f"{u.model}.fmu"), "status": "built" if u in stale else "up to date"}
        for u in units
    ]


#: Written beside the FMUs by :func:`build_all`: the design folder they were built from.
BUILD_RECORD = ".build.json"


def out_of_date(out: Path, design_dir: Path | None = None) -> tuple[list[str], Path]:
    """The models in ``out`` that are missing or were built from other inputs, and the design
    folder they are judged against (``design_dir``, else the one recorded at the last build,
    else ``results/design``). An FMU without a fingerprint (built elsewhere) is left alone."""
    if design_dir is None:
        try:
            design_dir = Path(json.loads((out / BUILD_RECORD).read_text())["design"])
        except (OSError, ValueError, KeyError, TypeError):
            design_dir = ROOT / "results" / "design"
    artefact = design_dir / "controller_design.npz"
    stale = []
    for unit in UNITS:
        fmu, stamp = out / f"{unit.model}.fmu", out / f".{unit.model}.fingerprint"
        if not fmu.exists():
            stale.append(unit.model)
        elif not stamp.exists() or any(
            not artefact.with_name(name).exists() for name in unit.resources
        ):
            continue  # built elsewhere, or no design to judge it against
        elif not _up_to_date(unit, out, artefact):
            stale.append(unit.model)
    return stale, design_dir


def ensure_fmus(out: Path, design_dir: Path | None = None, say=print) -> list[str]:
    """Build the FMUs in ``out`` that are missing or out of date (see :func:`out_of_date`),
    saying so through ``say``; returns the models built."""
    stale, design_dir = out_of_date(out, design_dir)
    if not stale:
        return []
    say(
        f"FMUs missing or out of date in {out}: {', '.join(stale)}; building them from "
        f"{design_dir} (about 10 s each)"
    )
    keys = tuple(u.key for u in UNITS if u.model in stale)
    records = build_all(out, design_dir, only=keys)
    return [Path(r["fmu"]).stem for r in records if r["status"] == "built"]


def _up_to_date(unit: Unit, out: Path, design_file: Path | None) -> bool:
    """Whether the FMU in ``out`` was built from these very inputs."""
    fmu, stamp = out / f"{unit.model}.fmu", out / f".{unit.model}.fingerprint"
    return fmu.exists() and stamp.exists() and stamp.read_text() == _fingerprint(unit, design_file)


def _build_one(unit: Unit, out: Path, design_file: Path | None, binary: Path, builder) -> None:
    """Stage, check, build and post-process one FMU; it replaces ``out``'s copy atomically."""
    fmu = out / f"{unit.model}.fmu"
    with tempfile.TemporaryDirectory(prefix=f"morphsim_{unit.key}_") as where:
        script = stage(unit, Path(where), design_file)
        units_of = _check_isolated(script, unit)
        project = [Path(where) / unit.package]
        project += [Path(where) / name for name in (*unit.resources, *unit.generated)]
        try:
            built = builder.build_FMU(
                script,
                dest=Path(where) / "out",
                project_files=project,
                canGetAndSetFMUstate=True,
                canSerializeFMUstate=True,
            )
        finally:
            _forget(unit, where)
        _postprocess(Path(built), unit, units_of, binary)
        tmp = fmu.with_name(fmu.name + ".part")
        shutil.copy2(built, tmp)
        tmp.replace(fmu)
    (out / f".{unit.model}.fingerprint").write_text(_fingerprint(unit, design_file))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--out",
        type=Path,
        default=ROOT / "results" / "fmus",
        help="folder for the FMUs (default results/fmus)",
    )
    parser.add_argument(
        "--design",
        type=Path,
        default=ROOT / "results" / "design",
        help="folder of controller_design.npz (designed when missing)",
    )
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    args = parser.parse_args(argv)
    try:
        records = build_all(args.out, args.design, args.force)
    except Exception as exc:
        print(f"build_fmus.py: {exc}", file=sys.stderr)
        return 1
    try:
        for r in records:
            print(f"{r['status']:>10}  {r['fmu']}")
    except BrokenPipeError:  # the reader (| head) left early
        sys.stderr.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
