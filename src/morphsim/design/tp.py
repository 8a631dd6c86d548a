"""Tensor-product (TP) model transformation of a sampled LPV system.

This is the capability of Baranyi's MATLAB TP Tool (``hosvd_lpv`` + ``genhull``) in numpy/scipy.
It knows nothing about the physics: the input is any LPV system ``S(p)`` (e.g. ``[A(p) B(p)]``)
sampled on a rectangular grid of ``N >= 1`` parameters, a tensor of shape
``(n_1, ..., n_N, rows, cols)``.

Pipeline
--------
1. **HOSVD** along the ``N`` parameter modes only: ``S = C x_1 U_1 ... x_N U_N`` with orthonormal
   ``U_k`` (``n_k x m_k``).  Keeping ``r_k`` columns per mode gives the truncated model; the
   normalized singular values ``sigma / sigma_1`` of each mode unfolding tell what is dropped.
2. **Sum normalization (SN).**  Weights ``W_k = U_k T_k`` can sum to one in every row only if the
   all-ones vector lies in ``span(U_k)``.  Let ``rho_k = ||1 - P_k 1|| / ||1||`` be the relative
   residual of its orthogonal projection.  If ``rho_k`` is small we *rotate* the basis inside
   ``span(U_k) + span(1)``: the direction ``P_k 1`` is replaced by ``1 / sqrt(n_k)``, the other
   ``r_k - 1`` directions (orthogonal to ``P_k 1``, hence to ``1``) are kept.  The subspace
   turns by the angle ``asin(rho_k)``, so the projected model changes by at most
   ``rho_k ||S||_F`` (relative change ``<= rho_k``, summed over the modes).  Otherwise we
   *append* the normalized residual direction as an extra column, as TP Tool does: mode ``k``
   then has ``r_k + 1`` weighting functions and ``TPModel.sn_augmented[k]`` is True.  "Small"
   means ``rho_k <= sn_tol``; by default ``sn_tol`` is, per mode, the relative truncation error
   of that mode's unfolding ``eps_k = ||sigma_{>r_k}|| / ||sigma||`` (floor ``1e-10``), i.e. the
   rotation may cost no more than the truncation already did.  ``sn_tol=0`` always appends,
   ``sn_tol=1`` always rotates.  ``rho_k`` and ``eps_k`` are reported.
3. **Convex hull manipulation.**  After the rotation the basis is ``[1/sqrt(n_k), X_k]``; the
   rows of ``X_k`` are ``n_k`` points in the ``(r_k - 1)``-dimensional affine plane.  Any simplex
   enclosing them defines SN/NN weights: the barycentric coordinates of the points.  The hull
   types differ only in the choice of simplex.  With ``U_k`` the final (rotated or augmented)
   bases, ``C = S x_k U_k^T`` and ``T_k = U_k^T W_k`` (exact: ``W_k`` lies in ``span(U_k)``),
   the vertex systems are ``S_i = C x_k T_k^{-1}``.

The hull types (``"snnn"``, ``"minvol"``, ``"cno"``) and how they relate to TP Tool's are
described in :mod:`morphsim.design.hull`, which computes the weights.

Interpolation
-------------
``TPModel.weights_at`` interpolates the grid weights piecewise linearly per parameter and clamps
to the grid range (no extrapolation).  Interpolated rows are convex combinations of two grid
rows, so SN and NN hold exactly off the grid too.  It is first order: the error is
``O(h^2)`` for smooth weights.  Because the model is multilinear in the per-parameter weights,
``TPModel.evaluate`` equals the multilinear interpolation of the (truncated) grid model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from morphsim.design.hull import HULLS, clean_weights, hull_weights
from morphsim.errors import InputError
from morphsim.util import bilinear_weights

__all__ = ["HOSVD", "HULLS", "TPModel", "hosvd", "tp_errors", "tp_model"]


@dataclass(frozen=True, eq=False)
class HOSVD:
    """Higher-order SVD of a tensor along its leading (parameter) modes.

    Attributes
    ----------
    core : ndarray
        ``tensor x_1 U_1^T ... x_N U_N^T``, shape ``(m_1, ..., m_N, *trailing)``.
    bases : tuple of ndarray
        Orthonormal ``U_k`` of shape ``(n_k, m_k)``, ``m_k = min(n_k, prod(other dims))``.
    singular_values : tuple of ndarray
        Per mode, ``sigma / sigma_1`` of the mode-k unfolding (all ``m_k`` values).
    sigma_max : tuple of float
        Per mode, ``sigma_1`` (the scale removed above).
    ranks : tuple of int
        Numerical rank per mode: values above ``max(unfolding shape) * eps``.
    """

    core: np.ndarray
    bases: tuple[np.ndarray, ...]
    singular_values: tuple[np.ndarray, ...]
    sigma_max: tuple[float, ...]
    ranks: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class TPModel:
    """Polytopic TP model ``S(p) ~ sum_i w_i(p) S_i`` with tensor-product weights.

    Attributes
    ----------
    grids : tuple of ndarray
        The parameter grids (strictly increasing 1-D arrays).
    weights : tuple of ndarray
        Per parameter, the grid weights ``W_k`` of shape ``(n_k, r_k)``: rows sum to 1 (SN),
        entries are ``>= 0`` (NN).
    vertices : ndarray
        Vertex systems, shape ``(r_1, ..., r_N, rows, cols)``.
    singular_values : tuple of ndarray
        Full (untruncated) normalized singular values ``sigma / sigma_1`` per mode.
    hull : str
        The hull type used (one of :data:`HULLS`).
    kept : tuple of int
        Singular directions kept per mode.
    ranks : tuple of int
        Weighting functions per mode, ``r_k = kept[k] + sn_augmented[k]``.
    sn_residuals : tuple of float
        ``||1 - P_k 1|| / ||1||`` for the kept basis (before the SN fix).
    sn_augmented : tuple of bool
        True where the residual direction was appended (``rho_k > sn_tol``) rather than the
        basis rotated.
    truncation_errors : tuple of float
        ``eps_k = ||sigma_{>kept_k}|| / ||sigma||`` per mode (0 for a lossless reduction).
    simplex_volumes : tuple of float
        Volume of each mode's simplex in the orthonormal coordinates of its affine plane (same
        coordinates for every hull type, so comparable between them; 1.0 when ``r_k = 1``).
    hull_info : tuple of dict
        Per mode, how the hull step went: ``volume_snnn``, ``lp_sweeps``, ``volume_lp``,
        ``polish_iterations``, ``volume_minvol``, ``cno_rounds`` (where they apply), ``volume``
        and ``min_of_max_weight`` (1 for a normal hull).  Empty when ``r_k = 1``.

    Notes
    -----
    Vertex index convention: ``vertex_list()[i]`` is ``vertices[i_1, ..., i_N]`` with
    ``i = np.ravel_multi_index((i_1, ..., i_N), ranks)`` (C order, last parameter fastest), and
    ``flat_weights_at(p)[i] = prod_k weights_at(p)[k][i_k]``.
    """

    grids: tuple[np.ndarray, ...]
    weights: tuple[np.ndarray, ...]
    vertices: np.ndarray
    singular_values: tuple[np.ndarray, ...]
    hull: str
    kept: tuple[int, ...]
    ranks: tuple[int, ...]
    sn_residuals: tuple[float, ...]
    sn_augmented: tuple[bool, ...]
    truncation_errors: tuple[float, ...]
    simplex_volumes: tuple[float, ...]
    hull_info: tuple[dict, ...]

    @property
    def n_params(self) -> int:
        """Number of scheduling parameters ``N``."""
        return len(self.grids)

    def weights_at(self, p) -> tuple[np.ndarray, ...]:
        """Per-parameter weight vectors at ``p`` by piecewise-linear interpolation.

        Parameters
        ----------
        p : array_like
            One point, shape ``(N,)`` (a scalar when ``N == 1``), or ``m`` points ``(m, N)``.
            Coordinates outside a grid are clamped to its range.

        Returns
        -------
        tuple of ndarray
            ``N`` arrays of shape ``(r_k,)`` (one point) or ``(m, r_k)``; SN and NN exactly.
        """
        P, single = _as_points(p, self.n_params)
        out = []
        for k, (grid, W) in enumerate(zip(self.grids, self.weights, strict=True)):
            j, t = bilinear_weights(grid, P[:, k])
            t = t[:, None]
            # A convex combination of two SN/NN rows is SN/NN: no renormalization needed.
            w = (1.0 - t) * W[j] + t * W[j + 1]
            out.append(w[0] if single else w)
        return tuple(out)

    def flat_weights_at(self, p) -> np.ndarray:
        """Weights of :meth:`vertex_list` at ``p``: shape ``(R,)`` or ``(m, R)``, ``R = prod(r_k)``.

        Entry ``i = ravel_multi_index((i_1, ..., i_N), ranks)`` is ``prod_k w_k(p)[i_k]``.
        """
        P, single = _as_points(p, self.n_params)
        ws = self.weights_at(P)
        flat = ws[0]
        for w in ws[1:]:
            flat = (flat[:, :, None] * w[:, None, :]).reshape(flat.shape[0], -1)
        return flat[0] if single else flat

    def vertex_list(self) -> np.ndarray:
        """Vertex systems flattened in C order, shape ``(prod(r_k), rows, cols)``."""
        return self.vertices.reshape(-1, *self.vertices.shape[-2:])

    def evaluate(self, p) -> np.ndarray:
        """``sum_i w_i(p) S_i``: shape ``(rows, cols)`` for one point, ``(m, rows, cols)`` else."""
        P, single = _as_points(p, self.n_params)
        flat = self.flat_weights_at(P)
        Vs = self.vertex_list()
        out = (flat @ Vs.reshape(Vs.shape[0], -1)).reshape(-1, *Vs.shape[1:])
        return out[0] if single else out


def hosvd(tensor, n_param_modes: int) -> HOSVD:
    """HOSVD of ``tensor`` along its first ``n_param_modes`` modes (trailing modes untouched).

    Parameters
    ----------
    tensor : array_like
        Shape ``(n_1, ..., n_N, *trailing)``, finite, not identically zero.
    n_param_modes : int
        ``N``, the number of leading modes to decompose.

    Returns
    -------
    HOSVD
        Core, orthonormal bases, normalized singular values and numerical ranks.
    """
    T = np.asarray(tensor, dtype=float)
    if not 1 <= n_param_modes <= T.ndim:
        raise InputError(f"n_param_modes={n_param_modes} must be in 1..{T.ndim} (tensor.ndim)")
    _check_finite(T)
    bases, svals, smax, ranks = [], [], [], []
    for k in range(n_param_modes):
        unfolding = np.moveaxis(T, k, 0).reshape(T.shape[k], -1)
        U, s, _ = np.linalg.svd(unfolding, full_matrices=False)
        if s[0] == 0.0:
            raise InputError("tensor is identically zero")
        # Same threshold as numpy.linalg.matrix_rank, relative to sigma_1.
        tol = max(unfolding.shape) * np.finfo(float).eps
        bases.append(_readonly(U))
        svals.append(_readonly(s / s[0]))
        smax.append(float(s[0]))
        ranks.append(int(np.count_nonzero(s / s[0] > tol)))
    core = T
    for k, U in enumerate(bases):
        core = _mode_product(core, U.T, k)
    return HOSVD(_readonly(core), tuple(bases), tuple(svals), tuple(smax), tuple(ranks))


def tp_model(
    tensor,
    grids: Sequence,
    keep: Sequence[int | None] | int | None = None,
    tol: float | None = None,
    hull: str = "minvol",
    *,
    sn_tol: float | None = None,
    hull_rtol: float = 1e-8,
    max_iter: int = 500,
) -> TPModel:
    """TP model transformation: HOSVD, SN fix, convex-hull manipulation, vertex systems.

    Parameters
    ----------
    tensor : array_like
        Samples ``S(p)`` on the grid, shape ``(n_1, ..., n_N, rows, cols)``.
    grids : sequence of array_like
        ``N`` strictly increasing grids, ``len(grids[k]) == n_k >= 2``.
    keep : sequence of (int or None), int or None
        Singular directions to keep per mode (an int applies to all modes).  ``None`` entries
        are chosen by ``tol``, or are the numerical rank (a lossless reduction) without it.
    tol : float, optional
        Keep the normalized singular values ``> tol`` (capped at the numerical rank), ``0 < tol
        < 1``.
    hull : str
        ``"snnn"``, ``"minvol"`` (default, minimum-volume simplex) or ``"cno"``; see the module
        docstring.
    sn_tol : float, optional
        Largest relative SN residual ``rho_k`` fixed by rotating the basis; above it a column is
        added.  Default: the mode's truncation error ``eps_k`` (at least ``1e-10``).
    hull_rtol : float
        ``"minvol"``/``"cno"`` stop when a sweep improves the objective by less than this.
    max_iter : int
        Cap on ``"minvol"`` sweeps and ``"cno"`` rounds per mode.

    Returns
    -------
    TPModel

    Raises
    ------
    ValueError
        Unknown ``hull``; bad grids (fewer than 2 points, not increasing, size mismatch);
        non-finite tensor entries (the first bad index is named); ``keep`` above a mode's grid
        size or numerical rank.
    """
    if hull not in HULLS:
        raise InputError(f"unknown hull {hull!r}; valid names: {', '.join(HULLS)}")
    T = np.asarray(tensor, dtype=float)
    grids = _check_grids(grids, T)
    N = len(grids)
    if T.ndim != N + 2:
        raise InputError(f"tensor must have shape (n_1, ..., n_{N}, rows, cols), got {T.shape}")
    if tol is not None and not 0.0 < tol < 1.0:
        raise InputError(f"tol={tol} must be in (0, 1)")
    dec = hosvd(T, N)
    kept = _choose_keep(keep, tol, dec, T.shape[:N])

    weights, transforms, bases = [], [], []
    residuals, augmented, volumes, infos, truncation = [], [], [], [], []
    for k in range(N):
        s = dec.singular_values[k]
        eps = float(np.linalg.norm(s[kept[k] :]) / np.linalg.norm(s))
        Ub, rho, aug = _sn_basis(
            dec.bases[k][:, : kept[k]], max(1e-10, eps) if sn_tol is None else sn_tol
        )
        X = Ub[:, 1:]
        W, vol, info = hull_weights(X, hull, hull_rtol, max_iter)
        # W lies in span(Ub) (affine in X), so Ub^T W is the exact transformation T_k.
        transforms.append(Ub.T @ W)
        weights.append(_readonly(clean_weights(W)))
        bases.append(Ub)
        residuals.append(rho)
        augmented.append(aug)
        volumes.append(vol)
        infos.append(info)
        truncation.append(eps)

    # Core on the final (rotated/augmented) bases, then S_i = C x_k T_k^{-1}.
    vertices = T
    for k, (Ub, Tk) in enumerate(zip(bases, transforms, strict=True)):
        vertices = _mode_product(vertices, np.linalg.solve(Tk, Ub.T), k)
    return TPModel(
        grids=tuple(_readonly(g) for g in grids),
        weights=tuple(weights),
        vertices=_readonly(vertices),
        singular_values=dec.singular_values,
        hull=hull,
        kept=tuple(kept),
        ranks=tuple(W.shape[1] for W in weights),
        sn_residuals=tuple(residuals),
        sn_augmented=tuple(augmented),
        truncation_errors=tuple(truncation),
        simplex_volumes=tuple(volumes),
        hull_info=tuple(infos),
    )


def tp_errors(model: TPModel, points, samples) -> tuple[float, float]:
    """Max and mean of ``||S(p) - model(p)||_F / ||S(p)||_F`` over the given points.

    Parameters
    ----------
    model : TPModel
    points : array_like
        Shape ``(m, N)``.
    samples : array_like
        Exact ``S(p)`` at those points, shape ``(m, rows, cols)``; none may be zero.

    Returns
    -------
    (float, float)
        ``(max, mean)`` relative Frobenius errors.
    """
    P = np.asarray(points, dtype=float)
    S = np.asarray(samples, dtype=float)
    if P.ndim != 2 or S.ndim != 3 or P.shape[0] != S.shape[0]:
        raise InputError(
            f"points (m, N) and samples (m, rows, cols) expected, got {P.shape}, {S.shape}"
        )
    norms = np.linalg.norm(S, axis=(1, 2))
    if np.any(norms == 0.0):
        raise InputError(f"sample {int(np.argmin(norms))} is zero: relative error undefined")
    err = np.linalg.norm(S - model.evaluate(P), axis=(1, 2)) / norms
    return float(err.max()), float(err.mean())


# --------------------------------------------------------------------------- helpers


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _mode_product(T: np.ndarray, M: np.ndarray, k: int) -> np.ndarray:
    """``T x_k M``: mode ``k`` of size ``M.shape[1]`` becomes ``M.shape[0]``."""
    return np.moveaxis(np.tensordot(M, T, axes=(1, k)), 0, k)


def _check_finite(T: np.ndarray) -> None:
    bad = ~np.isfinite(T)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"tensor has non-finite entries; first at index {index}: {T[index]}")


def _check_grids(grids, T: np.ndarray) -> list[np.ndarray]:
    out = []
    for k, grid in enumerate(grids):
        g = np.asarray(grid, dtype=float)
        if g.ndim != 1 or g.size < 2:
            raise InputError(f"grid {k} needs at least 2 points (1-D), got shape {g.shape}")
        if not np.all(np.isfinite(g)) or np.any(np.diff(g) <= 0):
            raise InputError(f"grid {k} must be finite and strictly increasing")
        if k >= T.ndim or T.shape[k] != g.size:
            raise InputError(f"grid {k} has {g.size} points but tensor shape is {T.shape}")
        out.append(g)
    if not out:
        raise InputError("at least one parameter grid is needed")
    return out


def _choose_keep(keep, tol, dec: HOSVD, sizes) -> list[int]:
    N = len(sizes)
    if keep is None or isinstance(keep, int | np.integer):
        keep = [keep] * N
    keep = list(keep)
    if len(keep) != N:
        raise InputError(f"keep has {len(keep)} entries for {N} parameter modes")
    out = []
    for k, (req, n, rank, s) in enumerate(
        zip(keep, sizes, dec.ranks, dec.singular_values, strict=True)
    ):
        if req is None:
            # Never keep directions below the numerical rank threshold: they are noise.
            out.append(rank if tol is None else max(1, min(rank, int(np.sum(s > tol)))))
            continue
        req = int(req)
        if req < 1:
            raise InputError(f"mode {k}: keep={req} must be >= 1")
        if req > n:
            raise InputError(f"mode {k}: keep={req} exceeds the grid size {n}")
        if req > rank:
            raise InputError(
                f"mode {k}: keep={req} exceeds the numerical rank {rank} of the mode-{k} unfolding"
            )
        out.append(req)
    return out


def _sn_basis(U: np.ndarray, sn_tol: float) -> tuple[np.ndarray, float, bool]:
    """Orthonormal basis whose first column is exactly ``1/sqrt(n)`` (see module docstring)."""
    n = U.shape[0]
    one = np.full(n, 1.0 / math.sqrt(n))
    e = one - U @ (U.T @ one)
    rho = float(np.linalg.norm(e))  # ||1 - P1|| / ||1||
    augmented = rho > sn_tol and U.shape[1] < n  # a full basis already spans 1
    if augmented:
        e = e - U @ (U.T @ e)  # second Gram-Schmidt pass: e may have lost orthogonality
        U = np.column_stack([U, e / np.linalg.norm(e)])
    c = U.T @ one
    # Complete c/|c| to an orthogonal Q; U Q[:, 1:] is orthogonal to P1 and hence to 1.
    Q, _ = np.linalg.qr((c / np.linalg.norm(c))[:, None], mode="complete")
    Ub = U @ Q
    Ub[:, 0] = one  # replaces U c/|c|, which differs from it by O(rho)
    return Ub, rho, augmented


def _as_points(p, N: int) -> tuple[np.ndarray, bool]:
    P = np.asarray(p, dtype=float)
    if P.ndim == 0 and N == 1:
        return P.reshape(1, 1), True
    if P.ndim == 1 and P.size == N:
        return P[None, :], True
    if P.ndim == 2 and P.shape[1] == N:
        return P, False
    raise InputError(f"points must have shape ({N},) or (m, {N}), got {P.shape}")
