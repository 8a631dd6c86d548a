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


def test_fitted_values_inside_plausible_bounds(fitted):
    variables = calibration.variables_of(fitted)
    for name, (_, low, high, _) in calibration.FREE.items():
        assert low <= variables[name] <= high, name
    assert 0.07 <= 2 * (fitted.inner_wing_mass_kg + fitted.outer_wing_mass_kg) / 907 <= 0.2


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
