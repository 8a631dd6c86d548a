"""The scenario file's schema: its tables, keys and values checked, each to what a
:class:`~morphsim.scenario.Scenario` holds, or a one-line :class:`ScenarioError` naming the key,
the bad value and what it must be (docs/scenarios.md). :mod:`morphsim.scenario` re-exports the
public names.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from pathlib import Path

from morphsim.aircraft.lpv_plant import LPV_SOURCES
from morphsim.control.reference import (
    CHANNEL_RANGES,
    CHANNELS,
    KINDS,
    channel_from_table,
    channel_parameters,
    parameter_names,
)
from morphsim.control.registry import LAWS
from morphsim.control.schedule import PROFILES
from morphsim.errors import InputError
from morphsim.preview.law import MODES

__all__ = [
    "CHOICES",
    "COMMANDS",
    "COMPONENT_FMUS",
    "CONTROLLER_FMUS",
    "KEYS",
    "MEASUREMENTS",
    "MORPH_PARAMETERS",
    "PLANT_FMUS",
    "SENSOR_KEYS",
    "SHAPE",
    "ScenarioError",
    "read_toml",
]

#: law key -> its controller FMU's model (from the registry, :data:`morphsim.control.LAWS`)
CONTROLLER_FMUS = {key: law.fmu_model for key, law in LAWS.items()}
SHAPE = (
    "sweep_ratio",
    "sweep_rate_per_s",
    "sweep_accel_per_s2",
    "span_ratio",
    "span_rate_per_s",
    "span_accel_per_s2",
)
MEASUREMENTS = ("V_mps", "alpha_deg", "q_degps", "theta_deg", "h_m")
COMMANDS = ("elevator_deg", "throttle_pct")
#: component -> its FMU (the controller's is the run's law, CONTROLLER_FMUS)
COMPONENT_FMUS = {"schedule": "MorphingSchedule", "aircraft": "MorphingAircraft",
                  "reference": "ReferenceCommand"}  # fmt: skip
#: ``[system] plant`` -> the aircraft's FMU: the nonlinear model, or the design's LPV model
PLANT_FMUS = {"nonlinear": "MorphingAircraft", "lpv": "MorphingAircraftLPV"}
#: The FMUs' parameters that choose, and their choices: a scenario names a choice, the FMUs
#: take its Integer code (:func:`fmu_parameters`; 1 for the first choice, docs/fmus.md).
CHOICES = {"lpv_source": LPV_SOURCES, "profile": PROFILES, "mode": MODES, "morph_profile": PROFILES,
           **{parameter_names(c)["kind"][0]: KINDS for c in CHANNELS}}  # fmt: skip
#: The schedule's parameters a preview controller takes too: schedule key -> controller key.
MORPH_PARAMETERS = {k: f"morph_{k}" for k in ("start_time_s", "duration_s", "from_sweep_ratio",
                    "from_span_ratio", "to_sweep_ratio", "to_span_ratio", "profile")}  # fmt: skip
#: table -> the keys it may hold
KEYS = {
    "the top level": {"name", "description", "system", "experiment", "variations"},
    "[system]": {
        "controllers",
        "plant",
        "schedule",
        "aircraft",
        "controller",
        "sensors",
        "reference",
    },
    "[system.schedule]": {"start_time_s", "duration_s", "from", "to", "profile"},
    "[experiment]": {"stop_time_s", "step_s"},
    "[[variations]]": {"name", "aircraft", "controller", "sensors", "reference"},
}
#: The Sensors FMU's parameters a scenario may set: a standard deviation and a bias per
#: measured state (in its unit), and the noise's seed.
_SENSED = ("V_mps", "alpha_deg", "q_degps", "theta_deg", "h_m")
SENSOR_KEYS = (*(f"noise_{n}" for n in _SENSED), *(f"bias_{n}" for n in _SENSED), "seed")


class ScenarioError(InputError):
    """A scenario file that does not follow the schema; the message names the key."""


def _number(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where} = {value!r} must be a finite number")
    return float(value)


def _table(where: str, value, kind: str | None = None) -> dict:
    """``value`` checked to be a table holding only the keys of ``KEYS[kind or where]``."""
    known = KEYS[kind or where]
    if not isinstance(value, dict):
        raise ScenarioError(f"{where} = {value!r} must be a table")
    unknown = sorted(set(value) - known)
    if unknown:
        hints = [
            f"{m[0]!r}" + (f" for {k!r}" if len(unknown) > 1 else "")
            for k in unknown
            if (m := difflib.get_close_matches(k, known, n=1))
        ]
        hint = f" (did you mean {', '.join(hints)}?)" if hints else ""
        raise ScenarioError(
            f"{where} has unknown keys {unknown}{hint}; valid keys: {sorted(known)}"
        )
    return value


def _schedule(table) -> dict[str, float | str]:
    table = _table("[system.schedule]", table)
    out: dict[str, float | str] = {}
    for key in ("start_time_s", "duration_s"):
        if key in table:
            out[key] = _number(f"system.schedule.{key}", table[key])
    for key, prefix in (("from", "from"), ("to", "to")):
        if key in table:
            pair = table[key]
            if not isinstance(pair, list) or len(pair) != 2:
                raise ScenarioError(f"system.schedule.{key} = {pair!r} must be [lambda, xi]")
            out[f"{prefix}_sweep_ratio"] = _number(f"system.schedule.{key}[0]", pair[0])
            out[f"{prefix}_span_ratio"] = _number(f"system.schedule.{key}[1]", pair[1])
    if "profile" in table:
        out["profile"] = _choice("system.schedule", "profile", table["profile"])
    return out


def _choice(where: str, key: str, value) -> str:
    if value not in CHOICES[key]:
        raise ScenarioError(
            f"{where}.{key} = {value!r} is not one of {', '.join(map(repr, CHOICES[key]))}"
        )
    return value


def _parameters(where: str, table) -> dict[str, float | str]:
    """A table of FMU parameters: numbers, and the few text parameters of :data:`CHOICES`,
    each one of its choices."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where} must be a table of parameter = number")
    out: dict[str, float | str] = {}
    for k, v in table.items():
        if k in CHANNELS and where.endswith("controller"):
            raise ScenarioError(
                f"{where}.{k} is a command, not a controller parameter: set it in "
                f"[system.reference] or a variation's reference, e.g. reference = {{ {k} = "
                '{ kind = "step", time_s = 5.0, from = ..., to = ... } }'
            )
        if k in CHOICES:
            out[k] = _choice(where, k, v)
        else:
            out[k] = _number(f"{where}.{k}", v)
    return out


def read_toml(path: Path, error: type[ValueError], what: str) -> dict:
    """The TOML table in ``path``; ``error`` names the file when it is missing or not TOML."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def _text(where: str, value) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(f"{where} = {value!r} must be a non-empty string")
    return value


def _variations(value) -> tuple[dict, ...]:
    if not isinstance(value, list) or not value:
        raise ScenarioError(f"variations = {value!r} must be one or more [[variations]] tables")
    out, names = [], set()
    for i, var in enumerate(value):
        var = _table(f"variations[{i}]", var, "[[variations]]")
        if "name" not in var:
            raise ScenarioError(f"variations[{i}] has no name")
        name = _text(f"variations[{i}].name", var["name"])
        if name in names:
            raise ScenarioError(f"variations: the name {name!r} appears twice")
        names.add(name)
        changes = {
            comp: _parameters(f"variations[{i}].{comp}", var[comp])
            for comp in ("aircraft", "controller")
            if comp in var
        }
        if "sensors" in var:
            changes["sensors"] = _sensors(f"variations[{i}].sensors", var["sensors"])
        if "reference" in var:
            changes["reference"] = _reference(f"variations[{i}].reference", var["reference"])
        out.append({"name": name, **changes})
    return tuple(out)


def _sensors(where: str, table) -> dict[str, float | int]:
    """The Sensors FMU's parameters: standard deviations >= 0, biases, an integer seed."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where} must be a table of {', '.join(SENSOR_KEYS)}")
    out: dict[str, float | int] = {}
    for k, v in table.items():
        if k not in SENSOR_KEYS:
            raise ScenarioError(f"{where}.{k} is not one of {', '.join(SENSOR_KEYS)}")
        if k == "seed":
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**31:
                raise ScenarioError(f"{where}.seed = {v!r} must be an integer in [0, 2^31)")
            out[k] = v
            continue
        out[k] = _number(f"{where}.{k}", v)
        if k.startswith("noise_") and out[k] < 0:
            raise ScenarioError(f"{where}.{k} = {v!r} must be >= 0 (a standard deviation)")
    return out


def _reference(where: str, table) -> dict:
    """``[system.reference]`` or a variation's ``reference``: channel -> ReferenceChannel."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where} must be a table of {' and/or '.join(CHANNELS)}")
    out = {}
    for k, v in table.items():
        if k not in CHANNELS:
            hint = difflib.get_close_matches(k, CHANNELS, n=1)
            raise ScenarioError(
                f"{where}.{k} is not a commanded channel"
                + (f" (did you mean {hint[0]!r}?)" if hint else "")
                + f"; valid: {', '.join(CHANNELS)}"
            )
        try:
            out[k] = channel_from_table(f"{where}.{k}", v)
            channel_parameters(k, out[k])  # fits the FMU's table slots
        except InputError as exc:
            raise ScenarioError(str(exc)) from None
        low, high = CHANNEL_RANGES[k]
        outside = [x for x in out[k].values if not low <= x <= high]
        if outside:
            raise ScenarioError(f"{where}.{k}: the value {outside[0]!r} is outside "
                                f"[{low:g}, {high:g}]")  # fmt: skip
    return out


def _controllers(value) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise ScenarioError(
            f"system.controllers = {value!r} must be a non-empty list of "
            f"{', '.join(CONTROLLER_FMUS)}"
        )
    for c in value:
        if c not in CONTROLLER_FMUS:
            raise ScenarioError(
                f"system.controllers: {c!r} is not one of {', '.join(CONTROLLER_FMUS)}"
            )
    if len(set(value)) != len(value):
        raise ScenarioError(f"system.controllers = {value!r} names a controller twice")
    return tuple(value)


def _plant(value) -> str:
    if value not in PLANT_FMUS:
        raise ScenarioError(
            f"system.plant = {value!r} is not one of {', '.join(map(repr, PLANT_FMUS))}"
        )
    return value
