"""Scenario files (TOML): which FMUs, which parameters, which experiment, which variations.

A scenario expands to runs, one per (controller, variation). Each run is materialized as an SSP
1.0 archive (:func:`export_ssp`): schedule, aircraft and controller FMUs from a build folder
(``build_fmus.py``), one ``.ssv`` parameter set per component, the closed-loop connections, and
the DefaultExperiment. The schema (docs/scenarios.md)::

    name = "case1"
    description = "..."

    [system]
    controllers = ["aismc", "ismc", "smc", "hinf"]

    [system.schedule]          # MorphingSchedule parameters (defaults: the paper's manoeuvre)
    start_time_s = 10.0
    duration_s = 10.0
    from = [0.0, 0.8]          # (lambda, xi)
    to = [1.0, 0.0]
    profile = "quintic"

    [system.aircraft]          # MorphingAircraft parameters, for every run
    max_substep_s = 0.002

    [system.controller]        # controller parameters, for every run
    sample_period_s = 0.002

    [experiment]
    stop_time_s = 40.0
    step_s = 0.002

    [[variations]]             # each a name and parameter overrides per component
    name = "nominal"

    [[variations]]
    name = "CL+10"
    aircraft = { delta_CL = 0.10, delta_CD = 0.10, delta_CM = 0.10 }
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from morphsim.cosim.ssp import Component, Connection, write_ssp

CONTROLLER_FMUS = {"aismc": "AISMC", "ismc": "ISMC", "smc": "SMC", "hinf": "LFRHinf"}
SHAPE = ("sweep_ratio", "sweep_rate_per_s", "sweep_accel_per_s2", "span_ratio",
         "span_rate_per_s", "span_accel_per_s2")  # fmt: skip
MEASUREMENTS = ("V_mps", "alpha_deg", "q_degps", "theta_deg", "h_m")
COMMANDS = ("elevator_deg", "throttle_pct")


class ScenarioError(ValueError):
    """A scenario file that does not follow the schema; the message names the key."""


@dataclass(frozen=True)
class Run:
    """One run of a scenario: a controller and the parameters of each component."""

    name: str
    controller: str
    variation: str
    parameters: dict[str, dict[str, float | str]]  # component -> name -> value

    def perturbation(self):
        """The aircraft's model perturbation (eq. 72) as a core :class:`Perturbation`."""
        from morphsim.aircraft.dynamics import Perturbation

        a = self.parameters["aircraft"]
        return Perturbation(*(float(a.get(f"delta_{k}", 0.0)) for k in ("CL", "CD", "CM", "Q")),
                            mass=float(a.get("delta_mass", 0.0)))  # fmt: skip

    def schedule(self):
        """The morph as a core :class:`MorphingSchedule` (the schedule FMU's defaults filled)."""
        from morphsim.control.schedule import MorphingSchedule

        s, d = self.parameters["schedule"], MorphingSchedule()

        def get(key: str, default: float) -> float:
            return float(s.get(key, default))

        return MorphingSchedule(
            get("start_time_s", d.start_s), get("duration_s", d.duration_s),
            (get("from_sweep_ratio", d.start[0]), get("from_span_ratio", d.start[1])),
            (get("to_sweep_ratio", d.end[0]), get("to_span_ratio", d.end[1])),
            str(s.get("profile", d.profile)),
        )  # fmt: skip


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    controllers: tuple[str, ...]
    stop_time_s: float
    step_s: float
    schedule: dict[str, float | str]
    aircraft: dict[str, float]
    controller: dict[str, float]
    variations: tuple[dict, ...]
    source: Path | None = None

    @property
    def morph_start_s(self) -> float:
        return float(self.schedule.get("start_time_s", 10.0))

    def runs(self) -> list[Run]:
        out = []
        for law in self.controllers:
            for var in self.variations:
                params = {
                    "schedule": dict(self.schedule),
                    "aircraft": {**self.aircraft, **var.get("aircraft", {})},
                    "controller": {**self.controller, **var.get("controller", {})},
                }
                out.append(Run(f"{law}-{var['name']}", law, var["name"], params))
        return out


def _number(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where} = {value!r} must be a finite number")
    return float(value)


def _schedule(table: dict) -> dict[str, float | str]:
    known = {"start_time_s", "duration_s", "from", "to", "profile"}
    unknown = set(table) - known
    if unknown:
        raise ScenarioError(f"[system.schedule] has unknown keys {sorted(unknown)}; "
                            f"known: {sorted(known)}")  # fmt: skip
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
        out["profile"] = str(table["profile"])
    return out


def _numbers(where: str, table) -> dict[str, float]:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where} must be a table of parameter = number")
    return {k: _number(f"{where}.{k}", v) for k, v in table.items()}


def read_toml(path: Path, error: type[ValueError], what: str) -> dict:
    """The TOML table in ``path``; ``error`` names the file when it is missing or not TOML."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file; errors name the key and what it must be."""
    path = Path(path)
    data = read_toml(path, ScenarioError, "scenario file")
    system = data.get("system", {})
    controllers = tuple(system.get("controllers", ["aismc"]))
    for c in controllers:
        if c not in CONTROLLER_FMUS:
            raise ScenarioError(f"system.controllers: {c!r} is not one of "
                                f"{', '.join(CONTROLLER_FMUS)}")  # fmt: skip
    experiment = data.get("experiment", {})
    stop = _number("experiment.stop_time_s", experiment.get("stop_time_s", 40.0))
    step = _number("experiment.step_s", experiment.get("step_s", 0.002))
    if not (0 < step <= stop):
        raise ScenarioError(f"experiment.step_s = {step!r} must be in (0, stop_time_s]")
    variations = data.get("variations") or [{"name": "nominal"}]
    names = set()
    for i, var in enumerate(variations):
        if "name" not in var:
            raise ScenarioError(f"variations[{i}] has no name")
        if var["name"] in names:
            raise ScenarioError(f"variations: the name {var['name']!r} appears twice")
        names.add(var["name"])
        for comp in ("aircraft", "controller"):
            if comp in var:
                var[comp] = _numbers(f"variations[{i}].{comp}", var[comp])
        unknown = set(var) - {"name", "aircraft", "controller"}
        if unknown:
            raise ScenarioError(f"variations[{i}] has unknown keys {sorted(unknown)}")
    scenario = Scenario(
        name=str(data.get("name", path.stem)),
        description=str(data.get("description", "")),
        controllers=controllers,
        stop_time_s=stop,
        step_s=step,
        schedule=_schedule(system.get("schedule", {})),
        aircraft=_numbers("system.aircraft", system.get("aircraft", {})),
        controller=_numbers("system.controller", system.get("controller", {})),
        variations=tuple(variations),
        source=path,
    )  # fmt: skip
    try:  # the core schedule checks the shapes' ranges, the duration and the profile
        scenario.runs()[0].schedule()
    except ValueError as exc:
        raise ScenarioError(f"system.schedule: {exc}") from None
    return scenario


def connections() -> list[Connection]:
    """The closed loop: schedule -> aircraft and controller; aircraft <-> controller."""
    conns = [Connection("schedule", n, "aircraft", n) for n in SHAPE]
    conns += [Connection("schedule", n, "controller", n) for n in ("sweep_ratio", "span_ratio")]
    conns += [Connection("aircraft", n, "controller", n) for n in MEASUREMENTS]
    conns += [Connection("controller", n, "aircraft", n) for n in COMMANDS]
    return conns


def export_ssp(scenario: Scenario, fmu_dir: str | Path, out: str | Path,
               step_s: float | None = None) -> list[tuple[Run, Path]]:  # fmt: skip
    """Write one SSP archive per run into ``out``; returns (run, archive) pairs."""
    fmu_dir, out = Path(fmu_dir), Path(out)
    needed = ["MorphingSchedule", "MorphingAircraft",
              *(CONTROLLER_FMUS[c] for c in scenario.controllers)]  # fmt: skip
    missing = [m for m in needed if not (fmu_dir / f"{m}.fmu").is_file()]
    if missing:
        raise ScenarioError(f"{fmu_dir} lacks {', '.join(missing)}.fmu; run build_fmus.py "
                            f"--out {fmu_dir}")  # fmt: skip
    pairs = []
    for run in scenario.runs():
        params = {k: dict(v) for k, v in run.parameters.items()}
        params["controller"].setdefault("sample_period_s", step_s or scenario.step_s)
        comps = [
            Component("schedule", fmu_dir / "MorphingSchedule.fmu", params["schedule"]),
            Component("aircraft", fmu_dir / "MorphingAircraft.fmu", params["aircraft"]),
            Component("controller", fmu_dir / f"{CONTROLLER_FMUS[run.controller]}.fmu",
                      params["controller"]),
        ]  # fmt: skip
        path = write_ssp(out / f"{scenario.name}-{run.name}.ssp", f"{scenario.name}-{run.name}",
                         comps, connections(), 0.0, scenario.stop_time_s)  # fmt: skip
        pairs.append((run, path))
    return pairs
