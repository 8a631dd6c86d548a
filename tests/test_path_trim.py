"""Trim feasibility along a morph: where no controller can hold V and h."""

from __future__ import annotations

import pytest

from morphsim.aircraft.dynamics import Perturbation
from morphsim.analysis.envelope import control_determinant
from morphsim.analysis.metrics import departure
from morphsim.analysis.path_trim import singular_crossings, trim_along_schedule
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


def test_the_papers_morph_crosses_the_singular_curve_once_and_a_short_one_not_at_all():
    ((t, lam, xi),) = singular_crossings(PAPER)
    assert 15.7 < t < 15.9 and (round(lam, 2), round(xi, 2)) == (0.65, 0.28)
    assert abs(control_determinant(lam, xi)) < 1e-9  # on the curve, refined
    shape = PAPER(t)
    assert (shape.sweep_ratio, shape.span_ratio) == (lam, xi)
    # Back and forth: a reverse morph crosses at the mirrored time.
    reverse = MorphingSchedule(10.0, 10.0, (1.0, 0.0), (0.0, 0.8))
    ((back, *_),) = singular_crossings(reverse)
    assert back == pytest.approx(30.0 - t, abs=1e-6)  # 10 s + (20 s - t)
    assert singular_crossings(MorphingSchedule(1.0, 2.0, (0.0, 0.8), (0.3, 0.6))) == []
    with pytest.raises(ValueError, match="samples = 1 must be an integer >= 2"):
        singular_crossings(PAPER, samples=1)
