"""Three-body longitudinal dynamics: mass matrix, input checks, derivatives, perturbations."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from morphsim.aircraft import dynamics as dyn
from morphsim.aircraft.dynamics import MorphingState, Perturbation
from morphsim.aircraft.parameters import check_shape
from morphsim.aircraft.simulate import rk4_step

# A generic flight state away from trim, and a morphing state with every rate nonzero, so that
# each term of eqs. (13)-(14) contributes.
STATE = np.array([175.0, math.radians(2.0), math.radians(3.0), math.radians(1.0), 9000.0])
MOVING = MorphingState(0.4, 0.3, sweep_rate=0.1, span_rate=-0.08, sweep_accel=0.05,
                       span_accel=0.03)  # fmt: skip
ELEVATOR, THROTTLE = math.radians(1.5), 20.0


@pytest.mark.parametrize("mass", [-0.05, 0.0, 0.05], ids=["m-5%", "nominal", "m+5%"])
def test_generalized_mass_matrix_symmetric_positive_definite(params, mass):
    perturbation = Perturbation(mass=mass)
    for lam in np.linspace(0.0, 1.0, 5):
        for xi in np.linspace(0.0, 0.8, 3):
            morph = MorphingState.frozen(lam, xi)
            for alpha in np.radians([-15.0, 0.0, 15.0]):
                for V in (100.0, 170.15, 250.0):
                    M = dyn.generalized_mass_matrix(alpha, V, params, morph, perturbation)
                    np.testing.assert_allclose(M, M.T, rtol=0.0, atol=1e-12 * np.abs(M).max())
                    assert np.linalg.eigvalsh(M).min() > 0.0, (lam, xi, alpha, V, mass)


def test_mass_matrix_is_eq12(params):
    morph = MorphingState.frozen(0.6, 0.5)
    alpha, V = 0.1, 160.0
    E = dyn.mass_matrix(alpha, V, params, morph)
    m_t = params.mass_total_kg
    assert E[0, 0] == pytest.approx(m_t)
    assert E[1, 1] == pytest.approx(m_t * V)
    assert E[0, 1] == E[1, 0] == 0.0
    # Row 2 is divided by V: E[2, 1] = V E[1, 2].
    assert E[2, 1] == pytest.approx(V * E[1, 2])
    assert E[0, 2] == pytest.approx(E[2, 0])
    np.testing.assert_array_equal(E[3:, 3:], np.eye(2))


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(Perturbation)])
@pytest.mark.parametrize("value", [-1.0, -1.5, math.nan, math.inf])
def test_perturbation_rejects_bad_values(name, value):
    with pytest.raises(
        ValueError, match=rf"Delta {name} = {value!r} must be a finite fraction > -1"
    ):
        Perturbation(**{name: value})


def test_perturbation_accepts_values_above_minus_one():
    assert Perturbation(CL=-0.99, CD=0.5, CM=-0.5, Q=0.25, mass=-0.05).CL == -0.99


@pytest.mark.parametrize("index", range(5), ids=dyn.STATE_NAMES)
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_state_raises(params, index, bad):
    state = STATE.copy()
    state[index] = bad
    with np.errstate(invalid="ignore", over="ignore"), pytest.raises(ValueError):
        dyn.state_derivative(state, ELEVATOR, THROTTLE, params, MOVING)


@pytest.mark.parametrize("controls", [(math.nan, THROTTLE), (ELEVATOR, math.inf)])
def test_non_finite_control_raises(params, controls):
    with (
        np.errstate(invalid="ignore", over="ignore"),
        pytest.raises(ValueError, match="non-finite"),
    ):
        dyn.state_derivative(STATE, *controls, params, MOVING)


@pytest.mark.parametrize(
    ("lam", "xi", "name"),
    [(-0.01, 0.4, "sweep ratio"), (1.01, 0.4, "sweep ratio"), (0.5, -0.01, "span ratio"),
     (0.5, 0.81, "span ratio"), (math.nan, 0.4, "sweep ratio"), (0.5, math.inf, "span ratio")],
)  # fmt: skip
def test_shape_outside_envelope_rejected(params, lam, xi, name):
    with pytest.raises(ValueError, match=f"{name} .* outside the envelope"):
        check_shape(lam, xi)
    # The integrator, the public entry point that steps the dynamics, checks the shape.
    with pytest.raises(ValueError, match=f"{name} .* outside the envelope"):
        rk4_step(params, STATE, 0.01, ELEVATOR, THROTTLE, MorphingState.frozen(lam, xi))


@pytest.mark.parametrize("form", ["derived", "printed"])
@pytest.mark.parametrize("index", range(5), ids=dyn.STATE_NAMES)
def test_complex_step_equals_central_difference(params, form, index):
    def f(x):
        return dyn.state_derivative(x, ELEVATOR, THROTTLE, params, MOVING, form=form)

    step = 1e-30
    x = STATE.astype(complex)
    x[index] += 1j * step
    complex_step = np.imag(f(x)) / step
    h = 1e-6 * max(abs(STATE[index]), 1.0)
    e = np.zeros(5)
    e[index] = h
    central = (f(STATE + e) - f(STATE - e)) / (2.0 * h)
    scale = max(np.abs(complex_step).max(), 1e-12)
    np.testing.assert_allclose(complex_step, central, rtol=1e-6, atol=1e-7 * scale)


def test_morphing_terms_vanish_for_a_frozen_shape(params):
    bodies = dyn.mass_properties(params, MorphingState.frozen(0.4, 0.3), dyn.NOMINAL)
    assert dyn.morphing_terms(0.1, 0.2, bodies, params, MorphingState.frozen(0.4, 0.3)) == (
        0.0, 0.0, 0.0)  # fmt: skip


def test_morphing_forms_differ_only_when_morphing(params):
    frozen = MorphingState.frozen(0.4, 0.3)
    derived = dyn.state_derivative(STATE, ELEVATOR, THROTTLE, params, frozen, form="derived")
    printed = dyn.state_derivative(STATE, ELEVATOR, THROTTLE, params, frozen, form="printed")
    np.testing.assert_array_equal(derived, printed)
    derived = dyn.state_derivative(STATE, ELEVATOR, THROTTLE, params, MOVING, form="derived")
    printed = dyn.state_derivative(STATE, ELEVATOR, THROTTLE, params, MOVING, form="printed")
    assert not np.allclose(derived, printed, rtol=1e-9, atol=0.0)
    with pytest.raises(ValueError, match="form 'kane'"):
        dyn.state_derivative(STATE, ELEVATOR, THROTTLE, params, MOVING, form="kane")


def _loads(params, perturbation):
    loads = dyn.aero_loads(*STATE[[0, 1, 4]], ELEVATOR, THROTTLE, params, MOVING, perturbation)
    return np.array([loads.thrust, loads.drag, loads.lift, loads.moment, loads.dynamic_pressure])


@pytest.mark.parametrize(
    ("field", "factors"),
    [
        # Scale of (thrust, drag, lift, moment, Q) for a +10 % perturbation.
        ("CL", (1.0, 1.0, 1.1, 1.0, 1.0)),
        ("CD", (1.0, 1.1, 1.0, 1.0, 1.0)),
        ("CM", (1.0, 1.0, 1.0, 1.1, 1.0)),
        ("Q", (1.0, 1.1, 1.1, 1.1, 1.1)),
        ("mass", (1.0, 1.0, 1.0, 1.0, 1.0)),
    ],
)
def test_perturbations_scale_the_loads(params, field, factors):
    nominal = _loads(params, dyn.NOMINAL)
    perturbed = _loads(params, Perturbation(**{field: 0.1}))
    np.testing.assert_allclose(perturbed / nominal, factors, rtol=1e-13)


def test_mass_perturbation_scales_the_mass_matrix(params):
    E0 = dyn.mass_matrix(0.05, 170.0, params, MOVING)
    E1 = dyn.mass_matrix(0.05, 170.0, params, MOVING, Perturbation(mass=0.05))
    # Every mass and inertia scales by 1.05; the kinematic rows 4-5 do not.
    np.testing.assert_allclose(E1[:3, :3], 1.05 * E0[:3, :3], rtol=1e-13)
    np.testing.assert_array_equal(E1[3:, 3:], E0[3:, 3:])


def test_kinematic_rows(params):
    xdot = dyn.state_derivative(STATE, ELEVATOR, THROTTLE, params, MOVING)
    V, alpha, q, theta, _ = STATE
    assert xdot[3] == q
    assert xdot[4] == pytest.approx(V * math.sin(theta - alpha), rel=1e-14)


@pytest.mark.parametrize("speed", [0.0, -50.0])
def test_non_positive_airspeed_is_rejected(params, speed):
    state = np.array([speed, 0.0, 0.0, 0.0, 9144.0])
    with pytest.raises(ValueError, match=r"airspeed V = .* must be > 0"):
        dyn.state_derivative(state, 0.0, 15.0, params, dyn.MorphingState.frozen(0.0, 0.8))


def test_perturbation_accepts_numpy_scalars():
    assert dyn.Perturbation(CL=np.float32(0.1), mass=np.float64(-0.05)).CL == pytest.approx(0.1)
    with pytest.raises(ValueError, match=r"Delta Q = nan"):
        dyn.Perturbation(Q=np.float64("nan"))
