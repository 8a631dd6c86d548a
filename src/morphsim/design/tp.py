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

Hull types and TP Tool
----------------------
``"snnn"``
    The corner simplex ``{x >= min(X), sum(x - min(X)) <= t}`` (smallest such ``t``).  Like TP
    Tool's SNNN it only guarantees SN and NN; it is loose and basis dependent.
``"minvol"``
    A minimum-volume enclosing simplex.  With the weights written as ``w = G x + g`` (last weight
    ``1 - sum``) the volume is ``1 / (d! |det G|)``.  Stage 1 is the MVES iteration (Chan, Chi,
    Huang & Ma, IEEE TSP 2009) from the SNNN simplex: ``det`` is linear in one row, so
    maximizing ``|det|`` over one row subject to NN of all ``n_k`` points is a linear program
    (solved twice, max and min, the larger magnitude wins).  We use every pair of weights
    (vertices ``i, j`` slide along their common edge, ``w_i + w_j`` fixed), of which MVES's
    "row ``i`` against the last weight" is the subset ``j = r``.  The volume never increases;
    sweeps stop when one shrinks it by less than ``hull_rtol``.  Such block-coordinate steps
    can stall on this non-smooth problem short of a local minimum (on our test curves they stop
    5-15 % above it), so stage 2 polishes jointly: SLSQP on ``-log|det G|`` under the same
    linear NN constraints, to a KKT point.  The problem is non-convex, so this is a local
    minimum; on the tests (and 40 random restarts on real LPV data) it was also the best one
    found, and for points on a circle it reproduces the exact minimal triangle.  TP Tool's
    ``genhull`` has no minimum-volume type to our knowledge; this is our default tight hull.
``"cno"``
    Close to normal: the smallest of the weighting functions' maxima made as large as possible
    (normal = every maximum is 1).  We alternate (i) fix, for each weight, the grid point where
    it is largest and (ii) solve one LP over the whole simplex maximizing the smallest of those
    weights (then, with that fixed, their sum), starting from ``"minvol"``.  Each step is feasible
    and the objective never decreases; once it exceeds 1/2 the weight matrix is diagonally
    dominant on those points, so the simplex cannot degenerate.  TP Tool's CNO reaches the same
    property by an iterative normalization heuristic; our hull may be larger than ``"minvol"``
    (that is the trade-off: weights closer to 1 rather than the smallest volume).
TP Tool's IRNO (inverted, relaxed normal) is not implemented.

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
from scipy.optimize import linprog, minimize

from morphsim.util import bilinear_weights

__all__ = ["HOSVD", "HULLS", "TPModel", "hosvd", "tp_errors", "tp_model"]

#: Valid ``hull`` names for :func:`tp_model`.
HULLS: tuple[str, ...] = ("snnn", "minvol", "cno")

# Simplex-solver tolerances: weights are O(1), so 1e-10 is far below anything that matters and
# far above rounding; residual violations are removed afterwards by an exact affine repair.
_LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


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
        raise ValueError(f"n_param_modes={n_param_modes} must be in 1..{T.ndim} (tensor.ndim)")
    _check_finite(T)
    bases, svals, smax, ranks = [], [], [], []
    for k in range(n_param_modes):
        unfolding = np.moveaxis(T, k, 0).reshape(T.shape[k], -1)
        U, s, _ = np.linalg.svd(unfolding, full_matrices=False)
        if s[0] == 0.0:
            raise ValueError("tensor is identically zero")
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
        raise ValueError(f"unknown hull {hull!r}; valid names: {', '.join(HULLS)}")
    T = np.asarray(tensor, dtype=float)
    grids = _check_grids(grids, T)
    N = len(grids)
    if T.ndim != N + 2:
        raise ValueError(f"tensor must have shape (n_1, ..., n_{N}, rows, cols), got {T.shape}")
    if tol is not None and not 0.0 < tol < 1.0:
        raise ValueError(f"tol={tol} must be in (0, 1)")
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
        W, vol, info = _hull_weights(X, hull, hull_rtol, max_iter)
        # W lies in span(Ub) (affine in X), so Ub^T W is the exact transformation T_k.
        transforms.append(Ub.T @ W)
        weights.append(_readonly(_clean_weights(W)))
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
        raise ValueError(
            f"points (m, N) and samples (m, rows, cols) expected, got {P.shape}, {S.shape}"
        )
    norms = np.linalg.norm(S, axis=(1, 2))
    if np.any(norms == 0.0):
        raise ValueError(f"sample {int(np.argmin(norms))} is zero: relative error undefined")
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
        raise ValueError(f"tensor has non-finite entries; first at index {index}: {T[index]}")


def _check_grids(grids, T: np.ndarray) -> list[np.ndarray]:
    out = []
    for k, grid in enumerate(grids):
        g = np.asarray(grid, dtype=float)
        if g.ndim != 1 or g.size < 2:
            raise ValueError(f"grid {k} needs at least 2 points (1-D), got shape {g.shape}")
        if not np.all(np.isfinite(g)) or np.any(np.diff(g) <= 0):
            raise ValueError(f"grid {k} must be finite and strictly increasing")
        if k >= T.ndim or T.shape[k] != g.size:
            raise ValueError(f"grid {k} has {g.size} points but tensor shape is {T.shape}")
        out.append(g)
    if not out:
        raise ValueError("at least one parameter grid is needed")
    return out


def _choose_keep(keep, tol, dec: HOSVD, sizes) -> list[int]:
    N = len(sizes)
    if keep is None or isinstance(keep, int | np.integer):
        keep = [keep] * N
    keep = list(keep)
    if len(keep) != N:
        raise ValueError(f"keep has {len(keep)} entries for {N} parameter modes")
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
            raise ValueError(f"mode {k}: keep={req} must be >= 1")
        if req > n:
            raise ValueError(f"mode {k}: keep={req} exceeds the grid size {n}")
        if req > rank:
            raise ValueError(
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


def _weights(X: np.ndarray, G: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Barycentric weights ``[G x + g, 1 - sum]`` of the rows of ``X``."""
    Wd = X @ G.T + g
    return np.column_stack([Wd, 1.0 - Wd.sum(axis=1)])


def _nn_repair(X, G, g) -> tuple[np.ndarray, np.ndarray]:
    """Remove LP-tolerance NN violations: ``W -> (W + delta) / (1 + r delta)``, still SN.

    This is the affine map ``W (I + delta 11^T) / (1 + r delta)``, i.e. a slightly larger simplex.
    """
    delta = max(0.0, -float(_weights(X, G, g).min()))
    if delta == 0.0:
        return G, g
    s = 1.0 + (G.shape[0] + 1) * delta
    return G / s, (g + delta) / s


def _clean_weights(W: np.ndarray) -> np.ndarray:
    """Clip rounding-level negatives and renormalize rows, so NN holds exactly."""
    if W.min() < -1e-9:
        raise RuntimeError(f"internal error: weight {W.min():.3g} < 0 after the hull step")
    W = np.clip(W, 0.0, None)
    return W / W.sum(axis=1, keepdims=True)


def _volume(G: np.ndarray) -> float:
    d = G.shape[0]
    return 1.0 / (math.factorial(d) * abs(float(np.linalg.det(G))))


def _hull_weights(X: np.ndarray, hull: str, rtol: float, max_iter: int):
    """SN/NN weights of the points ``X`` (rows), the simplex volume and a convergence record."""
    n, d = X.shape
    if d == 0:  # one weighting function: the constant 1
        return np.ones((n, 1)), 1.0, {}
    G, g = _snnn(X)
    info = {"volume_snnn": _volume(G)}
    if hull in ("minvol", "cno"):
        G, g, info["lp_sweeps"] = _minvol(X, G, g, rtol, max_iter)
        info["volume_lp"] = _volume(G)
        if d > 1:  # for d = 1 the LP already gives the exact [min, max] interval
            G, g, info["polish_iterations"] = _polish(X, G, g, max_iter)
        info["volume_minvol"] = _volume(G)
    if hull == "cno":
        G, g, info["cno_rounds"] = _cno(X, G, g, rtol, max_iter)
    W = _weights(X, G, g)
    info["volume"] = _volume(G)
    info["min_of_max_weight"] = float(W.max(axis=0).min())
    return W, _volume(G), info


def _snnn(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corner simplex: ``w_i = (x_i - min x_i) / t``, last weight ``1 - sum``."""
    lo = X.min(axis=0)
    t = float((X - lo).sum(axis=1).max())
    d = X.shape[1]
    return np.eye(d) / t, -lo / t


def _minvol(X, G, g, rtol: float, max_iter: int):
    """Minimum-volume enclosing simplex by cyclic pairwise LP steps (MVES generalized).

    With the full barycentric matrix ``H`` (``w = H [x; 1]``, ``det H = det G``), a step changes
    rows ``i`` and ``j`` keeping ``w_i + w_j`` (hence SN): vertices ``i`` and ``j`` slide along
    their common edge line.  Adding row ``i`` to row ``j`` leaves ``det`` unchanged, so ``det`` is
    linear in the new row ``i`` and the step is an LP.  MVES (Chan et al. 2009) is the subset
    ``j = r``; using every pair lets all edges move and escapes some of its stalls.
    """
    n, d = X.shape
    r = d + 1
    A = np.column_stack([X, np.ones(n)])  # w_i(x_p) = A[p] @ H[i]
    A_ub = np.vstack([-A, A])
    H = np.vstack([np.column_stack([G, g]), np.append(-G.sum(axis=0), 1.0 - g.sum())])
    pairs = [(i, j) for i in range(r) for j in range(i + 1, r)]
    sweeps = 0
    while sweeps < max_iter:
        sweeps += 1
        gain = 1.0
        for i, j in pairs:
            pair_sum = H[i] + H[j]
            M = H.copy()
            M[j] = pair_sum
            # det(H with rows i, j = z, pair_sum - z) / det(H) = z @ inv(M)[:, i]; 1 now.
            c = np.linalg.inv(M)[:, i]
            b_ub = np.concatenate([np.zeros(n), A @ pair_sum])  # 0 <= w_i <= w_i + w_j
            best_ratio, best_z = 1.0, None
            for sign in (1.0, -1.0):
                res = linprog(
                    -sign * c,
                    A_ub=A_ub,
                    b_ub=b_ub,
                    bounds=(None, None),
                    method="highs",
                    options=_LP_OPTIONS,
                )
                if res.status == 0 and abs(c @ res.x) > abs(best_ratio):
                    best_ratio, best_z = float(c @ res.x), res.x
            if best_z is None or abs(best_ratio) <= 1.0 + 1e-12:
                continue
            H_new = H.copy()
            H_new[i], H_new[j] = best_z, pair_sum - best_z
            G_new, g_new = _nn_repair(X, H_new[:d, :d], H_new[:d, d])
            ratio = abs(np.linalg.det(G_new) / np.linalg.det(H[:d, :d]))
            if ratio > 1.0:  # the NN repair could in principle eat a tiny gain
                H = np.vstack(
                    [np.column_stack([G_new, g_new]), np.append(-G_new.sum(0), 1 - g_new.sum())]
                )
                gain *= ratio
        if gain - 1.0 <= rtol:
            break
    return H[:d, :d].copy(), H[:d, d].copy(), sweeps


def _polish(X, G, g, max_iter: int):
    """Joint local refinement of the simplex: SLSQP on ``-log|det G|`` under NN of all points.

    The pairwise LP steps are block-coordinate ascent on a non-smooth problem and can stall
    at a point that is not a local minimum; this smooth problem (linear constraints) is solved
    to a KKT point from there.  Returns ``(G, g, iterations)``; unchanged if nothing better.
    """
    n, d = X.shape
    A = np.column_stack([X, np.ones(n)])
    # Constraints in z = [G | g] (row-major): the first d weights and the last one are >= 0.
    jac = np.vstack([np.kron(np.eye(d), A), -np.tile(A, (1, d))])
    offset = np.concatenate([np.zeros(d * n), np.ones(n)])

    def objective(z):
        Gz = z.reshape(d, d + 1)[:, :d]
        sign, logdet = np.linalg.slogdet(Gz)
        if sign == 0:
            return np.inf, np.zeros_like(z)
        grad = np.column_stack([np.linalg.inv(Gz).T, np.zeros(d)])
        return -logdet, -grad.ravel()

    z0 = np.column_stack([G, g]).ravel()
    res = minimize(
        objective,
        z0,
        jac=True,
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda z: jac @ z + offset, "jac": lambda z: jac}],
        options={"maxiter": max_iter, "ftol": 1e-13},
    )
    H = res.x.reshape(d, d + 1)
    G_new, g_new = _nn_repair(X, H[:, :d].copy(), H[:, d].copy())
    if not np.all(np.isfinite(G_new)) or abs(np.linalg.det(G_new)) <= abs(np.linalg.det(G)):
        return G, g, int(res.nit)
    return G_new, g_new, int(res.nit)


def _cno(X, G, g, rtol: float, max_iter: int):
    """Alternating max-min of the weights' maxima (see module docstring), from ``(G, g)``."""
    n, d = X.shape
    r = d + 1
    A = np.column_stack([X, np.ones(n)])
    nz = d * (d + 1)  # variables: rows [G[i], g[i]] stacked, then t
    # NN of the first d weights and of the last one (1 - sum >= 0), for every point.
    nn = np.vstack([-np.kron(np.eye(d), A), np.tile(A, (1, d))])
    nn = np.column_stack([nn, np.zeros(nn.shape[0])])
    nn_b = np.concatenate([np.zeros(d * n), np.ones(n)])

    def score(G, g):
        """(smallest, mean) of the weights' maxima over the points: compared lexicographically."""
        m = _weights(X, G, g).max(axis=0)
        return float(m.min()), float(m.mean())

    def rep_rows(a):
        """Rows giving -w_i(x_{a_i}) (and for the last weight, its sum part) per vertex."""
        rows = np.zeros((r, nz))
        for i in range(d):
            rows[i, i * (d + 1) : (i + 1) * (d + 1)] = -A[a[i]]
        rows[d, :] = np.tile(A[a[d]], d)  # w_last = 1 - (this row) @ z
        return rows

    best = score(G, g)
    rounds = 0
    while rounds < max_iter:
        rounds += 1
        a = _weights(X, G, g).argmax(axis=0)
        rows = rep_rows(a)
        # t <= w_i(x_{a_i}) for every vertex i, i.e. t + rows @ z <= (0 or 1).
        t_rows = np.column_stack([rows, np.ones(r)])
        t_b = np.append(np.zeros(d), 1.0)
        c = np.zeros(nz + 1)
        c[-1] = -1.0
        res = linprog(
            c,
            A_ub=np.vstack([nn, t_rows]),
            b_ub=np.concatenate([nn_b, t_b]),
            bounds=(None, None),
            method="highs",
            options=_LP_OPTIONS,
        )
        if res.status != 0:
            break
        t_star = res.x[-1]
        # Second stage: keep the worst maximum, raise the others (their sum) as far as possible.
        c2 = np.append(rows.sum(axis=0), 0.0)  # minimizing this maximizes the sum of w_i(x_{a_i})
        bounds = [(None, None)] * nz + [(t_star - 1e-9, None)]
        res2 = linprog(
            c2,
            A_ub=np.vstack([nn, t_rows]),
            b_ub=np.concatenate([nn_b, t_b]),
            bounds=bounds,
            method="highs",
            options=_LP_OPTIONS,
        )
        improved = False
        for z in [r_.x for r_ in (res2, res) if r_.status == 0]:
            H = z[:nz].reshape(d, d + 1)
            G_new, g_new = _nn_repair(X, H[:, :d].copy(), H[:, d].copy())
            new = score(G_new, g_new)
            if abs(np.linalg.det(G_new)) < 1e-12 * abs(np.linalg.det(G)):
                continue  # degenerate; impossible once the score exceeds 1/2
            # Lexicographic (worst maximum, then mean maximum), never worse than before.
            if new[0] > best[0] + rtol or (new[0] >= best[0] and new[1] > best[1] + rtol):
                G, g, best, improved = G_new, g_new, new, True
                break
        if not improved:
            break
    return G, g, rounds


def _as_points(p, N: int) -> tuple[np.ndarray, bool]:
    P = np.asarray(p, dtype=float)
    if P.ndim == 0 and N == 1:
        return P.reshape(1, 1), True
    if P.ndim == 1 and P.size == N:
        return P[None, :], True
    if P.ndim == 2 and P.shape[1] == N:
        return P, False
    raise ValueError(f"points must have shape ({N},) or (m, {N}), got {P.shape}")
