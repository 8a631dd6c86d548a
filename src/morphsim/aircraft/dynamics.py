"""Longitudinal multibody dynamics of the morphing aircraft, eqs. (11)-(16) of the reference paper.

State ``x = [V, alpha, q, theta, h]`` (m/s, rad, rad/s, rad, m). Inputs: elevator deflection
(rad; the aero polynomials convert to degrees), throttle (%), and the morphing shape with its first
and second time derivatives.

The model is three rigid bodies: the fuselage (mass m_b, CG a distance b ahead of the wing pivot),
two inner wings (m_1 each, centroid at l_1/2 along the wing) and two outer wings (m_2 each,
centroid at l_Delta) that sweep by Lambda about the pivot. V and alpha describe the velocity of the
pivot point, which is why the first moment ``e`` of eq. (15) couples the equations.

Eq. (11) reads ``E xdot = F + W``. Row 2 of E is the Kane equation of the alpha-rate divided by V,
so E itself is not symmetric; ``diag(1, V, 1, 1, 1) E`` is the symmetric, positive definite
generalized mass matrix (:func:`generalized_mass_matrix`).

All functions are complex-step safe: they use only analytic operations on the state and inputs.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np

from morphsim.aircraft import aerodynamics as aero
from morphsim.aircraft.atmosphere import density
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.errors import InputError

__all__ = [
    "NOMINAL",
    "PAPER_CASE2",
    "STATE_NAMES",
    "STATE_UNITS",
    "AeroLoads",
    "MassProperties",
    "MorphingState",
    "MorphingTerms",
    "Perturbation",
    "aero_loads",
    "generalized_forces",
    "generalized_mass_matrix",
    "mass_matrix",
    "mass_properties",
    "morphing_terms",
    "state_derivative",
]

STATE_NAMES = ("V", "alpha", "q", "theta", "h")
STATE_UNITS = ("m/s", "rad", "rad/s", "rad", "m")
MorphingTerms = Literal["derived", "printed"]


@dataclass(frozen=True)
class MorphingState:
    """Shape (lambda, xi) and its time derivatives (1/s, 1/s^2)."""

    sweep_ratio: float
    span_ratio: float
    sweep_rate: float = 0.0
    span_rate: float = 0.0
    sweep_accel: float = 0.0
    span_accel: float = 0.0

    @classmethod
    def frozen(cls, sweep_ratio: float, span_ratio: float) -> MorphingState:
        """A shape held constant."""
        return cls(sweep_ratio, span_ratio)


@dataclass(frozen=True)
class Perturbation:
    """Multiplicative model perturbations of eq. (72), as fractions (0.1 = +10 %).

    ``mass`` scales every mass and inertia alike, so the CG positions stay put.
    """

    CL: float = 0.0
    CD: float = 0.0
    CM: float = 0.0
    Q: float = 0.0
    mass: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            ok = isinstance(value, numbers.Real) and math.isfinite(value) and value > -1.0
            if not ok:
                shown = float(value) if isinstance(value, numbers.Real) else value
                raise InputError(
                    f"perturbation Delta {f.name} = {shown!r} must be a finite fraction > -1 "
                    "(the perturbed quantity must stay positive)"
                )


NOMINAL = Perturbation()


def _paper_case2() -> dict[str, Perturbation]:
    out = {"nominal": NOMINAL}
    for pct in (10, 20, 30, 40, 50):
        for sign in (1, -1):
            f = sign * pct / 100
            out[f"C{'+' if sign > 0 else '-'}{pct}"] = Perturbation(CL=f, CD=f, CM=f)
    for pct in (15, 25):
        for sign in (1, -1):
            out[f"Q{'+' if sign > 0 else '-'}{pct}"] = Perturbation(Q=sign * pct / 100)
    for sign in (1, -1):
        out[f"m{'+' if sign > 0 else '-'}5"] = Perturbation(mass=sign * 0.05)
    return out


#: The paper's case 2 (Section V): the nominal plant and one perturbation at a time,
#: Delta C_L = Delta C_D = Delta C_M in +-10 ... +-50 %, Delta Q +-15, +-25 %, Delta m_t +-5 %
#: (17 runs; ``scenarios/case2.toml`` holds the same set, tested).
PAPER_CASE2: dict[str, Perturbation] = _paper_case2()


@dataclass(frozen=True)
class MassProperties:
    """Mass properties at one shape (after the mass perturbation); kg, m, kg m^2."""

    m_t: float
    m_b: float
    m_1: float
    m_2: float
    J_wings: float  # J_2 + J_3
    J_y: float
    b: float
    l_1: float
    l_delta: object
    sweep: object  # Lambda, rad
    e: object  # first moment, eq. (15)
    E33: object


def mass_properties(
    params: AircraftParameters, morph: MorphingState, perturbation: Perturbation
) -> MassProperties:
    """Masses, first moment e and pitch inertia E33 (eq. 15) at a shape, perturbed by Delta m_t."""
    k = 1.0 + perturbation.mass
    m_1, m_2 = k * params.inner_wing_mass_kg, k * params.outer_wing_mass_kg
    m_b = k * params.body_mass_kg
    J_wings = k * (params.inner_wing_inertia_kgm2 + params.outer_wing_inertia_kgm2)
    J_y = k * params.body_inertia_kgm2
    b, l_1 = params.body_cg_offset_m, params.inner_wing_length_m
    l_delta = params.outer_wing_centroid_m(morph.span_ratio)
    sweep = params.sweep_angle_rad(morph.sweep_ratio)
    s = np.sin(sweep)
    e = (l_1 * m_1 + 2.0 * m_2 * l_delta) * s - m_b * b
    E33 = m_b * b**2 + s**2 * (0.5 * l_1**2 * m_1 + 2.0 * m_2 * l_delta**2 + 2.0 * J_wings) + J_y
    return MassProperties(
        k * params.mass_total_kg, m_b, m_1, m_2, J_wings, J_y, b, l_1, l_delta, sweep, e, E33
    )


def mass_matrix(
    alpha, V, params: AircraftParameters, morph: MorphingState, perturbation: Perturbation = NOMINAL
) -> np.ndarray:
    """E(alpha, lambda, xi) of eq. (12), 5x5, as printed (row 2 divided by V)."""
    bodies = mass_properties(params, morph, perturbation)
    return _mass_matrix(alpha, V, bodies)


def _mass_matrix(alpha, V, bodies: MassProperties) -> np.ndarray:
    sa, ca, e = np.sin(alpha), np.cos(alpha), bodies.e
    dtype = np.result_type(alpha, V, e, float)
    E = np.zeros((5, 5), dtype=dtype)
    E[0, 0] = bodies.m_t
    E[0, 2] = E[2, 0] = sa * e
    E[1, 1] = bodies.m_t * V
    E[1, 2] = ca * e
    E[2, 1] = V * ca * e
    E[2, 2] = bodies.E33
    E[3, 3] = E[4, 4] = 1.0
    return E


def generalized_mass_matrix(
    alpha, V, params: AircraftParameters, morph: MorphingState, perturbation: Perturbation = NOMINAL
) -> np.ndarray:
    """The symmetric generalized mass matrix diag(1, V, 1, 1, 1) E of the Kane equations."""
    E = mass_matrix(alpha, V, params, morph, perturbation)
    E[1, :] *= V
    return E


def morphing_terms(
    alpha,
    q,
    bodies: MassProperties,
    params: AircraftParameters,
    morph: MorphingState,
    form: MorphingTerms = "derived",
):
    """W_1, W_2, W_3 of eq. (14): inertial loads of the moving wings.

    ``form="derived"`` (default) is the three-body Kane derivation; ``form="printed"`` is eq. (14)
    as printed. They differ in four places (see docs/aircraft_model.md, "Morphing terms"):

    * W_1, ``2 q m_1 l_1 Lambda'' sin(alpha) cos(Lambda)``: the Coriolis term is a product of rates,
      ``Lambda'`` (as W_2 has it). Misprint corrected.
    * W_1 and W_2, outer wing: the relative acceleration of its centroid is
      ``d^2/dt^2 (l_Delta sin Lambda) = Delta'' sin + 2 Delta' Lambda' cos + l_Delta Lambda'' cos
      - l_Delta Lambda'^2 sin``; the paper prints 3 and 2 where the derivation gives 2 and 1.
    * W_3, wing inertias: d/dt of the pitch inertia 2 (J_2 + J_3) sin^2 Lambda gives
      ``4 q Lambda' (J_2 + J_3) sin cos``; the paper prints 2.
    """
    m_1, m_2, l_1, l_d = bodies.m_1, bodies.m_2, bodies.l_1, bodies.l_delta
    sweep_max = params.sweep_angle_rad(1.0)
    dL, ddL = morph.sweep_rate * sweep_max, morph.sweep_accel * sweep_max
    dD, ddD = params.extension_m(morph.span_rate), params.extension_m(morph.span_accel)
    sL, cL = np.sin(bodies.sweep), np.cos(bodies.sweep)
    sa, ca = np.sin(alpha), np.cos(alpha)
    inner = dL**2 * sL - ddL * cL
    if form == "derived":
        outer = -2.0 * dD * dL * cL - ddD * sL + l_d * dL**2 * sL - ddL * l_d * cL
        coriolis_1 = dL
        j_factor = 4.0
    elif form == "printed":
        outer = -3.0 * dD * dL * cL - ddD * sL + 2.0 * l_d * dL**2 * sL - ddL * l_d * cL
        coriolis_1 = ddL
        j_factor = 2.0
    else:
        raise InputError(f"morphing-terms form {form!r} is not one of 'derived', 'printed'")
    outer_rate = 4.0 * q * dD * sL + 4.0 * q * l_d * dL * cL
    W1 = (
        -m_1 * l_1 * ca * inner
        - 2.0 * m_2 * ca * outer
        - 2.0 * q * m_1 * l_1 * coriolis_1 * sa * cL
        - m_2 * sa * outer_rate
    )
    W2 = (
        m_1 * l_1 * sa * inner
        + 2.0 * m_2 * sa * outer
        - 2.0 * q * m_1 * l_1 * dL * ca * cL
        - m_2 * ca * outer_rate
    )
    W3 = (
        -q * m_1 * l_1**2 * dL * sL * cL
        - 2.0 * m_2 * l_d * sL * (2.0 * q * dD * sL + 2.0 * q * l_d * dL * cL)
        - j_factor * q * dL * bodies.J_wings * sL * cL
    )
    return W1, W2, W3


@dataclass(frozen=True)
class AeroLoads:
    """Thrust T, drag D, lift L (N) and pitching moment M_y (N m), eq. (16)."""

    thrust: object
    drag: object
    lift: object
    moment: object
    dynamic_pressure: object


def aero_loads(
    V,
    alpha,
    h,
    elevator_rad,
    throttle_pct,
    params: AircraftParameters,
    morph: MorphingState,
    perturbation: Perturbation = NOMINAL,
) -> AeroLoads:
    """Eq. (16)-(17) with the ISA dynamic pressure and the perturbations of eq. (72)."""
    lam, xi = morph.sweep_ratio, morph.span_ratio
    Q = 0.5 * density(h) * V**2 * (1.0 + perturbation.Q)
    S = params.wing_area_m2(lam, xi)
    cbar = params.mean_chord_m(lam, xi)
    cd, cl, cm = aero.coefficients(
        aero.derivatives(lam, xi), aero.degrees(alpha), aero.degrees(elevator_rad)
    )
    return AeroLoads(
        thrust=params.thrust_per_throttle_N * throttle_pct,
        drag=Q * S * cd * (1.0 + perturbation.CD),
        lift=Q * S * cl * (1.0 + perturbation.CL),
        moment=Q * S * cbar * cm * (1.0 + perturbation.CM),
        dynamic_pressure=Q,
    )


def generalized_forces(
    state,
    elevator_rad,
    throttle_pct,
    params: AircraftParameters,
    morph: MorphingState,
    perturbation: Perturbation = NOMINAL,
    form: MorphingTerms = "derived",
) -> np.ndarray:
    """Right-hand side F + W of eq. (11), eq. (13)-(14)."""
    return _forces(
        state,
        elevator_rad,
        throttle_pct,
        params,
        morph,
        perturbation,
        form,
        mass_properties(params, morph, perturbation),
    )


def _forces(state, elevator_rad, throttle_pct, params, morph, perturbation, form, bodies):
    V, alpha, q, theta, h = state
    loads = aero_loads(V, alpha, h, elevator_rad, throttle_pct, params, morph, perturbation)
    T, D, L, M = loads.thrust, loads.drag, loads.lift, loads.moment
    m_t, e, b, g = bodies.m_t, bodies.e, bodies.b, params.gravity_mps2
    sa, ca = np.sin(alpha), np.cos(alpha)
    gamma = theta - alpha
    F1 = T * ca - D - m_t * g * np.sin(gamma) - q**2 * ca * e
    F2 = -sa * T - L + m_t * g * np.cos(gamma) + m_t * q * V + q**2 * sa * e
    F3 = b * sa * D + b * ca * L + M + g * np.cos(theta) * e + q * V * ca * e
    W1, W2, W3 = morphing_terms(alpha, q, bodies, params, morph, form)
    return np.array([F1 + W1, F2 + W2, F3 + W3, q, V * np.sin(gamma)])


def state_derivative(
    state,
    elevator_rad,
    throttle_pct,
    params: AircraftParameters,
    morph: MorphingState,
    perturbation: Perturbation = NOMINAL,
    form: MorphingTerms = "derived",
) -> np.ndarray:
    """xdot = E^-1 (F + W), eq. (11). Raises ``ValueError`` on a non-finite result."""
    V, alpha = state[0], state[1]
    if not np.real(V) > 0.0:
        raise InputError(
            f"airspeed V = {float(np.real(V))!r} m/s must be > 0 (eq. 12 divides by V)"
        )
    bodies = mass_properties(params, morph, perturbation)
    rhs = _forces(state, elevator_rad, throttle_pct, params, morph, perturbation, form, bodies)
    xdot = np.linalg.solve(_mass_matrix(alpha, V, bodies), rhs)
    if not np.all(np.isfinite(xdot)):
        raise InputError(
            f"non-finite state derivative {xdot} at state {np.asarray(state)}, "
            f"elevator {elevator_rad} rad, throttle {throttle_pct} %"
        )
    return xdot
