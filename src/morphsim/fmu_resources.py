"""What an FMU carries in its resources, read back: a controller's design, the LPV plant.

The runner measures a run with the trim tables of the design its controller FMU carries, and
the LPV plant's bound reads that FMU's data, so that the measure, the bound and the run agree.
"""

from __future__ import annotations

import tempfile
import zipfile
from pathlib import Path

__all__ = ["design_of", "lpv_plant_of"]


def _from_resources(fmu: Path, names: tuple[str, ...], read):
    """``read(folder)`` of a folder holding the FMU's resources ``names`` (a temporary one)."""
    with tempfile.TemporaryDirectory() as tmp, zipfile.ZipFile(fmu) as z:
        for name in names:
            z.extract(f"resources/{name}", tmp)
        return read(Path(tmp) / "resources")


def design_of(controller_fmu: Path):
    """The controller design the FMU carries (its resources/controller_design.npz)."""
    from morphsim.control.data import ControllerData

    names = ("controller_design.npz",)
    return _from_resources(controller_fmu, names, ControllerData.from_controller_artefact)


def lpv_plant_of(lpv_fmu: Path, source: str = "samples"):
    """The LPV plant the FMU carries (its resources' design and perturbation parts)."""
    from morphsim.aircraft.lpv_plant import PARTS_FILE, LPVPlantData

    names = ("design_model.npz", "controller_design.npz", PARTS_FILE)
    return _from_resources(lpv_fmu, names, lambda folder: LPVPlantData.from_design(folder, source))
