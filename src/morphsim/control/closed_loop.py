"""Closed-loop simulation of a sampled control law on the nonlinear aircraft or on the LPV model.

:func:`run_closed_loop` calls the law once per controller period ``dt_s`` and holds its commands
(zero-order hold) over the period, as the co-simulation does:

* ``plant="nonlinear"``: eq. (11) integrated with :func:`morphsim.aircraft.stepper.rk4_held`
  on floats (the aircraft FMU's kernel),
  ``substeps`` RK4 steps per period, starting at the level-flight trim of the schedule's initial
  shape (plus an optional deviation). The morphing state (shape, rates, accelerations) is sampled
  from the schedule at the start of each RK4 substep and held over it.
* ``plant="lpv"``: the deviation model ``x' = A(p(t)) x + B(p(t)) du + d(t)`` with the scheduled TP
  model (the model H-infinity and ISMC are designed on), ``du = u - u_trim(p)``; RK4 with p
  evaluated at the stage times, or ``lpv_method="euler"`` (forward Euler at the substep, the
  discretization the laws use internally). The law sees the measurements
  ``(V0 + dV, alpha_trim(p) + dalpha, dq, alpha_trim(p) + dtheta, h0 + dh)``.
  This is the design model alone: without ``d`` a morph does not move it. The plant
  ``MorphingAircraftLPV`` flies (:mod:`morphsim.aircraft.lpv_plant`) is the same model about the
  moving trim, which adds the morph-induced forcing ``-(dx*/dp) p'`` on the alpha and theta
  rows; give that as ``disturbance`` for the same reading here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from morphsim.aircraft.dynamics import NOMINAL, MorphingState, Perturbation
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.stepper import AircraftStepper, rk4_held, state_fault, state_ok
from morphsim.aircraft.trim import trim
from morphsim.control.data import ControllerData
from morphsim.control.laws import ControlLaw
from morphsim.control.registry import spec_of
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import ComputationError, InputError
from morphsim.numerics import FLOAT
from morphsim.records import value_equality
from morphsim.util import DEG

__all__ = ["ClosedLoopError", "ClosedLoopResult", "Plant", "run_closed_loop"]

Plant = Literal["nonlinear", "lpv"]


class ClosedLoopError(ComputationError):
    """The closed loop failed (non-finite values, a state out of the model's domain, ...)."""


@value_equality
@dataclass(frozen=True)
class ClosedLoopResult:
    """A closed-loop run, sampled at the controller instants ``times = k dt``.

    Attributes
    ----------
    law, plant
        The law's key (:data:`morphsim.control.registry.LAWS`) and the plant kind.
    times
        (n,) s.
    states
        (n, 5) ``[V, alpha, q, theta, h]`` (m/s, rad, rad/s, rad, m); for the LPV plant the
        absolute values rebuilt from the deviations and the scheduled trim.
    controls
        (n, 2) the saturated commands ``[elevator (rad), throttle (%)]`` computed at each time
        and held over the following period (the last one is computed but not applied).
    shapes
        (n, 2) (lambda, xi) from the schedule.
    trim_alpha_rad
        (n,) the scheduled trim alpha (the law's table).
    diagnostics
        The law's per-sample diagnostics stacked: name -> (n, ...) array.
    metrics
        ``max_abs_dV_mps``, ``max_abs_dH_m``, ``max_abs_dalpha_deg`` (against the scheduled
        trim alpha), ``max_abs_dq_degps``, ``final_abs_dV_mps``, ``final_abs_dH_m``,
        ``saturation_time_s`` (any channel), ``elevator_saturation_time_s``,
        ``throttle_saturation_time_s``.
    lpv_states
        (n, 7) deviation states of the LPV plant, None for the nonlinear plant.
    wall_time_s
        Run time of the simulation.
    """

    law: str
    plant: str
    times: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    shapes: np.ndarray
    trim_alpha_rad: np.ndarray
    diagnostics: dict = field(repr=False)
    metrics: dict
    lpv_states: np.ndarray | None = field(default=None, repr=False)
    #: (n, 2) the commanded ``[V_ref (m/s), h_ref (m)]`` at each sample
    references: np.ndarray | None = field(default=None, repr=False)
    wall_time_s: float = 0.0


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise InputError(f"{name} = {v!r} s must be a finite number > 0")
    return v


def _deviation(value, sizes: tuple[int, ...]) -> np.ndarray | None:
    if value is None:
        return None
    d = np.array(value, dtype=float)
    if d.ndim != 1 or d.size not in sizes or not np.all(np.isfinite(d)):
        raise InputError(
            f"initial_deviation {value!r} must be {' or '.join(map(str, sizes))} finite numbers"
        )
    return d


def _disturbance(value) -> Callable[[float], np.ndarray] | None:
    if value is None:
        return None
    if callable(value):
        return value
    d = np.array(value, dtype=float)
    if d.shape != (7,) or not np.all(np.isfinite(d)):
        raise InputError(f"disturbance {value!r} must be 7 finite numbers or a callable t -> (7,)")
    return lambda t: d


def run_closed_loop(
    params: AircraftParameters,
    law: ControlLaw,
    schedule: MorphingSchedule,
    t_end_s: float = 40.0,
    dt_s: float = 0.002,
    plant: Plant = "nonlinear",
    perturbation: Perturbation = NOMINAL,
    substeps: int = 1,
    data: ControllerData | None = None,
    initial_deviation=None,
    disturbance=None,
    lpv_method: Literal["rk4", "euler"] = "rk4",
    commands: Callable[[float], tuple[float, float]] | None = None,
) -> ClosedLoopResult:
    """Simulate ``law`` in closed loop with the morphing ``schedule``.

    Parameters
    ----------
    params
        Aircraft parameters (the nonlinear plant; unused by the LPV plant).
    law
        The control law; it is :meth:`~ControlLaw.reset` first.
    schedule
        Morphing schedule.
    t_end_s, dt_s
        Horizon and controller period, s; ``ceil(t_end_s / dt_s)`` periods are run.
    plant
        ``"nonlinear"`` or ``"lpv"``.
    perturbation
        Model perturbation of the nonlinear plant (eq. 72); the run starts at the perturbed
        trim, while the law keeps its nominal tables. Must be nominal for the LPV plant.
    substeps
        Integration steps per controller period (>= 1).
    data
        Model of the LPV plant; default ``law.data``.
    initial_deviation
        Nonlinear plant: ``[dV, dalpha, dq, dtheta, dh]`` added to the trim. LPV plant: the same,
        or all 7 deviation states.
    disturbance
        LPV plant only: ``d`` added to ``x'``, 7 numbers or a callable ``t -> (7,)``.
    lpv_method
        Integrator of the LPV plant: ``"rk4"`` (default) or ``"euler"``.
    commands
        ``t -> (V_ref (m/s), h_ref (m))``, the commanded airspeed and altitude the law is given
        at each sample (a :class:`morphsim.control.reference.Commands`, say); default the
        design's ``(V0, h0)`` throughout. The metrics measure from the command.

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    ClosedLoopError
        When the law or the plant fails or a value turns non-finite; the message names the time.
    ValueError
        For bad arguments.
    morphsim.aircraft.trim.TrimError
        When the nonlinear plant has no trim at the schedule's initial shape.
    """
    wall = time.perf_counter()
    t_end, dt = _positive("t_end_s", t_end_s), _positive("dt_s", dt_s)
    if not isinstance(substeps, int) or substeps < 1:
        raise InputError(f"substeps = {substeps!r} must be an integer >= 1")
    if plant not in ("nonlinear", "lpv"):
        raise InputError(f"plant = {plant!r} is not 'nonlinear' or 'lpv'")
    if lpv_method not in ("rk4", "euler"):
        raise InputError(f"lpv_method = {lpv_method!r} is not 'rk4' or 'euler'")
    data = data or law.data
    n = math.ceil(t_end / dt - 1e-9)
    times = np.arange(n + 1) * dt
    h = dt / substeps
    V0, h0 = law.data.V0_mps, law.data.h0_m
    law.reset()

    states = np.empty((n + 1, 5))
    controls = np.empty((n + 1, 2))
    shapes = np.empty((n + 1, 2))
    trim_alpha = np.empty(n + 1)
    diagnostics: list[dict] = []
    lpv_states = None
    refs = np.empty((n + 1, 2))
    command = (lambda t: (V0, h0)) if commands is None else commands

    if plant == "nonlinear":
        if disturbance is not None:
            raise InputError("disturbance is an input of the LPV plant only")
        dev = _deviation(initial_deviation, (5,))
        m0 = schedule(0.0)
        x = trim(params, m0.sweep_ratio, m0.span_ratio, V0, h0, perturbation).state
        if dev is not None:
            x = x + dev
        x = x.tolist()
        terms = AircraftStepper(params, x, perturbation).terms  # checked float shape terms, cached

        def advance(t: float, u, morph: MorphingState) -> None:
            nonlocal x
            for m in range(substeps):
                ms = morph if m == 0 else schedule(t + m * h)
                x = rk4_held(FLOAT, terms(ms), x, h, u[0], u[1])
            if not state_ok(x):
                raise InputError(f"the plant left its domain: {state_fault(x)}")

        def measure(t: float, morph: MorphingState):
            return x
    else:
        if perturbation != NOMINAL:
            raise InputError("the LPV plant has no perturbation model; use plant='nonlinear'")
        dev = _deviation(initial_deviation, (5, 7))
        dist = _disturbance(disturbance)
        z = np.zeros(7)
        if dev is not None:
            z[: dev.size] = dev
        lpv_states = np.empty((n + 1, 7))

        def rhs(t: float, y: np.ndarray, du: np.ndarray) -> np.ndarray:
            m = schedule(t)
            A, B, _ = data.scheduled(m.sweep_ratio, m.span_ratio)
            out = A @ y + B @ du
            return out if dist is None else out + dist(t)

        def advance(t: float, u, morph: MorphingState) -> None:
            nonlocal z
            _, de, dT = data.trim(morph.sweep_ratio, morph.span_ratio)
            du = np.array(u) - np.array([de, dT])
            for m in range(substeps):
                ts = t + m * h
                if lpv_method == "euler":
                    z = z + h * rhs(ts, z, du)
                    continue
                k1 = rhs(ts, z, du)
                k2 = rhs(ts + 0.5 * h, z + 0.5 * h * k1, du)
                k3 = rhs(ts + 0.5 * h, z + 0.5 * h * k2, du)
                k4 = rhs(ts + h, z + h * k3, du)
                z = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

        def measure(t: float, morph: MorphingState) -> np.ndarray:
            a = data.trim(morph.sweep_ratio, morph.span_ratio)[0]
            return np.array([V0 + z[0], a + z[1], z[2], a + z[3], h0 + z[4]])

    for k in range(n + 1):
        t = float(times[k])
        try:
            morph = schedule(t)
            y = measure(t, morph)
            refs[k] = V_ref, h_ref = command(t)
            sample = law.evaluate(t, dt, y, morph.sweep_ratio, morph.span_ratio, V_ref, h_ref)
            law.commit(sample)
            u = (sample.elevator_rad, sample.throttle_pct)
            if k < n:
                advance(t, u, morph)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            name = spec_of(law).display_name
            raise ClosedLoopError(
                f"{name} closed loop ({plant} plant) failed at t = {t:.6g} s: {exc}"
            ) from exc
        states[k] = y
        controls[k] = u
        shapes[k] = morph.sweep_ratio, morph.span_ratio
        trim_alpha[k] = law.schedule(morph.sweep_ratio, morph.span_ratio).alpha_trim
        diagnostics.append(sample.diagnostics)
        if lpv_states is not None:
            lpv_states[k] = z
    if lpv_states is not None and not np.all(np.isfinite(z)):
        name = spec_of(law).display_name
        raise ClosedLoopError(f"{name} closed loop (lpv plant): non-finite state at t_end")

    diag_arrays = {key: np.array([d[key] for d in diagnostics]) for key in diagnostics[0]}
    sat = diag_arrays["saturated"][:-1]  # the last command is not applied
    metrics = {
        "max_abs_dV_mps": float(np.max(np.abs(states[:, 0] - refs[:, 0]))),
        "max_abs_dH_m": float(np.max(np.abs(states[:, 4] - refs[:, 1]))),
        "max_abs_dalpha_deg": float(np.max(np.abs(states[:, 1] - trim_alpha)) / DEG),
        "max_abs_dq_degps": float(np.max(np.abs(states[:, 2])) / DEG),
        "final_abs_dV_mps": float(abs(states[-1, 0] - refs[-1, 0])),
        "final_abs_dH_m": float(abs(states[-1, 4] - refs[-1, 1])),
        "saturation_time_s": float(np.count_nonzero(sat.any(axis=1)) * dt),
        "elevator_saturation_time_s": float(np.count_nonzero(sat[:, 0]) * dt),
        "throttle_saturation_time_s": float(np.count_nonzero(sat[:, 1]) * dt),
    }
    return ClosedLoopResult(
        law=spec_of(law).key,
        plant=plant,
        times=times,
        states=states,
        controls=controls,
        shapes=shapes,
        trim_alpha_rad=trim_alpha,
        diagnostics=diag_arrays,
        metrics=metrics,
        lpv_states=lpv_states,
        references=refs,
        wall_time_s=time.perf_counter() - wall,
    )
