"""Small fmpy drivers for the FMU tests: load an FMU instance and run the closed loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    defaultCallbacks,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from morphsim.scenario import MEASUREMENTS, SHAPE


class Instance:
    """An instantiated FMU with its value references by name, and the messages it logged."""

    def __init__(self, fmu: Path, name: str, unzip_dir: str | None = None,
                 messages: list | None = None) -> None:  # fmt: skip
        self.md = read_model_description(str(fmu))
        self.dir = unzip_dir or extract(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = [] if messages is None else messages

        def logger(component, instance, status, category, message):
            self.messages.append((status, message.decode(errors="replace")))

        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self.callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self.callbacks.freeMemory = defaultCallbacks.freeMemory
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)  # fmt: skip
        self.fmu.instantiate(loggingOn=True, callbacks=self.callbacks)

    def log_text(self) -> str:
        return "\n".join(m for _, m in self.messages)

    def get(self, names) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, names, values) -> None:
        self.fmu.setReal([self.vr[n] for n in names], list(values))

    def start(self, t0: float = 0.0) -> None:
        self.fmu.setupExperiment(startTime=t0)
        self.fmu.enterInitializationMode()

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def closed_loop(schedule: Instance, aircraft: Instance, controller: Instance, t_end: float,
                h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Gauss-Seidel: schedule -> aircraft and controller; aircraft -> controller -> aircraft.

    Returns times, measurements (n, 5) and commands (n, 2) at the communication points.
    """

    def exchange():
        s = schedule.get(SHAPE)
        aircraft.set(SHAPE, s)
        controller.set(("sweep_ratio", "span_ratio"), (s[0], s[3]))
        y = aircraft.get(MEASUREMENTS)
        controller.set(MEASUREMENTS, y)
        u = controller.get(("elevator_deg", "throttle_pct"))
        aircraft.set(("elevator_deg", "throttle_pct"), u)
        return y, u

    for unit in (schedule, aircraft, controller):
        unit.start()
    exchange()
    for unit in (schedule, aircraft, controller):
        unit.fmu.exitInitializationMode()
    n = round(t_end / h)
    Y, U = np.empty((n + 1, 5)), np.empty((n + 1, 2))
    for k in range(n + 1):
        Y[k], U[k] = exchange()
        if k < n:
            for unit in (schedule, aircraft, controller):
                unit.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    return np.arange(n + 1) * h, Y, U


# Small FMUs the master's tests build for themselves ------------------------------------------
#: What each pythonfmu test script starts with.
PYTHONFMU_HEADER = (
    "from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real\n"
    "from pythonfmu import String\n"
    "from pythonfmu.enums import Fmi2Initial, Fmi2Status\n"
)


def build_python_fmu(out: Path, name: str, code: str, feedthrough: bool = True,
                     units: dict[str, str] | None = None) -> Path:  # fmt: skip
    """Build the pythonfmu script ``code`` (after :data:`PYTHONFMU_HEADER`) as an FMU in ``out``
    the way build_fmus.py builds ours: pythonfmu's builder for the archive, morphsim's FMI layer
    (fmus/native/fmi2_python.c) as its binary, its outputs declared with (or without) direct
    feedthrough and its Real variables in ``units``."""
    import sys
    import zipfile

    from pythonfmu.builder import FmuBuilder

    from morphsim.paper import load_build_fmus

    build_fmus = load_build_fmus()
    src = out / "src" / name
    src.mkdir(parents=True)
    script = src / f"{name}.py"
    script.write_text(PYTHONFMU_HEADER + code)
    fmu = Path(FmuBuilder.build_FMU(script, dest=out))
    sys.modules.pop(name, None)
    while str(src) in sys.path:
        sys.path.remove(str(src))
    binary = out / "fmi2_python.so"
    if not binary.is_file():
        binary = build_fmus.compile_binary(out)
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(fmu) as a, zipfile.ZipFile(tmp, "w") as b:
        for info in a.infolist():
            if info.filename.startswith("binaries/"):
                continue  # pythonfmu's prebuilt binaries: ours replaces them
            data = a.read(info.filename)
            if info.filename == "modelDescription.xml":
                # pythonfmu cannot declare output dependencies or units.
                data = build_fmus.annotate(data, units or {}, feedthrough=feedthrough)
            b.writestr(info, data)
        b.write(binary, f"binaries/linux64/{fmu.stem}.so")
    tmp.replace(fmu)
    return fmu


C_FMU_SOURCE = Path(__file__).with_name("c_fmu") / "typed.c"


def compile_c_fmu(out: Path) -> Path:
    """``tests/c_fmu/typed.c`` compiled with gcc against fmpy's FMI 2.0 headers."""
    import subprocess

    import fmpy

    headers = Path(fmpy.__file__).parent / "c-code"
    library = out / "typed.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-Wall", "-Werror", "-Wno-unused-parameter",
                    f"-I{headers}", "-o", str(library), str(C_FMU_SOURCE)],
                   check=True, capture_output=True, text=True)  # fmt: skip
    return library


def c_fmu(library: Path, out: Path, name: str, u_unit: str = "", y_unit: str = "",
          n_in_type: str = "Integer") -> Path:  # fmt: skip
    """The compiled ``typed.c`` as the FMU ``out/name.fmu``; the units of ``u`` and ``y`` and the
    declared type of ``n_in`` and ``n_twice`` (``"Enumeration"`` to make them one) vary its
    model description."""
    import zipfile

    def unit(u: str) -> str:
        return f' unit="{u}"' if u else ""

    units = "".join(f'<Unit name="{u}"/>' for u in dict.fromkeys([u_unit, y_unit]) if u)
    enum = n_in_type == "Enumeration"
    n_in = '<Enumeration declaredType="Mode" start="0"/>' if enum else '<Integer start="0"/>'
    variables = [  # name, value reference, causality, variability, type element
        ("u", 0, "input", "continuous", f'<Real start="0"{unit(u_unit)}/>'),
        ("y", 1, "output", "continuous", f"<Real{unit(y_unit)}/>"),
        ("gain", 2, "parameter", "fixed", '<Real start="3"/>'),
        ("count", 0, "output", "discrete", "<Integer/>"),
        ("limit", 1, "parameter", "fixed", '<Integer start="0"/>'),
        ("n_in", 2, "input", "discrete", n_in),
        ("n_twice", 3, "output", "discrete", n_in.replace(' start="0"', "")),
        ("odd", 0, "output", "discrete", "<Boolean/>"),
        ("b_in", 1, "input", "discrete", '<Boolean start="false"/>'),
        ("b_not", 2, "output", "discrete", "<Boolean/>"),
        ("label", 0, "output", "discrete", "<String/>"),
        ("s_in", 1, "input", "discrete", '<String start=""/>'),
        ("s_echo", 2, "output", "discrete", "<String/>"),
    ]
    rows = "\n".join(
        f'    <ScalarVariable name="{v}" valueReference="{vr}" causality="{c}" '
        f'variability="{var}">{e}</ScalarVariable>'
        for v, vr, c, var, e in variables
    )
    # 1-based indices: y <- u, n_twice <- n_in, b_not <- b_in, s_echo <- s_in; the rest none.
    unknowns = "".join(
        f'<Unknown index="{i}" dependencies="{d}"/>'
        for i, d in ((2, "1"), (4, ""), (7, "6"), (8, ""), (10, "9"), (11, ""), (13, "12"))
    )
    enumeration = (
        '<TypeDefinitions><SimpleType name="Mode"><Enumeration><Item name="a" value="0"/>'
        '<Item name="b" value="1"/><Item name="c" value="2"/></Enumeration></SimpleType>'
        "</TypeDefinitions>"
    )
    xml = f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{typed-{name}}}"
    generationTool="tests/c_fmu/typed.c" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"/>
  {f"<UnitDefinitions>{units}</UnitDefinitions>" if units else ""}
  {enumeration if enum else ""}
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.1"/>
  <ModelVariables>
{rows}
  </ModelVariables>
  <ModelStructure>
    <Outputs>{unknowns}</Outputs>
    <InitialUnknowns>{unknowns}</InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""
    fmu = out / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", xml)
        z.write(library, f"binaries/linux64/{name}.so")
    return fmu
