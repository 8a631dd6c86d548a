"""Jacobian linearization about trim: the 7-state LPV model of eqs. (18)-(19).

``x = [dV, dalpha, dq, dtheta, dh, int e_V, int e_h]`` and ``u = [delta_e, delta_T]``, in SI units
with every angle in radians (states and the elevator) and the throttle in %, the convention of the
paper's (A.1)-(A.2). The first five rows are complex-step derivatives of the nonlinear model
(exact to rounding); rows 6-7 are the integrators of the speed and altitude errors,
``d/dt int e_V = dV`` and ``d/dt int e_h = dh``, which hold exactly.

The output ``y = C x + D u`` is what the control laws measure: the five aircraft states (the FMU
outputs ``V_mps`` ... ``h_m``, here as deviations from trim and in radians), ``C = [I_5 0]``,
``D = 0``. The error integrals are the laws' own states, not measurements. This is not the
performance output of eq. (21), ``z = [int e_V, int e_h]``, that the H-infinity synthesis
weighs (:data:`morphsim.design.model.C_OUTPUT`).

:meth:`LinearModel.to_control` converts to a python-control system, an optional dependency
(``pip install morphsim[control]``) imported only there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from morphsim.aircraft.differentiation import complex_step_jacobian
from morphsim.aircraft.dynamics import NOMINAL, Perturbation, state_derivative
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.trim import H0_M, V0_MPS, TrimPoint, trim
from morphsim.errors import InputError
from morphsim.records import value_equality

if TYPE_CHECKING:
    import control

__all__ = [
    "CONTROL_MIN_VERSION",
    "INPUT",
    "OUTPUT",
    "SIGNALS",
    "STATE",
    "UNITS",
    "LinearModel",
    "augment",
    "grid_perturbation_parts",
    "linearize",
    "measurement_matrices",
    "nonlinear_jacobians",
    "perturbation_parts",
]

STATE = ("dV", "dalpha", "dq", "dtheta", "dh", "int_eV", "int_eh")
INPUT = ("elevator", "throttle")
#: Measured outputs: the first five states (deviations from trim).
OUTPUT = STATE[:5]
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
#: Signal names given to python-control: unit-suffixed, as the FMU variables are, since a
#: python-control system carries names but no units.
SIGNALS = {
    "dV": "dV_mps",
    "dalpha": "dalpha_rad",
    "dq": "dq_radps",
    "dtheta": "dtheta_rad",
    "dh": "dh_m",
    "int_eV": "int_eV_m",
    "int_eh": "int_eh_m_s",
    "elevator": "elevator_rad",
    "throttle": "throttle_pct",
}
#: The python-control release the conversion needs (the ``control`` extra).
CONTROL_MIN_VERSION = (0, 10)


def measurement_matrices() -> tuple[np.ndarray, np.ndarray]:
    """``C = [I_5 0]`` (5x7) and ``D = 0`` (5x2) of the measured output; fresh arrays."""
    return np.eye(len(OUTPUT), len(STATE)), np.zeros((len(OUTPUT), len(INPUT)))


@value_equality
@dataclass(frozen=True)
class LinearModel:
    """``xdot = A x + B u``, ``y = C x + D u`` about ``trim_point``, in deviations from trim.

    ============  ========  ======================================================
    state         unit      meaning
    ============  ========  ======================================================
    ``dV``        m/s       true airspeed
    ``dalpha``    rad       angle of attack
    ``dq``        rad/s     pitch rate
    ``dtheta``    rad       pitch angle
    ``dh``        m         altitude
    ``int_eV``    m         integral of the speed error ``V - V_ref``
    ``int_eh``    m s       integral of the altitude error ``h - h_ref``
    ============  ========  ======================================================

    Inputs ``elevator`` (rad) and ``throttle`` (%); outputs the measured states ``dV`` ...
    ``dh``, in the state's units (:data:`UNITS`).

    Attributes
    ----------
    A, B
        State and input matrices, (7, 7) and (7, 2), of eqs. (18)-(19).
    trim_point
        The operating point the deviations are taken from.
    C, D
        Output matrices of the measurements, (5, 7) ``[I_5 0]`` and (5, 2) zeros.
    state, input, output
        Names of the states, inputs and outputs, in the order of the matrices.
    """

    A: np.ndarray
    B: np.ndarray
    trim_point: TrimPoint
    state: tuple[str, ...] = STATE
    input: tuple[str, ...] = INPUT
    C: np.ndarray = field(default_factory=lambda: measurement_matrices()[0])
    D: np.ndarray = field(default_factory=lambda: measurement_matrices()[1])
    output: tuple[str, ...] = OUTPUT

    def to_json(self) -> dict:
        return {
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
            "D": self.D.tolist(),
            "state": list(self.state),
            "input": list(self.input),
            "output": list(self.output),
            "units": dict(UNITS),
            "trim": self.trim_point.summary(),
        }

    def to_control(self, name: str = "aircraft") -> control.StateSpace:
        """The model as a python-control state-space system, ``control.ss(A, B, C, D)``.

        Parameters
        ----------
        name
            The system's name in python-control (for ``interconnect``).

        Returns
        -------
        control.StateSpace
            With the states, inputs and outputs named by :data:`SIGNALS` (unit-suffixed, e.g.
            ``dq_radps``, ``throttle_pct``), in the order of the matrices.

        Raises
        ------
        ImportError
            If python-control >= 0.10 is not installed (the ``control`` extra).
        """
        try:
            import control
        except ImportError as exc:
            raise ImportError(
                "LinearModel.to_control needs python-control >= 0.10, which is not installed: "
                "pip install morphsim[control]"
            ) from exc
        version = tuple(int(p) for p in control.__version__.split(".")[:2] if p.isdigit())
        if version < CONTROL_MIN_VERSION:
            raise ImportError(
                f"LinearModel.to_control needs python-control >= 0.10; control.__version__ = "
                f"{control.__version__!r} is installed: pip install morphsim[control]"
            )
        return control.ss(
            self.A,
            self.B,
            self.C,
            self.D,
            name=name,
            states=[SIGNALS[s] for s in self.state],
            inputs=[SIGNALS[u] for u in self.input],
            outputs=[SIGNALS[y] for y in self.output],
        )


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


def perturbation_parts(
    point: TrimPoint, params: AircraftParameters
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The drag, lift, moment and thrust parts of the 5-state Jacobians and of the state
    derivative at an operating point: ``(A_parts (4, 5, 5), B_parts (4, 5, 2), f_parts (4, 5))``,
    what the perturbations of eq. (72) scale
    (:func:`morphsim.aircraft.lpv_plant.perturbation_weights` has the derivation).

    ``x' = E^-1 (F + W)`` is affine in each of D, L and M, which the perturbations scale by
    ``(1 + Delta C_i)(1 + Delta Q)``, and a mass perturbation scales E, the weight and every
    inertial load alike, so that it divides the aerodynamic and thrust parts by ``1 + Delta m``
    and leaves the rest. Each part is therefore a difference of two linearizations of the
    perturbed model at the same point: ``Delta C_D = 1`` against nominal gives the drag part,
    and so on; ``Delta m = 1`` halves the aerodynamic and thrust parts, which gives the thrust
    part. Complex-step Jacobians make these differences exact to rounding.
    """
    x0 = point.state
    u0 = np.array([point.elevator_rad, point.throttle_pct])

    def at(perturbation: Perturbation):
        A, B = nonlinear_jacobians(point, params, perturbation)
        f = state_derivative(x0, u0[0], u0[1], params, point.morphing, perturbation)
        return np.concatenate([A, B, f[:, None]], axis=1)

    nominal = at(NOMINAL)
    drag, lift, moment = (at(Perturbation(**{name: 1.0})) - nominal for name in ("CD", "CL", "CM"))
    # Delta m = 1: (aero + thrust) / 2 instead of aero + thrust.
    thrust = -2.0 * (at(Perturbation(mass=1.0)) - nominal) - drag - lift - moment
    parts = np.stack([drag, lift, moment, thrust])
    return parts[:, :, :5], parts[:, :, 5:7], parts[:, :, 7]


def grid_perturbation_parts(
    params: AircraftParameters, sweep_grid, span_grid, trim_alpha_rad=None
) -> dict[str, np.ndarray]:
    """:func:`perturbation_parts` at the operating point of every node of a design grid:
    ``{"sweep_grid", "span_grid", "A_parts" (n1, n2, 4, 5, 5), "B_parts", "f_parts"}``, what
    :class:`morphsim.aircraft.lpv_plant.LPVPlantData` perturbs the LPV model with.

    ``trim_alpha_rad`` (n1, n2), the design's trim table, if given, is checked against the
    operating points found here, so that parts are never put beside a design made from other
    aircraft parameters (``ValueError`` naming the node).
    """
    from morphsim.aircraft.trim import operating_point

    lam, xi = np.asarray(sweep_grid, float), np.asarray(span_grid, float)
    A = np.empty((lam.size, xi.size, 4, 5, 5))
    B = np.empty((lam.size, xi.size, 4, 5, 2))
    f = np.empty((lam.size, xi.size, 4, 5))
    for i, l_ in enumerate(lam):
        for j, x_ in enumerate(xi):
            point = operating_point(params, float(l_), float(x_))
            if trim_alpha_rad is not None and abs(point.alpha_rad - trim_alpha_rad[i, j]) > 1e-9:
                raise InputError(
                    f"the design's trim alpha at (lambda, xi) = ({l_:g}, {x_:g}) is "
                    f"{trim_alpha_rad[i, j]!r} rad, these parameters give {point.alpha_rad!r}: "
                    "the design was made from other aircraft parameters"
                )
            A[i, j], B[i, j], f[i, j] = perturbation_parts(point, params)
    return {"sweep_grid": lam, "span_grid": xi, "A_parts": A, "B_parts": B, "f_parts": f}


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
    """The LPV model (A, B)(lambda, xi) of eq. (18) about the level-flight trim, with the
    measured output ``C = [I_5 0]``, ``D = 0`` (:class:`LinearModel`)."""
    point = trim(params, sweep_ratio, span_ratio, V_mps, h_m, perturbation)
    A, B = augment(*nonlinear_jacobians(point, params, perturbation))
    return LinearModel(A=A, B=B, trim_point=point)
