"""Write SSP 1.0 systems: ``SystemStructure.ssd``, ``resources/*.fmu`` and ``.ssv`` parameter sets.

Generic: a system is a list of FMU components, their parameter values and the connections
between their variables; nothing here knows what the FMUs model. :func:`write_ssp` writes a
folder or a ``.ssp`` zip archive that SSP tools (libcosim, OMSimulator, FMPy's reader) open.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
ET.register_namespace("ssd", SSD)
ET.register_namespace("ssc", SSC)
ET.register_namespace("ssv", SSV)


@dataclass(frozen=True)
class Component:
    """An FMU instance of the system: its name, the FMU file and its parameter values."""

    name: str
    fmu: Path
    parameters: dict[str, float | int | bool | str] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """``start.connector -> end.connector``: an output feeding an input."""

    start: str
    start_connector: str
    end: str
    end_connector: str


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


_TYPES = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean", "String": "String",
          "Enumeration": "Integer"}  # fmt: skip


def _connectors(element: ET.Element, fmu: Path) -> None:
    """Declare the FMU's inputs and outputs as connectors (some tools require them)."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    connectors = ET.SubElement(element, f"{{{SSD}}}Connectors")
    for v in md.modelVariables:
        if v.causality in ("input", "output"):
            c = ET.SubElement(connectors, f"{{{SSD}}}Connector", name=v.name, kind=v.causality)
            ET.SubElement(c, f"{{{SSC}}}{_TYPES.get(v.type, 'Real')}")


def system_structure(name: str, components: list[Component], connections: list[Connection],
                     start_time: float = 0.0, stop_time: float | None = None) -> bytes:  # fmt: skip
    """The ``SystemStructure.ssd`` of a flat system; FMUs live in ``resources/``."""
    names = [c.name for c in components]
    if len(set(names)) != len(names):
        raise ValueError(f"component names must be unique; got {names}")
    for c in connections:
        for element in (c.start, c.end):
            if element not in names:
                raise ValueError(f"connection {c} names an unknown component {element!r}")
    root = ET.Element(f"{{{SSD}}}SystemStructureDescription", version="1.0", name=name)
    system = ET.SubElement(root, f"{{{SSD}}}System", name=name)
    elements = ET.SubElement(system, f"{{{SSD}}}Elements")
    for comp in components:
        el = ET.SubElement(elements, f"{{{SSD}}}Component", name=comp.name,
                           type="application/x-fmu-sharedlibrary",
                           source=f"resources/{Path(comp.fmu).name}")  # fmt: skip
        _connectors(el, comp.fmu)
        if comp.parameters:
            bindings = ET.SubElement(el, f"{{{SSD}}}ParameterBindings")
            ET.SubElement(bindings, f"{{{SSD}}}ParameterBinding",
                          source=f"resources/{comp.name}.ssv")  # fmt: skip
    conns = ET.SubElement(system, f"{{{SSD}}}Connections")
    for c in connections:
        ET.SubElement(conns, f"{{{SSD}}}Connection", startElement=c.start,
                      startConnector=c.start_connector, endElement=c.end,
                      endConnector=c.end_connector)  # fmt: skip
    experiment = {"startTime": repr(float(start_time))}
    if stop_time is not None:
        experiment["stopTime"] = repr(float(stop_time))
    ET.SubElement(root, f"{{{SSD}}}DefaultExperiment", experiment)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def write_ssp(dest: str | Path, name: str, components: list[Component],
              connections: list[Connection], start_time: float = 0.0,
              stop_time: float | None = None) -> Path:  # fmt: skip
    """Write the system to ``dest``: a ``.ssp`` archive if the name ends so, else a folder.

    The result appears atomically (written beside ``dest``, then renamed), so a failure never
    leaves a half-written system behind.
    """
    dest = Path(dest)
    ssd = system_structure(name, components, connections, start_time, stop_time)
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
                        z.write(f, f.relative_to(folder).as_posix())
            os.replace(archive, dest)
        else:
            if dest.exists():
                shutil.rmtree(dest)
            os.replace(folder, dest)
    return dest
