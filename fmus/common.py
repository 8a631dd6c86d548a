"""What the morphsim FMU adapters share: checked variables, state encoding and error reporting.

This file is bundled into every FMU under the FMU's own package name (``build_fmus.py`` rewrites
``morphsim`` imports), so it may import only numpy, pythonfmu and the bundled core.
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from morphsim.checks import finite_number
from morphsim.errors import InputError

__all__ = ["FmuInputError", "MorphsimSlave", "checked", "decode_state", "encode_state"]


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
        """Register a Real; inputs and parameters are checked against [low, high] when set."""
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

        self.register_variable(
            Real(
                name,
                causality=causality_,
                variability=variability,
                initial=initial,
                description=description,
                getter=getter or (lambda name=name: self.values[name]),
                setter=None if causality == "output" else set_value,
            )
        )

    def reject(self, name: str, why: str) -> None:
        """Refuse a value set on ``name``: log it at fmi2Error; doStep discards until fixed."""
        self.rejected[name] = why
        self.log(
            f"{self.instance_name}: rejected {why}; {name} keeps its last valid value",
            Fmi2Status.error,
        )

    def output(self, name: str, compute: Callable[[], float]) -> float:
        """``compute()``, or the last valid value with the failure logged (never NaN)."""
        try:
            value = float(compute())
            if value - value != 0.0:  # NaN or inf
                raise InputError(f"output {name} = {value!r} is not finite")
        except Exception as exc:
            self.fail(exc, f"output {name}")
            return self._last_output.get(name, 0.0)
        self._last_output[name] = value
        return value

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
        return {"values": dict(self.values)}

    def restore_state(self, state: dict) -> None:
        self.values.update(state["values"])

    def _get_fmu_state(self) -> dict:
        return encode_state(self.whole_state())

    def _set_fmu_state(self, state: dict) -> None:
        self.restore_state(decode_state(state))

    # Serialization is pythonfmu's (JSON): encode_state keeps the state JSON-able.
