"""The reference a shaped law flies to a new command: a quintic transition, as long as the
actuators' margins at the current shape need.

A commanded channel (airspeed or altitude) moves to each new command value along the quintic
from its current value, rate and acceleration to the command with zero rate and acceleration
(:func:`transition`): smooth in position, rate and acceleration, and there exactly at its end,
with no tail to settle. Its duration (:func:`transition_time`) is the shortest that keeps the
channel's acceleration within its limit (``limit``: the vertical acceleration of a climb, peak
``5.774 |dh| / T^2``; the acceleration along the path of a speed change, peak
``1.875 |dV| / T``) and the inputs its feedforward asks for within a fraction of the margins
between the current trim and the actuator limits (each term alone; together they may use
more):

* a climb's vertical acceleration, both ways, against the elevator and throttle per m/s^2;
  its climb rate, one way (peak ``1.875 |dh| / T``), per m/s;
* a speed change's acceleration, one way, per m/s^2.

A duration that follows from a limit, rather than a fixed one, lets a command that moves on (a
ramp, re-planned at each sample) be followed closely where it is slow, and as fast as the limit
allows where it is not.

Near the singular curve of the shape envelope the elevator moves the flight path little (10 deg
per m/s^2 at (0.7, 0.2) against 0.6 at (1, 0)), so a climb there takes longer rather than
saturating the elevator and overshooting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from morphsim.errors import InputError

__all__ = [
    "PEAK_ACCELERATION",
    "PEAK_RATE",
    "Transition",
    "transition",
    "transition_time",
]

#: The normalized quintic ``10 s^3 - 15 s^4 + 6 s^5``'s peak acceleration and rate, per unit
#: change over unit time.
PEAK_ACCELERATION = 10.0 * math.sqrt(3.0) / 3.0
PEAK_RATE = 1.875
#: The longest transition, s: a channel whose margins vanish (on the singular curve) moves no
#: slower than this.
LONGEST_S = 3600.0
#: The shortest transition, s: the pitch rate's rate follows the reference's third derivative.
SHORTEST_S = 1.0


@dataclass(frozen=True)
class Transition:
    """A quintic from ``start_s`` over ``duration_s`` to ``target``: ``coefficients`` of
    ``tau = t - start_s`` (ascending powers); held at ``target`` afterwards."""

    start_s: float
    duration_s: float
    target: float
    coefficients: tuple[float, ...]

    def at(self, t: float) -> tuple[float, float, float, float]:
        """Value and its first three time derivatives at ``t`` (s)."""
        tau = t - self.start_s
        if tau >= self.duration_s:
            return (self.target, 0.0, 0.0, 0.0)
        tau = max(tau, 0.0)
        c0, c1, c2, c3, c4, c5 = self.coefficients
        p = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        v = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        a = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
        j = 6 * c3 + tau * (24 * c4 + tau * 60 * c5)
        return (p, v, a, j)


def transition(start_s: float, value: float, rate: float, acceleration: float, target: float,
               duration_s: float) -> Transition:  # fmt: skip
    """The quintic from ``(value, rate, acceleration)`` at ``start_s`` to ``target`` at rest
    after ``duration_s`` (> 0)."""
    T = float(duration_s)
    if not (math.isfinite(T) and T > 0.0):
        raise InputError(f"duration_s = {duration_s!r} must be > 0")
    d = target - value
    v0, a0 = rate, acceleration
    c3 = (20.0 * d - 12.0 * v0 * T - 3.0 * a0 * T * T) / (2.0 * T**3)
    c4 = (-30.0 * d + 16.0 * v0 * T + 3.0 * a0 * T * T) / (2.0 * T**4)
    c5 = (12.0 * d - 6.0 * v0 * T - a0 * T * T) / (2.0 * T**5)
    return Transition(float(start_s), T, float(target), (value, v0, 0.5 * a0, c3, c4, c5))


def _allowed(fraction: float, margins: tuple[float, float], per_unit: float) -> float:
    """The largest rate of a quantity whose unit costs ``per_unit`` of an input with
    ``margins`` (the room one way, or the smaller of both): ``fraction`` of the room."""
    if per_unit == 0.0:
        return math.inf
    return fraction * max(min(margins), 0.0) / abs(per_unit)


def transition_time(
    change: float,
    limit: float,
    fraction: float,
    accelerations: tuple[tuple[float, tuple[float, float]], ...] = (),
    rates: tuple[tuple[float, tuple[float, float]], ...] = (),
    acceleration_power: int = 2,
) -> float:
    """The duration of a transition by ``change`` (module docstring): the shortest that keeps
    its peak acceleration within ``limit`` and the inputs within ``fraction`` of their
    margins, at least :data:`SHORTEST_S` and at most :data:`LONGEST_S`.

    ``accelerations`` and ``rates`` pair each input's cost per unit of the channel's
    acceleration or rate (its feedforward) with the margins it may use (both directions for
    an acceleration the quintic asks for both ways, the move's direction for one it asks for
    one way). ``acceleration_power``: 2 where the acceleration is the channel's second
    derivative (the altitude's: the quintic's acceleration, both ways), 1 where it is the
    first (the airspeed's: the quintic's rate, one way)."""
    size = abs(change)

    def needed(a: float, power: int) -> float:
        """The duration whose peak ``power``-th derivative is ``a``."""
        if not a > 0:
            return LONGEST_S
        if power == 2:
            return math.sqrt(PEAK_ACCELERATION * size / a)
        return PEAK_RATE * size / a

    T = max(SHORTEST_S, needed(limit, acceleration_power))
    for per_unit, margins in accelerations:
        T = max(T, needed(_allowed(fraction, margins, per_unit), acceleration_power))
    for per_unit, margins in rates:
        T = max(T, needed(_allowed(fraction, margins, per_unit), 1))
    return min(T, LONGEST_S)
