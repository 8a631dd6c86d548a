"""Linear fractional representations (LFRs) of polynomial parameter-dependent matrices.

A matrix ``P(p)`` that depends on parameters ``p_1, ..., p_N`` (for an LPV model ``[A B]`` or
``[A B; C D]`` over, e.g., sweep and span ratios) is fitted entry by entry with multivariate
polynomials (:func:`fit_polynomial`) and realized exactly as an upper linear fractional
transformation (:func:`lfr_from_polynomial`)::

    P(p) = M11 + M12 Lam (I - M22 Lam)^-1 M21,    Lam = diag(p_1 I_n1, ..., p_N I_nN).

The realization is then made smaller with the n-D Kalman-type reduction of D'Andrea & Khatri
(:func:`reduce_lfr`, the ``minlfr`` idea of ONERA's LFR Toolbox), mapped to normalized parameters
``delta_k`` in ``[-1, 1]`` (:func:`normalize_lfr`) and checked for well-posedness over a box
(:func:`well_posedness`). Nothing here knows about aircraft.

Conventions: ``w = Lam z``, ``z = M21 u + M22 w``, ``y = M11 u + M12 w``; the coordinates of ``z``
and ``w`` are grouped by parameter in the order of ``parameter_names`` (block ``k`` has
``block_sizes[k]`` coordinates). Points are arrays ``(N,)`` (one) or ``(n, N)`` (many).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.polynomial import chebyshev as cheb

__all__ = [
    "LFR",
    "FitErrors",
    "PolynomialFit",
    "WellPosedness",
    "fit_errors",
    "fit_polynomial",
    "lfr_from_polynomial",
    "lfr_product",
    "lfr_sum",
    "monomial_exponents",
    "normalize_lfr",
    "reduce_lfr",
    "well_posedness",
]

# Batched linear algebra works on chunks of about this many float64 entries (~64 MB).
_CHUNK_ENTRIES = 8_000_000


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
        raise ValueError(
            f"points must have shape ({n_parameters},) or (n, {n_parameters}), got {p.shape}"
        )
    return p, False


def _as_bounds(bounds, n_parameters: int) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(bounds, dtype=float)
    if b.shape != (n_parameters, 2):
        raise ValueError(f"bounds must have shape ({n_parameters}, 2), got {b.shape}")
    if not np.all(np.isfinite(b)) or np.any(b[:, 1] <= b[:, 0]):
        raise ValueError(f"bounds must be finite with low < high for every parameter, got {b}")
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
        raise ValueError(f"need at least one parameter, got {n_parameters}")
    if isinstance(degrees, (int, np.integer)):
        if degrees < 0:
            raise ValueError(f"total degree must be >= 0, got {degrees}")
        ranges = [range(int(degrees) + 1)] * n_parameters
        exps = [a for a in itertools.product(*ranges) if sum(a) <= degrees]
    else:
        degs = tuple(int(d) for d in degrees)
        if len(degs) != n_parameters:
            raise ValueError(f"need one degree per parameter ({n_parameters}), got {degs}")
        if min(degs) < 0:
            raise ValueError(f"degrees must be >= 0, got {degs}")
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
            raise ValueError("monomials must be an (n_monomials, N) array of exponents >= 0")
        coef = np.array(self.coefficients, dtype=float)
        if coef.ndim != 3 or coef.shape[0] != mono.shape[0]:
            raise ValueError(
                f"coefficients must have shape ({mono.shape[0]}, rows, cols), got {coef.shape}"
            )
        n = mono.shape[1]
        center = np.zeros(n) if self.center is None else np.array(self.center, dtype=float)
        scale = np.ones(n) if self.scale is None else np.array(self.scale, dtype=float)
        if center.shape != (n,) or scale.shape != (n,):
            raise ValueError(f"center and scale must have shape ({n},)")
        if not (np.all(np.isfinite(center)) and np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError("center must be finite and scale finite and positive")
        names = _default_names(n) if self.parameter_names is None else tuple(self.parameter_names)
        if len(names) != n:
            raise ValueError(f"need {n} parameter names, got {names}")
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
        raise ValueError(f"points must have shape (n, N), got {p.shape}")
    if s.ndim != 3:
        raise ValueError(f"samples must have shape (n, rows, cols), got {s.shape}")
    if p.shape[0] != s.shape[0]:
        raise ValueError(f"{p.shape[0]} points but {s.shape[0]} samples")
    bad_points = np.flatnonzero(~np.all(np.isfinite(p), axis=1))
    if bad_points.size:
        raise ValueError(f"points contain non-finite values at sample index {bad_points[0]}")
    bad = np.flatnonzero(~np.all(np.isfinite(s), axis=(1, 2)))
    if bad.size:
        entries = np.argwhere(~np.isfinite(s[bad[0]]))[:5].tolist()
        raise ValueError(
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
        raise ValueError(
            f"too few samples: {n_mono} monomials for degrees {degrees} need at least {n_mono} "
            f"samples, got {n}"
        )
    if bounds is None:
        low, high = p.min(axis=0), p.max(axis=0)
        flat = (high <= low) & (monomials.max(axis=0) > 0)
        if np.any(flat):
            raise ValueError(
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
        raise ValueError(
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
        raise ValueError(f"samples are {s.shape[1:]} matrices, the fit is {fit.shape}")
    err = np.linalg.norm(fit.evaluate(p) - s, axis=(1, 2))
    ref = np.linalg.norm(s, axis=(1, 2))
    rel = err / np.where(ref > 0, ref, 1.0)
    return FitErrors(max=float(rel.max()), mean=float(rel.mean()), per_sample=_frozen_array(rel))


# --------------------------------------------------------------------------------------------
# LFR
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LFR:
    """Upper LFT ``M11 + M12 Lam (I - M22 Lam)^-1 M21``, ``Lam = diag(p_k I_{n_k})``.

    Attributes
    ----------
    M11 : numpy.ndarray
        ``(rows, cols)``.
    M12 : numpy.ndarray
        ``(rows, n)`` with ``n = sum(block_sizes)``.
    M21 : numpy.ndarray
        ``(n, cols)``.
    M22 : numpy.ndarray
        ``(n, n)``.
    block_sizes : tuple of int
        ``n_k`` per parameter (zero allowed); block ``k`` occupies consecutive coordinates.
    parameter_names : tuple of str or None
        One name per parameter; default ``p1, ..., pN``.
    """

    M11: np.ndarray
    M12: np.ndarray
    M21: np.ndarray
    M22: np.ndarray
    block_sizes: tuple[int, ...]
    parameter_names: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        sizes = tuple(int(k) for k in self.block_sizes)
        if len(sizes) < 1 or min(sizes) < 0:
            raise ValueError(f"need >= 1 parameter and block sizes >= 0, got {sizes}")
        n = sum(sizes)
        m11 = np.array(self.M11, dtype=float)
        if m11.ndim != 2:
            raise ValueError(f"M11 must be 2-D, got shape {m11.shape}")
        rows, cols = m11.shape
        expected = {"M12": (rows, n), "M21": (n, cols), "M22": (n, n)}
        arrays = {}
        for name, shape in expected.items():
            a = np.array(getattr(self, name), dtype=float)
            if a.size == 0 and 0 in shape:
                a = a.reshape(shape)  # empty blocks may come as [] or any empty shape
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
            arrays[name] = a
        names = (
            _default_names(len(sizes))
            if self.parameter_names is None
            else tuple(self.parameter_names)
        )
        if len(names) != len(sizes):
            raise ValueError(f"need {len(sizes)} parameter names, got {names}")
        object.__setattr__(self, "M11", _frozen_array(m11))
        for name, a in arrays.items():
            object.__setattr__(self, name, _frozen_array(a))
        object.__setattr__(self, "block_sizes", sizes)
        object.__setattr__(self, "parameter_names", names)

    @property
    def size(self) -> int:
        """Total size ``n = sum(block_sizes)`` of ``Lam``."""
        return sum(self.block_sizes)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the represented matrix."""
        return self.M11.shape

    @property
    def n_parameters(self) -> int:
        return len(self.block_sizes)

    @property
    def block_slices(self) -> tuple[slice, ...]:
        """Coordinates of each parameter block."""
        edges = np.concatenate([[0], np.cumsum(self.block_sizes)]).astype(int)
        return tuple(slice(a, b) for a, b in itertools.pairwise(edges))

    def lam_diagonal(self, points) -> np.ndarray:
        """Diagonal of ``Lam``: ``(n,)`` for one point, ``(m, n)`` for ``m`` points."""
        p, single = _as_points(points, self.n_parameters)
        lam = np.repeat(p, self.block_sizes, axis=1)
        return lam[0] if single else lam

    def upper_block(self, points) -> np.ndarray:
        """``I - M22 Lam``: ``(n, n)`` for one point, ``(m, n, n)`` for ``m`` points."""
        p, single = _as_points(points, self.n_parameters)
        lam = np.repeat(p, self.block_sizes, axis=1)
        blocks = np.eye(self.size)[None] - self.M22[None] * lam[:, None, :]
        return blocks[0] if single else blocks

    def evaluate(self, points) -> np.ndarray:
        """``P(p)``: ``(rows, cols)`` for one point, ``(m, rows, cols)`` for ``m`` points.

        Raises
        ------
        ValueError
            If ``I - M22 Lam`` is singular at one of the points.
        """
        p, single = _as_points(points, self.n_parameters)
        n = self.size
        if n == 0:
            out = np.broadcast_to(self.M11, (p.shape[0], *self.shape)).copy()
            return out[0] if single else out
        lam = np.repeat(p, self.block_sizes, axis=1)
        out = np.empty((p.shape[0], *self.shape))
        chunk = max(1, _CHUNK_ENTRIES // (n * (n + self.shape[1])))
        eye = np.eye(n)
        for start in range(0, p.shape[0], chunk):
            lc = lam[start : start + chunk]
            try:
                x = np.linalg.solve(eye - self.M22[None] * lc[:, None, :], self.M21[None])
            except np.linalg.LinAlgError as exc:
                raise ValueError("I - M22 Lam is singular at one of the points") from exc
            out[start : start + chunk] = self.M11 + self.M12 @ (lc[:, :, None] * x)
        return out[0] if single else out

    def transpose(self) -> LFR:
        """The LFR of ``P(p)^T`` (same ``Lam``)."""
        return LFR(
            self.M11.T, self.M21.T, self.M12.T, self.M22.T, self.block_sizes, self.parameter_names
        )


# Internal LFR algebra on coordinates labelled by parameter index; sorted by label at the end.
@dataclass(frozen=True, eq=False)
class _Chain:
    D: np.ndarray  # M11
    C: np.ndarray  # M12
    B: np.ndarray  # M21
    A: np.ndarray  # M22
    labels: np.ndarray  # parameter index of each coordinate


def _constant(d: np.ndarray) -> _Chain:
    rows, cols = d.shape
    return _Chain(d, np.zeros((rows, 0)), np.zeros((0, cols)), np.zeros((0, 0)), np.zeros(0, int))


def _add(a: _Chain, b: _Chain) -> _Chain:
    na, nb = a.labels.size, b.labels.size
    amat = np.block([[a.A, np.zeros((na, nb))], [np.zeros((nb, na)), b.A]])
    return _Chain(
        a.D + b.D,
        np.hstack([a.C, b.C]),
        np.vstack([a.B, b.B]),
        amat,
        np.concatenate([a.labels, b.labels]),
    )


def _mul(a: _Chain, b: _Chain) -> _Chain:
    """``a(p) @ b(p)`` (series connection, ``b`` first)."""
    na, nb = a.labels.size, b.labels.size
    amat = np.block([[a.A, a.B @ b.C], [np.zeros((nb, na)), b.A]])
    return _Chain(
        a.D @ b.D,
        np.hstack([a.C, a.D @ b.C]),
        np.vstack([a.B @ b.D, b.B]),
        amat,
        np.concatenate([a.labels, b.labels]),
    )


def _left(u: np.ndarray, a: _Chain) -> _Chain:
    return _Chain(u @ a.D, u @ a.C, a.B, a.A, a.labels)


def _right(a: _Chain, v: np.ndarray) -> _Chain:
    return _Chain(a.D @ v, a.C, a.B @ v, a.A, a.labels)


def _element(k: int, rho: int, center: float, scale: float) -> _Chain:
    """``q_k I_rho`` with ``q_k = (p_k - center) / scale``: affine in ``p_k``, one block."""
    eye = np.eye(rho)
    return _Chain(
        -(center / scale) * eye, eye / scale, eye.copy(), np.zeros((rho, rho)), np.full(rho, k)
    )


def _from_lfr(lfr: LFR) -> _Chain:
    labels = np.repeat(np.arange(lfr.n_parameters), lfr.block_sizes)
    return _Chain(lfr.M11, lfr.M12, lfr.M21, lfr.M22, labels)


def _to_lfr(chain: _Chain, names: tuple[str, ...]) -> LFR:
    # A permutation similarity commutes with Lam once Lam is permuted alike, so sorting the
    # coordinates by parameter gives the block-diagonal Lam of the paper's convention.
    perm = np.argsort(chain.labels, kind="stable")
    sizes = tuple(int(c) for c in np.bincount(chain.labels, minlength=len(names)))
    return LFR(
        chain.D,
        chain.C[:, perm],
        chain.B[perm],
        chain.A[np.ix_(perm, perm)],
        sizes,
        names,
    )


def _check_compatible(a: LFR, b: LFR) -> None:
    if a.parameter_names != b.parameter_names:
        raise ValueError(f"parameters differ: {a.parameter_names} vs {b.parameter_names}")


def lfr_sum(a: LFR, b: LFR) -> LFR:
    """LFR of ``a(p) + b(p)`` (parallel connection; block sizes add)."""
    _check_compatible(a, b)
    if a.shape != b.shape:
        raise ValueError(f"cannot add {a.shape} and {b.shape} matrices")
    return _to_lfr(_add(_from_lfr(a), _from_lfr(b)), a.parameter_names)


def lfr_product(a: LFR, b: LFR) -> LFR:
    """LFR of ``a(p) @ b(p)`` (series connection; block sizes add)."""
    _check_compatible(a, b)
    if a.shape[1] != b.shape[0]:
        raise ValueError(f"cannot multiply {a.shape} by {b.shape} matrices")
    return _to_lfr(_mul(_from_lfr(a), _from_lfr(b)), a.parameter_names)


def _range_basis(x: np.ndarray, rank_tol: float) -> np.ndarray:
    """Orthonormal basis of range(x); rows of x that are exactly zero stay exactly zero.

    Keeping zero rows exact is what carries structural zeros of ``P`` into ``M12`` / ``M21``.
    """
    rows = x.shape[0]
    nonzero = np.any(x != 0, axis=1)
    if not nonzero.any():
        return np.zeros((rows, 0))
    u, sv, _ = np.linalg.svd(x[nonzero], full_matrices=False)
    rank = int(np.count_nonzero(sv > rank_tol * sv[0]))
    basis = np.zeros((rows, rank))
    basis[nonzero] = u[:, :rank]
    return basis


def _horner(exps, coefs, order, center, scale, rank_tol) -> _Chain:
    """Nested Horner realization with a rank factorization at every nesting (Morton/SVD).

    ``P = Q0 + q_k H``, with ``Q0`` free of ``q_k`` and ``H = U (U^T H)`` (or ``(H V) V^T``,
    whichever rank is smaller), so ``q_k`` enters as ``q_k I_rho`` with ``rho = rank`` and the
    recursion continues on ``U^T H`` (still Horner in ``q_k``) and on ``Q0`` (next parameter).
    """
    keep = np.any(coefs != 0, axis=(1, 2))
    exps, coefs = exps[keep], coefs[keep]
    rows, cols = coefs.shape[1:]
    if exps.shape[0] == 0:
        return _constant(np.zeros((rows, cols)))
    k = next((k for k in order if exps[:, k].max() > 0), None)
    if k is None:
        return _constant(coefs.sum(axis=0))
    low = exps[:, k] == 0
    result = _horner(exps[low], coefs[low], order, center, scale, rank_tol)
    h_exps = exps[~low].copy()
    h_exps[:, k] -= 1
    h = coefs[~low]
    u = _range_basis(np.concatenate(list(h), axis=1), rank_tol)
    v = _range_basis(np.concatenate([m.T for m in h], axis=1), rank_tol)
    if min(u.shape[1], v.shape[1]) == 0:
        return result
    use_left = u.shape[1] <= v.shape[1]
    if use_left:
        element = _element(k, u.shape[1], center[k], scale[k])
        inner = _horner(h_exps, np.einsum("ir,mij->mrj", u, h), order, center, scale, rank_tol)
        term = _left(u, _mul(element, inner))
    else:
        element = _element(k, v.shape[1], center[k], scale[k])
        inner = _horner(h_exps, h @ v, order, center, scale, rank_tol)
        term = _right(_mul(inner, element), v.T)
    return _add(result, term)


def _naive(exps, coefs, center, scale, rank_tol) -> _Chain:
    """One chain ``U q_k1 I ... q_kd I (U^T C)`` per monomial, ``rho = rank(C)``."""
    const = ~exps.any(axis=1)
    total = _constant(coefs[const].sum(axis=0))
    for a, coef in zip(exps[~const], coefs[~const], strict=True):
        u = _range_basis(coef, rank_tol)
        rho = u.shape[1]
        if rho == 0:
            continue
        chain = _constant(np.eye(rho))
        for k, power in enumerate(a):
            for _ in range(int(power)):
                chain = _mul(chain, _element(k, rho, center[k], scale[k]))
        total = _add(total, _left(u, _right(chain, u.T @ coef)))
    return total


def lfr_from_polynomial(
    fit: PolynomialFit,
    method: Literal["horner", "naive"] = "horner",
    *,
    order: Sequence[int] | None = None,
    rank_tol: float = 1e-12,
) -> LFR:
    """Exact LFR of a polynomial matrix in the original parameters ``p``.

    Parameters
    ----------
    fit : PolynomialFit
        The polynomial; its scaling ``q = (p - center) / scale`` is realized by affine
        elements ``q_k I`` (``M11`` part ``-center/scale``), so ``Lam`` holds the raw ``p_k``.
    method : {"horner", "naive"}
        ``"naive"``: one chain per monomial; block ``k`` has ``sum_m a_k(m) rank(C_m)``
        coordinates (the "before" picture). ``"horner"``: nested Horner form with a rank (SVD)
        factorization at every nesting.
    order : sequence of int, optional
        Parameter nesting order for ``"horner"`` (outermost first). By default every order is
        tried (up to 4 parameters; else the natural one) and the smallest total size kept.
    rank_tol : float
        Relative singular-value threshold of the rank factorizations. Exact for exactly
        low-rank coefficients; dropped singular values bound the (tiny) realization error.

    Returns
    -------
    LFR
        With ``M22 Lam`` nilpotent (the realization is a directed acyclic signal flow), so
        ``det(I - M22 Lam) = 1`` for every ``p``: well posed everywhere.
    """
    exps = np.asarray(fit.monomials)
    coefs = np.asarray(fit.coefficients)
    center, scale = np.asarray(fit.center), np.asarray(fit.scale)
    names = fit.parameter_names
    if method == "naive":
        return _to_lfr(_naive(exps, coefs, center, scale, rank_tol), names)
    if method != "horner":
        raise ValueError(f"method must be 'horner' or 'naive', got {method!r}")
    n_par = fit.n_parameters
    if order is not None:
        order = tuple(int(k) for k in order)
        if sorted(order) != list(range(n_par)):
            raise ValueError(f"order must be a permutation of 0..{n_par - 1}, got {order}")
        orders = [order]
    elif n_par <= 4:
        orders = list(itertools.permutations(range(n_par)))
    else:
        orders = [tuple(range(n_par))]
    best = None
    for candidate in orders:
        chain = _horner(exps, coefs, candidate, center, scale, rank_tol)
        if best is None or chain.labels.size < best.labels.size:
            best = chain
    return _to_lfr(best, names)


# --------------------------------------------------------------------------------------------
# Reduction
# --------------------------------------------------------------------------------------------


def _block_diag(bases: Sequence[np.ndarray]) -> np.ndarray:
    rows = sum(b.shape[0] for b in bases)
    cols = sum(b.shape[1] for b in bases)
    out = np.zeros((rows, cols))
    r = c = 0
    for b in bases:
        out[r : r + b.shape[0], c : c + b.shape[1]] = b
        r, c = r + b.shape[0], c + b.shape[1]
    return out


def _orth(x: np.ndarray, tol: float) -> np.ndarray:
    if x.shape[1] == 0:
        return np.zeros((x.shape[0], 0))
    u, sv, _ = np.linalg.svd(x, full_matrices=False)
    return u[:, : int(np.count_nonzero(sv > tol))]


def _controllable_part(lfr: LFR, tol: float) -> LFR:
    """Restrict to the smallest structured ``M22``-invariant subspace containing range(M21).

    ``R = R_1 + ... + R_N`` with ``R_k`` in block ``k``; fixed point of
    ``R_k <- P_k (range M21 + M22 R)``, started from ``R = 0`` (so it is the smallest one). ``R``
    is invariant under ``M22 Lam`` for every ``Lam`` and contains range(M21), hence contains
    ``(I - M22 Lam)^-1 M21 u``: the complement never reaches the output.
    """
    n = lfr.size
    if n == 0:
        return lfr
    # Normalized so that tol is relative to the size of [M21 M22] and old basis vectors
    # (singular value 1) are never dropped.
    scale = max(np.linalg.norm(lfr.M21, 2) if lfr.M21.size else 0.0, np.linalg.norm(lfr.M22, 2))
    slices = lfr.block_slices
    bases = [np.zeros((nk, 0)) for nk in lfr.block_sizes]
    if scale > 0:
        m21, m22 = lfr.M21 / scale, lfr.M22 / scale
        for _ in range(n + 1):
            span = np.hstack([m21, m22 @ _block_diag(bases)])
            new = [_orth(np.hstack([b, span[s]]), tol) for b, s in zip(bases, slices, strict=True)]
            grown = any(nb.shape[1] > b.shape[1] for nb, b in zip(new, bases, strict=True))
            bases = new
            if not grown:
                break
    if all(b.shape[1] == nk for b, nk in zip(bases, lfr.block_sizes, strict=True)):
        return lfr
    # Blocks that keep their full size keep the identity basis (and their exact structure).
    bases = [
        np.eye(nk) if b.shape[1] == nk else b for b, nk in zip(bases, lfr.block_sizes, strict=True)
    ]
    v = _block_diag(bases)
    return LFR(
        lfr.M11,
        lfr.M12 @ v,
        v.T @ lfr.M21,
        v.T @ lfr.M22 @ v,
        tuple(b.shape[1] for b in bases),
        lfr.parameter_names,
    )


def reduce_lfr(lfr: LFR, tol: float = 1e-10) -> LFR:
    """n-D Kalman-type order reduction (structured controllability and observability).

    Alternates the restriction to the structured controllable subspace (see
    ``_controllable_part``) and the same on the dual ``P^T`` (observability) with orthonormal
    per-block bases (a block-diagonal similarity, which commutes with ``Lam``), until no block
    shrinks. The result is structurally controllable and observable (D'Andrea & Khatri; the
    ``minlfr`` approach of the LFR Toolbox). For commuting scalar parameters this is not
    guaranteed to be the minimal size in general (it is minimal for non-commuting parameters,
    so it cannot re-nest a Horner form; :func:`lfr_from_polynomial` tries the nesting orders
    for that), but it is for affine matrices (sizes equal the coefficient ranks).

    Parameters
    ----------
    lfr : LFR
    tol : float
        Singular values below ``tol * max(||M21||, ||M22||)`` (resp. ``M12``) count as zero.
        Exactly removable parts sit at rounding level (~1e-16) and are always removed; a
        direction dropped at a singular value ``sigma`` changes ``P`` by ``O(sigma)``.

    Returns
    -------
    LFR
        Same evaluated matrices (to rounding wherever the LFR is well posed); blocks that do
        not shrink are left untouched.
    """
    current = lfr
    for _ in range(max(1, lfr.size) + 1):
        reduced = _controllable_part(current, tol)
        reduced = _controllable_part(reduced.transpose(), tol).transpose()
        if reduced.size == current.size:
            return reduced
        current = reduced
    return current


# --------------------------------------------------------------------------------------------
# Normalization and well-posedness
# --------------------------------------------------------------------------------------------


def normalize_lfr(lfr: LFR, bounds) -> LFR:
    """Equivalent LFR in ``delta_k`` in ``[-1, 1]``, ``p_k = c_k + s_k delta_k``.

    With ``D0 = diag(c_k I)``, ``Ds = diag(s_k I)`` and ``N = (I - M22 D0)^-1``::

        M11' = M11 + M12 D0 N M21      M12' = M12 (I + D0 N M22) Ds
        M21' = N M21                   M22' = N M22 Ds

    Parameters
    ----------
    lfr : LFR
    bounds : array_like
        ``(N, 2)`` ``[low, high]`` per parameter; ``c = (low + high) / 2``,
        ``s = (high - low) / 2``.

    Returns
    -------
    LFR
        In the normalized parameters (the parameter names are kept; they now denote the
        ``delta_k`` of the same parameters).

    Raises
    ------
    ValueError
        If ``I - M22 D0`` is (numerically) singular, i.e. the LFR is not well posed at the
        center of the box.
    """
    low, high = _as_bounds(bounds, lfr.n_parameters)
    c, s = 0.5 * (low + high), 0.5 * (high - low)
    n = lfr.size
    if n == 0:
        return lfr
    d0 = np.repeat(c, lfr.block_sizes)
    ds = np.repeat(s, lfr.block_sizes)
    x = np.eye(n) - lfr.M22 * d0[None, :]
    if np.linalg.cond(x) > 1e12:
        raise ValueError(
            "I - M22 D0 is singular (condition number "
            f"{np.linalg.cond(x):.1e}): the LFR is not well posed at the box center {c}"
        )
    nm21 = np.linalg.solve(x, lfr.M21)
    nm22 = np.linalg.solve(x, lfr.M22)
    m12d0 = lfr.M12 * d0[None, :]
    return LFR(
        lfr.M11 + m12d0 @ nm21,
        (lfr.M12 + m12d0 @ nm22) * ds[None, :],
        nm21,
        nm22 * ds[None, :],
        lfr.block_sizes,
        lfr.parameter_names,
    )


@dataclass(frozen=True)
class WellPosedness:
    """Invertibility of ``I - M22 Lam`` over a parameter box.

    Attributes
    ----------
    well_posed : bool
        True only when proved: the certified ``lower_bound`` on ``|det|`` is positive.
    is_constant_det : bool
        ``det(I - M22 Lam)`` is constant over the box (to ``tol``), e.g. 1 for Horner LFRs.
    min_abs_det : float
        Smallest ``|det|`` seen on the dense grid (and at ``counterexample``).
    min_singular_value : float
        Smallest singular value of ``I - M22 Lam`` on the dense grid (and at
        ``counterexample``).
    lower_bound : float
        Certified lower bound of ``|det|`` over the box (0.0 when not proved).
    det_degrees : tuple of int
        Degree bound of the determinant in each parameter used for the interpolation.
    interpolation_error : float
        Relative mismatch of the interpolated determinant at random check points.
    counterexample : numpy.ndarray or None
        A point (original parameters) where the determinant vanishes, if one was found.
    """

    well_posed: bool
    is_constant_det: bool
    min_abs_det: float
    min_singular_value: float
    lower_bound: float
    det_degrees: tuple[int, ...]
    interpolation_error: float
    counterexample: np.ndarray | None


def _cheb_nodes(d: int) -> np.ndarray:
    return np.cos(np.pi * (np.arange(d + 1) + 0.5) / (d + 1))


def _apply_axes(x: np.ndarray, mats: Sequence[np.ndarray]) -> np.ndarray:
    """Multiply tensor ``x`` along every axis ``k`` by ``mats[k]``."""
    for k, m in enumerate(mats):
        x = np.moveaxis(np.tensordot(m, x, axes=([1], [k])), 0, k)
    return x


def _batched_det(lfr: LFR, points: np.ndarray) -> np.ndarray:
    n = lfr.size
    out = np.empty(points.shape[0])
    chunk = max(1, _CHUNK_ENTRIES // (n * n))
    for start in range(0, points.shape[0], chunk):
        out[start : start + chunk] = np.linalg.det(lfr.upper_block(points[start : start + chunk]))
    return out


def _batched_sv(lfr: LFR, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min singular value and |det| (product of singular values) at each point."""
    n = lfr.size
    smin, adet = np.empty(points.shape[0]), np.empty(points.shape[0])
    chunk = max(1, _CHUNK_ENTRIES // (n * n))
    for start in range(0, points.shape[0], chunk):
        sv = np.linalg.svd(lfr.upper_block(points[start : start + chunk]), compute_uv=False)
        smin[start : start + chunk] = sv[:, -1]
        with np.errstate(divide="ignore"):
            adet[start : start + chunk] = np.exp(np.sum(np.log(sv), axis=1))
    return smin, adet


def _cheb_eval(coef: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Tensor Chebyshev series ``coef`` at points ``x`` ``(m, N)`` in ``[-1, 1]^N``."""
    n = coef.ndim
    operands: list = [coef, list(range(n))]
    for k in range(n):
        operands += [cheb.chebvander(x[:, k], coef.shape[k] - 1), [n, k]]
    return np.einsum(*operands, [n])


def _grid(axes: Sequence[np.ndarray]) -> np.ndarray:
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))


def well_posedness(
    lfr: LFR,
    bounds,
    *,
    tol: float = 1e-9,
    dense_points: int | None = None,
    max_boxes: int = 4096,
) -> WellPosedness:
    """Prove (or disprove) that ``I - M22 Lam`` is invertible over a box.

    ``det(I - M22 Lam)`` is a polynomial of degree ``<= d_k = rank of block k of M22`` (at most
    ``n_k``) in ``p_k``. It is recovered exactly by tensor Chebyshev interpolation on
    ``prod(d_k + 1)`` points and checked at random points. On a box, ``|c_0| - sum |c_i|`` of
    its Chebyshev coefficients bounds ``|det|`` from below; boxes are bisected (at most
    ``max_boxes``) until every box is proved or a sign change / a zero (a counterexample) is
    found. The proof is exact up to floating-point rounding in the determinant values.

    Parameters
    ----------
    lfr : LFR
    bounds : array_like
        ``(N, 2)`` ``[low, high]`` per parameter.
    tol : float
        Relative tolerance (to the largest ``|det|`` on the interpolation grid) for "constant",
        for "zero" and the margin required of the certified bound.
    dense_points : int, optional
        Grid points per parameter for ``min_abs_det`` and ``min_singular_value``; by default
        about 1000 points in total (odd per axis, so the box center is included).
    max_boxes : int
        Budget of the bisection; when exhausted undecided, ``well_posed`` is False.

    Returns
    -------
    WellPosedness
    """
    low, high = _as_bounds(bounds, lfr.n_parameters)
    n_par = lfr.n_parameters
    center, half = 0.5 * (low + high), 0.5 * (high - low)
    if lfr.size == 0:
        return WellPosedness(True, True, 1.0, 1.0, 1.0, (0,) * n_par, 0.0, None)

    def to_p(delta: np.ndarray) -> np.ndarray:
        return center + half * delta

    slices = lfr.block_slices
    degrees = []
    for k, s in enumerate(slices):
        if lfr.block_sizes[k] == 0:
            degrees.append(0)
            continue
        col = np.linalg.matrix_rank(lfr.M22[:, s])
        row = np.linalg.matrix_rank(lfr.M22[s, :])
        degrees.append(int(min(col, row)))
    rng = np.random.default_rng(0)
    check = rng.uniform(-1.0, 1.0, size=(8, n_par))
    for attempt in range(2):
        nodes = [_cheb_nodes(d) for d in degrees]
        values = _batched_det(lfr, to_p(_grid(nodes))).reshape([d + 1 for d in degrees])
        inv_vander = [
            np.linalg.inv(cheb.chebvander(x, d)) for x, d in zip(nodes, degrees, strict=True)
        ]
        coef = _apply_axes(values, inv_vander)
        det_scale = max(float(np.abs(values).max()), float(np.finfo(float).tiny))
        actual = _batched_det(lfr, to_p(check))
        interp_err = float(np.abs(_cheb_eval(coef, check) - actual).max() / det_scale)
        if interp_err < 1e-6 or attempt == 1:
            break
        # The numerical rank underestimated a degree: fall back to the block sizes.
        degrees = list(lfr.block_sizes)

    nonconstant = coef.copy()
    nonconstant.flat[0] = 0.0
    is_constant = bool(np.abs(nonconstant).max() <= tol * det_scale)

    # Certification by Chebyshev bounds on bisected boxes.
    margin = tol * det_scale
    boxes = [(-np.ones(n_par), np.ones(n_par))]
    lower = np.inf
    counterexample = None
    processed = 0
    proved = True
    while boxes:
        if processed >= max_boxes:
            proved = False
            break
        a, b = boxes.pop(0)
        processed += 1
        mid, rad = 0.5 * (a + b), 0.5 * (b - a)
        sub_nodes = [mid[k] + rad[k] * nodes[k] for k in range(n_par)]
        evals = [cheb.chebvander(x, d) for x, d in zip(sub_nodes, degrees, strict=True)]
        box_values = _apply_axes(coef, evals)
        box_coef = _apply_axes(box_values, inv_vander)
        bound = abs(box_coef.flat[0]) - (np.abs(box_coef).sum() - abs(box_coef.flat[0]))
        if bound > margin:
            lower = min(lower, bound)
            continue
        flat_values = box_values.ravel()
        grid = _grid(sub_nodes)
        i_max, i_min = int(np.argmax(flat_values)), int(np.argmin(flat_values))
        if flat_values[i_max] > 0 > flat_values[i_min]:
            # Continuous real function with a sign change: bisect the segment for the zero.
            x_pos, x_neg = grid[i_max], grid[i_min]
            for _ in range(100):
                x_mid = 0.5 * (x_pos + x_neg)
                if _cheb_eval(coef, x_mid[None])[0] > 0:
                    x_pos = x_mid
                else:
                    x_neg = x_mid
            counterexample = to_p(0.5 * (x_pos + x_neg))
            break
        i_small = int(np.argmin(np.abs(flat_values)))
        if abs(flat_values[i_small]) <= margin:
            counterexample = to_p(grid[i_small])
            break
        for corner in itertools.product((0, 1), repeat=n_par):
            c = np.array(corner, dtype=bool)
            boxes.append((np.where(c, mid, a), np.where(c, b, mid)))
    well_posed = counterexample is None and proved
    lower_bound = float(lower) if well_posed else 0.0

    if dense_points is None:
        dense_points = max(3, min(101, round(1000 ** (1.0 / n_par))))
        dense_points += 1 - dense_points % 2
    axis = np.linspace(-1.0, 1.0, dense_points)
    dense = to_p(_grid([axis] * n_par))
    if counterexample is not None:
        dense = np.vstack([dense, counterexample[None]])
    smin, adet = _batched_sv(lfr, dense)
    return WellPosedness(
        well_posed=well_posed,
        is_constant_det=is_constant,
        min_abs_det=float(adet.min()),
        min_singular_value=float(smin.min()),
        lower_bound=lower_bound,
        det_degrees=tuple(degrees),
        interpolation_error=interp_err,
        counterexample=counterexample,
    )
