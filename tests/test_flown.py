"""The flown-loop verification: interpolated gains between the nodes and along the paths."""

from __future__ import annotations

import numpy as np
import pytest

from morphsim.aircraft.dynamics import PAPER_CASE2, Perturbation
from morphsim.control.data import ControllerData
from morphsim.control.schedule import MorphingSchedule
from morphsim.design import flown
from morphsim.design.frozen import frozen_design
from morphsim.util import interpolate_table


def test_interpolation_is_the_laws_scheduling(design_dir):
    data = ControllerData.from_controller_artefact(design_dir[1])
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(0, 1, 50), rng.uniform(0, 0.8, 50)])
    K = interpolate_table(data.sweep_grid, data.span_grid, data.gain_table,
                          points[:, 0], points[:, 1])  # fmt: skip
    for k, (lam, xi) in enumerate(points):
        np.testing.assert_allclose(K[k], data.scheduled(lam, xi)[2], rtol=1e-12, atol=1e-12)


def test_path_shapes_are_the_schedule_at_every_controller_sample():
    schedule = MorphingSchedule()
    shapes = flown.path_shapes(schedule, 0.002)
    assert shapes.shape == (5001, 2)
    assert tuple(shapes[0]) == schedule.start and tuple(shapes[-1]) == schedule.end
    m = schedule(15.0)
    np.testing.assert_allclose(shapes[2500], [m.sweep_ratio, m.span_ratio], rtol=1e-12)


def test_path_plants_match_exact_linearizations_between_the_knots(params):
    schedule = MorphingSchedule()
    shapes = flown.path_shapes(schedule, 0.002)[::97]
    pert = [PAPER_CASE2["C-30"]]
    A, B = flown.path_plants(params, schedule, shapes, pert, knots=1001)
    A_x, B_x = flown.plant_samples(params, shapes, pert)
    assert np.max(np.abs(A - A_x) / (np.abs(A_x).max(axis=(-2, -1), keepdims=True))) < 1e-3
    assert np.max(np.abs(B - B_x) / (np.abs(B_x).max(axis=(-2, -1), keepdims=True))) < 1e-3


def test_check_finds_an_unstable_schedule_and_tells_forced_from_avoidable(params, design_dir):
    data = ControllerData.from_controller_artefact(design_dir[1])
    shapes = flown.path_shapes(MorphingSchedule(), 0.01)
    plants = [Perturbation(), PAPER_CASE2["C-50"]]
    A, B = flown.path_plants(params, MorphingSchedule(), shapes, plants, knots=201)
    K = interpolate_table(data.sweep_grid, data.span_grid, data.gain_table,
                          shapes[:, 0], shapes[:, 1])  # fmt: skip
    nominal_phi = flown.phi(A[0], B[0])
    # The nominal phi changes sign once along the morph, at the singular trim curve.
    assert np.count_nonzero(np.diff(np.sign(nominal_phi))) == 1
    check = flown.check_loops("c-50", shapes, A[1], B[1], K, phi_followed=nominal_phi,
                              norms=False)  # fmt: skip
    assert np.all(check.forced == (np.sign(flown.phi(A[1], B[1])) != np.sign(nominal_phi)))
    # Flipping the sign of one integral gain column makes the loop unstable wherever the
    # schedule was right: avoidable instability, found.
    bad = K.copy()
    bad[:, :, 6] *= -1.0
    wrong = flown.check_loops("bad", shapes, A[0], B[0], bad, phi_followed=nominal_phi,
                              norms=False)  # fmt: skip
    summary = wrong.summary(0.3, 10.0)
    assert summary["unstable_avoidable"] > 0.9 * len(shapes)
    assert summary["unstable_forced_by_the_curve"] == 0


def test_the_design_reports_its_flown_loop_and_its_versions(design_dir):
    summary = design_dir[0].summary
    ver = summary["verification"]
    assert ver["dense_grid"]["grid"] == [41, 33]  # 4 x denser per axis than 11 x 9
    assert set(ver["paths"]) == set(PAPER_CASE2)
    assert all(p["points"] == 5001 for p in ver["paths"].values())
    for key in ("numpy", "scipy", "cvxpy", "clarabel"):
        assert summary["versions"][key][0].isdigit()
    assert summary["versions"]["solver_threads"]["OPENBLAS_NUM_THREADS"] == "1"


def test_node_gains_do_not_depend_on_the_number_of_workers(design_dir):
    """The same gains with 1 and 2 solver processes (each node is solved alone, one thread)."""
    design = design_dir[0]
    s = design.model.samples
    one = frozen_design(s.sweep_ratio, s.span_ratio, s.A, s.B, design.settings, workers=1)
    np.testing.assert_allclose(one.K, design.frozen.K, rtol=1e-6, atol=0.0)
    np.testing.assert_array_equal(one.decay, design.frozen.decay)


@pytest.mark.parametrize("name", ["C-50", "Q+25"])
def test_paper_case2_set_matches_the_scenario_file(name):
    from pathlib import Path

    from morphsim.scenario import load_scenario

    scenario = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "case2.toml")
    by_name = {v["name"]: v for v in scenario.variations}
    assert set(by_name) == set(PAPER_CASE2)
    var = by_name[name].get("aircraft", {})
    p = PAPER_CASE2[name]
    assert (var.get("delta_CL", 0.0), var.get("delta_Q", 0.0)) == (p.CL, p.Q)
