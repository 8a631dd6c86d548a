"""Well-posedness of an LFR over a parameter box: ``I - M22 Lam`` invertible everywhere.

:func:`well_posedness` proves it (or finds a counterexample): ``det(I - M22 Lam)`` is a
polynomial of known degree in each parameter, recovered exactly by tensor Chebyshev
interpolation and bounded from below on bisected boxes. It validates the LFRs of
:mod:`morphsim.design.lfr`. Nothing here knows about aircraft.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as cheb

from morphsim.design.lfr import _CHUNK_ENTRIES, LFR
from morphsim.design.polyfit import _as_bounds
from morphsim.records import value_equality

__all__ = ["WellPosedness", "well_posedness"]


@value_equality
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
