"""Command shaping: the two-degree-of-freedom structure that lets every law follow a commanded
climb or speed change without a large overshoot.

A law's feedback acts on the deviation from a reference state. The paper's laws take the
reference to be the trim of the current shape at the commanded ``(V_ref, h_ref)``; a step in
``h_ref`` is then a 50 m altitude error at once, which the integral action winds on while the
aircraft climbs, and the climb overshoots. :class:`ShapedLaw` puts a reference model and a
model-following feedforward before the feedback, the standard 2-DOF structure:

* **Reference.** Each commanded channel moves to each new command value along a quintic
  transition from its current value, rate and acceleration (:mod:`morphsim.control.transition`):
  smooth where the command steps, there exactly at its end, and as long as the actuators'
  margins at the current shape need (a climb near the singular curve takes longer). A command
  that moves on (a ramp, a table) is re-planned at each sample it changes.
* **Feedforward.** From the filtered airspeed and altitude and their derivatives, the state
  and inputs that fly them, quasi-statically on the law's own linear model ``A(p), B(p)`` at
  the current shape (:func:`feedforward`): the pitch rate that turns the flight path, then the
  angle of attack, pitch angle, elevator and throttle that hold the airspeed's rate, the
  angle of attack and pitch rate steady and climb at the filtered rate.
* **The model's curvature.** Given the aircraft model (the controller FMUs carry the nominal
  one), the feedforward's steady part is corrected to the model's level-flight trim at the
  filtered command: ``trim(p, V, h) - trim(p, V0, h0)`` in place of its linear prediction,
  refreshed every 0.1 s of flight. A law without integral action (the conventional SMC) then
  holds a commanded speed without the 2 % offset the linear prediction leaves.
* **Feedback, unchanged.** The law then flies ``u = u_ref + du(x - x_ref)``, the same law and
  gains about a moving reference (:meth:`ControlLaw.evaluate`'s ``reference``), so its
  response to a disturbance is its own. Its error integrals integrate the error from the
  filtered command, not from the raw step.

While the command has not moved from its first value the shaper is at rest and the law runs
exactly as without it: same arithmetic, same figures, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.trim import TrimError, trim
from morphsim.control.base import ControlLaw, Sample
from morphsim.control.reference import CHANNEL_RANGES, CHANNELS
from morphsim.control.transition import LONGEST_S, Transition, transition, transition_time
from morphsim.errors import InputError

__all__ = [
    "ACCELERATION_RANGE_MPS2",
    "AUTHORITY_FRACTION",
    "MAX_ACCELERATION_H_MPS2",
    "MAX_ACCELERATION_V_MPS2",
    "ShapedLaw",
    "feedforward",
]

#: The transitions' acceleration limits, m/s^2: a climb's vertical acceleration (a 50 m step
#: then takes 10 s and peaks at 9.4 m/s, 3.2 deg of flight path), a speed change's acceleration
#: along the path (a 5 m/s step then takes 9.4 s).
MAX_ACCELERATION_H_MPS2 = 2.9
MAX_ACCELERATION_V_MPS2 = 1.0
#: The limits accepted, m/s^2.
ACCELERATION_RANGE_MPS2 = (0.01, 50.0)
#: The fraction of each actuator's margin at the current trim a transition's feedforward may
#: use; the rest is the feedback's.
AUTHORITY_FRACTION = 0.5
#: Above this condition number the feedforward's model is not inverted (the quasi-static
#: problem is singular at the shape): the reference then feeds forward the state alone.
_MAX_CONDITION = 1e8


#: The model's rows the feedforward solves: airspeed, angle of attack, pitch rate, altitude.
_ROWS = (0, 1, 2, 4)


def _quasi_static(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The 4 x 4 matrix of :func:`feedforward`'s rows in (dalpha, dtheta, de, dT)."""
    return np.array([[A[i, 1], A[i, 3], B[i, 0], B[i, 1]] for i in _ROWS])


def feedforward(
    A: np.ndarray,
    B: np.ndarray,
    V: Sequence[float],
    h: Sequence[float],
    V0_mps: float,
    h0_m: float,
) -> tuple[tuple[float, ...], tuple[float, float]]:
    """The deviation state and inputs that fly the filtered command, quasi-statically.

    ``A`` (>= 5 x 5) and ``B`` (>= 5 x 2) are the linear model about the trim at ``(V0_mps,
    h0_m)`` of the current shape, state ``(dV, dalpha, dq, dtheta, dh)``; ``V`` and ``h`` the
    filtered airspeed and altitude with their first three derivatives (m/s ..., m ...).

    The pitch rate turns the flight path, ``q = d/dt (h' / V)``. The angle of attack, pitch
    angle, elevator and throttle then solve the model's airspeed, angle-of-attack, pitch-rate
    and altitude rows for the filtered ``V'``, a steady angle of attack, the pitch rate's own
    rate and the filtered ``h'``. Returns ``((dV, dalpha, dq, dtheta, dh), (de (rad), dT
    (%)))``; where that 4 x 4 problem is singular, the state alone (no input change, the flight
    path angle in the pitch angle)."""
    Vr, Vd, Vdd = V[0], V[1], V[2]
    hd, hdd, hddd = h[1], h[2], h[3]
    dV, dh = Vr - V0_mps, h[0] - h0_m
    q = (hdd * Vr - hd * Vd) / (Vr * Vr)
    q_rate = (hddd * Vr - hd * Vdd) / (Vr * Vr) - 2.0 * q * Vd / Vr
    M = _quasi_static(A, B)
    target = np.array([Vd, 0.0, q_rate, hd])
    rhs = target - np.array([A[i, 0] * dV + A[i, 2] * q + A[i, 4] * dh for i in _ROWS])
    if np.linalg.cond(M) < _MAX_CONDITION:
        da, dth, de, dT = np.linalg.solve(M, rhs).tolist()
        return (dV, da, q, dth, dh), (de, dT)
    return (dV, 0.0, q, hd / Vr, dh), (0.0, 0.0)


class ShapedLaw:
    """A law (``feedback``, one run) flown with command shaping (module docstring).

    Parameters
    ----------
    feedback
        The paper law, one run on floats (no lanes).
    max_acceleration_V_mps2, max_acceleration_h_mps2
        The transitions' limits on the acceleration along the path (a speed change) and the
        vertical acceleration (a climb), m/s^2 (:data:`ACCELERATION_RANGE_MPS2`).
    params
        The aircraft model whose trim corrects the feedforward's steady part (None: the
        linear prediction alone).
    authority_fraction
        The fraction of each actuator's margin a transition may use (0, 1].
    trim_period_s
        How often the trim's correction is made again while the command moves, s.

    It samples as a :class:`ControlLaw` does (:meth:`evaluate`, :meth:`commit`,
    :meth:`get_state`, :meth:`set_state`); its diagnostics gain ``command_reference``, the
    ``(V_ref (m/s), h_ref (m))`` the feedback flew about.
    """

    def __init__(
        self,
        feedback: ControlLaw,
        max_acceleration_V_mps2: float = MAX_ACCELERATION_V_MPS2,
        max_acceleration_h_mps2: float = MAX_ACCELERATION_H_MPS2,
        params: AircraftParameters | None = None,
        authority_fraction: float = AUTHORITY_FRACTION,
        trim_period_s: float = 0.1,
    ) -> None:
        if feedback.lanes is not None:
            raise InputError("command shaping flies one run: its feedback law has no lanes")
        lo, hi = ACCELERATION_RANGE_MPS2
        for name, a in (("max_acceleration_V_mps2", max_acceleration_V_mps2),
                        ("max_acceleration_h_mps2", max_acceleration_h_mps2)):  # fmt: skip
            if isinstance(a, bool) or not isinstance(a, (int, float)) or not lo <= a <= hi:
                raise InputError(f"{name} = {a!r} m/s^2 is outside [{lo:g}, {hi:g}]")
        if (isinstance(authority_fraction, bool) or not isinstance(authority_fraction, (int, float))
                or not 0 < authority_fraction <= 1):  # fmt: skip
            raise InputError(f"authority_fraction = {authority_fraction!r} is outside (0, 1]")
        if (isinstance(trim_period_s, bool) or not isinstance(trim_period_s, (int, float))
                or not 0 < trim_period_s <= 1e3):  # fmt: skip
            raise InputError(f"trim_period_s = {trim_period_s!r} s is outside (0, 1000]")
        self.feedback = feedback
        self.data = feedback.data
        self.limits_mps2 = (float(max_acceleration_V_mps2), float(max_acceleration_h_mps2))
        self.params, self.trim_period_s = params, float(trim_period_s)
        self.authority_fraction = float(authority_fraction)
        self._trims: dict[tuple, tuple] = {}  # (lambda, xi, V, h) -> trim state and inputs
        self.reset()

    @property
    def lanes(self) -> None:
        return None

    def reset(self) -> None:
        self.feedback.reset()
        self._initial: tuple[float, float] | None = None  # the first command (V_ref, h_ref)
        #: each channel's transition once the command has moved (None: at rest)
        self._plans: tuple[Transition | None, Transition | None] | None = None
        #: (time made, (dalpha, dtheta, de, dT)): the trim's correction of the feedforward
        self._correction: tuple[float, tuple] | None = None

    def get_state(self) -> dict:
        plans = None if self._plans is None else [
            None if p is None else [p.start_s, p.duration_s, p.target, list(p.coefficients)]
            for p in self._plans]  # fmt: skip
        initial = None if self._initial is None else list(self._initial)
        fix = None if self._correction is None else [self._correction[0],
                                                     list(self._correction[1])]  # fmt: skip
        return {"feedback": self.feedback.get_state(), "initial": initial, "plans": plans,
                "correction": fix}  # fmt: skip

    def set_state(self, state: dict) -> None:
        self.feedback.set_state(state["feedback"])
        i, plans = state["initial"], state["plans"]
        self._initial = None if i is None else (float(i[0]), float(i[1]))
        self._plans = None if plans is None else tuple(
            None if p is None else Transition(float(p[0]), float(p[1]), float(p[2]),
                                              tuple(map(float, p[3])))
            for p in plans)  # fmt: skip
        fix = state.get("correction")
        self._correction = None if fix is None else (float(fix[0]), tuple(map(float, fix[1])))

    def schedule(self, sweep_ratio, span_ratio):
        return self.feedback.schedule(sweep_ratio, span_ratio)

    @property
    def moving(self) -> bool:
        """Whether the command has left its first value (the shaper is no longer at rest)."""
        return self._plans is not None

    def evaluate(self, t: float, dt: float, y, sweep_ratio: float, span_ratio: float,
                 V_ref: float | None = None, h_ref: float | None = None) -> Sample:  # fmt: skip
        """One sample (:meth:`ControlLaw.evaluate`), the law's state left unchanged."""
        d = self.data
        command = (d.V0_mps if V_ref is None else V_ref, d.h0_m if h_ref is None else h_ref)
        initial, first = self._initial, self._initial is None
        if first:  # the operating point's command, or where the aircraft is
            at_trim = command == (d.V0_mps, d.h0_m)
            initial = command if at_trim else (_command(0, y[0]), _command(1, y[4]))
        if self._plans is None and command == initial:  # at rest: the law as it is
            sample = self.feedback.evaluate(t, dt, y, sweep_ratio, span_ratio, *command)
            sample.diagnostics["command_reference"] = command
            if first:
                state = {**sample.state, "_initial": initial}
                return Sample(sample.elevator_rad, sample.throttle_pct, sample.diagnostics, state)
            return sample
        c = (_command(0, command[0]), _command(1, command[1]))
        sched = self.feedback.schedule(sweep_ratio, span_ratio)
        plans = self._planned(t, c, sched, initial)
        V, h = (p.at(t) for p in plans)
        dx, du = feedforward(sched.A, sched.B, V, h, d.V0_mps, d.h0_m)
        correction = self._corrected(t, sweep_ratio, span_ratio, sched, (V, h))
        fix = correction[1]
        a = sched.alpha_trim
        x_ref = (V[0], a + dx[1] + fix[0], dx[2], a + dx[3] + fix[1], h[0])
        u_trim = sched.rows["u_trim"]
        u_ref = (u_trim[0] + du[0] + fix[2], u_trim[1] + du[1] + fix[3])
        sample = self.feedback.evaluate(t, dt, y, sweep_ratio, span_ratio, *c,
                                        reference=(x_ref, u_ref))  # fmt: skip
        sample.diagnostics["command_reference"] = (x_ref[0], x_ref[4])
        state = {"_feedback": sample.state, "_plans": plans, "_correction": correction,
                 "_initial": initial}  # fmt: skip
        return Sample(sample.elevator_rad, sample.throttle_pct, sample.diagnostics, state)

    def _planned(self, t: float, command: tuple, sched,
                 initial: tuple) -> tuple[Transition, Transition]:  # fmt: skip
        """Each channel's transition: the one in force while its command holds, a new one
        from the current reference (before the first, ``initial``) where the command has
        changed."""
        old = self._plans or (None, None)
        out = []
        for i, (plan, c) in enumerate(zip(old, command, strict=True)):
            if plan is not None and plan.target == c:
                out.append(plan)
                continue
            now = plan.at(t) if plan is not None else (initial[i], 0.0, 0.0, 0.0)
            T = self._duration(i, c - now[0], sched)
            out.append(transition(t, now[0], now[1], now[2], c, T))
        return out[0], out[1]

    def _duration(self, channel: int, change: float, sched) -> float:
        """How long channel ``channel`` (0 airspeed, 1 altitude) takes to change by ``change``
        at the shape of ``sched``: :func:`~morphsim.control.transition.transition_time` with
        the feedforward's cost of its acceleration and rate and the inputs' margins."""
        d = self.data
        if np.linalg.cond(_quasi_static(sched.A, sched.B)) >= _MAX_CONDITION:
            return LONGEST_S  # on the singular curve: the model has no feedforward to cost
        V0, h0 = d.V0_mps, d.h0_m
        u = sched.rows["u_trim"]
        limits = ((d.elevator_limits_rad[0], d.elevator_limits_rad[1]), d.throttle_limits_pct)
        room = [(u[j] - limits[j][0], limits[j][1] - u[j]) for j in range(2)]

        def cost(V, h) -> tuple[float, float]:
            return feedforward(sched.A, sched.B, V, h, V0, h0)[1]

        def one_way(per: tuple[float, float]) -> tuple:
            """Each input's cost with its room in the direction the move pushes it."""
            way = math.copysign(1.0, change)
            return tuple((per[j], (room[j][1],) * 2 if per[j] * way > 0 else (room[j][0],) * 2)
                         for j in range(2))  # fmt: skip

        still_V, still_h = (V0, 0.0, 0.0, 0.0), (h0, 0.0, 0.0, 0.0)
        if channel == 0:  # the speed quintic's acceleration is its rate: one way
            per = cost((V0, 1.0, 0.0, 0.0), still_h)
            return transition_time(change, self.limits_mps2[0], self.authority_fraction,
                                   one_way(per), acceleration_power=1)  # fmt: skip
        acc = cost(still_V, (h0, 0.0, 1.0, 0.0))
        rate = cost(still_V, (h0, 1.0, 0.0, 0.0))
        both = tuple((acc[j], room[j]) for j in range(2))  # the climb's acceleration, both ways
        return transition_time(change, self.limits_mps2[1], self.authority_fraction, both,
                               one_way(rate))  # fmt: skip

    def commit(self, sample: Sample) -> None:
        st = sample.state
        if "_plans" not in st:  # at rest
            if "_initial" in st:  # the first sample
                st = dict(st)
                self._initial = st.pop("_initial")
                sample = Sample(None, None, {}, st)
            self.feedback.commit(sample)
            return
        self.feedback.commit(Sample(None, None, {}, st["_feedback"]))
        self._plans, self._correction = st["_plans"], st["_correction"]
        self._initial = st["_initial"]

    def _corrected(self, t: float, lam: float, xi: float, sched, derivs) -> tuple:
        """The trim's correction of the feedforward's steady part (module docstring): the one
        in force, or a new one where it is due; zero without a model, or where the model has
        no trim (the elevator-saturated band about the singular curve)."""
        held = self._correction
        if held is not None and t < held[0] + self.trim_period_s - 1e-9:
            return held
        if self.params is None:
            return (t, (0.0, 0.0, 0.0, 0.0))
        d = self.data
        V, h = derivs[0][0], derivs[1][0]
        try:
            x1, u1 = self._trim(lam, xi, V, h)
            x0, u0 = self._trim(lam, xi, d.V0_mps, d.h0_m)
        except TrimError:
            return (t, (0.0, 0.0, 0.0, 0.0))
        dx, du = feedforward(sched.A, sched.B, (V, 0.0, 0.0, 0.0), (h, 0.0, 0.0, 0.0),
                             d.V0_mps, d.h0_m)  # fmt: skip
        return (t, (x1[1] - x0[1] - dx[1], x1[3] - x0[3] - dx[3], u1[0] - u0[0] - du[0],
                    u1[1] - u0[1] - du[1]))  # fmt: skip

    def _trim(self, lam: float, xi: float, V: float, h: float) -> tuple:
        """The model's level-flight trim state and inputs, cached."""
        key = (lam, xi, V, h)
        hit = self._trims.get(key)
        if hit is None:
            p = trim(self.params, lam, xi, V, h)
            if len(self._trims) > 64:
                self._trims.clear()
            hit = self._trims[key] = (p.state.tolist(), (p.elevator_rad, p.throttle_pct))
        return hit

    def step(self, t, dt, y, sweep_ratio, span_ratio, V_ref=None, h_ref=None):
        """:meth:`evaluate` and :meth:`commit`; returns the sample."""
        sample = self.evaluate(t, dt, y, sweep_ratio, span_ratio, V_ref, h_ref)
        self.commit(sample)
        return sample


def _command(channel: int, value) -> float:
    """A commanded (or measured) value of channel ``channel`` (0 airspeed, 1 altitude),
    checked finite and within :data:`~morphsim.control.reference.CHANNEL_RANGES`."""
    name = CHANNELS[channel]
    low, high = CHANNEL_RANGES[name]
    v = float(value)
    if not (math.isfinite(v) and low <= v <= high):
        raise InputError(f"command {name} = {value!r} is outside [{low:g}, {high:g}]")
    return v
