"""Linear fractional representations (LFRs) of polynomial parameter-dependent matrices.

A polynomial matrix ``P(p)`` in parameters ``p_1, ..., p_N`` (a fit of
:mod:`morphsim.design.polyfit`) is realized exactly as an upper linear fractional
transformation (:func:`lfr_from_polynomial`)::

    P(p) = M11 + M12 Lam (I - M22 Lam)^-1 M21,    Lam = diag(p_1 I_n1, ..., p_N I_nN).

The realization is then made smaller with the n-D Kalman-type reduction of D'Andrea & Khatri
(:func:`reduce_lfr`, the ``minlfr`` idea of ONERA's LFR Toolbox) and mapped to normalized
parameters ``delta_k`` in ``[-1, 1]`` (:func:`normalize_lfr`); its well-posedness over a box is
proved in :mod:`morphsim.design.wellposed`. Nothing here knows about aircraft.

Conventions: ``w = Lam z``, ``z = M21 u + M22 w``, ``y = M11 u + M12 w``; the coordinates of ``z``
and ``w`` are grouped by parameter in the order of ``parameter_names`` (block ``k`` has
``block_sizes[k]`` coordinates). Points are arrays ``(N,)`` (one) or ``(n, N)`` (many).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from morphsim.design.polyfit import (
    PolynomialFit,
    _as_bounds,
    _as_points,
    _default_names,
    _frozen_array,
)
from morphsim.errors import InputError

__all__ = [
    "LFR",
    "lfr_from_polynomial",
    "lfr_product",
    "lfr_sum",
    "normalize_lfr",
    "reduce_lfr",
]

# Batched linear algebra works on chunks of about this many float64 entries (~64 MB).
_CHUNK_ENTRIES = 8_000_000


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
            raise InputError(f"need >= 1 parameter and block sizes >= 0, got {sizes}")
        n = sum(sizes)
        m11 = np.array(self.M11, dtype=float)
        if m11.ndim != 2:
            raise InputError(f"M11 must be 2-D, got shape {m11.shape}")
        rows, cols = m11.shape
        expected = {"M12": (rows, n), "M21": (n, cols), "M22": (n, n)}
        arrays = {}
        for name, shape in expected.items():
            a = np.array(getattr(self, name), dtype=float)
            if a.size == 0 and 0 in shape:
                a = a.reshape(shape)  # empty blocks may come as [] or any empty shape
            if a.shape != shape:
                raise InputError(f"{name} must have shape {shape}, got {a.shape}")
            arrays[name] = a
        names = (
            _default_names(len(sizes))
            if self.parameter_names is None
            else tuple(self.parameter_names)
        )
        if len(names) != len(sizes):
            raise InputError(f"need {len(sizes)} parameter names, got {names}")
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
                raise InputError("I - M22 Lam is singular at one of the points") from exc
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
        raise InputError(f"parameters differ: {a.parameter_names} vs {b.parameter_names}")


def lfr_sum(a: LFR, b: LFR) -> LFR:
    """LFR of ``a(p) + b(p)`` (parallel connection; block sizes add)."""
    _check_compatible(a, b)
    if a.shape != b.shape:
        raise InputError(f"cannot add {a.shape} and {b.shape} matrices")
    return _to_lfr(_add(_from_lfr(a), _from_lfr(b)), a.parameter_names)


def lfr_product(a: LFR, b: LFR) -> LFR:
    """LFR of ``a(p) @ b(p)`` (series connection; block sizes add)."""
    _check_compatible(a, b)
    if a.shape[1] != b.shape[0]:
        raise InputError(f"cannot multiply {a.shape} by {b.shape} matrices")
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
        raise InputError(f"method must be 'horner' or 'naive', got {method!r}")
    n_par = fit.n_parameters
    if order is not None:
        order = tuple(int(k) for k in order)
        if sorted(order) != list(range(n_par)):
            raise InputError(f"order must be a permutation of 0..{n_par - 1}, got {order}")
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
# Normalization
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
        raise InputError(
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
