"""Controller slaves: the four control laws of :data:`morphsim.control.registry.LAWS` as FMI 2.0
co-simulation units, each reading the controller design artefact from its resources.

Sampling. The law samples at the communication points that reach its next sample instant
``t0 + k T`` (``T = sample_period_s``); a communication step longer than T is rejected
(fmi2Discard), since samples would be lost. A sample's commands are outputs at the same
communication point, computed from the inputs set there (direct feedthrough, as the in-process
closed loop does), so a Gauss-Seidel master that sets the measurements before reading the
commands reproduces :func:`morphsim.control.closed_loop.run_closed_loop`. The sample is
evaluated when an output is read (again if an input changes before doStep, from the law state
before the sample) and committed by doStep; between samples the outputs hold.
"""

from __future__ import annotations

import operator
from dataclasses import replace
from operator import mul
from pathlib import Path

import numpy as np
from pythonfmu import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from morphsim.aircraft.parameters import SPAN_RATIO_RANGE, SWEEP_RATIO_RANGE, load_parameters
from morphsim.control import laws
from morphsim.control.command import (
    ACCELERATION_RANGE_MPS2,
    AUTHORITY_FRACTION,
    MAX_ACCELERATION_H_MPS2,
    MAX_ACCELERATION_V_MPS2,
    ShapedLaw,
)
from morphsim.control.data import ControllerData
from morphsim.control.registry import LawSpec, law_spec
from morphsim.control.schedule import PROFILES, MorphingSchedule
from morphsim.errors import InputError
from morphsim.fmu_common import FmuInputError, MorphsimSlave
from morphsim.preview.law import MODES, NominalPlan, PreviewLaw, plan_key
from morphsim.util import DEG

__all__ = ["ControllerSlave"]

ARTEFACT = "controller_design.npz"
MEASUREMENTS = (
    ("V_mps", "m/s", "True airspeed V", 1.0),
    ("alpha_deg", "deg", "Angle of attack alpha", DEG),
    ("q_degps", "deg/s", "Pitch rate q", DEG),
    ("theta_deg", "deg", "Pitch angle theta", DEG),
    ("h_m", "m", "Altitude h", 1.0),
)


#: The commanded morph (preview mode): the schedule FMU's parameters, prefixed ``morph_``.
_MORPH = (
    ("morph_start_time_s", 10.0, "s", "Commanded morph's start (preview mode)", -1e9, 1e9),
    ("morph_duration_s", 10.0, "s", "Commanded morph's duration (preview mode)", 1e-3, 1e6),
    ("morph_from_sweep_ratio", 0.0, "1", "Commanded morph's first sweep ratio (preview mode)",
     *SWEEP_RATIO_RANGE),
    ("morph_from_span_ratio", 0.8, "1", "Commanded morph's first span ratio (preview mode)",
     *SPAN_RATIO_RANGE),
    ("morph_to_sweep_ratio", 1.0, "1", "Commanded morph's last sweep ratio (preview mode)",
     *SWEEP_RATIO_RANGE),
    ("morph_to_span_ratio", 0.0, "1", "Commanded morph's last span ratio (preview mode)",
     *SPAN_RATIO_RANGE),
)  # fmt: skip

#: The measurements' factors to the law's SI units.
_TO_SI = tuple(m[3] for m in MEASUREMENTS)

#: The inputs of a sample, in the order the law takes them, from the values dict at once.
_INPUTS = operator.itemgetter(
    *(m[0] for m in MEASUREMENTS), "sweep_ratio", "span_ratio", "V_ref_mps", "h_ref_m"
)


class ControllerSlave(MorphsimSlave):
    """A control law of the morphing aircraft, sampled; subclasses set ``law``, a key of
    :data:`morphsim.control.registry.LAWS` (the generated slave script does)."""

    #: 1000 samples at the default sample period (2 ms; a longer communication step is
    #: discarded). Not the manoeuvre's 40 s: past 1000 steps fmpy coarsens the step it was
    #: given, which a controller must refuse. In a closed loop the system's experiment rules.
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.002)

    law: str = ""  # unset: law_spec names the valid keys

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        # The law's gains, outputs and name all come from its registry entry.
        self.spec: LawSpec = law_spec(self.law)
        self._diagnostics = tuple((d.name, d.key) for d in self.spec.diagnostics)
        self.description = (
            f"{self.spec.display_name} controller of the morphing aircraft (design artefact in "
            "resources); direct feedthrough from the measurements to the commands"
        )
        self._data = self._load_design(self.resources)
        d = self._data
        self._law: laws.ControlLaw | None = None
        self._pending: tuple | None = None  # (inputs, outputs, laws.Sample) of this point
        self.time_s = 0.0
        self._next_sample = 0.0
        # Sample instants are t0 + m T, counted, not summed: a sum of 0.002 s steps drifts by
        # more than the 1e-9 T tolerance within 8,000 samples and would skip one.
        self._start_s = 0.0
        self._samples = 0
        self._first_command: tuple | None = None  # the preview mode's (V_ref, h_ref)

        def invalidate():
            self._law = None

        par = self.real
        par(
            "sample_period_s",
            "parameter",
            0.002,
            "s",
            "Controller sample period T",
            1e-5,
            1.0,
            on_set=invalidate,
        )
        lo_e, hi_e = (v / DEG for v in d.elevator_limits_rad)
        par(
            "elevator_min_deg",
            "parameter",
            lo_e,
            "deg",
            "Lower elevator limit",
            -90.0,
            0.0,
            on_set=invalidate,
        )
        par(
            "elevator_max_deg",
            "parameter",
            hi_e,
            "deg",
            "Upper elevator limit",
            0.0,
            90.0,
            on_set=invalidate,
        )
        lo_t, hi_t = d.throttle_limits_pct
        par(
            "throttle_min_pct",
            "parameter",
            lo_t,
            "%",
            "Lower throttle limit",
            0.0,
            100.0,
            on_set=invalidate,
        )
        par(
            "throttle_max_pct",
            "parameter",
            hi_t,
            "%",
            "Upper throttle limit",
            0.0,
            100.0,
            on_set=invalidate,
        )
        if self.spec.surface_weights:
            for i in range(2):
                for j in range(2):
                    par(
                        f"F{i + 1}{j + 1}",
                        "parameter",
                        float(d.F[i, j]),
                        "1",
                        f"Sliding-surface weight F[{i + 1},{j + 1}] (full rank)",
                        -1e6,
                        1e6,
                        on_set=invalidate,
                    )
        # The preview mode (docs/controller_design.md): the commanded morph, bound to this FMU
        # as to the schedule's, and the nominal plan of it in resources/plans.
        self.choice(
            "mode",
            MODES,
            "Control mode (the paper's law about the trim of the "
            "current shape, or the plan through the commanded morph)",
            invalidate,
        )
        for name, start, unit, text, low, high in _MORPH:
            par(name, "parameter", start, unit, text, low, high, on_set=invalidate)
        self.choice(
            "morph_profile",
            PROFILES,
            "Commanded morph's progress profile (preview mode)",
            invalidate,
        )

        # Command shaping (paper mode; the law flies exactly as without it until V_ref or
        # h_ref leaves its first value): the transitions' acceleration limits, and the
        # fraction of the actuators' margins a transition may use.
        for name, start, text in (
            ("command_max_acceleration_V_mps2", MAX_ACCELERATION_V_MPS2,
             "acceleration along the path to a new commanded airspeed"),
            ("command_max_acceleration_h_mps2", MAX_ACCELERATION_H_MPS2,
             "vertical acceleration to a new commanded altitude"),
        ):  # fmt: skip
            par(name, "parameter", start, "m/s2", f"Largest {text} (paper mode)",
                *ACCELERATION_RANGE_MPS2, on_set=invalidate)  # fmt: skip
        par("command_authority_fraction", "parameter", AUTHORITY_FRACTION, "1",
            "Fraction of the actuators' margins a commanded transition may use (paper mode)",
            0.01, 1.0, on_set=invalidate)  # fmt: skip

        for g in self.spec.gains:
            par(
                g.name,
                "parameter",
                g.default,
                g.unit,
                g.description,
                g.low,
                g.high,
                on_set=invalidate,
            )

        alpha0, elevator0, throttle0 = d.trim(0.0, 0.8)
        starts = {
            "V_mps": d.V0_mps,
            "alpha_deg": alpha0 / DEG,
            "q_degps": 0.0,
            "theta_deg": alpha0 / DEG,
            "h_m": d.h0_m,
        }
        for name, unit, text, _ in MEASUREMENTS:
            self.real(name, "input", starts[name], unit, f"Measured {text}")
        self.real("sweep_ratio", "input", 0.0, "1", "Current sweep ratio lambda", 0.0, 1.0)
        self.real("span_ratio", "input", 0.8, "1", "Current span ratio xi", 0.0, 0.8)
        self.real("V_ref_mps", "input", d.V0_mps, "m/s", "Commanded airspeed", 1.0, 1e3)
        self.real("h_ref_m", "input", d.h0_m, "m", "Commanded altitude", -1e3, 3e4)

        # Before the first sample the surfaces and estimates are at their initial value, 0.
        self._held = {
            "elevator_deg": elevator0 / DEG,
            "throttle_pct": throttle0,
            **{diag.name: 0.0 for diag in self.spec.diagnostics},
        }
        for name, unit, text in (
            ("elevator_deg", "deg", "Elevator command (saturated)"),
            ("throttle_pct", "%", "Throttle command (saturated)"),
            *((diag.name, diag.unit, diag.description) for diag in self.spec.diagnostics),
        ):
            self.real(name, "output", None, unit, text, getter=lambda n=name: self._output(n))

    # Design and law ----------------------------------------------------------------------------
    @staticmethod
    def _load_design(resources) -> ControllerData:
        path = Path(resources or ".") / ARTEFACT
        if not path.is_file():
            raise FileNotFoundError(
                f"design resource {path} is missing; rebuild the FMU with build_fmus.py"
            )
        try:
            return ControllerData.from_controller_artefact(path)
        except Exception as exc:
            raise InputError(f"design resource {path} is corrupt or incompatible: {exc}") from exc

    def _build_law(self) -> laws.ControlLaw:
        v = self.values
        if v["elevator_min_deg"] >= v["elevator_max_deg"]:
            raise FmuInputError(
                f"elevator_min_deg = {v['elevator_min_deg']!r} must be below elevator_max_deg "
                f"= {v['elevator_max_deg']!r}"
            )
        if v["throttle_min_pct"] >= v["throttle_max_pct"]:
            raise FmuInputError(
                f"throttle_min_pct = {v['throttle_min_pct']!r} must be below throttle_max_pct "
                f"= {v['throttle_max_pct']!r}"
            )
        changes = {
            "elevator_limits_rad": (v["elevator_min_deg"] * DEG, v["elevator_max_deg"] * DEG),
            "throttle_limits_pct": (v["throttle_min_pct"], v["throttle_max_pct"]),
        }
        if self.spec.surface_weights:
            F = np.array([[v["F11"], v["F12"]], [v["F21"], v["F22"]]])
            if abs(np.linalg.det(F)) < 1e-12 * max(1.0, np.abs(F).max() ** 2):
                raise FmuInputError(f"F = {F.tolist()} must be nonsingular")
            changes["F"] = F
        # The parameters were range-checked when set: build directly, without make_law's checks.
        law = self.spec.build(
            replace(self._data, **changes), {name: v[name] for name in self.spec.gain_names}
        )
        if self.mode == "paper":
            return ShapedLaw(law, v["command_max_acceleration_V_mps2"],
                             v["command_max_acceleration_h_mps2"],
                             load_parameters(), v["command_authority_fraction"])  # fmt: skip
        return PreviewLaw(law, load_parameters(), self._nominal_plan())

    def _morph(self) -> MorphingSchedule:
        v = self.values
        try:
            return MorphingSchedule(v["morph_start_time_s"], v["morph_duration_s"],
                                    (v["morph_from_sweep_ratio"], v["morph_from_span_ratio"]),
                                    (v["morph_to_sweep_ratio"], v["morph_to_span_ratio"]),
                                    self.morph_profile)  # fmt: skip
        except InputError as exc:
            raise FmuInputError(f"the commanded morph: {exc}") from exc

    def _nominal_plan(self) -> NominalPlan:
        """The plan of the commanded morph at the sample period, from resources/plans."""
        schedule, T = self._morph(), self.values["sample_period_s"]
        path = Path(self.resources or ".") / "plans" / f"{plan_key(schedule, T)}.npz"
        if not path.is_file():
            raise FmuInputError(
                f"mode = preview: no plan of the commanded morph {schedule} at "
                f"sample_period_s = {T!r} s in resources/plans ({path.name}); a scenario's "
                "export (morphsim export-ssp --mode preview) adds the plans of its morphs"
            )
        plan = NominalPlan.load(path)
        if plan.step_s != T:
            raise FmuInputError(f"{path.name} is a plan at steps of {plan.step_s!r} s, not {T!r}")
        return plan

    @property
    def control_law(self) -> laws.ControlLaw:
        if self._law is None:
            self._law = self._build_law()
            self._pending = None
        return self._law

    # Sampling ----------------------------------------------------------------------------------
    def _due(self) -> bool:
        return self.time_s >= self._next_sample - 1e-9 * self.values["sample_period_s"]

    def _inputs(self) -> tuple:
        return _INPUTS(self.values)

    def _evaluate(self) -> dict:
        """The sample at the current time from the current inputs (cached until they change)."""
        if self._pending is not None and not self.changed:
            return self._pending[1]
        inputs = self._inputs()
        self.changed = False
        if self._pending is not None and self._pending[0] == inputs:
            return self._pending[1]
        # The law's state stays the one before the sample until doStep commits it, so a
        # re-evaluation (an input set again) starts from the same state: no snapshot needed.
        y = list(map(mul, inputs[:5], _TO_SI))
        law = self._law or self.control_law
        if self.mode != "paper":
            self._fixed_command(inputs[7:9])
        sample = law.evaluate(self.time_s, self.values["sample_period_s"], y, *inputs[5:9])
        diag = sample.diagnostics  # the feedback law's, in the preview mode too
        out = {"elevator_deg": sample.elevator_rad / DEG, "throttle_pct": sample.throttle_pct}
        for name, key in self._diagnostics:
            out[name] = float(diag[key])
        self._pending = (inputs, out, sample)
        return out

    def _fixed_command(self, command: tuple) -> None:
        """The preview mode's plan is made at the command it starts with: a command that
        moves from it is refused (fly it in the paper mode, which shapes it)."""
        if self._first_command is None:
            self._first_command = command
        elif command != self._first_command:
            raise FmuInputError(
                f"mode = preview flies its plan at (V_ref_mps, h_ref_m) = {self._first_command}"
                f"; the command {command} is refused: a moving command flies in mode = paper"
            )

    def _output(self, name: str) -> float:
        return self._evaluate()[name] if self._due() else self._held[name]

    def output_block(self, names):
        """The requested commands and diagnostics from one sample (or the held ones)."""
        if not set(names) <= set(self._held):
            return None
        pick = operator.itemgetter(*names)
        single = len(names) == 1

        def block():
            values = pick(self._evaluate() if self._due() else self._held)
            return [values] if single else values

        return block

    # FMI ---------------------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time, tolerance):
        self.time_s = self._next_sample = self._start_s = float(start_time)
        self._samples = 0
        self._first_command = None

    def exit_initialization_mode(self):
        try:
            self.control_law  # noqa: B018 (builds and checks the law now)
        except Exception as exc:
            self.fail(exc, "parameters rejected")

    def do_step(self, current_time, step_size):
        if self.discard(current_time):
            return False
        T = self.values["sample_period_s"]
        if step_size > T * (1.0 + 1e-9):
            self.log(
                f"{self.instance_name}: communication step {step_size!r} s exceeds the sample "
                f"period sample_period_s = {T!r} s; samples would be lost",
                Fmi2Status.error,  # the host's error, not a request to end the run
            )
            return False
        try:
            if self._due():
                self._held = self._evaluate()  # a fresh dict per sample, never mutated
                self.control_law.commit(self._pending[2])
                self._pending = None
                while self._next_sample <= self.time_s + 1e-9 * T:
                    self._samples += 1
                    self._next_sample = self._start_s + self._samples * T
        except Exception as exc:
            self.fail(exc, f"sample at t = {current_time:g} s failed")
            return False
        self.time_s = float(current_time) + float(step_size)
        return True

    # FMU state: the law's integrators, surface and adaptive estimates besides the variables ----
    def whole_state(self) -> dict:
        # The state before any pending sample: a sample is committed only by doStep.
        state = self.control_law.get_state()
        return {
            **super().whole_state(),
            "law": state,
            "held": dict(self._held),
            "t": self.time_s,
            "next_sample": self._next_sample,
            "start": self._start_s,
            "samples": self._samples,
            "first_command": self._first_command,
        }

    def restore_state(self, state: dict) -> None:
        super().restore_state(state)
        self._law = None
        self.control_law.set_state(state["law"])
        self._held = dict(state["held"])
        self.time_s, self._next_sample = float(state["t"]), float(state["next_sample"])
        self._start_s, self._samples = float(state["start"]), int(state["samples"])
        first = state.get("first_command")
        self._first_command = None if first is None else tuple(first)
