"""Time-domain simulation of the nonlinear model and of its linearization.

Pure numpy/scipy and no FMI. :func:`rk4_step` lives in the numpy-only
:mod:`morphsim.aircraft.stepper`, which the FMUs carry; it is re-exported here.

* :func:`rk4_step` and :func:`simulate` integrate eq. (11), ``xdot = E^-1 (F + W)``, with the
  classic fourth-order Runge-Kutta method on a fixed step.
* :func:`linear_response` propagates an LTI model ``xdot = A x + B u`` exactly (zero-order hold
  of a constant input, matrix exponential).
* :func:`open_loop_check` compares the two about a trim, the check behind the paper's claim that
  "the response curves of the LPV model and nonlinear model essentially coincide" in open loop
  (Section III.B).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from morphsim.aircraft.dynamics import (
    NOMINAL,
    MorphingState,
    MorphingTerms,
    Perturbation,
    state_derivative,
)
from morphsim.aircraft.linearize import linearize
from morphsim.aircraft.parameters import AircraftParameters, check_shape
from morphsim.aircraft.stepper import rk4, rk4_step  # noqa: F401 (rk4_step: re-exported)
from morphsim.aircraft.trim import TrimPoint
from morphsim.errors import InputError
from morphsim.records import value_equality

__all__ = [
    "MorphingSignal",
    "OpenLoopCheck",
    "Signal",
    "SimulationResult",
    "linear_response",
    "open_loop_check",
    "simulate",
]

Signal = float | Callable[[float], float]
MorphingSignal = MorphingState | Callable[[float], MorphingState]


@value_equality
@dataclass(frozen=True)
class SimulationResult:
    """A sampled trajectory: ``times`` (n,) in s and ``states`` (n, n_x).

    For the nonlinear model the columns are ``[V, alpha, q, theta, h]`` (m/s, rad, rad/s, rad, m).
    """

    times: np.ndarray
    states: np.ndarray


def _check_positive(name: str, value: float, upper: float = math.inf) -> float:
    """``value`` as a float, or ``ValueError`` naming it unless it is finite and in (0, upper]."""
    v = float(value)
    if not (math.isfinite(v) and 0.0 < v <= upper):
        raise InputError(f"{name} = {v!r} s must be a finite number in (0, {upper:g}] s")
    return v


def _time_grid(t_end_s: float, dt_s: float) -> np.ndarray:
    """Sample times 0, dt, 2 dt, ..., ending exactly at ``t_end_s``.

    The last step is shortened when ``t_end_s`` is not a multiple of ``dt_s``; a remainder below
    1e-9 of a step is treated as rounding, so that 10 s / 0.01 s gives 1001 samples, not 1002.
    """
    t_end = _check_positive("t_end_s", t_end_s)
    dt = _check_positive("dt_s", dt_s, t_end)
    n = math.ceil(t_end / dt - 1e-9)
    times = np.arange(n + 1) * dt
    times[-1] = t_end
    return times


def _check_state(x0, size: int) -> np.ndarray:
    x = np.array(x0, dtype=float)
    if x.shape != (size,) or not np.all(np.isfinite(x)):
        raise InputError(f"initial state {x0!r} must be {size} finite numbers")
    return x


def _signal(name: str, value: Signal) -> Callable[[float], float]:
    """A callable of t for a float or a callable; a float must be finite."""
    if callable(value):
        return value
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} = {v!r} must be finite")
    return lambda t: v


def _morphing(value: MorphingSignal) -> Callable[[float], MorphingState]:
    if isinstance(value, MorphingState):
        check_shape(value.sweep_ratio, value.span_ratio)
        return lambda t: value
    if callable(value):
        return value
    raise TypeError(f"morphing must be a MorphingState or a callable t -> MorphingState: {value!r}")


def simulate(
    params: AircraftParameters,
    x0,
    t_end_s: float,
    dt_s: float,
    elevator_rad: Signal,
    throttle_pct: Signal,
    morphing: MorphingSignal,
    perturbation: Perturbation = NOMINAL,
    form: MorphingTerms = "derived",
) -> SimulationResult:
    """Integrate the nonlinear model from ``x0`` over [0, ``t_end_s``] with fixed-step RK4.

    Parameters
    ----------
    params
        Aircraft parameters.
    x0
        Initial state ``[V, alpha, q, theta, h]``.
    t_end_s, dt_s
        Final time and step, s; both finite and > 0 with ``dt_s <= t_end_s``. The last step is
        shortened if ``t_end_s`` is not a multiple of ``dt_s``.
    elevator_rad, throttle_pct
        Controls: constants, or callables of t (s) evaluated at the RK4 stage times.
    morphing
        A :class:`MorphingState`, or a callable t -> :class:`MorphingState` evaluated at the RK4
        stage times (t, t + dt/2, t + dt), so a smooth profile keeps fourth-order accuracy.
        Every sampled shape is checked against the envelope.
    perturbation, form
        Passed to :func:`dynamics.state_derivative`.

    Returns
    -------
    SimulationResult
        ``times`` (n,) and ``states`` (n, 5).

    Raises
    ------
    ValueError
        For bad times or initial state (non-finite, or V <= 0), a shape outside the envelope, or a
        state that leaves the model's domain (non-finite, or an altitude outside the ISA range);
        the message then gives t.
    """
    times = _time_grid(t_end_s, dt_s)
    x = _check_state(x0, 5)
    if not x[0] > 0.0:  # E is singular at V = 0 (row 2 of eq. 12 is divided by V)
        raise InputError(f"initial airspeed V = {float(x[0])!r} m/s must be > 0")
    elevator = _signal("elevator_rad", elevator_rad)
    throttle = _signal("throttle_pct", throttle_pct)
    shape_at = _morphing(morphing)

    def f(t, y):
        morph = shape_at(t)
        check_shape(morph.sweep_ratio, morph.span_ratio)
        return state_derivative(y, elevator(t), throttle(t), params, morph, perturbation, form)

    states = np.empty((times.size, 5))
    states[0] = x
    for i in range(times.size - 1):
        t, dt = times[i], times[i + 1] - times[i]
        try:
            x = rk4(f, t, x, dt)
        except ValueError as exc:
            raise InputError(f"simulation failed in the step from t = {t:g} s: {exc}") from exc
        states[i + 1] = x
    return SimulationResult(times=times, states=states)


def _zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization: ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    Md = expm(M * dt)
    return Md[:n, :n], Md[:n, n:]


def linear_response(A, B, x0, t_end_s: float, dt_s: float, u=None) -> SimulationResult:
    """Response of ``xdot = A x + B u`` to a constant input ``u`` (default zero) from ``x0``.

    Exact at the samples (matrix exponential of the augmented system), so the only error against
    the nonlinear model is the linearization's.

    Parameters
    ----------
    A, B
        (n, n) and (n, m) matrices.
    x0
        Initial state (n,).
    t_end_s, dt_s
        Final time and sample step, s, as in :func:`simulate`.
    u
        Constant input deviation (m,); zero if None.

    Returns
    -------
    SimulationResult
        ``times`` (k,) and ``states`` (k, n).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    if A.shape != (n, n) or B.ndim != 2 or B.shape[0] != n:
        raise InputError(f"A {A.shape} must be square and B {B.shape} must have {n} rows")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise InputError("A and B must be finite")
    times = _time_grid(t_end_s, dt_s)
    x = _check_state(x0, n)
    u = np.zeros(B.shape[1]) if u is None else _check_state(u, B.shape[1])
    dt = times[1] - times[0]
    Ad, Bd = _zoh(A, B, dt)
    drive = Bd @ u
    states = np.empty((times.size, n))
    states[0] = x
    for i in range(1, times.size):
        step = times[i] - times[i - 1]
        if abs(step - dt) > 1e-12 * dt:  # the shortened last step
            Ad_last, Bd_last = _zoh(A, B, step)
            x = Ad_last @ x + Bd_last @ u
        else:
            x = Ad @ x + drive
        states[i] = x
    return SimulationResult(times=times, states=states)


@value_equality
@dataclass(frozen=True)
class OpenLoopCheck:
    """Nonlinear against linear open-loop response about a trim.

    ``nonlinear`` and ``linear`` are deviations from the trim state ``[dV, dalpha, dq, dtheta,
    dh]`` (m/s, rad, rad/s, rad, m) at ``times``; ``max_abs_error`` and ``max_abs_deviation`` are
    per-state maxima over the horizon of ``|nonlinear - linear|`` and ``|nonlinear|``.
    """

    trim_point: TrimPoint
    times: np.ndarray
    nonlinear: np.ndarray
    linear: np.ndarray
    max_abs_error: np.ndarray
    max_abs_deviation: np.ndarray

    @property
    def relative_error(self) -> np.ndarray:
        """``max_abs_error / max_abs_deviation`` per state (inf where a state never moved)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(
                self.max_abs_deviation > 0.0,
                self.max_abs_error / self.max_abs_deviation,
                np.where(self.max_abs_error > 0.0, np.inf, 0.0),
            )


def open_loop_check(
    params: AircraftParameters,
    sweep_ratio: float,
    span_ratio: float,
    initial_deviation,
    horizon_s: float,
    dt_s: float = 0.01,
) -> OpenLoopCheck:
    """Open-loop response of the nonlinear model and of the LPV model from the same deviation.

    Trims level flight at (lambda, xi) (V0, h0 of the paper), starts the nonlinear model at trim +
    ``initial_deviation`` with the trim controls held and the shape frozen, and propagates the
    5-state linearization (top-left block of eq. 19) from the same deviation with zero input.

    Established bounds (calibrated parameters, deviation dV = 1 m/s and dalpha = 0.5 deg,
    dt = 0.01 s; ``tests/test_simulate.py`` asserts them with some margin). Max error over the
    horizon as a fraction of the max deviation, per state [V, alpha, q, theta, h]:

    * Stable shapes, 10 s: below 2 % at (0, 0) and (0, 0.8), below 4 % at (0.5, 0.4); in absolute
      terms below 0.001 m/s, 0.02 deg, 0.31 deg/s, 0.02 deg and 0.07 m.
    * Unstable shapes (lambda > ~0.76 at xi = 0, where C_L_alpha < 0 and the short period diverges
      at up to +0.91 1/s at (1, 0)), 1 s: 5 % at (0.9, 0) and 6 % at (1, 0), while the alpha
      deviation doubles; over 2 s about 10 %, and beyond that the nonlinearity grows with the
      amplitude and the comparison loses its meaning.

    The error is the linearization's: it is quadratic in the deviation (halve it and the error
    drops 4x, the relative error 2x). It is largest where the short period is lightly damped or
    fast, since the amplitude-dependent frequency shift then accumulates as a phase error: about
    30 % over 10 s at (0.75, 0) (damping 0.05 1/s) and 18 % over 1 s at (1, 0.4) (28 rad/s,
    unstable); a ten times smaller deviation cuts both ten-fold. At (1, 0.8) the short period
    is at ~70 rad/s, so dt = 0.01 s adds RK4 phase error of its own; use dt <= 0.002 s there.

    Parameters
    ----------
    params
        Aircraft parameters.
    sweep_ratio, span_ratio
        Frozen shape (lambda, xi), inside the envelope.
    initial_deviation
        Deviation ``[dV, dalpha, dq, dtheta, dh]`` from trim (m/s, rad, rad/s, rad, m).
    horizon_s, dt_s
        Horizon and step, s.

    Returns
    -------
    OpenLoopCheck
    """
    model = linearize(params, sweep_ratio, span_ratio)
    point = model.trim_point
    dx0 = _check_state(initial_deviation, 5)
    x_trim = point.state
    nonlinear = simulate(
        params,
        x_trim + dx0,
        horizon_s,
        dt_s,
        point.elevator_rad,
        point.throttle_pct,
        point.morphing,
    )
    linear = linear_response(model.A[:5, :5], model.B[:5], dx0, horizon_s, dt_s)
    deviation = nonlinear.states - x_trim
    return OpenLoopCheck(
        trim_point=point,
        times=nonlinear.times,
        nonlinear=deviation,
        linear=linear.states,
        max_abs_error=np.max(np.abs(deviation - linear.states), axis=0),
        max_abs_deviation=np.max(np.abs(deviation), axis=0),
    )
