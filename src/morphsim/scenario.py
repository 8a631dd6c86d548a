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

    [system.reference]         # commanded V_ref_mps and h_ref_m (ReferenceCommand FMU)
    h_ref_m = { kind = "step", time_s = 5.0, from = 9144.0, to = 9194.0 }

A ``[system.reference]`` channel (and a variation's ``reference``, which replaces the base's
channel whole) is a constant, step, ramp or table (:mod:`morphsim.control.reference`); the
ReferenceCommand FMU enters only the runs that command something, so the others' archives are
as without it.

Every table (and the top level) refuses keys it does not know, and the stop time must not end
before the morph does: a typo fails with the file, the table and the valid keys named, never a
run on the defaults. The FMU parameter names are checked against the FMUs' modelDescription.xml
when the FMUs are known (:func:`check_parameters`, which :func:`export_ssp` calls before it writes
anything).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from morphsim.checks import choice_code
from morphsim.control.reference import (
    CHANNELS,
    Commands,
    channel_from_parameters,
    channel_parameters,
    parameter_names,
)
from morphsim.control.registry import AISMC
from morphsim.cosim.ssp import (
    Component,
    Connection,
    identifier,
    read_fmu_description,
    write_ssp,
)
from morphsim.preview.law import MODES
from morphsim.scenario_schema import (
    CHOICES,
    COMMANDS,
    COMPONENT_FMUS,
    CONTROLLER_FMUS,
    KEYS,
    MEASUREMENTS,
    MORPH_PARAMETERS,
    PLANT_FMUS,
    SENSOR_KEYS,
    SHAPE,
    ScenarioError,
    _controllers,
    _number,
    _parameters,
    _plant,
    _reference,
    _schedule,
    _sensors,
    _table,
    _text,
    _variations,
    read_toml,
)

__all__ = [
    "CHOICES",
    "COMMANDS",
    "COMPONENT_FMUS",
    "CONTROLLER_FMUS",
    "KEYS",
    "MEASUREMENTS",
    "PLANT_FMUS",
    "SENSOR_KEYS",
    "SHAPE",
    "Run",
    "Scenario",
    "ScenarioError",
    "check_parameters",
    "connections",
    "export_ssp",
    "fmu_parameters",
    "load_scenario",
    "parse_scenario",
    "read_toml",
]


@dataclass(frozen=True)
class Run:
    """One run of a scenario: a controller and the parameters of each component."""

    name: str
    controller: str
    variation: str
    parameters: dict[str, dict[str, float | str]]  # component -> name -> value

    @property
    def mode(self) -> str:
        """The controller's mode: ``"paper"`` (default) or ``"preview"``."""
        return str(self.parameters["controller"].get("mode", "paper"))

    def perturbation(self):
        """The aircraft's model perturbation (eq. 72) as a core :class:`Perturbation`."""
        from morphsim.aircraft.dynamics import Perturbation

        a = self.parameters["aircraft"]
        return Perturbation(
            *(float(a.get(f"delta_{k}", 0.0)) for k in ("CL", "CD", "CM", "Q")),
            mass=float(a.get("delta_mass", 0.0)),
        )

    def commands(self, V0_mps: float, h0_m: float) -> Commands:
        """The run's commanded ``(V_ref, h_ref)`` (the ReferenceCommand FMU's parameters read
        back); a channel the run does not command is the constant ``V0_mps`` or ``h0_m``."""
        ref = self.parameters.get("reference", {})
        channels = {}
        for name in CHANNELS:
            kind = ref.get(parameter_names(name)["kind"][0])
            if kind is not None:
                channels[name] = channel_from_parameters(name, kind, ref)
        return Commands(V0_mps, h0_m, **channels)

    def schedule(self):
        """The morph as a core :class:`MorphingSchedule` (the schedule FMU's defaults filled)."""
        from morphsim.control.schedule import MorphingSchedule

        s, d = self.parameters["schedule"], MorphingSchedule()

        def get(key: str, default: float) -> float:
            return float(s.get(key, default))

        return MorphingSchedule(
            get("start_time_s", d.start_s),
            get("duration_s", d.duration_s),
            (get("from_sweep_ratio", d.start[0]), get("from_span_ratio", d.start[1])),
            (get("to_sweep_ratio", d.end[0]), get("to_span_ratio", d.end[1])),
            str(s.get("profile", d.profile)),
        )


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    controllers: tuple[str, ...]
    stop_time_s: float
    step_s: float
    schedule: dict[str, float | str]
    aircraft: dict[str, float | str]
    controller: dict[str, float | str]
    variations: tuple[dict, ...]
    source: Path | None = None
    plant: str = "nonlinear"
    #: ``[system.sensors]``: the Sensors FMU enters a run only where this or its variation's
    #: ``sensors`` sets something
    sensors: dict = field(default_factory=dict)
    #: ``[system.reference]``: channel -> ReferenceChannel; the ReferenceCommand FMU enters a
    #: run only where this or its variation's ``reference`` commands a channel
    reference: dict = field(default_factory=dict)

    @property
    def aircraft_fmu(self) -> str:
        """The aircraft's FMU model: :data:`PLANT_FMUS` of :attr:`plant`."""
        return PLANT_FMUS[self.plant]

    def overridden(
        self,
        plant: str | None = None,
        controllers: Sequence[str] | None = None,
        mode: str | None = None,
    ) -> Scenario:
        """This scenario on another plant, with other controllers or in another controller
        mode (for every run: the command line wins over a variation's ``controller`` and
        ``[system.controller]``), checked as the file's keys are. The name gains what
        changed (``case2`` on the LPV plant with ISMC only is ``case2_lpv_ismc``), so that
        its default results folder is not the file's."""
        changes: dict = {}
        name = self.name
        if mode is not None:
            choice_code("--mode", MODES, mode)
            if mode != "paper" or any(r.mode != "paper" for r in self.runs()):
                changes["controller"] = {**self.controller, "mode": mode}
                changes["variations"] = tuple(
                    {**v, "controller": {**v["controller"], "mode": mode}} if "mode" in
                    v.get("controller", {}) else v for v in self.variations)  # fmt: skip
                name += f"_{mode}"
        if plant is not None and plant != self.plant:
            changes["plant"] = _plant(plant)
            name += f"_{plant}"
        if controllers is not None and tuple(controllers) != self.controllers:
            changes["controllers"] = _controllers(list(controllers))
            name += "_" + "-".join(controllers)
        if not changes:
            return self
        out = replace(self, name=name, **changes)
        _commanded_previews(out)
        return out

    @property
    def morph_start_s(self) -> float:
        return float(self.schedule.get("start_time_s", 10.0))

    def _starts_trimmed(self) -> dict[str, float]:
        """The aircraft's initial shape where the morph starts elsewhere than the aircraft
        FMU's default (0, 0.8), so that the aircraft starts trimmed where the schedule has it
        (only then: the archives of morphs from the default shape stay as they were)."""
        s = self.schedule
        start = (float(s.get("from_sweep_ratio", 0.0)), float(s.get("from_span_ratio", 0.8)))
        if start == (0.0, 0.8):
            return {}
        return {"initial_sweep_ratio": start[0], "initial_span_ratio": start[1]}

    def runs(self) -> list[Run]:
        out = []
        for law in self.controllers:
            for var in self.variations:
                params = {
                    "schedule": dict(self.schedule),
                    "aircraft": {
                        **self._starts_trimmed(),
                        **self.aircraft,
                        **var.get("aircraft", {}),
                    },
                    "controller": {**self.controller, **var.get("controller", {})},
                }
                sensors = {**self.sensors, **var.get("sensors", {})}
                if sensors:
                    params["sensors"] = sensors
                reference = {**self.reference, **var.get("reference", {})}
                if reference:  # each channel whole: the variation's replaces the base's
                    params["reference"] = {
                        k: v
                        for c, ch in sorted(reference.items())
                        for k, v in channel_parameters(c, ch).items()
                    }
                out.append(Run(f"{law}-{var['name']}", law, var["name"], params))
        return out


def _commands_within(scenario: Scenario) -> None:
    """Every command starts before the run ends (its figures need a response to measure)."""
    tables = [("system.reference", scenario.reference)] + [
        (f"variations[{i}].reference", v["reference"])
        for i, v in enumerate(scenario.variations) if "reference" in v
    ]  # fmt: skip
    for where, channels in tables:
        for name, channel in channels.items():
            commands = channel.commands()
            if commands and commands[-1][0] >= scenario.stop_time_s:
                raise ScenarioError(
                    f"{where}.{name}: a command at {commands[-1][0]:g} s starts after the "
                    f"run's end (experiment.stop_time_s = {scenario.stop_time_s:g} s)"
                )


def _commanded_previews(scenario: Scenario) -> None:
    """A reference command in a preview run is refused: its plan is made at the operating
    point's command (the paper mode shapes commands, :mod:`morphsim.control.command`)."""
    for run in scenario.runs():
        if run.mode == "preview" and "reference" in run.parameters:
            raise ScenarioError(
                f"run {run.name}: mode = preview does not follow a reference command (its "
                "plan is made at the operating point); fly the command in mode = paper"
            )


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file; errors name the file, the key and what it must be."""
    path = Path(path)
    data = read_toml(path, ScenarioError, "scenario file")
    try:
        return parse_scenario(data, path)
    except ScenarioError as exc:
        raise ScenarioError(f"scenario file {path}: {exc}") from None


def parse_scenario(data: dict, source: Path | None = None) -> Scenario:
    """Check a scenario (the TOML as a dict); raises :class:`ScenarioError` naming the key."""
    _table("the top level", data)
    system = _table("[system]", data.get("system", {}))
    experiment = _table("[experiment]", data.get("experiment", {}))
    stop = _number("experiment.stop_time_s", experiment.get("stop_time_s", 40.0))
    step = _number("experiment.step_s", experiment.get("step_s", 0.002))
    if not (0 < step <= stop):
        raise ScenarioError(f"experiment.step_s = {step!r} must be in (0, stop_time_s]")
    default_name = source.stem if source is not None else "scenario"
    scenario = Scenario(
        name=_text("name", data.get("name", default_name)),
        description=str(data.get("description", "")),
        controllers=_controllers(system.get("controllers", [AISMC.key])),
        stop_time_s=stop,
        step_s=step,
        schedule=_schedule(system.get("schedule", {})),
        aircraft=_parameters("system.aircraft", system.get("aircraft", {})),
        controller=_parameters("system.controller", system.get("controller", {})),
        variations=_variations(data.get("variations", [{"name": "nominal"}])),
        source=source,
        plant=_plant(system.get("plant", "nonlinear")),
        sensors=_sensors("system.sensors", system.get("sensors", {})),
        reference=_reference("system.reference", system.get("reference", {})),
    )
    _commanded_previews(scenario)
    _commands_within(scenario)
    try:  # the core schedule checks the shapes' ranges, the duration and the profile
        morph = scenario.runs()[0].schedule()
    except ValueError as exc:
        raise ScenarioError(f"system.schedule: {exc}") from None
    end = morph.start_s + morph.duration_s
    if stop < end:
        raise ScenarioError(
            f"experiment.stop_time_s = {stop:g} s ends before the morph does "
            f"(system.schedule: start {morph.start_s:g} s + duration "
            f"{morph.duration_s:g} s = {end:g} s)"
        )
    return scenario


def check_parameters(scenario: Scenario, fmu_dir: str | Path) -> None:
    """Every FMU parameter the scenario sets must be a parameter in its FMU's modelDescription.

    Raises :class:`ScenarioError` (one line: the scenario, the key, the FMU and its parameter
    names) at the first that is not, so a typo fails once, before any run, not in every run.
    """
    fmu_dir = Path(fmu_dir)
    known: dict[str, set[str]] = {}

    def parameters_of(model: str) -> set[str]:
        if model not in known:
            try:
                md = read_fmu_description(fmu_dir / f"{model}.fmu")
            except ValueError as exc:
                raise ScenarioError(str(exc)) from None
            known[model] = {v.name for v in md.modelVariables if v.causality == "parameter"}
        return known[model]

    checks = [
        ("system.schedule", COMPONENT_FMUS["schedule"], scenario.schedule),
        ("system.aircraft", scenario.aircraft_fmu, scenario.aircraft),
    ]
    for law in scenario.controllers:
        checks.append(("system.controller", CONTROLLER_FMUS[law], scenario.controller))
    for i, var in enumerate(scenario.variations):
        where = f"variations[{i}] ({var['name']})"
        checks.append((f"{where}.aircraft", scenario.aircraft_fmu, var.get("aircraft", {})))
        for law in scenario.controllers:
            checks.append((f"{where}.controller", CONTROLLER_FMUS[law], var.get("controller", {})))
    for run in scenario.runs():
        if "reference" in run.parameters:
            checks.append((f"run {run.name} reference", COMPONENT_FMUS["reference"],
                           run.parameters["reference"]))  # fmt: skip
    for where, model, values in checks:
        valid = parameters_of(model)
        for name in values:
            if name not in valid:
                raise ScenarioError(
                    f"scenario {scenario.source or scenario.name}: {where}.{name} is not a "
                    f"parameter of {model} ({fmu_dir / f'{model}.fmu'}); its parameters: "
                    f"{', '.join(sorted(valid))}"
                )


def connections(sensors: bool = False, commanded: Sequence[str] = ()) -> list[Connection]:
    """The closed loop: schedule -> aircraft and controller; aircraft <-> controller, the
    measurements through the sensors where a run has them; the reference's ``commanded``
    channels (of :data:`~morphsim.control.reference.CHANNELS`) -> the controller."""
    conns = [Connection("schedule", n, "aircraft", n) for n in SHAPE]
    conns += [Connection("schedule", n, "controller", n) for n in ("sweep_ratio", "span_ratio")]
    if sensors:
        conns += [Connection("aircraft", n, "sensors", n) for n in MEASUREMENTS]
        conns += [Connection("sensors", _measured(n), "controller", n) for n in MEASUREMENTS]
    else:
        conns += [Connection("aircraft", n, "controller", n) for n in MEASUREMENTS]
    conns += [Connection("controller", n, "aircraft", n) for n in COMMANDS]
    conns += [Connection("reference", n, "controller", n) for n in commanded]
    return conns


def _measured(name: str) -> str:
    """The Sensors FMU's output for a measurement input: ``V_mps`` -> ``V_measured_mps``."""
    stem, unit = name.split("_", 1)
    return f"{stem}_measured_{unit}"


def fmu_parameters(parameters: dict[str, dict]) -> dict[str, dict]:
    """``component -> name -> value`` as the FMUs take them: each choice (:data:`CHOICES`,
    named in scenarios) as its FMI Integer code, because some engines ignore ``ssv:String``;
    numbers as they are."""
    return {
        component: {
            k: choice_code(f"{component}.{k}", CHOICES[k], v) if k in CHOICES else v
            for k, v in values.items()
        }
        for component, values in parameters.items()
    }


def ssd_names(scenario: Scenario, runs: Sequence[Run]) -> list[str]:
    """The SSD system name of each run: ``<scenario>_<law>_<variation>``, each part spelled
    as an identifier (:func:`~morphsim.cosim.ssp.identifier`: ``case2-aismc-C-10`` is
    ``case2_aismc_Cm10``, ``C+10`` gives ``Cp10``), distinct across the runs, or a
    :class:`ScenarioError` naming the two runs that meet."""
    names, seen = [], {}
    for run in runs:
        name = "_".join(identifier(p) for p in (scenario.name, run.controller, run.variation))
        if seen.setdefault(name, run.name) != run.name:
            raise ScenarioError(
                f"scenario {scenario.source or scenario.name}: runs {seen[name]!r} and "
                f"{run.name!r} both become the SSD name {name!r}; rename a variation"
            )
        names.append(name)
    return names


def _preview_fmus(runs: Sequence[Run], fmu_dir: Path, out: Path, step: float,
                  cache_dir) -> tuple[dict[str, Path], float]:  # fmt: skip
    """Per law of the preview runs, its controller FMU with the plans of every morph those
    runs fly (so the controller is one across the variations), and the planning time (s). A
    plan's steps are the controller's samples (what its FMU looks the plan up by)."""
    from morphsim.plans import preview_fmus

    preview = [r for r in runs if r.mode == "preview"]
    morphs = [
        (r.schedule(), float(r.parameters["controller"].get("sample_period_s", step)),
         float(r.parameters["aircraft"].get("max_substep_s", 0.002)))
        for r in preview
    ]  # fmt: skip
    return preview_fmus([r.controller for r in preview], morphs, fmu_dir, out / "preview-fmus",
                        cache_dir)  # fmt: skip


def export_ssp(
    scenario: Scenario,
    fmu_dir: str | Path,
    out: str | Path,
    step_s: float | None = None,
    cache_dir: str | Path | None = None,
) -> list[tuple[Run, Path]]:
    """Write one SSP archive per run into ``out``; returns (run, archive) pairs.

    ``step_s`` (default the scenario's) is the communication step each SSD records, so that a
    host given no step (``morphsim cosim``) runs the archive as the scenario does. The FMU
    parameter names are checked first (:func:`check_parameters`). A preview run's
    controller takes the schedule's parameters too (``morph_*``), and its FMU is a copy with
    the plans of the scenario's morphs in its resources (:mod:`morphsim.plans`; planned once
    per morph and cached in ``cache_dir``, default the package cache).
    """
    fmu_dir, out = Path(fmu_dir), Path(out)
    needed = [
        "MorphingSchedule",
        scenario.aircraft_fmu,
        *(CONTROLLER_FMUS[c] for c in scenario.controllers),
    ]
    if scenario.sensors or any("sensors" in v for v in scenario.variations):
        needed.append("Sensors")
    if scenario.reference or any("reference" in v for v in scenario.variations):
        needed.append(COMPONENT_FMUS["reference"])
    missing = [m for m in needed if not (fmu_dir / f"{m}.fmu").is_file()]
    if missing:
        raise ScenarioError(
            f"{fmu_dir} lacks {', '.join(missing)}.fmu; run build_fmus.py --out {fmu_dir}"
        )
    check_parameters(scenario, fmu_dir)
    step = step_s or scenario.step_s
    pairs = []
    runs = scenario.runs()
    previews, _ = _preview_fmus(runs, fmu_dir, out, step, cache_dir)
    for run, ssd_name in zip(runs, ssd_names(scenario, runs), strict=True):
        parameters = run.parameters
        if run.mode == "preview":  # the commanded morph, bound to the controller too
            morph = {MORPH_PARAMETERS[k]: v for k, v in parameters["schedule"].items()}
            parameters = {**parameters, "controller": {**morph, **parameters["controller"]}}
        params = fmu_parameters(parameters)
        params["controller"].setdefault("sample_period_s", step)
        controller_fmu = previews.get(run.controller) if run.mode == "preview" else None
        comps = [
            Component("schedule", fmu_dir / "MorphingSchedule.fmu", params["schedule"]),
            Component("aircraft", fmu_dir / f"{scenario.aircraft_fmu}.fmu", params["aircraft"]),
            Component(
                "controller",
                controller_fmu or fmu_dir / f"{CONTROLLER_FMUS[run.controller]}.fmu",
                params["controller"],
            ),
        ]
        sensed = "sensors" in params
        if sensed:
            comps.append(Component("sensors", fmu_dir / "Sensors.fmu", params["sensors"]))
        commanded = [c for c in CHANNELS
                     if parameter_names(c)["kind"][0] in params.get("reference", {})]  # fmt: skip
        if commanded:
            comps.append(Component("reference", fmu_dir / "ReferenceCommand.fmu",
                                   params["reference"]))  # fmt: skip
        path = write_ssp(
            out / f"{scenario.name}-{run.name}.ssp",
            ssd_name,
            comps,
            connections(sensed, commanded),
            0.0,
            scenario.stop_time_s,
            step,
            description=f"{scenario.name}-{run.name}",
        )
        pairs.append((run, path))
    return pairs
