"""Polynomial fits of sampled parameter-dependent matrices, the first step towards an LFR.

A matrix ``P(p)`` sampled at points ``p = (p_1, ..., p_N)`` (for an LPV model ``[A B]`` or
``[A B; C D]`` over, e.g., sweep and span ratios) is fitted entry by entry with multivariate
polynomials: one basis for all entries (:func:`fit_polynomial`) or the lowest degrees per entry
that fit it as well (:func:`fit_polynomial_per_entry`), with their errors (:func:`fit_errors`).
:func:`morphsim.design.lfr.lfr_from_polynomial` realizes a fit exactly as an LFR. Nothing here
knows about aircraft.

Points are arrays ``(N,)`` (one) or ``(n, N)`` (many). The private helpers at the top (array
freezing, point and bounds checks) are shared with :mod:`morphsim.design.lfr` and
:mod:`morphsim.design.wellposed`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from morphsim.errors import InputError
from morphsim.records import value_equality

__all__ = [
    "FitErrors",
    "PolynomialFit",
    "fit_errors",
    "fit_polynomial",
    "fit_polynomial_per_entry",
    "monomial_exponents",
]


def _frozen_array(value, dtype=float) -> np.ndarray:
    array = np.array(value, dtype=dtype)
    array.setflags(write=False)
    return array


def _default_names(n: int) -> tuple[str, ...]:
    return tuple(f"p{k + 1}" for k in range(n))


def _as_points(points, n_parameters: int) -> tuple[np.ndarray, bool]:
    """``(n, N)`` float array and whether a single point ``(N,)`` was given."""
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.shape[0] == n_parameters:
        return p[None, :], True
    if p.ndim == 0 and n_parameters == 1:
        return p.reshape(1, 1), True
    if p.ndim != 2 or p.shape[1] != n_parameters:
        raise InputError(
            f"points must have shape ({n_parameters},) or (n, {n_parameters}), got {p.shape}"
        )
    return p, False


def _as_bounds(bounds, n_parameters: int) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(bounds, dtype=float)
    if b.shape != (n_parameters, 2):
        raise InputError(f"bounds must have shape ({n_parameters}, 2), got {b.shape}")
    if not np.all(np.isfinite(b)) or np.any(b[:, 1] <= b[:, 0]):
        raise InputError(f"bounds must be finite with low < high for every parameter, got {b}")
    return b[:, 0].copy(), b[:, 1].copy()


# --------------------------------------------------------------------------------------------
# Polynomial fit
# --------------------------------------------------------------------------------------------


def monomial_exponents(degrees: int | Sequence[int], n_parameters: int) -> np.ndarray:
    """Exponents of the monomials of a polynomial basis.

    Parameters
    ----------
    degrees : int or sequence of int
        An int ``d`` selects all monomials of total degree ``<= d``; a sequence ``(d_1, ..., d_N)``
        selects the tensor-product monomials ``p_1^a_1 ... p_N^a_N`` with ``a_k <= d_k``.
    n_parameters : int
        Number of parameters ``N >= 1``.

    Returns
    -------
    numpy.ndarray
        ``(n_monomials, N)`` integer exponents in graded order; row 0 is the constant monomial.
    """
    if n_parameters < 1:
        raise InputError(f"need at least one parameter, got {n_parameters}")
    if isinstance(degrees, (int, np.integer)):
        if degrees < 0:
            raise InputError(f"total degree must be >= 0, got {degrees}")
        ranges = [range(int(degrees) + 1)] * n_parameters
        exps = [a for a in itertools.product(*ranges) if sum(a) <= degrees]
    else:
        degs = tuple(int(d) for d in degrees)
        if len(degs) != n_parameters:
            raise InputError(f"need one degree per parameter ({n_parameters}), got {degs}")
        if min(degs) < 0:
            raise InputError(f"degrees must be >= 0, got {degs}")
        exps = list(itertools.product(*[range(d + 1) for d in degs]))
    exps.sort(key=lambda a: (sum(a), tuple(-x for x in a)))
    return np.array(exps, dtype=np.int64).reshape(len(exps), n_parameters)


def _basis(q: np.ndarray, monomials: np.ndarray) -> np.ndarray:
    """``(n, n_monomials)`` values of the monomials at the (scaled) points ``q`` (n, N)."""
    return np.prod(q[:, None, :] ** monomials[None, :, :], axis=2)


@dataclass(frozen=True, eq=False)
class PolynomialFit:
    """A matrix polynomial ``P(p) = sum_m coefficients[m] * prod_k q_k^monomials[m, k]``.

    The polynomial is stored in the scaled parameters ``q = (p - center) / scale`` (both
    ``(N,)``), which keeps the fit and the LFR well conditioned when the parameters are far from
    zero (e.g. a speed near 200 m/s); :meth:`evaluate` takes the original parameters ``p``.
    With the defaults ``center = 0`` and ``scale = 1`` the coefficients are the ordinary ones.

    Attributes
    ----------
    monomials : numpy.ndarray
        ``(n_monomials, N)`` non-negative integer exponents.
    coefficients : numpy.ndarray
        ``(n_monomials, rows, cols)`` coefficient matrices, with respect to ``q``.
    center, scale : numpy.ndarray or None
        The affine map ``p -> q``; ``None`` means zeros and ones.
    parameter_names : tuple of str or None
        Defaults to ``("p1", ..., "pN")``.
    """

    monomials: np.ndarray
    coefficients: np.ndarray
    center: np.ndarray | None = None
    scale: np.ndarray | None = None
    parameter_names: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        mono = np.array(self.monomials, dtype=np.int64)
        if mono.ndim != 2 or mono.shape[1] < 1 or np.any(mono < 0):
            raise InputError("monomials must be an (n_monomials, N) array of exponents >= 0")
        coef = np.array(self.coefficients, dtype=float)
        if coef.ndim != 3 or coef.shape[0] != mono.shape[0]:
            raise InputError(
                f"coefficients must have shape ({mono.shape[0]}, rows, cols), got {coef.shape}"
            )
        n = mono.shape[1]
        center = np.zeros(n) if self.center is None else np.array(self.center, dtype=float)
        scale = np.ones(n) if self.scale is None else np.array(self.scale, dtype=float)
        if center.shape != (n,) or scale.shape != (n,):
            raise InputError(f"center and scale must have shape ({n},)")
        if not (np.all(np.isfinite(center)) and np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise InputError("center must be finite and scale finite and positive")
        names = _default_names(n) if self.parameter_names is None else tuple(self.parameter_names)
        if len(names) != n:
            raise InputError(f"need {n} parameter names, got {names}")
        object.__setattr__(self, "monomials", _frozen_array(mono, np.int64))
        object.__setattr__(self, "coefficients", _frozen_array(coef))
        object.__setattr__(self, "center", _frozen_array(center))
        object.__setattr__(self, "scale", _frozen_array(scale))
        object.__setattr__(self, "parameter_names", names)

    @property
    def n_parameters(self) -> int:
        return self.monomials.shape[1]

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the fitted matrix."""
        return self.coefficients.shape[1], self.coefficients.shape[2]

    @property
    def degrees(self) -> tuple[int, ...]:
        """Highest exponent of each parameter among the monomials."""
        return tuple(int(d) for d in self.monomials.max(axis=0))

    def evaluate(self, points) -> np.ndarray:
        """Values at ``points`` (original parameters): ``(rows, cols)`` or ``(n, rows, cols)``."""
        p, single = _as_points(points, self.n_parameters)
        q = (p - self.center) / self.scale
        values = np.einsum("nm,mij->nij", _basis(q, self.monomials), self.coefficients)
        return values[0] if single else values

    def coefficients_in_parameters(self) -> tuple[np.ndarray, np.ndarray]:
        """The same polynomial in the original parameters ``p`` (binomial expansion of ``q``).

        Returns
        -------
        monomials, coefficients : numpy.ndarray
            Exponents ``(m, N)`` and coefficients ``(m, rows, cols)`` with
            ``P(p) = sum_m coefficients[m] p^monomials[m]``. This basis can be badly conditioned
            when ``|center| >> scale``; prefer :meth:`evaluate` for numbers.
        """
        terms: dict[tuple[int, ...], np.ndarray] = {}
        for a, coef in zip(self.monomials, self.coefficients, strict=True):
            ranges = [range(int(ak) + 1) for ak in a]
            for j in itertools.product(*ranges):
                factor = 1.0
                for ak, jk, ck, sk in zip(a, j, self.center, self.scale, strict=True):
                    factor *= math.comb(int(ak), jk) * (-ck) ** (int(ak) - jk) / sk ** int(ak)
                terms[j] = terms.get(j, 0.0) + factor * coef
        keys = sorted(terms, key=lambda a: (sum(a), tuple(-x for x in a)))
        return np.array(keys, dtype=np.int64), np.array([terms[k] for k in keys])


@value_equality
@dataclass(frozen=True)
class FitErrors:
    """Relative Frobenius errors ``||P(p) - fit(p)||_F / ||P(p)||_F`` over a sample set.

    Samples with ``P(p) = 0`` contribute their absolute error.
    """

    max: float
    mean: float
    per_sample: np.ndarray


def _check_samples(points, samples) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=float)
    if p.ndim == 1:
        p = p[:, None]
    s = np.asarray(samples, dtype=float)
    if p.ndim != 2:
        raise InputError(f"points must have shape (n, N), got {p.shape}")
    if s.ndim != 3:
        raise InputError(f"samples must have shape (n, rows, cols), got {s.shape}")
    if p.shape[0] != s.shape[0]:
        raise InputError(f"{p.shape[0]} points but {s.shape[0]} samples")
    bad_points = np.flatnonzero(~np.all(np.isfinite(p), axis=1))
    if bad_points.size:
        raise InputError(f"points contain non-finite values at sample index {bad_points[0]}")
    bad = np.flatnonzero(~np.all(np.isfinite(s), axis=(1, 2)))
    if bad.size:
        entries = np.argwhere(~np.isfinite(s[bad[0]]))[:5].tolist()
        raise InputError(
            f"samples contain non-finite values: sample index {bad[0]} (entries {entries}); "
            f"{bad.size} bad sample(s) in total, indices {bad[:10].tolist()}"
        )
    return p, s


def fit_polynomial(
    points,
    samples,
    degrees: int | Sequence[int],
    *,
    bounds=None,
    parameter_names: Sequence[str] | None = None,
) -> PolynomialFit:
    """Least-squares fit of every entry of sampled matrices by one polynomial basis.

    Parameters
    ----------
    points : array_like
        ``(n, N)`` parameter values (``(n,)`` for one parameter).
    samples : array_like
        ``(n, rows, cols)`` matrices ``P(points[i])``; all must be finite.
    degrees : int or sequence of int
        ``(d_1, ..., d_N)``: tensor-product monomials, ``p_k`` up to degree ``d_k``;
        an int ``d``: all monomials of total degree ``<= d`` (see :func:`monomial_exponents`).
    bounds : array_like, optional
        ``(N, 2)`` box used for the internal scaling ``q = (p - center) / scale`` (center and
        half range); defaults to the bounding box of ``points``.
    parameter_names : sequence of str, optional
        Names carried to the LFR; default ``p1, ..., pN``.

    Returns
    -------
    PolynomialFit
        Entries that are exactly constant over all samples (structural zeros, ones, ``-g``, ...)
        get that constant as their only coefficient, so they evaluate exactly.

    Raises
    ------
    ValueError
        On mismatched shapes, non-finite samples (the index is reported), fewer samples than
        monomials, or points that do not determine the coefficients (rank-deficient design).
    """
    p, s = _check_samples(points, samples)
    n, n_par = p.shape
    monomials = monomial_exponents(degrees, n_par)
    n_mono = monomials.shape[0]
    if n < n_mono:
        raise InputError(
            f"too few samples: {n_mono} monomials for degrees {degrees} need at least {n_mono} "
            f"samples, got {n}"
        )
    if bounds is None:
        low, high = p.min(axis=0), p.max(axis=0)
        flat = (high <= low) & (monomials.max(axis=0) > 0)
        if np.any(flat):
            raise InputError(
                f"parameter(s) {np.flatnonzero(flat).tolist()} take a single value on all "
                "samples; give them degree 0"
            )
        center, scale = 0.5 * (low + high), np.where(high > low, 0.5 * (high - low), 1.0)
    else:
        low, high = _as_bounds(bounds, n_par)
        center, scale = 0.5 * (low + high), 0.5 * (high - low)
    design = _basis((p - center) / scale, monomials)
    sv = np.linalg.svd(design, compute_uv=False)
    if sv[-1] <= 1e-12 * sv[0]:
        raise InputError(
            f"the {n} points do not determine the {n_mono} coefficients (design matrix "
            f"condition {sv[0] / max(sv[-1], 1e-300):.1e}); add or spread out samples"
        )
    rows, cols = s.shape[1:]
    coef = np.linalg.lstsq(design, s.reshape(n, rows * cols), rcond=None)[0]
    coef = coef.reshape(n_mono, rows, cols)
    # Structural entries must stay exact: a least-squares fit leaves ~1e-16 noise in them.
    constant = np.all(s == s[0], axis=0)
    coef[:, constant] = 0.0
    coef[0, constant] = s[0][constant]
    return PolynomialFit(monomials, coef, center, scale, parameter_names)


def fit_polynomial_per_entry(
    points,
    samples,
    max_degrees: Sequence[int],
    *,
    slack: float = 0.1,
    abs_tol: float = 1e-6,
    bounds=None,
    parameter_names: Sequence[str] | None = None,
) -> tuple[PolynomialFit, np.ndarray]:
    """Fit each entry with the lowest tensor degrees that fit it as well as ``max_degrees``.

    LFR block sizes grow with the degrees *and* with how many rows and columns carry them, so an
    entry that is nearly affine should not be fitted with quartics only because another entry
    needs them. For each non-constant entry this tries every ``(d_1, ..., d_N) <= max_degrees``,
    in order of increasing ``sum(d)`` (then ``prod(d + 1)``), and keeps the first whose max
    residual on the samples is within ``(1 + slack)`` of the residual at ``max_degrees``, or below
    ``abs_tol`` times the median Frobenius norm of the samples. The result uses the monomials
    of ``max_degrees``, with zero coefficients where an entry's degrees are lower.

    Returns
    -------
    fit : PolynomialFit
    degrees : numpy.ndarray
        ``(rows, cols, N)`` chosen degrees per entry (zeros for constant entries).
    """
    p, s = _check_samples(points, samples)
    max_degrees = tuple(int(d) for d in max_degrees)
    full = fit_polynomial(p, s, max_degrees, bounds=bounds, parameter_names=parameter_names)
    bounds_used = np.column_stack([full.center - full.scale, full.center + full.scale])
    index = {tuple(m): k for k, m in enumerate(full.monomials.tolist())}
    coef = np.array(full.coefficients)
    rows, cols = s.shape[1:]
    chosen = np.zeros((rows, cols, len(max_degrees)), dtype=np.int64)
    scale = float(np.median(np.linalg.norm(s, axis=(1, 2))))
    candidates = sorted(
        itertools.product(*(range(d + 1) for d in max_degrees)),
        key=lambda d: (sum(d), int(np.prod(np.add(d, 1)))),
    )
    full_values = full.evaluate(p)
    for i, j in zip(*np.nonzero(~np.all(s == s[0], axis=0)), strict=True):
        entry = s[:, i : i + 1, j : j + 1]
        best = float(np.max(np.abs(full_values[:, i, j] - entry[:, 0, 0])))
        limit = max((1.0 + slack) * best, abs_tol * scale)
        for degrees in candidates:
            fit = fit_polynomial(p, entry, degrees, bounds=bounds_used)
            if float(np.max(np.abs(fit.evaluate(p)[:, 0, 0] - entry[:, 0, 0]))) <= limit:
                break
        coef[:, i, j] = 0.0
        for m, exponents in enumerate(fit.monomials.tolist()):
            coef[index[tuple(exponents)], i, j] = fit.coefficients[m, 0, 0]
        chosen[i, j] = degrees
    result = PolynomialFit(full.monomials, coef, full.center, full.scale, full.parameter_names)
    return result, chosen


def fit_errors(fit: PolynomialFit, points, samples) -> FitErrors:
    """Max and mean relative Frobenius error of ``fit`` on ``(points, samples)``."""
    p, s = _check_samples(points, samples)
    if s.shape[1:] != fit.shape:
        raise InputError(f"samples are {s.shape[1:]} matrices, the fit is {fit.shape}")
    err = np.linalg.norm(fit.evaluate(p) - s, axis=(1, 2))
    ref = np.linalg.norm(s, axis=(1, 2))
    rel = err / np.where(ref > 0, ref, 1.0)
    return FitErrors(max=float(rel.max()), mean=float(rel.mean()), per_sample=_frozen_array(rel))
