"""International Standard Atmosphere (ISA, ICAO Doc 7488) up to 20 km.

Altitude is geopotential, as in the flat-earth flight model that uses it. The functions accept
complex altitudes so that complex-step derivatives pass through them; branch selection uses the
real part.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphsim.errors import InputError
from morphsim.numerics import namespace_for

__all__ = [
    "G0_MPS2",
    "GAMMA_AIR",
    "H_MAX_M",
    "H_MIN_M",
    "H_TROPOPAUSE_M",
    "LAPSE_K_PER_M",
    "P0_PA",
    "R_AIR",
    "T0_K",
    "T_STRAT_K",
    "AtmosphereState",
    "atmosphere",
    "check_altitude",
    "density",
    "dynamic_pressure",
    "isa",
    "isa_density",
    "mach_number",
    "temperature_pressure",
]

#: Standard gravity used by the ISA definition, m/s^2.
G0_MPS2 = 9.80665
#: Specific gas constant of dry air, J/(kg K).
R_AIR = 287.05287
#: Ratio of specific heats of air.
GAMMA_AIR = 1.4
#: Sea-level temperature, K, and pressure, Pa.
T0_K = 288.15
P0_PA = 101325.0
#: Tropospheric lapse rate, K/m.
LAPSE_K_PER_M = 0.0065
#: Tropopause altitude, m, and the isothermal stratosphere temperature, K.
H_TROPOPAUSE_M = 11000.0
T_STRAT_K = 216.65
#: Altitude range the model covers, m.
H_MIN_M = -610.0
H_MAX_M = 20000.0

_P_TROPOPAUSE_PA = P0_PA * (T_STRAT_K / T0_K) ** (G0_MPS2 / (R_AIR * LAPSE_K_PER_M))


@dataclass(frozen=True)
class AtmosphereState:
    """Temperature (K), pressure (Pa), density (kg/m^3) and speed of sound (m/s)."""

    temperature_K: float
    pressure_Pa: float
    density_kgpm3: float
    speed_of_sound_mps: float


def check_altitude(altitude_m: float) -> None:
    """Raise ``ValueError`` unless ``altitude_m`` is a finite value in the ISA range (every
    value of an array: the first bad one is named)."""
    if isinstance(altitude_m, np.ndarray) and altitude_m.ndim:
        h_all = np.real(altitude_m).ravel()
        bad = np.flatnonzero(~((h_all >= H_MIN_M) & (h_all <= H_MAX_M)))
        if bad.size == 0:
            return
        altitude_m = h_all[bad[0]]
    if type(altitude_m) is float and H_MIN_M <= altitude_m <= H_MAX_M:
        return
    h = float(np.real(altitude_m))
    if not np.isfinite(h) or not (H_MIN_M <= h <= H_MAX_M):
        raise InputError(
            f"altitude {h!r} m is outside the ISA model range [{H_MIN_M:g}, {H_MAX_M:g}] m"
        )


def _troposphere(h, ns):
    temperature = T0_K - LAPSE_K_PER_M * h
    return temperature, P0_PA * (temperature / T0_K) ** (G0_MPS2 / (R_AIR * LAPSE_K_PER_M))


def _stratosphere(h, ns):
    exponent = -G0_MPS2 * (h - H_TROPOPAUSE_M) / (R_AIR * T_STRAT_K)
    return T_STRAT_K + 0.0 * h, _P_TROPOPAUSE_PA * ns.exp(exponent)


def isa(ns, altitude_m):
    """ISA temperature (K) and pressure (Pa): the kernel over a math namespace
    (:mod:`morphsim.numerics`), without the range check; the branch follows the real part."""
    tropo = ns.real(altitude_m) <= H_TROPOPAUSE_M
    return ns.branch(tropo, _troposphere, _stratosphere, altitude_m, ns)


def isa_density(ns, altitude_m):
    """ISA air density (kg/m^3): the kernel of :func:`density`, without the range check."""
    temperature, pressure = isa(ns, altitude_m)
    return pressure / (R_AIR * temperature)


def temperature_pressure(altitude_m):
    """ISA temperature (K) and pressure (Pa) at a geopotential altitude (m)."""
    check_altitude(altitude_m)
    return isa(namespace_for(altitude_m), altitude_m)


def density(altitude_m):
    """ISA air density, kg/m^3."""
    check_altitude(altitude_m)
    return isa_density(namespace_for(altitude_m), altitude_m)


def atmosphere(altitude_m: float) -> AtmosphereState:
    """Full ISA state at a geopotential altitude (m)."""
    temperature, pressure = temperature_pressure(altitude_m)
    return AtmosphereState(
        temperature_K=float(temperature),
        pressure_Pa=float(pressure),
        density_kgpm3=float(pressure / (R_AIR * temperature)),
        speed_of_sound_mps=float(np.sqrt(GAMMA_AIR * R_AIR * temperature)),
    )


def dynamic_pressure(airspeed_mps, altitude_m):
    """Dynamic pressure Q = rho V^2 / 2, Pa."""
    return 0.5 * density(altitude_m) * airspeed_mps**2


def mach_number(airspeed_mps: float, altitude_m: float) -> float:
    """Mach number of a true airspeed at an altitude."""
    check_altitude(altitude_m)
    return mach(namespace_for(airspeed_mps, altitude_m), airspeed_mps, altitude_m)


def mach(ns, airspeed_mps, altitude_m):
    """The kernel of :func:`mach_number`, without the range check."""
    temperature, _ = isa(ns, altitude_m)
    return airspeed_mps / ns.sqrt(GAMMA_AIR * R_AIR * temperature)
