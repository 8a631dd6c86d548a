"""The preview mode's core: plant weights, the block model, the re-plan, the estimator and
the law's sample semantics (the closed loops through the FMUs: test_preview_fmus.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.aircraft.dynamics import MorphingState, Perturbation, derivative, shape_terms
from morphsim.aircraft.parameters import load_parameters
from morphsim.aircraft.stepper import AircraftStepper
from morphsim.aircraft.trim import operating_point
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import InputError
from morphsim.numerics import FLOAT
from morphsim.optimal.bound import input_limits
from morphsim.preview.blocks import BlockPlant
from morphsim.preview.estimator import PlantEstimator
from morphsim.preview.replan import converge, minimax_lp
from morphsim.preview.weights import perturbation_of, weights_of

P = load_parameters()
SCHEDULE = MorphingSchedule(1.0, 2.0)
LOW, HIGH = input_limits(P)


@pytest.mark.parametrize(
    "p",
    [
        Perturbation(Q=0.15),
        Perturbation(mass=0.05),
        Perturbation(CL=0.2, CD=-0.1, CM=-0.3, Q=0.1, mass=-0.04),
    ],
)
def test_the_weights_act_as_the_perturbation_does(p):
    """Divided by the mass factor, the equations are the nominal ones with four loads weighted:
    the state derivative of the perturbation and of its weights' perturbation agree."""
    q = perturbation_of(weights_of(p))
    np.testing.assert_allclose(weights_of(q), weights_of(p), rtol=1e-14)
    morph = MorphingState(0.4, 0.3, 0.05, -0.04, 0.01, 0.0)
    x = (171.0, 0.02, 0.03, 0.01, 9150.0)
    a = derivative(FLOAT, shape_terms(P, morph, p), *x, 0.05, 20.0)
    b = derivative(FLOAT, shape_terms(P, morph, q), *x, 0.05, 20.0)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)


def test_bad_weights_are_named():
    with pytest.raises(InputError, match=r"plant weights \[1.0, -0.5, 1.0, 1.0\] must be four"):
        perturbation_of([1.0, -0.5, 1.0, 1.0])


def _trajectory(n_blocks=6, per=50, p=None):
    p = p or Perturbation()
    start = operating_point(P, *SCHEDULE.start, perturbation=p)
    u = np.tile([start.elevator_rad, start.throttle_pct], (n_blocks, 1))
    u[:, 0] += 0.01 * np.sin(np.arange(n_blocks))
    st = AircraftStepper(P, start.state, p)
    x = [np.array(start.state)]
    states = []
    for j in range(n_blocks):
        for i in range(per):
            t = SCHEDULE.start_s + (j * per + i) * 0.002
            states.append(np.array(st.advance(0.002, *u[j], SCHEDULE(t))))
        x.append(states[-1])
    return np.array(x), u, np.array(states).reshape(n_blocks, per, 5)


def test_the_block_plant_flies_as_the_aircraft_fmu_steps():
    x, u, states = _trajectory()
    plant = BlockPlant(P, SCHEDULE, SCHEDULE.start_s, 0.002, 50, len(u), Perturbation())
    flown = plant.fly(x[:-1], u, np.arange(len(u)))
    np.testing.assert_allclose(flown, states, rtol=1e-13, atol=1e-9)


def test_the_linearization_predicts_a_small_change():
    x, u, _ = _trajectory()
    plant = BlockPlant(P, SCHEDULE, SCHEDULE.start_s, 0.002, 50, len(u), Perturbation())
    model = plant.linearize(x[:-1], u)
    dx, du = np.array([0.01, 1e-4, 1e-4, 1e-4, 0.02]), np.array([1e-4, 0.05])
    moved = plant.fly(x[:-1] + dx, u + du, np.arange(len(u)))
    predicted = model.R + model.PX @ dx + model.PU @ du
    assert np.max(np.abs(moved - predicted)[..., 0]) < 1e-6


def test_converge_reaches_the_plan_of_another_plant():
    """From a plan of the nominal model, the sequential LPs end on a joined-up plan of the
    perturbed one, within 5 % of what its own linear program promises (the program bounds
    every fifth step; the plan's s is the largest over every step)."""
    p = Perturbation(CL=-0.05, CD=-0.05, CM=-0.05)
    x, u, _ = _trajectory()
    plant = BlockPlant(P, SCHEDULE, SCHEDULE.start_s, 0.002, 50, len(u), p)
    start = operating_point(P, *SCHEDULE.start, perturbation=p)
    refs = (start.V_mps, start.h_m)
    plan = converge(plant, x, u, np.array(start.state), None, refs, LOW, HIGH)
    gaps = np.abs(plan.path[:-1, -1] - plan.x[1:-1])
    assert np.max(gaps[:, [0, 4]]) < 1e-6
    model = plant.linearize(plan.x[:-1], plan.u)
    _, _, s = minimax_lp(model, plan.x, plan.u, np.array(start.state), None, refs, LOW, HIGH)
    assert s <= plan.s <= s * 1.05 and math.isfinite(plan.s)


def test_the_estimator_learns_the_weights_from_a_manoeuvre():
    p = Perturbation(CL=0.1, CD=-0.05, CM=-0.2, mass=0.03)
    x, u, states = _trajectory(n_blocks=10, p=p)
    est = PlantEstimator(P)
    est.start_trimmed(x[0], SCHEDULE(0.0), 0.002)
    flat = np.concatenate([[x[0]], states.reshape(-1, 5)])
    for k in range(len(flat) - 1):
        t = SCHEDULE.start_s + k * 0.002
        est.update(flat[k], u[k // 50], SCHEDULE(t), 0.002, flat[k + 1])
    np.testing.assert_allclose(est.weights, weights_of(p), rtol=2e-3)


def test_the_estimator_starts_at_a_trim_of_the_measured_state():
    p = Perturbation(CL=-0.1, CD=-0.1, CM=-0.1)
    point = operating_point(P, *SCHEDULE.start, perturbation=p)
    est = PlantEstimator(P)
    elevator, throttle = est.start_trimmed(point.state, SCHEDULE(0.0), 0.002)
    terms = shape_terms(P, SCHEDULE(0.0), perturbation_of(est.weights))
    rates = derivative(FLOAT, terms, *point.state, elevator, throttle)
    assert max(abs(r) for r in rates[:3]) < 1e-9
    assert abs(est.weights[1] - 0.9) < 1e-3  # the lift weight: the trim's alpha shows it


NOISE_SD = np.array([0.05, math.radians(0.02), math.radians(0.05), math.radians(0.02), 0.2])


def _measured(n_blocks, p, seed=3):
    """A manoeuvre's 2 ms states from its start, with case 2's sensor noise added."""
    x, u, states = _trajectory(n_blocks=n_blocks, p=p)
    flat = np.concatenate([[x[0]], states.reshape(-1, 5)])
    noisy = flat + NOISE_SD * np.random.default_rng(seed).standard_normal(flat.shape)
    return flat, noisy, u


def test_the_estimator_is_not_biased_by_sensor_noise():
    """The one-step form drifted the weights by 30-40 % on case 2's noise (the noise of the
    state before a step correlates with the step's sensitivity); the windows' cumulative
    rows keep the weights the manoeuvre shows to within a percent, and measure the noise."""
    p = Perturbation(CL=0.1, CD=-0.05, CM=-0.2, mass=0.03)
    _, noisy, u = _measured(100, p)
    est = PlantEstimator(P)
    est.start_trimmed(noisy[0], SCHEDULE(0.0), 0.002)
    for k in range(len(noisy) - 1):
        t = SCHEDULE.start_s + k * 0.002
        est.update(noisy[k], u[k // 50], SCHEDULE(t), 0.002, noisy[k + 1])
    truth = weights_of(p)
    # lift and moment: what the manoeuvre excites; drag and thrust as their difference
    np.testing.assert_allclose(est.weights[1:3], truth[1:3], rtol=1e-2)
    assert abs((est.weights[3] - est.weights[0]) - (truth[3] - truth[0])) < 0.02
    np.testing.assert_allclose(np.sqrt(est.noise_variance), NOISE_SD, rtol=0.1)


def test_the_filter_passes_noise_free_measurements_and_averages_noisy_ones():
    from morphsim.preview.observer import StateFilter

    p = Perturbation(CL=0.1, CD=-0.05, CM=-0.2, mass=0.03)
    flat, noisy, u = _measured(40, p)
    for measured, passes in ((flat, True), (noisy, False)):
        est, filt = PlantEstimator(P), StateFilter(P)
        est.start_trimmed(measured[0], SCHEDULE(0.0), 0.002)
        x = [filt.update(measured[0], None, None, 0.002, est)]
        for k in range(len(measured) - 1):
            t = SCHEDULE.start_s + k * 0.002
            est.update(measured[k], u[k // 50], SCHEDULE(t), 0.002, measured[k + 1])
            x.append(filt.update(measured[k + 1], u[k // 50], SCHEDULE(t), 0.002, est).copy())
        x = np.array(x)
        if passes:
            np.testing.assert_array_equal(x, measured)
        else:  # after the first second, every state's error is well below the noise's
            error = np.sqrt(np.mean((x[500:] - flat[500:]) ** 2, axis=0)) / NOISE_SD
            assert np.all(error < 0.75) and np.mean(error) < 0.5, error


def test_the_plan_jacobians_at_a_trim_are_the_trim_linearization():
    """The preview check linearizes the plant at the plan's states and inputs; held at a trim
    of a fixed shape, that is the paper's linearization about the trim."""
    from types import SimpleNamespace

    from morphsim.aircraft.linearize import linearize
    from morphsim.design.preview_loops import plan_jacobians

    fixed = MorphingSchedule(100.0, 2.0, (0.3, 0.5), (0.3, 0.5))
    point = operating_point(P, 0.3, 0.5)
    plan = SimpleNamespace(t0_s=0.0, step_s=0.002, per=50, schedule=fixed)
    held = np.tile([point.elevator_rad, point.throttle_pct], (2, 1))
    flown = SimpleNamespace(x=np.array([point.state] * 3), u=held,
                            path=np.tile(point.state, (2, 50, 1)))  # fmt: skip
    times, shapes, A, B = plan_jacobians(P, plan, flown, Perturbation(), stride=25)
    model = linearize(P, 0.3, 0.5)
    assert len(times) == 4 and np.allclose(shapes, [0.3, 0.5])
    np.testing.assert_allclose(A, np.broadcast_to(model.A, A.shape), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(B, np.broadcast_to(model.B, B.shape), rtol=1e-9, atol=1e-12)


def test_the_preview_failures_name_the_plant_and_the_samples():
    from morphsim.plans import preview_failures

    ok = {"points": 10, "unstable_avoidable": 0, "below_damping": 0}
    bad = {"points": 10, "unstable_avoidable": 2, "unstable_avoidable_at": [[0.65, 0.28]],
           "max_real_eig_outside_forced": 0.02, "below_damping": 3, "min_damping_stable": 0.1,
           "below_damping_at": [[0.6, 0.3]]}  # fmt: skip
    lines = preview_failures({"nominal": ok, "C-10": bad}, 0.3)
    assert lines == [
        "preview loop, plant C-10: 2 of 10 samples unstable where the plant allows stability "
        "(max Re 0.0200 1/s), at [[0.65, 0.28]]",
        "preview loop, plant C-10: 3 of 10 samples damped below 0.3 (least 0.100), at [[0.6, 0.3]]",
    ]


def test_the_riccati_solutions_are_scipys_and_the_gains_stabilize():
    """The gains' Riccati solver (numpy, all nodes at once) agrees with scipy's, and on a
    model that cannot be stabilized it says so rather than returning a gain."""
    from scipy.linalg import solve_continuous_are

    from morphsim.aircraft.linearize import linearize
    from morphsim.preview.gains import Q_WEIGHTS, R_WEIGHTS, care, lqr

    models = [linearize(P, lam, xi) for lam, xi in ((0.0, 0.8), (0.4, 0.4), (1.0, 0.0))]
    A = np.array([m.A for m in models])
    B = np.array([m.B for m in models])
    X = care(A, B, Q_WEIGHTS, R_WEIGHTS)
    for k in range(3):
        ref = solve_continuous_are(A[k], B[k], Q_WEIGHTS, R_WEIGHTS)
        np.testing.assert_allclose(X[k], ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())
    poles = np.linalg.eigvals(A + B @ lqr(A, B))
    assert poles.real.max() < 0.0
    from morphsim.errors import ComputationError

    blind = B.copy()
    blind[:, :, :] = 0.0  # no input reaches the unstable integrators
    with pytest.raises(ComputationError, match="not stabilizable"):
        lqr(A[:1], blind[:1])


def test_the_gains_along_a_plan_hold_every_probed_loop():
    """Along a plan of another plant, the gains designed on that plant's model hold the frozen
    loop stable and damped at samples between their nodes, and a block whose held gain fails
    a probe is refined to a node at every sample."""
    from morphsim.preview.gains import DAMPING, _at_samples, _held_fails, plan_gains

    p = Perturbation(CL=-0.2, CD=-0.2, CM=-0.2)
    x, u, _ = _trajectory(p=p)
    plant = BlockPlant(P, SCHEDULE, SCHEDULE.start_s, 0.002, 50, len(u), p)
    start = operating_point(P, *SCHEDULE.start, perturbation=p)
    refs = (start.V_mps, start.h_m)
    plan = converge(plant, x, u, np.array(start.state), None, refs, LOW, HIGH)
    gains = plan_gains(plant, plan)
    samples = np.arange(2, len(u) * 50, 7)  # none of them a block's start
    A, B = _at_samples(plant, plan, samples)
    K = gains.K[[gains.node(int(k)) for k in samples]]
    assert not _held_fails(A, B, K, DAMPING).any()
    coarse = plan_gains(plant, plan, damping=0.9999)  # no held gain is damped that well
    assert len(coarse.refined) == len(u) and len(coarse.samples) == len(u) * 50


def test_a_designed_schedule_at_the_trim_flies_as_the_trims_own(design_dir):
    """``ControlLaw.designed`` makes the law's own matrices from a model and gain given to
    it: handed the design's own A, B and K at a shape, the law gives the trim schedule's
    command bit for bit."""
    from morphsim.control.data import ControllerData
    from morphsim.control.registry import make_law

    data = ControllerData.from_controller_artefact(design_dir[1])
    for name in ("hinf", "ismc", "aismc", "smc"):
        law = make_law(name, data)
        sched = law.schedule(0.3, 0.5)
        designed = law.designed(sched.A, sched.B, sched.K, 0.3, 0.5)
        x_ref = (data.V0_mps, float(sched.alpha_trim), 0.0, float(sched.alpha_trim), data.h0_m)
        y = [x_ref[0] + 0.3, x_ref[1] + 0.002, 0.01, x_ref[3] - 0.001, x_ref[4] - 2.0]
        ref = (x_ref, tuple(float(v) for v in sched.u_trim))
        a = law.evaluate(0.0, 0.002, y, 0.3, 0.5, reference=ref)
        b = law.evaluate(0.0, 0.002, y, 0.3, 0.5, reference=ref, scheduled=designed)
        assert (a.elevator_rad, a.throttle_pct) == (b.elevator_rad, b.throttle_pct), name
