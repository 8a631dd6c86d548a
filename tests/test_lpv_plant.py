"""The LPV plant (morphsim.aircraft.lpv_plant): the design model flown as a plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.aircraft.dynamics import MorphingState
from morphsim.aircraft.lpv_plant import LPVPlantData, LPVStepper, trim_rate
from morphsim.aircraft.simulate import open_loop_check
from morphsim.aircraft.stepper import extrapolate, rk4
from morphsim.design.model import load_design_model
from morphsim.errors import InputError

DEVIATION = np.array([1.0, math.radians(0.5), 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def plants(design_dir):
    out = design_dir[1]
    return {source: LPVPlantData.from_design(out, source) for source in ("samples", "tp")}


def test_samples_are_the_design_jacobians_and_tp_the_tp_model(plants, design_dir):
    model = load_design_model(design_dir[1])
    a = model.arrays
    samples, tp = plants["samples"], plants["tp"]
    i, j = 3, 5
    lam, xi = float(a["sweep_grid"][i]), float(a["span_grid"][j])
    p = samples.point(lam, xi)
    np.testing.assert_array_equal(p.A, a["sample_A"][i, j, :5, :5])
    np.testing.assert_array_equal(p.B, a["sample_B"][i, j, :5, :])
    # The TP model is bilinear in each cell: its table gives it between the nodes too.
    for at in ((lam, xi), (0.537, 0.219), (0.05, 0.79)):
        A, B = model.system(*at)
        q = tp.point(*at)
        np.testing.assert_allclose(q.A, A[:5, :5], rtol=1e-12, atol=1e-12 * np.abs(A).max())
        np.testing.assert_allclose(q.B, B[:5, :], rtol=1e-12, atol=1e-12 * np.abs(B).max())
    # Between nodes the samples are interpolated bilinearly.
    mid = samples.point(0.5 * (a["sweep_grid"][i] + a["sweep_grid"][i + 1]), xi)
    expected = 0.5 * (a["sample_A"][i, j, :5, :5] + a["sample_A"][i + 1, j, :5, :5])
    np.testing.assert_allclose(mid.A, expected, rtol=1e-12, atol=1e-15)


def test_the_scheduled_trim_is_an_equilibrium(plants):
    stepper, start = LPVStepper.trimmed(plants["samples"], 0.42, 0.31)
    point = plants["samples"].point(0.42, 0.31)
    assert start == (point.x_trim, point.u_trim)
    still = MorphingState(0.42, 0.31)
    for _ in range(500):
        stepper.advance(0.002, *point.u_trim, still)
    assert stepper.state_values() == list(point.x_trim)
    assert stepper.time_s == pytest.approx(1.0)


@pytest.mark.parametrize("shape", [(0.0, 0.0), (0.0, 0.8)])
def test_a_small_deviation_follows_the_nonlinear_plant_as_the_linearization_does(
    plants, params, shape
):
    """1 m/s and 0.5 deg, trim controls held, 10 s: the LPV plant at a design node is the
    linearization that `morphsim openloop` compares (its bound: below 2 % at these shapes)."""
    check = open_loop_check(params, *shape, DEVIATION, 10.0, 0.01)
    stepper, point = LPVStepper.trimmed(plants["samples"], *shape, max_substep_s=0.01)
    point = plants["samples"].point(*shape)
    stepper.state = np.add(point.x_trim, DEVIATION)
    rows = [stepper.state_values()]
    for _ in range(len(check.times) - 1):
        rows.append(stepper.advance(0.01, *point.u_trim, MorphingState(*shape)))
    lpv = np.array(rows) - np.array(point.x_trim)
    scale = np.abs(check.linear).max(axis=0)
    assert np.all(np.abs(lpv - check.linear).max(axis=0) <= 1e-4 * scale)  # RK4 at 10 ms
    relative = np.max(np.abs(lpv - check.nonlinear), axis=0) / check.max_abs_deviation
    assert np.all(relative[[0, 1, 3, 4]] < 0.02) and relative[2] < 0.02


def test_the_deviation_form_with_the_trim_rate_is_the_same_model(plants):
    """Eq. (2) of the module, integrated on its own with the trim's rate as forcing, against
    the absolute form the stepper flies, across cells of the grid during a morph."""
    data = plants["samples"]
    morph = MorphingState(0.1, 0.7, 0.05, -0.04, 0.0, 0.0)  # constant rates for 4 s
    stepper, start = LPVStepper.trimmed(data, morph.sweep_ratio, morph.span_ratio)
    u = start.u
    dt, n = 0.002, 2000

    def deviation_rate(tau, z, m0):
        m = extrapolate(m0, tau)
        p = data.point(m.sweep_ratio, m.span_ratio)
        x = np.add(z, p.x_trim)
        return (np.array(p.derivative(x, *u)) - trim_rate(data, m)).tolist()

    z = [0.0] * 5
    worst = 0.0
    for k in range(n):
        m = extrapolate(morph, k * dt)
        stepper.advance(dt, *u, m)
        z = rk4(deviation_rate, 0.0, z, dt, m)
        m1 = extrapolate(morph, (k + 1) * dt)
        x_trim = data.point(m1.sweep_ratio, m1.span_ratio).x_trim
        worst = max(worst, np.max(np.abs(np.subtract(stepper.state_values(), x_trim) - z)))
    swing = np.max(np.abs(z))
    assert swing > 1e-4  # the morph does drive the deviation
    assert worst < 1e-5 * swing


def test_bad_inputs_name_the_value(plants, design_dir):
    data = plants["samples"]
    stepper, point = LPVStepper.trimmed(data, 0.0, 0.8)
    point = data.point(0.0, 0.8)
    with pytest.raises(InputError, match=r"sweep ratio lambda = 1\.2 is outside the envelope"):
        stepper.advance(0.002, *point.u_trim, MorphingState(1.2, 0.8))
    with pytest.raises(InputError, match=r"communication step h = 0\.0 s"):
        stepper.advance(0.0, *point.u_trim, MorphingState(0.0, 0.8))
    with pytest.raises(InputError, match=r"elevator = nan is not finite"):
        stepper.advance(0.002, math.nan, 50.0, MorphingState(0.0, 0.8))
    with pytest.raises(InputError, match=r"source = 'exact' is not one of \('samples', 'tp'\)"):
        LPVPlantData.from_design(design_dir[1], "exact")
    with pytest.raises(InputError, match=r"design_model\.npz not found"):
        LPVPlantData.from_design(design_dir[1] / "nowhere")
    again = LPVPlantData.from_arrays(data.arrays())
    assert again.point(0.3, 0.3).x_trim == data.point(0.3, 0.3).x_trim


# The LPV aircraft FMU ------------------------------------------------------------------------
def test_the_lpv_fmu_flies_the_core_plant_step_for_step(fmu_dir, design_dir):
    """AISMC on MorphingAircraftLPV through a 2 s morph, through fmpy: the FMU's outputs are
    the core LPVStepper's, driven by the same commands and shapes."""
    from fmu_helpers import Instance, closed_loop
    from morphsim.control.schedule import MorphingSchedule
    from morphsim.util import DEG

    schedule = Instance(fmu_dir / "MorphingSchedule.fmu", "schedule")
    aircraft = Instance(fmu_dir / "MorphingAircraftLPV.fmu", "aircraft")
    controller = Instance(fmu_dir / "AISMC.fmu", "controller")
    schedule.set(("start_time_s", "duration_s"), (0.5, 2.0))
    try:
        times, Y, U = closed_loop(schedule, aircraft, controller, 3.0, 0.002)
    finally:
        for unit in (schedule, aircraft, controller):
            unit.close()
    data = LPVPlantData.from_design(design_dir[1])
    stepper, _ = LPVStepper.trimmed(data, 0.0, 0.8)
    morph = MorphingSchedule(start_s=0.5, duration_s=2.0)
    rows = [stepper.state_values()]
    for k in range(len(times) - 1):
        e, T = U[k]
        rows.append(stepper.advance(0.002, e * DEG, T, morph(times[k])))
    scale = np.array([1.0, 1 / DEG, 1 / DEG, 1 / DEG, 1.0])
    np.testing.assert_allclose(Y, np.array(rows) * scale, rtol=1e-12, atol=1e-9)
    dV, dh = np.abs(Y[:, 0] - data.V0_mps).max(), np.abs(Y[:, 4] - data.h0_m).max()
    assert 0.0 < dV < 1.0 and 0.0 < dh < 2.0  # a 2 s morph moves it; AISMC holds it


def test_the_lpv_fmu_takes_its_source_and_refuses_another(fmu_dir):
    from fmu_helpers import Instance

    aircraft = Instance(fmu_dir / "MorphingAircraftLPV.fmu", "aircraft")
    try:
        code, alias = aircraft.vr["lpv_source"], aircraft.vr["lpv_source_name"]
        assert aircraft.fmu.getInteger([code]) == [1]  # 1 = samples, 2 = tp
        assert aircraft.fmu.getString([alias]) == [b""]  # the alias: unset
        aircraft.fmu.setInteger([code], [3])
        assert "lpv_source = 3 is not one of 1 = samples, 2 = tp" in aircraft.log_text()
        aircraft.fmu.setString([alias], ["exact"])
        assert "lpv_source_name = 'exact' is not one of 'samples', 'tp'" in aircraft.log_text()
        aircraft.fmu.setInteger([code], [2])
        aircraft.fmu.setString([alias], [""])
        aircraft.start()
        aircraft.fmu.exitInitializationMode()
        assert aircraft.fmu.getInteger([code]) == [2]
        aircraft.fmu.doStep(0.0, 0.002)  # fmi2OK (fmpy raises otherwise): the refusal cleared
        assert aircraft.get(["V_mps"]) == [pytest.approx(170.15, abs=1e-9)]
    finally:
        aircraft.close()


# Delta A of eq. (72) -------------------------------------------------------------------------
PERTURBATIONS = [
    {"CL": 0.3, "CD": 0.3, "CM": 0.3},
    {"CL": -0.5, "CD": -0.5, "CM": -0.5},
    {"Q": 0.25},
    {"Q": -0.15},
    {"mass": 0.05},
    {"mass": -0.05},
    {"CL": 0.2, "CD": -0.1, "CM": 0.4, "Q": -0.25, "mass": 0.05},  # all at once
]


def _central_jacobian(f, x0, h):
    """Central finite differences, column by column, with the steps ``h``."""
    cols = []
    for j in range(len(x0)):
        e = np.zeros(len(x0))
        e[j] = h[j]
        cols.append((f(x0 + e) - f(x0 - e)) / (2.0 * h[j]))
    return np.column_stack(cols)


@pytest.mark.parametrize("shape", [(0.0, 0.8), (0.5, 0.4), (1.0, 0.0)])
@pytest.mark.parametrize("change", PERTURBATIONS, ids=lambda c: ",".join(c))
def test_delta_A_entry_by_entry_against_finite_differences_of_the_perturbed_model(
    params, shape, change
):
    """A + Delta A, B + Delta B and the forcing d, from the four parts and the weights of
    eq. (72), against central differences of the perturbed nonlinear model at the nominal
    trim: every entry of A and B, and d exactly."""
    from morphsim.aircraft.dynamics import Perturbation, state_derivative
    from morphsim.aircraft.linearize import nonlinear_jacobians, perturbation_parts
    from morphsim.aircraft.lpv_plant import perturbation_weights
    from morphsim.aircraft.trim import operating_point

    point = operating_point(params, *shape)
    A0, B0 = nonlinear_jacobians(point, params)
    A_parts, B_parts, f_parts = perturbation_parts(point, params)
    p = Perturbation(**change)
    w = perturbation_weights(p)
    A = A0 + np.tensordot(w, A_parts, 1)
    B = B0 + np.tensordot(w, B_parts, 1)
    d = np.tensordot(w, f_parts, 1)
    x0, u0 = point.state, np.array([point.elevator_rad, point.throttle_pct])

    def f(x, u):
        return state_derivative(x, u[0], u[1], params, point.morphing, p)

    A_fd = _central_jacobian(lambda x: f(x, u0), x0, [1e-3, 1e-6, 1e-6, 1e-6, 1e-2])
    B_fd = _central_jacobian(lambda u: f(x0, u), u0, [1e-6, 1e-4])
    for mine, theirs in ((A, A_fd), (B, B_fd)):
        scale = np.abs(theirs).max(axis=1, keepdims=True)  # per row: its own units
        assert np.all(np.abs(mine - theirs) <= 1e-6 * scale + 1e-12), np.abs(mine - theirs)
    np.testing.assert_allclose(d, f(x0, u0), rtol=1e-9, atol=1e-12 * np.abs(f_parts).max())
    # The kinematic rows carry no load: theta' = q and h' = V sin(gamma) stay as they are.
    assert np.all(A_parts[:, 3:, :] == 0.0) and np.all(B_parts[:, 3:, :] == 0.0)


def test_the_perturbed_plant_starts_at_its_own_equilibrium_and_is_a_plus_delta_a(
    plants, params, design_dir, tmp_path
):
    import shutil

    from morphsim.aircraft.dynamics import Perturbation
    from morphsim.aircraft.linearize import grid_perturbation_parts
    from morphsim.aircraft.lpv_plant import PARTS_FILE, perturbation_weights

    p = Perturbation(CL=-0.3, CD=-0.3, CM=-0.3)
    with pytest.raises(InputError, match=r"needs the LPV model's perturbation parts"):
        plants["samples"].perturbed(p)
    folder = tmp_path / "design"
    shutil.copytree(design_dir[1], folder)
    data = plants["samples"]
    np.savez(folder / PARTS_FILE, **grid_perturbation_parts(
        params, data.sweep_grid, data.span_grid, data.trim_alpha_rad))  # fmt: skip
    full = LPVPlantData.from_design(folder)
    assert full.perturbed(Perturbation()) is full
    perturbed = full.perturbed(p)
    again = LPVPlantData.from_arrays(perturbed.arrays())  # the parts and forcing go along
    assert again.point(0.3, 0.3).forcing.tolist() == perturbed.point(0.3, 0.3).forcing.tolist()
    assert np.array_equal(again.A_parts, full.A_parts)
    w = perturbation_weights(p)
    i, j = 2, 7
    np.testing.assert_allclose(
        perturbed.A[i, j],
        full.A[i, j] + np.tensordot(w, full.A_parts[i, j], 1),
        rtol=1e-12,
        atol=1e-12 * np.abs(full.A[i, j]).max(),
    )
    forcing = np.tensordot(w, full.f_parts[i, j], 1)
    np.testing.assert_allclose(perturbed.forcing[i, j], forcing, atol=1e-12 * np.abs(forcing).max())
    stepper, start = LPVStepper.trimmed(perturbed, 0.0, 0.8)
    assert start.u != full.point(0.0, 0.8).u_trim  # the perturbation moved the trim
    here = perturbed.point(0.0, 0.8)
    assert np.abs(here.derivative(stepper.state_values(), *start.u)).max() < 1e-12
    for _ in range(100):
        stepper.advance(0.002, *start.u, MorphingState(0.0, 0.8))
    np.testing.assert_allclose(stepper.state_values(), start.x, rtol=0, atol=1e-9)
    with pytest.raises(InputError, match=r"its span_grid is not the design's"):
        np.savez(folder / PARTS_FILE, **{**dict(np.load(folder / PARTS_FILE)),
                                         "span_grid": data.span_grid + 0.01})  # fmt: skip
        LPVPlantData.from_design(folder)


def test_the_perturbed_lpv_fmu_starts_at_its_equilibrium(fmu_dir, design_dir, params):
    """The delta_* parameters reach the LPV plant: it starts at the perturbed model's
    equilibrium (the same state as the core plant's, with the build's parts)."""
    from fmu_helpers import Instance
    from morphsim.aircraft.dynamics import Perturbation
    from morphsim.aircraft.linearize import grid_perturbation_parts
    from morphsim.util import DEG

    def initial(changes: dict) -> list[float]:
        aircraft = Instance(fmu_dir / "MorphingAircraftLPV.fmu", "aircraft")
        try:
            aircraft.set(list(changes), list(changes.values()))
            aircraft.start()
            aircraft.fmu.exitInitializationMode()
            return aircraft.get(["V_mps", "alpha_deg", "q_degps", "theta_deg", "h_m"])
        finally:
            aircraft.close()

    nominal = initial({})
    perturbed = initial({"delta_CL": 0.2, "delta_CD": 0.2, "delta_CM": 0.2})
    data = LPVPlantData.from_design(design_dir[1])
    parts = grid_perturbation_parts(params, data.sweep_grid, data.span_grid)
    core = replace_parts(data, parts).perturbed(Perturbation(CL=0.2, CD=0.2, CM=0.2))
    _, start = LPVStepper.trimmed(core, 0.0, 0.8)
    scale = np.array([1.0, 1 / DEG, 1 / DEG, 1 / DEG, 1.0])
    np.testing.assert_allclose(perturbed, np.array(start.x) * scale, rtol=1e-12, atol=1e-12)
    assert nominal[1] == pytest.approx(data.point(0.0, 0.8).x_trim[1] / DEG, abs=1e-12)
    assert abs(perturbed[1] - nominal[1]) > 0.01  # deg: the perturbation moved the trim


def replace_parts(data: LPVPlantData, parts: dict) -> LPVPlantData:
    from dataclasses import replace

    return replace(data, **{k: parts[k] for k in ("A_parts", "B_parts", "f_parts")})


def test_the_open_loop_check_through_the_fmus_gives_the_in_process_figures(fmu_dir, params):
    """`morphsim openloop --fmus`: MorphingAircraft against MorphingAircraftLPV from 1 m/s and
    0.5 deg, trim controls held, at the five shapes; at (0, 0) and (0, 0.8), over 10 s, within
    1.6 % (the issue's bound), and every figure that of the in-process check."""
    from dataclasses import replace

    from morphsim.analysis import openloop

    through = openloop.fmu_cases(params, fmu_dir)
    alone = openloop.run_cases(params)
    assert [(c.sweep_ratio, c.span_ratio) for c in through] == [c[:2] for c in openloop.CASES]
    for fmus, core in zip(through, alone, strict=True):
        assert len(fmus.times) == len(core.times)
    assert openloop.fmu_disagreements(alone, through) == []
    # The check the command exits on names what is off: an LPV response 1 % too large.
    off = [replace(through[0], lpv=1.01 * through[0].lpv), *through[1:]]
    (line, *_) = openloop.fmu_disagreements(alone, off)
    assert line.startswith("(0.00, 0.00) V: through the FMUs") and "tolerance 0.02 %" in line
    for fmus in through[:2]:
        assert fmus.times[-1] == pytest.approx(10.0) and fmus.relative_error.max() <= 0.0162
