"""The *observers*: what a run reads from the FMUs at its communication points.

An observer (:class:`Observer`) is told the system and the number of communication points
before the run (:meth:`~Observer.start`), then sees every point after its exchange, when every
input is set and every output current (:meth:`~Observer.observe`). It must not set anything.

:class:`Recorder`, the default, keeps every output of every component (Real, Integer and
Boolean in one preallocated array, String apart); :func:`~morphsim.cosim.execution.simulate`
builds its result from the first one. Given the algorithm's
:class:`~morphsim.cosim.exchange.Readings`, it copies the values the exchange fetched (which
then fetches every output, each once the inputs it depends on are set) instead of asking the
FMUs again; alone, it fetches them itself, one get per component and type.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Protocol

import numpy as np

from morphsim.cosim.exchange import Readings, compile_steps, get_steps
from morphsim.cosim.system import CosimInputError, System, texts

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


class Recorder:
    """Every output of every component at every communication point, or the ``variables``
    named.

    Real, Integer, Boolean and Enumeration outputs are numbers in one array (an Integer is exact
    up to 2^53, a Boolean is 0 or 1); String outputs are kept apart, as text.

    Parameters
    ----------
    variables
        ``component.variable`` names of the outputs to keep; default every output. An output
        that nothing reads is then not fetched at all, so an FMU that computes it on demand (a
        derived output, say) does not compute it: a sweep that needs a few columns for its
        metrics runs faster.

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

    def __init__(self, variables: Iterable[str] | None = None) -> None:
        self.variables = None if variables is None else frozenset(variables)
        self.columns: list[str] = []
        self.types: list[str] = []
        self.times = np.empty(0)
        self.values = np.empty((0, 0))
        self.text_columns: list[str] = []
        self.texts: list[list[str]] = []
        self.count = 0
        self._readings = Readings()
        self._own = True  # fetch at every point (no exchange fills the readings)
        # (columns, array, places): values[k, columns] = array[places], one per source array
        self._copies: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._text_places: list[int] = []

    def start(self, system: System, points: int, readings: Readings | None = None) -> None:
        """Before the run, as :meth:`Observer.start`.

        Parameters
        ----------
        system, points
            As for :meth:`Observer.start`.
        readings
            The algorithm's readings (:attr:`~morphsim.cosim.algorithms.Algorithm.readings`) of
            an exchange that fetches every output (``record``): copied instead of fetched.
        """
        self.columns, self.types, self.text_columns = [], [], []
        numeric: list[tuple[int, str]] = []
        text: list[tuple[int, str]] = []
        kept = self.wanted(system)
        for i, s in enumerate(system.slaves):
            for kind in (*NUMERIC_TYPES, "String"):
                names = [o for o in s.outputs if s.types.get(o) == kind
                         and (kept is None or f"{s.name}.{o}" in kept)]  # fmt: skip
                if kind == "String":
                    text += [(i, o) for o in names]
                    self.text_columns += [f"{s.name}.{o}" for o in names]
                    continue
                numeric += [(i, o) for o in names]
                self.columns += [f"{s.name}.{o}" for o in names]
                self.types += [kind] * len(names)
        wanted = numeric + text
        self._own = readings is None or any(w not in readings.latest for w in wanted)
        if self._own:
            readings = self._fetcher(system, wanted)
        self._readings = readings
        self._copies = _copies([readings.latest[w] for w in numeric], readings)
        self._text_places = [readings.latest[w][1] for w in text]
        self.times = np.full(points, math.nan)
        self.values = np.full((points, len(self.columns)), math.nan)
        self.texts = []
        self.count = 0

    def wanted(self, system: System) -> frozenset[str] | None:
        """The ``component.variable`` names kept in ``system`` (None: every output), or
        :class:`~morphsim.cosim.system.CosimInputError` naming an unknown one and the valid
        ones."""
        if self.variables is None:
            return None
        known = {f"{s.name}.{o}" for s in system.slaves for o in s.outputs}
        unknown = sorted(self.variables - known)
        if unknown:
            raise CosimInputError(
                f"Recorder variables {unknown} are not outputs of the system; its outputs are "
                f"{sorted(known)}"
            )
        return self.variables

    @staticmethod
    def _fetcher(system: System, wanted: list[tuple[int, str]]) -> Readings:
        """Readings of ``wanted`` filled by one get per component and type of its own."""
        outputs: list[list[str]] = [[] for _ in system.slaves]
        for i, o in wanted:
            outputs[i].append(o)
        for i, s in enumerate(system.slaves):  # in the component's order of outputs
            outputs[i].sort(key=s.outputs.index)
        return compile_steps(system, get_steps(system, outputs)).readings

    def observe(self, t: float) -> None:
        k = self.count
        readings = self._readings
        if self._own or not readings.current:
            readings.refresh()
        self.times[k] = t
        row = self.values[k]
        for columns, array, places in self._copies:
            row[columns] = array.take(places)
        if self._text_places:
            text = readings.text
            self.texts.append(texts([text[p] for p in self._text_places]))
        self.count += 1


def _copies(places: list[tuple[str, int]], readings: Readings) -> list:
    """``(columns, array, places)`` copies from ``readings`` to a row of the numeric columns
    whose readings are at ``places``: one per source array (Reals, and the integer types), as
    index arrays, so that a point costs one take and one store per array."""
    groups: dict[str, tuple[list[int], list[int]]] = {}
    for column, (array, place) in enumerate(places):
        columns, where = groups.setdefault(array, ([], []))
        columns.append(column)
        where.append(place)
    return [
        (np.array(columns, dtype=np.intp), getattr(readings, array), np.array(where, dtype=np.intp))
        for array, (columns, where) in groups.items()
    ]
