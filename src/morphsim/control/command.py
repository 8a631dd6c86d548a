"""Command shaping: the two-degree-of-freedom structure that lets every law follow a commanded
climb or speed change without a large overshoot.

A law's feedback acts on the deviation from a reference state. The paper's laws take the
reference to be the trim of the current shape at the commanded ``(V_ref, h_ref)``; a step in
``h_ref`` is then a 50 m altitude error at once, which the integral action winds on while the
aircraft climbs, and the climb overshoots. :class:`ShapedLaw` puts a reference model and a
model-following feedforward before the feedback, the standard 2-DOF structure:

* **Reference model.** Each commanded channel passes through a critically damped third-order
  filter, ``r / c = w^3 / (s + w)^3`` (``w`` the channel's bandwidth, rad/s), discretized
  exactly over the sample with the command held (:func:`reference_model`). Its output and its
  first three derivatives are smooth where the command steps: the climb's acceleration starts
  at zero.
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
from morphsim.errors import InputError

__all__ = [
    "BANDWIDTH_RANGE_RADPS",
    "DEFAULT_BANDWIDTH_H_RADPS",
    "DEFAULT_BANDWIDTH_V_RADPS",
    "ShapedLaw",
    "feedforward",
    "reference_model",
]

#: The reference model's bandwidths, rad/s: altitude, whose 2 % settling takes 8.4 / w (10.5 s)
#: and whose steepest climb for a 50 m step is 6.8 m/s (2.3 deg); airspeed, slower, because
#: thrust accelerates the aircraft by less than 1 m/s^2.
DEFAULT_BANDWIDTH_H_RADPS = 0.8
DEFAULT_BANDWIDTH_V_RADPS = 0.5
#: The bandwidths accepted, rad/s.
BANDWIDTH_RANGE_RADPS = (0.01, 10.0)
#: Above this condition number the feedforward's model is not inverted (the quasi-static
#: problem is singular at the shape): the reference then feeds forward the state alone.
_MAX_CONDITION = 1e8


def reference_model(bandwidth_radps: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi (3, 3), Gamma (3,))`` of ``w^3 / (s + w)^3`` over ``dt_s`` with the command held:
    the state ``(r, r', r'')`` advances as ``Phi z + Gamma c``, exactly (the matrix exponential
    by scaling and squaring of its Taylor series; numpy only, as the FMUs carry it)."""
    w = float(bandwidth_radps)
    lo, hi = BANDWIDTH_RANGE_RADPS
    if not lo <= w <= hi:
        raise InputError(f"bandwidth {bandwidth_radps!r} rad/s is outside [{lo:g}, {hi:g}]")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise InputError(f"sample period {dt_s!r} s must be > 0")
    M = np.zeros((4, 4))
    M[0, 1] = M[1, 2] = 1.0
    M[2, :] = (-(w**3), -3.0 * w**2, -3.0 * w, w**3)
    M *= dt_s
    squarings = max(0, math.ceil(math.log2(max(np.abs(M).sum(axis=1).max(), 1e-300) / 0.25)))
    M /= 2.0**squarings
    E, term = np.eye(4), np.eye(4)
    for k in range(1, 14):
        term = term @ M / k
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E[:3, :3].copy(), E[:3, 3].copy()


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
    rows = (0, 1, 2, 4)
    M = np.array([[A[i, 1], A[i, 3], B[i, 0], B[i, 1]] for i in rows])
    target = np.array([Vd, 0.0, q_rate, hd])
    rhs = target - np.array([A[i, 0] * dV + A[i, 2] * q + A[i, 4] * dh for i in rows])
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
    bandwidth_V_radps, bandwidth_h_radps
        The reference model's bandwidths (:data:`BANDWIDTH_RANGE_RADPS`).
    params
        The aircraft model whose trim corrects the feedforward's steady part (None: the
        linear prediction alone).
    trim_period_s
        How often that correction is made again while the command moves, s.

    It samples as a :class:`ControlLaw` does (:meth:`evaluate`, :meth:`commit`,
    :meth:`get_state`, :meth:`set_state`); its diagnostics gain ``command_reference``, the
    filtered ``(V_ref (m/s), h_ref (m))`` the feedback flew about.
    """

    def __init__(
        self,
        feedback: ControlLaw,
        bandwidth_V_radps: float = DEFAULT_BANDWIDTH_V_RADPS,
        bandwidth_h_radps: float = DEFAULT_BANDWIDTH_H_RADPS,
        params: AircraftParameters | None = None,
        trim_period_s: float = 0.1,
    ) -> None:
        if feedback.lanes is not None:
            raise InputError("command shaping flies one run: its feedback law has no lanes")
        lo, hi = BANDWIDTH_RANGE_RADPS
        for name, w in (("bandwidth_V_radps", bandwidth_V_radps),
                        ("bandwidth_h_radps", bandwidth_h_radps)):  # fmt: skip
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not lo <= w <= hi:
                raise InputError(f"{name} = {w!r} rad/s is outside [{lo:g}, {hi:g}]")
        self.feedback = feedback
        self.data = feedback.data
        self.bandwidths_radps = (float(bandwidth_V_radps), float(bandwidth_h_radps))
        self.params, self.trim_period_s = params, float(trim_period_s)
        self._models: dict[float, tuple] = {}
        self._trims: dict[tuple, tuple] = {}  # (lambda, xi, V, h) -> trim state and inputs
        self.reset()

    @property
    def lanes(self) -> None:
        return None

    def reset(self) -> None:
        self.feedback.reset()
        self._initial: tuple[float, float] | None = None  # the first command (V_ref, h_ref)
        self._state: list[list[float]] | None = None  # (r, r', r'') per channel once moving
        #: (time made, (dalpha, dtheta, de, dT)): the trim's correction of the feedforward
        self._correction: tuple[float, tuple] | None = None

    def get_state(self) -> dict:
        z = None if self._state is None else [list(c) for c in self._state]
        initial = None if self._initial is None else list(self._initial)
        fix = None if self._correction is None else [self._correction[0],
                                                     list(self._correction[1])]  # fmt: skip
        return {"feedback": self.feedback.get_state(), "initial": initial, "shaper": z,
                "correction": fix}  # fmt: skip

    def set_state(self, state: dict) -> None:
        self.feedback.set_state(state["feedback"])
        i, z = state["initial"], state["shaper"]
        self._initial = None if i is None else (float(i[0]), float(i[1]))
        self._state = None if z is None else [[float(v) for v in c] for c in z]
        fix = state.get("correction")
        self._correction = None if fix is None else (float(fix[0]), tuple(map(float, fix[1])))

    def schedule(self, sweep_ratio, span_ratio):
        return self.feedback.schedule(sweep_ratio, span_ratio)

    @property
    def moving(self) -> bool:
        """Whether the command has left its first value (the shaper is no longer at rest)."""
        return self._state is not None

    def _model(self, dt: float) -> tuple:
        """Both channels' ``(Phi, Gamma)`` at the sample period, cached."""
        hit = self._models.get(dt)
        if hit is None:
            hit = self._models[dt] = tuple(reference_model(w, dt) for w in self.bandwidths_radps)
        return hit

    def evaluate(self, t: float, dt: float, y, sweep_ratio: float, span_ratio: float,
                 V_ref: float | None = None, h_ref: float | None = None) -> Sample:  # fmt: skip
        """One sample (:meth:`ControlLaw.evaluate`), the law's state left unchanged."""
        d = self.data
        command = (d.V0_mps if V_ref is None else V_ref, d.h0_m if h_ref is None else h_ref)
        if self._initial is None:
            self._initial = (float(command[0]), float(command[1]))
        if self._state is None and command == self._initial:  # at rest: the law as it is
            sample = self.feedback.evaluate(t, dt, y, sweep_ratio, span_ratio, *command)
            sample.diagnostics["command_reference"] = command
            return sample
        c = [_command("V_ref", command[0]), _command("h_ref", command[1])]
        z = self._state or [[self._initial[0], 0.0, 0.0], [self._initial[1], 0.0, 0.0]]
        derivs = []
        for zi, ci, w in zip(z, c, self.bandwidths_radps, strict=True):
            jerk = w**3 * (ci - zi[0]) - 3.0 * w * w * zi[1] - 3.0 * w * zi[2]
            derivs.append((zi[0], zi[1], zi[2], jerk))
        sched = self.feedback.schedule(sweep_ratio, span_ratio)
        dx, du = feedforward(sched.A, sched.B, derivs[0], derivs[1], d.V0_mps, d.h0_m)
        correction = self._corrected(t, sweep_ratio, span_ratio, sched, derivs)
        fix = correction[1]
        a = sched.alpha_trim
        x_ref = (derivs[0][0], a + dx[1] + fix[0], dx[2], a + dx[3] + fix[1], derivs[1][0])
        u_trim = sched.rows["u_trim"]
        u_ref = (u_trim[0] + du[0] + fix[2], u_trim[1] + du[1] + fix[3])
        sample = self.feedback.evaluate(t, dt, y, sweep_ratio, span_ratio, *c,
                                        reference=(x_ref, u_ref))  # fmt: skip
        nxt = [(Phi @ zi + G * ci).tolist()
               for (Phi, G), zi, ci in zip(self._model(dt), z, c, strict=True)]  # fmt: skip
        sample.diagnostics["command_reference"] = (x_ref[0], x_ref[4])
        state = {"_feedback": sample.state, "_shaper": nxt, "_correction": correction}
        return Sample(sample.elevator_rad, sample.throttle_pct, sample.diagnostics, state)

    def commit(self, sample: Sample) -> None:
        st = sample.state
        if "_shaper" not in st:  # at rest
            self.feedback.commit(sample)
            return
        self.feedback.commit(Sample(None, None, {}, st["_feedback"]))
        self._state, self._correction = st["_shaper"], st["_correction"]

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


def _command(name: str, value) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"command {name} = {value!r} is not finite")
    return v
