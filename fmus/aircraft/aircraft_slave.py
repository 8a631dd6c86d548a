"""The aircraft as FMI 2.0 co-simulation slaves: MorphingAircraft, the nonlinear longitudinal
model over :class:`morphsim.aircraft.stepper.AircraftStepper`, and MorphingAircraftLPV, the
design's LPV model over :class:`morphsim.aircraft.lpv_plant.LPVStepper`, with the same inputs,
outputs and units.

Inputs are held over a communication step (the shape follows its Taylor expansion from the
morphing inputs, see the stepper); outputs are the state at the end of the step, so no output
depends directly on an input. The aircraft starts at the operating point of its initial shape,
at the trim airspeed and altitude.
"""

from __future__ import annotations

from collections.abc import Callable

from pythonfmu import DefaultExperiment

from morphsim.aircraft.dynamics import MorphingState, Perturbation
from morphsim.aircraft.lpv_plant import LPV_SOURCES, LPVPlantData, LPVStepper
from morphsim.aircraft.parameters import (
    H0_M,
    SPAN_RATIO_RANGE,
    SWEEP_RATIO_RANGE,
    V0_MPS,
    load_parameters,
)
from morphsim.aircraft.stepper import AircraftStepper
from morphsim.fmu_common import MorphsimSlave
from morphsim.util import DEG

__all__ = ["MorphingAircraftLPVSlave", "MorphingAircraftSlave"]


#: The state outputs: name, unit, description, state index and scale.
_STATES = (
    ("V_mps", "m/s", "True airspeed V", 0, 1.0),
    ("alpha_deg", "deg", "Angle of attack alpha", 1, 1 / DEG),
    ("q_degps", "deg/s", "Pitch rate q", 2, 1 / DEG),
    ("theta_deg", "deg", "Pitch angle theta", 3, 1 / DEG),
    ("h_m", "m", "Altitude h", 4, 1.0),
)
#: The derived outputs: name, unit, description, key of derived_outputs and scale.
_DERIVED = (
    ("mach", "1", "Mach number", "mach", 1.0),
    ("flight_path_angle_deg", "deg", "Flight-path angle gamma = theta - alpha",
     "flight_path_angle_rad", 1 / DEG),
    ("load_factor", "1", "Load factor normal to the flight path, V gamma'/g0 + cos gamma",
     "load_factor", 1.0),
)  # fmt: skip
_STATE_OUTPUTS = {name: (index, scale) for name, _, _, index, scale in _STATES}
_DERIVED_OUTPUTS = {name: (key, scale) for name, _, _, key, scale in _DERIVED}


class MorphingAircraftSlave(MorphsimSlave):
    """The morphing aircraft (Firebee-like, sweep 0-45 deg, span extension) for co-simulation."""

    #: The paper's manoeuvre horizon (40 s) at the 2 ms step of its RK4 sub-steps; alone, with
    #: its start inputs (the trim), it holds level flight.
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=40.0, step_size=0.002)

    description = (
        "Longitudinal multibody model of a morphing aircraft (sweep ratio lambda, span ratio xi), "
        "RK4 with sub-steps; starts trimmed at its initial shape"
    )

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.params = load_parameters()
        self._stepper: AircraftStepper | None = None
        self._derived: dict | None = None
        self._held = None
        self._morph_key: tuple | None = None
        self._morph: MorphingState | None = None
        self.time_s = 0.0

        def invalidate():
            self._stepper = None

        self._parameters(invalidate)
        self._trim()  # start values of the inputs and outputs are the trim's
        self._inputs_and_outputs()

    def _parameters(self, invalidate: Callable[[], None]) -> None:
        """The plant's parameters: the initial shape, the trim condition, the perturbations of
        eq. (72) and the RK4 sub-step."""
        self._shape_parameters(invalidate)
        par = self.real
        par(
            "trim_V_mps",
            "parameter",
            V0_MPS,
            "m/s",
            "Airspeed of the initial trim",
            100.0,
            300.0,
            on_set=invalidate,
        )
        par(
            "trim_h_m",
            "parameter",
            H0_M,
            "m",
            "Altitude of the initial trim",
            0.0,
            11000.0,
            on_set=invalidate,
        )
        self._perturbation_parameters(invalidate)

    def _perturbation_parameters(self, invalidate: Callable[[], None]) -> None:
        """The perturbations of eq. (72), as fractions."""
        for name, what, low, high in (
            ("delta_CL", "lift coefficient", -0.9, 1.0),
            ("delta_CD", "drag coefficient", -0.9, 1.0),
            ("delta_CM", "pitching-moment coefficient", -0.9, 1.0),
            ("delta_Q", "dynamic pressure", -0.9, 1.0),
            ("delta_mass", "masses and inertias", -0.5, 0.5),
        ):
            self.real(
                name,
                "parameter",
                0.0,
                "1",
                f"Relative perturbation of the {what} (0.1 = +10 %)",
                low,
                high,
                on_set=invalidate,
            )

    def _perturbation(self) -> Perturbation:
        v = self.values
        return Perturbation(
            v["delta_CL"], v["delta_CD"], v["delta_CM"], v["delta_Q"], v["delta_mass"]
        )

    def _shape_parameters(self, invalidate: Callable[[], None]) -> None:
        """The parameters both plants have: the initial shape, a deviation from the initial
        trim (an open-loop check's perturbation) and the RK4 sub-step."""
        par = self.real
        for name, unit, text, _, _ in _STATES:
            par(
                f"initial_d{name}",
                "parameter",
                0.0,
                unit,
                f"Initial deviation from the trim: {text}",
                on_set=invalidate,
            )
        par(
            "initial_sweep_ratio",
            "parameter",
            0.0,
            "1",
            "Initial (and trim) sweep ratio lambda",
            *SWEEP_RATIO_RANGE,
            on_set=invalidate,
        )
        par(
            "initial_span_ratio",
            "parameter",
            0.8,
            "1",
            "Initial (and trim) span ratio xi",
            *SPAN_RATIO_RANGE,
            on_set=invalidate,
        )
        par(
            "max_substep_s",
            "parameter",
            0.002,
            "s",
            "Largest RK4 sub-step",
            1e-5,
            0.1,
            on_set=invalidate,
        )

    def _inputs_and_outputs(self) -> None:
        p, point = self.params, self._point
        inp = self.real
        inp(
            "elevator_deg",
            "input",
            point.elevator_rad / DEG,
            "deg",
            "Elevator deflection",
            p.elevator_min_deg,
            p.elevator_max_deg,
        )
        inp(
            "throttle_pct",
            "input",
            point.throttle_pct,
            "%",
            "Throttle setting",
            p.throttle_min_pct,
            p.throttle_max_pct,
        )
        for coord, (low, high), start in (
            ("sweep", SWEEP_RATIO_RANGE, 0.0),
            ("span", SPAN_RATIO_RANGE, 0.8),
        ):
            label = "lambda" if coord == "sweep" else "xi"
            inp(
                f"{coord}_ratio",
                "input",
                start,
                "1",
                f"{coord.capitalize()} ratio {label}",
                low,
                high,
            )
            inp(f"{coord}_rate_per_s", "input", 0.0, "1/s", f"d{label}/dt")
            inp(f"{coord}_accel_per_s2", "input", 0.0, "1/s2", f"d2{label}/dt2")

        def output(name: str, unit: str, text: str, getter: Callable[[], float]) -> None:
            # Outputs are computed on demand, so they have no start value.
            self.real(name, "output", None, unit, text, getter=getter)

        for name, unit, text, index, scale in _STATES:
            output(name, unit, text, lambda i=index, k=scale: self.stepper.state_values()[i] * k)
        for name, unit, text, key, scale in _DERIVED:
            output(name, unit, text, lambda key=key, k=scale: self.derived[key] * k)

    def output_block(self, names):
        """The requested outputs from one read of the state (and of the derived outputs when
        one of those is asked): what their getters give, one by one."""
        plan = [_STATE_OUTPUTS.get(n) or _DERIVED_OUTPUTS.get(n) for n in names]
        if None in plan:
            return None
        states = [(k, i, scale) for k, (i, scale) in enumerate(plan) if isinstance(i, int)]
        derived = [(k, key, scale) for k, (key, scale) in enumerate(plan) if isinstance(key, str)]
        size = len(names)

        def block() -> list[float]:
            out = [0.0] * size
            x = self.stepper.state_values()
            for k, i, scale in states:
                out[k] = x[i] * scale
            if derived:
                d = self.derived
                for k, key, scale in derived:
                    out[k] = d[key] * scale
            return out

        return block

    # The model ---------------------------------------------------------------------------------
    def _trim(self) -> None:
        """A new stepper at the initial trim (plus the initial deviation)."""
        self._stepper, self._point = self._trimmed()
        self._deviate()
        self._derived = None
        self._held = None

    def _trimmed(self):
        """The plant's stepper at its initial trim, and that trim (its controls)."""
        v = self.values
        perturbation = self._perturbation()
        return AircraftStepper.trimmed(
            self.params,
            v["initial_sweep_ratio"],
            v["initial_span_ratio"],
            v["trim_V_mps"],
            v["trim_h_m"],
            perturbation,
            max_substep_s=v["max_substep_s"],
            time_s=self.time_s,
        )

    def _deviate(self) -> None:
        """Start the stepper ``initial_d*`` off its trim (SI units inside)."""
        v = self.values
        deviation = [v[f"initial_d{name}"] / scale for name, _, _, _, scale in _STATES]
        if any(deviation):  # no arithmetic on the trim otherwise: it stays bit for bit
            x = self._stepper.state_values()
            self._stepper.state = [a + b for a, b in zip(x, deviation, strict=True)]

    @property
    def stepper(self) -> AircraftStepper:
        if self._stepper is None:
            self._trim()
        return self._stepper

    def _inputs(self) -> tuple[float, float, MorphingState]:
        v = self.values
        key = (
            v["sweep_ratio"],
            v["span_ratio"],
            v["sweep_rate_per_s"],
            v["span_rate_per_s"],
            v["sweep_accel_per_s2"],
            v["span_accel_per_s2"],
        )
        if key != self._morph_key:  # a new morphing state only while morphing
            self._morph, self._morph_key = MorphingState(*key), key
        return v["elevator_deg"] * DEG, v["throttle_pct"], self._morph

    @property
    def derived(self) -> dict:
        # Evaluated with the inputs held over the last step (the trim's before the first), so
        # outputs do not feed through from inputs set since.
        if self._derived is None:
            if self._held is None:
                pt = self._point
                v = self.values
                shape = MorphingState(v["initial_sweep_ratio"], v["initial_span_ratio"])
                self._held = (pt.elevator_rad, pt.throttle_pct, shape)
            self._derived = self.stepper.derived_outputs(*self._held)
        return self._derived

    # FMI ---------------------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time, tolerance):
        self.time_s = float(start_time)
        if self._stepper is not None:
            self._stepper.time_s = self.time_s

    def exit_initialization_mode(self):
        try:
            self.stepper.time_s = self.time_s
        except Exception as exc:
            self.fail(exc, "no initial trim for these parameters")

    def do_step(self, current_time, step_size):
        if self.discard(current_time):
            return False
        try:
            held = self._inputs()
            self.stepper.advance(step_size, *held)
        except Exception as exc:
            self.fail(exc, f"doStep at t = {current_time:g} s failed")
            return False
        self._held = held
        self._derived = None
        self.time_s = self.stepper.time_s
        return True

    # FMU state: the integrator state and time besides the variables -----------------------------
    def whole_state(self) -> dict:
        s = self.stepper
        held = None if self._held is None else (*self._held[:2], tuple(self._held[2]))
        return {**super().whole_state(), "x": s.state.copy(), "t": s.time_s, "held": held}

    def restore_state(self, state: dict) -> None:
        super().restore_state(state)
        self._trim()
        self._stepper.state = state["x"].copy()
        self._stepper.time_s = self.time_s = float(state["t"])
        held = state["held"]
        self._held = None if held is None else (held[0], held[1], MorphingState(*held[2]))
        self._derived = None


class MorphingAircraftLPVSlave(MorphingAircraftSlave):
    """The design's LPV model (eqs. 18-20) as a plant, in the nonlinear aircraft's place: the
    same inputs, outputs and units (:mod:`morphsim.aircraft.lpv_plant`). Its trim is the
    design's, at the design's airspeed and altitude; its A(p), B(p) are the design's samples
    or its TP model (``lpv_source``)."""

    default_experiment = DefaultExperiment(start_time=0.0, stop_time=40.0, step_size=0.002)

    description = (
        "LPV model of the morphing aircraft (the controller design's A(p), B(p) about the "
        "scheduled trim), RK4 with sub-steps; same interface as MorphingAircraft"
    )

    def _parameters(self, invalidate: Callable[[], None]) -> None:
        """The initial shape, the RK4 sub-step, where A and B come from and the
        perturbations of eq. (72), applied as Delta A, Delta B and their forcing."""
        self._shape_parameters(invalidate)
        self._perturbation_parameters(invalidate)
        self._plants: dict[str, LPVPlantData] = {}
        self.choice(
            "lpv_source",
            LPV_SOURCES,
            "A(p), B(p): samples (the design's Jacobians at the grid nodes, bilinear between "
            "them) or tp (the 12-vertex TP model)",
            invalidate,
        )

    def _plant(self) -> LPVPlantData:
        data = self._plants.get(self.lpv_source)
        if data is None:
            data = self._plants[self.lpv_source] = LPVPlantData.from_design(
                self.resources, self.lpv_source
            )
        return data

    def _trimmed(self):
        v = self.values
        return LPVStepper.trimmed(
            self._plant().perturbed(self._perturbation()),
            v["initial_sweep_ratio"],
            v["initial_span_ratio"],
            max_substep_s=v["max_substep_s"],
            time_s=self.time_s,
        )
