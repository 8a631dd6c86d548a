"""The *system*: an SSP 1.0 system loaded into instantiated FMI 2.0 co-simulation FMUs.

:func:`load` reads ``SystemStructure.ssd`` with fmpy's SSP reader (and the DefaultExperiment
with its communication step, the OSP annotation :mod:`morphsim.cosim.ssp` writes), unpacks and
instantiates every component, applies its ParameterBindings and resolves every connection to a
:class:`Connection` of value references once. :meth:`System.reset` (fmi2Reset, then the
parameter values again) readies a loaded system for another run; :meth:`System.close` frees it.

:func:`fmus_loaded` says whether this process has loaded an FMU at all: such a process should
leave with :func:`morphsim.util.exit_now` once its results are written (docs/fmus.md).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from morphsim.errors import ComputationError, InputError

__all__ = [
    "CONNECTION_TYPES",
    "Connection",
    "CosimError",
    "CosimInputError",
    "Slave",
    "System",
    "fmus_loaded",
    "load",
    "texts",
]


#: The FMI 2.0 types a connection may carry (an Enumeration is refused: its items may differ).
CONNECTION_TYPES = ("Real", "Integer", "Boolean", "String")


class CosimInputError(InputError):
    """The system or a setting given cannot be run (a bad file, connection, parameter, step);
    the message names the part at fault."""


class CosimError(ComputationError):
    """A valid system failed while it was set up or run; the message names the component."""


# Set by load() once an FMU binary is in the process: one that is pythonfmu's prebuilt binary
# corrupts the heap in its exit-time teardown (docs/fmus.md).
_fmus_loaded = False


def texts(values: list) -> list[str]:
    """FMI strings as fmpy's getString returns them (bytes, or None) as text."""
    return ["" if v is None else v.decode("utf-8") for v in values]


def fmus_loaded() -> bool:
    """True once this process has loaded an FMU (see :func:`morphsim.util.exit_now`)."""
    return _fmus_loaded


@dataclass
class Slave:
    """One instantiated component: its FMU, model description and value references."""

    name: str
    fmu: object  # fmpy.fmi2.FMU2Slave
    md: object  # fmpy.model_description.ModelDescription
    vr: dict[str, int]
    outputs: list[str]
    inputs: list[str]
    depends: dict[str, list[str]]  # output -> inputs it depends on directly
    types: dict[str, str] = field(default_factory=dict)  # variable -> FMI type ("Real", ...)
    units: dict[str, str | None] = field(default_factory=dict)  # variable -> unit, if declared
    messages: list[tuple[int, str]] = field(default_factory=list)  # (status, text) it logged
    callbacks: object = None  # kept alive as long as the FMU
    bindings: dict[str, object] = field(default_factory=dict)  # the SSP's parameter values

    def logged_errors(self, limit: int = 3) -> str:
        """The last ``limit`` messages the FMU logged at fmi2Discard or worse, joined."""
        return _last_errors(self.messages, limit)


@dataclass(frozen=True)
class Connection:
    """A resolved SSP connection, ``source_component.source_variable -> target_component.
    target_variable``: the slaves by index into :attr:`System.slaves` and the variables by
    value reference, with their names for messages.

    ``type`` is the FMI type both ends carry (:data:`CONNECTION_TYPES`); each type travels
    through its own get/set pair. ``factor`` and ``offset`` are the SSP LinearTransformation of
    a Real connection (``target = factor * source + offset``), identity without one.
    """

    source: int
    source_component: str
    source_vr: int
    source_variable: str
    target: int
    target_component: str
    target_vr: int
    target_variable: str
    type: str = "Real"
    factor: float = 1.0
    offset: float = 0.0

    def __str__(self) -> str:
        return (
            f"{self.source_component}.{self.source_variable} -> "
            f"{self.target_component}.{self.target_variable}"
        )


@dataclass
class System:
    """A loaded SSP system ready to run; :meth:`close` frees the FMUs and the unpacked files."""

    name: str
    slaves: list[Slave]
    connections: list[Connection]
    start_time: float
    stop_time: float | None
    workdir: str
    source: str
    guids: dict[str, str] = field(default_factory=dict)
    tools: dict[str, str] = field(default_factory=dict)
    step_size: float | None = None  # the SSD's communication step (OSP or OMS annotation)
    description: str | None = None  # the SSD system's description (a human-readable name)

    def reset(self, parameters: dict[str, dict[str, object]] | None = None) -> None:
        """Back to the state after loading, for another run.

        Parameters
        ----------
        parameters
            Component -> variable name -> value, applied on top of the SSP's own parameter
            values after fmi2Reset on every FMU.
        """
        parameters = parameters or {}
        unknown = set(parameters) - {s.name for s in self.slaves}
        if unknown:
            raise CosimInputError(f"no component {sorted(unknown)} in system {self.name!r}")
        for s in self.slaves:
            s.messages.clear()
            s.fmu.reset()
            for name, value in {**s.bindings, **parameters.get(s.name, {})}.items():
                _set_start(s, name, value)

    def close(self) -> None:
        """Terminate and free every FMU (ignoring their errors) and remove the unpacked files."""
        for s in self.slaves:
            try:
                s.fmu.terminate()
            except Exception:
                pass
            try:
                s.fmu.freeInstance()
            except Exception:
                pass
        shutil.rmtree(self.workdir, ignore_errors=True)


def _archive(path: Path, workdir: str) -> Path:
    """The system as a ``.ssp`` archive (fmpy's reader reads archives): a folder is packed."""
    if path.is_file():
        return path
    if not (path / "SystemStructure.ssd").is_file():
        raise CosimInputError(
            f"{path} is neither an .ssp archive nor a folder with SystemStructure.ssd"
        )
    packed = Path(workdir) / f"{path.name}.ssp"
    with zipfile.ZipFile(packed, "w") as z:
        for f in sorted(path.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(path).as_posix())
    return packed


def _read_ssd(path: Path, archive: Path) -> bytes:
    """The archive's ``SystemStructure.ssd``; :class:`CosimInputError` naming ``path`` (the file
    the user gave) when the archive is not a zip file, or holds no SSD (an FMU, say)."""
    try:
        with zipfile.ZipFile(archive) as z:
            names = set(z.namelist())
            if "SystemStructure.ssd" in names:
                return z.read("SystemStructure.ssd")
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise CosimInputError(
            f"{path} is not an SSP archive: not a readable zip file ({exc})"
        ) from None
    if "modelDescription.xml" in names:
        raise CosimInputError(
            f"{path} is an FMU, not an SSP archive (it has no "
            "SystemStructure.ssd); wrap it in an SSP, e.g. with "
            "`morphsim export-ssp`"
        )
    raise CosimInputError(f"{path} is not an SSP archive: it has no SystemStructure.ssd")


def _seconds(where: str, text: str | None, positive: bool = False) -> float:
    """An SSD time attribute as a finite float (> 0 if ``positive``); else
    :class:`CosimInputError`."""
    try:
        value = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        value = math.nan
    if not math.isfinite(value) or (positive and value <= 0):
        raise CosimInputError(
            f"{where} = {text!r} must be a finite number{' > 0' if positive else ''}"
        )
    return value


def _default_experiment(path: Path, ssd: bytes) -> dict[str, float]:
    """The SSD's DefaultExperiment (fmpy's reader skips it): ``startTime``, ``stopTime`` and
    ``step``, the OSP fixed-step annotation's ``baseStepSize`` or, without one, the system's
    OpenModelica fixed-step master's ``stepSize``; each only if present."""
    from xml.etree import ElementTree as ET

    from morphsim.cosim.ssp import OMS, OMS_ANNOTATION, OSP, OSP_ANNOTATION, SSC, SSD

    try:
        root = ET.fromstring(ssd)
    except ET.ParseError as exc:
        raise CosimInputError(
            f"{path}: SystemStructure.ssd is not well-formed XML ({exc})"
        ) from None
    oms = f"{{{SSD}}}Annotations/{{{SSC}}}Annotation[@type='{OMS_ANNOTATION}']"
    master = root.find(
        f"{{{SSD}}}System/{oms}/{{{OMS}}}Annotations/{{{OMS}}}SimulationInformation/"
        f"{{{OMS}}}FixedStepMaster"
    )
    step = {}
    if master is not None and master.get("stepSize") is not None:
        where = f"{path}: System FixedStepMaster stepSize"
        step["step"] = _seconds(where, master.get("stepSize"), positive=True)
    element = root.find(f"{{{SSD}}}DefaultExperiment")
    if element is None:
        return step
    where = f"{path}: DefaultExperiment"
    out = {
        key: _seconds(f"{where} {key}", element.get(key))
        for key in ("startTime", "stopTime")
        if key in element.attrib
    } | step
    for annotation in element.iterfind(f"{{{SSD}}}Annotations/{{{SSC}}}Annotation"):
        if annotation.get("type") == OSP_ANNOTATION:
            fixed = annotation.find(f"{{{OSP}}}Algorithm/{{{OSP}}}FixedStepAlgorithm")
            if fixed is not None:
                out["step"] = _seconds(
                    f"{where} FixedStepAlgorithm baseStepSize",
                    fixed.get("baseStepSize"),
                    positive=True,
                )
    return out


def _parameter_values(component) -> dict[str, object]:
    values: dict[str, object] = {}
    for binding in component.parameterBindings:
        for parameter_set in binding.parameterValues:
            for p in parameter_set.parameters:
                values[p.name] = p.value if p.type != "Real" else float(p.value)
    return values


def _set_start(slave: Slave, name: str, value) -> None:
    var = next((v for v in slave.md.modelVariables if v.name == name), None)
    if var is None:
        raise CosimInputError(
            f"component {slave.name!r} has no variable {name!r} (ParameterBinding)"
        )
    vr = [var.valueReference]
    if var.type == "Real":
        slave.fmu.setReal(vr, [float(value)])
    elif var.type in ("Integer", "Enumeration"):
        slave.fmu.setInteger(vr, [int(value)])
    elif var.type == "Boolean":
        slave.fmu.setBoolean(vr, [str(value).lower() in ("true", "1")])
    else:
        slave.fmu.setString(vr, [str(value)])


def _callbacks(messages: list):
    """FMI callbacks whose logger keeps (status, message) in ``messages``."""
    from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    def logger(env, instance, status, category, message):
        # The message is a printf format (FMI 2.0): without arguments, "%%" stands for "%".
        text = message.decode("utf-8", errors="replace").replace("%%", "%")
        messages.append((int(status), text))
        del messages[:-50]  # a bounded tail is what an error report needs

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = defaultCallbacks.allocateMemory
    cb.freeMemory = defaultCallbacks.freeMemory
    return cb


def _last_errors(messages: list, limit: int = 3) -> str:
    """The last messages logged at fmi2Discard or worse, joined."""
    bad = [text for status, text in messages if status >= 2]
    return " | ".join(bad[-limit:])


def _slave(path: Path, workdir: str, component) -> Slave:
    """Unpack, instantiate and parameterize one SSD component."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave

    from morphsim.cosim.ssp import read_fmu_description

    global _fmus_loaded
    if not hasattr(component, "source") or component.source is None:
        raise CosimInputError(f"{path}: element {component.name!r} is not an FMU component")
    fmu_path = Path(workdir) / "ssp" / component.source
    where = f"{path}: component {component.name!r}"
    if not fmu_path.is_file():
        raise CosimInputError(f"{where}: its FMU {component.source} is not in the system")
    try:
        md = read_fmu_description(fmu_path, shown=component.source, validate=True)
    except ValueError as exc:
        raise CosimInputError(f"{where}: {exc}") from None
    if md.coSimulation is None:
        raise CosimInputError(f"{where}: {component.source} has no co-simulation interface")
    try:
        unzip = extract(str(fmu_path), str(Path(workdir) / component.name))
        fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzip,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=component.name,
        )
    except Exception as exc:  # a damaged archive member, a binary that does not load
        raise CosimInputError(
            f"{where}: {component.source} cannot be loaded: {type(exc).__name__}: {exc}"
        ) from None
    messages: list[tuple[int, str]] = []
    callbacks = _callbacks(messages)
    _fmus_loaded = True
    try:
        fmu.instantiate(callbacks=callbacks, loggingOn=True)
    except Exception as exc:
        why = _last_errors(messages) or exc
        raise CosimError(
            f"component {component.name!r} ({component.source}) failed to instantiate: {why}"
        ) from None
    variables = md.modelVariables
    inputs = [v.name for v in variables if v.causality == "input"]
    depends = {}
    for unknown in md.outputs:
        deps = unknown.dependencies
        # No dependencies attribute: the output may depend on every input (FMI 2.0).
        depends[unknown.variable.name] = (
            inputs if deps is None else [d.name for d in deps if d.causality == "input"]
        )
    slave = Slave(
        name=component.name,
        fmu=fmu,
        md=md,
        vr={v.name: v.valueReference for v in variables},
        outputs=[v.name for v in variables if v.causality == "output"],
        inputs=inputs,
        depends=depends,
        messages=messages,
        callbacks=callbacks,
        bindings=_parameter_values(component),
        types={v.name: v.type for v in variables},
        units={v.name: _unit(v) for v in variables},
    )
    for name, value in slave.bindings.items():
        _set_start(slave, name, value)
    return slave


def _unit(variable) -> str | None:
    """A variable's unit: its own, else its declared type's (FMI 2.0 TypeDefinitions)."""
    declared = getattr(variable, "declaredType", None)
    return variable.unit or (declared.unit if declared is not None else None)


def _connection(index: dict[str, int], slaves: list[Slave], c) -> Connection:
    """An SSD connection resolved to slave indices and value references (output -> input),
    refused when the master could not carry it faithfully: other FMI types at its two ends, a
    type it does not exchange, or units that differ without a LinearTransformation."""
    where = f"{c.startElement}.{c.startConnector} -> {c.endElement}.{c.endConnector}"
    try:
        src, dst = index[c.startElement], index[c.endElement]
    except KeyError as exc:
        raise CosimInputError(f"connection {where}: no component {exc}") from None
    a, b = slaves[src], slaves[dst]
    if c.startConnector not in a.outputs or c.endConnector not in b.inputs:
        raise CosimInputError(f"connection {where} does not join an output to an input")
    kind, target_kind = a.types[c.startConnector], b.types[c.endConnector]
    if kind != target_kind:
        raise CosimInputError(
            f"connection {where}: the output is of type {kind}, the input of type "
            f"{target_kind}; the master does not convert between FMI types"
        )
    if kind not in CONNECTION_TYPES:
        raise CosimInputError(
            f"connection {where} is of type {kind}, which the master does not exchange; "
            f"it exchanges {', '.join(CONNECTION_TYPES)}"
        )
    transform = getattr(c, "linearTransformation", None)
    if transform is not None and kind != "Real":
        raise CosimInputError(
            f"connection {where} has a LinearTransformation but is of type {kind}; SSP 1.0 "
            "allows one on Real connections only"
        )
    unit, target_unit = a.units[c.startConnector], b.units[c.endConnector]
    if transform is None and None not in (unit, target_unit) and unit != target_unit:
        raise CosimInputError(
            f"connection {where} joins unit {unit!r} to unit {target_unit!r} without a "
            "LinearTransformation to convert them"
        )
    return Connection(
        source=src,
        source_component=a.name,
        source_vr=a.vr[c.startConnector],
        source_variable=c.startConnector,
        target=dst,
        target_component=b.name,
        target_vr=b.vr[c.endConnector],
        target_variable=c.endConnector,
        type=kind,
        factor=1.0 if transform is None else float(transform.factor),
        offset=0.0 if transform is None else float(transform.offset),
    )


def load(path: str | Path, start_time: float | None = None) -> System:
    """Read, unpack and instantiate an SSP 1.0 system.

    Parameters
    ----------
    path
        A ``.ssp`` archive or a folder holding ``SystemStructure.ssd``.
    start_time
        The run's start (s); default the SSD's DefaultExperiment ``startTime``, else 0.

    Returns
    -------
    System
        Loaded, parameterized and ready to simulate; the caller must :meth:`~System.close` it.

    Raises
    ------
    CosimInputError
        A file that is not such a system (not a zip, an FMU, a malformed SSD, a component whose
        FMU is not one, a connection that does not join an output to an input), naming ``path``
        and what is wrong with it.
    CosimError
        A component whose FMU fails to instantiate.
    """
    from fmpy.ssp.ssd import read_ssd

    path = Path(path)
    workdir = tempfile.mkdtemp(prefix="morphsim_cosim_")
    slaves: list[Slave] = []
    try:
        archive = _archive(path, workdir)
        # Checked here first: fmpy's reader would name its own temporary copy, or raise KeyError.
        experiment = _default_experiment(path, _read_ssd(path, archive))
        try:
            system = read_ssd(str(archive), validate=False).system
            with zipfile.ZipFile(archive) as z:
                z.extractall(Path(workdir) / "ssp")
        except Exception as exc:  # lxml's errors on a bad .ssv, a damaged member, ...
            raise CosimInputError(
                f"{path} is not a readable SSP 1.0 system: {type(exc).__name__}: {exc}"
            ) from None
        t0 = experiment.get("startTime", 0.0) if start_time is None else start_time
        stop = experiment.get("stopTime")
        index = {}
        for component in system.elements:
            slave = _slave(path, workdir, component)
            index[component.name] = len(slaves)
            slaves.append(slave)
        connections = [_connection(index, slaves, c) for c in system.connections]
        return System(
            system.name,
            slaves,
            connections,
            float(t0),
            None if stop is None else float(stop),
            workdir,
            str(path),
            {s.name: s.md.guid for s in slaves},
            {s.name: str(s.md.generationTool) for s in slaves},
            experiment.get("step"),
            system.description,
        )
    except Exception:
        for s in slaves:
            try:
                s.fmu.freeInstance()
            except Exception:
                pass
        shutil.rmtree(workdir, ignore_errors=True)
        raise
