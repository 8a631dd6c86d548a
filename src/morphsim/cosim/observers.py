"""The *observers*: what a run reads from the FMUs at its communication points.

An observer (:class:`Observer`) is told the system and the number of communication points
before the run (:meth:`~Observer.start`), then sees every point after its exchange, when every
input is set and every output current (:meth:`~Observer.observe`). It must not set anything.

:class:`Recorder`, the default, keeps every Real output of every component in preallocated
arrays; :func:`~morphsim.cosim.execution.simulate` builds its result from the first one.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from morphsim.cosim.system import Slave, System

__all__ = ["Observer", "Recorder"]


class Observer(Protocol):
    """What the execution calls on an observer, in this order."""

    def start(self, system: System, points: int) -> None:
        """Before the run: ``system`` will be observed at ``points`` communication points at
        most (fewer if the run fails)."""

    def observe(self, t: float) -> None:
        """At communication point ``t`` (s), after the exchange."""


class Recorder:
    """Every Real output of every component at every communication point, in arrays.

    Attributes
    ----------
    columns : list of str
        ``component.variable`` of each recorded output, in the system's order.
    times : numpy.ndarray
        The communication points (s), NaN beyond :attr:`count`.
    values : numpy.ndarray
        ``values[k, i]`` is output ``columns[i]`` at ``times[k]``.
    count : int
        The points recorded so far.
    """

    def __init__(self) -> None:
        self.columns: list[str] = []
        self.times = np.empty(0)
        self.values = np.empty((0, 0))
        self.count = 0
        self._refs: list[tuple[Slave, list[int]]] = []

    def start(self, system: System, points: int) -> None:
        self.columns = [f"{s.name}.{o}" for s in system.slaves for o in s.outputs if _is_real(s, o)]
        self._refs = [(s, [s.vr[o] for o in s.outputs if _is_real(s, o)]) for s in system.slaves]
        self.times = np.full(points, math.nan)
        self.values = np.full((points, len(self.columns)), math.nan)
        self.count = 0

    def observe(self, t: float) -> None:
        k = self.count
        self.times[k] = t
        col = 0
        for slave, vrs in self._refs:
            if vrs:
                self.values[k, col : col + len(vrs)] = slave.fmu.getReal(vrs)
                col += len(vrs)
        self.count += 1


def _is_real(slave: Slave, name: str) -> bool:
    return next(v.type for v in slave.md.modelVariables if v.name == name) == "Real"
