"""Sampled control laws of the paper (Section IV) on the TP-scheduled LPV model.

All four laws act on the 7-state deviation model of eqs. (18)-(21),
``x = [dV, dalpha, dq, dtheta, dh, int e_V, int e_h]`` (SI, angles in rad), with
``u = u_trim(lambda, xi) + du``, ``u = [delta_e (rad), delta_T (%)]``:

* :class:`HInfLaw`: the gain-scheduled state feedback ``du = K(p) x`` (LFR-H-infinity, eq. 29).
* :class:`ISMCLaw`: the integral sliding mode law of eq. (52) without adaptation.
* :class:`AISMCLaw`: eq. (52) with the adaptive rates of eqs. (54)-(55).
* :class:`~morphsim.control.smc.SMCLaw` (in its own module): a conventional (non-integral)
  sliding mode law, the paper's baseline of ref. [7].

Scheduling: :class:`~morphsim.control.data.ControllerData` gives ``A(p), B(p), K(p)`` and the
trim at the shape; ``theta_trim = alpha_trim`` and ``q_trim = 0`` (level flight).

Discrete implementation. :meth:`ControlLaw.step` is called once per sample period ``dt``. It
builds ``x`` from the measurements and the law's own integrators, computes ``du``, adds the trim,
saturates to the actuator limits, then advances every internal integrator by forward Euler over
``dt`` (the period that follows the sample).

Anti-windup (conditional integration). While a channel is saturated, an integrator is frozen for
the period if its increment would push that channel's command further beyond the limit. "Further"
is judged with the law's linear gain on the integrator: ``K(p)[:, 5:7]`` for the error integrals
under H-infinity, ISMC and AISMC (on the sliding surface they act through the equivalent control
``u_eq = K x``), ``-(S B)^-1 diag(k2 + k1 slope) S[:, 5:7]`` under SMC, and ``g (E B)^-1 F`` for
the integral of ``e`` inside the ISMC/AISMC sliding variable. The AISMC adaptation is also paused
while any channel is saturated (by default), so the estimates do not learn the actuator limit as
a model error.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from morphsim.aircraft.parameters import check_shape
from morphsim.checks import finite_number
from morphsim.control.data import ControllerData, Scheduled
from morphsim.errors import ComputationError, InputError

__all__ = [
    "MAX_CONDITION",
    "MEASUREMENT_NAMES",
    "N_INPUTS",
    "N_STATES",
    "PAPER_AISMC",
    "AISMCGains",
    "AISMCLaw",
    "ControlLaw",
    "HInfLaw",
    "ISMCLaw",
    "IllConditionedError",
    "checked_inverse",
    "reaching_gain",
]
N_STATES, N_INPUTS = 7, 2
#: Default bound on the condition number of E B and S B.
MAX_CONDITION = 1e8
MEASUREMENT_NAMES = ("V", "alpha", "q", "theta", "h")


class IllConditionedError(ComputationError, np.linalg.LinAlgError):
    """E B (ISMC, AISMC) or S B (SMC) is singular or too badly conditioned to invert."""


def _copied(value):
    """A copy safe against later in-place changes; cheap for the scalars and small arrays a
    law's state is made of (a sample must stay far cheaper than the law itself)."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, (float, int, bool, str, tuple, type(None))):
        return value
    params = getattr(type(value), "__dataclass_params__", None)
    if params is not None and params.frozen:
        return value
    import copy

    return copy.deepcopy(value)


def _singular_values_2(M: np.ndarray) -> tuple[float, float]:
    """Largest and smallest singular value of a 2 x n (n >= 2) matrix, from its 2x2 Gram matrix.

    Closed form, much cheaper per sample than an SVD.
    """
    G = M @ M.T
    tr, det = float(G[0, 0] + G[1, 1]), float(G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0])
    root = math.sqrt(max(0.25 * tr * tr - det, 0.0))
    big = 0.5 * tr + root
    return math.sqrt(big), math.sqrt(max(det, 0.0) / big) if big > 0.0 else 0.0


def checked_inverse(
    M: np.ndarray, what: str, p: tuple[float, float], max_condition: float
) -> np.ndarray:
    """Inverse of a 2x2 matrix, or :class:`IllConditionedError` naming it, p and cond."""
    s_max, s_min = _singular_values_2(M)
    cond = s_max / s_min if s_min > 0.0 else math.inf
    if not cond <= max_condition:
        raise IllConditionedError(
            f"{what} = {M.tolist()} at (lambda, xi) = ({p[0]:g}, {p[1]:g}) has condition "
            f"number {cond:.3g} > {max_condition:.3g}; the law cannot invert it"
        )
    a, b, c, d = M[0, 0], M[0, 1], M[1, 0], M[1, 1]
    return np.array([[d, -b], [-c, a]]) / (a * d - b * c)


class ControlLaw(ABC):
    """Base class: measurement handling, trim scheduling, saturation and anti-windup.

    Parameters
    ----------
    data
        The scheduled model, gains and trim tables.
    max_condition
        Largest condition number accepted for E B / S B.

    Subclasses implement :meth:`_control` (``du`` from ``x``) and may add per-shape matrices
    (:meth:`_extra`), a sensitivity of ``du`` to the error integrals
    (:meth:`_integral_sensitivity`) and a post-sample update of their own states (:meth:`_update`).
    """

    def __init__(self, data: ControllerData, max_condition: float = MAX_CONDITION) -> None:
        if not isinstance(data, ControllerData):
            raise TypeError(f"data must be a ControllerData, not {type(data).__name__}")
        self.data = data
        self.max_condition = finite_number("max_condition", max_condition)
        self._key: tuple[float, float] | None = None
        self._sched: Scheduled | None = None
        self.reset()

    # State -------------------------------------------------------------------------------------
    def reset(self, integrals=None) -> None:
        """Clear the law's states; ``integrals`` = initial (int e_V, int e_h), default zero."""
        start = np.zeros(2) if integrals is None else np.array(integrals, dtype=float)
        if start.shape != (2,) or not np.all(np.isfinite(start)):
            raise InputError(f"integrals = {integrals!r} must be two finite numbers")
        self._integrals = start
        self._reset_law()

    def _reset_law(self) -> None:  # noqa: B027 (optional hook)
        """Reset subclass states."""

    #: Attributes that are configuration or caches, not state (see :meth:`get_state`).
    _NOT_STATE: ClassVar[frozenset[str]] = frozenset({"data", "_key", "_sched"})

    def get_state(self) -> dict:
        """A deep copy of everything :meth:`step` changes: integrators, surfaces, estimates.

        With :meth:`set_state` it lets a host roll the law back (FMI getFMUstate/setFMUstate,
        or evaluating a sample tentatively). The scheduled-matrix cache is left out; it is
        recomputed on demand.
        """
        return {k: _copied(v) for k, v in vars(self).items() if k not in self._NOT_STATE}

    def set_state(self, state: dict) -> None:
        """Restore a :meth:`get_state` snapshot (the snapshot itself is not aliased)."""
        unknown = set(state) - set(vars(self))
        if unknown:
            raise InputError(
                f"state has entries {sorted(unknown)} that {type(self).__name__} lacks"
            )
        for k, v in state.items():
            setattr(self, k, _copied(v))

    @property
    def integrals(self) -> np.ndarray:
        """Current (int e_V (m), int e_h (m s))."""
        return self._integrals.copy()

    # Scheduling --------------------------------------------------------------------------------
    def schedule(self, sweep_ratio: float, span_ratio: float) -> Scheduled:
        """Scheduled model, trim and law matrices at (lambda, xi); the last shape is cached."""
        key = (sweep_ratio, span_ratio)
        if key != self._key:
            d = self.data
            A, B, K = d.scheduled(sweep_ratio, span_ratio)
            alpha, elevator, throttle = d.trim(sweep_ratio, span_ratio)
            sched = Scheduled(
                sweep_ratio, span_ratio, A, B, K, alpha, np.array([elevator, throttle]), {}
            )
            sched.extra.update(self._extra(sched))
            self._key, self._sched = key, sched
        return self._sched

    def _extra(self, sched: Scheduled) -> dict:
        return {}

    # The sample --------------------------------------------------------------------------------
    def step(
        self,
        t: float,
        dt: float,
        measurements,
        sweep_ratio: float,
        span_ratio: float,
        V_ref: float | None = None,
        h_ref: float | None = None,
    ) -> tuple[float, float, dict]:
        """One sample of the law.

        Parameters
        ----------
        t
            Sample time, s (for the record; the laws are time invariant).
        dt
            Sample period, s (> 0): the integrators advance over it after this sample.
        measurements
            Aircraft state ``(V (m/s), alpha (rad), q (rad/s), theta (rad), h (m))``.
        sweep_ratio, span_ratio
            Current shape (lambda, xi), inside the envelope.
        V_ref, h_ref
            References; default ``data.V0_mps``, ``data.h0_m``.

        Returns
        -------
        elevator_rad, throttle_pct, diagnostics
            Saturated commands and a dict of per-sample values: ``x`` (7,), ``du`` (2,),
            ``u_command`` (2,) before saturation, ``saturated`` (2,) bool,
            ``integrators_frozen`` (2,) bool, plus the law's own entries.

        Raises
        ------
        ValueError
            Non-finite or misshapen inputs, dt <= 0, a shape outside the envelope.
        IllConditionedError
            E B or S B is too badly conditioned at this shape.
        """
        finite_number("time t", t)
        dt = finite_number("sample period dt", dt)
        if not dt > 0.0:
            raise InputError(f"sample period dt = {dt!r} s must be > 0")
        try:
            y = np.asarray(measurements, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"measurements {measurements!r} must be 5 numbers") from None
        if y.shape != (5,):
            raise InputError(
                f"measurements have shape {y.shape}; expected (5,) = {MEASUREMENT_NAMES}"
            )
        if not np.all(np.isfinite(y)):
            bad = int(np.flatnonzero(~np.isfinite(y))[0])
            name, value = MEASUREMENT_NAMES[bad], float(y[bad])
            raise InputError(f"measurement {name} = {value!r} is not finite")
        lam = finite_number("sweep ratio lambda", sweep_ratio)
        xi = finite_number("span ratio xi", span_ratio)
        check_shape(lam, xi)
        d = self.data
        V_ref = d.V0_mps if V_ref is None else finite_number("V_ref", V_ref)
        h_ref = d.h0_m if h_ref is None else finite_number("h_ref", h_ref)

        sched = self.schedule(lam, xi)
        a = sched.alpha_trim
        ints = self._integrals
        x = np.array([y[0] - V_ref, y[1] - a, y[2], y[3] - a, y[4] - h_ref, ints[0], ints[1]])
        du, diag = self._control(x, dt, sched)
        u_cmd = sched.u_trim + du
        u = np.minimum(np.maximum(u_cmd, d._lower), d._upper)
        hi, lo = u_cmd > d._upper, u_cmd < d._lower

        increment = dt * x[[0, 4]]
        frozen = self._pushes_further(self._integral_sensitivity(x, sched), increment, hi, lo)
        self._update(x, dt, sched, hi, lo)
        self._integrals = ints + np.where(frozen, 0.0, increment)
        diag.update(
            x=x,
            du=du,
            u_command=u_cmd,
            saturated=hi | lo,
            integrators_frozen=frozen,
            **self._late_diagnostics(),
        )
        return float(u[0]), float(u[1]), diag

    @staticmethod
    def _pushes_further(
        G: np.ndarray, increment: np.ndarray, hi: np.ndarray, lo: np.ndarray
    ) -> np.ndarray:
        """Per integrator: would its increment move a saturated channel further out?

        ``G[j, i]`` is the gain from integrator i to channel j.
        """
        if not (hi[0] or hi[1] or lo[0] or lo[1]):
            return np.zeros(2, bool)
        effect = G * increment  # (channel, integrator)
        return np.any((hi[:, None] & (effect > 0.0)) | (lo[:, None] & (effect < 0.0)), axis=0)

    @abstractmethod
    def _control(self, x: np.ndarray, dt: float, sched: Scheduled) -> tuple[np.ndarray, dict]:
        """``du`` (2,) and the law's diagnostics for the deviation state ``x``."""

    def _integral_sensitivity(self, x: np.ndarray, sched: Scheduled) -> np.ndarray:
        """Gain (2, 2) from the error integrals to ``du``; the equivalent control's by default."""
        return sched.K[:, 5:7]

    def _update(  # noqa: B027 (optional hook)
        self, x: np.ndarray, dt: float, sched: Scheduled, hi: np.ndarray, lo: np.ndarray
    ) -> None:
        """Advance the law's own states over ``dt`` after the sample (optional hook)."""

    def _late_diagnostics(self) -> dict:
        """Diagnostics known only after :meth:`_update`."""
        return {}


class HInfLaw(ControlLaw):
    """Gain-scheduled state feedback ``du = K(p) x`` (the paper's LFR-H-infinity law)."""

    def _control(self, x, dt, sched):
        return sched.K @ x, {}


@dataclass(frozen=True)
class AISMCGains:
    """Gains of eqs. (52)-(55): mu, delta (1/s with sign(s) := delta s), eta, epsilon."""

    mu: float
    delta: float
    eta: float
    epsilon: float

    def __post_init__(self) -> None:
        for name in ("mu", "delta"):
            if not finite_number(name, getattr(self, name)) > 0.0:
                raise InputError(f"{name} = {getattr(self, name)!r} must be > 0")
        for name in ("eta", "epsilon"):
            if not finite_number(name, getattr(self, name)) >= 0.0:
                raise InputError(f"{name} = {getattr(self, name)!r} must be >= 0")


#: The paper's eq. (71).
PAPER_AISMC = AISMCGains(mu=2.5, delta=200.0, eta=0.15, epsilon=0.10)
Surface = Literal["incremental", "absolute"]
Reaching = Literal["exponential", "euler"]


def reaching_gain(
    rate_per_s: float, dt: float, reaching: Reaching = "exponential", max_gain_dt: float = 1.0
) -> tuple[float, bool]:
    """Discrete reaching gain g (1/s) with ``s_k+1 = (1 - g dt) s_k`` and whether it was clipped.

    ``"exponential"`` samples ``s' = -rate s`` exactly, ``g dt = 1 - exp(-rate dt)`` in (0, 1)
    for every rate > 0 (never clipped); ``"euler"`` takes ``g = rate``, clipped at
    ``max_gain_dt / dt``.
    """
    if reaching == "exponential":
        return -math.expm1(-rate_per_s * dt) / dt, False
    bound = max_gain_dt / dt
    return (bound, True) if rate_per_s > bound else (rate_per_s, False)


class ISMCLaw(ControlLaw):
    """Integral sliding mode control, eq. (52) without adaptation.

    Sliding variable (eq. 26) with ``e = C x`` (y_ref = 0 in deviation coordinates)::

        s = -E(p) (x - x(0)) + F int_0^t e dtau,    E(p) = F C (A(p) + B(p) K(p))^-1

    E is eq. (50) corrected (notes.md, "Misprints"): from the matching condition (49),
    ``E (A + B K) = F C``. Computed pointwise from the scheduled TP model, it satisfies the
    condition exactly at every p, so the equivalent control is ``u_eq = K x``. The ``x(0)`` term
    makes ``s(0) = 0``, the standard ISM initialization: the motion starts on the surface and
    the reaching phase is removed.

    Control, with ``sign(s) := delta s`` (eq. 54) and ``f = mu``::

        du = (E B)^-1 [ -E A x + F e + g s ],   g = f delta

    so that ``s' = -E (A x + B du) + F e = -g s`` on the model.

    Parameters
    ----------
    data
        Controller data.
    mu, delta
        Gains of eq. (71): 2.5 and 200 1/s, so g = 500 1/s.
    surface
        How ``-E(p)(x - x(0))`` is formed while p varies:

        * ``"incremental"`` (default): ``int -E(p) dx``, accumulated per sample as
          ``E(p_k-1) (x_k - x_k-1)``. Then ``s' = -E x' + F e`` exactly, as eq. (45) assumes,
          also while morphing, and ``u = K x`` keeps ``s = 0``.
        * ``"absolute"``: ``E(p(t)) (x - x(0))``, eq. (26) read literally. While p varies,
          ``s' = -E' (x - x(0)) - E x' + F e``: the reaching term then reacts to the change of
          E, and ISMC no longer reproduces H-infinity during morphing unless x = x(0).

        Both are identical at a frozen shape.
    reaching
        How the continuous reaching dynamics ``s' = -r s``, ``r = f delta`` (1/s), are sampled:

        * ``"exponential"`` (default): exactly, as the zero-order-hold equivalent
          ``s_k+1 = exp(-r dt) s_k``, i.e. ``g = (1 - exp(-r dt)) / dt``. For every r > 0,
          ``0 < g dt < 1``: the sampled surface never overshoots, and a larger r (AISMC's
          adaptive f) always reaches faster, approaching deadbeat.
        * ``"euler"``: ``g = r`` as printed, ``s_k+1 = (1 - r dt) s_k``, clipped to
          ``g = min(r, max_gain_dt / dt)`` (``gain_clipped`` is reported). With the paper's
          r = 500 1/s and dt = 2 ms, ``r dt = 1`` is deadbeat already, so the adaptive part of
          f cannot act at all at the paper's period.
    max_gain_dt
        Bound on ``g dt`` of the ``"euler"`` form, in (0, 2) (stable below 2, monotone up to 1;
        default 1, deadbeat).
    max_condition
        Largest condition number of E B accepted.

    Notes
    -----
    E exists only where A(p) + B(p) K(p) is nonsingular, which a Hurwitz closed loop guarantees;
    where a real closed-loop eigenvalue approaches 0, ||E|| (diagnostic ``E_norm``) and hence
    the law's sensitivity to model error grow without bound.

    Sampling leaves a residual: over one period the plant moves with the held input, so
    ``s_k+1 - (1 - g dt) s_k`` is O(dt^2) and the ISMC differs from the sampled H-infinity law
    by O(dt) (tests/test_control.py measures it). On a plant integrated by forward Euler at the
    sample period the residual is zero and the two laws coincide to rounding.
    """

    def __init__(
        self,
        data: ControllerData,
        mu: float = PAPER_AISMC.mu,
        delta: float = PAPER_AISMC.delta,
        surface: Surface = "incremental",
        max_gain_dt: float = 1.0,
        max_condition: float = MAX_CONDITION,
        reseat_when_saturated: bool = True,
        reaching: Reaching = "exponential",
    ) -> None:
        self.reseat_when_saturated = bool(reseat_when_saturated)
        self.gains = AISMCGains(mu, delta, 0.0, 0.0)
        if surface not in ("incremental", "absolute"):
            raise InputError(f"surface = {surface!r} is not 'incremental' or 'absolute'")
        self.surface = surface
        if reaching not in ("exponential", "euler"):
            raise InputError(f"reaching = {reaching!r} is not 'exponential' or 'euler'")
        self.reaching = reaching
        g = finite_number("max_gain_dt", max_gain_dt)
        if not 0.0 < g < 2.0:
            raise InputError(f"max_gain_dt = {g!r} must lie in (0, 2) for a stable reaching law")
        self.max_gain_dt = g
        super().__init__(data, max_condition)

    def _reset_law(self) -> None:
        self._P = np.zeros(2)  # the -E dx part of s, accumulated
        self._J = np.zeros(2)  # int e dtau
        self._J_frozen = np.zeros(2, bool)
        self._x_prev: np.ndarray | None = None
        self._E_prev: np.ndarray | None = None
        self._x0: np.ndarray | None = None
        self._s = np.zeros(2)
        self._g = 0.0
        self._reseat = False

    def _extra(self, sched: Scheduled) -> dict:
        d = self.data
        FC = d.F @ d.C
        # E (A + B K) = F C, solved as (A + B K)^T E^T = (F C)^T.
        try:
            E = np.linalg.solve((sched.A + sched.B @ sched.K).T, FC.T).T
        except np.linalg.LinAlgError:
            raise IllConditionedError(
                f"A + B K is singular at (lambda, xi) = ({sched.sweep_ratio:g}, "
                f"{sched.span_ratio:g}): E = F C (A + B K)^-1 does not exist"
            ) from None
        EB = E @ sched.B
        EB_inv = checked_inverse(
            EB, "E B", (sched.sweep_ratio, sched.span_ratio), self.max_condition
        )
        E_B2 = E @ d.B2
        EB2_norm = (
            _singular_values_2(E_B2)[0] if E_B2.shape[1] >= 2 else float(np.linalg.norm(E_B2))
        )
        return {
            "E": E,
            "EB_inv": EB_inv,
            "EB2_norm": EB2_norm,
            "E_norm": float(np.linalg.norm(E)),
        }

    def _switching_gain(self, x: np.ndarray, sched: Scheduled) -> float:
        """``f`` of eq. (52)/(65); constant mu without adaptation."""
        return self.gains.mu

    def _control(self, x, dt, sched):
        ex, d = sched.extra, self.data
        if self._x_prev is None:
            self._x0 = x.copy()
            self._P = np.zeros(2)
        elif self.surface == "incremental":
            self._P = self._P + self._E_prev @ (x - self._x_prev)
        else:
            self._P = ex["E"] @ (x - self._x0)
        if self._reseat:
            # Anti-windup of the surface: while an actuator is saturated the applied u differs
            # from the law's, so s' = E B (K x - u) + ... winds up and the reaching term would
            # drive the actuator further into the limit. Re-seat the surface through the
            # current state instead (s = 0), as at t = 0.
            self._J = np.linalg.solve(d.F, self._P)
        s = d.F @ self._J - self._P
        e = d.C @ x
        f = self._switching_gain(x, sched)
        rate = f * self.gains.delta
        g, clipped = reaching_gain(rate, dt, self.reaching, self.max_gain_dt)
        # Eq. (52), (E B)^-1 [-E A x + F e + g s], rewritten with E (A + B K) = F C, which E
        # satisfies by construction: -E A x + F e = E B K x + F (e - C x). Identical in exact
        # arithmetic, but near the singular trim curve ||E|| reaches 1e5-1e8 and the printed
        # form subtracts two such terms; here only (E B)^-1 = K_I F^-1 (bounded) multiplies s.
        du = sched.K @ x + ex["EB_inv"] @ (d.F @ (e - d.C @ x) + g * s)
        self._s, self._g = s, g
        return du, {
            "s": s,
            "s_norm": math.hypot(s[0], s[1]),
            "switching_gain": f,
            "reaching_gain": g,
            "reaching_rate": rate,
            "gain_clipped": clipped,
            "E_norm": ex["E_norm"],
        }

    def _update(self, x, dt, sched, hi, lo):
        d = self.data
        increment = dt * (d.C @ x)
        G_J = self._g * (sched.extra["EB_inv"] @ d.F)
        self._J_frozen = self._pushes_further(G_J, increment, hi, lo)
        self._J = self._J + np.where(self._J_frozen, 0.0, increment)
        self._x_prev, self._E_prev = x, sched.extra["E"]
        self._reseat = self.reseat_when_saturated and bool(hi.any() or lo.any())

    def _late_diagnostics(self) -> dict:
        return {"surface_integral": self._J.copy(), "surface_integral_frozen": self._J_frozen}

    @property
    def sliding_variable(self) -> np.ndarray:
        """s at the last sample."""
        return self._s.copy()


class AISMCLaw(ISMCLaw):
    """Adaptive integral sliding mode control, eqs. (52), (54), (55).

    As :class:`ISMCLaw` with the switching gain

        f = mu + A_hat ||E x|| + w_hat ||E B2||,
        A_hat' = eta ||s|| ||E x||,   w_hat' = epsilon ||s|| ||E B2||,   A_hat(0) = w_hat(0) = 0,

    with ``||E x||`` (a vector norm) as in the proof, eqs. (65)-(67), not the printed
    ``||E|| |x|`` (notes.md). Norms are Euclidean (spectral for E B2). The estimates advance by
    forward Euler after each sample and are held while a channel is saturated unless
    ``adapt_when_saturated``. They only grow (eq. 55 has no leakage), so under a persistent
    disturbance they grow without bound; what limits their effect is the sampled reaching law:
    with the default exponential form ``g dt = 1 - exp(-f delta dt) < 1``, so a larger f
    reaches faster but never overshoots (at the paper's mu delta dt = 1, ISMC has g dt = 0.63,
    and AISMC's adaptation moves it towards 1). With ``reaching="euler"`` the printed gain is
    clipped at ``max_gain_dt / dt``, which the paper's mu delta already reaches at 2 ms, so the
    adaptation cannot act there.

    Parameters
    ----------
    data
        Controller data.
    gains
        mu, delta, eta, epsilon; default :data:`PAPER_AISMC` (eq. 71).
    surface, max_gain_dt, max_condition, reaching
        As :class:`ISMCLaw`.
    adapt_when_saturated
        Keep adapting while an actuator is saturated (default False).
    """

    def __init__(
        self,
        data: ControllerData,
        gains: AISMCGains = PAPER_AISMC,
        surface: Surface = "incremental",
        max_gain_dt: float = 1.0,
        adapt_when_saturated: bool = False,
        max_condition: float = MAX_CONDITION,
        reaching: Reaching = "exponential",
    ) -> None:
        if not isinstance(gains, AISMCGains):
            raise TypeError(f"gains must be an AISMCGains, not {type(gains).__name__}")
        self.adapt_when_saturated = bool(adapt_when_saturated)
        super().__init__(
            data, gains.mu, gains.delta, surface, max_gain_dt, max_condition, reaching=reaching
        )
        self.gains = gains

    def _reset_law(self) -> None:
        super()._reset_law()
        self.A_hat = 0.0
        self.w_hat = 0.0
        self._Ex_norm = 0.0

    def _switching_gain(self, x, sched):
        Ex = sched.extra["E"] @ x
        self._Ex_norm = math.hypot(Ex[0], Ex[1])
        return self.gains.mu + self.A_hat * self._Ex_norm + self.w_hat * sched.extra["EB2_norm"]

    def _control(self, x, dt, sched):
        du, diag = super()._control(x, dt, sched)
        diag.update(A_hat=self.A_hat, w_hat=self.w_hat, Ex_norm=self._Ex_norm)
        return du, diag

    def _update(self, x, dt, sched, hi, lo):
        super()._update(x, dt, sched, hi, lo)
        if self.adapt_when_saturated or not (hi.any() or lo.any()):
            s_norm = math.hypot(self._s[0], self._s[1])
            self.A_hat += dt * self.gains.eta * s_norm * self._Ex_norm
            self.w_hat += dt * self.gains.epsilon * s_norm * sched.extra["EB2_norm"]
