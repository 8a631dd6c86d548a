"""H-infinity norm, closed-loop verification, the integral surface and the SMC baseline surface."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from morphsim.design import lpv, tp
from morphsim.design.model import C_OUTPUT
from morphsim.design.sliding import (
    DEGREE_INPUT_SCALE,
    DEGREE_STATE_SCALE,
    PHYSICAL_STATES,
    equivalent_control,
    integral_determinant,
    integral_surface,
    sliding_dynamics_check,
    smc_surface,
    surface_checks,
)
from morphsim.design.verify import hinf_norm, hinf_norm_sweep, verify_closed_loops

#: Gust-like disturbance on the V, alpha and q rates.
B2_GUST = np.vstack([np.eye(3), np.zeros((4, 3))])


def _random_stable(rng, n, m, p, margin=0.05):
    A = rng.standard_normal((n, n))
    A -= (np.linalg.eigvals(A).real.max() + margin) * np.eye(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n))


def _structured(rng):
    """Random (A, B) with the aircraft's structure: integral columns of A and rows of B zero."""
    A = rng.standard_normal((7, 7))
    A[:, 5:] = 0.0
    B = rng.standard_normal((7, 2))
    B[5:] = 0.0
    return A, B


def _lqr(A, B):
    """Stand-in stabilizing gain: LQR with unit weights in degree-scaled units."""
    tx, tu = DEGREE_STATE_SCALE, DEGREE_INPUT_SCALE
    As = A / tx[:, None] * tx[None, :]
    Bs = B / tx[:, None] * tu[None, :]
    P = solve_continuous_are(As, Bs, np.eye(7), np.eye(2))
    return -(Bs.T @ P) * tu[:, None] / tx[None, :]


# Fixtures ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def samples(params):
    return lpv.sample_lpv(params)


@pytest.fixture(scope="module")
def vertices(samples):
    model = tp.tp_model(samples.system, [samples.sweep_ratio, samples.span_ratio], keep=(4, 3))
    V = model.vertex_list()
    return V[:, :, :7], V[:, :, 7:]


@pytest.fixture(scope="module")
def coarse(samples):
    """Every 4th lambda and xi sample (11 x 9) with a pointwise LQR gain."""
    A, B = samples.A[::4, ::4], samples.B[::4, ::4]
    K = np.array([[_lqr(a, b) for a, b in zip(ra, rb, strict=True)] for ra, rb in zip(A, B,
                  strict=True)])  # fmt: skip
    return A, B, K


@pytest.fixture(scope="module")
def smc(vertices):
    return smc_surface(*vertices, decay=0.3, states=PHYSICAL_STATES)


# H-infinity norm --------------------------------------------------------------------------------
@pytest.mark.parametrize("a", [1e-3, 0.5, 2.0, 1e3])
def test_hinf_first_order(a):
    norm, w = hinf_norm([[-a]], [[1.0]], [[1.0]])
    assert norm == pytest.approx(1.0 / a, rel=1e-9)
    assert w == 0.0


@pytest.mark.parametrize("zeta", [0.005, 0.05, 0.3])
def test_hinf_lightly_damped_second_order(zeta):
    wn = 7.0
    A = np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]])
    B = np.array([[0.0], [wn**2]])  # unit DC gain
    C = np.array([[1.0, 0.0]])
    norm, w = hinf_norm(A, B, C, tol=1e-10)
    assert norm == pytest.approx(1.0 / (2.0 * zeta * math.sqrt(1.0 - zeta**2)), rel=1e-9)
    assert w == pytest.approx(wn * math.sqrt(1.0 - 2.0 * zeta**2), rel=1e-4)


def test_hinf_mimo_random_against_sweep_and_badly_scaled():
    rng = np.random.default_rng(3)
    for trial in range(6):
        A, B, C = _random_stable(rng, 8, 3, 2, margin=rng.uniform(0.02, 0.5))
        D = 0.3 * rng.standard_normal((2, 3)) if trial % 2 else None
        ref, _ = hinf_norm_sweep(A, B, C, D)
        norm, w = hinf_norm(A, B, C, D)
        assert norm == pytest.approx(ref, rel=1e-6)
        # The norm is attained at the reported frequency.
        G = C @ np.linalg.solve(1j * w * np.eye(8) - A, B) + (0 if D is None else D)
        assert np.linalg.svd(G, compute_uv=False)[0] == pytest.approx(norm, rel=1e-12)
        # State magnitudes differing by 1e8: same norm after balancing.
        T = np.diag(10.0 ** rng.uniform(-4, 4, 8))
        scaled, _ = hinf_norm(np.linalg.solve(T, A @ T), np.linalg.solve(T, B), C @ T, D)
        assert scaled == pytest.approx(norm, rel=1e-6)


def test_hinf_zero_channel_and_feedthrough_peak():
    A = np.array([[-1.0]])
    assert hinf_norm(A, [[0.0]], [[1.0]]) == (0.0, 0.0)
    # |1/(s+1) - 2| rises from 1 at DC to 2 at infinity: the peak is D at infinity.
    norm, w = hinf_norm(A, [[1.0]], [[1.0]], [[-2.0]])
    assert norm == pytest.approx(2.0) and w == math.inf


def test_hinf_rejects_unstable_and_bad_input():
    with pytest.raises(ValueError, match="Hurwitz"):
        hinf_norm([[0.1]], [[1.0]], [[1.0]])
    with pytest.raises(ValueError, match="Hurwitz"):
        hinf_norm([[0.0, 1.0], [0.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]])  # a pole at 0
    with pytest.raises(ValueError, match="Hurwitz"):
        hinf_norm_sweep([[0.1]], [[1.0]], [[1.0]])
    with pytest.raises(ValueError, match="B must be"):
        hinf_norm(-np.eye(2), np.ones((3, 1)), np.ones((1, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        hinf_norm([[-1.0]], [[np.nan]], [[1.0]])
    with pytest.raises(ValueError, match="tol"):
        hinf_norm([[-1.0]], [[1.0]], [[1.0]], tol=0.0)


# Closed-loop verification -----------------------------------------------------------------------
def test_verify_finds_planted_unstable_point():
    rng = np.random.default_rng(7)
    grid = (5, 4)
    A = np.empty((*grid, 7, 7))
    for idx in np.ndindex(grid):
        A[idx] = _random_stable(rng, 7, 2, 2, margin=0.2)[0]
    B = rng.standard_normal((*grid, 7, 2))
    K = np.zeros((*grid, 2, 7))
    bad = (3, 1)
    # A slightly unstable closed loop: the feedback moves the poles by +(0.2 + 1e-3) exactly.
    Acl = A[bad] - (np.linalg.eigvals(A[bad]).real.max() - 1e-3) * np.eye(7)
    K[bad] = np.linalg.lstsq(B[bad], Acl - A[bad], rcond=None)[0]
    A[bad] = Acl - B[bad] @ K[bad]
    out = verify_closed_loops(A, B, K, B2_GUST, C_OUTPUT, gamma=1e6, region={"decay": 0.1})
    assert out["n_not_hurwitz"] == 1 and out["not_hurwitz_indices"] == [bad]
    assert out["max_real_index"] == bad
    assert out["max_real"] == pytest.approx(1e-3, rel=1e-6) and out["min_decay"] < 0
    assert not out["all_hurwitz"] and not out["all_below_gamma"]
    assert out["per_point"]["hinf_norm"][bad] == math.inf
    assert np.all(np.isfinite(np.delete(out["per_point"]["hinf_norm"].reshape(-1), 3 * 4 + 1)))
    assert out["n_outside_region"] >= 1 and not out["per_point"]["in_region"][bad]
    # Per-point norms agree with the scalar routine.
    i = (0, 2)
    ref, _ = hinf_norm(A[i], B2_GUST, C_OUTPUT)
    assert out["per_point"]["hinf_norm"][i] == pytest.approx(ref, rel=1e-12)


def test_verify_1353_points_is_fast():
    rng = np.random.default_rng(11)
    A = rng.standard_normal((41, 33, 7, 7))
    shift = np.linalg.eigvals(A).real.max(axis=-1) + 0.1
    A -= shift[..., None, None] * np.eye(7)
    B = rng.standard_normal((41, 33, 7, 2))
    t = time.perf_counter()
    out = verify_closed_loops(A, B, np.zeros((2, 7)), B2_GUST, C_OUTPUT, gamma=1e9,
                              sample_time=0.002)  # fmt: skip
    assert time.perf_counter() - t < 15.0
    assert out["all_hurwitz"] and out["all_below_gamma"] and out["n_points"] == 1353
    assert out["max_radius_times_sample_time"] == pytest.approx(0.002 * out["max_radius"])


def test_verify_bad_inputs():
    A, B = -np.eye(7)[None], np.ones((1, 7, 2))
    with pytest.raises(ValueError, match="K_grid"):
        verify_closed_loops(A, B, np.zeros((7, 2)), B2_GUST, C_OUTPUT, 1.0)
    with pytest.raises(ValueError, match="gamma"):
        verify_closed_loops(A, B, np.zeros((2, 7)), B2_GUST, C_OUTPUT, -1.0)
    with pytest.raises(ValueError, match="region"):
        verify_closed_loops(A, B, np.zeros((2, 7)), B2_GUST, C_OUTPUT, 1.0, region={"alpha": 1})


def test_aircraft_lqr_stand_in_verifies(coarse):
    A, B, K = coarse
    out = verify_closed_loops(A, B, K, B2_GUST, C_OUTPUT, gamma=1e7, sample_time=0.002)
    assert out["all_hurwitz"]
    assert out["max_radius_times_sample_time"] < 0.5  # fastest pole well inside the 2 ms rate
    # The real, badly scaled closed loops (m/s, rad, m, integrals) against the sweep.
    for idx in [(0, 0), (5, 4), (10, 8), out["hinf_max_index"]]:
        ref, _ = hinf_norm_sweep(A[idx] + B[idx] @ K[idx], B2_GUST, C_OUTPUT)
        assert out["per_point"]["hinf_norm"][idx] == pytest.approx(ref, rel=1e-6)


# Integral sliding surface -----------------------------------------------------------------------
def test_integral_surface_matches_and_reproduces_state_feedback(coarse):
    A, B, K = coarse
    F = np.array([[2.0, 0.5], [-0.3, 1.0]])
    E = integral_surface(A, B, K, C_OUTPUT, F)
    assert E.shape == (*A.shape[:-2], 2, 7)
    Acl = A + B @ K
    res = np.linalg.norm(E @ Acl - F @ C_OUTPUT, 2, axis=(-2, -1))
    assert res.max() < 1e-12 * max(1.0, np.abs(E).max() * np.abs(Acl).max())
    rng = np.random.default_rng(5)
    x = rng.standard_normal((*A.shape[:-2], 7)) * np.array([1, 0.05, 0.05, 0.05, 10, 1, 10])
    u_eq = equivalent_control(E, A, B, C_OUTPUT, F, x)
    u_fb = (K @ x[..., None])[..., 0]
    rel = np.linalg.norm(u_eq - u_fb, axis=-1) / np.linalg.norm(u_fb, axis=-1)
    assert rel.max() < 1e-10
    # With a reference the extra term is -(E B)^-1 F y_ref.
    y_ref = np.array([0.3, -2.0])
    u_ref = equivalent_control(E[0, 0], A[0, 0], B[0, 0], C_OUTPUT, F, x[0, 0], y_ref)
    extra = -np.linalg.solve(E[0, 0] @ B[0, 0], F @ y_ref)
    np.testing.assert_allclose(u_ref, u_fb[0, 0] + extra, rtol=1e-9, atol=1e-12)


def test_integral_surface_EB_is_F_over_integral_gain(coarse):
    A, B, K = coarse
    checks = surface_checks(A, B, K, C_OUTPUT)
    np.testing.assert_allclose(checks.E[..., :, :] @ B, np.linalg.inv(K[..., 5:]), rtol=1e-7,
                               atol=1e-10)  # fmt: skip
    assert checks.min_sigma_EB > 0 and checks.max_relative_residual < 1e-14
    np.testing.assert_allclose(
        checks.sigma_EB, 1.0 / np.linalg.svd(K[..., 5:], compute_uv=False)[..., 0]
    )


def test_integral_surface_bad_inputs():
    A, B = _structured(np.random.default_rng(0))
    with pytest.raises(ValueError, match="singular"):
        integral_surface(A, B, np.zeros((2, 7)), C_OUTPUT)  # A has zero columns
    with pytest.raises(ValueError, match="C must be"):
        integral_surface(A, B, np.zeros((2, 7)), np.eye(7))
    with pytest.raises(ValueError, match="K must"):
        integral_surface(A, B, np.zeros((7, 2)), C_OUTPUT)


# The zero-frequency obstruction -----------------------------------------------------------------
def test_determinant_identities():
    rng = np.random.default_rng(2)
    for _ in range(5):
        A, B = _structured(rng)
        K, S = rng.standard_normal((2, 7)), rng.standard_normal((2, 7))
        phi = integral_determinant(A, B)
        assert np.linalg.det(A + B @ K) == pytest.approx(phi * np.linalg.det(K[:, 5:]), rel=1e-9)
        check = sliding_dynamics_check(S, A, B)
        det_M = np.prod(check.poles).real
        assert det_M == pytest.approx(phi * np.linalg.det(S[:, 5:]) / np.linalg.det(S @ B),
                                      rel=1e-8)  # fmt: skip


def test_aircraft_trim_determinant_changes_sign(samples):
    # Hence no fixed K (and no fixed S using the integrals) is stable on the whole envelope.
    phi = integral_determinant(samples.A, samples.B)
    assert phi[0].max() < 0 < phi[-1].min()  # lambda = 0 and lambda = 1 have opposite signs


# SMC baseline surface ---------------------------------------------------------------------------
def test_smc_with_integral_states_is_infeasible_and_says_why(vertices):
    with pytest.raises(ValueError, match="infeasible") as info:
        smc_surface(*vertices, decay=0.0)
    assert "changes sign" in str(info.value) and "PHYSICAL_STATES" in str(info.value)


def test_smc_physical_surface(vertices, smc):
    vA, vB = vertices
    assert smc.status == "optimal" and smc.states == PHYSICAL_STATES
    np.testing.assert_allclose(smc.S @ smc.B_bar, np.eye(2), atol=1e-9)
    np.testing.assert_allclose(smc.B_bar, vB.mean(axis=0), rtol=1e-12, atol=1e-15)
    assert np.all(smc.S[:, 5:] == 0.0)
    # LMI certificate rechecked here, in the scaled coordinates.
    tx, tu = DEGREE_STATE_SCALE[:5], DEGREE_INPUT_SCALE
    Bb = smc.B_bar[:5] / tx[:, None] * tu[None, :]
    N = np.linalg.svd(Bb.T)[2][2:].T
    for Ai in vA[:, :5, :5] / tx[:, None] * tx[None, :]:
        L = N.T @ (Ai @ smc.X + smc.X @ Ai.T + 2 * smc.decay * smc.X) @ N
        assert np.linalg.eigvalsh(L).max() < 0
    assert np.linalg.eigvalsh(smc.X).min() > 0
    assert smc.sliding_poles_worst_nominal <= -0.3 * (1 - 1e-6)
    # At the vertices with their own B_i.
    at_vertices = sliding_dynamics_check(smc.S, vA, vB)
    assert at_vertices.stable and at_vertices.worst_real == pytest.approx(smc.sliding_poles_worst)
    assert at_vertices.dropped_states == (5, 6)


def test_smc_physical_surface_on_true_samples(samples, smc):
    check = sliding_dynamics_check(smc.S, samples.A, samples.B, input_scale=DEGREE_INPUT_SCALE)
    assert check.stable and check.worst_real < -0.1
    assert check.poles.shape == (41, 33, 3)
    assert check.min_sigma_SB > 0.05


def test_sliding_check_separates_the_structural_zeros():
    rng = np.random.default_rng(4)
    A, B = rng.standard_normal((6, 6)), rng.standard_normal((6, 2))
    S = rng.standard_normal((2, 6))
    check = sliding_dynamics_check(S, A, B)
    Aeq = A - B @ np.linalg.solve(S @ B, S @ A)
    full = np.sort_complex(np.linalg.eigvals(Aeq))
    expected = np.sort_complex(np.concatenate([check.poles, [0.0, 0.0]]))
    np.testing.assert_allclose(full, expected, atol=1e-9)


def test_smc_bad_inputs(vertices):
    vA, vB = vertices
    with pytest.raises(ValueError, match="vertex_A"):
        smc_surface(vA[0], vB[0])
    with pytest.raises(ValueError, match="B_bar"):
        smc_surface(vA, vB, states=PHYSICAL_STATES, B_bar="median")
    with pytest.raises(ValueError, match="feed back"):
        smc_surface(vA, vB, states=(0, 1, 2, 3))  # h drives V, alpha, q
    with pytest.raises(ValueError, match="non-finite"):
        smc_surface(np.where(vA == vA[0, 0, 0], np.nan, vA), vB)
    with pytest.raises(ValueError, match="S must"):
        sliding_dynamics_check(np.zeros((7, 2)), vA, vB)
    with pytest.raises(ValueError, match="outside"):
        sliding_dynamics_check(np.ones((2, 7)), vA, vB, states=PHYSICAL_STATES)


def test_sliding_check_reports_singular_SB(vertices):
    vA, vB = vertices
    # A surface on the integral states only: S B = 0, no equivalent control anywhere.
    check = sliding_dynamics_check(np.eye(7)[[5, 6]], vA, vB, states=range(7))
    assert check.n_singular_SB == 12 and check.n_unstable == 12 and not check.stable
    assert check.worst_real == math.inf and np.all(np.isnan(check.poles))
    # One singular point among good ones is found at its index.
    S = np.eye(7)[[2, 0]]  # s = (q, V): S B = [[B31, B32], [B11, B12]]
    B = vB.copy()
    B[4, 2, :] = 0.0  # no pitch effect of the inputs at vertex 4: S B singular there only
    check = sliding_dynamics_check(S, vA, B, states=range(7))
    assert check.n_singular_SB == 1 and check.min_sigma_SB_index == (4,)
    assert check.worst_index == (4,) and np.all(np.isfinite(np.delete(check.poles, 4, axis=0)))
