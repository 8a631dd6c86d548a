"""What the morphsim FMU adapters share: checked variables, state encoding and error reporting.

This file is bundled into every FMU under the FMU's own package name (``build_fmus.py`` rewrites
``morphsim`` imports), so it may import only numpy, pythonfmu and the bundled core.
"""

from __future__ import annotations

import json
import math
import traceback
from collections.abc import Callable

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status


class FmuInputError(ValueError):
    """A value set on the FMU is not acceptable; the message names it and the valid range."""


def checked(name: str, value, low: float = -math.inf, high: float = math.inf) -> float:
    """``float(value)``, or :class:`FmuInputError` unless finite and within [low, high]."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise FmuInputError(f"{name} = {value!r} is not a number") from None
    if not math.isfinite(v):
        raise FmuInputError(f"{name} = {v!r} is not finite")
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
    """Base adapter: registers checked real variables and turns exceptions into FMI errors.

    Subclasses keep their values in ``self.values`` (name -> float); :meth:`real` registers one
    with its unit and description, which ``build_fmus.py`` writes into the modelDescription.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        #: name -> unit, read by build_fmus.py to annotate the modelDescription.
        self.units: dict[str, str] = {}
        self.values: dict[str, float] = {}
        self.limits: dict[str, tuple[float, float]] = {}

    # Variables ---------------------------------------------------------------------------------
    def real(self, name: str, causality: str, start: float | None, unit: str, description: str,
             low: float = -math.inf, high: float = math.inf,
             getter: Callable[[], float] | None = None,
             on_set: Callable[[], None] | None = None) -> None:  # fmt: skip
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
        self.limits[name] = (low, high)

        def set_value(value, name=name):
            lo, hi = self.limits[name]
            self.values[name] = checked(name, value, lo, hi)
            if on_set is not None:
                on_set()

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

    # Errors ------------------------------------------------------------------------------------
    def fail(self, exc: BaseException, what: str) -> None:
        """Log ``exc`` as an FMI error naming ``what``; the caller then raises or returns False."""
        if isinstance(exc, (FmuInputError, ValueError)):
            message = f"{self.instance_name}: {what}: {exc}"
        else:
            message = f"{self.instance_name}: {what}: {traceback.format_exc(limit=3)}"
        self.log(message, Fmi2Status.error)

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

    @staticmethod
    def _fmu_state_to_bytes(state: dict) -> bytes:
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict:
        return json.loads(state.decode("utf-8"))
