"""A fixed-step co-simulation master for SSP 1.0 systems of FMI 2.0 co-simulation FMUs (fmpy).

Generic: nothing here knows what the FMUs model. The parts are kept apart, as in libcosim:

* :func:`load` (the *system*): reads ``SystemStructure.ssd`` with fmpy's SSP reader (and the
  DefaultExperiment with its communication step, the OSP annotation :mod:`morphsim.cosim.ssp`
  writes), unpacks and instantiates every component, applies its ParameterBindings and resolves
  every connection to value references once;
* the *algorithm*, :class:`GaussSeidel` (default): at each communication point the connections
  are propagated in dependency order (an output is read only after the inputs it depends on, per
  the FMU's ModelStructure, have been set), then every FMU steps from the same time. Outputs
  without direct feedthrough break feedback loops; a loop of direct dependencies is an algebraic
  loop and is refused. Or :class:`Jacobi`: every connected output is read first, then every
  input set, so a direct-feedthrough output lags its inputs by one step (libcosim's fixed-step
  algorithm exchanges this way);
* :class:`Recorder` (the *observer*): every output of every component into preallocated arrays;
* :func:`simulate` (the *execution*): the loop and fault handling on a loaded system, which
  :meth:`System.reset` (fmi2Reset and the parameters again) readies for the next run;
  :func:`run` loads, simulates once, frees and writes the results.

A failing FMU (an error status or an exception) stops the run; the error and the last good
time are recorded and the results up to it are kept. Results are written atomically: CSV
(``time`` then ``component.variable`` columns) and a metadata JSON beside it.
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import subprocess
import tempfile
import time
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: True once this process has loaded an FMU: pythonfmu's binaries then race numpy's libgfortran
#: in their exit-time destructors (docs/fmus.md), so a command-line process that is done leaves
#: with os._exit (see :func:`morphsim.cli.main` and the runner's workers).
FMUS_LOADED = False


#: The communication step (s) of a system whose SSD gives none and whose caller names none.
DEFAULT_STEP_S = 1e-3


class CosimError(RuntimeError):
    """The system cannot be loaded or run as asked; the message names the part at fault."""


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
    messages: list[tuple[int, str]] = field(default_factory=list)  # (status, text) it logged
    callbacks: object = None  # kept alive as long as the FMU
    bindings: dict[str, object] = field(default_factory=dict)  # the SSP's parameter values


@dataclass
class System:
    """A loaded SSP system ready to run; :meth:`close` frees the FMUs and the unpacked files."""

    name: str
    slaves: list[Slave]
    connections: list[tuple[int, int, int, int]]  # (src slave, src vr, dst slave, dst vr)
    start_time: float
    stop_time: float | None
    workdir: str
    source: str
    guids: dict[str, str] = field(default_factory=dict)
    tools: dict[str, str] = field(default_factory=dict)
    step_size: float | None = None  # the SSD's communication step (OSP annotation), if any

    def reset(self, parameters: dict[str, dict[str, object]] | None = None) -> None:
        """Back to the state after loading, for another run: fmi2Reset on every FMU, then the
        SSP's parameter values again and ``parameters`` (component -> name -> value) on top."""
        parameters = parameters or {}
        unknown = set(parameters) - {s.name for s in self.slaves}
        if unknown:
            raise CosimError(f"no component {sorted(unknown)} in system {self.name!r}")
        for s in self.slaves:
            s.messages.clear()
            s.fmu.reset()
            for name, value in {**s.bindings, **parameters.get(s.name, {})}.items():
                _set_start(s, name, value)

    def close(self) -> None:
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
        raise CosimError(f"{path} is neither an .ssp archive nor a folder with SystemStructure.ssd")
    packed = Path(workdir) / f"{path.name}.ssp"
    with zipfile.ZipFile(packed, "w") as z:
        for f in sorted(path.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(path).as_posix())
    return packed


def _read_ssd(path: Path, archive: Path) -> bytes:
    """The archive's ``SystemStructure.ssd``; :class:`CosimError` naming ``path`` (the file the
    user gave) when the archive is not a zip file, or holds no SSD (an FMU, say)."""
    try:
        with zipfile.ZipFile(archive) as z:
            names = set(z.namelist())
            if "SystemStructure.ssd" in names:
                return z.read("SystemStructure.ssd")
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise CosimError(f"{path} is not an SSP archive: not a readable zip file ({exc})") from None
    if "modelDescription.xml" in names:
        raise CosimError(f"{path} is an FMU, not an SSP archive (it has no SystemStructure.ssd); "
                         "wrap it in an SSP, e.g. with `morphsim export-ssp`")  # fmt: skip
    raise CosimError(f"{path} is not an SSP archive: it has no SystemStructure.ssd")


def _seconds(where: str, text: str | None, positive: bool = False) -> float:
    """An SSD time attribute as a finite float (> 0 if ``positive``); else :class:`CosimError`."""
    try:
        value = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        value = math.nan
    if not math.isfinite(value) or (positive and value <= 0):
        raise CosimError(f"{where} = {text!r} must be a finite number{' > 0' if positive else ''}")
    return value


def _default_experiment(path: Path, ssd: bytes) -> dict[str, float]:
    """The SSD's DefaultExperiment (fmpy's reader skips it): ``startTime``, ``stopTime`` and
    ``step``, the OSP fixed-step annotation's ``baseStepSize``; each only if present."""
    from xml.etree import ElementTree as ET

    from morphsim.cosim.ssp import OSP, OSP_ANNOTATION, SSC, SSD

    try:
        root = ET.fromstring(ssd)
    except ET.ParseError as exc:
        raise CosimError(f"{path}: SystemStructure.ssd is not well-formed XML ({exc})") from None
    element = root.find(f"{{{SSD}}}DefaultExperiment")
    if element is None:
        return {}
    where = f"{path}: DefaultExperiment"
    out = {key: _seconds(f"{where} {key}", element.get(key)) for key in ("startTime", "stopTime")
           if key in element.attrib}  # fmt: skip
    for annotation in element.iterfind(f"{{{SSD}}}Annotations/{{{SSC}}}Annotation"):
        if annotation.get("type") == OSP_ANNOTATION:
            fixed = annotation.find(f"{{{OSP}}}Algorithm/{{{OSP}}}FixedStepAlgorithm")
            if fixed is not None:
                out["step"] = _seconds(f"{where} FixedStepAlgorithm baseStepSize",
                                       fixed.get("baseStepSize"), positive=True)  # fmt: skip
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
        raise CosimError(f"component {slave.name!r} has no variable {name!r} (ParameterBinding)")
    vr = [var.valueReference]
    if var.type == "Real":
        slave.fmu.setReal(vr, [float(value)])
    elif var.type in ("Integer", "Enumeration"):
        slave.fmu.setInteger(vr, [int(value)])
    elif var.type == "Boolean":
        slave.fmu.setBoolean(vr, [str(value).lower() in ("true", "1")])
    else:
        slave.fmu.setString(vr, [str(value)])


def load(path: str | Path, start_time: float | None = None) -> System:
    """Read, unpack and instantiate an SSP 1.0 system (a ``.ssp`` archive or a folder).

    A file that is not such a system (not a zip, an FMU, a malformed SSD, a component whose FMU
    is not one) raises :class:`CosimError` naming ``path`` and what is wrong with it.
    """
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    from fmpy.ssp.ssd import read_ssd

    from morphsim.cosim.ssp import read_fmu_description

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
            raise CosimError(f"{path} is not a readable SSP 1.0 system: "
                             f"{type(exc).__name__}: {exc}") from None  # fmt: skip
        t0 = experiment.get("startTime", 0.0) if start_time is None else start_time
        stop = experiment.get("stopTime")
        index = {}
        for component in system.elements:
            if not hasattr(component, "source") or component.source is None:
                raise CosimError(f"{path}: element {component.name!r} is not an FMU component")
            fmu_path = Path(workdir) / "ssp" / component.source
            where = f"{path}: component {component.name!r}"
            if not fmu_path.is_file():
                raise CosimError(f"{where}: its FMU {component.source} is not in the system")
            try:
                md = read_fmu_description(fmu_path, shown=component.source, validate=True)
            except ValueError as exc:
                raise CosimError(f"{where}: {exc}") from None
            if md.coSimulation is None:
                raise CosimError(f"{where}: {component.source} has no co-simulation interface")
            try:
                unzip = extract(str(fmu_path), str(Path(workdir) / component.name))
                fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                                modelIdentifier=md.coSimulation.modelIdentifier,
                                instanceName=component.name)  # fmt: skip
            except Exception as exc:  # a damaged archive member, a binary that does not load
                raise CosimError(f"{where}: {component.source} cannot be loaded: "
                                 f"{type(exc).__name__}: {exc}") from None  # fmt: skip
            messages: list[tuple[int, str]] = []
            callbacks = _callbacks(messages)
            global FMUS_LOADED
            FMUS_LOADED = True
            try:
                fmu.instantiate(callbacks=callbacks, loggingOn=True)
            except Exception as exc:
                why = _last_errors(messages) or exc
                raise CosimError(
                    f"component {component.name!r} ({component.source}) failed to instantiate: "
                    f"{why}"
                ) from None
            vr = {v.name: v.valueReference for v in md.modelVariables}
            inputs = [v.name for v in md.modelVariables if v.causality == "input"]
            outputs = [v.name for v in md.modelVariables if v.causality == "output"]
            depends = {}
            for unknown in md.outputs:
                deps = unknown.dependencies
                # No dependencies attribute: the output may depend on every input (FMI 2.0).
                depends[unknown.variable.name] = (
                    inputs if deps is None else [d.name for d in deps if d.causality == "input"]
                )
            slave = Slave(component.name, fmu, md, vr, outputs, inputs, depends, messages,
                          callbacks, _parameter_values(component))  # fmt: skip
            for name, value in slave.bindings.items():
                _set_start(slave, name, value)
            index[component.name] = len(slaves)
            slaves.append(slave)
        connections = []
        for c in system.connections:
            try:
                a, b = slaves[index[c.startElement]], slaves[index[c.endElement]]
            except KeyError as exc:
                where = f"{c.startElement}.{c.startConnector} -> {c.endElement}.{c.endConnector}"
                raise CosimError(f"connection {where}: no component {exc}") from None
            if c.startConnector not in a.outputs or c.endConnector not in b.inputs:
                raise CosimError(
                    f"connection {c.startElement}.{c.startConnector} -> {c.endElement}."
                    f"{c.endConnector} does not join an output to an input"
                )
            connections.append((index[a.name], a.vr[c.startConnector], index[b.name],
                                b.vr[c.endConnector]))  # fmt: skip
        return System(
            system.name, slaves, connections, float(t0),
            None if stop is None else float(stop), workdir, str(path),
            {s.name: s.md.guid for s in slaves},
            {s.name: str(s.md.generationTool) for s in slaves},
            experiment.get("step"),
        )  # fmt: skip
    except Exception:
        for s in slaves:
            try:
                s.fmu.freeInstance()
            except Exception:
                pass
        shutil.rmtree(workdir, ignore_errors=True)
        raise


def _callbacks(messages: list):
    """FMI callbacks whose logger keeps (status, message) in ``messages``."""
    from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    def logger(env, instance, status, category, message):
        messages.append((int(status), message.decode("utf-8", errors="replace")))
        del messages[:-50]  # a bounded tail is what an error report needs

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = defaultCallbacks.allocateMemory
    cb.freeMemory = defaultCallbacks.freeMemory
    return cb


def _named(name: str, text: str) -> str:
    """``text`` prefixed with the slave's name, unless the FMU already put it there."""
    return text if text.startswith(f"{name}: ") else f"{name}: {text}"


def _last_errors(messages: list, limit: int = 3) -> str:
    """The last messages logged at fmi2Discard or worse, joined."""
    bad = [text for status, text in messages if status >= 2]
    return " | ".join(bad[-limit:])


class GaussSeidel:
    """Exchange in dependency order at each communication point, then step every FMU.

    The order is computed once: nodes are connections; a connection into component C's input
    must precede every connection out of an output of C that depends on that input.
    """

    def __init__(self, system: System) -> None:
        self.system = system
        slaves = system.slaves
        conns = system.connections
        name_of = [{vr: n for n, vr in s.vr.items()} for s in slaves]
        # edges: i -> j if connection i feeds an input that an output carried by j depends on
        after: list[set[int]] = [set() for _ in conns]
        for i, (_, _, dst, dvr) in enumerate(conns):
            dst_input = name_of[dst][dvr]
            for j, (src, svr, _, _) in enumerate(conns):
                if src == dst and dst_input in slaves[src].depends.get(name_of[src][svr], []):
                    after[i].add(j)
        order, state = [], [0] * len(conns)  # 0 new, 1 visiting, 2 done

        def visit(i: int) -> None:
            if state[i] == 1:
                a = conns[i]
                raise CosimError(
                    f"algebraic loop through {slaves[a[0]].name}.{name_of[a[0]][a[1]]} -> "
                    f"{slaves[a[2]].name}.{name_of[a[2]][a[3]]}: every output on it depends "
                    "directly on its inputs"
                )
            if state[i] == 2:
                return
            state[i] = 1
            # j must come after i: visit successors first, then prepend i (reverse post-order)
            for j in after[i]:
                visit(j)
            state[i] = 2
            order.append(i)

        for i in range(len(conns)):
            visit(i)
        order.reverse()
        self.order = [conns[i] for i in order]
        # Consecutive connections between the same two components travel in one get/set pair:
        # the exchange runs every step, and each FMI call costs far more than its payload. (A
        # component feeding itself is not merged: its next output may depend on that input.)
        self._batches: list[tuple[object, list[int], object, list[int]]] = []
        for src, svr, dst, dvr in self.order:
            last = self._batches[-1] if self._batches else None
            same = last is not None and last[0] is slaves[src].fmu and last[2] is slaves[dst].fmu
            if same and src != dst:
                last[1].append(svr)
                last[3].append(dvr)
            else:
                self._batches.append((slaves[src].fmu, [svr], slaves[dst].fmu, [dvr]))

    name = "Gauss-Seidel in dependency order"

    def exchange(self) -> None:
        for src, svrs, dst, dvrs in self._batches:
            dst.setReal(dvrs, src.getReal(svrs))

    def step(self, t: float, h: float) -> None:
        for s in self.system.slaves:
            s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


class Jacobi(GaussSeidel):
    """Read every connected output, then set every input: no ordering, one-step feedthrough lag.

    Algebraic loops are not refused (each exchange reads values set at the previous one).
    """

    name = "Jacobi"

    def __init__(self, system: System) -> None:
        self.system = system
        self._batches = []
        slaves = system.slaves
        for src, svr, dst, dvr in system.connections:
            last = self._batches[-1] if self._batches else None
            if last is not None and last[0] is slaves[src].fmu and last[2] is slaves[dst].fmu:
                last[1].append(svr)
                last[3].append(dvr)
            else:
                self._batches.append((slaves[src].fmu, [svr], slaves[dst].fmu, [dvr]))

    def exchange(self) -> None:
        values = [src.getReal(svrs) for src, svrs, _, _ in self._batches]
        for (_, _, dst, dvrs), v in zip(self._batches, values, strict=True):
            dst.setReal(dvrs, v)


ALGORITHMS = {"gauss-seidel": GaussSeidel, "jacobi": Jacobi}


class Recorder:
    """Every Real output of every component at every communication point, in arrays."""

    def __init__(self, system: System, n: int) -> None:
        self.system = system
        self.columns = [f"{s.name}.{o}" for s in system.slaves for o in s.outputs
                        if _is_real(s, o)]  # fmt: skip
        self._refs = [(s, [s.vr[o] for o in s.outputs if _is_real(s, o)]) for s in system.slaves]
        self.times = np.full(n, math.nan)
        self.values = np.full((n, len(self.columns)), math.nan)
        self.count = 0

    def record(self, t: float) -> None:
        k = self.count
        self.times[k] = t
        col = 0
        for slave, vrs in self._refs:
            if vrs:
                self.values[k, col : col + len(vrs)] = slave.fmu.getReal(vrs)
                col += len(vrs)
        self.count += 1


def _is_real(slave: Slave, name: str) -> bool:
    return next(v.type for v in slave.md.modelVariables if v.name == name) == "Real"


@dataclass
class RunResult:
    status: str  # "ok" or "failed"
    error: str | None
    last_good_time: float
    times: np.ndarray
    columns: list[str]
    values: np.ndarray
    wall_time_s: float
    metadata: dict

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.columns.index(name)]


@functools.lru_cache(maxsize=1)
def _git_revision() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent, timeout=5)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def run(path: str | Path, stop_time: float | None = None, step: float | None = None,
        out: str | Path | None = None, algorithm: str = "gauss-seidel") -> RunResult:  # fmt: skip
    """Load an SSP system, :func:`simulate` it once and free it.

    ``step`` is the communication step (s; default the SSD's, see :func:`simulate`).
    ``algorithm`` is ``"gauss-seidel"``
    (:class:`GaussSeidel`) or ``"jacobi"`` (:class:`Jacobi`). Writes ``out`` (CSV) and
    ``out.json`` (metadata) when given.
    """
    wall = time.perf_counter()
    if algorithm not in ALGORITHMS:
        raise CosimError(f"algorithm {algorithm!r} is not one of {sorted(ALGORITHMS)}")
    system = load(path)
    try:
        result = simulate(system, stop_time, step, algorithm)
    finally:
        system.close()
    result.wall_time_s = time.perf_counter() - wall
    if out is not None:
        write_results(result, out)
    return result


def simulate(system: System, stop_time: float | None = None, step: float | None = None,
             algorithm: str = "gauss-seidel") -> RunResult:  # fmt: skip
    """One run of a loaded system from its start time (the FMUs must be freshly loaded or
    :meth:`System.reset`); see :func:`run`. The FMUs stay loaded.

    Without ``step``, the communication step is the SSD's (the OSP fixed-step annotation that
    :func:`morphsim.cosim.ssp.write_ssp` writes), else :data:`DEFAULT_STEP_S`.
    """
    wall = time.perf_counter()
    if algorithm not in ALGORITHMS:
        raise CosimError(f"algorithm {algorithm!r} is not one of {sorted(ALGORITHMS)}")
    t0 = system.start_time
    t_end = stop_time if stop_time is not None else system.stop_time
    if t_end is None or not math.isfinite(t_end) or t_end <= t0:
        raise CosimError(f"stop time {t_end!r} must be a finite time after the start {t0:g}")
    h = float(step) if step is not None else (system.step_size or DEFAULT_STEP_S)
    if not (math.isfinite(h) and h > 0):
        raise CosimError(f"communication step {step!r} s must be a finite number > 0")
    n = math.ceil((t_end - t0) / h - 1e-9)
    coupling = ALGORITHMS[algorithm](system)
    recorder = Recorder(system, n + 1)
    status, error, last_good = "ok", None, t0
    t = t0
    try:
        for s in system.slaves:
            s.fmu.setupExperiment(startTime=t0, stopTime=t_end)
            s.fmu.enterInitializationMode()
        coupling.exchange()
        for s in system.slaves:
            s.fmu.exitInitializationMode()
        for k in range(n + 1):
            t = t0 + k * h
            coupling.exchange()
            recorder.record(t)
            last_good = t
            if k < n:
                coupling.step(t, min(h, t_end - t))
    except Exception as exc:  # an FMU error status or an exception: stop, keep results
        status, error = "failed", f"at t = {t:g} s: {type(exc).__name__}: {exc}"
        logged = "; ".join(_named(s.name, _last_errors(s.messages)) for s in system.slaves
                           if _last_errors(s.messages))  # fmt: skip
        if logged:
            error += f" (logged: {logged})"
    metadata = {
        "system": system.name,
        "source": system.source,
        "start_time": t0,
        "stop_time": t_end,
        "step": h,
        "algorithm": coupling.name,
        "fmu_guids": system.guids,
        "generation_tools": system.tools,
        "git_revision": _git_revision(),
        "status": status,
        "error": error,
        "last_good_time": last_good,
    }
    k = recorder.count
    return RunResult(status, error, last_good, recorder.times[:k], recorder.columns,
                     recorder.values[:k], time.perf_counter() - wall, metadata)  # fmt: skip


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_results(result: RunResult, out: str | Path) -> tuple[Path, Path]:
    """CSV of the recorded outputs and a metadata JSON beside it, each written atomically."""
    out = Path(out)
    lines = [",".join(["time", *result.columns])]
    for t, row in zip(result.times, result.values, strict=True):
        lines.append(",".join([repr(float(t)), *(repr(float(v)) for v in row)]))
    _atomic_write(out, "\n".join(lines) + "\n")
    meta = out.with_suffix(".json")
    _atomic_write(meta, json.dumps({**result.metadata, "wall_time_s": result.wall_time_s},
                                   indent=2))  # fmt: skip
    return out, meta
