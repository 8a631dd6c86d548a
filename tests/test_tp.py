"""TP model transformation on synthetic LPV systems with known tensor-product structure."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from morphsim.design.tp import HULLS, hosvd, tp_errors, tp_model

G1 = np.linspace(0.0, 1.0, 41)
G2 = np.linspace(-1.0, 1.0, 31)
_S_IJ = np.random.default_rng(0).standard_normal((3, 2, 7, 9))


def _f(x):
    """Three smooth functions of p1, one of them constant."""
    return np.stack([np.ones_like(x), np.sin(2.0 * x), x**2], axis=-1)


def _g(y):
    """Two smooth functions of p2, one of them constant."""
    return np.stack([np.ones_like(y), np.exp(y)], axis=-1)


def exact_system(p1, p2):
    """S(p1, p2) = sum_ij f_i(p1) g_j(p2) S_ij: mode ranks exactly (3, 2), 7 x 9 matrices."""
    return np.einsum("...i,...j,ijrc->...rc", _f(np.asarray(p1)), _g(np.asarray(p2)), _S_IJ)


def grid_tensor(g1=G1, g2=G2):
    return exact_system(g1[:, None], g2[None, :])


def grid_points(g1=G1, g2=G2):
    return np.stack(np.meshgrid(g1, g2, indexing="ij"), axis=-1).reshape(-1, 2)


def random_points(m, seed=1, margin=0.0):
    rng = np.random.default_rng(seed)
    return np.column_stack([
        rng.uniform(G1[0] - margin, G1[-1] + margin, m),
        rng.uniform(G2[0] - margin, G2[-1] + margin, m),
    ])  # fmt: skip


@pytest.fixture(scope="module")
def tensor():
    return grid_tensor()


@pytest.fixture(scope="module")
def models(tensor):
    return {hull: tp_model(tensor, [G1, G2], hull=hull) for hull in HULLS}


def test_hosvd_reveals_ranks_and_reconstructs(tensor):
    dec = hosvd(tensor, 2)
    assert dec.ranks == (3, 2)
    for U, s in zip(dec.bases, dec.singular_values, strict=True):
        assert np.allclose(U.T @ U, np.eye(U.shape[1]), atol=1e-13)
        assert s[0] == 1.0 and np.all(np.diff(s) <= 1e-15)
    assert np.all(dec.singular_values[0][3:] < 1e-14)
    assert np.all(dec.singular_values[1][2:] < 1e-14)
    assert dec.singular_values[0][2] > 1e-2 and dec.singular_values[1][1] > 1e-2
    back = np.einsum("abrc,ia,jb->ijrc", dec.core, *dec.bases, optimize=True)
    assert np.abs(back - tensor).max() < 1e-13 * np.abs(tensor).max()


@pytest.mark.parametrize("hull", HULLS)
def test_exact_structure_recovered(models, tensor, hull):
    m = models[hull]
    assert m.hull == hull and m.kept == (3, 2) and m.ranks == (3, 2)
    assert m.vertices.shape == (3, 2, 7, 9)
    assert m.sn_augmented == (False, False) and max(m.sn_residuals) < 1e-13
    assert max(m.truncation_errors) < 1e-14
    # Full singular values are kept for reporting; beyond the true ranks they are rounding.
    assert m.singular_values[0].size == 41 and m.singular_values[1].size == 31
    assert np.all(m.singular_values[0][3:] < 1e-14) and np.all(m.singular_values[1][2:] < 1e-14)
    # Machine precision on the grid.
    err_max, err_mean = tp_errors(m, grid_points(), tensor.reshape(-1, 7, 9))
    assert err_max < 1e-13 and err_mean <= err_max
    # Off the grid the model is the bilinear interpolation of the grid samples (it is
    # multilinear in piecewise-linear weights), so its error is the interpolation error.
    P = random_points(2000)
    bilinear = RegularGridInterpolator((G1, G2), tensor, method="linear")(P)
    assert np.abs(m.evaluate(P) - bilinear).max() < 1e-12 * np.abs(tensor).max()
    off_max, off_mean = tp_errors(m, P, exact_system(P[:, 0], P[:, 1]))
    assert off_max < 2e-3 and off_mean < 1e-3


def test_offgrid_error_is_second_order():
    errors = []
    for n1, n2 in ((11, 9), (21, 17), (41, 33)):
        g1, g2 = np.linspace(0, 1, n1), np.linspace(-1, 1, n2)
        m = tp_model(grid_tensor(g1, g2), [g1, g2], hull="snnn")
        P = random_points(3000, seed=2)
        errors.append(tp_errors(m, P, exact_system(P[:, 0], P[:, 1]))[1])
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 3.0) & (ratios < 5.0)), ratios  # h -> h/2 divides it by ~4


@pytest.mark.parametrize("hull", HULLS)
def test_weights_sn_nn_on_and_off_grid(models, hull):
    m = models[hull]
    for W in m.weights:
        assert W.min() >= 0.0
        assert np.abs(W.sum(axis=1) - 1.0).max() < 1e-14
    # Off the grid, including points outside it (clamped).
    for w in m.weights_at(random_points(5000, seed=3, margin=0.2)):
        assert w.shape[0] == 5000 and w.min() >= 0.0
        assert np.abs(w.sum(axis=1) - 1.0).max() < 1e-14
    flat = m.flat_weights_at(random_points(5000, seed=4))
    assert flat.min() >= 0.0 and np.abs(flat.sum(axis=1) - 1.0).max() < 1e-13
    # Interpolation reproduces the grid rows at grid nodes and clamps outside.
    assert np.allclose(m.weights_at([G1[7], G2[3]])[0], m.weights[0][7], atol=1e-15)
    assert np.allclose(m.weights_at([5.0, -5.0])[1], m.weights[1][0], atol=1e-15)


def test_minvol_is_tighter_than_snnn(models):
    snnn, minvol = models["snnn"], models["minvol"]
    for k in range(2):
        assert minvol.simplex_volumes[k] <= snnn.simplex_volumes[k] * (1 + 1e-12)
        assert minvol.hull_info[k]["volume_snnn"] == pytest.approx(snnn.simplex_volumes[k])
        # Tighter hull, weights closer to 1.
        assert minvol.weights[k].max(axis=0).min() >= snnn.weights[k].max(axis=0).min() - 1e-12
    # Three weights on a curve: strictly smaller (the corner simplex is never tight here).
    assert minvol.simplex_volumes[0] < 0.7 * snnn.simplex_volumes[0]
    # Two weights: the minimal simplex is the segment [min, max], i.e. normal weights.
    assert np.allclose(minvol.weights[1].max(axis=0), 1.0, atol=1e-9)


def test_minvol_finds_the_minimal_triangle_of_a_circle():
    # S(p) = S0 + cos p S1 + sin p S2 on a periodic grid: the weight points of the
    # (cos, sin) mode lie on a circle of radius sqrt(2/n).  Any triangle containing the
    # regular n-gon contains its incircle (radius rho), so its area is >= 3 sqrt(3) rho^2,
    # which the equilateral triangle flush with three edges attains when 3 divides n.
    n = 60
    p = 2 * np.pi * np.arange(n) / n
    S0, S1, S2 = np.random.default_rng(5).standard_normal((3, 3, 4))
    T = S0 + np.cos(p)[:, None, None] * S1 + np.sin(p)[:, None, None] * S2
    rho = math.sqrt(2 / n) * math.cos(math.pi / n)
    optimum = 3 * math.sqrt(3) * rho**2
    minvol = tp_model(T, [p], hull="minvol")
    snnn = tp_model(T, [p], hull="snnn")
    assert minvol.ranks == (3,)
    assert minvol.simplex_volumes[0] == pytest.approx(optimum, rel=1e-9)
    assert snnn.simplex_volumes[0] > 1.05 * optimum
    # Equilateral triangle around a circle: each weight peaks at 2/3 on the circle.
    assert np.allclose(minvol.weights[0].max(axis=0), 2 / 3, atol=1e-6)


def test_cno_is_closer_to_normal_than_minvol(models):
    cno, minvol = models["cno"], models["minvol"]
    worst = [W.max(axis=0).min() for W in cno.weights]
    assert worst[0] > minvol.weights[0].max(axis=0).min() + 0.05
    assert worst[0] == pytest.approx(cno.hull_info[0]["min_of_max_weight"])
    assert cno.simplex_volumes[0] >= minvol.simplex_volumes[0] * (1 - 1e-9)


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("keep_above_rank", r"mode 0: keep=4 exceeds the numerical rank 3"),
        ("keep_above_grid", r"mode 1: keep=4 exceeds the grid size 3"),
        ("unknown_hull", r"unknown hull 'tight'; valid names: snnn, minvol, cno"),
        ("nan", r"non-finite entries; first at index \(2, 5, 1, 3\)"),
        ("one_point_grid", r"grid 0 needs at least 2 points"),
    ],
)
def test_errors(tensor, case, match):
    grids, keep, hull, T = [G1, G2], None, "minvol", tensor
    if case == "keep_above_rank":
        keep = (4, 2)
    elif case == "keep_above_grid":
        g2 = np.linspace(-1, 1, 3)
        grids, T, keep = [G1, g2], grid_tensor(G1, g2), (2, 4)
    elif case == "unknown_hull":
        hull = "tight"
    elif case == "nan":
        T = tensor.copy()
        T[2, 5, 1, 3] = np.nan
        T[7, 0, 0, 0] = np.inf
    elif case == "one_point_grid":
        grids, T = [G1[:1], G2], tensor[:1]
    with pytest.raises(ValueError, match=match):
        tp_model(T, grids, keep=keep, hull=hull)


def test_vertex_list_and_flat_weights_match_evaluate(models):
    m = models["minvol"]
    r1, r2 = m.ranks
    V = m.vertex_list()
    assert V.shape == (r1 * r2, 7, 9)
    assert np.array_equal(V[np.ravel_multi_index((2, 1), m.ranks)], m.vertices[2, 1])
    P = random_points(50, seed=6)
    w1, w2 = m.weights_at(P)
    flat = m.flat_weights_at(P)
    assert np.allclose(flat[:, 1 * r2 + 0], w1[:, 1] * w2[:, 0], rtol=0, atol=1e-16)
    by_loop = np.einsum("mi,mj,ijrc->mrc", w1, w2, m.vertices)
    assert np.allclose(m.evaluate(P), by_loop, rtol=0, atol=1e-12)
    assert np.allclose(m.evaluate(P), np.einsum("mv,vrc->mrc", flat, V), rtol=0, atol=1e-12)
    # A single point gives a matrix and the same numbers as the batch.
    one = m.evaluate(P[3])
    assert one.shape == (7, 9) and np.allclose(one, m.evaluate(P)[3], rtol=0, atol=1e-13)
    assert np.array_equal(m.flat_weights_at(P[3]), flat[3])


def test_three_parameters():
    rng = np.random.default_rng(7)
    g = [np.linspace(0, 1, 6), np.linspace(0, 2, 5), np.linspace(-1, 1, 4)]
    basis = [np.stack([np.ones_like(x), np.cos(x)], axis=-1) for x in g]
    Sv = rng.standard_normal((2, 2, 2, 3, 4))
    T = np.einsum("ai,bj,ck,ijkxy->abcxy", *basis, Sv)
    m = tp_model(T, g, hull="minvol")
    assert m.ranks == (2, 2, 2) and m.vertices.shape == (2, 2, 2, 3, 4)
    P = np.stack(np.meshgrid(*g, indexing="ij"), axis=-1).reshape(-1, 3)
    assert tp_errors(m, P, T.reshape(-1, 3, 4))[0] < 1e-13
    idx = np.ravel_multi_index((1, 0, 1), m.ranks)
    assert np.array_equal(m.vertex_list()[idx], m.vertices[1, 0, 1])


def test_sn_rotation_when_ones_nearly_in_span():
    # span{1 + eps p^3, p} misses the constant by O(eps): rotated (rank kept), cost O(rho).
    p = np.linspace(0.0, 1.0, 25)
    S0, S1 = np.random.default_rng(8).standard_normal((2, 4, 5))
    T = (1 + 1e-7 * p**3)[:, None, None] * S0 + p[:, None, None] * S1
    rotated = tp_model(T, [p], hull="minvol", sn_tol=1e-6)
    rho = rotated.sn_residuals[0]
    assert 1e-10 < rho < 1e-7 and rotated.sn_augmented == (False,) and rotated.ranks == (2,)
    err = tp_errors(rotated, p[:, None], T)[0]
    assert 0.0 < err <= 10 * rho
    # The default threshold is the truncation error (here ~0): the column is appended instead.
    appended = tp_model(T, [p], hull="minvol")
    assert appended.sn_augmented == (True,) and appended.ranks == (3,) and appended.kept == (2,)
    assert tp_errors(appended, p[:, None], T)[0] < 1e-12


def test_sn_augmentation_when_ones_not_in_span():
    p = np.linspace(1.0, 2.0, 21)
    S1, S2 = np.random.default_rng(9).standard_normal((2, 3, 3))
    T = p[:, None, None] * S1 + (p**2)[:, None, None] * S2
    m = tp_model(T, [p], hull="minvol")
    assert m.kept == (2,) and m.ranks == (3,) and m.sn_augmented == (True,)
    assert m.sn_residuals[0] > 1e-3
    assert tp_errors(m, p[:, None], T)[0] < 1e-12
    assert m.weights[0].min() >= 0 and np.abs(m.weights[0].sum(axis=1) - 1).max() < 1e-14


def test_truncation_by_tol_obeys_the_hosvd_bound(tensor):
    dec = hosvd(tensor, 2)
    m = tp_model(tensor, [G1, G2], tol=0.2, hull="minvol")
    assert m.kept == (2, 2)  # normalized sigma: (1, 0.24, 0.12) and (1, 0.30)
    P = grid_points()
    fitted = m.evaluate(P).reshape(tensor.shape)
    # ||S - S_hat||_F^2 <= sum over modes of the discarded sigma^2, plus the SN rotation cost.
    bound2 = sum(
        (smax * np.linalg.norm(s[r:])) ** 2
        for s, smax, r in zip(dec.singular_values, dec.sigma_max, m.kept, strict=True)
    )
    rot = sum(rho for rho, aug in zip(m.sn_residuals, m.sn_augmented, strict=True) if not aug)
    assert np.linalg.norm(fitted - tensor) <= math.sqrt(bound2) + rot * np.linalg.norm(tensor)
    assert np.linalg.norm(fitted - tensor) > 1e-3 * np.linalg.norm(tensor)  # really truncated


def test_model_is_immutable_and_weights_at_is_fast(models):
    m = models["minvol"]
    with pytest.raises(ValueError):
        m.weights[0][0, 0] = 0.5
    P = random_points(5000, seed=10)
    m.evaluate(P)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        m.weights_at(P)
        m.evaluate(P)
        best = min(best, time.perf_counter() - t0)
    assert best < 0.1
