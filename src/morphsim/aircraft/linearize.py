"""Jacobian linearization about trim: the 7-state LPV model of eqs. (18)-(19).

``x = [dV, dalpha, dq, dtheta, dh, int e_V, int e_h]`` and ``u = [delta_e, delta_T]``, in SI units
with every angle in radians (states and the elevator) and the throttle in %, the convention of the
paper's (A.1)-(A.2). The first five rows are complex-step derivatives of the nonlinear model
(exact to rounding); rows 6-7 are the integrators of the speed and altitude errors,
``d/dt int e_V = dV`` and ``d/dt int e_h = dh``, which hold exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphsim.aircraft.differentiation import complex_step_jacobian
from morphsim.aircraft.dynamics import NOMINAL, Perturbation, state_derivative
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.trim import H0_M, V0_MPS, TrimPoint, trim

STATE = ("dV", "dalpha", "dq", "dtheta", "dh", "int_eV", "int_eh")
INPUT = ("elevator", "throttle")
UNITS = {
    "dV": "m/s",
    "dalpha": "rad",
    "dq": "rad/s",
    "dtheta": "rad",
    "dh": "m",
    "int_eV": "m",
    "int_eh": "m s",
    "elevator": "rad",
    "throttle": "%",
    "time": "s",
}


@dataclass(frozen=True)
class LinearModel:
    """xdot = A x + B u about ``trim_point``."""

    A: np.ndarray
    B: np.ndarray
    trim_point: TrimPoint
    state: tuple[str, ...] = STATE
    input: tuple[str, ...] = INPUT

    def to_json(self) -> dict:
        return {
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "state": list(self.state),
            "input": list(self.input),
            "units": dict(UNITS),
            "trim": self.trim_point.summary(),
        }


def nonlinear_jacobians(
    point: TrimPoint, params: AircraftParameters, perturbation: Perturbation = NOMINAL
) -> tuple[np.ndarray, np.ndarray]:
    """5x5 and 5x2 Jacobians of the nonlinear state derivative at a trim, by complex step."""
    x0 = point.state
    u0 = np.array([point.elevator_rad, point.throttle_pct])
    morph = point.morphing

    def f(x, u):
        return state_derivative(x, u[0], u[1], params, morph, perturbation)

    A = complex_step_jacobian(lambda x: f(x, u0), x0)
    B = complex_step_jacobian(lambda u: f(x0, u), u0)
    return A, B


def augment(A5: np.ndarray, B5: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Append the speed- and altitude-error integrators (rows 6-7 of eq. 19)."""
    A = np.zeros((7, 7))
    A[:5, :5] = A5
    A[5, 0] = 1.0
    A[6, 4] = 1.0
    B = np.zeros((7, 2))
    B[:5, :] = B5
    return A, B


def linearize(
    params: AircraftParameters,
    sweep_ratio: float,
    span_ratio: float,
    V_mps: float = V0_MPS,
    h_m: float = H0_M,
    perturbation: Perturbation = NOMINAL,
) -> LinearModel:
    """The LPV model (A, B)(lambda, xi) of eq. (18) about the level-flight trim."""
    point = trim(params, sweep_ratio, span_ratio, V_mps, h_m, perturbation)
    A, B = augment(*nonlinear_jacobians(point, params, perturbation))
    return LinearModel(A=A, B=B, trim_point=point)
