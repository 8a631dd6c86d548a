"""The *algorithms*: how a loaded :class:`~morphsim.cosim.system.System` exchanges and steps.

An algorithm (:class:`Algorithm`) has a :attr:`~Algorithm.name`, an
:meth:`~Algorithm.exchange` that propagates every connection once, a
:meth:`~Algorithm.step` that advances every FMU over one communication step from the same time,
and the :attr:`~Algorithm.readings` its exchange fetched (:mod:`morphsim.cosim.exchange`).

* :class:`GaussSeidel` (default): the connections are propagated in dependency order (an output
  is read only after the inputs it depends on, per the FMU's ModelStructure, have been set).
  Outputs without direct feedthrough break feedback loops; a loop of direct dependencies is an
  algebraic loop and is refused.
* :class:`Jacobi`: every connected output is read first, then every input set, so a
  direct-feedthrough output lags its inputs by one step (libcosim's fixed-step algorithm
  exchanges this way). Algebraic loops are not refused.

Each FMI call costs far more than its payload, so an exchange makes as few as its order allows
(:func:`gauss_seidel_steps`, :func:`jacobi_steps`): one get per FMU and type of all the outputs
it needs, one set per FMU and type of all its inputs, more only where a component's outputs
depend on inputs fed from outputs read after others of its own (a get per such level). With
``record`` the gets fetch every other output too, each once the inputs it depends on are set,
so that a :class:`~morphsim.cosim.observers.Recorder` copies them from the readings instead of
asking the FMUs again. A Real connection's SSP LinearTransformation is applied on the way.
"""

from __future__ import annotations

import ctypes
import itertools
import math
from collections.abc import Callable
from typing import NamedTuple, Protocol

from morphsim.cosim.exchange import (
    FMI2_WARNING,
    FUNCTIONS,
    Get,
    Put,
    Readings,
    c_function,
    compile_steps,
    failed,
    get_steps,
    get_type,
)
from morphsim.cosim.system import Connection, CosimInputError, System

#: What an exchange fetches besides the connected outputs: every other output (True), none
#: (False), or the ``component.variable`` names in a set.
Record = bool | frozenset[str]

_FMI2_TRUE = 1

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "GaussSeidel",
    "Jacobi",
    "Termination",
    "dependency_order",
    "gauss_seidel_steps",
    "jacobi_steps",
]


class Algorithm(Protocol):
    """What the execution needs of a coupling algorithm."""

    #: A human-readable name, recorded in the run's metadata.
    name: str
    #: What the last exchange fetched (current until the next step).
    readings: Readings

    def exchange(self) -> None:
        """Propagate every connection once (outputs to inputs)."""

    def step(self, t: float, h: float) -> Termination | None:
        """Advance every FMU from ``t`` (s) by ``h`` (s); a :class:`Termination` when one asks
        to end the run, else None."""


class Termination(NamedTuple):
    """An FMU ended the run: fmi2DoStep returned fmi2Discard with fmi2Terminated true.

    By FMI 2.0 this is a normal end, not a failure: ``time`` (s) is the FMU's last successful
    time (fmi2LastSuccessfulTime), ``component`` the one that asked. An FMU that has logged an
    error (fmi2Error or worse) in the run has failed instead.
    """

    component: str
    time: float


def _termination(slave, t: float, exc: Exception) -> Termination | None:
    """The request behind a failed doStep of ``slave`` from ``t``, if it is one."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2Discard, fmi2Error, fmi2LastSuccessfulTime, fmi2Terminated

    if not (isinstance(exc, FMICallException) and exc.status == fmi2Discard):
        return None
    # An FMU that reported an error in this run and then stops has failed, whatever its
    # fmi2Terminated says: pythonfmu 0.7 answers true after every discarded step.
    if any(status >= fmi2Error for status, _ in slave.messages):
        return None
    try:
        if not slave.fmu.getBooleanStatus(fmi2Terminated):
            return None
        time = float(slave.fmu.getRealStatus(fmi2LastSuccessfulTime))
    except Exception:  # an FMU without the status functions: a plain discard, a failure
        return None
    return Termination(slave.name, max(time, t))


class _FixedStep:
    """Every FMU steps from the same communication point, in the system's order."""

    name = ""

    def __init__(self, system: System, steps: list[Get | Put]) -> None:
        self.system = system
        self.steps = steps
        self._exchange = compile_steps(system, steps)
        self.readings = self._exchange.readings
        # fmi2DoStep called directly, as the exchange calls get and set: fmpy's wrapper
        # converts and checks its arguments in Python at every step.
        self._do_steps = [
            (s, c_function(s.fmu, "fmi2DoStep"), ctypes.c_void_p(s.fmu.component))
            for s in system.slaves
        ]

    def exchange(self) -> None:
        self._exchange()

    def step(self, t: float, h: float) -> Termination | None:
        self.readings.current = False  # the outputs move on; the readings do not
        at, by = ctypes.c_double(t), ctypes.c_double(h)
        for s, do_step, component in self._do_steps:
            status = do_step(component, at, by, _FMI2_TRUE)  # no FMU state set before t
            if status > FMI2_WARNING:
                exc = failed("fmi2DoStep", status)
                end = _termination(s, t, exc)
                if end is None:
                    raise exc
                return end  # the FMUs after it do not step: the run ends here
        return None


class GaussSeidel(_FixedStep):
    """Exchange in dependency order at each communication point, then step every FMU.

    The order (:attr:`order`) is computed once: nodes are connections; a connection into
    component C's input must precede every connection out of an output of C that depends on
    that input. The exchange's gets and sets (:attr:`steps`, :func:`gauss_seidel_steps`)
    respect it.

    Parameters
    ----------
    system
        The loaded system.
    record
        Also fetch every output that no connection reads (True), or those named
        (``component.variable``), for a :class:`~morphsim.cosim.observers.Recorder`.
    """

    name = "Gauss-Seidel in dependency order"

    def __init__(self, system: System, record: Record = False) -> None:
        self.order = dependency_order(system)
        super().__init__(system, gauss_seidel_steps(system, self.order, record))


class Jacobi(_FixedStep):
    """Read every connected output, then set every input: no ordering, one-step feedthrough lag.

    Algebraic loops are not refused (each exchange reads values set at the previous one). With
    ``record``, the outputs that depend on a connected input are read once more after the sets
    (:func:`jacobi_steps`), so that the record holds what the FMUs show after the exchange.
    """

    name = "Jacobi"

    def __init__(self, system: System, record: Record = False) -> None:
        super().__init__(system, jacobi_steps(system, record))


def dependency_order(system: System) -> list[Connection]:
    """The system's connections so that each comes after every one feeding an input that its
    output depends on directly; :class:`~morphsim.cosim.system.CosimInputError` on a cycle."""
    slaves = system.slaves
    conns = system.connections
    # edges: i -> j if connection i feeds an input that the output carried by j depends on
    after: list[set[int]] = [set() for _ in conns]
    for i, c in enumerate(conns):
        for j, d in enumerate(conns):
            if d.source == c.target and c.target_variable in slaves[d.source].depends.get(
                d.source_variable, []
            ):
                after[i].add(j)
    order, state = [], [0] * len(conns)  # 0 new, 1 visiting, 2 done

    def visit(i: int) -> None:
        if state[i] == 1:
            raise CosimInputError(
                f"algebraic loop through {conns[i]}: every output on it depends directly on "
                "its inputs"
            )
        if state[i] == 2:
            return
        state[i] = 1
        # j must come after i: visit successors first, then prepend i (reverse post-order)
        for j in after[i]:
            visit(j)
        state[i] = 2
        order.append(i)

    for i in range(len(conns)):
        visit(i)
    order.reverse()
    return [conns[i] for i in order]


def _fetched(system: System, record: Record) -> list[list[str]]:
    """Per slave, the outputs an exchange fetches, in the slave's order: every connected one,
    and with ``record`` every other one too (True), or those it names."""
    connected = {(c.source, c.source_variable) for c in system.connections}

    def fetched(i: int, name: str, o: str) -> bool:
        if record is True or (i, o) in connected:
            return True
        return bool(record) and f"{name}.{o}" in record

    return [[o for o in s.outputs if fetched(i, s.name, o)] for i, s in enumerate(system.slaves)]


def _puts(connections: list[Connection]) -> list[Put]:
    """One Put per target slave and type of ``connections`` (each in the order given)."""
    groups: dict[tuple[int, str], list[Connection]] = {}
    for c in connections:
        groups.setdefault((c.target, c.type), []).append(c)
    return [Put(t, kind, groups[t, kind]) for t, kind in sorted(groups, key=_slave_type)]


def _slave_type(key: tuple[int, str]) -> tuple[int, int]:
    return key[0], list(FUNCTIONS).index(key[1])


def jacobi_steps(system: System, record: Record = False) -> list[Get | Put]:
    """Jacobi's exchange: every fetched output read, then every input set, one call per slave
    and type each; with ``record``, then the outputs that depend on a connected input again
    (their values after the sets)."""
    fetched = _fetched(system, record)
    fed = {(c.target, c.target_variable) for c in system.connections}
    connected = {(c.source, c.source_variable) for c in system.connections}
    before, after = [], []
    for i, names in enumerate(fetched):
        depends = system.slaves[i].depends
        moves = {o for o in names if any((i, d) in fed for d in depends.get(o, ()))}
        before.append([o for o in names if (i, o) in connected or o not in moves])
        after.append([o for o in names if o in moves] if record else [])
    return [*get_steps(system, before), *_puts(system.connections), *get_steps(system, after)]


def gauss_seidel_steps(
    system: System, order: list[Connection], record: Record = False
) -> list[Get | Put]:
    """The Gauss-Seidel exchange in as few gets and sets as ``order`` allows.

    Every fetched output has a *level*: 0 when it depends on no connected input, else one more
    than the highest level of the outputs feeding the inputs it depends on. A stage per level
    sets the inputs its gets need, then gets the level's outputs, one call per slave and type;
    a last stage sets the inputs that no fetched output depends on. Levels are then merged
    where a slave's outputs can be read together without reading one before an input it
    depends on is set, or after an input it feeds needs it (so a slave whose outputs all depend
    on nothing is read once). Each input is set, one call per slave and type, at the latest
    stage before the first get that needs it.

    Parameters
    ----------
    system
        The loaded system.
    order
        Its connections in dependency order (:func:`dependency_order`, which refuses
        algebraic loops).
    record
        Also fetch the outputs no connection reads (each once its inputs are set): every one
        (True), or those named (``component.variable``).
    """
    slaves = system.slaves
    fetched = _fetched(system, record)
    into: dict[tuple[int, str], list[Connection]] = {}
    for c in order:
        into.setdefault((c.target, c.target_variable), []).append(c)
    nodes = [(i, o) for i, names in enumerate(fetched) for o in names]
    # Outputs feeding an output (through the inputs it depends on), and fed by it.
    pred: dict[tuple[int, str], set[tuple[int, str]]] = {n: set() for n in nodes}
    succ: dict[tuple[int, str], set[tuple[int, str]]] = {n: set() for n in nodes}
    for i, o in nodes:
        for d in slaves[i].depends.get(o, ()):
            for c in into.get((i, d), ()):
                pred[i, o].add((c.source, c.source_variable))
                succ[c.source, c.source_variable].add((i, o))
    level: dict[tuple[int, str], int] = {}

    def visit(node: tuple[int, str]) -> int:
        # Acyclic: a cycle would be an algebraic loop, which dependency_order refused.
        if node not in level:
            level[node] = 1 + max((visit(p) for p in pred[node]), default=-1)
        return level[node]

    for node in nodes:
        visit(node)
    _merge_levels(system, nodes, pred, succ, level)
    # Each connection is set at a stage in [its source's level + 1, the first level that needs
    # it]; per target slave and type, as few stages as cover them all (earliest deadline first).
    need = []
    for c in order:
        users = [level[c.target, o] for o in fetched[c.target]
                 if c.target_variable in slaves[c.target].depends.get(o, ())]  # fmt: skip
        need.append(min(users, default=math.inf))
    stage_of: list[float] = [math.inf] * len(order)
    groups: dict[tuple[int, str], list[int]] = {}
    for k, c in enumerate(order):
        groups.setdefault((c.target, c.type), []).append(k)
    for members in groups.values():
        pending = sorted(members, key=need.__getitem__)
        while pending:
            stage = need[pending[0]]
            for k in pending:
                if level[order[k].source, order[k].source_variable] < stage:
                    stage_of[k] = stage
            pending = [k for k in pending if stage_of[k] != stage]
    steps: list[Get | Put] = []
    for stage in sorted({*level.values(), *stage_of}):
        steps += _puts([c for k, c in enumerate(order) if stage_of[k] == stage])
        at = [[o for o in names if level.get((i, o)) == stage] for i, names in enumerate(fetched)]
        steps += get_steps(system, at)
    return steps


def _merge_levels(system: System, nodes: list, pred: dict, succ: dict, level: dict) -> None:
    """Move a slave's outputs of one type and level to another level of that slave and type
    where that breaks no dependency, while a move merges two groups (one get fewer)."""
    groups: dict[tuple[int, str], dict[int, list]] = {}
    for node in nodes:
        key = (node[0], get_type(system.slaves[node[0]].types[node[1]]))
        groups.setdefault(key, {}).setdefault(level[node], []).append(node)

    def fits(members: list, at: int) -> bool:
        return all(
            all(level[p] < at for p in pred[n]) and all(level[q] > at for q in succ[n])
            for n in members
        )

    def merge_one() -> bool:
        for by_level in groups.values():
            for low, high in itertools.pairwise(sorted(by_level)):
                for source, target in ((low, high), (high, low)):
                    if fits(by_level[source], target):
                        for n in by_level[source]:
                            level[n] = target
                        by_level[target] += by_level.pop(source)
                        return True
        return False

    while merge_one():
        pass


#: The algorithms by the name :func:`morphsim.cosim.execution.simulate` takes.
#: Each takes the system and ``record`` (also fetch every output, for a Recorder).
ALGORITHMS: dict[str, Callable[..., Algorithm]] = {
    "gauss-seidel": GaussSeidel,
    "jacobi": Jacobi,
}
