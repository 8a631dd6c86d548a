"""Frozen-point verification of closed loops: stability, pole region and the H-infinity norm.

:func:`hinf_norm` computes the H-infinity norm of a stable continuous-time LTI system with the
Boyd-Balakrishnan / Bruinsma-Steinbuch level-set iteration: a lower bound from the frequency
response at zero, at the poles' frequencies and on a coarse sweep; then, at ``gamma = (1 + 2 tol)``
times that bound, the imaginary-axis eigenvalues ``j w_k`` of the Hamiltonian ``H(gamma)`` are the
frequencies where ``gamma`` is a singular value of ``G(j w)``, and the response at the midpoints of
consecutive ``w_k`` raises the bound. With no imaginary eigenvalue left, the norm lies in
``[bound, (1 + 2 tol) bound]``; the iteration converges quadratically. The model's states differ
in size by 1e4 and more (m/s, rad, m, integrals), so the state coordinates are balanced
(``scipy.linalg.matrix_balance``) and the input and output scaled to unit norm before the
Hamiltonian is formed; the norm is invariant to the state similarity.
:func:`hinf_norm_sweep` is the independent cross-check: a log-spaced sweep refined around its
peaks.

:func:`verify_closed_loops` checks ``A + B K`` at every point of a grid of frozen parameters:
the largest real part of the poles (Hurwitz), the spectral radius (to compare with the sample
rate) and an optional pole region, and the norm of ``w -> z``, ``z = C x``, of the paper's
eqs. (20)-(21).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import matrix_balance
from scipy.optimize import minimize_scalar

from morphsim.control.linalg import min_damping
from morphsim.errors import ComputationError, InputError

__all__ = [
    "hinf_norm",
    "hinf_norm_sweep",
    "min_damping",
    "pole_region_flags",
    "verify_closed_loops",
]

#: Relative size of a Hamiltonian eigenvalue's real part below which it counts as imaginary.
#: Off-axis pairs near a peak are split by about sqrt(tol) |w| (tol the bisection tolerance), far
#: above this, while rounding errors of genuinely imaginary ones are far below.
_IMAG_TOL = 1e-7


# Frequency response ------------------------------------------------------------------------------
def _check_system(A, B, C, D) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise InputError(f"A must be a square matrix; got shape {A.shape}")
    n = A.shape[0]
    if B.ndim != 2 or B.shape[0] != n:
        raise InputError(f"B must be ({n}, m) for A {A.shape}; got shape {B.shape}")
    if C.ndim != 2 or C.shape[1] != n:
        raise InputError(f"C must be (p, {n}) for A {A.shape}; got shape {C.shape}")
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else np.asarray(D, dtype=float)
    if D.shape != (C.shape[0], B.shape[1]):
        raise InputError(f"D must be {(C.shape[0], B.shape[1])}; got shape {D.shape}")
    for name, M in (("A", A), ("B", B), ("C", C), ("D", D)):
        if not np.all(np.isfinite(M)):
            raise InputError(f"{name} has non-finite entries")
    return A, B, C, D


def _check_hurwitz(A: np.ndarray) -> np.ndarray:
    poles = np.linalg.eigvals(A)
    if poles.size and poles.real.max() >= 0.0:
        raise InputError(
            "A is not Hurwitz (largest real part of its eigenvalues "
            f"{poles.real.max():.3e} >= 0): the H-infinity norm of an unstable system is infinite"
        )
    return poles


def _balanced(A, B, C) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State similarity T^-1 A T, T^-1 B, C T that equalizes A's row and column norms."""
    _, (scale, _) = matrix_balance(A, permute=False, separate=True)
    return A * (1.0 / scale)[:, None] * scale[None, :], B / scale[:, None], C * scale[None, :]


def _sigma_max(A, B, C, D, w: np.ndarray) -> np.ndarray:
    """Largest singular value of G(j w) = C (j w I - A)^-1 B + D at the frequencies ``w``."""
    w = np.atleast_1d(np.asarray(w, dtype=float))
    n = A.shape[0]
    M = 1j * w[:, None, None] * np.eye(n) - A
    G = C @ np.linalg.solve(M, np.broadcast_to(B.astype(complex), (w.size, *B.shape))) + D
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def _pole_frequencies(poles: np.ndarray) -> np.ndarray:
    """Candidate peak frequencies: 0, the poles' imaginary parts and moduli."""
    return np.unique(np.concatenate([[0.0], np.abs(poles.imag), np.abs(poles)]))


def _sweep_grid(poles: np.ndarray, n: int) -> np.ndarray:
    """Log-spaced frequencies two decades beyond the poles' moduli on each side."""
    mag = np.abs(poles)
    mag = mag[mag > 0]
    lo = mag.min() if mag.size else 1.0
    hi = mag.max() if mag.size else 1.0
    return np.logspace(math.log10(lo) - 2.0, math.log10(hi) + 2.0, n)


# H-infinity norm ---------------------------------------------------------------------------------
def hinf_norm(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    D: ArrayLike | None = None,
    tol: float = 1e-6,
    max_iter: int = 60,
) -> tuple[float, float]:
    """H-infinity norm of a stable continuous LTI system by the Hamiltonian level-set iteration.

    Parameters
    ----------
    A, B, C : array_like
        State-space matrices, ``(n, n)``, ``(n, m)``, ``(p, n)``; ``A`` must be Hurwitz.
    D : array_like, optional
        Feedthrough ``(p, m)``; zero when omitted.
    tol : float
        Relative tolerance: the true norm lies in ``[norm, (1 + 2 tol) norm]``.
    max_iter : int
        Iteration limit of the level-set loop (it converges quadratically, usually in < 10).

    Returns
    -------
    norm : float
        ``max_w sigma_max(G(j w))``, attained at ``peak_frequency`` (a lower bound within ``tol``).
    peak_frequency : float
        Frequency of the peak in rad/s; ``inf`` if the supremum is ``sigma_max(D)`` at infinity.

    Raises
    ------
    ValueError
        If the shapes disagree, an entry is not finite, ``tol`` is not positive or ``A`` is not
        Hurwitz.
    """
    A, B, C, D = _check_system(A, B, C, D)
    if not (tol > 0.0 and math.isfinite(tol)):
        raise InputError(f"tol = {tol!r} must be a positive number")
    poles = _check_hurwitz(A)
    n = A.shape[0]
    sb, sc = np.linalg.norm(B, 2), np.linalg.norm(C, 2)
    d_norm = float(np.linalg.norm(D, 2)) if D.size else 0.0
    if n == 0 or sb == 0.0 or sc == 0.0:
        return d_norm, math.inf if d_norm > 0 else 0.0
    # Scaled problem: unit-norm B and C, balanced states; the norm scales back by sb * sc.
    Ab, Bb, Cb = _balanced(A, B / sb, C / sc)
    Db = D / (sb * sc)

    # Lower bound: D at infinity, then DC, the poles' frequencies and a coarse log sweep.
    candidates = np.concatenate([_pole_frequencies(poles), _sweep_grid(poles, 40)])
    values = _sigma_max(Ab, Bb, Cb, Db, candidates)
    k = int(np.argmax(values))
    lb, w_peak = float(values[k]), float(candidates[k])
    d_b = d_norm / (sb * sc)
    if d_b >= lb:
        lb, w_peak = d_b, math.inf
    if lb == 0.0:
        return 0.0, 0.0

    for _ in range(max_iter):
        gamma = (1.0 + 2.0 * tol) * lb
        w = _imaginary_axis_frequencies(Ab, Bb, Cb, Db, gamma)
        if w.size < 2:
            break  # no crossing of the level gamma: gamma is an upper bound
        # Midpoints of consecutive crossings (geometric where both are positive).
        lo, hi = w[:-1], w[1:]
        mids = np.where(lo > 0, np.sqrt(lo * hi), 0.5 * (lo + hi))
        values = _sigma_max(Ab, Bb, Cb, Db, mids)
        k = int(np.argmax(values))
        if values[k] <= lb * (1.0 + tol):
            break  # crossings without a higher midpoint: rounding at the level, converged
        lb, w_peak = float(values[k]), float(mids[k])
    else:
        raise ComputationError(f"hinf_norm: no convergence in {max_iter} iterations (lb = {lb:g})")
    return lb * sb * sc, w_peak


def _imaginary_axis_frequencies(A, B, C, D, gamma: float) -> np.ndarray:
    """Sorted non-negative w with j w an eigenvalue of the Hamiltonian H(gamma)."""
    m, p = B.shape[1], C.shape[0]
    # R = gamma^2 I - D^T D and S = gamma^2 I - D D^T are positive definite for gamma > |D|.
    R = gamma**2 * np.eye(m) - D.T @ D
    S = gamma**2 * np.eye(p) - D @ D.T
    Ar = A + B @ np.linalg.solve(R, D.T @ C)
    H = np.block(
        [
            [Ar, gamma * B @ np.linalg.solve(R, B.T)],
            [-gamma * C.T @ np.linalg.solve(S, C), -Ar.T],
        ]
    )
    ev = np.linalg.eigvals(H)
    scale = max(1.0, float(np.abs(ev).max()))
    on_axis = np.abs(ev.real) <= _IMAG_TOL * np.maximum(np.abs(ev), 1e-3 * scale)
    w = np.sort(ev.imag[on_axis & (ev.imag >= 0.0)])
    if w.size:  # merge numerically repeated crossings
        keep = np.concatenate([[True], np.diff(w) > 1e-12 * max(1.0, w[-1])])
        w = w[keep]
    return w


def hinf_norm_sweep(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    D: ArrayLike | None = None,
    n: int = 4000,
    refine: int = 5,
) -> tuple[float, float]:
    """H-infinity norm by a log-spaced frequency sweep refined around its largest peaks.

    The cross-check and fallback of :func:`hinf_norm`: ``n`` frequencies two decades beyond the
    poles' moduli on each side plus zero and the poles' frequencies, then a bounded scalar
    maximization (in log frequency) between the neighbours of each of the ``refine`` largest
    local maxima. A lower bound of the norm; with ``n`` in the thousands it agrees with
    :func:`hinf_norm` to about 1e-8 on smooth responses.

    Parameters
    ----------
    A, B, C, D : array_like
        As for :func:`hinf_norm`.
    n : int
        Number of sweep frequencies (at least 10).
    refine : int
        Number of local maxima polished.

    Returns
    -------
    norm, peak_frequency : float
        As for :func:`hinf_norm`.
    """
    A, B, C, D = _check_system(A, B, C, D)
    if int(n) != n or n < 10:
        raise InputError(f"n = {n!r} must be an integer >= 10")
    poles = _check_hurwitz(A)
    if A.shape[0] == 0:
        d = float(np.linalg.norm(D, 2)) if D.size else 0.0
        return d, math.inf if d > 0 else 0.0
    Ab, Bb, Cb = _balanced(A, B, C)
    w = np.unique(np.concatenate([_sweep_grid(poles, int(n)), _pole_frequencies(poles)]))
    values = _sigma_max(Ab, Bb, Cb, D, w)
    # Local maxima (including the ends), best first.
    padded = np.concatenate([[-np.inf], values, [-np.inf]])
    peaks = np.nonzero((padded[1:-1] >= padded[:-2]) & (padded[1:-1] >= padded[2:]))[0]
    peaks = peaks[np.argsort(values[peaks])[::-1][:refine]]
    best, w_best = float(values.max()), float(w[int(np.argmax(values))])
    for k in peaks:
        lo, hi = w[max(k - 1, 0)], w[min(k + 1, w.size - 1)]
        if lo <= 0.0:
            lo = min(hi, w[w > 0].min()) * 1e-3
        res = minimize_scalar(
            lambda t: -_sigma_max(Ab, Bb, Cb, D, np.exp(t))[0],
            bounds=(math.log(lo), math.log(hi)),
            method="bounded",
            options={"xatol": 1e-10},
        )
        if -res.fun > best:
            best, w_best = float(-res.fun), float(math.exp(res.x))
    d = float(np.linalg.norm(D, 2)) if D.size else 0.0
    if d > best:
        return d, math.inf
    return best, w_best


# Closed-loop verification over a grid ------------------------------------------------------------
def pole_region_flags(poles: np.ndarray, region: Mapping[str, float] | None) -> np.ndarray | None:
    """Per point: all poles in the region ``Re <= -decay``, ``|s| <= radius``, damping >= ...."""
    if region is None:
        return None
    unknown = set(region) - {"decay", "radius", "damping"}
    if unknown:
        raise InputError(
            f"unknown region keys {sorted(unknown)}; valid: 'decay' (Re s <= -decay), "
            "'radius' (|s| <= radius), 'damping' (-Re s / |s| >= damping)"
        )
    ok = np.ones(poles.shape[:-1], bool)
    if "decay" in region:
        ok &= np.all(poles.real <= -float(region["decay"]), axis=-1)
    if "radius" in region:
        ok &= np.all(np.abs(poles) <= float(region["radius"]), axis=-1)
    if "damping" in region:
        ok &= min_damping(poles) >= float(region["damping"])
    return ok


def _index(flat: int, shape: tuple[int, ...]) -> tuple[int, ...]:
    return tuple(int(i) for i in np.unravel_index(flat, shape)) if shape else ()


def verify_closed_loops(
    A_grid: ArrayLike,
    B_grid: ArrayLike,
    K_grid: ArrayLike,
    B2: ArrayLike,
    C: ArrayLike,
    gamma: float,
    region: Mapping[str, float] | None = None,
    sample_time: float | None = None,
    tol: float = 1e-6,
) -> dict[str, Any]:
    """Stability, pole region and H-infinity norm of the frozen closed loops ``A + B K``.

    Parameters
    ----------
    A_grid, B_grid : array_like
        Plant matrices over a grid, ``(..., n, n)`` and ``(..., n, m)``.
    K_grid : array_like
        State-feedback gains ``u = K x``, ``(..., m, n)`` or one ``(m, n)`` for all points.
    B2 : array_like
        Disturbance input matrix ``(n, nw)`` or ``(..., n, nw)``.
    C : array_like
        Performance output ``z = C x``, ``(p, n)`` or ``(..., p, n)``; D = 0 (eq. 21).
    gamma : float
        Required bound on the norm ``w -> z``.
    region : mapping, optional
        Pole region to check: any of ``decay`` (``Re s <= -decay``), ``radius``
        (``|s| <= radius``), ``damping`` (``-Re s / |s| >= damping``).
    sample_time : float, optional
        Controller period; adds ``radius * sample_time`` (fastest pole against the sample rate).
    tol : float
        Relative tolerance of :func:`hinf_norm`.

    Returns
    -------
    dict
        Worst cases with their grid indices (``max_real``, ``max_real_index``, ``min_decay``,
        ``max_radius``, ``max_radius_index``, ``hinf_max``, ``hinf_max_index``,
        ``hinf_peak_frequency``), counts (``n_points``, ``n_not_hurwitz``, ``n_above_gamma``,
        ``n_outside_region``), ``not_hurwitz_indices``, ``all_hurwitz``, ``all_below_gamma``
        (False if any point is unstable), ``gamma``, ``elapsed_s`` and ``per_point``: arrays over
        the grid shape of ``max_real``, ``radius``, ``hurwitz``, ``hinf`` (``inf`` where
        unstable), ``peak_frequency`` and ``in_region`` (if a region was given).
    """
    t0 = time.perf_counter()
    A = np.asarray(A_grid, dtype=float)
    B = np.asarray(B_grid, dtype=float)
    K = np.asarray(K_grid, dtype=float)
    B2 = np.asarray(B2, dtype=float)
    C = np.asarray(C, dtype=float)
    if A.ndim < 2 or A.shape[-1] != A.shape[-2]:
        raise InputError(f"A_grid must be (..., n, n); got shape {A.shape}")
    n = A.shape[-1]
    grid = A.shape[:-2]
    if B.shape[:-2] != grid or B.shape[-2] != n:
        raise InputError(f"B_grid must be {(*grid, n, 'm')}; got shape {B.shape}")
    m = B.shape[-1]
    if K.shape[-2:] != (m, n):
        raise InputError(f"K_grid must end in ({m}, {n}); got shape {K.shape}")
    if B2.shape[-2] != n or C.shape[-1] != n:
        raise InputError(f"B2 must be ({n}, nw) and C (p, {n}); got {B2.shape} and {C.shape}")
    if not (gamma > 0 and math.isfinite(gamma)):
        raise InputError(f"gamma = {gamma!r} must be a positive number")
    for name, M in (("A_grid", A), ("B_grid", B), ("K_grid", K), ("B2", B2), ("C", C)):
        if not np.all(np.isfinite(M)):
            raise InputError(f"{name} has non-finite entries")
    try:
        K = np.broadcast_to(K, (*grid, m, n))
        B2 = np.broadcast_to(B2, (*grid, *B2.shape[-2:]))
        C = np.broadcast_to(C, (*grid, *C.shape[-2:]))
    except ValueError as exc:
        raise InputError(f"K_grid, B2 or C do not broadcast to the grid {grid}: {exc}") from None

    Acl = A + B @ K
    poles = np.linalg.eigvals(Acl)  # vectorized over the grid
    max_real = poles.real.max(axis=-1)
    radius = np.abs(poles).max(axis=-1)
    hurwitz = max_real < 0.0
    hinf = np.full(grid, np.inf)
    peak = np.full(grid, np.nan)
    flat_A = Acl.reshape(-1, n, n)
    flat_B2 = B2.reshape(-1, n, B2.shape[-1])
    flat_C = C.reshape(-1, C.shape[-2], n)
    flat_h, flat_w = hinf.reshape(-1), peak.reshape(-1)
    for k in np.flatnonzero(hurwitz.reshape(-1)):
        flat_h[k], flat_w[k] = hinf_norm(flat_A[k], flat_B2[k], flat_C[k], tol=tol)
    in_region = pole_region_flags(poles, region)

    k_real = int(np.argmax(max_real.reshape(-1)))
    k_rad = int(np.argmax(radius.reshape(-1)))
    k_h = int(np.argmax(hinf.reshape(-1)))
    not_hurwitz = [_index(k, grid) for k in np.flatnonzero(~hurwitz.reshape(-1))]
    out: dict[str, Any] = {
        "n_points": int(hurwitz.size),
        "max_real": float(max_real.reshape(-1)[k_real]),
        "max_real_index": _index(k_real, grid),
        "min_decay": float(-max_real.reshape(-1)[k_real]),
        "max_radius": float(radius.reshape(-1)[k_rad]),
        "max_radius_index": _index(k_rad, grid),
        "all_hurwitz": bool(hurwitz.all()),
        "n_not_hurwitz": len(not_hurwitz),
        "not_hurwitz_indices": not_hurwitz,
        "hinf_max": float(hinf.reshape(-1)[k_h]),
        "hinf_max_index": _index(k_h, grid),
        "hinf_peak_frequency": float(peak.reshape(-1)[k_h]),
        "gamma": float(gamma),
        "n_above_gamma": int(np.sum(hinf > gamma)),
        "all_below_gamma": bool(np.all(hinf <= gamma)),
        "per_point": {
            "max_real": max_real,
            "radius": radius,
            "hurwitz": hurwitz,
            "hinf_norm": hinf,
            "peak_frequency": peak,
        },
    }
    if sample_time is not None:
        out["max_radius_times_sample_time"] = float(out["max_radius"] * sample_time)
    if in_region is not None:
        out["per_point"]["in_region"] = in_region
        out["n_outside_region"] = int(np.sum(~in_region))
    out["elapsed_s"] = time.perf_counter() - t0
    return out
