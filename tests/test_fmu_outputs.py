"""Each controller FMU exports the outputs its law computes, and nothing else connects to more."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import read_model_description

from fmu_helpers import Instance
from morphsim.control import laws
from morphsim.control.data import ControllerData
from morphsim.control.smc import SMCLaw
from morphsim.scenario import CONTROLLER_FMUS, MEASUREMENTS, export_ssp, load_scenario

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ("elevator_deg", "throttle_pct")
#: law -> its outputs beside the commands (H-infinity has no surface, only AISMC adapts).
DIAGNOSTICS = {
    "aismc": ("s_norm", "A_hat", "w_hat"),
    "ismc": ("s_norm",),
    "smc": ("sigma_norm",),
    "hinf": (),
}
SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"


def _outputs(fmu: Path) -> list[str]:
    md = read_model_description(str(fmu))
    return [v.name for v in md.modelVariables if v.causality == "output"]


@pytest.mark.parametrize("law", list(CONTROLLER_FMUS))
def test_controller_fmu_lists_exactly_the_outputs_of_its_law(fmu_dir, law):
    fmu = fmu_dir / f"{CONTROLLER_FMUS[law]}.fmu"
    outputs = _outputs(fmu)
    assert len(outputs) == len(set(outputs))
    assert set(outputs) == {*COMMANDS, *DIAGNOSTICS[law]}
    md = read_model_description(str(fmu))
    # The ModelStructure lists the same outputs, each with every input as a dependency.
    assert {o.variable.name for o in md.outputs} == set(outputs)


def _in_process(law: str, data: ControllerData) -> laws.ControlLaw:
    """The law with the FMU's default parameters."""
    return {"aismc": lambda: laws.AISMCLaw(data), "ismc": lambda: laws.ISMCLaw(data),
            "smc": lambda: SMCLaw(data, k2=20.0, phi=0.01)}[law]()  # fmt: skip


@pytest.mark.parametrize("law", ["aismc", "ismc", "smc"])
def test_diagnostic_outputs_are_the_in_process_laws(fmu_dir, design_dir, law):
    """Fed oscillating measurements for 0.2 s, every diagnostic moves and equals the law's own
    diagnostic in process: no output is a constant placeholder."""
    data = ControllerData.from_controller_artefact(design_dir[1])
    alpha_rad = data.trim(0.0, 0.8)[0]

    def measured(t_s: float) -> list[float]:  # SI, rad
        return [data.V0_mps + 0.1 * math.sin(20.0 * t_s), alpha_rad + 1e-4 * math.sin(30.0 * t_s),
                2e-4 * math.cos(30.0 * t_s), alpha_rad, data.h0_m + 0.1 * t_s]  # fmt: skip

    names, h_s, n = DIAGNOSTICS[law], 0.002, 100
    unit = Instance(fmu_dir / f"{CONTROLLER_FMUS[law]}.fmu", law)
    got = []
    try:
        unit.start()
        unit.fmu.exitInitializationMode()
        for k in range(n):
            y = measured(k * h_s)
            unit.set(MEASUREMENTS, [y[0], *np.degrees(y[1:4]), y[4]])
            got.append(unit.get(names))
            unit.fmu.doStep(currentCommunicationPoint=k * h_s, communicationStepSize=h_s)
    finally:
        unit.close()
    in_process = _in_process(law, data)
    samples = [in_process.step(k * h_s, h_s, measured(k * h_s), 0.0, 0.8)[2] for k in range(n)]
    got, ref = np.array(got), np.array([[diag[name] for name in names] for diag in samples])
    # Degrees through the FMU and back: rounding only.
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-13)
    spread = dict(zip(names, np.ptp(got, axis=0), strict=True))
    assert all(v > 0.0 for v in spread.values()), spread


def test_ssp_export_declares_and_connects_only_outputs_the_law_has(fmu_dir, tmp_path):
    """Case 1 flies all four laws: each archive's controller connectors are its FMU's outputs,
    and every connection starts at an output its component has."""
    pairs = export_ssp(load_scenario(ROOT / "scenarios" / "case1.toml"), fmu_dir, tmp_path)
    assert sorted(run.controller for run, _ in pairs) == sorted(CONTROLLER_FMUS)
    for run, archive in pairs:
        with zipfile.ZipFile(archive) as z:
            root = ET.fromstring(z.read("SystemStructure.ssd"))
        declared = {
            c.get("name"): {k.get("name") for k in c.iter(f"{SSD}Connector")
                            if k.get("kind") == "output"}
            for c in root.iter(f"{SSD}Component")
        }  # fmt: skip
        assert declared["controller"] == {*COMMANDS, *DIAGNOSTICS[run.controller]}, run.name
        for conn in root.iter(f"{SSD}Connection"):
            start = conn.get("startElement")
            assert conn.get("startConnector") in declared[start], (run.name, start)
