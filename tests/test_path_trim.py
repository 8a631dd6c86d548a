"""Trim feasibility along a morph: where no controller can hold V and h."""

from __future__ import annotations

import pytest

from morphsim.aircraft.dynamics import Perturbation
from morphsim.analysis.metrics import departure
from morphsim.analysis.path_trim import trim_along_schedule
from morphsim.control.schedule import MorphingSchedule

PAPER = MorphingSchedule()  # (0, 0.8) -> (1, 0) over 10 s from t = 10 s


def test_perturbations_open_a_window_without_trim_where_the_morph_crosses_the_curve(params):
    nominal = trim_along_schedule(params, PAPER, samples=801)
    weaker = trim_along_schedule(params, PAPER, Perturbation(CL=-0.5, CD=-0.5, CM=-0.5),
                                 samples=801)  # fmt: skip
    assert nominal.infeasible_time_s < 0.05  # a sliver at the crossing
    assert weaker.infeasible_time_s > 1.0
    start, end = weaker.infeasible_span
    assert 14.5 < start < end < 17.0  # around the crossing near (0.65, 0.28), t ~ 15.8 s
    # Where feasible, the trim is the one the trim solver gives with its limits checked.
    assert weaker.summary()["max_feasible_abs_elevator_deg"] <= params.elevator_max_deg


def test_a_morph_that_stays_off_the_curve_always_has_a_trim(params):
    short = MorphingSchedule(1.0, 2.0, (0.0, 0.8), (0.3, 0.6))
    found = trim_along_schedule(params, short, Perturbation(CL=-0.5, CD=-0.5, CM=-0.5),
                                samples=101)  # fmt: skip
    assert found.feasible.all() and found.infeasible_time_s == 0.0
    assert found.infeasible_span is None
    with pytest.raises(ValueError, match="samples = 1 must be an integer >= 2"):
        trim_along_schedule(params, short, samples=1)


def test_departure_names_the_bound_that_was_crossed():
    assert departure({"max_abs_dV_mps": 0.2, "max_abs_dalpha_deg": 5.0}) is None
    why = departure({"max_abs_dV_mps": 377.0, "max_abs_dalpha_deg": 2905.0})
    assert "max_abs_dV_mps = 377 > 50" in why and "max_abs_dalpha_deg = 2905 > 30" in why
