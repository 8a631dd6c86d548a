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
The equations are *kernels* over a math namespace (:mod:`morphsim.numerics`): :func:`derivative`
on floats is what one run integrates, on arrays what a batch of lanes integrates, on complex
numbers what the linearization differentiates; :func:`state_derivative` is its checked form.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import Literal, NamedTuple

import numpy as np

from morphsim.aircraft import aerodynamics as aero
from morphsim.aircraft.atmosphere import check_altitude, isa_density
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.errors import InputError
from morphsim.numerics import FLOAT, namespace_for
from morphsim.records import value_equality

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
    "ShapeTerms",
    "aero_loads",
    "derivative",
    "forces",
    "generalized_forces",
    "generalized_mass_matrix",
    "loads",
    "mass_matrix",
    "mass_properties",
    "morphing_terms",
    "shape_terms",
    "state_derivative",
]

STATE_NAMES = ("V", "alpha", "q", "theta", "h")
STATE_UNITS = ("m/s", "rad", "rad/s", "rad", "m")
MorphingTerms = Literal["derived", "printed"]


class MorphingState(NamedTuple):
    """Shape (lambda, xi) and its time derivatives (1/s, 1/s^2).

    A named tuple, not a dataclass: one is made at every step of a morph, in the schedule and
    the aircraft, and a tuple costs a fifth of a frozen dataclass to make.
    """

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


@value_equality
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
    params: AircraftParameters, morph: MorphingState, perturbation: Perturbation, ns=None
) -> MassProperties:
    """Masses, first moment e and pitch inertia E33 (eq. 15) at a shape, perturbed by Delta m_t.

    ``ns``: the math namespace (:mod:`morphsim.numerics`), by default the shape's.
    """
    ns = ns or namespace_for(morph.sweep_ratio, morph.span_ratio)
    k = 1.0 + perturbation.mass
    m_1, m_2 = k * params.inner_wing_mass_kg, k * params.outer_wing_mass_kg
    m_b = k * params.body_mass_kg
    J_wings = k * (params.inner_wing_inertia_kgm2 + params.outer_wing_inertia_kgm2)
    J_y = k * params.body_inertia_kgm2
    b, l_1 = params.body_cg_offset_m, params.inner_wing_length_m
    l_delta = params.outer_wing_centroid_m(morph.span_ratio)
    sweep = params.sweep_angle_rad(morph.sweep_ratio)
    s = ns.sin(sweep)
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


@value_equality
@dataclass(frozen=True)
class AeroLoads:
    """Thrust T, drag D, lift L (N) and pitching moment M_y (N m), eq. (16)."""

    thrust: object
    drag: object
    lift: object
    moment: object
    dynamic_pressure: object


# The kernels -------------------------------------------------------------------------------------
# Each equation below is written once over a math namespace ``ns`` (morphsim.numerics): floats
# for one run, numpy arrays for a batch of lanes, complex scalars for complex steps. What depends
# on the shape, its rates and the perturbation but not on the state is gathered once per step in
# ShapeTerms; the state derivative then costs a few dozen float operations.


class ShapeTerms(NamedTuple):
    """The constants of eqs. (11)-(17) at one morphing state and perturbation.

    ``aero`` holds the eq. (17) coefficients scaled to loads per ``rho V^2``: times S (and cbar
    for the moment), 1/2 and the Delta C, Delta Q of eq. (72); the morphing terms of eq. (14)
    are ``W1 = -cos(alpha) w_a - q sin(alpha) w_b``, ``W2 = sin(alpha) w_a - q cos(alpha) w_c``,
    ``W3 = -q w_d``.
    """

    m_t: object  # kg
    e: object  # first moment of eq. (15), kg m
    E33: object  # pitch inertia of eq. (15), kg m^2
    b: float  # body CG offset, m
    g: float  # gravity, m/s^2
    thrust_per_pct: float  # N per % throttle
    aero: aero.AeroDerivatives  # per rho V^2: D = rho V^2 C_D(aero), ...
    pressure_factor: object  # Q = rho V^2 pressure_factor
    w_a: object
    w_b: object
    w_c: object
    w_d: object


def _morphing_coefficients(ns, bodies: MassProperties, params: AircraftParameters, morph, form):
    """(w_a, w_b, w_c, w_d) of eq. (14) (see :class:`ShapeTerms` and :func:`morphing_terms`)."""
    m_1, m_2, l_1, l_d = bodies.m_1, bodies.m_2, bodies.l_1, bodies.l_delta
    sweep_max = params.sweep_angle_rad(1.0)
    dL, ddL = morph.sweep_rate * sweep_max, morph.sweep_accel * sweep_max
    dD, ddD = params.extension_m(morph.span_rate), params.extension_m(morph.span_accel)
    sL, cL = ns.sin(bodies.sweep), ns.cos(bodies.sweep)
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
    outer_rate = 4.0 * dD * sL + 4.0 * l_d * dL * cL  # per unit q
    w_a = m_1 * l_1 * inner + 2.0 * m_2 * outer
    w_b = 2.0 * m_1 * l_1 * coriolis_1 * cL + m_2 * outer_rate
    w_c = 2.0 * m_1 * l_1 * dL * cL + m_2 * outer_rate
    w_d = (
        m_1 * l_1**2 * dL * sL * cL
        + 2.0 * m_2 * l_d * sL * (2.0 * dD * sL + 2.0 * l_d * dL * cL)
        + j_factor * dL * bodies.J_wings * sL * cL
    )
    return w_a, w_b, w_c, w_d


def shape_terms(
    params: AircraftParameters,
    morph: MorphingState,
    perturbation: Perturbation = NOMINAL,
    form: MorphingTerms = "derived",
    ns=None,
) -> ShapeTerms:
    """The :class:`ShapeTerms` of a morphing state (shape, rates, accelerations).

    ``ns`` is the math namespace (:mod:`morphsim.numerics`), by default the one of the morphing
    state's values: arrays of lanes give arrays of terms.
    """
    ns = ns or namespace_for(*morph)
    bodies = mass_properties(params, morph, perturbation, ns)
    lam, xi = morph.sweep_ratio, morph.span_ratio
    d = aero.derivatives(lam, xi)
    p = perturbation
    q_factor = 0.5 * (1.0 + p.Q)
    S = params.wing_area_m2(lam, xi, ns)
    drag = q_factor * S * (1.0 + p.CD)
    lift = q_factor * S * (1.0 + p.CL)
    moment = q_factor * S * params.mean_chord_m(lam, xi, ns) * (1.0 + p.CM)
    scaled = aero.AeroDerivatives(
        drag * d.CD_0,
        drag * d.CD_alpha,
        lift * d.CL_0,
        lift * d.CL_alpha,
        lift * d.CL_elevator,
        moment * d.CM_0,
        moment * d.CM_alpha,
        moment * d.CM_elevator,
    )
    return ShapeTerms(
        bodies.m_t,
        bodies.e,
        bodies.E33,
        bodies.b,
        params.gravity_mps2,
        params.thrust_per_throttle_N,
        scaled,
        q_factor,
        *_morphing_coefficients(ns, bodies, params, morph, form),
    )


def loads(ns, c: ShapeTerms, V, alpha, h, elevator_rad, throttle_pct):
    """Eq. (16)-(17): thrust, drag, lift (N), pitching moment (N m) and dynamic pressure (Pa).

    The kernel of :func:`aero_loads`; no range checks (its callers check the state).
    """
    rho_V2 = isa_density(ns, h) * V * V
    per_rad = aero.DEG_PER_RAD
    drag, lift, moment = aero.coefficients(c.aero, alpha * per_rad, elevator_rad * per_rad)
    return (
        c.thrust_per_pct * throttle_pct,
        rho_V2 * drag,
        rho_V2 * lift,
        rho_V2 * moment,
        rho_V2 * c.pressure_factor,
    )


def forces(ns, c: ShapeTerms, V, alpha, q, theta, h, elevator_rad, throttle_pct, trig=None):
    """The right-hand side F + W of eq. (11), eqs. (13)-(14), as five values.

    ``trig``: ``(sin(alpha), cos(alpha))`` if the caller has them (:func:`derivative` does).
    """
    T, D, L, M, _ = loads(ns, c, V, alpha, h, elevator_rad, throttle_pct)
    sa, ca = trig or (ns.sin(alpha), ns.cos(alpha))
    gamma = theta - alpha
    m_t, e, g = c.m_t, c.e, c.g
    weight = m_t * g
    qqe = q * q * e
    return (
        T * ca - D - weight * ns.sin(gamma) - qqe * ca - ca * c.w_a - q * sa * c.w_b,
        -sa * T - L + weight * ns.cos(gamma) + m_t * q * V + qqe * sa + sa * c.w_a - q * ca * c.w_c,
        c.b * sa * D + c.b * ca * L + M + g * ns.cos(theta) * e + q * V * ca * e - q * c.w_d,
        q,
        V * ns.sin(gamma),
    )


def derivative(ns, c: ShapeTerms, V, alpha, q, theta, h, elevator_rad, throttle_pct):
    """``xdot = E^-1 (F + W)``, eq. (11), as five values: the kernel of
    :func:`state_derivative`, without its checks.

    E (eq. 12) couples only V, alpha and q, through the first moment e; its closed-form inverse
    eliminates V' and alpha' from the q row: ``q' = (r3 - e (sin(alpha) r1 + cos(alpha) r2) /
    m_t) / (E33 - e^2 / m_t)``, where ``E33 - e^2 / m_t`` is the pitch inertia about the
    aircraft's CG (positive).
    """
    sa, ca = ns.sin(alpha), ns.cos(alpha)
    r1, r2, r3, r4, r5 = forces(ns, c, V, alpha, q, theta, h, elevator_rad, throttle_pct, (sa, ca))
    m_t, e = c.m_t, c.e
    dq = (r3 - e * (sa * r1 + ca * r2) / m_t) / (c.E33 - e * e / m_t)
    return (r1 - sa * e * dq) / m_t, (r2 - ca * e * dq) / (m_t * V), dq, r4, r5


# The model's functions, over the kernels ---------------------------------------------------------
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
    ns = namespace_for(alpha, q, *morph)
    w_a, w_b, w_c, w_d = _morphing_coefficients(ns, bodies, params, morph, form)
    sa, ca = ns.sin(alpha), ns.cos(alpha)
    return -ca * w_a - q * sa * w_b, sa * w_a - q * ca * w_c, -q * w_d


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
    check_altitude(h)
    ns = namespace_for(V, alpha, h, elevator_rad, throttle_pct, *morph)
    c = shape_terms(params, morph, perturbation, ns=ns)
    return AeroLoads(*loads(ns, c, V, alpha, h, elevator_rad, throttle_pct))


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
    ns, c, state = _kernel_terms(
        state, elevator_rad, throttle_pct, params, morph, perturbation, form
    )
    return np.array(forces(ns, c, *state, elevator_rad, throttle_pct))


def _kernel_terms(state, elevator_rad, throttle_pct, params, morph, perturbation, form):
    """The namespace, the shape terms and the state as the kernels take them."""
    check_altitude(state[4])
    ns = namespace_for(*state, elevator_rad, throttle_pct, *morph)
    if ns is FLOAT:  # numpy scalars to Python floats: math is faster on them
        state = [float(v) for v in state]
    return ns, shape_terms(params, morph, perturbation, form, ns), state


def state_derivative(
    state,
    elevator_rad,
    throttle_pct,
    params: AircraftParameters,
    morph: MorphingState,
    perturbation: Perturbation = NOMINAL,
    form: MorphingTerms = "derived",
) -> np.ndarray:
    """xdot = E^-1 (F + W), eq. (11). Raises ``ValueError`` on a non-finite result.

    The checked, array-returning form of :func:`derivative`: floats, complex numbers (complex
    steps) and arrays of lanes (shape (5, n)) all go through the same kernel.
    """
    V = state[0]
    if not np.all(np.real(V) > 0.0):
        shown = np.real(V) if np.ndim(V) else float(np.real(V))
        raise InputError(f"airspeed V = {shown!r} m/s must be > 0 (eq. 12 divides by V)")
    ns, c, state = _kernel_terms(
        state, elevator_rad, throttle_pct, params, morph, perturbation, form
    )
    xdot = np.array(derivative(ns, c, *state, elevator_rad, throttle_pct))
    if not np.all(np.isfinite(xdot)):
        raise InputError(
            f"non-finite state derivative {xdot} at state {np.asarray(state)}, "
            f"elevator {elevator_rad} rad, throttle {throttle_pct} %"
        )
    return xdot
