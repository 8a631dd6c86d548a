"""Archives and FMUs that other engines take as they are (OMSimulator, libcosim, FMPy).

* Every name in an exported SSD is an identifier, one to one across a scenario's runs, and the
  human-readable run name stays in the SSD's description.
* The SSD carries the step for libcosim (OSP) and OMSimulator (org.openmodelica), and it and
  its parameter sets are valid SSP 1.0 (the schema FMPy ships).
* Every parameter that chooses is an FMI Integer; a String parameter is only ever the alias of
  one, unset by default, and wins where it is set.
* ``morphsim cosim`` still runs an SSD written the way archives were before (names with '-',
  the OSP step alone, a choice bound as ``ssv:String``).
"""

from __future__ import annotations

import re
import tomllib
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from morphsim.cosim.ssp import IDENTIFIER, OMS, OMS_ANNOTATION, OSP, SSC, SSD, SSV, identifier
from morphsim.scenario import ScenarioError, export_ssp, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
SCHEMAS = ("SystemStructureDescription.xsd", "SystemStructureParameterValues.xsd")
CASES = ("case1", "case2", "case1_lpv", "case2_lpv", "commands")


@pytest.fixture(scope="module")
def schemas():
    import fmpy
    from lxml import etree

    folder = Path(fmpy.__file__).parent / "ssp" / "schema"
    return [etree.XMLSchema(etree.parse(str(folder / name))) for name in SCHEMAS]


@pytest.fixture(scope="module")
def exported(fmu_dir, tmp_path_factory):
    """case -> [(run, archive)] of every run of the paper's cases and their LPV twins."""
    out = tmp_path_factory.mktemp("interop")
    return {
        case: export_ssp(load_scenario(ROOT / "scenarios" / f"{case}.toml"), fmu_dir, out / case)
        for case in CASES
    }


def _names(root: ET.Element) -> list[str]:
    """Every name the SSD gives: root, system, elements, connectors and connection ends."""
    system = root.find(f"{{{SSD}}}System")
    names = [root.get("name"), system.get("name")]
    for element in system.iterfind(f"{{{SSD}}}Elements/*"):
        names.append(element.get("name"))
        names += [c.get("name") for c in element.iterfind(f"{{{SSD}}}Connectors/*")]
    for link in system.iterfind(f"{{{SSD}}}Connections/*"):
        names += [link.get(k) for k in ("startElement", "startConnector", "endElement")]
        names.append(link.get("endConnector"))
    return names


@pytest.mark.parametrize("case", CASES)
def test_every_ssd_name_is_an_identifier_one_to_one_with_the_run(exported, case):
    systems = {}
    for run, archive in exported[case]:
        with zipfile.ZipFile(archive) as z:
            root = ET.fromstring(z.read("SystemStructure.ssd"))
        bad = [n for n in _names(root) if not IDENTIFIER.fullmatch(n or "")]
        assert bad == [], f"{archive.name}: names that are not identifiers: {bad}"
        system = root.find(f"{{{SSD}}}System")
        assert system.get("description") == root.get("description") == f"{case}-{run.name}"
        systems[system.get("name")] = run.name
    assert len(systems) == len(exported[case])  # one to one
    if case.startswith("case2"):
        assert {systems[f"{case}_aismc_Cp10"], systems[f"{case}_aismc_Cm10"]} == {
            "aismc-C+10",
            "aismc-C-10",
        }


@pytest.mark.parametrize("case", CASES)
def test_every_archive_is_valid_ssp_with_both_engines_steps(exported, schemas, case):
    ssd_schema, ssv_schema = schemas
    from lxml import etree

    scenario = load_scenario(ROOT / "scenarios" / f"{case}.toml")
    for _, archive in exported[case]:
        with zipfile.ZipFile(archive) as z:
            ssd = etree.fromstring(z.read("SystemStructure.ssd"))
            assert ssd_schema.validate(ssd), f"{archive.name}: {ssd_schema.error_log}"
            for name in z.namelist():
                if name.endswith(".ssv"):
                    values = etree.fromstring(z.read(name))
                    assert ssv_schema.validate(values), f"{archive.name} {name}"
                    # a choice travels as its Integer code: no engine has to read ssv:String
                    assert values.find(f".//{{{SSV}}}String") is None
        osp = ssd.find(
            f"{{{SSD}}}DefaultExperiment/{{{SSD}}}Annotations/{{{SSC}}}Annotation/"
            f"{{{OSP}}}Algorithm/{{{OSP}}}FixedStepAlgorithm"
        )
        oms = ssd.find(
            f"{{{SSD}}}System/{{{SSD}}}Annotations/{{{SSC}}}Annotation[@type='{OMS_ANNOTATION}']"
            f"/{{{OMS}}}Annotations/{{{OMS}}}SimulationInformation/{{{OMS}}}FixedStepMaster"
        )
        assert float(osp.get("baseStepSize")) == float(oms.get("stepSize")) == scenario.step_s
        assert oms.get("description") == "oms-ma"


@pytest.mark.parametrize(
    ("text", "name"),
    [("C+10", "Cp10"), ("C-10", "Cm10"), ("m-5", "mm5"), ("0.5", "_0d5"), ("a b/c", "a_b_x2f_c")],
)
def test_identifier_spells_signs_apart(text, name):
    assert identifier(text) == name and IDENTIFIER.fullmatch(name)


def test_two_runs_that_would_share_an_ssd_name_are_refused(fmu_dir, tmp_path):
    text = (ROOT / "scenarios" / "case1.toml").read_text()
    text += '\n[[variations]]\nname = "C+10"\n\n[[variations]]\nname = "Cp10"\n'
    scenario = parse_scenario(tomllib.loads(text), tmp_path / "clash.toml")
    with pytest.raises(ScenarioError, match=r"'aismc-C\+10' and 'aismc-Cp10' both become"):
        export_ssp(scenario, fmu_dir, tmp_path / "ssp")
    assert not (tmp_path / "ssp").exists() or not list((tmp_path / "ssp").iterdir())


def test_a_string_parameter_is_only_the_unset_alias_of_an_integer_choice(fmu_dir):
    from morphsim.cosim.ssp import read_fmu_description

    for fmu in sorted(Path(fmu_dir).glob("*.fmu")):
        variables = {v.name: v for v in read_fmu_description(fmu).modelVariables}
        for v in variables.values():
            if v.causality == "parameter" and v.type == "String":
                chooser = variables.get(re.sub(r"_name$", "", v.name))
                assert v.name.endswith("_name") and chooser is not None, (fmu.name, v.name)
                assert chooser.type == "Integer" and chooser.start == "1", (fmu.name, v.name)
                assert int(chooser.min) == 1 and int(chooser.max) >= 2
                assert v.start == "", (fmu.name, v.name)


def _sweep_at(fmu: Path, start_values: dict, t: float = 12.0) -> float:
    from fmpy import simulate_fmu

    result = simulate_fmu(str(fmu), stop_time=t, output_interval=0.5, start_values=start_values)
    return float(result["sweep_ratio"][-1])


def test_the_alias_wins_where_it_is_set_and_the_integer_elsewhere(fmu_dir):
    from morphsim.control.schedule import MorphingSchedule

    fmu = Path(fmu_dir) / "MorphingSchedule.fmu"

    def expected(profile: str) -> float:
        return MorphingSchedule(profile=profile)(12.0).sweep_ratio

    assert _sweep_at(fmu, {}) == pytest.approx(expected("quintic"), abs=1e-12)
    assert _sweep_at(fmu, {"profile": 3}) == pytest.approx(expected("linear"), abs=1e-12)
    assert _sweep_at(fmu, {"profile_name": "cubic"}) == pytest.approx(expected("cubic"))
    both = {"profile": 3, "profile_name": "cubic"}
    assert _sweep_at(fmu, both) == pytest.approx(expected("cubic"), abs=1e-12)
    unset = {"profile": 3, "profile_name": ""}
    assert _sweep_at(fmu, unset) == pytest.approx(expected("linear"), abs=1e-12)


@pytest.mark.parametrize("values", [{"profile": 4}, {"profile": 0}, {"profile_name": "sine"}])
def test_a_bad_choice_is_refused_naming_the_valid_ones(fmu_dir, tmp_path, values):
    from morphsim.cosim.execution import run
    from morphsim.cosim.ssp import Component, write_ssp

    comps = [Component("schedule", Path(fmu_dir) / "MorphingSchedule.fmu", values)]
    archive = write_ssp(tmp_path / "bad.ssp", "bad", comps, [], 0.0, 1.0, 0.1)
    result = run(archive)
    assert result.status == "failed"
    assert "1 = quintic, 2 = cubic, 3 = linear" in result.error or "'quintic'" in result.error


def _old_form(archive: Path, dest: Path, run_name: str) -> Path:
    """``archive`` as archives were written before SSD names were identifiers: the run's name
    with '-' as the system's, the OSP step alone, and the profile bound as ``ssv:String``."""
    with zipfile.ZipFile(archive) as z, zipfile.ZipFile(dest, "w") as out:
        for info in z.infolist():
            data = z.read(info)
            if info.filename == "SystemStructure.ssd":
                root = ET.fromstring(data)
                system = root.find(f"{{{SSD}}}System")
                for element in (root, system):
                    element.set("name", run_name)
                    element.attrib.pop("description")
                system.remove(system.find(f"{{{SSD}}}Annotations"))
                data = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
            elif info.filename == "resources/schedule.ssv":
                text = data.decode()
                integer = '<ssv:Parameter name="profile">\n      <ssv:Integer value="1" />'
                assert integer in text
                data = text.replace(
                    integer,
                    '<ssv:Parameter name="profile_name">\n      <ssv:String value="quintic" />',
                ).encode()
            out.writestr(info, data)
    return dest


def test_cosim_runs_an_archive_in_the_form_written_before(exported, tmp_path):
    from morphsim.cosim.execution import run

    run_, archive = exported["case1"][0]
    old = _old_form(archive, tmp_path / "old.ssp", f"case1-{run_.name}")
    now, before = run(archive, stop_time=12.0), run(old, stop_time=12.0)
    assert now.status == before.status == "ok"
    assert before.metadata["system"] == f"case1-{run_.name}"
    assert now.metadata["system"] == "case1_aismc_nominal"
    assert now.metadata["description"] == f"case1-{run_.name}"
    assert before.metadata["step"] == now.metadata["step"] == 0.002
    assert now.columns == before.columns
    assert np.array_equal(now.values, before.values) and np.array_equal(now.times, before.times)
