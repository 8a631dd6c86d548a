"""Reference commands: what a scenario asks V_ref (m/s) or h_ref (m) to do over time.

A channel is one of four kinds, as a scenario writes it (``[system.reference]``):

* ``{ kind = "constant", value = v }``;
* ``{ kind = "step", time_s = t, from = a, to = b }``: ``a`` before ``t``, ``b`` from ``t`` on;
* ``{ kind = "ramp", start_time_s = t0, end_time_s = t1, from = a, to = b }``: linear between;
* ``{ kind = "table", times_s = [...], values = [...] }``: piecewise linear, held outside.

Every kind is kept as breakpoints of one piecewise-linear signal, right-continuous where two
breakpoints share a time (a step), so one evaluation serves all four.

The ReferenceCommand FMU takes a channel as scalar parameters (FMI 2.0 has no arrays): its
kind as an Integer (:data:`KINDS`, 1-based), then the kind's own values, a table's as
:data:`TABLE_POINTS` slots of which ``*_table_points`` count (:func:`channel_parameters`,
:func:`channel_from_parameters`, :func:`parameter_names`).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from morphsim.errors import InputError

__all__ = [
    "CHANNELS",
    "CHANNEL_RANGES",
    "KINDS",
    "TABLE_POINTS",
    "Commands",
    "ReferenceChannel",
    "channel_from_parameters",
    "channel_from_table",
    "channel_parameters",
    "parameter_names",
    "step_response",
]

#: The commanded channels: the controller's inputs, in the order ``(V_ref, h_ref)``.
CHANNELS = ("V_ref_mps", "h_ref_m")
#: The values each channel may command (the controller FMU's input ranges): m/s and m.
CHANNEL_RANGES = {"V_ref_mps": (1.0, 1e3), "h_ref_m": (-1e3, 3e4)}

#: The kinds of channel, in the order their Integer code numbers them (1-based).
KINDS = ("constant", "step", "ramp", "table")
_KEYS = {
    "constant": ("value",),
    "step": ("time_s", "from", "to"),
    "ramp": ("start_time_s", "end_time_s", "from", "to"),
    "table": ("times_s", "values"),
}


@dataclass(frozen=True)
class ReferenceChannel:
    """One commanded channel: its ``kind`` and breakpoints ``times_s`` (non-decreasing; two
    equal times make a step) and ``values`` (same length, at least one)."""

    kind: str
    times_s: tuple[float, ...]
    values: tuple[float, ...]

    def __call__(self, t):
        """The commanded value at time ``t`` (s; a float or an array)."""
        if type(t) is float:  # one time (the FMU's, at every communication point): no numpy
            return self._at(t)
        times, values = np.asarray(self.times_s), np.asarray(self.values)
        t_arr = np.asarray(t, dtype=float)
        # The last breakpoint at or before t (right-continuous at a step), then linear to the
        # next one; held before the first and after the last.
        k = np.clip(np.searchsorted(times, t_arr, side="right") - 1, 0, len(times) - 1)
        nxt = np.minimum(k + 1, len(times) - 1)
        span = times[nxt] - times[k]
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(span > 0.0, (t_arr - times[k]) / np.where(span > 0, span, 1.0), 0.0)
        w = np.clip(np.where(t_arr < times[0], 0.0, w), 0.0, 1.0)
        out = values[k] + w * (values[nxt] - values[k])
        return float(out) if out.ndim == 0 else out

    def _at(self, t: float) -> float:
        """:meth:`__call__` at one time, the same arithmetic on floats."""
        times, values = self.times_s, self.values
        last = len(times) - 1
        k = min(max(bisect.bisect_right(times, t) - 1, 0), last)
        nxt = min(k + 1, last)
        span = times[nxt] - times[k]
        w = 0.0 if t < times[0] or not span > 0.0 else min(max((t - times[k]) / span, 0.0), 1.0)
        return values[k] + w * (values[nxt] - values[k])

    @property
    def initial(self) -> float:
        """The value before the first command."""
        return self.values[0]

    def commands(self) -> list[tuple[float, float, float, float]]:
        """The channel's commands, ``(start_s, end_s, from, to)`` each: a step (start = end)
        or a ramp. A table's adjacent pieces that move the same way without a hold between
        them are one ramp; a piece that does not move is a hold, no command."""
        out: list[list[float]] = []
        t, v = self.times_s, self.values
        for i in range(1, len(t)):
            if v[i] == v[i - 1]:
                continue
            piece = [t[i - 1], t[i], v[i - 1], v[i]]
            last = out[-1] if out else None
            if (
                last is not None
                and last[1] == piece[0]
                and last[0] != last[1]
                and piece[0] != piece[1]
                and (last[3] - last[2]) * (v[i] - v[i - 1]) > 0
            ):
                last[1], last[3] = piece[1], piece[3]  # the ramp goes on
            else:
                out.append(piece)
        return [tuple(c) for c in out]

    def largest_command(self) -> tuple[tuple[float, float, float, float], float] | None:
        """The command of the largest amplitude (the first of equals) and the time the next
        command starts (inf: none follows); None for a channel that commands nothing."""
        commands = self.commands()
        if not commands:
            return None
        i = max(range(len(commands)), key=lambda k: (abs(commands[k][3] - commands[k][2]), -k))
        nxt = commands[i + 1][0] if i + 1 < len(commands) else math.inf
        return commands[i], nxt


@dataclass(frozen=True)
class Commands:
    """The commanded ``(V_ref (m/s), h_ref (m))`` over time: a channel of each that a scenario
    commands, the constant ``V0_mps`` or ``h0_m`` (the design's trim) for one it does not."""

    V0_mps: float
    h0_m: float
    V_ref_mps: ReferenceChannel | None = None
    h_ref_m: ReferenceChannel | None = None

    def __call__(self, t: float) -> tuple[float, float]:
        V, h = self.V_ref_mps, self.h_ref_m
        return (self.V0_mps if V is None else V(t), self.h0_m if h is None else h(t))

    def channel(self, name: str) -> ReferenceChannel | None:
        """The channel ``name`` (one of :data:`CHANNELS`), None where not commanded."""
        if name not in CHANNELS:
            raise InputError(f"{name!r} is not one of {', '.join(CHANNELS)}")
        return getattr(self, name)


#: The table slots per channel of the ReferenceCommand FMU.
TABLE_POINTS = 16


def _stem_unit(name: str) -> tuple[str, str]:
    """``"h_ref_m"`` -> ``("h_ref", "m")``: the channel's parameter stem and unit suffix."""
    if name not in CHANNELS:
        raise InputError(f"{name!r} is not one of {', '.join(CHANNELS)}")
    stem, unit = name.rsplit("_", 1)
    return stem, unit


def parameter_names(name: str) -> dict[str, tuple[str, ...]]:
    """The FMU parameters of channel ``name``, by the kind that reads them (``"kind"``: the
    Integer that chooses; ``"table"``: the count, then the slots' times and values)."""
    p, u = _stem_unit(name)
    slots = range(1, TABLE_POINTS + 1)
    return {
        "kind": (f"{p}_kind",),
        "constant": (f"{p}_value_{u}",),
        "step": (f"{p}_step_time_s", f"{p}_from_{u}", f"{p}_to_{u}"),
        "ramp": (f"{p}_ramp_start_time_s", f"{p}_ramp_end_time_s", f"{p}_from_{u}", f"{p}_to_{u}"),
        "table": (f"{p}_table_points", *(f"{p}_table_time_{k}_s" for k in slots),
                  *(f"{p}_table_value_{k}_{u}" for k in slots)),
    }  # fmt: skip


def channel_parameters(name: str, channel: ReferenceChannel) -> dict[str, float | int | str]:
    """The FMU parameters that command ``channel`` on ``name`` (the kind by its name; a
    table's unused slots left at their defaults)."""
    names = parameter_names(name)
    out: dict[str, float | int | str] = {names["kind"][0]: channel.kind}
    t, v = channel.times_s, channel.values
    if channel.kind == "constant":
        out[names["constant"][0]] = v[0]
    elif channel.kind == "step":
        out.update(zip(names["step"], (t[0], v[0], v[1]), strict=True))
    elif channel.kind == "ramp":
        out.update(zip(names["ramp"], (t[0], t[1], v[0], v[1]), strict=True))
    else:
        if len(t) > TABLE_POINTS:
            raise InputError(f"{name}: a table of {len(t)} points exceeds the FMU's "
                             f"{TABLE_POINTS} slots")  # fmt: skip
        slots = names["table"]
        out[slots[0]] = len(t)
        out.update(zip(slots[1 : 1 + len(t)], t, strict=True))
        out.update(zip(slots[1 + TABLE_POINTS : 1 + TABLE_POINTS + len(v)], v, strict=True))
    return out


def channel_from_parameters(name: str, kind: str, values) -> ReferenceChannel:
    """The channel the FMU parameters ``values`` (a mapping by name) command on ``name``,
    checked as a scenario's table is (:class:`InputError` naming the parameter)."""
    names = parameter_names(name)
    where = f"ReferenceCommand {name}"
    if kind in KINDS:  # the parameters the kind reads, named for the one-line errors
        read = names[kind] if kind != "table" else (f"{names['table'][0]} and its slots",)
        where += f" ({kind}: {', '.join(read)})"
    if kind not in KINDS:
        raise InputError(f"{where}: kind = {kind!r} is not one of {', '.join(KINDS)}")
    if kind == "constant":
        return channel_from_table(where, {"kind": kind, "value": values[names["constant"][0]]})
    if kind == "step":
        t, a, b = (values[n] for n in names["step"])
        return channel_from_table(where, {"kind": kind, "time_s": t, "from": a, "to": b})
    if kind == "ramp":
        t0, t1, a, b = (values[n] for n in names["ramp"])
        return channel_from_table(where, {"kind": kind, "start_time_s": t0, "end_time_s": t1,
                                          "from": a, "to": b})  # fmt: skip
    slots = names["table"]
    n = values[slots[0]]
    if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= TABLE_POINTS:
        raise InputError(f"{where}: {slots[0]} = {n!r} must be an integer in [2, {TABLE_POINTS}]")
    times = [values[s] for s in slots[1 : 1 + n]]
    vals = [values[s] for s in slots[1 + TABLE_POINTS : 1 + TABLE_POINTS + n]]
    return channel_from_table(where, {"kind": kind, "times_s": times, "values": vals})


def _number(where: str, key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: {key} = {value!r} must be a finite number")
    return float(value)


def channel_from_table(where: str, table) -> ReferenceChannel:
    """The channel a scenario's inline table describes, or :class:`InputError` naming the bad
    key or value in one line (``where``: the place, e.g. ``"[system.reference] h_ref_m"``)."""
    if not isinstance(table, dict):
        raise InputError(f"{where} = {table!r} must be a table with a kind, e.g. "
                         '{ kind = "step", time_s = 5.0, from = 9144.0, to = 9194.0 }')  # fmt: skip
    kind = table.get("kind")
    if kind not in KINDS:
        raise InputError(f"{where}: kind = {kind!r} is not one of {', '.join(KINDS)}")
    keys = _KEYS[kind]
    unknown = sorted(set(table) - {"kind", *keys})
    missing = [k for k in keys if k not in table]
    if unknown or missing:
        raise InputError(
            f"{where}: a {kind} takes {', '.join(keys)}"
            + (f"; unknown {', '.join(unknown)}" if unknown else "")
            + (f"; missing {', '.join(missing)}" if missing else "")
        )
    if kind == "constant":
        return ReferenceChannel(kind, (0.0,), (_number(where, "value", table["value"]),))
    if kind == "step":
        t = _number(where, "time_s", table["time_s"])
        a, b = (_number(where, k, table[k]) for k in ("from", "to"))
        return ReferenceChannel(kind, (t, t), (a, b))
    if kind == "ramp":
        t0, t1, a, b = (_number(where, k, table[k]) for k in keys)
        if not t1 > t0:
            raise InputError(f"{where}: end_time_s = {t1!r} must be after start_time_s = {t0!r}")
        return ReferenceChannel(kind, (t0, t1), (a, b))
    times, values = table["times_s"], table["values"]
    if not (isinstance(times, list) and isinstance(values, list)) or len(times) != len(values):
        raise InputError(f"{where}: times_s and values must be two lists of one length")
    if len(times) < 2:
        raise InputError(f"{where}: a table takes at least 2 points, not {len(times)}")
    ts = [_number(where, f"times_s[{i}]", v) for i, v in enumerate(times)]
    vs = [_number(where, f"values[{i}]", v) for i, v in enumerate(values)]
    for i in range(1, len(ts)):
        if not ts[i] > ts[i - 1]:
            raise InputError(f"{where}: times_s must increase; times_s[{i}] = {ts[i]!r} is not "
                             f"after {ts[i - 1]!r}")  # fmt: skip
    return ReferenceChannel(kind, tuple(ts), tuple(vs))


def step_response(
    t: np.ndarray,
    y: np.ndarray,
    start_s: float,
    end_s: float,
    initial: float,
    final: float,
    band_floor: float,
) -> dict[str, float]:
    """The step-response figures of ``y`` (at times ``t``, s) to a command from ``initial``
    to ``final`` that starts at ``start_s`` and reaches ``final`` at ``end_s`` (a step: the
    same time; a ramp: its end), over the samples from ``start_s`` to the end of ``t``.

    The definitions are python-control's ``step_info`` on the response relative to the
    command's start (``y - initial``, its final value ``final - initial``): ``rise_time_s``
    from 10 % to 90 %, ``overshoot_pct`` of the step, ``settling_time_s`` when ``y`` last
    enters the band of 2 % of the step or ``band_floor``, whichever is larger (counted from
    ``end_s``: a ramp settles from its end), and ``steady_state_error``, ``|y - final|`` at
    the last sample. :class:`InputError` for a step of zero or an empty window."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    step = float(final) - float(initial)
    if step == 0.0:
        raise InputError(f"a command from {initial!r} to {final!r} is no step")
    inside = t >= start_s - 1e-9
    if inside.sum() < 2:
        raise InputError(f"no samples from the command's start at {start_s!r} s")
    T, rel = t[inside] - start_s, y[inside] - initial
    sign = math.copysign(1.0, step)
    lower = np.nonzero(sign * (rel - 0.1 * step) >= 0.0)[0]
    upper = np.nonzero(sign * (rel - 0.9 * step) >= 0.0)[0]
    rise = float(T[upper[0]] - T[lower[0]]) if len(upper) and len(lower) else math.inf
    threshold = max(0.02, band_floor / abs(step))
    outside = np.nonzero(np.abs(rel / step - 1.0) >= threshold)[0]
    settled = 0 if outside.size == 0 else outside[-1] + 1
    settling = float(T[settled]) - (end_s - start_s) if settled < len(T) else math.inf
    peak = float((sign * rel).max()) - abs(step)
    return {
        "rise_time_s": rise,
        "overshoot_pct": max(0.0, 100.0 * peak / abs(step)),
        "settling_time_s": max(0.0, settling),
        "steady_state_error": abs(float(y[inside][-1]) - float(final)),
    }
