"""AircraftStepper: the aircraft FMU's integrator, against the RK4 kernel it wraps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.aircraft.dynamics import MorphingState
from morphsim.aircraft.parameters import load_parameters
from morphsim.aircraft.stepper import AircraftStepper, extrapolate, rk4_held
from morphsim.errors import InputError
from morphsim.numerics import FLOAT

MORPH = MorphingState(0.3, 0.2, 0.05, -0.02, 0.01, 0.0)  # moving: the terms change each step


@pytest.fixture(scope="module")
def trimmed():
    params = load_parameters()
    _, point = AircraftStepper.trimmed(params, 0.3, 0.2)
    return params, point


def _stepper(trimmed, **kwargs) -> AircraftStepper:
    params, point = trimmed
    return AircraftStepper(params, point.state, **kwargs)


def _controls(trimmed) -> tuple[float, float]:
    return trimmed[1].elevator_rad, trimmed[1].throttle_pct


def test_a_step_is_the_kernels_step_bit_for_bit_with_one_or_several_substeps(trimmed):
    e, T = _controls(trimmed)
    s = _stepper(trimmed)
    x = s.state_values()
    assert s.advance(0.002, e, T, MORPH) == rk4_held(FLOAT, s.terms(MORPH), x, 0.002, e, T)
    # 5 ms at most 2 ms a substep: 3 substeps, the shape extrapolated for the 2nd and 3rd.
    s = _stepper(trimmed)
    y = s.state_values()
    for k in range(3):
        m = MORPH if k == 0 else extrapolate(MORPH, k * (0.005 / 3))
        y = rk4_held(FLOAT, s.terms(m), y, 0.005 / 3, e, T)
    assert s.advance(0.005, e, T, MORPH) == y
    assert s.time_s == 0.005
    np.testing.assert_array_equal(s.state, y)


def test_a_new_step_size_is_split_again(trimmed):
    e, T = _controls(trimmed)
    a, b = _stepper(trimmed), _stepper(trimmed)
    a.advance(0.002, e, T, MORPH)
    a.advance(0.004, e, T, MORPH)  # two substeps of 2 ms
    b.advance(0.002, e, T, MORPH)
    b.advance(0.002, e, T, MORPH)
    b.advance(0.002, e, T, extrapolate(MORPH, 0.002))
    assert a.state_values() == b.state_values() and a.time_s == b.time_s


@pytest.mark.parametrize("h", [0.0, -0.002, math.nan, math.inf])
def test_a_bad_step_size_is_refused_and_a_good_one_still_works(trimmed, h):
    e, T = _controls(trimmed)
    s = _stepper(trimmed)
    with pytest.raises(InputError, match=r"communication step h = .* s must be a finite number"):
        s.advance(h, e, T, MORPH)
    assert s.time_s == 0.0
    s.advance(0.002, e, T, MORPH)
    assert s.time_s == 0.002


def test_a_failed_step_leaves_the_stepper_where_it_was(trimmed):
    e, T = _controls(trimmed)
    s = _stepper(trimmed)
    s.advance(0.002, e, T, MORPH)
    before, t = s.state_values(), s.time_s
    outside = MORPH._replace(sweep_ratio=1.5)
    with pytest.raises(InputError, match=r"sweep ratio lambda = 1\.5 is outside the envelope"):
        s.advance(0.002, e, T, outside)
    with pytest.raises(InputError, match=r"elevator = .* deg is outside"):
        s.advance(0.002, 1.0, T, MORPH)
    assert s.state_values() is before and s.time_s == t


def test_the_state_is_read_only_and_checked_when_set(trimmed):
    s = _stepper(trimmed)
    e, T = _controls(trimmed)
    s.advance(0.002, e, T, MORPH)
    with pytest.raises(ValueError, match="read-only"):
        s.state[0] = 1.0
    s.state = [200.0, 0.05, 0.0, 0.05, 3000.0]
    assert s.state_values() == [200.0, 0.05, 0.0, 0.05, 3000.0]
    assert s.state.tolist() == s.state_values()
    with pytest.raises(InputError, match=r"must be 5 finite numbers"):
        s.state = [200.0, math.nan, 0.0, 0.05, 3000.0]
    with pytest.raises(InputError, match=r"max_substep_s = 0.0 s must be in \(0, 0.1\] s"):
        _stepper(trimmed, max_substep_s=0.0)
