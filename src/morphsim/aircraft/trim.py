"""Steady level-flight trim of the morphing aircraft.

At a frozen shape (lambda, xi), airspeed V0 and altitude h0, trim solves for alpha, the elevator
and the throttle so that Vdot = alphadot = qdot = 0 with theta = alpha and q = 0 (flight-path angle
zero). The three equations are smooth in the unknowns, so Newton's method with a complex-step
Jacobian converges quadratically from a level-flight guess.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from morphsim.aircraft import aerodynamics as aero
from morphsim.aircraft.atmosphere import check_altitude, dynamic_pressure
from morphsim.aircraft.differentiation import complex_step_jacobian
from morphsim.aircraft.dynamics import (
    NOMINAL,
    MorphingState,
    Perturbation,
    mass_properties,
    state_derivative,
)
from morphsim.aircraft.parameters import H0_M, V0_MPS, AircraftParameters, check_shape
from morphsim.errors import ComputationError, InputError

__all__ = [
    "H0_M",
    "V0_MPS",
    "TrimError",
    "TrimPoint",
    "elevator_saturated_point",
    "operating_point",
    "trim",
    "trim_residual",
]


class TrimError(ComputationError):
    """No trim exists, or the solver failed to find it."""


@dataclass(frozen=True)
class TrimPoint:
    """A trimmed steady level flight. Angles in radians; ``residual`` is max |xdot| at the trim."""

    sweep_ratio: float
    span_ratio: float
    V_mps: float
    h_m: float
    alpha_rad: float
    elevator_rad: float
    throttle_pct: float
    residual: float
    iterations: int
    converged: bool

    @property
    def theta_rad(self) -> float:
        return self.alpha_rad

    @property
    def state(self) -> np.ndarray:
        """[V, alpha, q, theta, h] at trim."""
        return np.array([self.V_mps, self.alpha_rad, 0.0, self.alpha_rad, self.h_m])

    @property
    def morphing(self) -> MorphingState:
        return MorphingState.frozen(self.sweep_ratio, self.span_ratio)

    def summary(self) -> dict:
        """The CLI's JSON contract: degrees for angles, % for throttle."""
        return {
            "sweep_ratio": self.sweep_ratio,
            "span_ratio": self.span_ratio,
            "alpha_deg": math.degrees(self.alpha_rad),
            "theta_deg": math.degrees(self.theta_rad),
            "elevator_deg": math.degrees(self.elevator_rad),
            "throttle_pct": self.throttle_pct,
            "V_mps": self.V_mps,
            "h_m": self.h_m,
            "residual": self.residual,
            "iterations": self.iterations,
            "converged": self.converged,
        }

    def to_dict(self) -> dict:
        return asdict(self)


def trim_residual(
    unknowns,
    params: AircraftParameters,
    morph: MorphingState,
    V: float,
    h: float,
    perturbation: Perturbation = NOMINAL,
) -> np.ndarray:
    """[Vdot, alphadot, qdot] of level flight for unknowns [alpha, elevator_rad, throttle_pct]."""
    alpha, elevator, throttle = unknowns
    state = np.array([V, alpha, 0.0, alpha, h], dtype=np.result_type(alpha, elevator, throttle))
    return state_derivative(state, elevator, throttle, params, morph, perturbation)[:3]


def trim(
    params: AircraftParameters,
    sweep_ratio: float,
    span_ratio: float,
    V_mps: float = V0_MPS,
    h_m: float = H0_M,
    perturbation: Perturbation = NOMINAL,
    tol: float = 1e-11,
    max_iterations: int = 50,
    check_limits: bool = True,
) -> TrimPoint:
    """Trim steady level flight at shape (lambda, xi), airspeed ``V_mps`` and altitude ``h_m``.

    Raises ``ValueError`` for a shape outside the envelope or a bad flight condition, and
    :class:`TrimError` when Newton's method does not converge or the trim needs the throttle or
    the elevator beyond their limits (unless ``check_limits`` is false).
    """
    check_shape(sweep_ratio, span_ratio)
    check_altitude(h_m)
    if not (math.isfinite(V_mps) and V_mps > 0.0):
        raise InputError(f"airspeed V = {V_mps!r} m/s must be a finite positive number")
    morph = MorphingState.frozen(sweep_ratio, span_ratio)

    def fun(x):
        return trim_residual(x, params, morph, V_mps, h_m, perturbation)

    x, residual, iterations = _newton(
        fun, _initial_guess(params, morph, V_mps, h_m, perturbation), tol, max_iterations
    )
    converged = bool(np.all(np.isfinite(x)) and residual < max(tol, 1e-9))
    if not converged:
        raise TrimError(
            f"trim did not converge at (lambda, xi) = ({sweep_ratio:g}, {span_ratio:g}), "
            f"V = {V_mps:g} m/s, h = {h_m:g} m: residual {residual:.3g} after {iterations} "
            "iterations"
        )
    point = TrimPoint(
        sweep_ratio,
        span_ratio,
        V_mps,
        h_m,
        float(x[0]),
        float(x[1]),
        float(x[2]),
        residual,
        iterations,
        converged,
    )
    if check_limits:
        _check_limits(point, params)
    return point


def _newton(fun, x, tol: float, max_iterations: int) -> tuple[np.ndarray, float, int]:
    """Damped Newton iteration on a square system; returns x, max |f| and the iteration count."""
    f = fun(x)
    residual = float(np.max(np.abs(f)))
    iterations = 0
    while residual >= tol and iterations < max_iterations and np.all(np.isfinite(x)):
        iterations += 1
        try:
            step = np.linalg.solve(complex_step_jacobian(fun, x), -f)
        except np.linalg.LinAlgError:
            break
        # Backtrack until the residual norm decreases: the Newton direction is a descent
        # direction of |f|^2, and full steps overshoot where the aero moment is nearly singular.
        norm0 = float(np.linalg.norm(f))
        for _ in range(30):
            x_new = x + step
            f_new = fun(x_new)
            if np.all(np.isfinite(f_new)) and np.linalg.norm(f_new) < norm0:
                break
            step *= 0.5
        else:
            break
        x, f = x_new, f_new
        residual = float(np.max(np.abs(f)))
    return x, residual, iterations


def elevator_saturated_point(
    params: AircraftParameters,
    sweep_ratio: float,
    span_ratio: float,
    V_mps: float = V0_MPS,
    h_m: float = H0_M,
    perturbation: Perturbation = NOMINAL,
    tol: float = 1e-11,
) -> TrimPoint:
    """The closest to level-flight trim with the elevator at a limit.

    Where no trim exists within the actuator limits, this balances lift and thrust (Vdot =
    alphadot = 0) with the elevator at whichever limit leaves the smaller pitch acceleration;
    ``residual`` is that |qdot| (rad/s^2), so the point is not an equilibrium.
    """
    check_shape(sweep_ratio, span_ratio)
    morph = MorphingState.frozen(sweep_ratio, span_ratio)
    guess = _initial_guess(params, morph, V_mps, h_m, perturbation)
    best: TrimPoint | None = None
    for elevator_deg in (params.elevator_min_deg, params.elevator_max_deg):
        elevator = math.radians(elevator_deg)

        def fun(z, elevator=elevator):
            # "+ 0 z[0]" keeps the array complex when Newton differentiates by complex step.
            unknowns = np.array([z[0], elevator + 0.0 * z[0], z[1]])
            return trim_residual(unknowns, params, morph, V_mps, h_m, perturbation)[:2]

        z, residual, iterations = _newton(fun, guess[[0, 2]], tol, 50)
        if residual >= max(tol, 1e-9):
            continue
        qdot = float(
            abs(trim_residual([z[0], elevator, z[1]], params, morph, V_mps, h_m, perturbation)[2])
        )
        point = TrimPoint(
            sweep_ratio,
            span_ratio,
            V_mps,
            h_m,
            float(z[0]),
            elevator,
            float(z[1]),
            qdot,
            iterations,
            False,
        )
        if best is None or qdot < best.residual:
            best = point
    if best is None:
        raise TrimError(
            f"no lift and thrust balance with the elevator at a limit at (lambda, xi) = "
            f"({sweep_ratio:g}, {span_ratio:g})"
        )
    return best


def operating_point(
    params: AircraftParameters,
    sweep_ratio: float,
    span_ratio: float,
    V_mps: float = V0_MPS,
    h_m: float = H0_M,
    perturbation: Perturbation = NOMINAL,
) -> TrimPoint:
    """The design operating point: the trim where it exists within the actuator limits.

    Elsewhere (the band around the curve where eq. 17's alpha and elevator columns are parallel)
    it is :func:`elevator_saturated_point`, with ``converged`` false. The LPV design model is
    linearized about these points, so that it is defined, and bounded, over the whole envelope.
    """
    try:
        return trim(params, sweep_ratio, span_ratio, V_mps, h_m, perturbation)
    except TrimError:
        return elevator_saturated_point(params, sweep_ratio, span_ratio, V_mps, h_m, perturbation)


def _initial_guess(
    params: AircraftParameters, morph: MorphingState, V: float, h: float, perturbation: Perturbation
) -> np.ndarray:
    """Alpha, elevator and throttle from the lift, moment and drag balances at small angles.

    With q = 0 and theta = alpha, trim needs F1 = F2 = F3 = 0: lift = weight, the aero moment
    balances b L + g e, and thrust balances drag. Linear in alpha and the elevator (in degrees).
    """

    lam, xi = morph.sweep_ratio, morph.span_ratio
    bodies = mass_properties(params, morph, perturbation)
    Q = float(dynamic_pressure(V, h)) * (1.0 + perturbation.Q)
    S, cbar = params.wing_area_m2(lam, xi), params.mean_chord_m(lam, xi)
    d = aero.derivatives(lam, xi)
    weight = bodies.m_t * params.gravity_mps2
    cl_req = weight / (Q * S * (1.0 + perturbation.CL))
    cm_req = -(params.body_cg_offset_m * weight + params.gravity_mps2 * bodies.e) / (
        Q * S * cbar * (1.0 + perturbation.CM)
    )
    M = np.array([[d.CL_alpha, d.CL_elevator], [d.CM_alpha, d.CM_elevator]])
    try:
        alpha_deg, elevator_deg = np.linalg.solve(M, [cl_req - d.CL_0, cm_req - d.CM_0])
    except np.linalg.LinAlgError:
        alpha_deg, elevator_deg = 0.0, 0.0
    # Keep the start where the small-angle model holds; Newton does the rest.
    alpha_deg, elevator_deg = np.clip([alpha_deg, elevator_deg], -15.0, 15.0)
    drag = Q * S * (d.CD_0 + d.CD_alpha * alpha_deg) * (1.0 + perturbation.CD)
    return np.array(
        [math.radians(alpha_deg), math.radians(elevator_deg), drag / params.thrust_per_throttle_N]
    )


def _check_limits(point: TrimPoint, params: AircraftParameters) -> None:
    where = f"at (lambda, xi) = ({point.sweep_ratio:g}, {point.span_ratio:g})"
    if not (params.throttle_min_pct <= point.throttle_pct <= params.throttle_max_pct):
        raise TrimError(
            f"no trim {where}: it needs throttle {point.throttle_pct:.3g} %, outside "
            f"[{params.throttle_min_pct:g}, {params.throttle_max_pct:g}] %"
        )
    elevator_deg = math.degrees(point.elevator_rad)
    if not (params.elevator_min_deg <= elevator_deg <= params.elevator_max_deg):
        raise TrimError(
            f"no trim {where}: it needs elevator {elevator_deg:.3g} deg, outside "
            f"[{params.elevator_min_deg:g}, {params.elevator_max_deg:g}] deg"
        )
