"""The *algorithms*: how a loaded :class:`~morphsim.cosim.system.System` exchanges and steps.

An algorithm (:class:`Algorithm`) has a :attr:`~Algorithm.name`, an
:meth:`~Algorithm.exchange` that propagates every connection once and a
:meth:`~Algorithm.step` that advances every FMU over one communication step from the same time.

* :class:`GaussSeidel` (default): the connections are propagated in dependency order (an output
  is read only after the inputs it depends on, per the FMU's ModelStructure, have been set).
  Outputs without direct feedthrough break feedback loops; a loop of direct dependencies is an
  algebraic loop and is refused.
* :class:`Jacobi`: every connected output is read first, then every input set, so a
  direct-feedthrough output lags its inputs by one step (libcosim's fixed-step algorithm
  exchanges this way). Algebraic loops are not refused.

Both move the values in batches (:func:`batches`): consecutive connections between the same two
components travel in one get/set pair, since the exchange runs every step and each FMI call
costs far more than its payload.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple, Protocol

from morphsim.cosim.system import Connection, CosimInputError, System

__all__ = ["ALGORITHMS", "Algorithm", "Batch", "GaussSeidel", "Jacobi", "batches"]

#: The FMI 2.0 get/set pair of each connection type, by method name on an fmpy FMU2Slave.
_ACCESSORS = {"Real": ("getReal", "setReal")}


class Algorithm(Protocol):
    """What the execution needs of a coupling algorithm."""

    #: A human-readable name, recorded in the run's metadata.
    name: str

    def exchange(self) -> None:
        """Propagate every connection once (outputs to inputs)."""

    def step(self, t: float, h: float) -> None:
        """Advance every FMU from ``t`` (s) by ``h`` (s)."""


class Batch(NamedTuple):
    """One get/set pair: ``set(target_vrs, get(source_vrs))``."""

    get: Callable[[list[int]], list]
    source_vrs: list[int]
    set: Callable[[list[int], list], None]
    target_vrs: list[int]


def batches(system: System, connections: Sequence[Connection], merge_self: bool) -> list[Batch]:
    """Consecutive ``connections`` of one type between the same two components, merged.

    Parameters
    ----------
    system
        The loaded system whose FMUs the connections join.
    connections
        In exchange order.
    merge_self
        Merge consecutive connections of a component to itself too. Only safe when every get
        precedes every set (Jacobi): otherwise a later output may depend on an earlier input.

    Returns
    -------
    list of Batch
        In the order of ``connections``.
    """
    slaves = system.slaves
    out: list[Batch] = []
    last: tuple[int, int, str] | None = None
    for c in connections:
        key = (c.source, c.target, c.type)
        if key == last and (merge_self or c.source != c.target):
            out[-1].source_vrs.append(c.source_vr)
            out[-1].target_vrs.append(c.target_vr)
        else:
            get, set_ = _ACCESSORS[c.type]
            out.append(
                Batch(
                    getattr(slaves[c.source].fmu, get),
                    [c.source_vr],
                    getattr(slaves[c.target].fmu, set_),
                    [c.target_vr],
                )
            )
        last = key
    return out


class _FixedStep:
    """Every FMU steps from the same communication point, in the system's order."""

    name = ""

    def __init__(self, system: System) -> None:
        self.system = system

    def step(self, t: float, h: float) -> None:
        for s in self.system.slaves:
            s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


class GaussSeidel(_FixedStep):
    """Exchange in dependency order at each communication point, then step every FMU.

    The order (:attr:`order`) is computed once: nodes are connections; a connection into
    component C's input must precede every connection out of an output of C that depends on
    that input.
    """

    name = "Gauss-Seidel in dependency order"

    def __init__(self, system: System) -> None:
        super().__init__(system)
        self.order = dependency_order(system)
        # A component feeding itself is not merged: its next output may depend on that input.
        self._batches = batches(system, self.order, merge_self=False)

    def exchange(self) -> None:
        for get, svrs, set_, dvrs in self._batches:
            set_(dvrs, get(svrs))


class Jacobi(_FixedStep):
    """Read every connected output, then set every input: no ordering, one-step feedthrough lag.

    Algebraic loops are not refused (each exchange reads values set at the previous one).
    """

    name = "Jacobi"

    def __init__(self, system: System) -> None:
        super().__init__(system)
        self._batches = batches(system, system.connections, merge_self=True)

    def exchange(self) -> None:
        values = [get(svrs) for get, svrs, _, _ in self._batches]
        for (_, _, set_, dvrs), v in zip(self._batches, values, strict=True):
            set_(dvrs, v)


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


#: The algorithms by the name :func:`morphsim.cosim.execution.simulate` takes.
ALGORITHMS: dict[str, Callable[[System], Algorithm]] = {
    "gauss-seidel": GaussSeidel,
    "jacobi": Jacobi,
}
