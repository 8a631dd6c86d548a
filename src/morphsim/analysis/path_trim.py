"""Does the (perturbed) aircraft have a trim within its actuator limits along a morph?

A controller can hold V and h only where a steady level-flight trim exists with the elevator
and the throttle inside their limits. Eq. (17)'s aerodynamics have a curve across the envelope
where ``C_L_alpha C_M_de = C_L_de C_M_alpha`` (docs/aircraft_model.md): there the trim equations
are singular, and near it the trim elevator grows without bound unless the right-hand side
happens to vanish. The nominal model is close to that coincidence where the paper's morph
crosses the curve; a perturbation breaks it. :func:`trim_along_schedule` measures, for one
perturbation, how long the morph spends at shapes without such a trim: the time in which no
controller, however designed, can keep the deviations at zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from morphsim.aircraft.dynamics import NOMINAL, Perturbation
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.trim import TrimError, trim
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import InputError
from morphsim.records import value_equality

__all__ = ["MAX_TRIM_ALPHA_DEG", "PathTrim", "singular_crossings", "trim_along_schedule"]

#: A trim with a larger angle of attack is a spurious Newton branch, not level flight.
MAX_TRIM_ALPHA_DEG = 30.0


@value_equality
@dataclass(frozen=True)
class PathTrim:
    """Trim feasibility along a morph, sampled in time over the morphing window."""

    times_s: np.ndarray
    sweep_ratio: np.ndarray
    span_ratio: np.ndarray
    elevator_deg: np.ndarray  # nan where no trim converged
    throttle_pct: np.ndarray
    feasible: np.ndarray  # bool: a trim exists within the limits

    @property
    def infeasible_time_s(self) -> float:
        """Time of the morph at shapes without a trim within the limits, s."""
        dt = np.diff(self.times_s)
        bad = ~self.feasible
        return float(np.sum(dt * 0.5 * (bad[1:].astype(float) + bad[:-1])))

    @property
    def infeasible_span(self) -> tuple[float, float] | None:
        """First and last time without a trim within the limits, or None."""
        bad = np.flatnonzero(~self.feasible)
        return (float(self.times_s[bad[0]]), float(self.times_s[bad[-1]])) if bad.size else None

    def summary(self) -> dict:
        span = self.infeasible_span
        bounded = np.where(self.feasible, np.abs(self.elevator_deg), np.nan)
        return {
            "infeasible_time_s": self.infeasible_time_s,
            "infeasible_from_s": None if span is None else span[0],
            "infeasible_to_s": None if span is None else span[1],
            "max_feasible_abs_elevator_deg": float(np.nanmax(bounded))
            if self.feasible.any()
            else None,
        }


def trim_along_schedule(
    params: AircraftParameters,
    schedule: MorphingSchedule,
    perturbation: Perturbation = NOMINAL,
    samples: int = 2001,
    V_mps: float | None = None,
    h_m: float | None = None,
) -> PathTrim:
    """Trim the perturbed aircraft at ``samples`` instants of the morphing window.

    Parameters
    ----------
    params
        Aircraft parameters (the actuator limits are theirs).
    schedule
        The morph; only its window ``[start_s, start_s + duration_s]`` is sampled.
    perturbation
        Model perturbation of eq. (72).
    samples
        Number of instants (>= 2).
    V_mps, h_m
        Flight condition (default the trim defaults, V0 and h0).

    Returns
    -------
    PathTrim
        A shape is feasible when Newton's method converges to a trim with
        ``|alpha| <= MAX_TRIM_ALPHA_DEG`` and both controls inside the limits.
    """
    if not isinstance(samples, int) or samples < 2:
        raise InputError(f"samples = {samples!r} must be an integer >= 2")
    flight = {k: v for k, v in (("V_mps", V_mps), ("h_m", h_m)) if v is not None}
    times = np.linspace(schedule.start_s, schedule.start_s + schedule.duration_s, samples)
    lam, xi = np.empty(samples), np.empty(samples)
    elevator, throttle = np.full(samples, math.nan), np.full(samples, math.nan)
    feasible = np.zeros(samples, bool)
    for k, t in enumerate(times):
        shape = schedule(float(t))
        lam[k], xi[k] = shape.sweep_ratio, shape.span_ratio
        try:
            point = trim(
                params, lam[k], xi[k], perturbation=perturbation, check_limits=False, **flight
            )
        except TrimError:
            continue
        elevator[k], throttle[k] = math.degrees(point.elevator_rad), point.throttle_pct
        feasible[k] = (
            abs(math.degrees(point.alpha_rad)) <= MAX_TRIM_ALPHA_DEG
            and params.elevator_min_deg <= elevator[k] <= params.elevator_max_deg
            and params.throttle_min_pct <= throttle[k] <= params.throttle_max_pct
        )
    return PathTrim(times, lam, xi, elevator, throttle, feasible)


def singular_crossings(
    schedule: MorphingSchedule, samples: int = 2001
) -> list[tuple[float, float, float]]:
    """Where the morph crosses the singular trim curve of eq. (17).

    The curve is where :func:`morphsim.analysis.envelope.control_determinant` vanishes (the
    alpha and elevator columns of ``[C_L; C_M]`` parallel); it depends on the aerodynamics only,
    not on the masses, the perturbations or the design. The determinant is sampled at
    ``samples`` instants of the morphing window and each sign change refined by Brent's
    method to 1e-9 s.

    Returns
    -------
    list of (time_s, sweep_ratio, span_ratio)
        One per crossing, in time order; empty when the morph stays on one side.
    """
    from scipy.optimize import brentq

    from morphsim.analysis.envelope import control_determinant

    if not isinstance(samples, int) or samples < 2:
        raise InputError(f"samples = {samples!r} must be an integer >= 2")

    def det(t: float) -> float:
        shape = schedule(float(t))
        return control_determinant(shape.sweep_ratio, shape.span_ratio)

    times = np.linspace(schedule.start_s, schedule.start_s + schedule.duration_s, samples)
    values = [det(t) for t in times]
    out = []
    for k in range(samples - 1):
        if values[k] == 0.0 or values[k] * values[k + 1] < 0.0:
            t = float(times[k]) if values[k] == 0.0 else brentq(det, times[k], times[k + 1],
                                                                 xtol=1e-9)  # fmt: skip
            shape = schedule(t)
            out.append((t, shape.sweep_ratio, shape.span_ratio))
    return out
