"""What the morphsim FMU adapters share: checked variables, state encoding and error reporting.

This file is bundled into every FMU under the FMU's own package name (``build_fmus.py`` rewrites
``morphsim`` imports), so it may import only numpy, pythonfmu and the bundled core.
"""

from __future__ import annotations

import math
import operator
import traceback
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from morphsim.checks import choice_legend, finite_number
from morphsim.errors import InputError

__all__ = [
    "ClockedSlave",
    "FmuInputError",
    "MorphsimSlave",
    "checked",
    "decode_state",
    "encode_state",
]


class FmuInputError(InputError):
    """A value set on the FMU is not acceptable; the message names it and the valid range."""


def checked(name: str, value, low: float = -math.inf, high: float = math.inf) -> float:
    """``float(value)``, or :class:`FmuInputError` unless finite and within [low, high]."""
    try:
        v = finite_number(name, value)
    except ValueError as exc:
        raise FmuInputError(str(exc)) from None
    if not low <= v <= high:
        raise FmuInputError(f"{name} = {v!r} is outside [{low:g}, {high:g}]")
    return v


def encode_state(value):
    """JSON-able copy of a state tree (numpy arrays tagged), for getFMUstate/serialization."""
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype)}
    if isinstance(value, dict):
        return {k: encode_state(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [encode_state(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return value


def decode_state(value):
    if isinstance(value, dict):
        if "__ndarray__" in value:
            return np.array(value["__ndarray__"], dtype=value["dtype"])
        return {k: decode_state(v) for k, v in value.items()}
    if isinstance(value, list):
        return [decode_state(v) for v in value]
    return value


class _BoundedInteger(Integer):
    """An Integer whose modelDescription entry states its valid range (``min``, ``max``)."""

    def __init__(self, name: str, low: int, high: int, **kwargs) -> None:
        super().__init__(name, **kwargs)
        self._bounds = {"min": str(low), "max": str(high)}

    def to_xml(self):
        element = super().to_xml()
        element.find("Integer").attrib.update(self._bounds)
        return element


class _RealVariable(NamedTuple):
    """A Real that :meth:`MorphsimSlave.real` registered: what a get or set plan needs of it."""

    name: str
    output: bool
    compute: Callable[[], float] | None  # an output's computation
    low: float
    high: float
    on_set: Callable[[], None] | None
    setter: Callable[[object], None] | None  # an input's or parameter's checked setter


#: Plans kept per slave at most (a host asks for a few fixed sets of value references).
_PLANS = 256


def _compiled(source: str, scope: dict, name: str) -> Callable:
    """The function ``name`` that ``source`` defines, with ``scope`` as its globals."""
    exec(compile(source, f"<plan {name}>", "exec"), scope)
    return scope[name]


class MorphsimSlave(Fmi2Slave):
    """Base adapter: registers checked real variables and turns failures into FMI statuses.

    Subclasses keep their values in ``self.values`` (name -> float); :meth:`real` registers one
    with its unit and description, which ``build_fmus.py`` writes into the modelDescription.

    No exception leaves an FMI call: the FMU binary would log it and return fmi2Error, which
    ends a master's run (pythonfmu's stock layer went further and crashed the host at the next
    call; docs/fmus.md). So a bad value set on an input or parameter is logged at fmi2Error
    naming the variable and its valid range, is *not* applied (the variable keeps its last
    valid value), and every doStep returns fmi2Discard until a valid value is set. A failure
    while computing an output is logged the same way; the output keeps its last valid value
    (never NaN) and doStep returns fmi2Discard.

    fmi2GetReal and fmi2SetReal go through a plan made once per tuple of value references
    (:meth:`get_real`, :meth:`set_real`): the outputs' computations called in one pass, then
    their finiteness checked at once; the values to set checked for type, range and
    finiteness at once and stored together. Only when that check fails does a value go through
    the per-variable path, with its message. A subclass may make reading several outputs at once
    cheaper with :meth:`output_block`.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        #: name -> unit, read by build_fmus.py to annotate the modelDescription.
        self.units: dict[str, str] = {}
        self.values: dict[str, float] = {}
        self.rejected: dict[str, str] = {}  # variable -> why its last value was refused
        self.failure: str | None = None  # a computation that failed, until the next success
        self.changed = True  # a value was set since the subclass last looked (cache key)
        self._last_output: dict[str, float] = {}
        self._reals: dict[int, _RealVariable] = {}  # value reference -> how it was registered
        # names -> the values a get plan last read, not yet in _last_output (cheaper than
        # noting each value at each read)
        self._recent: dict[tuple[str, ...], list[float]] = {}
        self._get_plans: dict[tuple, Callable[[], list]] = {}
        self._set_plans: dict[tuple, Callable[[Sequence], None]] = {}
        # choice parameter -> (its choices, the Integer's code, the String alias or "")
        self._choices: dict[str, tuple[Sequence[str], int, str]] = {}

    # Variables ---------------------------------------------------------------------------------
    def real(
        self,
        name: str,
        causality: str,
        start: float | None,
        unit: str,
        description: str,
        low: float = -math.inf,
        high: float = math.inf,
        getter: Callable[[], float] | None = None,
        on_set: Callable[[], None] | None = None,
    ) -> None:
        """Register a Real; inputs and parameters are checked against [low, high] when set.

        ``getter`` computes an output; ``on_set`` is called after a valid value is stored
        (once per fmi2SetReal, after all its values are stored, when several of the variables
        it sets share one ``on_set``).
        """
        kinds = {
            "input": (Fmi2Causality.input, Fmi2Variability.continuous, None),
            "parameter": (Fmi2Causality.parameter, Fmi2Variability.fixed, Fmi2Initial.exact),
            "output": (Fmi2Causality.output, Fmi2Variability.continuous, Fmi2Initial.exact),
        }
        causality_, variability, initial = kinds[causality]
        self.units[name] = unit
        if start is not None:
            self.values[name] = float(start)

        def set_value(value, name=name, low=low, high=high):
            # Fast path: a float within its range (NaN fails the comparison, inf the
            # subtraction); anything else goes through checked() for the message.
            if type(value) is float and low <= value <= high and value - value == 0.0:
                self.values[name] = value
            else:
                try:
                    self.values[name] = checked(name, value, low, high)
                except FmuInputError as exc:
                    self.reject(name, str(exc))
                    return
            if self.rejected:
                self.rejected.pop(name, None)
            self.changed = True
            if on_set is not None:
                on_set()

        if causality == "output":
            compute = getter

            def getter(name=name):
                return self.output(name, compute)

        variable = Real(
            name,
            causality=causality_,
            variability=variability,
            initial=initial,
            description=description,
            getter=getter or (lambda name=name: self.values[name]),
            setter=None if causality == "output" else set_value,
        )
        self.register_variable(variable)
        output = causality == "output"
        self._reals[variable.value_reference] = _RealVariable(
            name,
            output,
            compute if output else None,
            low,
            high,
            on_set,
            None if output else set_value,
        )
        self._get_plans.clear()
        self._set_plans.clear()

    def choice(
        self,
        name: str,
        choices: Sequence[str],
        description: str,
        on_set: Callable[[], None] | None = None,
    ) -> None:
        """Register a fixed parameter that chooses among ``choices``, kept as the attribute
        ``name`` (the chosen text; the first choice to start with).

        Two variables set it, so that every engine can (some ignore ``ssv:String``):

        * ``name``, an Integer: 1 for the first choice, 2 for the next, ... (start 1);
        * ``{name}_name``, a String alias: a choice's text, start ``""`` (unset). Where it is
          set, it wins over the Integer, whatever order the two are set in; set back to
          ``""``, the Integer chooses again.

        A value outside the choices is refused: logged at fmi2Error naming the valid ones and
        not applied, like a Real out of its range.
        """
        self._choices[name] = (choices, 1, "")
        setattr(self, name, choices[0])
        legend = choice_legend(choices)

        def apply(code: int, alias: str) -> None:
            self._choices[name] = (choices, code, alias)
            self.rejected.pop(name, None)
            self.rejected.pop(f"{name}_name", None)
            setattr(self, name, alias or choices[code - 1])
            self.changed = True
            if on_set is not None:
                on_set()

        def set_code(value):
            if (
                isinstance(value, bool)
                or not isinstance(value, int)
                or not (1 <= value <= len(choices))
            ):
                self.reject(name, f"{name} = {value!r} is not one of {legend}")
                return
            apply(value, self._choices[name][2])

        def set_alias(value):
            if value != "" and value not in choices:
                self.reject(
                    f"{name}_name",
                    f"{name}_name = {value!r} is not one of {', '.join(map(repr, choices))}"
                    " or '' (unset: the Integer chooses)",
                )
                return
            apply(self._choices[name][1], value)

        self.register_variable(
            _BoundedInteger(
                name,
                start=1,
                low=1,
                high=len(choices),
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
                description=f"{description}: {legend}",
                getter=lambda: self._choices[name][1],
                setter=set_code,
            )
        )
        self.register_variable(
            String(
                f"{name}_name",
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
                description=f"{name} by name ({', '.join(choices)}); wins over {name} where "
                "it is set (default: unset)",
                getter=lambda: self._choices[name][2],
                setter=set_alias,
            )
        )
        self.units[name] = ""
        self.units[f"{name}_name"] = ""

    # FMI get and set of Reals ------------------------------------------------------------------
    def real_reader(self, vrs: Sequence[int]) -> Callable[[], list[float]]:
        """The plan of :meth:`get_real` for ``vrs``: a function of no arguments returning their
        values. The FMU's binary asks for it at the first fmi2GetReal of an array of value
        references and calls it at the next ones (the plan never goes stale: variables are
        registered only while the slave is constructed)."""
        key = tuple(vrs)
        return self._get_plans.get(key) or self._get_plan(key)

    def real_writer(self, vrs: Sequence[int]) -> Callable[[Sequence], None]:
        """The plan of :meth:`set_real` for ``vrs``: a function taking their values (as
        :meth:`real_reader` is for reading)."""
        key = tuple(vrs)
        return self._set_plans.get(key) or self._set_plan(key)

    def get_real(self, vrs: Sequence[int]) -> list[float]:
        """The values of ``vrs``, through the plan for them (made at the first such call)."""
        return self.real_reader(vrs)()

    def set_real(self, vrs: Sequence[int], values: Sequence) -> None:
        """Set ``values`` on ``vrs``, through the plan for them (made at the first such call)."""
        self.real_writer(vrs)(values)

    def output_block(self, names: tuple[str, ...]) -> Callable[[], Sequence[float]] | None:
        """A function computing the outputs ``names`` together, in that order, or None.

        A hook for subclasses whose outputs are cheaper to compute together (a slice of one
        state vector, say). It must return what the outputs' getters would, one by one: those
        still serve whenever a value is not finite or the block raises. The default: None,
        each output's getter.
        """
        return None

    def _keep(self, plans: dict, key: tuple, plan: Callable) -> Callable:
        if len(plans) >= _PLANS:  # a host asking for ever new sets: do not grow without bound
            plans.clear()
        plans[key] = plan
        return plan

    def _get_plan(self, key: tuple) -> Callable[[], list]:
        reals = [self._reals.get(vr) for vr in key]
        if not key or None in reals:  # another type, or a Real registered otherwise: pythonfmu
            return self._keep(self._get_plans, key, lambda: Fmi2Slave.get_real(self, list(key)))
        names = tuple(r.name for r in reals)
        if not all(r.output for r in reals):  # inputs or parameters (not what a master reads)
            getters = [self.vars[vr].getter for vr in key]
            return self._keep(
                self._get_plans, key, lambda: list(map(float, map(operator.call, getters)))
            )
        computes = [r.compute for r in reals]
        block = self.output_block(names)
        output, recent = self.output, self._recent

        def one_by_one() -> list[float]:
            # Logs each failure and keeps that output's last valid value (never NaN).
            return list(map(output, names, computes))

        if block is not None:

            def read_block() -> list[float]:
                try:
                    values = list(map(float, block()))
                    total = sum(values)
                except Exception:
                    return one_by_one()
                # inf or NaN among them (or a sum that overflows), or a wrong count
                if total - total != 0.0 or len(values) != len(names):
                    return one_by_one()
                recent.pop(names, None)  # the most recent last, for _flush_outputs
                recent[names] = values
                return values

            return self._keep(self._get_plans, key, read_block)
        # Straight-line code: a loop over the outputs would cost several times their getters.
        n = range(len(names))
        values = ", ".join(f"v{i}" for i in n)
        source = (
            "def read():\n"
            "    try:\n"
            + "".join(f"        v{i} = float(c{i}())\n" for i in n)
            + "    except Exception:\n"
            "        return one_by_one()\n"
            f"    total = {' + '.join(f'v{i}' for i in n)}\n"
            "    if total - total != 0.0:  # inf or NaN among them, or a sum that overflows\n"
            "        return one_by_one()\n"
            f"    values = [{values}]\n"
            "    recent.pop(names, None)  # the most recent last, for _flush_outputs\n"
            "    recent[names] = values\n"
            "    return values\n"
        )
        scope = {f"c{i}": c for i, c in enumerate(computes)}
        scope.update(float=float, one_by_one=one_by_one, recent=recent, names=names)
        return self._keep(self._get_plans, key, _compiled(source, scope, "read"))

    def _set_plan(self, key: tuple) -> Callable[[Sequence], None]:
        reals = [self._reals.get(vr) for vr in key]
        if not key or None in reals or any(r.output for r in reals):
            # another type, a Real registered otherwise, or an output: pythonfmu's loop (and
            # its TypeError for a variable that cannot be set)
            return self._keep(
                self._set_plans, key, lambda values: Fmi2Slave.set_real(self, list(key), values)
            )
        setters = tuple(r.setter for r in reals)
        # Each distinct callback once, in the order of its first variable.
        callbacks = tuple({id(r.on_set): r.on_set for r in reals if r.on_set}.values())
        # The test of set_value's fast path, for every value at once, in straight-line code:
        # a plain float within its range and finite (NaN fails a comparison; with an
        # infinite bound, inf fails the subtraction).
        tests = []
        for i, r in enumerate(reals):
            test = f"type(v{i}) is float"
            if r.low > -math.inf or r.high < math.inf:
                test += f" and lo{i} <= v{i} <= hi{i}"
            if not (math.isfinite(r.low) and math.isfinite(r.high)):
                test += f" and v{i} - v{i} == 0.0"
            tests.append(test)
        n = range(len(reals))
        source = (
            "def write(values):\n"
            "    if len(values) == count:\n"
            f"        {', '.join(f'v{i}' for i in n)}, = values\n"
            f"        if {' and '.join(tests)}:\n"
            "            store = slave.values\n"
            + "".join(f"            store[{reals[i].name!r}] = v{i}\n" for i in n)
            + "            if slave.rejected:\n"
            "                for name in names:\n"
            "                    slave.rejected.pop(name, None)\n"
            "            slave.changed = True\n"
            + "".join(f"            callback{j}()\n" for j in range(len(callbacks)))
            + "            return\n"
            "    for setter, value in zip(setters, values):  # one by one, with the messages\n"
            "        setter(value)\n"
        )
        scope = {f"lo{i}": r.low for i, r in enumerate(reals)}
        scope.update({f"hi{i}": r.high for i, r in enumerate(reals)})
        scope.update({f"callback{j}": c for j, c in enumerate(callbacks)})
        scope.update(
            slave=self,
            count=len(reals),
            names=tuple(r.name for r in reals),
            setters=setters,
            type=type,
            float=float,
            zip=zip,
        )
        return self._keep(self._set_plans, key, _compiled(source, scope, "write"))

    def reject(self, name: str, why: str) -> None:
        """Refuse a value set on ``name``: log it at fmi2Error; doStep discards until fixed."""
        self.rejected[name] = why
        self.log(
            f"{self.instance_name}: rejected {why}; {name} keeps its last valid value",
            Fmi2Status.error,
        )

    def output(self, name: str, compute: Callable[[], float]) -> float:
        """``compute()``, or the last valid value with the failure logged (never NaN)."""
        if self._recent:
            self._flush_outputs()
        try:
            value = float(compute())
            if value - value != 0.0:  # NaN or inf
                raise InputError(f"output {name} = {value!r} is not finite")
        except Exception as exc:
            self.fail(exc, f"output {name}")
            return self._last_output.get(name, 0.0)
        self._last_output[name] = value
        return value

    def _flush_outputs(self) -> None:
        """Note the outputs that get plans read as their last valid values (oldest first)."""
        for names, values in self._recent.items():
            self._last_output.update(zip(names, values, strict=True))
        self._recent.clear()

    def blocked(self) -> str | None:
        """Why the next doStep must be discarded (a refused value or a failure), or None."""
        if self.rejected:
            return "; ".join(f"rejected {why}" for why in self.rejected.values())
        return self.failure

    # Errors ------------------------------------------------------------------------------------
    def fail(self, exc: BaseException, what: str) -> None:
        """Log ``exc`` at fmi2Error naming ``what`` and block doStep until a step succeeds."""
        if isinstance(exc, (FmuInputError, ValueError)):
            message = f"{what}: {exc}"
        else:
            message = f"{what}: {traceback.format_exc(limit=3)}"
        self.failure = message
        self.log(f"{self.instance_name}: {message}", Fmi2Status.error)

    def discard(self, current_time: float) -> bool:
        """Log why doStep at ``current_time`` is refused (fmi2Discard); True if it is."""
        why = self.blocked()
        if why is None:
            return False
        self.log(
            f"{self.instance_name}: doStep at t = {current_time:g} s discarded: {why}",
            Fmi2Status.discard,
        )
        return True

    # State -------------------------------------------------------------------------------------
    def whole_state(self) -> dict:
        """Everything the instance needs to resume: values plus the subclass's own state."""
        choices = {name: [code, alias] for name, (_, code, alias) in self._choices.items()}
        return {"values": dict(self.values), "choices": choices}

    def restore_state(self, state: dict) -> None:
        self.values.update(state["values"])
        for name, (code, alias) in state["choices"].items():
            choices = self._choices[name][0]
            self._choices[name] = (choices, code, alias)
            setattr(self, name, alias or choices[code - 1])

    def _get_fmu_state(self) -> dict:
        return encode_state(self.whole_state())

    def _set_fmu_state(self, state: dict) -> None:
        self.restore_state(decode_state(state))

    # Serialization is pythonfmu's (JSON): encode_state keeps the state JSON-able.


class ClockedSlave(MorphsimSlave):
    """A slave whose outputs depend on time and its parameters only (the schedule, the
    reference command): it keeps the time of the current communication point, checks its
    parameters together when initialization ends (:meth:`check_parameters`), and saves the
    time with its state."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.time_s = 0.0

    def check_parameters(self) -> None:
        """Raise where the parameters, taken together, are invalid (a subclass's)."""

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.time_s = float(start_time)

    def exit_initialization_mode(self):
        try:
            self.check_parameters()
        except Exception as exc:
            self.fail(exc, "parameters rejected")

    def do_step(self, current_time, step_size):
        if self.discard(current_time):
            return False
        self.time_s = float(current_time) + float(step_size)
        return True

    def whole_state(self) -> dict:
        return {**super().whole_state(), "t": self.time_s}

    def restore_state(self, state: dict) -> None:
        super().restore_state(state)
        self.time_s = float(state["t"])
