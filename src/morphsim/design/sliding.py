"""Sliding surfaces: the paper's integral surface (eqs. 45-51) and the conventional SMC baseline.

Integral sliding surface
------------------------
``s = -E x + F int(e)``, ``e = C x - y_ref`` (eq. 26). The equivalent control that holds
``s' = 0`` (eq. 46, w = 0) is ``u_eq = (E B)^-1 [(-E A + F C) x - F y_ref]``; it reproduces the
state feedback ``u = K x`` of the H-infinity design when ``E (A + B K) = F C`` (eq. 49). The
printed solution (eq. 50) ``(A + B K)^-1 F C`` is 7x7 and cannot be formed; the surface is
``E = F C (A + B K)^-1`` (2x7), see :func:`integral_surface`.

Conventional SMC baseline (a reconstruction of the paper's ref. [7])
--------------------------------------------------------------------
A linear surface ``s = S x`` with one fixed ``S`` for the whole envelope, from Choi's LMI: with a
fixed nominal input matrix ``B_bar`` and ``N`` an orthonormal basis of ``null(B_bar^T)``, a
common ``X > 0`` with ``N^T (A_i X + X A_i^T + 2 a X) N < 0`` at every vertex makes the
sliding dynamics of every convex combination of the vertices (with input matrix ``B_bar``)
decay faster than ``a``; then ``S = (B_bar^T X^-1 B_bar)^-1 B_bar^T X^-1`` (``S B_bar = I``).

Why the surface cannot use the integral states (an obstruction of this plant, proved here)
-----------------------------------------------------------------------------------------
The integral states do not feed back: columns 6-7 of ``A`` are zero and rows 6-7 of ``B`` are
zero. Let ``phi(p) = det [A(p)[:, :5], B(p)]`` (:func:`integral_determinant`); ``phi = 0`` iff
``(A, B)`` is uncontrollable at ``s = 0``. Expanding along the integral rows,
``phi = -V0 det J`` with ``J`` the level-flight trim Jacobian of ``(Vdot, alphadot, qdot)`` with
respect to ``(alpha = theta, delta_e, delta_T)``: no independent steady V and h can be held
where ``J`` is singular. With ``K_I = K[:, 5:]`` and ``S_I = S[:, 5:]``, exactly (block
factorizations, checked in the tests):

* ``det(A + B K) = phi det(K_I)``;
* ``det(M) = phi det(S_I) / det(S B)``, ``M`` the 5x5 sliding dynamics on ``null(S)``;
* ``E B = F K_I^-1`` for ``E = F C (A + B K)^-1``.

A Hurwitz matrix of odd order has a negative determinant. On the aircraft ``phi`` changes sign
along the curve from about (0.7, 0) to (0.5, 0.8) where the alpha and elevator columns of the
lift and moment polynomials are parallel (the band without trim). Hence no fixed gain ``K`` and
no fixed surface ``S`` with ``S_I`` nonsingular can be stable on both sides of the curve (the
classical integral-controllability condition, sign of the DC-gain determinant); on the curve
itself ``det(A + B K) = 0`` for every ``K``. A continuous stabilizing ``K(p)`` must make ``K_I``
singular on the curve, where then ``E B = F K_I^-1`` blows up; a pointwise design (LQR, say)
instead jumps there. For the vertex LMI the same fact shows up as: ``det [A_i[:, :5], B_bar]``
changes sign between vertices, so some convex combination ``A_c`` of the vertices has
``(A_c, B_bar)`` uncontrollable at 0, its sliding dynamics keep a pole at 0 for every ``X``,
and the LMI is infeasible for every ``decay >= 0`` (on the aircraft it was feasible for every
``decay < 0`` tried, down to -1e-4, with ``cond(X)`` growing as ``decay -> 0``).

The defensible baseline is therefore the conventional SMC on the five physical states
``[V, alpha, q, theta, h]`` (``states=PHYSICAL_STATES``): ``S`` has zero integral columns, the
integrals are outputs that do not feed back, and the 3 physical sliding poles are checked over
the envelope with the true ``B(p)`` (:func:`sliding_dynamics_check`). The LMI certifies the
sliding dynamics only with ``B_bar``: the direction of the elevator column of ``B(p)`` varies,
so the check on the true samples is part of the design. On the 12 TP vertices the physical-state
LMI is feasible for large decays, but the true samples stay stable only up to about
``decay = 0.3`` (``B_bar='mean'``) or 0.5 (``'maxmin'``); from ``decay = 1`` points near
(0.7, 0.1) have unstable sliding poles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import null_space

from morphsim.errors import InputError
from morphsim.records import value_equality

__all__ = [
    "DEGREE_INPUT_SCALE",
    "DEGREE_STATE_SCALE",
    "INTEGRAL_STATES",
    "PHYSICAL_STATES",
    "SMCSurface",
    "SlidingCheck",
    "SurfaceChecks",
    "equivalent_control",
    "integral_determinant",
    "integral_surface",
    "sliding_dynamics_check",
    "smc_surface",
    "surface_checks",
]

#: The aircraft's physical states [dV, dalpha, dq, dtheta, dh]; 5 and 6 are the error integrals.
PHYSICAL_STATES = (0, 1, 2, 3, 4)
INTEGRAL_STATES = (5, 6)
#: Angles in degree-sized units inside the LMI (x_phys = diag(scale) x_scaled).
DEGREE_STATE_SCALE = np.array([1.0, math.pi / 180, math.pi / 180, math.pi / 180, 1.0, 1.0, 1.0])
DEGREE_INPUT_SCALE = np.array([math.pi / 180, 1.0])


def _finite(name: str, M: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(M)):
        raise InputError(f"{name} has non-finite entries")
    return M


def _plant(A, B) -> tuple[np.ndarray, np.ndarray]:
    A = _finite("A", np.asarray(A, dtype=float))
    B = _finite("B", np.asarray(B, dtype=float))
    if A.ndim < 2 or A.shape[-1] != A.shape[-2]:
        raise InputError(f"A must be (..., n, n); got shape {A.shape}")
    if B.ndim < 2 or B.shape[-2] != A.shape[-1]:
        raise InputError(f"B must be (..., {A.shape[-1]}, m) for A {A.shape}; got {B.shape}")
    return A, B


# Integral sliding surface ------------------------------------------------------------------------
def integral_surface(
    A: ArrayLike, B: ArrayLike, K: ArrayLike, C: ArrayLike, F: ArrayLike | None = None
) -> np.ndarray:
    """The integral surface ``E = F C (A + B K)^-1`` of eq. (49), vectorized over a grid.

    Parameters
    ----------
    A, B : array_like
        Plant, ``(..., n, n)`` and ``(..., n, m)``.
    K : array_like
        State feedback ``u = K x``, ``(..., m, n)`` (broadcast against the grid).
    C : array_like
        Output of the integrated errors, ``(m, n)`` (eq. 21).
    F : array_like, optional
        Weighting ``(m, m)``; the identity (eq. 70 with its misprint corrected) when omitted.

    Returns
    -------
    numpy.ndarray
        ``E`` of shape ``(..., m, n)``, satisfying ``E (A + B K) = F C``.

    Raises
    ------
    ValueError
        On bad shapes, non-finite entries or a singular ``A + B K`` (no surface exists there).
    """
    A, B = _plant(A, B)
    n, m = A.shape[-1], B.shape[-1]
    K = _finite("K", np.asarray(K, dtype=float))
    C = _finite("C", np.asarray(C, dtype=float))
    if K.shape[-2:] != (m, n):
        raise InputError(f"K must end in ({m}, {n}); got shape {K.shape}")
    if C.shape != (m, n):
        raise InputError(f"C must be ({m}, {n}) (one integrated error per input); got {C.shape}")
    F = np.eye(m) if F is None else _finite("F", np.asarray(F, dtype=float))
    if F.shape != (m, m):
        raise InputError(f"F must be ({m}, {m}); got shape {F.shape}")
    Acl = A + B @ K
    cond = np.linalg.cond(Acl)
    if np.any(~np.isfinite(cond)) or np.any(cond > 1e15):
        raise InputError(
            "A + B K is singular at some point (condition number "
            f"{np.max(cond):.3g}): E = F C (A + B K)^-1 does not exist there"
        )
    FC = np.broadcast_to(F @ C, (*Acl.shape[:-2], m, n))
    # E Acl = FC  <=>  Acl^T E^T = (FC)^T: one batched solve, no explicit inverse.
    return np.swapaxes(np.linalg.solve(np.swapaxes(Acl, -1, -2), np.swapaxes(FC, -1, -2)), -1, -2)


@value_equality
@dataclass(frozen=True)
class SurfaceChecks:
    """Result of :func:`surface_checks`."""

    min_sigma_EB: float  # min over the grid of sigma_min(E B)
    min_sigma_EB_index: tuple[int, ...]
    max_cond_EB: float  # max over the grid of cond(E B)
    max_residual: float  # max ||E (A + B K) - F C||_2
    max_relative_residual: float  # the same divided by ||E|| ||A + B K|| + ||F C||
    sigma_EB: np.ndarray = field(repr=False)  # per point
    E: np.ndarray = field(repr=False)


def surface_checks(
    A_grid: ArrayLike,
    B_grid: ArrayLike,
    K_grid: ArrayLike,
    C: ArrayLike,
    F: ArrayLike | None = None,
) -> SurfaceChecks:
    """Existence conditions of the integral surface over a grid: ``E B`` nonsingular, matching.

    ``sigma_min(E B) > 0`` is Theorem 1's requirement that ``E B`` be invertible; the residual
    ``E (A + B K) - F C`` shows that eq. (49) holds. Note ``E B = F K_I^-1`` exactly (module
    notes), so ``sigma_min(E B) = 1 / sigma_max(K_I F^-1)`` when ``F = I``.

    Parameters
    ----------
    A_grid, B_grid, K_grid, C, F
        As for :func:`integral_surface`.

    Returns
    -------
    SurfaceChecks
    """
    A, B = _plant(A_grid, B_grid)
    E = integral_surface(A, B, K_grid, C, F)
    K = np.broadcast_to(np.asarray(K_grid, dtype=float), (*A.shape[:-2], *E.shape[-2:]))
    m = B.shape[-1]
    F = np.eye(m) if F is None else np.asarray(F, dtype=float)
    Acl = A + B @ K
    FC = F @ np.asarray(C, dtype=float)
    res = np.linalg.norm(E @ Acl - FC, ord=2, axis=(-2, -1))
    scale = np.linalg.norm(E, 2, axis=(-2, -1)) * np.linalg.norm(Acl, 2, axis=(-2, -1))
    scale = scale + np.linalg.norm(FC, 2)
    sv = np.linalg.svd(E @ B, compute_uv=False)
    sigma = sv[..., -1]
    k = int(np.argmin(sigma.reshape(-1)))
    return SurfaceChecks(
        min_sigma_EB=float(sigma.reshape(-1)[k]),
        min_sigma_EB_index=tuple(int(i) for i in np.unravel_index(k, sigma.shape)),
        max_cond_EB=float(np.max(sv[..., 0] / sigma)),
        max_residual=float(np.max(res)),
        max_relative_residual=float(np.max(res / scale)),
        sigma_EB=sigma,
        E=E,
    )


def equivalent_control(
    E: ArrayLike,
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    F: ArrayLike | None,
    x: ArrayLike,
    y_ref: ArrayLike | None = None,
    w: ArrayLike | None = None,
    B2: ArrayLike | None = None,
) -> np.ndarray:
    """Equivalent control of eq. (46): ``(E B)^-1 [(-E A + F C) x - E B2 w - F y_ref]``.

    Parameters
    ----------
    E : array_like
        Surface ``(m, n)`` (or ``(..., m, n)`` with matching ``A``, ``B``).
    A, B, C : array_like
        Plant and integrated output, ``(n, n)``, ``(n, m)``, ``(m, n)``.
    F : array_like or None
        Weighting ``(m, m)``; identity if None.
    x : array_like
        State ``(..., n)``.
    y_ref : array_like, optional
        Output reference ``(..., m)``; zero if omitted.
    w, B2 : array_like, optional
        Disturbance and its input matrix; omitted (w = 0, Remark 2) unless both are given.

    Returns
    -------
    numpy.ndarray
        ``u_eq`` of shape ``(..., m)``; equal to ``K x - (E B)^-1 F y_ref`` when
        ``E (A + B K) = F C``.
    """
    E = _finite("E", np.asarray(E, dtype=float))
    A, B = _plant(A, B)
    m, n = E.shape[-2:]
    if B.shape[-1] != m or A.shape[-1] != n:
        raise InputError(f"E {E.shape} does not match A {A.shape} and B {B.shape}")
    C = np.asarray(C, dtype=float)
    F = np.eye(m) if F is None else np.asarray(F, dtype=float)
    x = _finite("x", np.asarray(x, dtype=float))
    if x.shape[-1] != n:
        raise InputError(f"x must end in {n}; got shape {x.shape}")
    EB = E @ B
    if np.any(np.linalg.cond(EB) > 1e15):
        raise InputError("E B is singular: the equivalent control does not exist (Theorem 1)")
    rhs = ((F @ C - E @ A) @ x[..., None])[..., 0]
    if y_ref is not None:
        rhs = rhs - (F @ np.asarray(y_ref, dtype=float)[..., None])[..., 0]
    if w is not None and B2 is not None:
        Ew = E @ np.asarray(B2, dtype=float) @ np.asarray(w, dtype=float)[..., None]
        rhs = rhs - Ew[..., 0]
    return np.linalg.solve(EB, rhs[..., None])[..., 0]


# Structural obstruction --------------------------------------------------------------------------
def integral_determinant(
    A: ArrayLike, B: ArrayLike, integral_states: Sequence[int] = INTEGRAL_STATES
) -> np.ndarray:
    """``phi = det [A[:, others], B]``: zero iff ``(A, B)`` is uncontrollable at ``s = 0``.

    For states that do not feed back (zero columns of ``A``), one per input, this determinant
    is the plant's steady-state (trim) determinant; ``det(A + B K) = phi det(K[:, I])`` and the
    sliding dynamics satisfy ``det(M) = phi det(S[:, I]) / det(S B)`` (module notes), so its
    sign change over the envelope decides what a fixed gain or surface can stabilize.

    Parameters
    ----------
    A, B : array_like
        ``(..., n, n)``, ``(..., n, m)``.
    integral_states : sequence of int
        The ``m`` states whose columns of ``A`` are zero.

    Returns
    -------
    numpy.ndarray
        ``phi`` over the leading axes (the grid).
    """
    A, B = _plant(A, B)
    n, m = A.shape[-1], B.shape[-1]
    idx = np.asarray(integral_states, dtype=int)
    if idx.size != m:
        raise InputError(f"need one integral state per input ({m}); got {tuple(idx)}")
    if np.any(A[..., :, idx] != 0.0):
        raise InputError(f"columns {tuple(idx)} of A are not zero: they are not pure integrators")
    others = np.setdiff1d(np.arange(n), idx)
    grid = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    Ao = np.broadcast_to(A[..., :, others], (*grid, n, n - m))
    return np.linalg.det(np.concatenate([Ao, np.broadcast_to(B, (*grid, n, m))], axis=-1))


def _sign_change(values: np.ndarray) -> tuple[int, int] | None:
    """Indices of a positive and a negative entry, if both exist."""
    flat = values.reshape(-1)
    pos, neg = np.flatnonzero(flat > 0), np.flatnonzero(flat < 0)
    if pos.size and neg.size:
        return int(pos[np.argmax(flat[pos])]), int(neg[np.argmin(flat[neg])])
    return None


# Conventional sliding surface (SMC baseline) -----------------------------------------------------
@value_equality
@dataclass(frozen=True)
class SMCSurface:
    """A fixed sliding surface ``s = S x`` designed at polytope vertices (:func:`smc_surface`).

    ``S`` (m x n, physical units, ``S B_bar = I``, zero columns outside ``states``); ``X`` the
    Lyapunov matrix of the LMI in the scaled coordinates of ``states``; ``status`` the solver
    status; ``sliding_poles_worst`` the largest real part of the sliding poles over the vertices
    with each vertex's own ``B_i``, ``sliding_poles_worst_nominal`` the same with ``B_bar`` (what
    the LMI certifies: ``<= -decay``).
    """

    S: np.ndarray
    X: np.ndarray
    status: str
    sliding_poles_worst: float
    sliding_poles_worst_nominal: float
    B_bar: np.ndarray
    states: tuple[int, ...]
    decay: float
    cond_X: float
    min_sigma_SB_vertices: float  # in the scaled input units, where S_s B_bar_s = I
    vertex_poles: np.ndarray = field(repr=False)  # (k, len(states) - m), with each B_i


def _scaling(scaling, n: int, m: int, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if scaling is None:
        return np.ones(states.size), np.ones(m)
    if isinstance(scaling, str):
        if scaling != "degrees":
            raise InputError(f"unknown scaling {scaling!r}; use 'degrees', None or (tx, tu)")
        if (n, m) != (7, 2):
            raise InputError(f"'degrees' scaling is for the 7-state, 2-input aircraft; got {n, m}")
        return DEGREE_STATE_SCALE[states], DEGREE_INPUT_SCALE
    tx, tu = (np.asarray(v, dtype=float) for v in scaling)
    if tx.shape != (n,) or tu.shape != (m,) or np.any(tx <= 0) or np.any(tu <= 0):
        raise InputError(f"scaling must be positive vectors of lengths ({n}, {m})")
    return tx[states], tu


def _check_states(A: np.ndarray, states, n: int) -> np.ndarray:
    idx = np.arange(n) if states is None else np.unique(np.asarray(states, dtype=int))
    if idx.size == 0 or idx.min() < 0 or idx.max() >= n:
        raise InputError(f"states {states!r} must be indices in [0, {n})")
    dropped = np.setdiff1d(np.arange(n), idx)
    if dropped.size and np.any(A[..., idx[:, None], dropped[None, :]] != 0.0):
        raise InputError(
            f"states {tuple(int(i) for i in dropped)} feed back into the kept states (nonzero "
            "A[kept, dropped]); a surface that ignores them cannot be checked on the kept ones"
        )
    return idx


def _sliding_poles(S: np.ndarray, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sliding poles and sigma_min(S B), vectorized over the leading axes of A, B (or S).

    ``A_eq = (I - B (S B)^-1 S) A`` maps into ``null(S)``, which it leaves invariant; with ``W``
    an orthonormal basis of ``null(S)`` (from the SVD of S), ``A_eq W = W M`` and
    ``M = W^T A_eq W`` carries the ``n - m`` sliding poles. The other ``m`` eigenvalues of
    ``A_eq`` are structural zeros (in the basis ``[W, B]`` it is ``[[M, *], [0, 0]]``): the
    directions off the manifold, governed by the reaching law, not by ``A_eq``.
    """
    m = S.shape[-2]
    W = np.swapaxes(np.linalg.svd(S, full_matrices=True)[2][..., m:, :], -1, -2)
    SB = S @ B
    Aeq = A - B @ np.linalg.solve(SB, S @ A)
    M = np.swapaxes(W, -1, -2) @ Aeq @ W
    return np.linalg.eigvals(M), np.linalg.svd(SB, compute_uv=False)[..., -1]


def smc_surface(
    vertex_A: ArrayLike,
    vertex_B: ArrayLike,
    decay: float = 0.3,
    scaling: str | tuple[ArrayLike, ArrayLike] | None = "degrees",
    states: Sequence[int] | None = None,
    B_bar: str | ArrayLike = "mean",
    margin: float = 1e-6,
    kappa_max: float = 1e8,
) -> SMCSurface:
    """Fixed sliding surface from Choi's LMI at the vertices (the SMC baseline, ref. [7]).

    Solves, in scaled coordinates (``x_phys = diag(tx) x``, ``u_phys = diag(tu) u``), for
    ``I <= X <= kappa I`` with ``kappa`` minimal (a well-conditioned ``X``) and
    ``N^T (A_i X + X A_i^T + 2 decay X) N / ||A_i|| <= -margin I`` at every vertex, then
    ``S = (B_bar^T X^-1 B_bar)^-1 B_bar^T X^-1``, mapped back to physical units and normalized
    so that ``S B_bar = I``. Afterwards the LMIs and ``X > 0`` are rechecked with numpy, and the
    sliding poles of every vertex with its own ``B_i`` are reported.

    Parameters
    ----------
    vertex_A, vertex_B : array_like
        Vertex systems ``(k, n, n)``, ``(k, n, m)`` (the TP vertices, or any sample set).
    decay : float
        Required decay rate of the nominal sliding dynamics, 1/s. ``decay < 0`` only bounds
        their growth (use it to measure how far from feasible a problem is).
    scaling : 'degrees', None or (tx, tu)
        State and input scaling inside the LMI; 'degrees' puts angles in degree-sized units.
    states : sequence of int, optional
        States the surface uses (default: all; on the aircraft that is infeasible for
        ``decay >= 0``, see the module notes). Dropped states must not feed back into the kept
        ones; ``PHYSICAL_STATES`` gives the conventional surface without the error integrals.
    B_bar : 'mean', 'maxmin' or array_like
        Nominal input matrix: the mean of the vertex ``B``; or, of the mean and each vertex ``B``,
        the one whose surface maximizes the smallest ``sigma_min(S B_i)`` in the scaled input
        units (one LMI each); or a given ``(n, m)`` matrix.
    margin : float
        Strictness margin of the (normalized) LMIs.
    kappa_max : float
        Bound on ``cond(X)``.

    Returns
    -------
    SMCSurface

    Raises
    ------
    ValueError
        On bad inputs, or if the LMI is infeasible: the message has the solver status and a
        hint; when ``det [A_i[:, others], B_bar]`` changes sign over the vertices it explains
        the zero-frequency obstruction (module notes).
    """
    A, B = _plant(vertex_A, vertex_B)
    if A.ndim != 3 or B.ndim != 3 or A.shape[0] != B.shape[0] or A.shape[0] < 1:
        raise InputError(
            f"vertex_A (k, n, n) and vertex_B (k, n, m) needed; got {A.shape}, {B.shape}"
        )
    n, m = B.shape[1:]
    if not math.isfinite(decay):
        raise InputError(f"decay = {decay!r} must be finite")
    if not (margin > 0 and kappa_max > 1):
        raise InputError(f"need margin > 0 and kappa_max > 1; got {margin!r}, {kappa_max!r}")
    idx = _check_states(A, states, n)
    if m >= idx.size:
        raise InputError(f"a surface needs more states ({idx.size}) than inputs ({m})")
    tx, tu = _scaling(scaling, n, m, idx)
    As = A[:, idx[:, None], idx[None, :]] * (1.0 / tx)[:, None] * tx[None, :]
    Bs = B[:, idx, :] * (1.0 / tx)[:, None] * tu[None, :]

    if isinstance(B_bar, str):
        if B_bar == "mean":
            candidates = [Bs.mean(axis=0)]
        elif B_bar == "maxmin":
            candidates = [Bs.mean(axis=0), *Bs]
        else:
            raise InputError(f"unknown B_bar {B_bar!r}; use 'mean', 'maxmin' or an (n, m) array")
    else:
        Bb = _finite("B_bar", np.asarray(B_bar, dtype=float))
        if Bb.shape != (n, m):
            raise InputError(f"B_bar must be ({n}, {m}); got shape {Bb.shape}")
        candidates = [Bb[idx] * (1.0 / tx)[:, None] * tu[None, :]]

    best, errors = None, []
    for Bb in candidates:
        try:
            result = _choi_design(A, B, As, Bb, idx, tx, tu, decay, margin, kappa_max)
        except ValueError as exc:
            errors.append(exc)
            continue
        if best is None or result.min_sigma_SB_vertices > best.min_sigma_SB_vertices:
            best = result
    if best is None:
        raise errors[0]
    return best


def _choi_design(A, B, As, Bb, idx, tx, tu, decay, margin, kappa_max) -> SMCSurface:
    import cvxpy as cp  # heavy import, only for the design

    n, m = B.shape[1:]
    ns = idx.size
    if np.linalg.matrix_rank(Bb) < m:
        raise InputError("B_bar has rank < m: no sliding surface with S B_bar = I exists")
    N = null_space(Bb.T)
    X = cp.Variable((ns, ns), symmetric=True)
    kappa = cp.Variable()
    eye_n, eye_r = np.eye(ns), np.eye(ns - m)
    cons = [X >> eye_n, X << kappa * eye_n, kappa <= kappa_max]
    for Ai in As:
        # Normalizing by ||A_i|| keeps vertices whose entries differ by 1e3 comparable.
        Y = (N.T @ Ai @ X @ N + decay * (N.T @ X @ N)) / np.linalg.norm(Ai, 2)
        cons.append(Y + Y.T << -margin * eye_r)  # symmetric by construction
    prob = cp.Problem(cp.Minimize(kappa), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
        status = prob.status
    except cp.error.SolverError as exc:
        status = f"solver error ({exc})"
    Xv = X.value
    ok = status in ("optimal", "optimal_inaccurate") and Xv is not None
    if ok:
        Xv = 0.5 * (Xv + Xv.T)
        lmi = max(
            np.linalg.eigvalsh(N.T @ (Ai @ Xv + Xv @ Ai.T + 2 * decay * Xv) @ N).max()
            / np.linalg.norm(Ai, 2)
            for Ai in As
        )
        ok = np.linalg.eigvalsh(Xv).min() > 0 and lmi < 0
    if not ok:
        raise InputError(_infeasible_message(status, A, B, Bb, idx, tx, tu, decay))

    XiB = np.linalg.solve(Xv, Bb)
    Ss = np.linalg.solve(Bb.T @ XiB, XiB.T)  # (B^T X^-1 B)^-1 B^T X^-1
    S = np.zeros((m, n))
    S[:, idx] = Ss / tx[None, :]  # s = S_s x_s = S_s diag(1/tx) x_phys
    B_bar = np.zeros((n, m))
    B_bar[idx] = Bb * tx[:, None] / tu[None, :]
    S = np.linalg.solve(S @ B_bar, S)  # S B_bar = I in physical units
    sub = np.ix_(idx, idx)
    A_sub, B_sub, S_sub = A[:, sub[0], sub[1]], B[:, idx, :], S[:, idx]
    poles, _ = _sliding_poles(S_sub, A_sub, B_sub)
    nominal, _ = _sliding_poles(S_sub, A_sub, B_bar[idx])
    # sigma_min(S B_i) in the scaled input units (S_s B_bar_s = I): unit-fair across B_bar.
    Bs = B_sub * (1.0 / tx)[:, None] * tu[None, :]
    sig = np.linalg.svd((Ss @ Bs), compute_uv=False)[..., -1]
    return SMCSurface(
        S=S,
        X=Xv,
        status=status,
        sliding_poles_worst=float(poles.real.max()),
        sliding_poles_worst_nominal=float(nominal.real.max()),
        B_bar=B_bar,
        states=tuple(int(i) for i in idx),
        decay=float(decay),
        cond_X=float(np.linalg.cond(Xv)),
        min_sigma_SB_vertices=float(sig.min()),
        vertex_poles=poles,
    )


def _infeasible_message(status, A, B, Bb, idx, tx, tu, decay) -> str:
    msg = (
        f"sliding-surface LMI infeasible at decay = {decay:g} (solver status: {status}). "
        "Hint: lower the decay, raise kappa_max, or design on fewer vertices."
    )
    n, m = B.shape[1:]
    zero_cols = np.flatnonzero(np.all(A == 0.0, axis=(0, 1)))
    kept_zero = np.intersect1d(zero_cols, idx)
    if kept_zero.size == m and decay >= 0:
        # The zero-frequency obstruction: a sign change of det [A_i[:, others], B_bar].
        Bphys = np.zeros((n, m))
        Bphys[idx] = Bb * tx[:, None] / tu[None, :]
        sub = np.ix_(idx, idx)
        keep = np.searchsorted(idx, kept_zero)
        phi = integral_determinant(A[:, sub[0], sub[1]], Bphys[idx], tuple(keep))
        pair = _sign_change(phi)
        if pair is not None:
            msg += (
                f" Cause: det [A_i[:, non-integrator states], B_bar] changes sign between "
                f"vertices {pair[0]} and {pair[1]}, so a convex combination of the vertices "
                f"is uncontrollable at s = 0 with B_bar; its sliding dynamics keep a pole at 0 "
                f"for every X, and no decay >= 0 is feasible while the surface uses the pure "
                f"integrator states {tuple(int(i) for i in kept_zero)}. Use "
                f"states=PHYSICAL_STATES (a surface without the error integrals) or decay < 0."
            )
    return msg


@value_equality
@dataclass(frozen=True)
class SlidingCheck:
    """Result of :func:`sliding_dynamics_check` over a grid."""

    worst_real: float  # largest real part of the sliding poles over the grid
    worst_index: tuple[int, ...]
    n_unstable: int  # points with a sliding pole of real part >= 0, or with S B singular
    n_singular_SB: int  # points where S B is singular to rounding (poles NaN, max_real inf)
    min_sigma_SB: float  # smallest sigma_min(S B(p)) over the grid (see input_scale)
    min_sigma_SB_index: tuple[int, ...]
    states: tuple[int, ...]  # states whose sliding dynamics were checked
    dropped_states: tuple[int, ...]  # output integrators left out (poles at 0, no feedback)
    poles: np.ndarray = field(repr=False)  # (..., len(states) - m)
    max_real: np.ndarray = field(repr=False)  # per point
    sigma_SB: np.ndarray = field(repr=False)  # per point

    @property
    def stable(self) -> bool:
        return self.n_unstable == 0


def sliding_dynamics_check(
    S: ArrayLike,
    A_grid: ArrayLike,
    B_grid: ArrayLike,
    states: Sequence[int] | None = None,
    input_scale: ArrayLike | None = None,
) -> SlidingCheck:
    """Frozen sliding dynamics ``A_eq = (I - B (S B)^-1 S) A`` at every grid point.

    ``A_eq`` has ``m`` structural zero eigenvalues, the directions off the manifold (in the
    basis ``[W, B]``, ``W`` an orthonormal basis of ``null(S)``, it is ``[[M, *], [0, 0]]``);
    the sliding poles are the eigenvalues of ``M = W^T A_eq W``, the restriction to the
    manifold, which ``A_eq`` leaves invariant. They are computed directly, so no zero has to be
    told apart from a small pole.

    By default (``states=None``) states whose column of ``S`` and of ``A`` are zero at every
    point (error integrals that the surface ignores) are left out: they do not feed back, and
    each adds a pole at exactly 0 whatever the design; they are listed in ``dropped_states``.

    Parameters
    ----------
    S : array_like
        Surface ``(m, n)`` or, scheduled, ``(..., m, n)``.
    A_grid, B_grid : array_like
        ``(..., n, n)``, ``(..., n, m)``: the true samples, not the design vertices.
    states : sequence of int, optional
        Check the sliding dynamics of these states only (they must not depend on the others).
    input_scale : array_like, optional
        ``tu`` (m,): report ``sigma_min(diag(tu)^-1 S B diag(tu))``, i.e. ``S B`` in scaled input
        units (``DEGREE_INPUT_SCALE``: elevator in degrees), instead of physical units, where
        an elevator in radians against a throttle in percent distorts the singular values.

    Returns
    -------
    SlidingCheck
    """
    A, B = _plant(A_grid, B_grid)
    S = _finite("S", np.asarray(S, dtype=float))
    n, m = A.shape[-1], B.shape[-1]
    if S.shape[-2:] != (m, n):
        raise InputError(f"S must end in ({m}, {n}); got shape {S.shape}")
    if states is None:
        unused = np.all(S.reshape(-1, m, n) == 0.0, axis=(0, 1)) & np.all(
            A.reshape(-1, n, n) == 0.0, axis=(0, 1)
        )
        idx = np.flatnonzero(~unused)
    else:
        idx = _check_states(A, states, n)
        if np.any(np.delete(S, idx, axis=-1) != 0.0):
            raise InputError("S uses states outside `states`; include them")
    if idx.size <= m:
        raise InputError(f"too few states ({idx.size}) for {m} inputs")
    sub = np.ix_(idx, idx)
    A_sub = A[..., sub[0], sub[1]]
    B_sub = B[..., idx, :]
    S_sub = S[..., idx]
    SB = S_sub @ B_sub
    sv = np.linalg.svd(SB, compute_uv=False)
    # S B singular to rounding: no equivalent control, reported as unstable (poles NaN).
    singular = sv[..., -1] <= 1e-13 * sv[..., 0]
    grid = np.broadcast_shapes(A_sub.shape[:-2], B_sub.shape[:-2], S_sub.shape[:-2])
    B_safe = np.where(singular[..., None, None], S_sub.swapaxes(-1, -2), B_sub)
    poles, _ = _sliding_poles(S_sub, A_sub, np.broadcast_to(B_safe, (*grid, *B_sub.shape[-2:])))
    poles = np.where(singular[..., None], np.nan, poles)
    sigma = sv[..., -1]
    if input_scale is not None:
        tu = np.asarray(input_scale, dtype=float)
        if tu.shape != (m,) or np.any(tu <= 0):
            raise InputError(f"input_scale must be {m} positive numbers; got {input_scale!r}")
        SBs = SB * (1.0 / tu)[:, None] * tu[None, :]
        sigma = np.linalg.svd(SBs, compute_uv=False)[..., -1]
    sigma = np.where(singular, 0.0, sigma)
    max_real = np.where(singular, np.inf, poles.real.max(axis=-1))
    k_r = int(np.argmax(max_real.reshape(-1)))
    k_s = int(np.argmin(sigma.reshape(-1)))
    shape = max_real.shape
    return SlidingCheck(
        worst_real=float(max_real.reshape(-1)[k_r]),
        worst_index=tuple(int(i) for i in np.unravel_index(k_r, shape)),
        n_unstable=int(np.sum(max_real >= 0.0)),
        n_singular_SB=int(np.sum(singular)),
        min_sigma_SB=float(sigma.reshape(-1)[k_s]),
        min_sigma_SB_index=tuple(int(i) for i in np.unravel_index(k_s, shape)),
        states=tuple(int(i) for i in idx),
        dropped_states=tuple(int(i) for i in np.setdiff1d(np.arange(n), idx)),
        poles=poles,
        max_real=max_real,
        sigma_SB=sigma,
    )
