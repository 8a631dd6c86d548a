"""The paper's integral sliding mode laws, eq. (52): :class:`ISMCLaw` and :class:`AISMCLaw`.

* :class:`ISMCLaw`: the integral sliding mode law of eq. (52) without adaptation.
* :class:`AISMCLaw`: eq. (52) with the adaptive rates of eqs. (54)-(55).

Both share the gains of eqs. (52)-(55) (:class:`AISMCGains`, the paper's :data:`PAPER_AISMC`)
and the sampled reaching law (:func:`reaching_gain`); sampling, saturation and anti-windup are
every law's (:mod:`morphsim.control.base`).

This module is part of the numpy-only core that the FMUs carry (:mod:`morphsim.util`).
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import mul, sub
from typing import Literal

import numpy as np

from morphsim.checks import finite_number
from morphsim.control.antiwindup import NOT_FROZEN, integrated, pushes_further, unsaturated
from morphsim.control.base import ControlLaw
from morphsim.control.data import ControllerData, Scheduled
from morphsim.control.linalg import (
    MAX_CONDITION,
    IllConditionedError,
    checked_inverse,
    matvec,
    singular_values_2,
    unit_rows,
)
from morphsim.errors import InputError
from morphsim.numerics import FLOAT

__all__ = ["PAPER_AISMC", "AISMCGains", "AISMCLaw", "ISMCLaw", "reaching_gain"]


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
    rate_per_s, dt: float, reaching: Reaching = "exponential", max_gain_dt: float = 1.0, ns=FLOAT
):
    """Discrete reaching gain g (1/s) with ``s_k+1 = (1 - g dt) s_k`` and whether it was clipped.

    ``"exponential"`` samples ``s' = -rate s`` exactly, ``g dt = 1 - exp(-rate dt)`` in (0, 1)
    for every rate > 0 (never clipped); ``"euler"`` takes ``g = rate``, clipped at
    ``max_gain_dt / dt``. ``ns``: the math namespace of ``rate_per_s`` (lane arrays: ARRAY).
    """
    if reaching == "exponential":
        return -ns.expm1(-rate_per_s * dt) / dt, rate_per_s != rate_per_s  # never clipped
    bound = max_gain_dt / dt
    clipped = rate_per_s > bound
    return ns.where(clipped, bound, rate_per_s), clipped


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

    _STATE = ("_P", "_J", "_J_frozen", "_x_prev", "_E_prev", "_x0", "_s", "_g", "_reseat")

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
        #: None (the paper's law), or the ||E|| above which the surface is re-seated through
        #: the current state at every sample, as while saturated (the preview mode's setting)
        self.max_surface_norm: float | None = None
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
        z = self._zero
        self._P = (z, z)  # the -E dx part of s, accumulated
        self._J = (z, z)  # int e dtau
        self._J_frozen = (z != z, z != z)
        self._x_prev: tuple | None = None
        self._E_prev = None
        self._x0: tuple | None = None
        self._s = (z, z)
        self._g = z
        self._reseat = z != z
        d = self.data
        self._F = d.F.tolist()
        self._F_inv = np.linalg.inv(d.F).tolist()
        self._C = d.C.tolist()
        self._C_pick = unit_rows(d.C)  # e = C x: the paper's C picks the error integrals
        self._FC_T = (d.F @ d.C).T

    def _extra(self, sched: Scheduled) -> dict:
        d, ns = self.data, self.ns
        # E (A + B K) = F C, solved as (A + B K)^T E^T = (F C)^T (every lane at once).
        closed = sched.A + sched.B @ sched.K
        try:
            if closed.ndim == 2:  # one shape: no axes to swap
                E = np.linalg.solve(closed.T, self._FC_T).T
            else:
                E = np.swapaxes(np.linalg.solve(np.swapaxes(closed, -1, -2), self._FC_T), -1, -2)
        except np.linalg.LinAlgError:
            raise IllConditionedError(
                f"A + B K is singular at (lambda, xi) = ({sched.sweep_ratio}, "
                f"{sched.span_ratio}): E = F C (A + B K)^-1 does not exist"
            ) from None
        where = (sched.sweep_ratio, sched.span_ratio)
        faults = None if self.lanes is None else self.faults
        EB_inv = checked_inverse(
            ns, self._rows(E @ sched.B), "E B", where, self.max_condition, faults
        )
        E_B2 = self._rows(E @ d.B2)
        if len(E_B2[0]) >= 2:
            EB2_norm = singular_values_2(ns, E_B2)[0]
        else:
            EB2_norm = ns.sqrt(E_B2[0][0] * E_B2[0][0] + E_B2[1][0] * E_B2[1][0])
        E_rows = self._rows(E)
        F = self._F
        (a, b), (c, d) = EB_inv
        # (E B)^-1 F, the sums in the order sum() takes them (0 + first + second)
        G_J = (
            (0 + a * F[0][0] + b * F[1][0], 0 + a * F[0][1] + b * F[1][1]),
            (0 + c * F[0][0] + d * F[1][0], 0 + c * F[0][1] + d * F[1][1]),
        )
        return {
            "E": E_rows,
            "EB_inv": EB_inv,
            "G_J": G_J,  # times g: the integral of e's gain on du
            "EB2_norm": EB2_norm,
            "E_norm": ns.sqrt(sum(sum(map(mul, row, row)) for row in E_rows)),
        }

    def _switching_gain(self, x: tuple, sched: Scheduled, diag: dict):
        """``f`` of eq. (52)/(65), its own diagnostics put in ``diag``; constant mu without
        adaptation."""
        return self.gains.mu + self._zero

    def _control(self, x, dt, sched):
        ns, rows, ex = self.ns, sched.rows, sched.extra
        E = rows["E"]
        if self._x_prev is None:
            x0, P = x, (self._zero, self._zero)
        else:
            x0 = self._x0
            if self.surface == "incremental":
                dP = matvec(self._E_prev, tuple(map(sub, x, self._x_prev)))
                P = (self._P[0] + dP[0], self._P[1] + dP[1])
            else:
                P = matvec(E, tuple(map(sub, x, x0)))
        # Anti-windup of the surface: while an actuator is saturated the applied u differs
        # from the law's, so s' = E B (K x - u) + ... winds up and the reaching term would
        # drive the actuator further into the limit. Re-seat the surface through the current
        # state instead (s = 0), as at t = 0.
        J = self._J
        reseat = self._reseat
        if self.max_surface_norm is not None:  # the surface ill-defined: re-seated there too
            reseat = reseat | (ex["E_norm"] > self.max_surface_norm)
        if reseat is not False:  # a bool False (one run, not re-seating) or lane masks
            seated = matvec(self._F_inv, P)
            J = (ns.where(reseat, seated[0], J[0]), ns.where(reseat, seated[1], J[1]))
        FJ = matvec(self._F, J)
        s = (FJ[0] - P[0], FJ[1] - P[1])
        diag = {}
        f = self._switching_gain(x, sched, diag)
        rate = f * self.gains.delta
        g, clipped = reaching_gain(rate, dt, self.reaching, self.max_gain_dt, ns)
        # Eq. (52), (E B)^-1 [-E A x + F e + g s], rewritten with E (A + B K) = F C, which E
        # satisfies by construction: -E A x + F e = E B K x + F (e - C x), and e = C x. Near
        # the singular trim curve ||E|| reaches 1e5-1e8 and the printed form subtracts two
        # such terms; here only (E B)^-1 = K_I F^-1 (bounded) multiplies s.
        Kx = matvec(rows["K"], x)
        reach = matvec(rows["EB_inv"], (g * s[0], g * s[1]))
        du = (Kx[0] + reach[0], Kx[1] + reach[1])
        s_norm = ns.hypot(s[0], s[1])
        diag["s"], diag["s_norm"], diag["switching_gain"] = s, s_norm, f
        diag["reaching_gain"], diag["reaching_rate"], diag["gain_clipped"] = g, rate, clipped
        diag["E_norm"] = ex["E_norm"]
        return du, {"diagnostics": diag, "P": P, "J": J, "s": s, "g": g, "x0": x0}

    def _update(self, x, dt, sched, hi, lo, work):
        ns, g = self.ns, work["g"]
        e = self._C_pick(x) if self._C_pick is not None else matvec(self._C, x)
        increment = (dt * e[0], dt * e[1])
        if unsaturated(hi, lo):
            frozen = NOT_FROZEN
        else:
            G = sched.rows["G_J"]
            frozen = pushes_further(((g * G[0][0], g * G[0][1]), (g * G[1][0], g * G[1][1])),
                                    increment, hi, lo)  # fmt: skip
        J = integrated(ns, work["J"], increment, frozen)
        return {
            "_P": work["P"],
            "_J": J,
            "_J_frozen": frozen,
            "_x_prev": x,
            "_E_prev": sched.rows["E"],
            "_x0": work["x0"],
            "_s": work["s"],
            "_g": g,
            "_reseat": self.reseat_when_saturated & (hi[0] | hi[1] | lo[0] | lo[1]),
        }

    def _late_diagnostics(self, state, diag):
        diag["surface_integral"], diag["surface_integral_frozen"] = state["_J"], state["_J_frozen"]

    @property
    def sliding_variable(self) -> np.ndarray:
        """s at the last sample."""
        return np.array(self._s)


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

    _STATE = (*ISMCLaw._STATE, "A_hat", "w_hat", "_Ex_norm")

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
        self.A_hat = self._zero
        self.w_hat = self._zero
        self._Ex_norm = self._zero

    def _switching_gain(self, x, sched, diag):
        Ex = matvec(sched.rows["E"], x)
        Ex_norm = self.ns.hypot(Ex[0], Ex[1])
        diag["A_hat"], diag["w_hat"], diag["Ex_norm"] = self.A_hat, self.w_hat, Ex_norm
        return self.gains.mu + self.A_hat * Ex_norm + self.w_hat * sched.extra["EB2_norm"]

    def _update(self, x, dt, sched, hi, lo, work):
        state = super()._update(x, dt, sched, hi, lo, work)
        saturated = hi[0] | hi[1] | lo[0] | lo[1]
        ns = self.ns
        adapt = self.adapt_when_saturated | ns.logical_not(saturated)
        diag = work["diagnostics"]
        s_norm, Ex_norm = diag["s_norm"], diag["Ex_norm"]
        gains = self.gains
        rates = (
            dt * gains.eta * s_norm * Ex_norm,
            dt * gains.epsilon * s_norm * sched.extra["EB2_norm"],
        )
        held = NOT_FROZEN if adapt is True else (ns.logical_not(adapt),) * 2  # True: common
        state["A_hat"], state["w_hat"] = integrated(ns, (self.A_hat, self.w_hat), rates, held)
        state["_Ex_norm"] = Ex_norm
        return state
