"""ReferenceCommand: the commanded airspeed ``V_ref_mps`` and altitude ``h_ref_m`` over time,
as an FMI 2.0 co-simulation slave whose outputs drive a controller's inputs of those names.

Each channel is a constant, a step (time, from, to), a ramp (start and end times, from, to) or
a piecewise-linear table of up to 16 points (:mod:`morphsim.control.reference`). Its kind is
the Integer parameter ``*_kind`` (1 constant, 2 step, 3 ramp, 4 table; or its String alias
``*_kind_name``); a table travels as ``*_table_points`` and that many time and value slots,
FMI 2.0 having no array parameters. The outputs depend on time only. The defaults command the
paper's operating point (V0 = 170.15 m/s, h0 = 9144 m) throughout.
"""

from __future__ import annotations

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Variability

from morphsim.aircraft.parameters import H0_M, V0_MPS
from morphsim.control.reference import (
    CHANNELS,
    KINDS,
    TABLE_POINTS,
    ReferenceChannel,
    channel_from_parameters,
    parameter_names,
)
from morphsim.fmu_common import ClockedSlave, FmuInputError, _BoundedInteger

__all__ = ["ReferenceCommandSlave"]

#: Per channel: its FMI unit, text, default value and the range of its values.
_CHANNELS = {
    "V_ref_mps": ("m/s", "Commanded airspeed", V0_MPS, (1.0, 1e3)),
    "h_ref_m": ("m", "Commanded altitude", H0_M, (-1e3, 3e4)),
}
_TIMES = (-1e9, 1e9)


class ReferenceCommandSlave(ClockedSlave):
    """Commanded airspeed and altitude: constants, steps, ramps or tables."""

    default_experiment = DefaultExperiment(start_time=0.0, stop_time=40.0, step_size=0.01)
    description = ("Commanded airspeed V_ref and altitude h_ref: a constant, step, ramp or "
                   "piecewise-linear table each (default the operating point)")  # fmt: skip

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._channels: dict[str, ReferenceChannel] | None = None
        self._points = {name: 2 for name in CHANNELS}

        def invalidate():
            self._channels = None

        for name in CHANNELS:
            unit, text, default, span = _CHANNELS[name]
            names = parameter_names(name)
            self.choice(names["kind"][0], KINDS, f"Kind of {text.lower()}", invalidate)
            self.real(names["constant"][0], "parameter", default, unit, f"{text} (constant)",
                      *span, on_set=invalidate)  # fmt: skip
            step_time, value_from, value_to = names["step"]
            start, end = names["ramp"][:2]
            for key, what in ((step_time, "Time of the step"), (start, "Start of the ramp"),
                              (end, "End of the ramp")):  # fmt: skip
                self.real(key, "parameter", 0.0 if key != end else 1.0, "s",
                          f"{what} of {text.lower()}", *_TIMES, on_set=invalidate)  # fmt: skip
            self.real(value_from, "parameter", default, unit, f"{text} before the step or ramp",
                      *span, on_set=invalidate)  # fmt: skip
            self.real(value_to, "parameter", default, unit, f"{text} after the step or ramp",
                      *span, on_set=invalidate)  # fmt: skip
            self._table(name, names["table"], unit, text, default, span, invalidate)
            self.real(name, "output", None, unit, text,
                      getter=lambda n=name: self.channels[n](self.time_s))  # fmt: skip

    def _table(self, name, slots, unit, text, default, span, invalidate) -> None:
        """The table's count (an Integer) and its time and value slots."""

        def set_points(value, name=name):
            if isinstance(value, bool) or not isinstance(value, int) or not (
                    2 <= value <= TABLE_POINTS):  # fmt: skip
                self.reject(slots[0], f"{slots[0]} = {value!r} is outside [2, {TABLE_POINTS}]")
                return
            self.rejected.pop(slots[0], None)
            self._points[name] = int(value)
            invalidate()

        self.register_variable(_BoundedInteger(
            slots[0], start=2, low=2, high=TABLE_POINTS, causality=Fmi2Causality.parameter,
            variability=Fmi2Variability.fixed,
            description=f"Points of the table of {text.lower()} (the first of its slots)",
            getter=lambda: self._points[name], setter=set_points))  # fmt: skip
        self.units[slots[0]] = ""
        for k in range(1, TABLE_POINTS + 1):
            self.real(slots[k], "parameter", float(k - 1), "s",
                      f"Time of point {k} of the table of {text.lower()}", *_TIMES,
                      on_set=invalidate)  # fmt: skip
            self.real(slots[TABLE_POINTS + k], "parameter", default, unit,
                      f"Value of point {k} of the table of {text.lower()}", *span,
                      on_set=invalidate)  # fmt: skip

    @property
    def channels(self) -> dict[str, ReferenceChannel]:
        """Both channels from the parameters (checked: a ramp that ends before it starts, a
        table whose times do not increase, fail naming the parameter)."""
        if self._channels is None:
            values = {**self.values, **{parameter_names(n)["table"][0]: self._points[n]
                                        for n in CHANNELS}}  # fmt: skip
            try:
                self._channels = {
                    n: channel_from_parameters(n, getattr(self, parameter_names(n)["kind"][0]),
                                               values)
                    for n in CHANNELS
                }  # fmt: skip
            except ValueError as exc:
                raise FmuInputError(str(exc)) from exc
        return self._channels

    def check_parameters(self) -> None:
        self.channels  # noqa: B018 (both channels, checked together)

    def whole_state(self) -> dict:
        return {**super().whole_state(), "points": dict(self._points)}

    def restore_state(self, state: dict) -> None:
        super().restore_state(state)
        self._channels = None
        self._points = {k: int(v) for k, v in state["points"].items()}
