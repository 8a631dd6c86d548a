"""Polynomial fit, LFR construction, reduction, normalization and well-posedness
(morphsim.design.polyfit, .lfr, .wellposed)."""

from __future__ import annotations

import numpy as np
import pytest

from morphsim.design.lfr import (
    LFR,
    lfr_from_polynomial,
    lfr_product,
    lfr_sum,
    normalize_lfr,
    reduce_lfr,
)
from morphsim.design.polyfit import (
    PolynomialFit,
    fit_errors,
    fit_polynomial,
    fit_polynomial_per_entry,
    monomial_exponents,
)
from morphsim.design.wellposed import well_posedness

LOW, HIGH = np.array([0.0, 0.5]), np.array([1.0, 1.5])
BOX = np.c_[LOW, HIGH]


def _relative_errors(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    return np.linalg.norm(values - reference, axis=(1, 2)) / np.linalg.norm(reference, axis=(1, 2))


def _uniform(rng: np.random.Generator, n: int, low=LOW, high=HIGH) -> np.ndarray:
    return low + (high - low) * rng.uniform(size=(n, len(low)))


@pytest.fixture(scope="module")
def poly():
    """A 7x9 polynomial of degrees (3, 2) in raw monomials, with structural entries."""
    rng = np.random.default_rng(1)
    monomials = monomial_exponents((3, 2), 2)
    coef = rng.standard_normal((len(monomials), 7, 9))
    coef[:, 0, :] = 0.0
    coef[0, 0, 2] = 1.0  # kinematic row [0 0 1 0 ...]
    coef[1:, 5, :] = 0.0  # constant row
    coef[1:, :, 8] = 0.0  # constant column
    coef[1:, 3, 4] = 0.0
    coef[0, 3, 4] = -9.81

    def truth(p: np.ndarray) -> np.ndarray:
        basis = np.prod(p[:, None, :] ** monomials[None], axis=2)
        return np.einsum("nm,mij->nij", basis, coef)

    points = _uniform(rng, 40)
    fit = fit_polynomial(points, truth(points), (3, 2), parameter_names=("lam", "xi"))
    test_points = _uniform(rng, 500)
    return {"truth": truth, "fit": fit, "test": test_points, "ref": truth(test_points)}


@pytest.fixture(scope="module")
def lfrs(poly):
    return {m: lfr_from_polynomial(poly["fit"], m) for m in ("naive", "horner")}


# 1. exact LFR of a known polynomial matrix -------------------------------------------------


@pytest.mark.parametrize("method", ["naive", "horner"])
def test_lfr_of_polynomial_is_exact(poly, lfrs, method):
    lfr = lfrs[method]
    assert lfr.shape == (7, 9)
    assert lfr.parameter_names == ("lam", "xi")
    values = lfr.evaluate(poly["test"])
    assert _relative_errors(values, poly["ref"]).max() < 1e-12
    # Structural rows/columns stay exact (zero rows of the factors are kept exactly zero).
    for index in [(slice(None), 0, slice(None)), (slice(None), 5, slice(None))]:
        assert np.array_equal(values[index], poly["ref"][index])
    assert np.array_equal(values[:, :, 8], poly["ref"][:, :, 8])
    # Single point and vectorized evaluation agree.
    np.testing.assert_allclose(lfr.evaluate(poly["test"][3]), values[3], rtol=0, atol=1e-13)


def test_horner_is_smaller_than_naive(lfrs):
    naive, horner = lfrs["naive"].block_sizes, lfrs["horner"].block_sizes
    # Naive: sum over monomials of a_k * rank(C_m), rank 5 for the 5 non-constant rows.
    assert naive == (5 * 3 * (0 + 1 + 2 + 3), 5 * 4 * (0 + 1 + 2))
    assert all(h <= n for h, n in zip(horner, naive, strict=True))
    assert sum(horner) < sum(naive)


def test_three_parameters_total_degree_is_exact():
    rng = np.random.default_rng(5)
    monomials = monomial_exponents(2, 3)
    assert len(monomials) == 10
    coef = rng.standard_normal((len(monomials), 3, 4))
    fit = PolynomialFit(monomials, coef, center=[1.0, -2.0, 0.5], scale=[0.5, 2.0, 1.0])
    points = rng.uniform(-1.0, 2.0, size=(50, 3))
    for method in ("naive", "horner"):
        lfr = lfr_from_polynomial(fit, method)
        assert _relative_errors(lfr.evaluate(points), fit.evaluate(points)).max() < 1e-12


# 2. reduction ----------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["naive", "horner"])
def test_reduce_keeps_values_and_never_grows(poly, lfrs, method):
    lfr = lfrs[method]
    reduced = reduce_lfr(lfr)
    assert all(r <= n for r, n in zip(reduced.block_sizes, lfr.block_sizes, strict=True))
    assert _relative_errors(reduced.evaluate(poly["test"]), poly["ref"]).max() < 1e-12
    # Reducing again changes nothing.
    assert reduce_lfr(reduced).block_sizes == reduced.block_sizes


def test_reduce_removes_parallel_duplicate(poly, lfrs):
    horner = lfrs["horner"]
    doubled = lfr_sum(horner, horner)
    assert doubled.block_sizes == tuple(2 * n for n in horner.block_sizes)
    reduced = reduce_lfr(doubled)
    assert sum(reduced.block_sizes) <= sum(horner.block_sizes)
    assert _relative_errors(reduced.evaluate(poly["test"]), 2 * poly["ref"]).max() < 1e-12


def test_reduce_removes_unobservable_and_uncontrollable_blocks():
    rng = np.random.default_rng(3)
    base = LFR(
        rng.standard_normal((3, 2)),
        rng.standard_normal((3, 2)),
        rng.standard_normal((2, 2)),
        np.zeros((2, 2)),
        (1, 1),
    )
    # Block 1 gets an extra coordinate that never reaches the output (zero column of M12),
    # block 0 one that no input reaches (zero row of M21, fed only by itself).
    seen = rng.standard_normal((3, 1))  # the uncontrollable coordinate is observable
    m12 = np.hstack([base.M12[:, :1], seen, base.M12[:, 1:], np.zeros((3, 1))])
    m21 = np.vstack([base.M21[:1], np.zeros((1, 2)), base.M21[1:], rng.standard_normal((1, 2))])
    m22 = np.zeros((4, 4))
    m22[1, 1] = 0.3  # uncontrollable self-loop in block 0
    m22[3, 2] = 0.7  # unobservable coordinate fed by block 1
    padded = LFR(base.M11, m12, m21, m22, (2, 2))
    points = rng.uniform(-1.0, 1.0, size=(50, 2))
    np.testing.assert_allclose(padded.evaluate(points), base.evaluate(points), atol=1e-14)
    reduced = reduce_lfr(padded)
    assert reduced.block_sizes == (1, 1)
    np.testing.assert_allclose(reduced.evaluate(points), base.evaluate(points), atol=1e-13)


def test_reduce_affine_gives_coefficient_ranks():
    """Morton's minimal sizes for ``M0 + p1 M1 + p2 M2``: ``(rank M1, rank M2)``."""
    rng = np.random.default_rng(4)
    m0 = rng.standard_normal((7, 9))
    m1 = rng.standard_normal((7, 3)) @ rng.standard_normal((3, 9))
    m2 = rng.standard_normal((7, 2)) @ rng.standard_normal((2, 9))
    # Full-size realization: p1 through I_7 (not controllable-minimal), p2 through I_9.
    full = LFR(
        m0, np.hstack([np.eye(7), m2]), np.vstack([m1, np.eye(9)]), np.zeros((16, 16)), (7, 9)
    )
    points = rng.uniform(-2.0, 2.0, size=(200, 2))
    reference = m0 + points[:, :1, None] * m1 + points[:, 1:, None] * m2
    reduced = reduce_lfr(full)
    assert reduced.block_sizes == (3, 2)
    assert _relative_errors(reduced.evaluate(points), reference).max() < 1e-12
    # The Horner realization of the fitted affine matrix is already minimal.
    fit = fit_polynomial(points, reference, 1)
    horner = lfr_from_polynomial(fit)
    assert horner.block_sizes == (3, 2)
    assert reduce_lfr(horner).block_sizes == (3, 2)


def test_horner_nesting_order_is_chosen_by_size():
    """``P = p2 (A + p1 B)`` with range(A) = range(B) of rank 2: nest ``p2`` outermost."""
    rng = np.random.default_rng(12)
    u = rng.standard_normal((7, 2))
    a, b = u @ rng.standard_normal((2, 9)), u @ rng.standard_normal((2, 9))
    monomials = np.array([[0, 1], [1, 1]])
    fit = PolynomialFit(monomials, np.stack([a, b]))
    points = rng.uniform(-1.0, 1.0, size=(50, 2))
    reference = points[:, 1, None, None] * (a + points[:, 0, None, None] * b)
    best = lfr_from_polynomial(fit)
    p1_first = lfr_from_polynomial(fit, order=(0, 1))
    assert best.block_sizes == (2, 2)
    assert p1_first.block_sizes == (2, 4)
    for lfr in (best, p1_first, reduce_lfr(p1_first)):
        assert _relative_errors(lfr.evaluate(points), reference).max() < 1e-12
    # The Kalman-type reduction cannot re-nest: p1 p2 B and p2 p1 B are different signal flows
    # (it is minimal only for non-commuting parameters), so the nesting order matters.
    assert reduce_lfr(p1_first).block_sizes == (2, 4)


def test_lfr_product_evaluates_to_matrix_product(poly, lfrs):
    horner = lfrs["horner"]
    rng = np.random.default_rng(6)
    right = LFR(
        np.zeros((9, 2)),
        rng.standard_normal((9, 1)),
        rng.standard_normal((1, 2)),
        np.zeros((1, 1)),
        (0, 1),
        ("lam", "xi"),
    )
    product = lfr_product(horner, right)
    points = poly["test"][:20]
    np.testing.assert_allclose(
        product.evaluate(points), horner.evaluate(points) @ right.evaluate(points), atol=1e-12
    )


# 3. normalization ------------------------------------------------------------------------


def _random_lfr(rng: np.random.Generator, sizes=(3, 2)) -> LFR:
    n = sum(sizes)
    # Generic (not nilpotent) M22, small enough for the box used below.
    return LFR(
        rng.standard_normal((4, 5)),
        rng.standard_normal((4, n)),
        rng.standard_normal((n, 5)),
        0.2 * rng.standard_normal((n, n)),
        sizes,
    )


def test_normalize_matches_original():
    rng = np.random.default_rng(7)
    lfr = _random_lfr(rng)
    normalized = normalize_lfr(lfr, BOX)
    assert normalized.block_sizes == lfr.block_sizes
    delta = rng.uniform(-1.0, 1.0, size=(200, 2))
    p = 0.5 * (LOW + HIGH) + 0.5 * (HIGH - LOW) * delta
    np.testing.assert_allclose(normalized.evaluate(delta), lfr.evaluate(p), rtol=1e-12, atol=1e-12)


def test_normalize_polynomial_lfr(poly, lfrs):
    normalized = normalize_lfr(lfrs["horner"], BOX)
    delta = (poly["test"] - 0.5 * (LOW + HIGH)) / (0.5 * (HIGH - LOW))
    assert _relative_errors(normalized.evaluate(delta), poly["ref"]).max() < 1e-12


def test_normalize_rejects_singular_center():
    ill = LFR([[0.0]], [[1.0]], [[1.0]], [[2.0]], (1,))
    with pytest.raises(ValueError, match="singular"):
        normalize_lfr(ill, [[0.0, 1.0]])


# 4. well-posedness -----------------------------------------------------------------------


def test_well_posedness_polynomial_lfr_has_unit_det(lfrs):
    reduced = reduce_lfr(lfrs["horner"])
    result = well_posedness(reduced, BOX)
    assert result.is_constant_det
    assert result.well_posed
    assert abs(result.min_abs_det - 1.0) < 1e-10
    assert abs(result.lower_bound - 1.0) < 1e-10
    assert result.min_singular_value > 0
    assert result.interpolation_error < 1e-10


def test_well_posedness_flags_ill_posed():
    ill = LFR([[0.0]], [[1.0]], [[1.0]], [[2.0]], (1,))  # det = 1 - 2p, zero at p = 0.5
    result = well_posedness(ill, [[0.0, 1.0]])
    assert not result.well_posed
    assert not result.is_constant_det
    assert result.counterexample == pytest.approx([0.5], abs=1e-12)
    assert result.min_abs_det < 1e-12
    # The same LFR is provably well posed on [0, 0.4]: |det| >= 0.2 there.
    safe = well_posedness(ill, [[0.0, 0.4]])
    assert safe.well_posed and not safe.is_constant_det
    assert safe.lower_bound == pytest.approx(0.2, abs=1e-9)


def test_well_posedness_two_parameters_and_double_root():
    # det = 1 - 0.6 (p1 + p2) vanishes on p1 + p2 = 5/3 inside [0, 1]^2.
    m22 = np.full((2, 2), 0.6)
    ill = LFR(np.zeros((1, 1)), np.ones((1, 2)), np.ones((2, 1)), m22, (1, 1))
    result = well_posedness(ill, [[0.0, 1.0], [0.0, 1.0]])
    assert not result.well_posed
    assert result.counterexample.sum() == pytest.approx(5 / 3, abs=1e-9)
    safe = LFR(np.zeros((1, 1)), np.ones((1, 2)), np.ones((2, 1)), m22 / 2, (1, 1))
    assert well_posedness(safe, [[0.0, 1.0], [0.0, 1.0]]).well_posed
    # det = (1 - 2p)^2 touches zero without a sign change.
    double = LFR(np.zeros((1, 2)), np.ones((1, 2)), np.eye(2), 2 * np.eye(2), (2,))
    result = well_posedness(double, [[0.0, 1.0]])
    assert not result.well_posed
    assert result.counterexample == pytest.approx([0.5], abs=1e-4)


# 5. polynomial fit -----------------------------------------------------------------------


@pytest.mark.parametrize("degrees", [(2, 3), 3])
def test_fit_recovers_polynomial(degrees):
    rng = np.random.default_rng(8)
    monomials = monomial_exponents(degrees, 2)
    center, scale = 0.5 * (LOW + HIGH), 0.5 * (HIGH - LOW)
    true = PolynomialFit(monomials, rng.standard_normal((len(monomials), 3, 2)), center, scale)
    points = _uniform(rng, 3 * len(monomials))
    fit = fit_polynomial(points, true.evaluate(points), degrees, bounds=BOX)
    np.testing.assert_array_equal(fit.monomials, monomials)
    np.testing.assert_allclose(fit.coefficients, true.coefficients, rtol=0, atol=1e-12)
    test = _uniform(rng, 100)
    errors = fit_errors(fit, test, true.evaluate(test))
    assert errors.max < 1e-12 and errors.mean <= errors.max
    # The expansion in raw monomials is the same polynomial.
    raw_monomials, raw_coef = fit.coefficients_in_parameters()
    raw = PolynomialFit(raw_monomials, raw_coef)
    np.testing.assert_allclose(raw.evaluate(test), fit.evaluate(test), atol=1e-11)


def test_fit_monomial_sets():
    assert monomial_exponents((3, 2), 2).shape == (12, 2)
    assert monomial_exponents(3, 2).shape == (10, 2)
    assert monomial_exponents(3, 2)[0].tolist() == [0, 0]
    assert monomial_exponents(3, 2).sum(axis=1).max() == 3


def test_fit_keeps_constant_entries_exact(poly):
    fit = poly["fit"]
    values = fit.evaluate(poly["test"])
    assert np.all(values[:, 3, 4] == -9.81)
    assert np.all(values[:, 0, 2] == 1.0)
    assert np.all(values[:, 0, 0] == 0.0)
    assert np.all(fit.coefficients[1:, 3, 4] == 0.0)
    assert np.all(fit.coefficients[1:, 5, :] == 0.0)
    assert fit_errors(fit, poly["test"], poly["ref"]).max < 1e-12


def test_fit_error_of_non_polynomial_is_reported():
    rng = np.random.default_rng(9)
    points = _uniform(rng, 30)
    samples = np.exp(3 * points[:, 0])[:, None, None] * np.ones((1, 2, 2))
    fit = fit_polynomial(points, samples, (1, 0))
    errors = fit_errors(fit, points, samples)
    assert 1e-3 < errors.mean < errors.max


def test_fit_errors_messages():
    rng = np.random.default_rng(10)
    points = _uniform(rng, 8)
    samples = rng.standard_normal((8, 2, 2))
    with pytest.raises(ValueError, match="too few samples"):
        fit_polynomial(points, samples, (3, 2))
    bad = samples.copy()
    bad[3, 1, 0] = np.nan
    with pytest.raises(ValueError, match="sample index 3"):
        fit_polynomial(points, bad, 1)
    with pytest.raises(ValueError, match="7 samples"):
        fit_polynomial(points, samples[:7], 1)
    with pytest.raises(ValueError, match="one degree per parameter"):
        fit_polynomial(points, samples, (1, 1, 1))
    flat = points.copy()
    flat[:, 1] = 0.7
    with pytest.raises(ValueError, match="single value"):
        fit_polynomial(flat, samples, (1, 1))


def test_lfr_validates_shapes():
    with pytest.raises(ValueError, match="M22"):
        LFR(np.zeros((2, 2)), np.zeros((2, 3)), np.zeros((3, 2)), np.zeros((2, 2)), (1, 2))
    lfr = _random_lfr(np.random.default_rng(11))
    assert lfr.upper_block([0.1, 0.2]).shape == (5, 5)
    assert lfr.upper_block(np.zeros((4, 2))).shape == (4, 5, 5)
    with pytest.raises(ValueError, match="shape"):
        lfr.evaluate(np.zeros(3))


def test_per_entry_degrees_shrink_the_lfr_without_losing_accuracy():
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(0, 1, 300), rng.uniform(0, 0.8, 300)])
    lam, xi = pts[:, 0], pts[:, 1]
    samples = np.zeros((300, 3, 3))
    samples[:, 0, 0] = 2.0 + 0.5 * lam  # affine in lambda
    samples[:, 1, 1] = lam**3 * xi**2 - xi  # needs (3, 2)
    samples[:, 2, 0] = 1.0 + xi**2  # needs (0, 2)
    samples[:, 2, 2] = -9.8  # constant
    fit, degrees = fit_polynomial_per_entry(pts, samples, (4, 4), bounds=[(0, 1), (0, 0.8)])
    assert degrees[0, 0].tolist() == [1, 0]
    assert degrees[1, 1].tolist() == [3, 2]
    assert degrees[2, 0].tolist() == [0, 2]
    assert degrees[2, 2].tolist() == [0, 0]
    np.testing.assert_allclose(fit.evaluate(pts), samples, atol=1e-11)
    full = fit_polynomial(pts, samples, (4, 4), bounds=[(0, 1), (0, 0.8)])
    small = reduce_lfr(lfr_from_polynomial(fit))
    large = reduce_lfr(lfr_from_polynomial(full))
    assert sum(small.block_sizes) <= sum(large.block_sizes)
    np.testing.assert_allclose(small.evaluate(pts), samples, atol=1e-10)
