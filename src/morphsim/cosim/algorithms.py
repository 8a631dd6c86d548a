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

Both move the values in batches (:func:`batches`): consecutive connections of one FMI type
between the same two components travel in one get/set pair of that type (fmi2GetReal/SetReal,
...Integer, ...Boolean, ...String), since the exchange runs every step and each FMI call costs
far more than its payload. A Real connection's SSP LinearTransformation is applied on the way.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple, Protocol

from morphsim.cosim.system import Connection, CosimInputError, System, texts

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "Batch",
    "GaussSeidel",
    "Jacobi",
    "Termination",
    "batches",
]

#: The FMI 2.0 get/set pair of each connection type, by method name on an fmpy FMU2Slave.
_ACCESSORS = {
    "Real": ("getReal", "setReal"),
    "Integer": ("getInteger", "setInteger"),
    "Boolean": ("getBoolean", "setBoolean"),
    "String": ("getString", "setString"),
}


class Algorithm(Protocol):
    """What the execution needs of a coupling algorithm."""

    #: A human-readable name, recorded in the run's metadata.
    name: str

    def exchange(self) -> None:
        """Propagate every connection once (outputs to inputs)."""

    def step(self, t: float, h: float) -> Termination | None:
        """Advance every FMU from ``t`` (s) by ``h`` (s); a :class:`Termination` when one asks
        to end the run, else None."""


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
    groups: list[tuple[Connection, list[Connection]]] = []
    last: tuple[int, int, str] | None = None
    for c in connections:
        key = (c.source, c.target, c.type)
        if key == last and (merge_self or c.source != c.target):
            groups[-1][1].append(c)
        else:
            groups.append((c, [c]))
        last = key
    return [_batch(system, first, members) for first, members in groups]


def _batch(system: System, first: Connection, members: list[Connection]) -> Batch:
    """The get/set pair of connections of one type between two components."""
    get_name, set_name = _ACCESSORS[first.type]
    get = getattr(system.slaves[first.source].fmu, get_name)
    if first.type == "String":  # fmpy returns bytes; setString takes str
        raw_strings = get

        def get(vrs):
            return texts(raw_strings(vrs))

    factors = [c.factor for c in members]
    offsets = [c.offset for c in members]
    if any(f != 1.0 for f in factors) or any(o != 0.0 for o in offsets):
        raw = get

        def get(vrs):
            return [f * v + o for f, v, o in zip(factors, raw(vrs), offsets, strict=True)]

    return Batch(
        get,
        [c.source_vr for c in members],
        getattr(system.slaves[first.target].fmu, set_name),
        [c.target_vr for c in members],
    )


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

    def __init__(self, system: System) -> None:
        self.system = system

    def step(self, t: float, h: float) -> Termination | None:
        for s in self.system.slaves:
            try:
                s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            except Exception as exc:
                end = _termination(s, t, exc)
                if end is None:
                    raise
                return end  # the FMUs after it do not step: the run ends here
        return None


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
