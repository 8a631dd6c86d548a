"""H-infinity synthesis routes, their failure modes, and the frozen-point design on the aircraft."""

from __future__ import annotations

import numpy as np
import pytest

from morphsim.design import frozen as fr
from morphsim.design import lpv
from morphsim.design import synthesis as sy
from morphsim.design.verify import hinf_norm, verify_closed_loops
from morphsim.errors import ComputationError, InputError


def _toy_vertices():
    """Two stabilizable 7-state vertices with the aircraft's integrator structure."""
    A = np.zeros((2, 7, 7))
    B = np.zeros((2, 7, 2))
    for k, (a22, a32) in enumerate(((-2.0, -20.0), (-3.0, -40.0))):
        A[k, 0, 0], A[k, 0, 1], A[k, 0, 3] = -0.02, 4.0, -9.8
        A[k, 1, 1], A[k, 1, 2], A[k, 2, 1] = a22, 1.0, a32
        A[k, 3, 2] = 1.0
        A[k, 4, 1], A[k, 4, 3] = -170.0, 170.0
        A[k, 5, 0] = A[k, 6, 4] = 1.0
        B[k, 0, 1], B[k, 1, 0], B[k, 2, 0] = 0.14, -0.12, -15.0 - 5 * k
    return A, B


def test_pdc_common_on_a_feasible_polytope():
    A, B = _toy_vertices()
    result = sy.pdc_common(A, B)
    assert result.gamma <= min(1.2 * result.gamma_min, 10.0) + 1e-9
    s = sy.SynthesisSettings()
    for w in (0.0, 0.3, 1.0):
        Ap = (1 - w) * A[0] + w * A[1]
        Bp = (1 - w) * B[0] + w * B[1]
        Kp = (1 - w) * result.vertex_K[0] + w * result.vertex_K[1]
        Acl = Ap + Bp @ Kp
        eig = np.linalg.eigvals(Acl)
        assert eig.real.max() < -0.9 * s.decay
        assert np.abs(eig).max() < s.disk_radius
        norm, _ = hinf_norm(Acl, s.B2, s.C)
        assert norm <= result.gamma * 1.01


def test_bad_shapes_and_impossible_targets():
    # Bad settings and shapes are input errors; a target the LMIs cannot meet is a failed
    # computation (morphsim.errors).
    assert issubclass(sy.SynthesisInputError, InputError)
    assert issubclass(sy.SynthesisError, ComputationError)
    A, B = _toy_vertices()
    with pytest.raises(sy.SynthesisInputError, match="do not match"):
        sy.pdc_common(A, B[:, :, :1])
    with pytest.raises(sy.SynthesisError, match="gamma"):
        sy.pdc_common(A, B, sy.SynthesisSettings(gamma_max=1e-6))
    with pytest.raises(sy.SynthesisInputError, match="B2 must be 7 x nw"):
        sy.SynthesisSettings(B2=np.zeros((5, 3)))
    with pytest.raises(sy.SynthesisInputError, match="decay"):
        sy.SynthesisSettings(decay=-1.0)


def test_no_common_lyapunov_matrix_across_the_singular_curve(params):
    # Necessary for the pdc and lfr routes: one Q with free gains at every point. It fails once
    # the points straddle the curve where eq. (17) makes trim singular.
    s = lpv.sample_lpv(params, 11, 9)
    low = s.sweep_ratio <= 0.4 + 1e-9
    assert sy.common_lyapunov_feasible(s.A[low].reshape(-1, 7, 7), s.B[low].reshape(-1, 7, 2)) == (
        "optimal"
    )
    status = sy.common_lyapunov_feasible(s.A.reshape(-1, 7, 7), s.B.reshape(-1, 7, 2))
    assert status.startswith("infeasible")


def test_frozen_design_on_aircraft_points(params):
    s = lpv.sample_lpv(params, 3, 2)
    settings = sy.SynthesisSettings()
    design = fr.frozen_design(s.sweep_ratio, s.span_ratio, s.A, s.B, settings, workers=1)
    check = verify_closed_loops(
        s.A,
        s.B,
        design.K,
        settings.B2,
        settings.C,
        10.0,
        region={"radius": settings.disk_radius, "damping": settings.damping * (1 - 1e-6)},
    )
    assert check["all_hurwitz"] and check["n_outside_region"] == 0
    # Each node meets its own decay bound: the setting, or a fallback where the plant forces it.
    assert np.all(check["per_point"]["max_real"] <= -design.decay * (1 - 1e-6))
    assert set(np.unique(design.decay)) <= set(settings.decays)
    hinf = check["per_point"]["hinf_norm"]
    assert np.all(hinf <= 1.01 * design.gamma)  # the LMI bound holds where it is deployed
    assert np.all(design.gamma <= np.maximum(1.2 * design.gamma_min, 10.0) + 1e-9)
    assert design.lmi_margin > -1e-3
    np.testing.assert_allclose(design.verified_norm, hinf, rtol=1e-6)
    # Scaled gains inside the cap (Q >= I makes ||K_s|| <= kappa <= cap).
    scale = sy.Scaling.of(settings)
    K_s = np.linalg.inv(scale.Tu) @ design.K @ scale.Tx
    assert np.linalg.norm(K_s, 2, axis=(-2, -1)).max() <= settings.gain_cap * (1 + 1e-6)


def test_the_damping_sector_lifts_the_lightly_damped_pitch_pair(params):
    """Without the sector the LMIs leave the high-sweep pitch pair near its decay bound."""
    from dataclasses import replace

    S, _ = lpv.sample_point(params, 1.0, 0.0)
    A, B = S[:, :7], S[:, 7:]
    zeta = {}
    for damping in (0.0, 0.35):
        fr._init_worker(replace(sy.SynthesisSettings(), damping=damping))
        node = fr._solve_node(A, B)
        poles = np.linalg.eigvals(A + B @ node.K)
        zeta[damping] = float((-poles.real / np.abs(poles)).min())
    assert zeta[0.0] < 0.1 and zeta[0.35] >= 0.35 * (1 - 1e-6)


def test_node_falls_back_to_a_slower_decay_only_next_to_the_singular_curve(params):
    fr._init_worker(sy.SynthesisSettings())
    far = fr._solve_node(*np.split(lpv.sample_point(params, 0.2, 0.4)[0], [7], axis=1))
    near = fr._solve_node(*np.split(lpv.sample_point(params, 0.65, 0.275)[0], [7], axis=1))
    assert far.decay == 0.5 and near.decay < 0.5


def test_refine_gain_lowers_the_true_norm_inside_the_pole_region(params):
    # Next to the singular trim curve the frozen LMI is conservative: its best gamma there is
    # far above what a gain achieves. Start the refinement from the LMI's gain.
    S, _ = lpv.sample_point(params, 0.625, 0.375)
    A, B = S[:, :7], S[:, 7:]
    settings = sy.SynthesisSettings(refine_evaluations=1500)
    fr._init_worker(settings)
    node = fr._WORKER[0].solve(A, B)
    start = hinf_norm(A + B @ node.K, settings.B2, settings.C)[0]
    K, norm = fr.refine_gain(A, B, node.K, settings, node.decay)
    assert norm < start
    assert norm == pytest.approx(hinf_norm(A + B @ K, settings.B2, settings.C)[0], rel=1e-6)
    poles = np.linalg.eigvals(A + B @ K)
    assert poles.real.max() <= -node.decay and np.abs(poles).max() <= settings.disk_radius
    assert (-poles.real / np.abs(poles)).min() >= settings.damping
    assert np.all(np.isfinite(K))


def test_gain_interpolation_is_exact_at_nodes_linear_between_and_the_laws_arithmetic():
    from morphsim.util import bilinear, grid_position

    x, y = np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.5])
    table = np.add.outer(2 * x, 3 * y)[..., None]
    nodes = np.zeros(table.shape[:2])
    design = fr.FrozenDesign(
        sweep_grid=x, span_grid=y, K=table, gamma_min=nodes, gamma=nodes, kappa=nodes,
        gain_minimized=nodes.astype(bool), lmi_margin=0.0, solve_seconds=0.0,
        verified_norm=nodes, refined=nodes.astype(bool), decay=nodes,
    )  # fmt: skip
    assert design.gain_at(1.0, 0.5)[0] == 3.5
    assert design.gain_at(1.5, 0.25)[0] == pytest.approx(3.75)
    assert design.gain_at(9.0, -1.0)[0] == 4.0  # clamped
    i, s = grid_position(x, 0.3)
    j, t = grid_position(y, 0.1)
    assert design.gain_at(0.3, 0.1)[0] == bilinear(table, i, s, j, t)[0]  # what the laws fly


def test_pdlf_on_a_feasible_polytope():
    A, B = _toy_vertices()

    def weights_at(p):
        return np.array([1.0 - p[0], p[0]])

    def rates_at(p):
        return np.array([-1.0, 1.0]), np.zeros(2)

    points = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    result = sy.pdlf(weights_at, A, B, points, rates_at)
    assert result.gamma <= 10.0
    for w in (0.0, 0.25, 0.5, 1.0):
        weights = weights_at([w])
        K = result.gain_at(weights)
        Acl = np.tensordot(weights, A, 1) + np.tensordot(weights, B, 1) @ K
        assert np.linalg.eigvals(Acl).real.max() < 0.0
