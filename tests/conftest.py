"""Shared fixtures: the calibrated parameter set, loaded once per session."""

from __future__ import annotations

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
