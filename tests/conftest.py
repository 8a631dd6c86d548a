"""Shared fixtures: the calibrated parameter set, loaded once per session."""

from __future__ import annotations

import pytest

from morphsim.aircraft.parameters import AircraftParameters, load_parameters


@pytest.fixture(scope="session")
def params() -> AircraftParameters:
    """The calibrated parameters shipped with the package."""
    return load_parameters()
