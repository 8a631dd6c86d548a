"""Level-flight trim: Table 3, convergence over the envelope, input checks and limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.aircraft.dynamics import Perturbation, state_derivative
from morphsim.aircraft.trim import H0_M, V0_MPS, TrimError, trim

# Shapes away from the curves where the trim map is singular (the lift and moment rows of the
# alpha/elevator balance become dependent near lambda ~ 0.6-0.7; see test_untrimmable_shape).
SHAPES = [(lam, xi) for lam in (0.0, 0.2, 0.4, 0.8, 0.9, 1.0) for xi in (0.0, 0.2, 0.4, 0.6, 0.8)]


def test_table3_first_column(params):
    point = trim(params, 0.0, 0.8)
    assert math.degrees(point.alpha_rad) == pytest.approx(-0.99, abs=0.1)
    assert math.degrees(point.elevator_rad) == pytest.approx(2.16, abs=0.3)
    assert point.throttle_pct == pytest.approx(16.75, abs=0.5)


def test_full_sweep_converges_within_limits(params):
    # Table 3's (1, 0) column cannot be matched (notes.md), but a trim must exist and be flyable.
    point = trim(params, 1.0, 0.0)
    assert point.converged
    assert point.residual < 1e-8
    assert params.elevator_min_deg <= math.degrees(point.elevator_rad) <= params.elevator_max_deg
    assert params.throttle_min_pct <= point.throttle_pct <= params.throttle_max_pct


@pytest.mark.parametrize("shape", SHAPES, ids=[f"{lam:g}-{xi:g}" for lam, xi in SHAPES])
def test_trim_is_steady_level_flight(params, shape):
    point = trim(params, *shape)
    assert point.residual < 1e-8
    assert point.theta_rad == point.alpha_rad
    x = point.state
    assert x[2] == 0.0  # q
    assert x[3] == x[1]  # theta = alpha: flight-path angle zero
    assert (x[0], x[4]) == (V0_MPS, H0_M)
    xdot = state_derivative(x, point.elevator_rad, point.throttle_pct, params, point.morphing)
    np.testing.assert_allclose(xdot, 0.0, atol=1e-8)


@pytest.mark.parametrize(
    ("V", "h"), [(100.0, 9144.0), (250.0, 9144.0), (170.15, 0.0), (170.15, 15000.0)]
)
def test_trim_at_other_flight_conditions(params, V, h):
    point = trim(params, 0.0, 0.8, V_mps=V, h_m=h)
    xdot = state_derivative(point.state, point.elevator_rad, point.throttle_pct, params,
                            point.morphing)  # fmt: skip
    np.testing.assert_allclose(xdot, 0.0, atol=1e-8)
    assert point.state[0] == V and point.state[4] == h


@pytest.mark.parametrize(
    ("lam", "xi", "match"),
    [(-0.1, 0.4, "sweep ratio"), (1.1, 0.4, "sweep ratio"), (0.5, -0.1, "span ratio"),
     (0.5, 0.9, "span ratio"), (math.nan, 0.4, "sweep ratio"), (0.5, math.nan, "span ratio")],
)  # fmt: skip
def test_shape_outside_envelope_raises(params, lam, xi, match):
    with pytest.raises(ValueError, match=f"{match} .* outside the envelope"):
        trim(params, lam, xi)


@pytest.mark.parametrize("V", [0.0, -170.0, math.nan, math.inf])
def test_bad_airspeed_raises(params, V):
    with pytest.raises(ValueError, match="airspeed V"):
        trim(params, 0.0, 0.0, V_mps=V)


@pytest.mark.parametrize("h", [-1000.0, 25000.0, math.nan])
def test_bad_altitude_raises(params, h):
    with pytest.raises(ValueError, match="altitude"):
        trim(params, 0.0, 0.0, h_m=h)


def test_throttle_above_limit_raises(params):
    with pytest.raises(TrimError, match=r"throttle 18\d %, outside \[0, 100\] %"):
        trim(params, 0.0, 0.8, perturbation=Perturbation(CD=10.0))
    # Without the limit check the same trim is returned.
    point = trim(params, 0.0, 0.8, perturbation=Perturbation(CD=10.0), check_limits=False)
    assert point.throttle_pct > 100.0


def test_throttle_below_limit_raises(params):
    # A reversed thrust coefficient makes level flight need negative throttle.
    reversed_thrust = params.replace(thrust_per_throttle_N=-params.thrust_per_throttle_N)
    with pytest.raises(TrimError, match=r"throttle -16.\d %, outside \[0, 100\] %"):
        trim(reversed_thrust, 0.0, 0.8)


def test_elevator_limit_raises(params):
    with pytest.raises(TrimError, match=r"elevator 2.2\d deg, outside \[-25, 1\] deg"):
        trim(params.replace(elevator_max_deg=1.0), 0.0, 0.8)


def test_untrimmable_shape(params):
    # Near the singular curve of the trim map the elevator needed leaves +/-25 deg.
    with pytest.raises(TrimError, match=r"elevator -35\.1 deg"):
        trim(params, 0.6, 0.6)


def test_drag_perturbation_scales_throttle(params):
    nominal = trim(params, 0.0, 0.8)
    perturbed = trim(params, 0.0, 0.8, perturbation=Perturbation(CD=0.1))
    # Thrust balances drag (plus a small T sin(alpha) share of the lift balance).
    assert perturbed.throttle_pct / nominal.throttle_pct == pytest.approx(1.1, rel=1e-3)
    assert perturbed.alpha_rad == pytest.approx(nominal.alpha_rad, abs=math.radians(0.01))


def test_summary_in_degrees(params):
    point = trim(params, 0.0, 0.8)
    summary = point.summary()
    assert summary["alpha_deg"] == pytest.approx(math.degrees(point.alpha_rad))
    assert summary["elevator_deg"] == pytest.approx(math.degrees(point.elevator_rad))
    assert summary["converged"] is True
