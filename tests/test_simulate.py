"""Fixed-step RK4 of the nonlinear model, exact LTI propagation and the open-loop comparison."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal
from scipy.linalg import expm

from morphsim.aircraft.dynamics import MorphingState
from morphsim.aircraft.linearize import linearize
from morphsim.aircraft.simulate import (
    linear_response,
    open_loop_check,
    rk4_step,
    simulate,
)
from morphsim.aircraft.trim import trim

DEG = math.pi / 180.0
BASE = (0.1, 0.2)


def _moving(t: float) -> MorphingState:
    """A smooth shape profile about BASE with consistent rates and accelerations."""
    w1, w2 = 2.0, 1.5
    return MorphingState(
        BASE[0] + 0.1 * (1.0 - math.cos(w1 * t)),
        BASE[1] + 0.2 * math.sin(w2 * t),
        0.1 * w1 * math.sin(w1 * t),
        0.2 * w2 * math.cos(w2 * t),
        0.1 * w1**2 * math.cos(w1 * t),
        -0.2 * w2**2 * math.sin(w2 * t),
    )


@pytest.fixture(scope="module")
def base_trim(params):
    return trim(params, *BASE)


@pytest.mark.parametrize("moving", [False, True], ids=["frozen", "morphing"])
def test_rk4_converges_at_fourth_order(params, base_trim, moving):
    # Time-varying throttle and (optionally) shape: a stage evaluated at the wrong time would
    # drop the order to 1 or 2.
    x0 = base_trim.state + np.array([2.0, 1.0 * DEG, 0.02, 0.0, 5.0])
    morphing = _moving if moving else base_trim.morphing

    def throttle(t):
        return base_trim.throttle_pct + 5.0 * math.sin(t)

    runs = []
    for dt in (0.02, 0.01, 0.005):
        result = simulate(params, x0, 1.0, dt, base_trim.elevator_rad, throttle, morphing)
        runs.append(result.states[:: round(0.02 / dt), :4])  # common 0.02 s samples; V..theta
    # Successive differences of a p-th order method shrink by 2^p per halving of dt.
    d1 = np.abs(runs[0] - runs[1]).max(axis=0)
    d2 = np.abs(runs[1] - runs[2]).max(axis=0)
    np.testing.assert_allclose(d1 / d2, 16.0, rtol=0.12)


def test_rk4_step_local_error_is_fifth_order(params, base_trim):
    x0 = base_trim.state + np.array([2.0, 1.0 * DEG, 0.02, 0.0, 5.0])
    args = (base_trim.elevator_rad, base_trim.throttle_pct, base_trim.morphing)

    def two_halves(dt):
        return rk4_step(params, rk4_step(params, x0, dt / 2, *args), dt / 2, *args)

    # One step against two half steps: the difference is ~(1 - 2^-4) C dt^5.
    errors = [np.abs(rk4_step(params, x0, dt, *args) - two_halves(dt))[:4] for dt in (0.02, 0.01)]
    np.testing.assert_allclose(errors[0] / errors[1], 32.0, rtol=0.1)


def test_rk4_step_matches_simulate(params, base_trim):
    x0 = base_trim.state + np.array([1.0, 0.5 * DEG, 0.0, 0.0, 0.0])
    args = (base_trim.elevator_rad, base_trim.throttle_pct, base_trim.morphing)
    x = x0
    for _ in range(5):
        x = rk4_step(params, x, 0.01, *args)
    result = simulate(params, x0, 0.05, 0.01, *args)
    np.testing.assert_allclose(result.states[-1], x, rtol=1e-15, atol=1e-12)


@pytest.mark.parametrize("shape", [(0.0, 0.0), (0.0, 0.8), (1.0, 0.0)], ids=str)
def test_trim_is_an_equilibrium(params, shape):
    point = trim(params, *shape)
    result = simulate(params, point.state, 10.0, 0.01, point.elevator_rad, point.throttle_pct,
                      point.morphing)  # fmt: skip
    assert result.times.shape == (1001,) and result.states.shape == (1001, 5)
    assert result.times[-1] == 10.0
    drift = np.abs(result.states - point.state).max()
    assert drift < 1e-9


def test_signals_accept_callables(params, base_trim):
    p = base_trim
    constant = simulate(params, p.state, 1.0, 0.01, p.elevator_rad, p.throttle_pct, p.morphing)
    callables = simulate(params, p.state, 1.0, 0.01, lambda t: p.elevator_rad,
                         lambda t: p.throttle_pct, lambda t: p.morphing)  # fmt: skip
    np.testing.assert_array_equal(constant.states, callables.states)
    # A pulse on the elevator moves the aircraft.
    pulse = simulate(params, p.state, 1.0, 0.01, lambda t: p.elevator_rad + DEG * (t < 0.2),
                     p.throttle_pct, p.morphing)  # fmt: skip
    assert np.abs(pulse.states[-1, 1] - p.alpha_rad) > 1e-3 * DEG


def test_time_grid_shortens_the_last_step(params, base_trim):
    p = base_trim
    result = simulate(params, p.state, 0.105, 0.01, p.elevator_rad, p.throttle_pct, p.morphing)
    assert result.times.size == 12
    assert result.times[-1] == pytest.approx(0.105, abs=1e-15)
    assert result.times[-1] - result.times[-2] == pytest.approx(0.005)


@pytest.mark.parametrize(
    ("t_end", "dt", "match"),
    [
        (1.0, 0.0, r"dt_s = 0\.0 s must be a finite number in \(0, 1\] s"),
        (1.0, -0.01, r"dt_s = -0\.01 s"),
        (1.0, math.nan, r"dt_s = nan s"),
        (1.0, 2.0, r"dt_s = 2\.0 s must be a finite number in \(0, 1\] s"),
        (0.0, 0.01, r"t_end_s = 0\.0 s must be a finite number in \(0, inf\] s"),
        (-1.0, 0.01, r"t_end_s = -1\.0 s"),
        (math.inf, 0.01, r"t_end_s = inf s"),
    ],
)
def test_bad_times_raise(params, base_trim, t_end, dt, match):
    p = base_trim
    with pytest.raises(ValueError, match=match):
        simulate(params, p.state, t_end, dt, p.elevator_rad, p.throttle_pct, p.morphing)
    with pytest.raises(ValueError, match=match):
        linear_response(np.eye(2), np.ones((2, 1)), [1.0, 0.0], t_end, dt)


def test_bad_step_raises(params, base_trim):
    p = base_trim
    with pytest.raises(ValueError, match=r"dt = 0\.0 s must be a finite number in \(0, inf\] s"):
        rk4_step(params, p.state, np.int64(0), p.elevator_rad, p.throttle_pct, p.morphing)


@pytest.mark.parametrize(
    ("x0", "elevator", "throttle", "match"),
    [
        ([170.0, 0.0, 0.0, 0.0], 0.0, 10.0, "initial state"),
        ([170.0, math.nan, 0.0, 0.0, 9144.0], 0.0, 10.0, "initial state"),
        ([0.0, 0.0, 0.0, 0.0, 9144.0], 0.0, 10.0, r"initial airspeed V = 0\.0 m/s must be > 0"),
        ([170.0, 0.0, 0.0, 0.0, 9144.0], math.nan, 10.0, "elevator_rad = nan must be finite"),
        ([170.0, 0.0, 0.0, 0.0, 9144.0], 0.0, math.inf, "throttle_pct = inf must be finite"),
    ],
)
def test_bad_inputs_raise(params, x0, elevator, throttle, match):
    with pytest.raises(ValueError, match=match):
        simulate(params, x0, 1.0, 0.01, elevator, throttle, MorphingState.frozen(0.0, 0.0))


def test_shape_outside_envelope_raises(params, base_trim):
    p = base_trim
    with pytest.raises(ValueError, match=r"sweep ratio lambda = 1\.2"):
        simulate(params, p.state, 1.0, 0.01, p.elevator_rad, p.throttle_pct,
                 MorphingState.frozen(1.2, 0.0))  # fmt: skip
    # A profile that leaves the envelope at t = 0.5 s is caught at the step that samples it.
    with pytest.raises(ValueError, match=r"from t = 0\.5 s: span ratio xi = 0\.80\d* is outside"):
        simulate(params, p.state, 1.0, 0.01, p.elevator_rad, p.throttle_pct,
                 lambda t: MorphingState.frozen(0.0, 0.3 + t))  # fmt: skip
    with pytest.raises(TypeError, match="morphing must be"):
        simulate(params, p.state, 1.0, 0.01, p.elevator_rad, p.throttle_pct, (0.0, 0.0))


def test_leaving_the_atmosphere_raises_with_time(params, base_trim):
    p = base_trim
    x0 = p.state.copy()
    x0[4] = 19999.0
    x0[3] += 10 * DEG  # climbing at ~30 m/s
    with pytest.raises(ValueError, match=r"simulation failed .* t = 0\.0\d* s: altitude"):
        simulate(params, x0, 1.0, 0.01, p.elevator_rad, p.throttle_pct, p.morphing)


@pytest.fixture(scope="module")
def lti(params):
    model = linearize(params, 0.0, 0.8)
    return model.A[:5, :5], model.B[:5]


def test_linear_response_matches_scipy_signal(lti):
    A, B = lti
    x0 = np.array([1.0, 0.5 * DEG, 0.0, 0.0, 2.0])
    u = np.array([0.2 * DEG, 1.5])
    dt = 0.02
    result = linear_response(A, B, x0, 3.0, dt, u)
    Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(5), np.zeros((5, 2))), dt, method="zoh")
    x = x0
    expected = [x0]
    for _ in range(result.times.size - 1):
        x = Ad @ x + Bd @ u
        expected.append(x)
    np.testing.assert_allclose(result.states, np.array(expected), rtol=1e-9, atol=1e-12)
    # And against scipy's continuous-time simulation of the same step input.
    system = signal.StateSpace(A, B, np.eye(5), np.zeros((5, 2)))
    _, _, x_lsim = signal.lsim(system, np.tile(u, (result.times.size, 1)), result.times, X0=x0)
    np.testing.assert_allclose(result.states, x_lsim, rtol=1e-6, atol=1e-9)


def test_linear_response_free_motion_is_expm(lti):
    A, B = lti
    x0 = np.array([0.0, 1.0 * DEG, 0.0, 0.0, 0.0])
    result = linear_response(A, B, x0, 2.345, 0.01)  # shortened last step
    for k in (0, 100, 200, -1):
        expected = expm(A * result.times[k]) @ x0
        np.testing.assert_allclose(result.states[k], expected, rtol=1e-9, atol=1e-14)


def test_linear_response_rejects_bad_matrices():
    with pytest.raises(ValueError, match="square"):
        linear_response(np.ones((2, 3)), np.ones((2, 1)), [0.0, 0.0], 1.0, 0.1)
    with pytest.raises(ValueError, match="finite"):
        linear_response(np.full((2, 2), np.nan), np.ones((2, 1)), [0.0, 0.0], 1.0, 0.1)
    with pytest.raises(ValueError, match="initial state"):
        linear_response(np.eye(2), np.ones((2, 1)), [0.0, 0.0], 1.0, 0.1, u=[1.0, 2.0])


# Open loop, deviation dV = 1 m/s and dalpha = 0.5 deg, dt = 0.01 s. Bounds: max error per state
# as a fraction of the max deviation (rel), and absolute (V m/s, alpha deg, q deg/s, theta deg,
# h m).
# Measured when written: rel <= 0.012 at (0, 0), 0.016 at (0, 0.8), 0.038 at (0.5, 0.4) over 10 s;
# 0.050 at (0.9, 0) and 0.060 at (1, 0) over 1 s, where the short period diverges.
DEVIATION = np.array([1.0, 0.5 * DEG, 0.0, 0.0, 0.0])
OPEN_LOOP = [
    # shape, horizon s, rel bound, abs bounds
    ((0.0, 0.0), 10.0, 0.02, (0.002, 0.01, 0.05, 0.01, 0.1)),
    ((0.0, 0.8), 10.0, 0.025, (0.002, 0.01, 0.15, 0.01, 0.1)),
    ((0.5, 0.4), 10.0, 0.05, (0.002, 0.025, 0.4, 0.025, 0.1)),
    ((0.9, 0.0), 1.0, 0.07, (0.002, 0.06, 0.4, 0.06, 0.05)),
    ((1.0, 0.0), 1.0, 0.08, (0.002, 0.09, 0.5, 0.09, 0.05)),
]
SCALE = np.array([1.0, 1.0 / DEG, 1.0 / DEG, 1.0 / DEG, 1.0])


@pytest.mark.parametrize(
    ("shape", "horizon", "rel", "absolute"), OPEN_LOOP, ids=[str(c[0]) for c in OPEN_LOOP]
)
def test_open_loop_linear_and_nonlinear_coincide(params, shape, horizon, rel, absolute):
    check = open_loop_check(params, *shape, DEVIATION, horizon)
    assert check.times[-1] == horizon
    np.testing.assert_allclose(check.nonlinear[0], DEVIATION, atol=1e-12)
    np.testing.assert_allclose(check.linear[0], DEVIATION, atol=1e-12)
    assert np.all(check.relative_error < rel), check.relative_error
    assert np.all(check.max_abs_error * SCALE < absolute), check.max_abs_error * SCALE


def test_open_loop_unstable_at_high_sweep(params):
    # C_L_alpha < 0 at (1, 0): the short period diverges, doubling the alpha deviation in ~1 s,
    # which is why the comparison there uses a short horizon.
    check = open_loop_check(params, 1.0, 0.0, DEVIATION, 1.0)
    assert check.max_abs_deviation[1] > 1.8 * DEVIATION[1]
    stable = open_loop_check(params, 0.0, 0.0, DEVIATION, 1.0)
    assert stable.max_abs_deviation[1] == pytest.approx(DEVIATION[1], rel=1e-6)


@pytest.mark.parametrize("shape", [(0.0, 0.8), (1.0, 0.0)], ids=str)
def test_open_loop_error_is_second_order_in_the_deviation(params, shape):
    # The linearization error of a consistent Jacobian is quadratic in the amplitude.
    big = open_loop_check(params, *shape, DEVIATION, 1.0)
    small = open_loop_check(params, *shape, 0.5 * DEVIATION, 1.0)
    np.testing.assert_allclose(big.max_abs_error[:4] / small.max_abs_error[:4], 4.0, rtol=0.1)


def test_rk4_step_is_complex_step_safe(params, base_trim):
    p = base_trim
    args = (p.elevator_rad, p.throttle_pct, p.morphing)
    x0 = p.state + np.array([1.0, 0.5 * DEG, 0.0, 0.0, 0.0])
    step = 1e-30
    xc = x0.astype(complex)
    xc[1] += 1j * step
    sensitivity = np.imag(rk4_step(params, xc, 0.01, *args)) / step
    h = 1e-5  # rounding of h ~ 9144 m limits the central difference
    e = np.array([0.0, h, 0.0, 0.0, 0.0])
    central = (rk4_step(params, x0 + e, 0.01, *args) - rk4_step(params, x0 - e, 0.01, *args)) / (
        2 * h
    )
    np.testing.assert_allclose(sensitivity, central, rtol=1e-6, atol=1e-8)
    assert rk4_step(params, list(x0), 0.01, *args).dtype == float
