"""Cross-check of eqs. (11)-(14) in dynamics.py against an independent Kane derivation.

The symbolic derivation lives in :mod:`morphsim.aircraft.multibody_check`; the momentum test at
the end needs no sympy at all and uses its own kinematics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.aircraft import dynamics
from morphsim.aircraft import multibody_check as mc
from morphsim.aircraft.dynamics import MorphingState, Perturbation
from morphsim.aircraft.parameters import AircraftParameters, load_parameters

try:
    import sympy as sp
except ImportError:  # a test extra; the momentum test of dynamics.py runs without it
    sp = None
needs_sympy = pytest.mark.skipif(sp is None, reason="sympy (test extra) is not installed")

RTOL = 1e-9
N_POINTS = 40


@pytest.fixture(scope="module")
def params() -> AircraftParameters:
    return load_parameters()


def _random_points(seed: int, n: int = N_POINTS, rates: bool = True) -> list[tuple]:
    """States, controls, shapes (with rates) and perturbations drawn with a fixed seed."""
    rng = np.random.default_rng(seed)
    points = []
    for _ in range(n):
        state = np.array([
            rng.uniform(120.0, 230.0),
            math.radians(rng.uniform(-10.0, 10.0)),
            rng.uniform(-0.5, 0.5),
            rng.uniform(-0.4, 0.4),
            rng.uniform(3000.0, 12000.0),
        ])  # fmt: skip
        shape = (rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.8))
        derivatives = (
            rng.uniform(-1.0, 1.0, 2) * (0.5, 0.4) if rates else np.zeros(2),
            rng.uniform(-1.0, 1.0, 2) * (3.0, 2.0) if rates else np.zeros(2),
        )
        morph = MorphingState(*shape, *derivatives[0], *derivatives[1])
        perturbation = Perturbation(*rng.uniform(-0.3, 0.3, 4), mass=rng.uniform(-0.05, 0.05))
        controls = (math.radians(rng.uniform(-10.0, 10.0)), rng.uniform(0.0, 100.0))
        points.append((state, *controls, morph, perturbation))
    return points


def _close(a: np.ndarray, b: np.ndarray, scale: np.ndarray) -> bool:
    # Relative to each component's size, floored by a scale so near-zero rates don't blow up.
    return bool(np.all(np.abs(a - b) <= RTOL * np.maximum(np.abs(b), scale)))


# Floors for [Vdot, alphadot, qdot, thetadot, hdot] and for the force rows (N, N, N m, -, -).
DERIV_SCALE = np.array([1.0, 1e-2, 1e-2, 1e-2, 1.0])
FORCE_SCALE = np.array([100.0, 100.0, 100.0, 1e-2, 1.0])


# --- symbolic ---------------------------------------------------------------------------------
@needs_sympy
def test_eq12_and_eq13_match_kane_exactly():
    dE, dF, _ = mc.kane_minus_paper()
    assert dE == sp.zeros(3, 3)
    assert dF == sp.zeros(3, 1)


@needs_sympy
def test_corrected_eq14_matches_kane_exactly():
    _, _, dW = mc.kane_minus_paper(corrected=True)
    assert dW == sp.zeros(3, 1)


@needs_sympy
def test_printed_eq14_has_exactly_the_four_misprints():
    s = mc.derive_kane_equations().symbols
    m_1, m_2, l_1, l_D, q = s["m_1"], s["m_2"], s["l_1"], s["l_Delta"], s["q"]
    dL, ddL, dD = s["dLam"], s["ddLam"], s["dDel"]
    sL, cL, sa, ca = sp.sin(s["Lam"]), sp.cos(s["Lam"]), sp.sin(s["alpha"]), sp.cos(s["alpha"])
    # printed - derived, term by term:
    coriolis = -2 * q * m_1 * l_1 * (ddL - dL) * sa * cL  # W1: Lambda'' printed for Lambda'
    bracket = (-3 + 2) * dD * dL * cL + (2 - 1) * l_D * dL**2 * sL  # W1, W2 outer-wing bracket
    wing_inertia = (-2 + 4) * q * dL * (s["J_2"] + s["J_3"]) * sL * cL  # W3: 2 printed for 4
    expected = (coriolis - 2 * m_2 * ca * bracket, 2 * m_2 * sa * bracket, wing_inertia)
    for got, want in zip(mc.printed_eq14_minus_kane(), expected, strict=True):
        assert mc.canonical(got - want) == 0


@needs_sympy
def test_spanwise_panel_inertia_is_a_constant_pitch_inertia():
    # Justifies lumping I_spanwise into J_y: it adds 4 I_s to E33 and nothing else.
    model = mc.derive_kane_equations()
    I_s = model.spanwise_inertia
    assert model.generalized_mass.diff(I_s) == sp.diag(0, 0, 4)
    assert model.generalized_forcing.diff(I_s).applyfunc(mc.canonical) == sp.zeros(3, 1)


@needs_sympy
def test_generalized_mass_is_symmetric_and_its_row_scaling_is_eq12():
    model = mc.derive_kane_equations()
    G = model.generalized_mass
    assert (G - G.T).applyfunc(mc.canonical) == sp.zeros(3, 3)
    G = G.subs(model.spanwise_inertia, 0)
    V = model.symbols["V"]
    assert (sp.diag(1, 1 / V, 1) * G - model.E).applyfunc(mc.canonical) == sp.zeros(3, 3)


# --- numeric against dynamics.py --------------------------------------------------------------
@needs_sympy
def test_derived_form_matches_kane(params):
    for state, elevator, throttle, morph, pert in _random_points(seed=11):
        args = (state, elevator, throttle, params, morph, pert)
        kane = mc.kane_state_derivative(*args)
        model = dynamics.state_derivative(*args, form="derived")
        assert _close(model, kane, DERIV_SCALE), (morph, model, kane)
        forces = dynamics.generalized_forces(*args, form="derived")
        assert _close(forces, mc.kane_generalized_forces(*args), FORCE_SCALE)


@needs_sympy
def test_forms_agree_with_kane_without_morphing_rates(params):
    for state, elevator, throttle, morph, pert in _random_points(seed=12, rates=False):
        args = (state, elevator, throttle, params, morph, pert)
        kane = mc.kane_state_derivative(*args)
        for form in ("derived", "printed"):
            assert _close(dynamics.state_derivative(*args, form=form), kane, DERIV_SCALE)


@needs_sympy
def test_printed_form_disagrees_with_kane_when_morphing(params):
    for state, elevator, throttle, morph, pert in _random_points(seed=13):
        args = (state, elevator, throttle, params, morph, pert)
        still = MorphingState.frozen(morph.sweep_ratio, morph.span_ratio)
        frozen = (state, elevator, throttle, params, still, pert)
        # The morphing terms W alone: forces minus the same forces with the rates set to zero.
        W_kane = mc.kane_generalized_forces(*args) - mc.kane_generalized_forces(*frozen)
        printed_forces = [dynamics.generalized_forces(*a, form="printed") for a in (args, frozen)]
        W_printed = printed_forces[0] - printed_forces[1]
        # Not round-off: some row of the printed W is off by more than 1 % of itself (2.5 % to
        # 23 % over these points)...
        assert np.max(np.abs(W_printed - W_kane)[:3] / np.abs(W_kane[:3])) > 1e-2
        # ... and the state derivative by far more than the derived form's 1e-9 agreement.
        kane = mc.kane_state_derivative(*args)
        printed = dynamics.state_derivative(*args, form="printed")
        assert np.max(np.abs(printed - kane) / np.maximum(np.abs(kane), DERIV_SCALE)) > 1e4 * RTOL


@needs_sympy
def test_generalized_mass_matrix_is_symmetric_and_matches_kane(params):
    for state, _, _, morph, pert in _random_points(seed=14):
        V, alpha = state[0], state[1]
        G = dynamics.generalized_mass_matrix(alpha, V, params, morph, pert)
        np.testing.assert_allclose(G, G.T, rtol=0, atol=1e-12 * np.abs(G).max())
        np.testing.assert_allclose(
            G, mc.kane_generalized_mass_matrix(alpha, V, params, morph, pert), rtol=RTOL, atol=1e-9
        )
        assert np.all(np.linalg.eigvalsh(G) > 0.0)


# --- momentum conservation (no sympy, own kinematics) -----------------------------------------
MANOEUVRE_S = 2.0


def _smoothstep(t: float) -> tuple[float, float, float]:
    """Quintic 0 -> 1 over MANOEUVRE_S with zero rate and acceleration at both ends (C2)."""
    tau = min(max(t / MANOEUVRE_S, 0.0), 1.0)
    s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / MANOEUVRE_S
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / MANOEUVRE_S**2
    return s, ds, dds


def _morph(t: float) -> MorphingState:
    # lambda 0 -> 1 and xi 0.8 -> 0 together.
    s, ds, dds = _smoothstep(t)
    return MorphingState(s, 0.8 * (1.0 - s), ds, -0.8 * ds, dds, -0.8 * dds)


def _rotation(theta: float) -> np.ndarray:
    """Body -> inertial (x forward, z down), pitched up by theta about y."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _momenta(state: np.ndarray, morph: MorphingState, p: AircraftParameters):
    """Inertial linear momentum and angular momentum about the system CG, of all five bodies."""
    V, alpha, q, theta = state[:4]
    sweep_max = math.radians(p.max_sweep_deg)
    Lam, dLam = morph.sweep_ratio * sweep_max, morph.sweep_rate * sweep_max
    sL, cL = math.sin(Lam), math.cos(Lam)
    l_1 = p.inner_wing_length_m
    rho_outer = l_1 - 0.5 * p.outer_wing_length_m + morph.span_ratio * l_1
    drho_outer = morph.span_rate * l_1
    omega = np.array([0.0, q, 0.0])
    v_pivot = V * np.array([math.cos(alpha), 0.0, math.sin(alpha)])

    # (mass, position, relative velocity in B, inertia about own CG in B, own angular velocity)
    parts = [
        (p.body_mass_kg, np.array([p.body_cg_offset_m, 0.0, 0.0]), np.zeros(3),
         np.diag([0.0, p.body_inertia_kgm2, 0.0]), omega),
    ]  # fmt: skip
    for side in (1.0, -1.0):
        chord = np.array([cL, side * sL, 0.0])
        normal = np.array([0.0, 0.0, 1.0])
        for mass, J, rho, drho in (
            (p.inner_wing_mass_kg, p.inner_wing_inertia_kgm2, 0.5 * p.inner_wing_length_m, 0.0),
            (p.outer_wing_mass_kg, p.outer_wing_inertia_kgm2, rho_outer, drho_outer),
        ):
            span = np.array([-sL, side * cL, 0.0])
            r, dr = rho * span, drho * span + rho * dLam * np.array([-cL, -side * sL, 0.0])
            # Thin plate, spanwise inertia 0: chordwise J and normal J.
            inertia = J * (np.outer(chord, chord) + np.outer(normal, normal))
            parts.append((mass, r, dr, inertia, omega + side * dLam * normal))

    R = _rotation(theta)
    masses = np.array([m for m, *_ in parts])
    positions = np.array([R @ r for _, r, *_ in parts])
    velocities = np.array([R @ (v_pivot + np.cross(omega, r) + dr) for _, r, dr, *_ in parts])
    P = masses @ velocities
    r_cg, v_cg = masses @ positions / masses.sum(), P / masses.sum()
    orbital = masses[:, None] * np.cross(positions - r_cg, velocities - v_cg)
    H = orbital.sum(axis=0) + sum(R @ (inertia @ w) for *_, inertia, w in parts)
    return P, H, masses[0] * velocities[0]


def _rk4(f, x: np.ndarray, t_end: float, dt: float) -> list[tuple[float, np.ndarray]]:
    path, t = [(0.0, x)], 0.0
    for _ in range(round(t_end / dt)):
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x, t = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + dt
        path.append((t, x))
    return path


def _momentum_drift(model: str, params: AircraftParameters):
    """Largest relative drift of P and H_cg, and of the fuselage's own momentum, over the run."""
    p = params.replace(gravity_mps2=0.0)
    if model == "kane":
        xdot = mc.kane_state_derivative
    else:

        def xdot(*args):
            return dynamics.state_derivative(*args, form=model)

    x0 = np.array([170.0, 0.05, 0.3, 0.1, 9000.0])
    path = _rk4(lambda t, x: xdot(x, 0.0, 0.0, p, _morph(t)), x0, MANOEUVRE_S + 0.2, 2e-3)
    momenta = [_momenta(x, _morph(t), p) for t, x in path]
    P0, H0, body0 = momenta[0]
    dP = max(np.linalg.norm(P - P0) for P, _, _ in momenta) / np.linalg.norm(P0)
    dH = max(np.linalg.norm(H - H0) for _, H, _ in momenta) / np.linalg.norm(H0)
    # The fuselage alone does exchange momentum with the wings: conservation is not trivial.
    d_body = max(np.linalg.norm(b - body0) for *_, b in momenta) / np.linalg.norm(P0)
    return dP, dH, d_body


@pytest.fixture
def no_loads(monkeypatch):
    zero = dynamics.AeroLoads(0.0, 0.0, 0.0, 0.0, 0.0)
    monkeypatch.setattr(dynamics, "aero_loads", lambda *args, **kwargs: zero)  # the Kane model
    monkeypatch.setattr(dynamics, "loads", lambda *args, **kwargs: (0.0,) * 5)  # the kernel


@pytest.mark.parametrize("model", ["derived", pytest.param("kane", marks=needs_sympy)])
def test_momentum_is_conserved_through_morphing(model, params, no_loads):
    dP, dH, d_body = _momentum_drift(model, params)
    assert d_body > 1e-4  # the wings push the fuselage about by this much
    assert dP < 1e-11
    assert dH < 1e-10


def test_printed_form_violates_momentum_conservation(params, no_loads):
    dP, dH, _ = _momentum_drift("printed", params)
    assert dP > 1e-5
    assert dH > 1e-3
