"""The morphing manoeuvre: a shape (lambda, xi) moved along a straight line in a given time.

The paper (Section V, Fig. 5) morphs from (lambda, xi) = (0, 0.8) to (1, 0) over 10 s, starting at
t = 10 s, and does not print the profile. :class:`MorphingSchedule` moves both ratios along the
straight line between the two shapes with a normalized progress ``s(tau)``, ``tau = (t - start) /
duration`` in [0, 1]:

* ``"quintic"`` (default): ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``. Rate and acceleration vanish at
  both ends, so the shape is C2 in time: the morphing loads of eq. (14), which involve the
  accelerations, start and stop without a jump.
* ``"cubic"``: ``s = 3 tau^2 - 2 tau^3``. Zero rate at both ends (C1); the acceleration jumps by
  ``6 / duration^2`` (times the shape change) at the start and at the end.
* ``"linear"``: ``s = tau``. Constant rate (C0): the rate jumps at both ends and the acceleration,
  a Dirac impulse there, is reported as zero; for comparison only.

Before the start and after the end the shape is held with zero rate and acceleration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from morphsim.aircraft.dynamics import MorphingState
from morphsim.aircraft.parameters import check_shape
from morphsim.checks import finite_number
from morphsim.errors import InputError
from morphsim.numerics import FLOAT

__all__ = [
    "PAPER_DURATION_S",
    "PAPER_END_SHAPE",
    "PAPER_START_S",
    "PAPER_START_SHAPE",
    "PROFILES",
    "MorphingSchedule",
    "Profile",
    "morph_at",
]

Profile = Literal["quintic", "cubic", "linear"]
PROFILES: tuple[str, ...] = ("quintic", "cubic", "linear")

#: The paper's manoeuvre: (0, 0.8) -> (1, 0) over 10 s from t = 10 s.
PAPER_START_S = 10.0
PAPER_DURATION_S = 10.0
PAPER_START_SHAPE = (0.0, 0.8)
PAPER_END_SHAPE = (1.0, 0.0)


def _progress(profile: str, tau: float) -> tuple[float, float, float]:
    """``s(tau)`` and its first and second derivatives with respect to tau, for tau in [0, 1]."""
    if profile == "quintic":
        t2 = tau * tau
        return (
            t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)),
            30.0 * t2 * (1.0 - tau) ** 2,
            60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau),
        )
    if profile == "cubic":
        return tau * tau * (3.0 - 2.0 * tau), 6.0 * tau * (1.0 - tau), 6.0 - 12.0 * tau
    return tau, 1.0, 0.0  # linear


def _shape(name: str, shape) -> tuple[float, float]:
    try:
        lam, xi = shape
    except (TypeError, ValueError):
        raise InputError(f"{name} shape {shape!r} must be a pair (lambda, xi)") from None
    lam, xi = finite_number(f"{name} lambda", lam), finite_number(f"{name} xi", xi)
    try:
        check_shape(lam, xi)
    except ValueError as exc:
        raise InputError(f"{name} shape: {exc}") from None
    return lam, xi


@dataclass(frozen=True)
class MorphingSchedule:
    """Straight-line morphing from ``start`` to ``end`` over [start_s, start_s + duration_s].

    Parameters
    ----------
    start_s
        Time the morphing begins, s (finite).
    duration_s
        Duration of the morphing, s (finite, > 0).
    start, end
        Shapes (lambda, xi) before and after; both inside the envelope lambda in [0, 1],
        xi in [0, 0.8]. Every intermediate shape is too, since the envelope is a box.
    profile
        ``"quintic"`` (C2, default), ``"cubic"`` (C1) or ``"linear"`` (C0); see the module
        docstring.

    The defaults are the paper's manoeuvre (Section V).

    Examples
    --------
    >>> m = MorphingSchedule()(15.0)
    >>> round(m.sweep_ratio, 6), round(m.span_ratio, 6)
    (0.5, 0.4)
    """

    start_s: float = PAPER_START_S
    duration_s: float = PAPER_DURATION_S
    start: tuple[float, float] = PAPER_START_SHAPE
    end: tuple[float, float] = PAPER_END_SHAPE
    profile: Profile = "quintic"

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_s", finite_number("start_s", self.start_s))
        duration = finite_number("duration_s", self.duration_s)
        if not duration > 0.0:
            raise InputError(f"duration_s = {duration!r} s must be > 0")
        object.__setattr__(self, "duration_s", duration)
        object.__setattr__(self, "start", _shape("start", self.start))
        object.__setattr__(self, "end", _shape("end", self.end))
        if self.profile not in PROFILES:
            raise InputError(
                f"profile = {self.profile!r} is not one of {', '.join(map(repr, PROFILES))}"
            )

    @property
    def end_s(self) -> float:
        """Time the morphing ends, s."""
        return self.start_s + self.duration_s

    def __call__(self, t: float) -> MorphingState:
        """The shape and its first and second time derivatives (1/s, 1/s^2) at time ``t`` (s)."""
        t = finite_number("time t", t)
        (l0, x0), (l1, x1) = self.start, self.end
        return MorphingState(
            *morph_at(FLOAT, t, self.start_s, self.duration_s, l0, x0, l1, x1, self.profile)
        )


def morph_at(ns, t, start_s, duration_s, l0, x0, l1, x1, profile: str) -> tuple:
    """The kernel of :meth:`MorphingSchedule.__call__` over a math namespace
    (:mod:`morphsim.numerics`): (lambda, xi, their rates (1/s), their accelerations (1/s^2))
    at time ``t`` (s); the schedule's values may be lane arrays (a batch of schedules)."""
    tau = (t - start_s) / duration_s
    before, after = tau <= 0.0, tau >= 1.0
    if ns.name != "array" and (before or after):  # one schedule, held: its end shapes
        return (l0, x0, 0.0, 0.0, 0.0, 0.0) if before else (l1, x1, 0.0, 0.0, 0.0, 0.0)
    s, ds, dds = _progress(profile, ns.clip(tau, 0.0, 1.0))
    dl, dx = l1 - l0, x1 - x0
    r1, r2 = 1.0 / duration_s, 1.0 / duration_s**2
    # Clip against rounding so the shape never leaves the envelope by an ulp.
    lam = ns.clip(l0 + dl * s, ns.minimum(l0, l1), ns.maximum(l0, l1))
    xi = ns.clip(x0 + dx * s, ns.minimum(x0, x1), ns.maximum(x0, x1))
    moving = [dl * ds * r1, dx * ds * r1, dl * dds * r2, dx * dds * r2]
    if ns.name != "array":  # one schedule, moving (held ones returned above)
        return (lam, xi, *moving)
    held = before | after

    def pick(value, first, last):
        return ns.where(before, first, ns.where(after, last, value))

    return (
        pick(lam, l0, l1),
        pick(xi, x0, x1),
        *(ns.where(held, 0.0, v) for v in moving),
    )
