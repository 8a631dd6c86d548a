"""Sensors: the aircraft's measured states, with seeded white noise and biases, as an FMI 2.0
co-simulation slave between the aircraft and the controller.

Each output is its input plus a constant bias plus a new draw of zero-mean white noise at
every communication point (a standard deviation per channel; all zero by default, so the
sensors are perfect until told otherwise). The draws come from numpy's PCG64 seeded with the
Integer parameter ``seed``: a run repeats exactly, and two seeds give independent noise. The
outputs depend directly on the inputs at the same point (direct feedthrough).
"""

from __future__ import annotations

import numpy as np
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Variability

from morphsim.fmu_common import MorphsimSlave, _BoundedInteger

__all__ = ["CHANNELS", "SensorsSlave"]

#: The measured channels: the input's name, the output's name, unit, description, and the
#: largest standard deviation or bias accepted.
CHANNELS = (
    ("V_mps", "V_measured_mps", "m/s", "True airspeed V", 50.0),
    ("alpha_deg", "alpha_measured_deg", "deg", "Angle of attack alpha", 10.0),
    ("q_degps", "q_measured_degps", "deg/s", "Pitch rate q", 10.0),
    ("theta_deg", "theta_measured_deg", "deg", "Pitch angle theta", 10.0),
    ("h_m", "h_measured_m", "m", "Altitude h", 500.0),
)


class SensorsSlave(MorphsimSlave):
    """Noisy, biased measurements of the aircraft's five states."""

    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.002)
    description = "Sensors of V, alpha, q, theta and h: seeded white noise and biases (off)"

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.time_s = 0.0
        self._seed = 0
        self._rng = np.random.Generator(np.random.PCG64(0))
        self._draw = np.zeros(len(CHANNELS))
        for name, _, unit, text, largest in CHANNELS:
            tail = name.split("_", 1)[1]  # the unit suffix: mps, deg, degps, m
            stem = name.split("_", 1)[0]
            self.real(f"noise_{stem}_{tail}", "parameter", 0.0, unit,
                      f"Standard deviation of the white noise on {text}", 0.0, largest)  # fmt: skip
            self.real(f"bias_{stem}_{tail}", "parameter", 0.0, unit, f"Bias of {text}",
                      -largest, largest)  # fmt: skip
            self.real(name, "input", 0.0, unit, f"{text}, true")
        for i, (name, out, unit, text, _) in enumerate(CHANNELS):
            self.real(out, "output", None, unit, f"{text}, measured",
                      getter=lambda i=i, n=name: self._measured(i, n))  # fmt: skip
        self.register_variable(
            _BoundedInteger(
                "seed",
                start=0,
                low=0,
                high=2**31 - 1,
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
                description="Seed of the noise (PCG64): a run repeats exactly",
                getter=lambda: self._seed,
                setter=self._set_seed,
            )
        )
        self.units["seed"] = ""

    def _set_seed(self, value) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**31:
            self.reject("seed", f"seed = {value!r} is outside [0, {2**31 - 1}]")
            return
        self.rejected.pop("seed", None)
        self._seed = int(value)

    def _measured(self, i: int, name: str) -> float:
        stem, tail = name.split("_", 1)
        v = self.values
        return v[name] + v[f"bias_{stem}_{tail}"] + v[f"noise_{stem}_{tail}"] * self._draw[i]

    def _next_draw(self) -> None:
        self._draw = self._rng.standard_normal(len(CHANNELS))

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.time_s = float(start_time)

    def exit_initialization_mode(self):
        self._rng = np.random.Generator(np.random.PCG64(self._seed))
        self._next_draw()  # the first point's noise

    def do_step(self, current_time, step_size):
        if self.discard(current_time):
            return False
        self.time_s = float(current_time) + float(step_size)
        self._next_draw()
        return True

    def whole_state(self) -> dict:
        return {**super().whole_state(), "t": self.time_s, "seed": self._seed,
                "rng": self._rng.bit_generator.state, "draw": self._draw.copy()}  # fmt: skip

    def restore_state(self, state: dict) -> None:
        super().restore_state(state)
        self.time_s, self._seed = float(state["t"]), int(state["seed"])
        self._rng = np.random.Generator(np.random.PCG64())
        self._rng.bit_generator.state = state["rng"]
        self._draw = np.asarray(state["draw"], float)
