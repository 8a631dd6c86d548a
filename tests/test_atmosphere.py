"""ISA (ICAO Doc 7488 / US Standard Atmosphere 1976, geopotential altitude) against table values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.aircraft import atmosphere as isa

# Geopotential altitude (m): T (K), p (Pa), rho (kg/m^3), a (m/s), as printed in the standard
# tables (6 significant figures; 9144 m from the project notes).
TABLE = [
    (0.0, 288.150, 101325.0, 1.22500, 340.294),
    (1000.0, 281.650, 89874.6, 1.11164, 336.434),
    (5000.0, 255.650, 54019.9, 0.736116, 320.529),
    (9144.0, 228.714, 30089.6, 0.458312, 303.174),
    (11000.0, 216.650, 22632.1, 0.363918, 295.070),
    (15000.0, 216.650, 12044.6, 0.193674, 295.070),
    (20000.0, 216.650, 5474.89, 0.0880348, 295.070),
]
TABLE_RTOL = 1e-5  # half a unit in the 6th significant figure, with margin


@pytest.mark.parametrize(("h", "T", "p", "rho", "a"), TABLE)
def test_isa_matches_standard_table(h, T, p, rho, a):
    state = isa.atmosphere(h)
    assert state.temperature_K == pytest.approx(T, rel=TABLE_RTOL)
    assert state.pressure_Pa == pytest.approx(p, rel=TABLE_RTOL)
    assert state.density_kgpm3 == pytest.approx(rho, rel=TABLE_RTOL)
    assert state.speed_of_sound_mps == pytest.approx(a, rel=TABLE_RTOL)
    assert isa.density(h) == pytest.approx(rho, rel=TABLE_RTOL)


def test_operating_point_dynamic_pressure_and_mach():
    # The paper's h0 = 9144 m, V0 = 170.15 m/s (notes.md: Q = 6634.3 Pa, Mach 0.56).
    assert isa.dynamic_pressure(170.15, 9144.0) == pytest.approx(6634.3, abs=0.05)
    assert isa.mach_number(170.15, 9144.0) == pytest.approx(170.15 / 303.174, rel=1e-5)


@pytest.mark.parametrize("h", [-610.0, 20000.0])
def test_range_ends_are_accepted(h):
    assert math.isfinite(isa.density(h))


@pytest.mark.parametrize("h", [-610.1, -1000.0, 20000.1, 25000.0, math.nan, math.inf, -math.inf])
def test_altitude_outside_range_raises(h):
    with pytest.raises(
        ValueError, match=r"altitude .* outside the ISA model range \[-610, 20000\]"
    ):
        isa.density(h)
    with pytest.raises(ValueError, match="altitude"):
        isa.atmosphere(h)


def _density_slope(h: float) -> float:
    """Analytic d rho / dh: rho ~ T^(g/(R L) - 1) below the tropopause, exponential above."""
    rho = isa.density(h)
    if h <= isa.H_TROPOPAUSE_M:
        T = isa.T0_K - isa.LAPSE_K_PER_M * h
        exponent = isa.G0_MPS2 / (isa.R_AIR * isa.LAPSE_K_PER_M) - 1.0
        return -exponent * isa.LAPSE_K_PER_M * rho / T
    return -isa.G0_MPS2 / (isa.R_AIR * isa.T_STRAT_K) * rho


@pytest.mark.parametrize("h", [0.0, 5000.0, 9144.0, 15000.0])
def test_complex_step_through_density(h):
    step = 1e-30
    slope = np.imag(isa.density(h + 1j * step)) / step
    assert slope == pytest.approx(_density_slope(h), rel=1e-12)
    central = (isa.density(h + 1.0) - isa.density(h - 1.0)) / 2.0
    assert slope == pytest.approx(central, rel=1e-6)
