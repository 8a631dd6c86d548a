"""Write SSP 1.0 systems: ``SystemStructure.ssd``, ``resources/*.fmu`` and ``.ssv`` parameter sets.

Generic: a system is a list of FMU components, their parameter values and the connections
between their variables; nothing here knows what the FMUs model. :func:`write_ssp` writes a
folder or a ``.ssp`` zip archive that SSP tools (libcosim, OMSimulator, FMPy's reader) open.

Every name in the SSD (the root, the system, the elements, the connectors) is an identifier,
``[A-Za-z_][A-Za-z0-9_]*``: OpenModelica's OMSimulator refuses any other. :func:`identifier`
maps a free text onto one; the text itself goes into the system's ``description``.

SSP 1.0's DefaultExperiment has only a start and a stop time; the communication step travels in
the annotations the engines read: libcosim's (:data:`OSP_ANNOTATION`) on the DefaultExperiment
and OMSimulator's (:data:`OMS_ANNOTATION`, a fixed-step master) on the system::

    <ssd:System name="case1_aismc_nominal" description="case1-aismc-nominal">
      ...
      <ssd:Annotations>
        <ssc:Annotation type="org.openmodelica">
          <oms:Annotations><oms:SimulationInformation>
            <oms:FixedStepMaster description="oms-ma" stepSize="0.002"/>
          </oms:SimulationInformation></oms:Annotations>
        </ssc:Annotation>
      </ssd:Annotations>
    </ssd:System>
    <ssd:DefaultExperiment startTime="0.0" stopTime="40.0">
      <ssd:Annotations>
        <ssc:Annotation type="com.opensimulationplatform">
          <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="0.002"/></osp:Algorithm>
        </ssc:Annotation>
      </ssd:Annotations>
    </ssd:DefaultExperiment>

Parameter values are written with their FMI type (``ssv:Real``, ``ssv:Integer``,
``ssv:Boolean``, ``ssv:String``): a parameter that chooses among options should be an Integer
of its FMU, since some engines (OMSimulator's C++ reader) ignore ``ssv:String``.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

from morphsim.errors import InputError

__all__ = [
    "IDENTIFIER",
    "OMS",
    "OMS_ANNOTATION",
    "OSP",
    "OSP_ANNOTATION",
    "SSC",
    "SSD",
    "SSV",
    "Component",
    "Connection",
    "identifier",
    "read_fmu_description",
    "system_structure",
    "write_ssp",
]

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
#: The Open Simulation Platform's annotations (libcosim's SSP parser reads the step from them).
OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OSP_ANNOTATION = "com.opensimulationplatform"
ET.register_namespace("ssd", SSD)
ET.register_namespace("ssc", SSC)
ET.register_namespace("ssv", SSV)
# libcosim matches the prefixes literally ("osp:Algorithm"), so the prefix is part of the format.
ET.register_namespace("osp", OSP)
#: OpenModelica's annotations (OMSimulator's command line builds a system only with its master).
OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
OMS_ANNOTATION = "org.openmodelica"
ET.register_namespace("oms", OMS)
#: What every SSD name must match (OMSimulator's ``ComRef`` identifiers).
IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
#: :func:`identifier`'s spelling of the characters an identifier may not hold: a sign in a
#: variation's name (``C+10``, ``C-10``) must not vanish, and words stay apart.
_SPELLED = {"+": "p", "-": "m", ".": "d", " ": "_"}


def identifier(text: str) -> str:
    """``text`` as an SSD name matching :data:`IDENTIFIER`, readably and one to one.

    Letters, digits and ``_`` stay; ``+``, ``-`` and ``.`` become ``p``, ``m`` and ``d``
    (``C+10`` -> ``Cp10``, ``C-10`` -> ``Cm10``, ``0.5`` -> ``0d5``), a space ``_``, any
    other character ``x`` and its code point in hex between ``_`` (``a/b`` -> ``a_x2f_b``), and
    a leading digit gains a ``_``. Two texts can still meet (``Cp10`` and ``C+10``): a caller
    naming several systems checks that their identifiers differ.
    """
    if not isinstance(text, str) or not text:
        raise InputError(f"a system or element name must be a non-empty text; got {text!r}")
    out = "".join(
        c if c.isascii() and (c.isalnum() or c == "_") else _SPELLED.get(c, f"_x{ord(c):x}_")
        for c in text
    )
    return f"_{out}" if out[0].isdigit() else out


def _check_identifier(name: str, what: str) -> None:
    if not isinstance(name, str) or not IDENTIFIER.fullmatch(name):
        raise InputError(
            f"{what} {name!r} is not an SSD identifier ([A-Za-z_][A-Za-z0-9_]*, which "
            f"OMSimulator requires); morphsim.cosim.ssp.identifier() makes one"
        )


@dataclass(frozen=True)
class Component:
    """An FMU instance of the system: its name, the FMU file and its parameter values."""

    name: str
    fmu: Path
    parameters: dict[str, float | int | bool | str] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """``start.connector -> end.connector``: an output feeding an input.

    ``factor`` and ``offset``, when either is given, are written as the connection's SSP
    LinearTransformation (``end = factor * start + offset``, Real connections only): how SSP
    joins connectors in different units.
    """

    start: str
    start_connector: str
    end: str
    end_connector: str
    factor: float | None = None
    offset: float | None = None


def _parameter_set(name: str, values: dict) -> bytes:
    root = ET.Element(f"{{{SSV}}}ParameterSet", version="1.0", name=name)
    params = ET.SubElement(root, f"{{{SSV}}}Parameters")
    for key, value in values.items():
        p = ET.SubElement(params, f"{{{SSV}}}Parameter", name=key)
        if isinstance(value, bool):
            ET.SubElement(p, f"{{{SSV}}}Boolean", value=str(value).lower())
        elif isinstance(value, int):
            ET.SubElement(p, f"{{{SSV}}}Integer", value=str(value))
        elif isinstance(value, float):
            ET.SubElement(p, f"{{{SSV}}}Real", value=repr(value))
        elif isinstance(value, str):
            ET.SubElement(p, f"{{{SSV}}}String", value=value)
        else:
            raise TypeError(f"parameter {key} = {value!r} is not a bool, int, float or str")
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


_TYPES = {
    "Real": "Real",
    "Integer": "Integer",
    "Boolean": "Boolean",
    "String": "String",
    "Enumeration": "Integer",
}


def read_fmu_description(fmu: str | Path, shown: str | None = None, validate: bool = False):
    """The model description of the FMU file ``fmu`` (fmpy's reader).

    Raises ``ValueError`` naming the file (or ``shown``, how the caller knows it) when it is
    missing, not a zip archive, has no ``modelDescription.xml`` or that cannot be read.
    """
    from fmpy import read_model_description

    shown = shown or str(fmu)
    if not Path(fmu).is_file():
        raise InputError(f"FMU {shown} does not exist")
    try:
        return read_model_description(str(fmu), validate=validate)
    except zipfile.BadZipFile as exc:
        raise InputError(f"{shown} is not an FMU: not a zip archive ({exc})") from None
    except KeyError:
        raise InputError(f"{shown} is not an FMU: it has no modelDescription.xml") from None
    except Exception as exc:  # lxml's syntax and schema errors, fmpy's own
        raise InputError(
            f"{shown}: modelDescription.xml cannot be read: {type(exc).__name__}: {exc}"
        ) from None


def _connectors(element: ET.Element, fmu: Path) -> None:
    """Declare the FMU's inputs and outputs as connectors (some tools require them)."""
    md = read_fmu_description(fmu)
    connectors = ET.SubElement(element, f"{{{SSD}}}Connectors")
    for v in md.modelVariables:
        if v.causality in ("input", "output"):
            _check_identifier(v.name, f"connector of {Path(fmu).name}")
            c = ET.SubElement(connectors, f"{{{SSD}}}Connector", name=v.name, kind=v.causality)
            ET.SubElement(c, f"{{{SSC}}}{_TYPES.get(v.type, 'Real')}")


def system_structure(
    name: str,
    components: list[Component],
    connections: list[Connection],
    start_time: float = 0.0,
    stop_time: float | None = None,
    step_size: float | None = None,
    description: str | None = None,
) -> bytes:
    """The ``SystemStructure.ssd`` of a flat system; FMUs live in ``resources/``.

    ``name`` names the root and the system and, like every component's name, must be an
    identifier (:func:`identifier`); ``description`` (the system's, and the root's) may be
    any text: the human-readable name. ``step_size`` (s), when given, is written as the
    fixed-step annotations of libcosim and OMSimulator.
    """
    _check_identifier(name, "system name")
    names = [c.name for c in components]
    if len(set(names)) != len(names):
        raise InputError(f"component names must be unique; got {names}")
    for n in names:
        _check_identifier(n, "component name")
    if step_size is not None and not (math.isfinite(step_size) and step_size > 0):
        raise InputError(f"step size {step_size!r} s must be a finite number > 0")
    for c in connections:
        for element in (c.start, c.end):
            if element not in names:
                raise InputError(f"connection {c} names an unknown component {element!r}")
    described = {} if description is None else {"description": description}
    root = ET.Element(f"{{{SSD}}}SystemStructureDescription", version="1.0", name=name, **described)
    system = ET.SubElement(root, f"{{{SSD}}}System", name=name, **described)
    elements = ET.SubElement(system, f"{{{SSD}}}Elements")
    for comp in components:
        el = ET.SubElement(
            elements,
            f"{{{SSD}}}Component",
            name=comp.name,
            type="application/x-fmu-sharedlibrary",
            source=f"resources/{Path(comp.fmu).name}",
        )
        _connectors(el, comp.fmu)
        if comp.parameters:
            bindings = ET.SubElement(el, f"{{{SSD}}}ParameterBindings")
            ET.SubElement(
                bindings, f"{{{SSD}}}ParameterBinding", source=f"resources/{comp.name}.ssv"
            )
    conns = ET.SubElement(system, f"{{{SSD}}}Connections")
    for c in connections:
        link = ET.SubElement(
            conns,
            f"{{{SSD}}}Connection",
            startElement=c.start,
            startConnector=c.start_connector,
            endElement=c.end,
            endConnector=c.end_connector,
        )
        if c.factor is not None or c.offset is not None:
            factor, offset = 1.0 if c.factor is None else c.factor, c.offset or 0.0
            ET.SubElement(
                link,
                f"{{{SSD}}}LinearTransformation",
                factor=repr(float(factor)),
                offset=repr(float(offset)),
            )
    if step_size is not None:
        _oms_master(system, step_size)
    experiment = {"startTime": repr(float(start_time))}
    if stop_time is not None:
        experiment["stopTime"] = repr(float(stop_time))
    default = ET.SubElement(root, f"{{{SSD}}}DefaultExperiment", experiment)
    if step_size is not None:
        annotations = ET.SubElement(default, f"{{{SSD}}}Annotations")
        osp = ET.SubElement(annotations, f"{{{SSC}}}Annotation", type=OSP_ANNOTATION)
        ET.SubElement(
            ET.SubElement(osp, f"{{{OSP}}}Algorithm"),
            f"{{{OSP}}}FixedStepAlgorithm",
            baseStepSize=repr(float(step_size)),
        )
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _oms_master(system: ET.Element, step_size: float) -> None:
    """OMSimulator's fixed-step master with the step, as the system's last child (SSP 1.0
    puts a system's Annotations after its Connections)."""
    annotation = ET.SubElement(
        ET.SubElement(system, f"{{{SSD}}}Annotations"),
        f"{{{SSC}}}Annotation",
        type=OMS_ANNOTATION,
    )
    info = ET.SubElement(
        ET.SubElement(annotation, f"{{{OMS}}}Annotations"), f"{{{OMS}}}SimulationInformation"
    )
    ET.SubElement(
        info, f"{{{OMS}}}FixedStepMaster", description="oms-ma", stepSize=repr(float(step_size))
    )


def write_ssp(
    dest: str | Path,
    name: str,
    components: list[Component],
    connections: list[Connection],
    start_time: float = 0.0,
    stop_time: float | None = None,
    step_size: float | None = None,
    description: str | None = None,
) -> Path:
    """Write the system to ``dest``: a ``.ssp`` archive if the name ends so, else a folder.

    ``name`` is the system's identifier and ``description`` its human-readable name
    (:func:`system_structure`). ``step_size`` (s) is the communication step recorded for hosts
    that run the system without being given one. The result appears atomically (written
    beside ``dest``, then renamed), so a failure never leaves a half-written system behind.
    """
    dest = Path(dest)
    ssd = system_structure(
        name, components, connections, start_time, stop_time, step_size, description
    )
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=dest.parent, prefix=f".{dest.name}.") as work:
        folder = Path(work) / "system"
        (folder / "resources").mkdir(parents=True)
        (folder / "SystemStructure.ssd").write_bytes(ssd)
        for comp in components:
            target = folder / "resources" / Path(comp.fmu).name
            if not target.exists():
                shutil.copy2(comp.fmu, target)
            if comp.parameters:
                (folder / "resources" / f"{comp.name}.ssv").write_bytes(
                    _parameter_set(comp.name, comp.parameters)
                )
        if dest.suffix == ".ssp":
            archive = Path(work) / "system.ssp"
            with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as z:
                for f in sorted(folder.rglob("*")):
                    if f.is_file():
                        # An FMU is an archive already: stored, it is not inflated at each load.
                        kind = zipfile.ZIP_STORED if f.suffix == ".fmu" else zipfile.ZIP_DEFLATED
                        z.write(f, f.relative_to(folder).as_posix(), compress_type=kind)
            os.replace(archive, dest)
        else:
            if dest.exists():
                shutil.rmtree(dest)
            os.replace(folder, dest)
    return dest
