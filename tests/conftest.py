"""Shared fixtures: the calibrated parameter set, loaded once per session."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from morphsim.aircraft.parameters import AircraftParameters, load_parameters


@pytest.fixture(scope="session")
def params() -> AircraftParameters:
    """The calibrated parameters shipped with the package."""
    return load_parameters()


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Keep the tests' LPV cache out of the user's ~/.cache."""
    import os

    previous = os.environ.get("MORPHSIM_CACHE_DIR")
    os.environ["MORPHSIM_CACHE_DIR"] = str(tmp_path_factory.mktemp("morphsim-cache"))
    yield
    if previous is None:
        os.environ.pop("MORPHSIM_CACHE_DIR", None)
    else:
        os.environ["MORPHSIM_CACHE_DIR"] = previous


@pytest.fixture(scope="session")
def design_dir(params, tmp_path_factory):
    """A controller artefact from a coarse 11 x 9 LPV grid (~20 s; the default is 41 x 33)."""
    from morphsim.design.controllers import (
        ControllerConfig,
        design_controllers,
        save_controller_design,
    )
    from morphsim.design.model import DesignConfig

    design = design_controllers(
        params, DesignConfig(n_sweep=11, n_span=9, n_random=0), ControllerConfig(path_knots=201)
    )
    out = tmp_path_factory.mktemp("design")
    save_controller_design(design, out)
    return design, out


@pytest.fixture(scope="session")
def fmu_dir(design_dir, tmp_path_factory):
    """The nine FMUs, built once per session by build_fmus.py from the coarse design."""
    from morphsim.paper import load_build_fmus

    out = tmp_path_factory.mktemp("fmus")
    records = load_build_fmus().build_all(out, design_dir[1])
    assert [r["status"] for r in records] == ["built"] * 9
    return out


@pytest.fixture(scope="session")
def load_tool():
    """A loader of ``tools/<name>.py`` as a module (the tools are scripts, not the package)."""
    return _load_tool


def _load_tool(name: str):
    path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
