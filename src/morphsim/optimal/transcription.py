"""The nonlinear plant as the aircraft FMU steps it, as CasADi functions.

The FMU (:class:`morphsim.aircraft.stepper.AircraftStepper`) advances a communication step of
``h`` seconds from ``t_k = t0 + k h`` with its controls held and the shape the schedule gives
at ``t_k``: ``n = ceil(h / max_substep_s)`` RK4 sub-steps of the
:func:`~morphsim.aircraft.dynamics.derivative` kernel, the first with that shape's terms and
the others with its Taylor extrapolation (:func:`~morphsim.aircraft.stepper.extrapolate`). The
shape is a function of time alone, so its terms (:class:`~morphsim.aircraft.dynamics.ShapeTerms`)
are numbers computed here with the float kernels, once per sub-step; only the state and the
controls are symbols. :func:`substep_function` is one RK4 sub-step over the CasADi namespace,
with the terms as a parameter vector, and :func:`trajectory_function` chains it over any number
of sub-steps (``mapaccum``: one expression, however long the run).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

from morphsim.aircraft.aerodynamics import AeroDerivatives
from morphsim.aircraft.dynamics import NOMINAL, MorphingTerms, Perturbation, ShapeTerms, shape_terms
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.stepper import extrapolate, rk4_held, substeps
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import InputError
from morphsim.numerics import FLOAT
from morphsim.optimal.symbolic import CASADI

__all__ = [
    "N_TERMS",
    "flatten_terms",
    "held_controls",
    "plant_terms",
    "step_jacobians",
    "substep_function",
    "terms_of",
    "trajectory_function",
]

_SCALARS = tuple(f for f in ShapeTerms._fields if f != "aero")
#: Numbers in one sub-step's terms vector: the ShapeTerms scalars, then the eq. (17) ones.
N_TERMS = len(_SCALARS) + len(AeroDerivatives._fields)


def flatten_terms(terms: ShapeTerms) -> list[float]:
    """``terms`` as :data:`N_TERMS` floats: the scalars in field order, then ``aero``'s."""
    return [float(getattr(terms, f)) for f in _SCALARS] + [float(v) for v in terms.aero]


def terms_of(w) -> ShapeTerms:
    """The :class:`ShapeTerms` whose :func:`flatten_terms` is ``w`` (numbers or symbols)."""
    values = dict(zip(_SCALARS, (w[i] for i in range(len(_SCALARS))), strict=True))
    aero = AeroDerivatives(*(w[len(_SCALARS) + i] for i in range(len(AeroDerivatives._fields))))
    return ShapeTerms(aero=aero, **values)


def substep_function(dt_s: float) -> ca.Function:
    """``x_next = f(x, u, w)``: one RK4 sub-step of ``dt_s`` seconds of the model kernel.

    ``x`` is ``[V (m/s), alpha (rad), q (rad/s), theta (rad), h (m)]``, ``u`` the held controls
    ``[elevator (rad), throttle (%)]`` and ``w`` the sub-step's :func:`flatten_terms`.
    """
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise InputError(f"sub-step dt_s = {dt_s!r} s must be a finite number > 0")
    x, u, w = ca.SX.sym("x", 5), ca.SX.sym("u", 2), ca.SX.sym("w", N_TERMS)
    step = rk4_held(CASADI, terms_of(w), [x[i] for i in range(5)], dt_s, u[0], u[1])
    return ca.Function("substep", [x, u, w], [ca.vertcat(*step)], ["x", "u", "w"], ["x_next"])


def trajectory_function(dt_s: float, n_substeps: int) -> ca.Function:
    """``X = F(x0, U, W)``: ``n_substeps`` chained :func:`substep_function` steps. ``U`` is
    2 x n (the controls of each sub-step), ``W`` is :data:`N_TERMS` x n, and column k of ``X``
    (5 x n) is the state after sub-step k."""
    if not (isinstance(n_substeps, int) and n_substeps >= 1):
        raise InputError(f"n_substeps = {n_substeps!r} must be a whole number >= 1")
    return substep_function(dt_s).mapaccum("trajectory", n_substeps)


def plant_terms(
    params: AircraftParameters,
    schedule: MorphingSchedule,
    t0_s: float,
    step_s: float,
    n_steps: int,
    perturbation: Perturbation = NOMINAL,
    max_substep_s: float = 0.002,
    form: MorphingTerms = "derived",
) -> tuple[np.ndarray, float, int]:
    """The shape terms of every sub-step of ``n_steps`` communication steps from ``t0_s``.

    Returns ``(W, dt_s, n)``: ``W`` is :data:`N_TERMS` x ``n_steps * n`` (the sub-steps in
    order), ``dt_s`` the sub-step and ``n`` the sub-steps per communication step, split and
    sampled as :class:`~morphsim.aircraft.stepper.AircraftStepper` does: the shape at
    ``t_k = t0_s + k step_s`` (the master's times), extrapolated within the step.
    """
    n, dt = substeps(float(step_s), max_substep_s)
    columns: list[list[float]] = []
    cache: dict[tuple, list[float]] = {}  # level flight repeats one shape
    for k in range(n_steps):
        morph = schedule(t0_s + k * step_s)
        for j in range(n):
            at = morph if j == 0 else extrapolate(morph, j * dt)
            if at not in cache:
                cache[at] = flatten_terms(shape_terms(params, at, perturbation, form, FLOAT))
            columns.append(cache[at])
    return np.array(columns, dtype=float).T, dt, n


def held_controls(controls: Sequence[Sequence[float]], n: int) -> np.ndarray:
    """Controls held over each communication step, repeated for its ``n`` sub-steps: 2 x
    (len(controls) n) from one ``(elevator_rad, throttle_pct)`` pair per step."""
    u = np.asarray(controls, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2:
        raise InputError(f"controls must be (elevator_rad, throttle_pct) pairs; shape {u.shape}")
    return np.repeat(u, n, axis=0).T


def step_jacobians(
    dt_s: float, n_substeps: int, x: np.ndarray, u: np.ndarray, W: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Gamma)``: the Jacobians (n, 5, 5) and (n, 5, 2) of n communication steps of
    ``n_substeps`` RK4 sub-steps each, about the states ``x`` (n, 5) at their starts and the
    held controls ``u`` (n, 2); ``W`` is :func:`plant_terms`' (N_TERMS x n n_substeps)."""
    n = len(x)
    f = substep_function(dt_s).mapaccum("step", n_substeps)
    xs, us, ws = ca.SX.sym("x", 5), ca.SX.sym("u", 2), ca.SX.sym("w", N_TERMS, n_substeps)
    end = f(xs, ca.repmat(us, 1, n_substeps), ws)[:, -1]
    jac = ca.Function("step_jacobians", [xs, us, ws], [ca.jacobian(end, xs), ca.jacobian(end, us)])
    J_x, J_u = jac.map(n)(np.asarray(x).T, np.asarray(u).T, W)  # blocks side by side
    Phi = np.asarray(J_x).reshape(5, n, 5).transpose(1, 0, 2)
    Gamma = np.asarray(J_u).reshape(5, n, 2).transpose(1, 0, 2)
    return Phi, Gamma
