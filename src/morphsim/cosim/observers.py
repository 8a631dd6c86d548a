"""The *observers*: what a run reads from the FMUs at its communication points.

An observer (:class:`Observer`) is told the system and the number of communication points
before the run (:meth:`~Observer.start`), then sees every point after its exchange, when every
input is set and every output current (:meth:`~Observer.observe`). It must not set anything.

:class:`Recorder`, the default, keeps every output of every component (Real, Integer and
Boolean in one preallocated array, String apart); :func:`~morphsim.cosim.execution.simulate`
builds its result from the first one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from morphsim.cosim.system import System, texts

__all__ = ["NUMERIC_TYPES", "Observer", "Recorder"]


class Observer(Protocol):
    """What the execution calls on an observer, in this order."""

    def start(self, system: System, points: int) -> None:
        """Before the run: ``system`` will be observed at ``points`` communication points at
        most (fewer if the run fails)."""

    def observe(self, t: float) -> None:
        """At communication point ``t`` (s), after the exchange."""


#: Output types a :class:`Recorder` keeps as numbers in :attr:`Recorder.values` (Boolean as 0/1,
#: an Enumeration as its item's value).
NUMERIC_TYPES = ("Real", "Integer", "Boolean", "Enumeration")
#: The FMI 2.0 getter of each recorded type (an Enumeration is read as an Integer).
_GETTERS = {"Enumeration": "getInteger"}


class Recorder:
    """Every output of every component at every communication point.

    Real, Integer, Boolean and Enumeration outputs are numbers in one array (an Integer is exact
    up to 2^53, a Boolean is 0 or 1); String outputs are kept apart, as text.

    Attributes
    ----------
    columns : list of str
        ``component.variable`` of each numeric output: per component, by type, in its order.
    types : list of str
        The FMI type of each of :attr:`columns`.
    times : numpy.ndarray
        The communication points (s), NaN beyond :attr:`count`.
    values : numpy.ndarray
        ``values[k, i]`` is output ``columns[i]`` at ``times[k]``.
    text_columns : list of str
        ``component.variable`` of each String output.
    texts : list of list of str
        ``texts[k][i]`` is output ``text_columns[i]`` at ``times[k]``.
    count : int
        The points recorded so far.
    """

    def __init__(self) -> None:
        self.columns: list[str] = []
        self.types: list[str] = []
        self.times = np.empty(0)
        self.values = np.empty((0, 0))
        self.text_columns: list[str] = []
        self.texts: list[list[str]] = []
        self.count = 0
        self._numeric: list[tuple[Callable[[list[int]], list], list[int], int, int]] = []
        self._text: list[tuple[Callable[[list[int]], list], list[int]]] = []

    def start(self, system: System, points: int) -> None:
        self.columns, self.types, self.text_columns = [], [], []
        self._numeric, self._text = [], []
        for s in system.slaves:
            for kind in (*NUMERIC_TYPES, "String"):
                names = [o for o in s.outputs if s.types.get(o) == kind]
                if not names:
                    continue
                get = getattr(s.fmu, _GETTERS.get(kind, f"get{kind}"))
                vrs = [s.vr[o] for o in names]
                if kind == "String":
                    self._text.append((get, vrs))
                    self.text_columns += [f"{s.name}.{o}" for o in names]
                    continue
                self._numeric.append((get, vrs, len(self.columns), len(self.columns) + len(vrs)))
                self.columns += [f"{s.name}.{o}" for o in names]
                self.types += [kind] * len(names)
        self.times = np.full(points, math.nan)
        self.values = np.full((points, len(self.columns)), math.nan)
        self.texts = []
        self.count = 0

    def observe(self, t: float) -> None:
        k = self.count
        self.times[k] = t
        for get, vrs, a, b in self._numeric:
            self.values[k, a:b] = get(vrs)
        if self._text:
            row: list[str] = []
            for get, vrs in self._text:
                row += texts(get(vrs))
            self.texts.append(row)
        self.count += 1
