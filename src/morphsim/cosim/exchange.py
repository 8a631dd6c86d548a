"""The *exchange* plumbing: a communication point's FMI gets and sets, built once per run.

An algorithm (:mod:`morphsim.cosim.algorithms`) decides which outputs each get fetches and
which connections each set carries, in which order (a list of :class:`Get` and :class:`Put`
steps); :func:`compile_steps` turns that list into an :class:`Exchange`: one prebuilt call per
step, each with its value-reference array and value buffer made once, calling the FMU's C
function directly (fmpy's wrappers rebuild both arrays and check the status in Python at every
call, which costs more than the call itself).

The values travel through :class:`Readings`, which observers read too: every Real output fetched
has a place in one float64 array, every Integer, Boolean and Enumeration output one in a C int
array, every String output one in a list (of bytes, as the FMU gave them). A set gathers its
values from the places of the latest gets of its sources, applying a Real connection's SSP
LinearTransformation on the way; the :attr:`Readings.latest` place of each output is its value at
the end of the exchange, which is what a recorder keeps.

A status worse than fmi2Warning raises fmpy's own :class:`~fmpy.fmi1.FMICallException`, with the
message fmpy's wrappers give (``fmi2GetReal failed with status 3 (error).``).
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from morphsim.cosim.system import Connection, CosimInputError, System

__all__ = [
    "FUNCTIONS",
    "Exchange",
    "Get",
    "Put",
    "Readings",
    "c_function",
    "compile_steps",
    "get_steps",
    "get_type",
]

#: The FMI 2.0 getter and setter of each type an exchange moves (an Enumeration is read as an
#: Integer, which it is in FMI 2.0's C API).
FUNCTIONS = {
    "Real": ("fmi2GetReal", "fmi2SetReal"),
    "Integer": ("fmi2GetInteger", "fmi2SetInteger"),
    "Boolean": ("fmi2GetBoolean", "fmi2SetBoolean"),
    "String": ("fmi2GetString", "fmi2SetString"),
}
#: The C type of one value of each type (fmi2Boolean is an int, as fmpy declares it).
_C_TYPES = {
    "Real": ctypes.c_double,
    "Integer": ctypes.c_int,
    "Boolean": ctypes.c_int,
    "String": ctypes.c_char_p,
}
#: Which array of :class:`Readings` holds each type.
_ARRAY = {"Real": "real", "Integer": "integer", "Boolean": "integer", "String": "text"}
FMI2_WARNING = 1  # fmi2Warning: the worst status that is not a failure


class Get(NamedTuple):
    """Fetch ``outputs`` (names) of slave ``slave`` in one fmi2Get<``type``>."""

    slave: int
    type: str
    outputs: list[str]


class Put(NamedTuple):
    """Set the inputs ``connections`` feed, all on one slave and of one type, in one fmi2Set."""

    slave: int
    type: str
    connections: list[Connection]


class Readings:
    """The outputs an exchange fetched, where its sets and the observers find them.

    Attributes
    ----------
    real, integer : numpy.ndarray
        The Real outputs (float64) and the Integer, Boolean and Enumeration ones (C int), each
        at the places its gets fill.
    text : list
        The String outputs, as the FMU returned them (bytes, or None).
    latest : dict
        ``(slave index, output name) -> (array name, index)``: where the last get of the
        exchange put that output, i.e. its value once every input is set.
    current : bool
        True from the end of an exchange until the next step: the values are the FMUs' current
        outputs. The algorithm clears it when the FMUs step.
    """

    def __init__(self) -> None:
        self.real = np.empty(0)
        self.integer = np.empty(0, dtype=np.intc)
        self.text: list[bytes | None] = []
        self.latest: dict[tuple[int, str], tuple[str, int]] = {}
        self.current = False
        self._gets: list[Callable[[], None]] = []

    def refresh(self) -> None:
        """Fetch every output again without setting anything (after a step that no exchange
        followed, such as the one an FMU ended the run in)."""
        for get in self._gets:
            get()
        self.current = True


class Exchange:
    """The compiled steps of one exchange; calling it runs them in order."""

    def __init__(self, calls: list[Callable[[], None]], readings: Readings) -> None:
        self.calls = calls
        self.readings = readings

    def __call__(self) -> None:
        self.readings.current = False
        for call in self.calls:
            call()
        self.readings.current = True


def c_function(fmu, name: str):
    """The FMU's C function ``name``, as a ctypes function of its own that returns the status
    (an int) and takes ctypes objects without converting them.

    A fresh function object (``dll[name]``), not fmpy's configured one: its argument types
    would check every argument at every call.
    """
    function = fmu.dll[name]
    function.restype = ctypes.c_int
    return function


def failed(name: str, status: int) -> Exception:
    """fmpy's exception for a failed call: the status and message its wrappers give."""
    from fmpy.fmi1 import FMICallException

    return FMICallException(function=name, status=status)


def get_type(kind: str) -> str:
    """The FMI type an output of type ``kind`` is read as (an Enumeration as an Integer)."""
    return "Integer" if kind == "Enumeration" else kind


def get_steps(system: System, outputs: Sequence[Sequence[str]]) -> list[Get]:
    """One :class:`Get` per slave and type of ``outputs[slave]`` (names, kept in their order),
    slave after slave, types in the order of :data:`FUNCTIONS`."""
    gets = []
    for i, names in enumerate(outputs):
        kinds: dict[str, list[str]] = {}
        for o in names:
            kinds.setdefault(get_type(system.slaves[i].types[o]), []).append(o)
        gets += [Get(i, kind, kinds[kind]) for kind in FUNCTIONS if kind in kinds]
    return gets


def compile_steps(system: System, steps: Sequence[Get | Put]) -> Exchange:
    """The :class:`Exchange` that runs ``steps`` in order on ``system``'s FMUs.

    Each :class:`Put` reads each of its connections' source outputs from the latest
    :class:`Get` of it before the Put (there must be one).
    """
    readings = Readings()
    sizes = {"real": 0, "integer": 0, "text": 0}
    # Places first: each Get's outputs, consecutively in its array.
    places: list[list[int] | None] = []
    latest: dict[tuple[int, str], tuple[str, int]] = {}
    sources: list[list[tuple[str, int]] | None] = []
    for step in steps:
        array = _ARRAY[step.type]
        if isinstance(step, Get):
            start = sizes[array]
            sizes[array] += len(step.outputs)
            places.append(list(range(start, sizes[array])))
            sources.append(None)
            for name, k in zip(step.outputs, places[-1], strict=True):
                latest[(step.slave, name)] = (array, k)
        else:
            where = []
            for c in step.connections:
                if (c.source, c.source_variable) not in latest:
                    raise CosimInputError(f"{c} is set before its output is fetched")
                where.append(latest[(c.source, c.source_variable)])
            places.append(None)
            sources.append(where)
    readings.real = np.zeros(sizes["real"])
    readings.integer = np.zeros(sizes["integer"], dtype=np.intc)
    readings.text = [None] * sizes["text"]
    readings.latest = latest
    calls = []
    for step, place, where in zip(steps, places, sources, strict=True):
        if isinstance(step, Get):
            call = _get(system, step, place, readings)
            readings._gets.append(call)
        else:
            call = _put(system, step, [k for _, k in where], readings)
        calls.append(call)
    return Exchange(calls, readings)


def _handle(system: System, slave: int, n: int):
    fmu = system.slaves[slave].fmu
    return fmu, ctypes.c_void_p(fmu.component), ctypes.c_size_t(n)


def _get(system: System, step: Get, place: list[int], readings: Readings) -> Callable[[], None]:
    """fmi2Get<Type> of the step's outputs into their places in ``readings``."""
    s = system.slaves[step.slave]
    fmu, component, n = _handle(system, step.slave, len(step.outputs))
    name = FUNCTIONS[step.type][0]
    function = c_function(fmu, name)
    vrs = (ctypes.c_uint * len(place))(*(s.vr[o] for o in step.outputs))
    if step.type == "String":
        # The FMU owns the strings until its next call: copied out (as bytes) at once.
        buffer = (ctypes.c_char_p * len(place))()
        text, a, b = readings.text, place[0], place[-1] + 1

        def get_text() -> None:
            status = function(component, vrs, n, buffer)
            if status > FMI2_WARNING:
                raise failed(name, status)
            text[a:b] = buffer[:]

        return get_text
    array = readings.real if step.type == "Real" else readings.integer
    ctype = _C_TYPES[step.type]
    # The FMU writes straight into the readings: a view of the numpy array's memory.
    buffer = (ctype * len(place)).from_buffer(array, place[0] * ctypes.sizeof(ctype))

    def get() -> None:
        status = function(component, vrs, n, buffer)
        if status > FMI2_WARNING:
            raise failed(name, status)

    return get


def _put(system: System, step: Put, sources: list[int], readings: Readings) -> Callable[[], None]:
    """fmi2Set<Type> of the step's inputs from their sources' places in ``readings``."""
    m = len(step.connections)
    fmu, component, n = _handle(system, step.slave, m)
    name = FUNCTIONS[step.type][1]
    function = c_function(fmu, name)
    vrs = (ctypes.c_uint * m)(*(c.target_vr for c in step.connections))
    if step.type == "String":
        buffer = (ctypes.c_char_p * m)()
        text = readings.text
        pairs = list(enumerate(sources))

        def put_text() -> None:
            for j, k in pairs:
                buffer[j] = text[k] or b""  # an FMU's NULL string goes on as ""
            status = function(component, vrs, n, buffer)
            if status > FMI2_WARNING:
                raise failed(name, status)

        return put_text
    ctype = _C_TYPES[step.type]
    buffer = (ctype * m)()
    view = np.frombuffer(buffer, dtype=np.float64 if step.type == "Real" else np.intc)
    take = (readings.real if step.type == "Real" else readings.integer).take
    index = np.array(sources, dtype=np.intp)
    # Only the connections with a transformation are transformed: an identity passes the value
    # unchanged (-0.0 stays -0.0), as target = 1 * source + 0 would not.
    scaled = [j for j, c in enumerate(step.connections) if (c.factor, c.offset) != (1.0, 0.0)]
    if not scaled:

        def put() -> None:
            take(index, out=view, mode="clip")  # "clip": no bounds pass; the places are valid
            status = function(component, vrs, n, buffer)
            if status > FMI2_WARNING:
                raise failed(name, status)

        return put
    rows = np.array(scaled, dtype=np.intp)
    factor = np.array([step.connections[j].factor for j in scaled])
    offset = np.array([step.connections[j].offset for j in scaled])

    def put_scaled() -> None:
        take(index, out=view, mode="clip")
        # factor * value + offset, rounded twice, as in float arithmetic (no fused multiply-add)
        view[rows] = view[rows] * factor + offset
        status = function(component, vrs, n, buffer)
        if status > FMI2_WARNING:
            raise failed(name, status)

    return put_scaled
