"""The conventional sliding-mode baseline (the paper's ref. [7]): a constant surface, no integral.

:class:`SMCLaw` acts on the same 7-state deviation model, sampling, saturation and anti-windup as
every law (:mod:`morphsim.control.base`); its surface ``S`` comes from
:func:`morphsim.design.sliding.smc_surface`.

This module is part of the numpy-only core that the FMUs carry (:mod:`morphsim.util`).
"""

from __future__ import annotations

from operator import mul

from morphsim.checks import finite_number
from morphsim.control.base import ControlLaw
from morphsim.control.data import ControllerData
from morphsim.control.linalg import MAX_CONDITION, checked_inverse, matvec
from morphsim.errors import InputError

__all__ = ["SMCLaw"]


class SMCLaw(ControlLaw):
    """Conventional sliding mode control with a finite-time reaching law (paper's ref. [7]).

    ``sigma = S x`` with the constant surface ``S = data.smc_surface`` and, elementwise,

        du = (S B)^-1 [ -S A x - k1 |sigma|^r sat(sigma / phi) - k2 sigma ],

    so that ``sigma' = -k1 |sigma|^r sat(sigma / phi) - k2 sigma`` on the model: finite-time
    reaching (r < 1) outside the boundary layer |sigma| < phi, linear inside it (no chattering).
    The sliding motion on ``S x = 0`` is set by S alone; S must make it stable over the
    envelope (the synthesis' job), and S B(p) must be invertible.

    Parameters
    ----------
    data
        Controller data.
    k2
        Linear reaching rate, 1/s (default 20).
    phi
        Boundary-layer width in units of ``S x`` (default 0.01). With S scaled so that
        S B is about I, sigma is in input units (rad, %).
    k1
        Gain of the power term, units of sigma^(1-r) / s. Default ``k2 phi^(1-r) / (1 + r)``: its
        slope at the layer edge, ``(1 + r) k1 phi^(r-1)``, then equals k2, so the fastest
        linearized reaching rate is 2 k2 = 40 1/s, time constant 25 ms, about 12 samples at
        2 ms: well resolved by the sample rate.
    r
        Exponent in (0, 1), default 0.5.
    max_gain_dt
        The law raises ``ValueError`` at a sample whose ``dt (k2 + (1 + r) k1 phi^(r-1))``
        exceeds this (default 1), since the sampled reaching dynamics would overshoot.
    max_condition
        Largest condition number of S B accepted.
    """

    def __init__(
        self,
        data: ControllerData,
        k2: float = 20.0,
        phi: float = 0.01,
        k1: float | None = None,
        r: float = 0.5,
        max_gain_dt: float = 1.0,
        max_condition: float = MAX_CONDITION,
    ) -> None:
        self.r = finite_number("r", r)
        if not 0.0 < self.r < 1.0:
            raise InputError(f"r = {self.r!r} must lie in (0, 1)")
        self.k2 = finite_number("k2", k2)
        self.phi = finite_number("phi", phi)
        if not (self.k2 > 0.0 and self.phi > 0.0):
            raise InputError(f"k2 = {k2!r} and phi = {phi!r} must be > 0")
        self.k1 = (
            self.k2 * self.phi ** (1.0 - self.r) / (1.0 + self.r)
            if k1 is None
            else finite_number("k1", k1)
        )
        if not self.k1 >= 0.0:
            raise InputError(f"k1 = {self.k1!r} must be >= 0")
        self.max_gain_dt = finite_number("max_gain_dt", max_gain_dt)
        #: Largest linearized reaching rate, 1/s.
        self.max_rate = self.k2 + (1.0 + self.r) * self.k1 * self.phi ** (self.r - 1.0)
        super().__init__(data, max_condition)

    def _extra(self, sched):
        S = self.data.smc_surface
        SB_inv = checked_inverse(
            self.ns,
            self._rows(S @ sched.B),
            "S B",
            (sched.sweep_ratio, sched.span_ratio),
            self.max_condition,
            None if self.lanes is None else self.faults,
        )
        return {"SB_inv": SB_inv, "SA": self._rows(S @ sched.A)}

    def _reset_law(self) -> None:
        self._S = self.data.smc_surface.tolist()

    def _reaching(self, sigma):
        """The reaching term of one component of sigma (a float, or lanes)."""
        sat = self.ns.clip(sigma / self.phi, -1.0, 1.0)
        return self.k1 * abs(sigma) ** self.r * sat + self.k2 * sigma

    def _control(self, x, dt, sched):
        if dt * self.max_rate > self.max_gain_dt:
            raise InputError(
                f"SMC reaching rate {self.max_rate:.4g} 1/s times dt = {dt!r} s is "
                f"{dt * self.max_rate:.3g} > max_gain_dt = {self.max_gain_dt:g}: the sampled "
                "reaching law would overshoot; lower k1, k2 or dt"
            )
        rows = sched.rows
        sigma = matvec(self._S, x)
        SAx = matvec(rows["SA"], x)
        du = matvec(rows["SB_inv"], tuple(-a - self._reaching(g)
                                          for a, g in zip(SAx, sigma, strict=True)))  # fmt: skip
        diag = {"sigma": sigma, "sigma_norm": self.ns.hypot(sigma[0], sigma[1])}
        return du, {"diagnostics": diag}

    def _integral_sensitivity(self, x, sched):
        ns, S = self.ns, self._S
        # d/dsigma of the reaching term, per component and >= 0.
        M = []
        for row in S:
            a = abs(sum(map(mul, row, x)))
            slope = ns.where(
                a < self.phi,
                (1.0 + self.r) * self.k1 * a**self.r / self.phi,
                self.r * self.k1 * ns.maximum(a, self.phi) ** (self.r - 1.0),
            )
            M.append(((self.k2 + slope) * row[5], (self.k2 + slope) * row[6]))
        G = sched.rows["SB_inv"]
        return tuple(
            tuple(-(G[j][0] * M[0][i] + G[j][1] * M[1][i]) for i in (0, 1)) for j in (0, 1)
        )
