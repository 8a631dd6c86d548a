"""The CasADi plant (morphsim.optimal) is the numpy kernel the aircraft FMU steps.

The transcription integrates the same kernel over the CasADi namespace, samples the shape
where the FMU does and splits each step as it does: through a morph, under varying controls,
nominal and perturbed, it gives AircraftStepper's states to round-off.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.aircraft.dynamics import NOMINAL, Perturbation
from morphsim.aircraft.stepper import AircraftStepper
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import InputError
from morphsim.optimal.transcription import (
    N_TERMS,
    held_controls,
    plant_terms,
    trajectory_function,
)

# A 1.5 s morph across the singular band, flown from 0.2 s before it to its end.
SCHEDULE = MorphingSchedule(0.2, 1.5, (0.55, 0.35), (0.75, 0.2))
PLANTS = {
    "nominal": NOMINAL,
    "C-10": Perturbation(-0.1, -0.1, -0.1, 0.0),
    "Q+25 m+5": Perturbation(0.0, 0.0, 0.0, 0.25, mass=0.05),
}


def _controls(n_steps: int, step_s: float, trim) -> list[tuple[float, float]]:
    """Controls that move every step: the trim plus a few degrees and per cent of swing."""
    e0, T0 = trim.elevator_rad, trim.throttle_pct
    return [
        (e0 + math.radians(2.0) * math.sin(7.0 * k * step_s), T0 + 5.0 * math.cos(3.0 * k * step_s))
        for k in range(n_steps)
    ]


@pytest.mark.parametrize("plant", sorted(PLANTS))
@pytest.mark.parametrize(("step_s", "max_substep_s"), [(0.002, 0.002), (0.01, 0.002)])
def test_the_casadi_plant_steps_as_the_fmu_does(params, plant, step_s, max_substep_s):
    perturbation = PLANTS[plant]
    n_steps = round(1.7 / step_s)
    stepper, trim = AircraftStepper.trimmed(
        params, 0.55, 0.35, perturbation=perturbation, max_substep_s=max_substep_s
    )
    controls = _controls(n_steps, step_s, trim)
    expected = [stepper.state_values()]
    for k, (e, T) in enumerate(controls):
        expected.append(list(stepper.advance(step_s, e, T, SCHEDULE(k * step_s))))
    W, dt, n = plant_terms(
        params, SCHEDULE, 0.0, step_s, n_steps, perturbation, max_substep_s=max_substep_s
    )
    assert W.shape == (N_TERMS, n_steps * n) and n == round(step_s / max_substep_s)
    X = trajectory_function(dt, n_steps * n)(expected[0], held_controls(controls, n), W)
    ours = np.asarray(X.full())[:, n - 1 :: n].T  # the state at each communication point
    scale = np.array([170.0, 1.0, 1.0, 1.0, 9144.0])
    np.testing.assert_allclose(ours / scale, np.array(expected[1:]) / scale, rtol=0, atol=1e-12)
    assert np.ptp(np.array(expected)[:, 0]) > 0.1  # the run went somewhere (m/s)


def test_bad_transcription_inputs_are_named():
    with pytest.raises(InputError, match="n_substeps = 0 must be a whole number >= 1"):
        trajectory_function(0.002, 0)
    with pytest.raises(InputError, match=r"sub-step dt_s = nan s"):
        trajectory_function(math.nan, 3)
    with pytest.raises(InputError, match="elevator_rad, throttle_pct"):
        held_controls([1.0, 2.0], 2)
