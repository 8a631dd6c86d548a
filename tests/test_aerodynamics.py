"""Eq. (17) polynomials against the paper's constants and hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from morphsim.aircraft import aerodynamics as aero

FIELDS = ("CD_0", "CD_alpha", "CL_0", "CL_alpha", "CL_elevator", "CM_0", "CM_alpha", "CM_elevator")

# Constant terms of eq. (17) as printed.
AT_ORIGIN = (0.0257, 0.0014, 0.1417, 0.0979, 0.0038, 0.0357, -0.0293, -0.0142)
# (1, 0): sums of the pure-lambda terms, by hand.
AT_FULL_SWEEP = (
    0.0257 - 0.0036,
    0.0014 - 0.0008,
    0.1417 + 0.0209 - 0.1527 + 0.0565,
    0.0979 - 0.0148 - 0.0632 - 0.1925 + 0.0992,  # -0.0734
    0.0038,
    0.0357 - 0.1026 + 0.0674,
    -0.0293 - 0.0245 - 0.0758 + 0.2344 - 0.1849 + 0.0401,  # -0.0400
    -0.0142 + 0.0032,
)
# (0, 0.8): the pure-xi terms with xi = 0.8, by hand.
AT_FULL_SPAN = (
    0.0257 - 0.0069 * 0.8,
    0.0014 - 0.0002 * 0.8,
    0.1417 + 0.0642 * 0.8 - 0.0291 * 0.64,
    0.0979 + 0.0051 * 0.8,
    0.0038 - 0.0027 * 0.8 + 0.0012 * 0.64,
    0.0357 - 0.0912 * 0.8 + 0.0702 * 0.64 - 0.0264 * 0.512,
    -0.0293 - 0.0024 * 0.8 + 0.0083 * 0.64,
    -0.0142 + 0.0083 * 0.8 - 0.0028 * 0.64,
)


@pytest.mark.parametrize(
    ("shape", "expected"),
    [((0.0, 0.0), AT_ORIGIN), ((1.0, 0.0), AT_FULL_SWEEP), ((0.0, 0.8), AT_FULL_SPAN)],
    ids=["origin", "full-sweep", "full-span"],
)
@pytest.mark.parametrize("index", range(len(FIELDS)), ids=FIELDS)
def test_coefficient_values(shape, expected, index):
    d = aero.derivatives(*shape)
    assert getattr(d, FIELDS[index]) == pytest.approx(expected[index], rel=1e-12, abs=1e-15)


def test_lift_slope_at_full_sweep():
    assert aero.derivatives(1.0, 0.0).CL_alpha == pytest.approx(-0.0734, abs=1e-12)


@pytest.mark.parametrize(
    ("shape", "alpha_deg", "elevator_deg", "cm"),
    [
        # Table 3, first column: trimmed C_M ~ 0 only with the angles in degrees (notes.md).
        ((0.0, 0.8), -0.99, 2.16, -0.0004),
        # Table 3, second column: C_M = +0.0741, the inconsistency of notes.md.
        ((1.0, 0.0), -1.29, -2.00, 0.0741),
    ],
)
def test_moment_at_table3_trims(shape, alpha_deg, elevator_deg, cm):
    _, _, value = aero.coefficients(aero.derivatives(*shape), alpha_deg, elevator_deg)
    assert value == pytest.approx(cm, abs=5e-5)


def test_coefficients_are_affine_in_the_angles():
    d = aero.derivatives(0.3, 0.5)
    cd, cl, cm = aero.coefficients(d, 2.0, -3.0)
    assert cd == pytest.approx(d.CD_0 + 2.0 * d.CD_alpha)
    assert cl == pytest.approx(d.CL_0 + 2.0 * d.CL_alpha - 3.0 * d.CL_elevator)
    assert cm == pytest.approx(d.CM_0 + 2.0 * d.CM_alpha - 3.0 * d.CM_elevator)


@pytest.mark.parametrize(
    "poly",
    [
        aero.CD_0,
        aero.CD_ALPHA,
        aero.CL_0,
        aero.CL_ALPHA,
        aero.CL_ELEVATOR,
        aero.CM_0,
        aero.CM_ALPHA,
        aero.CM_ELEVATOR,
    ],
    ids=FIELDS,
)
def test_array_evaluation_matches_scalars(poly):
    lam, xi = np.meshgrid(np.linspace(0.0, 1.0, 7), np.linspace(0.0, 0.8, 5))
    values = aero.evaluate(poly, lam, xi)
    assert values.shape == lam.shape
    expected = [
        aero.evaluate(poly, float(a), float(b)) for a, b in zip(lam.flat, xi.flat, strict=True)
    ]
    np.testing.assert_allclose(values.ravel(), expected, rtol=1e-14, atol=1e-17)


def test_array_coefficients():
    alpha = np.linspace(-5.0, 5.0, 11)
    cd, cl, cm = aero.coefficients(aero.derivatives(0.5, 0.4), alpha, 1.0)
    assert cd.shape == cl.shape == cm.shape == alpha.shape
    assert np.all(np.diff(cl) > 0.0)  # C_L_alpha(0.5, 0.4) > 0


def test_lift_slope_sign_change_with_sweep():
    # notes.md: C_L_alpha < 0 above lambda ~ 0.75 at xi = 0, so the short period is unstable there.
    high = aero.evaluate(aero.CL_ALPHA, np.linspace(0.8, 1.0, 21), 0.0)
    low = aero.evaluate(aero.CL_ALPHA, np.linspace(0.0, 0.7, 29), 0.0)
    assert np.all(high < 0.0)
    assert np.all(low > 0.0)


def test_degrees_is_complex_step_safe():
    assert aero.degrees(np.pi) == pytest.approx(180.0)
    step = 1e-30
    assert np.imag(aero.degrees(0.1 + 1j * step)) / step == pytest.approx(180.0 / np.pi)
