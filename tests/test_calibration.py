"""The calibration reproduces the shipped parameter file and the documented comparison."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from morphsim.aircraft import calibration
from morphsim.aircraft.parameters import AircraftParameters, load_parameters, save_parameters
from morphsim.reports import markdown_table

DOC = Path(__file__).resolve().parents[1] / "docs" / "aircraft_model.md"


@pytest.fixture(scope="module")
def fitted() -> AircraftParameters:
    return calibration.calibrate()


def test_calibration_reproduces_shipped_file(fitted):
    shipped = calibration.variables_of(load_parameters())
    for name, value in calibration.variables_of(fitted).items():
        assert value == pytest.approx(shipped[name], rel=1e-5, abs=1e-9), name


#: A fitted value within this fraction of its bound interval's width of a bound sits on that
#: bound. The bounded least squares stops on a bound up to rounding (a few 1e-17 of the width
#: with today's pinned dependencies; a value stored as m_2 = share * (m_1 + m_2) and read back
#: as a share moves by one ulp), so 1e-9 separates "on the bound" from "near it" with room on
#: both sides.
BOUND_TOLERANCE = 1e-9
#: The fit variables that end on a bound: a finding of the calibration (docs/aircraft_model.md,
#: parameter table): Table 3's (1, 0) column pulls every stage-2 variable, and the extended
#: shape's reference chord, as far as the plausible ranges allow.
ON_BOUND = {
    "outer_mass_share": "low",
    "area_sweep_exponent": "low",
    "chord_sweep_exponent": "high",
    "extended_reference_chord_m": "high",
}


def _bound_side(value: float, low: float, high: float) -> str | None:
    slack = BOUND_TOLERANCE * (high - low)
    if abs(value - low) <= slack:
        return "low"
    if abs(value - high) <= slack:
        return "high"
    return None


def test_fitted_values_inside_plausible_bounds(fitted):
    variables = calibration.variables_of(fitted)
    for name, (_, low, high, _) in calibration.FREE.items():
        slack = BOUND_TOLERANCE * (high - low)
        assert low - slack <= variables[name] <= high + slack, (name, variables[name], low, high)
    assert 0.07 <= 2 * (fitted.inner_wing_mass_kg + fitted.outer_wing_mass_kg) / 907 <= 0.2


def test_the_fit_variables_on_a_bound_are_the_documented_ones(fitted):
    variables = calibration.variables_of(fitted)
    sides = {
        name: _bound_side(variables[name], low, high)
        for name, (_, low, high, _) in calibration.FREE.items()
    }
    assert {n: s for n, s in sides.items() if s} == ON_BOUND
    table = DOC.read_text()
    for label in ("m_2 / (m_1 + m_2)", "p_S", "cbar(0, 0), cbar(0, 0.8)", "p_c"):
        row = next(line for line in table.splitlines() if line.startswith(f"| {label} |"))
        assert "at bound" in row, label


def test_consistent_targets_are_met(fitted):
    rows = {r["key"]: r for r in calibration.comparison_table(fitted)}
    for key in ("table3_a.alpha_deg", "table3_a.elevator_deg", "table3_a.throttle_pct"):
        assert rows[key]["within_tolerance"], key
    for key in ("A11", "A22", "A32", "B11", "B21", "B31"):
        assert abs(rows[key]["relative_error"]) < 0.05, key
    # A12 cannot be reconciled with A11, A22 and B21 (see the consistency report).
    assert -0.25 < rows["A12"]["relative_error"] < -0.15


def test_consistency_report_shows_the_contradictions(fitted):
    report = calibration.consistency_report(fitted)
    assert report["QS_00_from_A12_N"] < 0.9 * report["QS_00_from_A22_N"]
    assert report["table3_b_CM_at_published_trim"] > 0.0
    assert (
        report["table3_b_first_moment_needed_kgm"]
        < report["table3_b_first_moment_min_nonneg_masses_kgm"]
    )


def test_parameter_file_round_trip(tmp_path, fitted):
    path = tmp_path / "p.json"
    save_parameters(fitted, path)
    assert load_parameters(path) == fitted
    text = path.read_text().replace('"format_version": 1', '"format_version": 9')
    path.write_text(text)
    with pytest.raises(ValueError, match="format"):
        load_parameters(path)


def test_parameters_reject_bad_values():
    with pytest.raises(ValueError, match="body mass"):
        AircraftParameters(inner_wing_mass_kg=300.0, outer_wing_mass_kg=200.0)
    with pytest.raises(ValueError, match="body_inertia_kgm2"):
        AircraftParameters(body_inertia_kgm2=float("nan"))


def test_doc_table_is_current():
    """docs/aircraft_model.md shows the table the shipped parameters give."""
    text = DOC.read_text()
    match = re.search(r"<!-- comparison:begin -->\n(.*?)\n<!-- comparison:end -->", text, re.S)
    assert match, "comparison markers missing from docs/aircraft_model.md"
    expected = markdown_table(calibration.comparison_table(load_parameters()))
    assert match.group(1) == expected, "regenerate with: morphsim reproduce --update-doc"
