"""Sweep specifications (TOML) and their samples.

A sweep is a set of runs of the closed loop (schedule, aircraft, one controller FMU) over axes
of perturbations, manoeuvres and controller gains::

    name = "robustness"
    controllers = ["aismc", "hinf"]
    seed = 7
    plant = "nonlinear"          # or "lpv": the design's LPV model (MorphingAircraftLPV)

    [experiment]                 # optional; defaults 40 s, 2 ms
    stop_time_s = 40.0
    step_s = 0.002

    [schedule]                   # the base manoeuvre; defaults the paper's
    start_time_s = 10.0
    duration_s = 10.0
    from = [0.0, 0.8]
    to = [1.0, 0.0]

    [sampling]
    method = "lhs"               # "grid", "random" or "lhs" (Latin hypercube)
    samples = 200                # random and lhs: samples per controller

    [axes]
    delta_CL = { range = [-0.3, 0.3] }          # grid: add points = N (default 5)
    delta_CM = { range = [-0.3, 0.3] }
    duration_s = { range = [2.0, 20.0] }
    direction = { values = ["forward", "reverse"] }
    mu = { values = [1.0, 2.5] }

A spec may command the controller's ``V_ref_mps`` and ``h_ref_m`` as a scenario does, in a base
``[reference]`` table (``h_ref_m = { kind = "step", time_s = 5.0, from = 9144.0, to = 9194.0 }``),
and sweep the command with the axes ``h_step_m`` and ``V_step_mps`` (a step's or ramp's
amplitude; without a base channel, a step from the operating point) and ``command_time_s``
(its time; a ramp keeps its length; default 5 s). Those samples are judged relative to the
command (:func:`morphsim.sweep.summary.holds`).

Axes (:data:`AXES`): the aircraft's ``delta_CL``, ``delta_CD``, ``delta_CM``, ``delta_Q``,
``delta_mass`` (fractions); the schedule's ``duration_s`` (2-20 s), ``direction``
(``forward`` from -> to, ``reverse`` to -> from) and ``extent`` (the fraction of the way from
``from`` to ``to`` that the morph goes, a partial shape); the controllers' ``mu``, ``delta``,
``eta``, ``epsilon`` (the SMC and H-infinity FMUs have none of them; such samples are refused).

The same spec and seed give the same samples; each sample's id is a digest of its controller
and values, so a rerun recognises the runs it has done.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morphsim.aircraft.parameters import H0_M, V0_MPS
from morphsim.control.reference import ReferenceChannel, channel_from_table, channel_parameters
from morphsim.control.registry import AISMC, LAWS
from morphsim.errors import InputError
from morphsim.preview.law import MODES
from morphsim.scenario import PLANT_FMUS, ScenarioError, read_toml
from morphsim.scenario_schema import _reference

__all__ = [
    "AXES",
    "METHODS",
    "Axis",
    "Sample",
    "SweepError",
    "SweepSpec",
    "load_sweep",
    "parse_sweep",
]

#: axis -> (component, valid range or choices)
AXES: dict[str, tuple[str, tuple]] = {
    "delta_CL": ("aircraft", (-0.9, 1.0)),
    "delta_CD": ("aircraft", (-0.9, 1.0)),
    "delta_CM": ("aircraft", (-0.9, 1.0)),
    "delta_Q": ("aircraft", (-0.9, 1.0)),
    "delta_mass": ("aircraft", (-0.5, 0.5)),
    "duration_s": ("schedule", (2.0, 20.0)),
    "direction": ("schedule", ("forward", "reverse")),
    "extent": ("schedule", (0.0, 1.0)),
    "mu": ("controller", (1e-6, 1e4)),
    "delta": ("controller", (1e-6, 1e4)),
    "eta": ("controller", (0.0, 1e4)),
    "epsilon": ("controller", (0.0, 1e4)),
    "mode": ("controller", MODES),
    "h_step_m": ("reference", (-500.0, 500.0)),
    "V_step_mps": ("reference", (-30.0, 30.0)),
    "command_time_s": ("reference", (0.0, 1e5)),
}
#: A swept command's time where no base channel gives one, s.
DEFAULT_COMMAND_TIME_S = 5.0
#: The command axes: axis -> (the channel it steps, the channel's value before the step).
_COMMAND_AXES = {"h_step_m": ("h_ref_m", H0_M), "V_step_mps": ("V_ref_mps", V0_MPS)}
METHODS = ("grid", "random", "lhs")
#: The axes that command a reference.
AXES_OF_REFERENCE = tuple(k for k, (component, _) in AXES.items() if component == "reference")


class SweepError(InputError):
    """A sweep spec that does not follow the schema; the message names the key."""


@dataclass(frozen=True)
class Axis:
    name: str
    low: float | None = None
    high: float | None = None
    values: tuple | None = None
    points: int = 5

    def grid(self) -> list:
        if self.values is not None:
            return list(self.values)
        return list(np.linspace(self.low, self.high, self.points))

    def at(self, u: float):
        """The axis value at the unit coordinate ``u`` in [0, 1)."""
        if self.values is not None:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        return float(self.low + u * (self.high - self.low))


@dataclass(frozen=True)
class Sample:
    """One run of a sweep: a controller and a value per axis."""

    id: str
    index: int
    controller: str
    values: dict

    def to_dict(self) -> dict:
        return {"id": self.id, "index": self.index, "controller": self.controller, **self.values}


@dataclass(frozen=True)
class SweepSpec:
    name: str
    controllers: tuple[str, ...]
    seed: int
    method: str
    samples: int
    stop_time_s: float
    step_s: float
    schedule: dict
    axes: tuple[Axis, ...]
    source: Path | None = None
    #: The aircraft the runs fly: a key of :data:`morphsim.scenario.PLANT_FMUS`.
    plant: str = "nonlinear"
    #: The controllers' mode where no ``mode`` axis sets it: ``"paper"`` or ``"preview"``.
    mode: str = "paper"
    #: ``[reference]``: channel -> :class:`~morphsim.control.reference.ReferenceChannel`
    reference: dict = field(default_factory=dict)

    @property
    def commanded(self) -> bool:
        """Whether the runs command a reference (a base channel or a command axis)."""
        return bool(self.reference) or any(AXES[a.name][0] == "reference" for a in self.axes)

    def channels(self, values: dict) -> dict[str, ReferenceChannel]:
        """The commanded channels of a sample's axis ``values`` (module docstring)."""
        out = dict(self.reference)
        time = values.get("command_time_s")
        for axis, (name, initial) in _COMMAND_AXES.items():
            base = out.get(name)
            if axis not in values and (time is None or base is None or base.kind not in
                                       ("step", "ramp")):  # fmt: skip
                continue  # nothing to step, or a constant or table, which no time moves
            if base is None:
                out[name] = _step(time if time is not None else DEFAULT_COMMAND_TIME_S,
                                  initial, initial + values[axis])  # fmt: skip
                continue
            t, v = base.times_s, base.values
            start = t[0] if time is None else time
            to = v[-1] if axis not in values else v[0] + values[axis]
            if base.kind == "step":
                out[name] = _step(start, v[0], to)
            else:  # a ramp: its length kept
                ramp = {"kind": "ramp", "start_time_s": start, "end_time_s": start + t[1] - t[0],
                        "from": v[0], "to": to}  # fmt: skip
                out[name] = channel_from_table(f"[reference] {name}", ramp)
        return out

    @property
    def aircraft_fmu(self) -> str:
        """The aircraft's FMU model, ``MorphingAircraft`` or ``MorphingAircraftLPV``."""
        return PLANT_FMUS[self.plant]

    def draw(self) -> list[Sample]:
        """Every distinct sample, controller by controller, in a fixed order.

        Points that repeat (a grid axis listing a value twice, random or Latin-hypercube
        sampling over choice axes only) are one run: the first is kept.
        """
        out, seen = [], set()
        for law in self.controllers:
            for values in self._points(law):
                key = json.dumps({"controller": law, **values}, sort_keys=True, default=float)
                sid = f"{law}-{hashlib.sha1(key.encode()).hexdigest()[:12]}"
                if sid not in seen:
                    seen.add(sid)
                    out.append(Sample(sid, len(out), law, values))
        return out

    def _points(self, law: str) -> list[dict]:
        if not self.axes:
            return [{}]
        if self.method == "grid":
            grids = [a.grid() for a in self.axes]
            return [self._values(combo) for combo in itertools.product(*grids)]
        # One generator per controller, seeded from the spec's seed and the controller's name,
        # so that adding a controller does not change another's samples.
        salt = int(hashlib.sha1(law.encode()).hexdigest()[:8], 16)
        rng = np.random.default_rng([self.seed, salt])
        n, d = self.samples, len(self.axes)
        if self.method == "random":
            u = rng.random((n, d))
        else:  # Latin hypercube: one sample in each of n strata per axis, strata shuffled
            u = (np.argsort(rng.random((n, d)), axis=0) + rng.random((n, d))) / n
        return [
            self._values([a.at(float(x)) for a, x in zip(self.axes, row, strict=True)]) for row in u
        ]

    def _values(self, combo) -> dict:
        return {
            a.name: (v if isinstance(v, str) else float(v))
            for a, v in zip(self.axes, combo, strict=True)
        }

    def run_parameters(self, sample: Sample) -> dict[str, dict]:
        """Component -> FMU parameter values for ``sample``."""
        s = dict(self.schedule)
        start, end = tuple(s.pop("from")), tuple(s.pop("to"))
        params: dict[str, dict] = {"schedule": s, "aircraft": {}, "controller": {}}
        extent, direction = 1.0, "forward"
        for name, value in sample.values.items():
            component = AXES[name][0]
            if component == "reference":
                continue  # the commanded channels, below
            if name == "extent":
                extent = value
            elif name == "direction":
                direction = value
            else:
                params[component][name] = value
        end = tuple(a + extent * (b - a) for a, b in zip(start, end, strict=True))
        if direction == "reverse":
            start, end = end, start
        s.update(
            from_sweep_ratio=start[0],
            from_span_ratio=start[1],
            to_sweep_ratio=end[0],
            to_span_ratio=end[1],
        )
        # The aircraft starts trimmed where the schedule starts (a reverse morph starts swept).
        params["aircraft"].update(initial_sweep_ratio=start[0], initial_span_ratio=start[1])
        params["controller"].setdefault("sample_period_s", self.step_s)
        channels = self.channels(sample.values)
        if channels:
            params["reference"] = {k: v for c, ch in sorted(channels.items())
                                   for k, v in channel_parameters(c, ch).items()}  # fmt: skip
        if params["controller"].setdefault("mode", self.mode) == "preview":
            # the commanded morph, bound to the controller as to the schedule
            params["controller"].update({f"morph_{k}": v for k, v in s.items()})
        elif "mode" not in sample.values:
            del params["controller"]["mode"]  # the paper mode: the runs as they were
        return params

    def preview(self, sample: Sample) -> bool:
        """Whether ``sample`` flies the preview mode."""
        return sample.values.get("mode", self.mode) == "preview"


def _step(time_s: float, before: float, after: float) -> ReferenceChannel:
    return channel_from_table("[reference]", {"kind": "step", "time_s": time_s, "from": before,
                                              "to": after})  # fmt: skip


def _check_commands(reference: dict, axes: tuple[Axis, ...], mode: str, stop_s: float) -> None:
    """A command axis steps a step, a ramp or nothing; a command time needs a step or ramp to
    time and falls within the run; the preview mode refuses a command (its plan is made at
    the operating point)."""
    names = {a.name for a in axes}
    for a in axes:
        if a.name == "command_time_s" and max(a.grid()) >= stop_s:
            raise SweepError(f"axes.command_time_s reaches {max(a.grid()):g} s, not before the "
                             f"run's end (experiment.stop_time_s = {stop_s:g} s)")  # fmt: skip
    for name, channel in reference.items():
        commands = channel.commands()
        if commands and commands[-1][0] >= stop_s:
            raise SweepError(
                f"[reference] {name}: a command at {commands[-1][0]:g} s starts after the "
                f"run's end (experiment.stop_time_s = {stop_s:g} s)"
            )
    for axis, (name, _) in _COMMAND_AXES.items():
        base = reference.get(name)
        if axis in names and base is not None and base.kind not in ("step", "ramp"):
            raise SweepError(f"axes.{axis} steps [reference] {name}, which must then be a step "
                             f"or a ramp, not a {base.kind}")  # fmt: skip
    timed = [n for n, _ in _COMMAND_AXES.values()
             if reference.get(n) is not None and reference[n].kind in ("step", "ramp")]  # fmt: skip
    if "command_time_s" in names and not timed and not names & set(_COMMAND_AXES):
        raise SweepError("axes.command_time_s times a command: add an h_step_m or V_step_mps "
                         "axis, or a step or ramp in [reference]")  # fmt: skip
    previews = mode == "preview" or any(a.name == "mode" and "preview" in a.values for a in axes)
    if (reference or names & set(AXES_OF_REFERENCE)) and previews:
        raise SweepError(
            "the preview mode does not follow a reference command (its plan is made at the "
            "operating point): sweep commands in mode = paper"
        )


def _range(where: str, value, valid: tuple) -> tuple[float, float]:
    numbers = isinstance(value, list) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    )
    if not numbers or len(value) != 2:
        raise SweepError(f"{where} = {value!r} must be [low, high]")
    low, high = float(value[0]), float(value[1])
    if not (math.isfinite(low) and math.isfinite(high) and low <= high):
        raise SweepError(f"{where} = {value!r} must be finite with low <= high")
    if isinstance(valid[0], float) and not (valid[0] <= low and high <= valid[1]):
        raise SweepError(f"{where} = {value!r} must lie in [{valid[0]:g}, {valid[1]:g}]")
    return low, high


def _axis(name: str, table) -> Axis:
    where = f"axes.{name}"
    if name not in AXES:
        raise SweepError(f"{where}: unknown axis; the axes are {', '.join(AXES)}")
    if (
        not isinstance(table, dict)
        or set(table) - {"range", "values", "points"}
        or (("range" in table) == ("values" in table))
    ):
        raise SweepError(
            f"{where} = {table!r} must be {{ range = [low, high] }} (optionally "
            "points = N) or { values = [...] }"
        )
    valid = AXES[name][1]
    if "values" in table:
        values = table["values"]
        if not isinstance(values, list) or not values:
            raise SweepError(f"{where}.values = {values!r} must be a non-empty list")
        for v in values:
            if isinstance(valid[0], str):
                if v not in valid:
                    raise SweepError(f"{where}.values: {v!r} is not one of {list(valid)}")
            else:
                _range(f"{where}.values", [v, v], valid)
        return Axis(name, values=tuple(v if isinstance(v, str) else float(v) for v in values))
    if isinstance(valid[0], str):
        raise SweepError(f"{where}: a choice axis takes values = {list(valid)}, not a range")
    low, high = _range(f"{where}.range", table["range"], valid)
    points = table.get("points", 5)
    if isinstance(points, bool) or not isinstance(points, int) or points < 1:
        raise SweepError(f"{where}.points = {points!r} must be an integer >= 1")
    return Axis(name, low, high, points=points)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and check a sweep spec; raises :class:`SweepError` naming the bad key."""
    path = Path(path)
    return parse_sweep(read_toml(path, SweepError, "sweep spec"), path)


def _table(where: str, value, known: set[str]) -> dict:
    if not isinstance(value, dict):
        raise SweepError(f"{where} = {value!r} must be a table")
    unknown = set(value) - known
    if unknown:
        raise SweepError(f"{where}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
    return value


def _real(where: str, value, low: float, high: float) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or not (low <= value <= high):
        raise SweepError(f"{where} = {value!r} must be a number in [{low:g}, {high:g}]")
    return float(value)


def _schedule(table) -> dict:
    from morphsim.control.schedule import PROFILES

    table = _table("schedule", table, {"start_time_s", "duration_s", "from", "to", "profile"})
    low, high = AXES["duration_s"][1]
    out = {
        "start_time_s": _real("schedule.start_time_s", table.get("start_time_s", 10.0), 0.0, 1e5),
        "duration_s": _real("schedule.duration_s", table.get("duration_s", 10.0), low, high),
    }
    for key, default in (("from", [0.0, 0.8]), ("to", [1.0, 0.0])):
        shape = table.get(key, default)
        if not isinstance(shape, list) or len(shape) != 2:
            raise SweepError(
                f"schedule.{key} = {shape!r} must be [lambda in [0, 1], xi in [0, 0.8]]"
            )
        out[key] = [
            _real(f"schedule.{key}[0] (lambda)", shape[0], 0.0, 1.0),
            _real(f"schedule.{key}[1] (xi)", shape[1], 0.0, 0.8),
        ]
    profile = table.get("profile", "quintic")
    if profile not in PROFILES:
        raise SweepError(f"schedule.profile = {profile!r} is not one of {list(PROFILES)}")
    out["profile"] = profile
    return out


def parse_sweep(data: dict, source: Path | None = None) -> SweepSpec:
    """Check a sweep spec (the TOML as a dict); raises :class:`SweepError` naming the bad key."""
    known = {"name", "controllers", "seed", "plant", "mode", "experiment", "schedule", "sampling",
             "axes", "reference"}  # fmt: skip
    if set(data) - known:
        raise SweepError(f"unknown keys {sorted(set(data) - known)}; known: {sorted(known)}")
    controllers = data.get("controllers", [AISMC.key])
    if not isinstance(controllers, list) or not controllers:
        raise SweepError(f"controllers = {controllers!r} must be a non-empty list")
    for c in controllers:
        if c not in LAWS:
            raise SweepError(f"controllers: {c!r} is not one of {list(LAWS)}")
    if len(set(controllers)) != len(controllers):
        raise SweepError(f"controllers = {controllers!r} names a controller twice")
    plant = data.get("plant", "nonlinear")
    if plant not in PLANT_FMUS:
        raise SweepError(f"plant = {plant!r} is not one of {', '.join(map(repr, PLANT_FMUS))}")
    mode = data.get("mode", "paper")
    if mode not in MODES:
        raise SweepError(f"mode = {mode!r} is not one of {', '.join(map(repr, MODES))}")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SweepError(f"seed = {seed!r} must be an integer >= 0")
    exp = _table("experiment", data.get("experiment", {}), {"stop_time_s", "step_s"})
    stop = _real("experiment.stop_time_s", exp.get("stop_time_s", 40.0), 1e-3, 1e5)
    step = _real("experiment.step_s", exp.get("step_s", 0.002), 1e-5, 1.0)
    sampling = _table("sampling", data.get("sampling", {}), {"method", "samples"})
    method = sampling.get("method", "lhs")
    if method not in METHODS:
        raise SweepError(f"sampling.method = {method!r} is not one of {list(METHODS)}")
    n = sampling.get("samples", 20)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SweepError(f"sampling.samples = {n!r} must be an integer >= 1")
    schedule = _schedule(data.get("schedule", {}))
    axes_table = data.get("axes", {})
    if not isinstance(axes_table, dict):
        raise SweepError(f"axes = {axes_table!r} must be a table of axis = {{ ... }}")
    axes = tuple(_axis(k, v) for k, v in axes_table.items())
    try:
        reference = _reference("reference", data.get("reference", {}))
    except ScenarioError as exc:
        raise SweepError(str(exc)) from None
    _check_commands(reference, axes, mode, stop)
    for a in axes:
        if AXES[a.name][0] == "controller" and a.name != "mode":
            # A gain axis needs the gain in every law swept (the registry's gains).
            having = [key for key, law in LAWS.items() if a.name in law.gain_names]
            for law in controllers:
                if law not in having:
                    raise SweepError(
                        f"axes.{a.name}: controller {law!r} has no gain "
                        f"{a.name!r} (only {having} do)"
                    )
    durations = [max(a.grid()) for a in axes if a.name == "duration_s"]
    longest = durations[0] if durations else schedule["duration_s"]
    start = schedule["start_time_s"]
    if stop < start + longest:
        raise SweepError(
            f"experiment.stop_time_s = {stop:g} ends before the longest morph does "
            f"(start {start:g} s + {longest:g} s)"
        )
    return SweepSpec(
        str(data.get("name", source.stem if source else "sweep")),
        tuple(controllers),
        seed,
        method,
        n,
        stop,
        step,
        schedule,
        axes,
        source,
        plant,
        mode,
        reference,
    )
