"""Fixed-step integration of the nonlinear model, as a co-simulation step sees it (numpy only).

The aircraft FMU is a thin adapter over :class:`AircraftStepper`; :func:`rk4_step` is also what
the in-process closed loop (:mod:`morphsim.control.closed_loop`) integrates with, so the two
agree step for step. This module imports numpy and the model alone (no scipy), because the FMUs
carry it to hosts that have nothing but numpy.

Within a communication step ``[t, t + h]`` the controls are held (zero-order hold) and the shape
follows its second-order Taylor expansion from the morphing inputs at ``t``:
``lambda(t + tau) = lambda + lambda' tau + lambda'' tau^2 / 2`` (and likewise xi), clamped to
the envelope. For the C^2 schedules of :mod:`morphsim.control.schedule` that is exact to
``O(h^3)``, so a 10 ms step and a 1 ms step give the same trajectory within the RK4 and
shape-extrapolation errors (the FMU tests state the tolerance).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from morphsim.aircraft.atmosphere import H_MAX_M, H_MIN_M, mach
from morphsim.aircraft.dynamics import (
    NOMINAL,
    MorphingState,
    MorphingTerms,
    Perturbation,
    ShapeTerms,
    derivative,
    shape_terms,
    state_derivative,
)
from morphsim.aircraft.parameters import (
    SPAN_RATIO_RANGE,
    SWEEP_RATIO_RANGE,
    AircraftParameters,
    check_shape,
)
from morphsim.aircraft.trim import H0_M, V0_MPS, TrimPoint, operating_point
from morphsim.errors import InputError
from morphsim.numerics import FLOAT

__all__ = [
    "G_MPS2",
    "STATE_NAMES",
    "AircraftStepper",
    "Stepper",
    "extrapolate",
    "rk4",
    "rk4_held",
    "rk4_step",
    "shape_ahead",
    "state_fault",
    "state_ok",
    "substeps",
]

G_MPS2 = 9.80665  # standard gravity for the load factor (the model's own g is params.g)
STATE_NAMES = ("V", "alpha", "q", "theta", "h")


def rk4_step(
    params: AircraftParameters,
    state,
    dt: float,
    elevator_rad: float,
    throttle_pct: float,
    morph: MorphingState,
    perturbation: Perturbation = NOMINAL,
    form: MorphingTerms = "derived",
) -> np.ndarray:
    """One classic fourth-order Runge-Kutta step of :func:`dynamics.state_derivative`.

    The controls and the morphing state ``morph`` (shape, rates and accelerations) are held
    constant over the step: a zero-order hold, as a co-simulation step sees its inputs. A morphing
    profile sampled at the stage times is :func:`morphsim.aircraft.simulate.simulate`'s job.

    Parameters
    ----------
    params
        Aircraft parameters.
    state
        ``[V, alpha, q, theta, h]`` at the start of the step.
    dt
        Step size, s (> 0).
    elevator_rad, throttle_pct
        Elevator deflection (rad) and throttle (%).
    morph
        Morphing state for the whole step; its shape must lie in the envelope.
    perturbation, form
        Passed to :func:`dynamics.state_derivative`.

    Returns
    -------
    numpy.ndarray
        The state at the end of the step (complex if ``state`` is, so that complex-step
        derivatives pass through the step).

    Raises
    ------
    ValueError
        For a bad step size, a shape outside the envelope, or a non-finite state or derivative.
    """
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise InputError(f"dt = {dt!r} s must be a finite number in (0, inf] s")
    check_shape(morph.sweep_ratio, morph.span_ratio)
    x = np.asarray(state)
    x = x.astype(np.result_type(x, float), copy=False)  # complex passes, for complex steps

    def f(_t, y):
        return state_derivative(y, elevator_rad, throttle_pct, params, morph, perturbation, form)

    return np.array(rk4(f, 0.0, x, dt))


def rk4(f: Callable[..., Sequence], t: float, x: Sequence, dt: float, *args) -> list:
    """One classic fourth-order Runge-Kutta step of ``xdot = f(t, x, *args)`` from ``x`` at time
    ``t``.

    The one RK4 of the project: :func:`rk4_step` (inputs held),
    :func:`morphsim.aircraft.simulate.simulate` (inputs sampled at the stage times ``t``,
    ``t + dt/2``, ``t + dt``), :class:`AircraftStepper` (float kernels) and the batch engine
    (arrays of lanes) all take these stages. The state is a sequence of components, each a
    float, a complex number or an array of lanes.

    Parameters
    ----------
    f
        Right-hand side, called as ``f(t, x, *args)``; returns a sequence as long as ``x``.
    t, x
        Time (s) and state at the start of the step.
    dt
        Step size, s.
    args
        Passed on to ``f`` (held inputs, say: no closure per step).

    Returns
    -------
    list
        The state components at ``t + dt``.
    """
    half = 0.5 * dt
    # Plain zip: f returns as many components as it is given, and a keyword argument per zip
    # (even strict=False) costs 5 % of a float step.
    k1 = f(t, x, *args)
    k2 = f(t + half, [a + half * b for a, b in zip(x, k1)], *args)  # noqa: B905
    k3 = f(t + half, [a + half * b for a, b in zip(x, k2)], *args)  # noqa: B905
    k4 = f(t + dt, [a + dt * b for a, b in zip(x, k3)], *args)  # noqa: B905
    w = dt / 6.0
    return [
        a + w * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)  # noqa: B905
    ]


def _held(_t, y: Sequence, ns, terms: ShapeTerms, elevator_rad, throttle_pct):
    return derivative(ns, terms, *y, elevator_rad, throttle_pct)


def rk4_held(ns, terms: ShapeTerms, x: Sequence, dt: float, elevator_rad, throttle_pct) -> list:
    """One :func:`rk4` step of the :func:`~morphsim.aircraft.dynamics.derivative` kernel with
    the controls and the shape terms held: what one run (``ns`` = FLOAT) and a batch of lanes
    (``ns`` = ARRAY) integrate. No checks; the caller checks the result."""
    return rk4(_held, 0.0, x, dt, ns, terms, elevator_rad, throttle_pct)


def shape_ahead(ns, morph: Sequence, tau: float) -> tuple:
    """The shape ``tau`` seconds on, by its second-order Taylor expansion, clamped to the
    envelope: ``(lambda, xi, their rates, their accelerations)`` over a math namespace
    (:mod:`morphsim.numerics`), so one source serves a run (floats) and a batch (lanes).

    A clamped coordinate has its rate and acceleration set to zero: the wing is at its stop.
    """
    out = []
    for x, rate, accel, (low, high) in (
        (morph[0], morph[2], morph[4], SWEEP_RATIO_RANGE),
        (morph[1], morph[3], morph[5], SPAN_RATIO_RANGE),
    ):
        y = x + tau * (rate + 0.5 * tau * accel)
        inside = (low <= y) & (y <= high)
        clamped = ns.clip(y, low, high)
        out.append((ns.where(inside, y, clamped), ns.where(inside, rate + tau * accel, 0.0),
                    ns.where(inside, accel, 0.0)))  # fmt: skip
    (lam, lam_d, lam_dd), (xi, xi_d, xi_dd) = out
    return lam, xi, lam_d, xi_d, lam_dd, xi_dd


def substeps(h: float, max_substep_s: float) -> tuple[int, float]:
    """How a communication step of ``h`` seconds is split: ``ceil(h / max_substep_s)`` equal
    RK4 sub-steps (at least one) and their length, s. Raises :class:`InputError` for a step
    that is not a finite number > 0."""
    if not (math.isfinite(h) and h > 0.0):
        raise InputError(f"communication step h = {h!r} s must be a finite number > 0")
    n = max(1, math.ceil(h / max_substep_s - 1e-9))
    return n, h / n


def extrapolate(morph: MorphingState, tau: float) -> MorphingState:
    """:func:`shape_ahead` of one shape, as a :class:`MorphingState`."""
    return MorphingState(*shape_ahead(FLOAT, morph, tau))


class Stepper:
    """What both plants' steppers share: the state, kept as floats, and the step's split into
    RK4 sub-steps (:class:`AircraftStepper`, :class:`morphsim.aircraft.lpv_plant.LPVStepper`).

    Parameters
    ----------
    state
        ``[V (m/s), alpha (rad), q (rad/s), theta (rad), h (m)]``.
    max_substep_s
        Largest RK4 step, s: a communication step ``h`` takes ``ceil(h / max_substep_s)`` equal
        sub-steps.
    time_s
        Current time, s.
    """

    def __init__(self, state, max_substep_s: float = 0.002, time_s: float = 0.0) -> None:
        if not (math.isfinite(max_substep_s) and 0.0 < max_substep_s <= 0.1):
            raise InputError(f"max_substep_s = {max_substep_s!r} s must be in (0, 0.1] s")
        self.max_substep_s = max_substep_s
        self.time_s = time_s
        self.state = state
        self._step_s = math.nan  # the last step size, checked and split (NaN: none yet)
        self._substeps, self._substep_s = 1, math.nan

    def __repr__(self) -> str:
        return f"{type(self).__name__}(state={self._values!r}, time_s={self.time_s!r})"

    @property
    def state(self) -> np.ndarray:
        """The state as a read-only array (built when read: a step keeps it as floats)."""
        if self._array is None:
            self._array = np.array(self._values)
            self._array.flags.writeable = False  # replaced, never edited in place
        return self._array

    @state.setter
    def state(self, value) -> None:
        x = np.asarray(value, dtype=float)
        if x.shape != (5,) or not np.all(np.isfinite(x)):
            raise InputError(f"state {value!r} must be 5 finite numbers {STATE_NAMES}")
        self._values, self._array = x.tolist(), None

    def state_values(self) -> list[float]:
        """The state as a list of floats (what an FMU's outputs read, without numpy
        indexing). Not to be edited: it is the stepper's own."""
        return self._values

    def _split(self, h: float) -> None:
        """Check a communication step size and split it into equal RK4 sub-steps."""
        h = float(h)
        n, dt = substeps(h, self.max_substep_s)
        self._step_s, self._substeps, self._substep_s = h, n, dt

    def derived_outputs(
        self, elevator_rad: float, throttle_pct: float, morph: MorphingState
    ) -> dict[str, float]:
        """Mach number, flight-path angle (rad) and normal load factor (g) at the current state.

        ``n = V gamma' / g0 + cos(gamma)`` with ``gamma = theta - alpha`` and
        ``gamma' = q - alpha'``: the load factor normal to the flight path, alpha' from the
        plant's own model (:meth:`_alpha_rate`).
        """
        V, alpha, q, theta, h = self._values
        gamma = theta - alpha
        load = V * (q - self._alpha_rate(elevator_rad, throttle_pct, morph)) / G_MPS2
        return {
            "mach": mach(FLOAT, V, h),  # the state is in the domain (checked by each step)
            "flight_path_angle_rad": gamma,
            "load_factor": load + math.cos(gamma),
        }

    def _alpha_rate(self, elevator_rad: float, throttle_pct: float, morph: MorphingState):
        """alpha' (rad/s) at the current state, controls and shape."""
        raise NotImplementedError

    def _stepped(self, x: list) -> list:
        """Take ``x``, the state after the step, when it lies in the model's domain."""
        if not state_ok(x):
            raise InputError(
                f"the step from t = {self.time_s:g} s gave the state {np.array(x)}: "
                f"{state_fault(x)}"
            )
        self._values, self._array = x, None
        self.time_s += self._step_s
        return x


class AircraftStepper(Stepper):
    """The nonlinear aircraft advanced over communication steps with RK4 sub-steps.

    Parameters
    ----------
    params
        Aircraft parameters.
    state
        ``[V (m/s), alpha (rad), q (rad/s), theta (rad), h (m)]``.
    perturbation
        Model perturbation of eq. (72).
    max_substep_s
        Largest RK4 step, s: a communication step ``h`` takes ``ceil(h / max_substep_s)`` equal
        sub-steps.
    time_s
        Current time, s.
    form
        The morphing terms' form (:func:`~morphsim.aircraft.dynamics.shape_terms`).
    """

    def __init__(
        self,
        params: AircraftParameters,
        state,
        perturbation: Perturbation = NOMINAL,
        max_substep_s: float = 0.002,
        time_s: float = 0.0,
        form: MorphingTerms = "derived",
    ) -> None:
        super().__init__(state, max_substep_s, time_s)
        self.params = params
        self.perturbation = perturbation
        self.form = form
        self._terms_key: tuple | None = None
        self._terms: ShapeTerms | None = None
        self._elevator_limits_rad = (
            math.radians(params.elevator_min_deg),
            math.radians(params.elevator_max_deg),
        )

    @classmethod
    def trimmed(
        cls,
        params: AircraftParameters,
        sweep_ratio: float,
        span_ratio: float,
        V_mps: float = V0_MPS,
        h_m: float = H0_M,
        perturbation: Perturbation = NOMINAL,
        **kwargs,
    ) -> tuple[AircraftStepper, TrimPoint]:
        """A stepper at the operating point of a shape, and that point (with its controls).

        Where eq. (17) has no trim within the actuator limits it is the elevator-saturated
        balance of :func:`morphsim.aircraft.trim.operating_point` (``converged`` false).
        """
        point = operating_point(params, sweep_ratio, span_ratio, V_mps, h_m, perturbation)
        return cls(params, point.state, perturbation, **kwargs), point

    def check_controls(self, elevator_rad: float, throttle_pct: float) -> None:
        """``ValueError`` naming the value unless both controls are finite and within limits."""
        p = self.params
        lo, hi = self._elevator_limits_rad
        if not (lo - 1e-12 <= elevator_rad <= hi + 1e-12):  # NaN fails it too
            raise InputError(
                f"elevator = {math.degrees(elevator_rad)!r} deg is outside "
                f"[{p.elevator_min_deg:g}, {p.elevator_max_deg:g}] deg"
            )
        if not (p.throttle_min_pct - 1e-9 <= throttle_pct <= p.throttle_max_pct + 1e-9):
            raise InputError(
                f"throttle = {throttle_pct!r} % is outside "
                f"[{p.throttle_min_pct:g}, {p.throttle_max_pct:g}] %"
            )

    def advance(
        self, h: float, elevator_rad: float, throttle_pct: float, morph: MorphingState
    ) -> list[float]:
        """Advance over ``h`` seconds with held controls; ``morph`` is the shape at the start.

        The state is only replaced when the whole step succeeds, so a failed step leaves the
        stepper where it was. Raises ``ValueError`` naming the bad value. Returns the new state
        as floats (:meth:`state_values`).
        """
        if h != self._step_s:  # a new step size (or NaN): checked and split once
            self._split(h)
        self.check_controls(elevator_rad, throttle_pct)
        terms = self.terms(morph)  # checks a new shape; the extrapolated ones are clamped
        x, dt = self._values, self._substep_s
        try:
            if self._substeps == 1:  # the common case: no extrapolated shape
                x = rk4_held(FLOAT, terms, x, dt, elevator_rad, throttle_pct)
            else:
                for k in range(self._substeps):
                    at = terms if k == 0 else self.terms(extrapolate(morph, k * dt))
                    x = rk4_held(FLOAT, at, x, dt, elevator_rad, throttle_pct)
        except (ArithmeticError, ValueError) as exc:  # float math: overflow, V = 0, ...
            raise InputError(f"the step from t = {self.time_s:g} s failed: {exc}") from None
        return self._stepped(x)

    def terms(self, morph: MorphingState) -> ShapeTerms:
        """The float shape terms of ``morph``, checked inside the envelope; the last ones are
        reused while the shape and its rates stay the same (level flight before and after a
        morph)."""
        if morph != self._terms_key:  # a tuple: equal values (or the same one), the same terms
            check_shape(morph.sweep_ratio, morph.span_ratio)
            self._terms = shape_terms(self.params, morph, self.perturbation, self.form, FLOAT)
            self._terms_key = morph
        return self._terms

    def _alpha_rate(self, elevator_rad: float, throttle_pct: float, morph: MorphingState):
        x = self._values
        return derivative(FLOAT, self.terms(morph), *x, elevator_rad, throttle_pct)[1]


def state_ok(x: Sequence):
    """Whether a state ``[V, alpha, q, theta, h]`` lies in the model's domain: finite, V > 0,
    h within the ISA range. A bool for floats; for arrays of lanes, the mask of good lanes."""
    V, alpha, q, theta, h = x
    finite = (alpha - alpha == 0.0) & (q - q == 0.0) & (theta - theta == 0.0)
    return finite & (V > 0.0) & (V < math.inf) & (h >= H_MIN_M) & (h <= H_MAX_M)


def state_fault(x: Sequence) -> str:
    """Why a float state fails :func:`state_ok`, naming the value and its valid range."""
    for name, value in zip(STATE_NAMES, x, strict=True):
        if not math.isfinite(value):
            return f"{name} = {value!r} is not finite"
    V, h = x[0], x[4]
    if not V > 0.0:
        return f"airspeed V = {V!r} m/s must be > 0"
    return f"altitude h = {h!r} m is outside the ISA model range [{H_MIN_M:g}, {H_MAX_M:g}] m"
