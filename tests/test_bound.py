"""The minimax bound (morphsim.optimal.bound) on toy morphs whose answer is known.

* No morph: the trim holds the reference exactly, so the bound is 0.
* A short morph: the optimal inputs, flown on the FMU's own stepper from the trim, give a
  largest deviation equal to the bound and end at the final trim (the solution is the
  plant's, not the transcription's).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.aircraft.dynamics import NOMINAL, Perturbation
from morphsim.aircraft.stepper import AircraftStepper
from morphsim.aircraft.trim import operating_point
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import InputError
from morphsim.optimal.bound import BoundProblem, solve_bound


def _toy(params, start, end, perturbation=NOMINAL) -> BoundProblem:
    schedule = MorphingSchedule(0.5, 1.0, start, end)
    return BoundProblem(params, schedule, perturbation, stop_time_s=40.0, settle_s=1.0)


def test_no_morph_needs_no_deviation(params):
    result = solve_bound(_toy(params, (0.3, 0.4), (0.3, 0.4)))
    # 0 up to the interior point's barrier, which keeps s a little inside its bounds
    assert result.converged and 0.0 <= result.s < 1e-7


@pytest.mark.parametrize("perturbation", [NOMINAL, Perturbation(-0.1, -0.1, -0.1, 0.0)])
def test_the_optimal_inputs_fly_the_fmu_plant_to_the_bound(params, perturbation):
    problem = _toy(params, (0.2, 0.5), (0.3, 0.45), perturbation)
    result = solve_bound(problem)
    assert result.converged and result.s > 1e-5, result.status
    assert result.t[0] == 0.5 and result.t[-1] == pytest.approx(2.5)
    stepper, _ = AircraftStepper.trimmed(params, 0.2, 0.5, perturbation=perturbation)
    flown = [stepper.state_values()]
    for k, (e, T) in enumerate(result.u):
        flown.append(stepper.advance(0.002, e, T, problem.schedule(result.t[k])))
    flown = np.array(flown)
    np.testing.assert_allclose(flown, result.x, rtol=0, atol=1e-8)
    worst = max(np.abs(flown[:, 0] - 170.15).max(), np.abs(flown[:, 4] - 9144.0).max())
    # the shooting nodes join to the constraint tolerance (1e-9 m/s and m), no closer
    assert worst == pytest.approx(result.s, abs=1e-8)
    final = operating_point(params, 0.3, 0.45, perturbation=perturbation)
    np.testing.assert_allclose(flown[-1], final.state, atol=1e-7)
    limits = math.radians(params.elevator_min_deg), math.radians(params.elevator_max_deg)
    assert np.all((limits[0] - 1e-9 <= result.u[:, 0]) & (result.u[:, 0] <= limits[1] + 1e-9))


def test_a_bad_problem_is_named(params):
    schedule = MorphingSchedule(10.0, 10.0, (0.0, 0.8), (1.0, 0.0))
    with pytest.raises(InputError, match=r"the window \[10, 5\] s is empty"):
        BoundProblem(params, schedule, stop_time_s=5.0).window()
    with pytest.raises(InputError, match=r"hold_s = 0\.003 s must be a whole number of steps"):
        BoundProblem(params, schedule, hold_s=0.003).intervals()
