"""Morphing schedule, the four sampled control laws and the closed loops.

The laws are tested here on their own, independent of the synthesis, so the fixture builds
simple gains: per-vertex continuous LQR gains on the TP vertices of a coarse design model, and an
SMC surface ``S = B^T P`` from the LQR Riccati solution at (0, 0.8), normalized so that S B = I
there. The designed K and S (:mod:`morphsim.design`) are flown in tests/test_controller_design.py
and tests/test_fmus.py.

What these gains give (asserted below): the scheduled closed loop A(p) + B(p) K(p) is Hurwitz
for lambda <= 0.5 and lambda >= 0.875 but not in between, where a real eigenvalue crosses zero
(max real part about +0.1 1/s); ISMC's E(p) = F C (A + B K)^-1 is then very large there. The
constant S stabilizes the SMC's sliding motion only on the (0, 0.8) side of the band where eq.
(17) has no trim; past lambda ~ 0.55 on the paper's path it is unstable.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from morphsim.aircraft.trim import operating_point
from morphsim.control.closed_loop import ClosedLoopError, run_closed_loop
from morphsim.control.data import ControllerData
from morphsim.control.laws import (
    PAPER_AISMC,
    AISMCGains,
    AISMCLaw,
    HInfLaw,
    IllConditionedError,
    ISMCLaw,
    reaching_gain,
)
from morphsim.control.schedule import MorphingSchedule
from morphsim.control.smc import SMCLaw
from morphsim.design.model import (
    DesignConfig,
    build_design_model,
    load_design_model,
    save_design_model,
)

DEG = math.pi / 180.0
# LQR scaling: acceptable excursions of the states and inputs (Bryson's rule).
X_SCALE = np.array([2.0, 3 * DEG, 2 * DEG, 3 * DEG, 3.0, 10.0, 30.0])
U_SCALE = np.array([1.5 * DEG, 5.0])
DEVIATION = [1.0, 0.5 * DEG, 0.0, 0.0, 2.0]  # dV, dalpha, dq, dtheta, dh
FROZEN = MorphingSchedule(start_s=1e6, start=(0.0, 0.8), end=(0.0, 0.8))
LPV_MANOEUVRE = MorphingSchedule(start_s=1.0, duration_s=4.0)  # morphing while x is large


def _lqr(A, B):
    Q, R = np.diag(X_SCALE**-2.0), np.diag(U_SCALE**-2.0)
    P = solve_continuous_are(A, B, Q, R)
    return -np.linalg.solve(R, B.T @ P), P


@pytest.fixture(scope="module")
def artefact(tmp_path_factory, params):
    config = DesignConfig(n_sweep=11, n_span=9, n_random=0)
    model = build_design_model(params, config, cache_dir=tmp_path_factory.mktemp("cache"))
    out = tmp_path_factory.mktemp("design")
    save_design_model(model, out)
    return load_design_model(out)


@pytest.fixture(scope="module")
def data(artefact, params):
    K = np.array([_lqr(A, B)[0] for A, B in zip(artefact.vertex_A, artefact.vertex_B, strict=True)])
    A0, B0 = artefact.system(0.0, 0.8)
    S = B0.T @ _lqr(A0, B0)[1]
    S = np.linalg.solve(S @ B0, S)
    return ControllerData.from_design(artefact, K, np.eye(7)[:, :3], S, params=params)


def _laws(data):
    return [HInfLaw(data), ISMCLaw(data), AISMCLaw(data), SMCLaw(data)]


# Schedule -------------------------------------------------------------------------------------
def test_schedule_paper_default_and_endpoints():
    m = MorphingSchedule()
    assert (m.start_s, m.duration_s, m.start, m.end, m.profile) == (
        10.0, 10.0, (0.0, 0.8), (1.0, 0.0), "quintic")  # fmt: skip
    for t, shape in ((0.0, (0.0, 0.8)), (10.0, (0.0, 0.8)), (20.0, (1.0, 0.0)), (99.0, (1.0, 0.0))):
        s = m(t)
        assert (s.sweep_ratio, s.span_ratio) == shape
        assert (s.sweep_rate, s.span_rate, s.sweep_accel, s.span_accel) == (0.0,) * 4
    mid = m(15.0)
    assert mid.sweep_ratio == pytest.approx(0.5) and mid.span_ratio == pytest.approx(0.4)
    # Peak rate of the quintic: 15/8 of the mean rate.
    assert mid.sweep_rate == pytest.approx(1.875 / 10.0)
    assert mid.span_rate == pytest.approx(-0.8 * 1.875 / 10.0)


@pytest.mark.parametrize("profile, order", [("quintic", 2), ("cubic", 1), ("linear", 0)])
def test_schedule_derivatives_match_finite_differences(profile, order):
    m = MorphingSchedule(start_s=2.0, duration_s=3.0, start=(0.2, 0.7), end=(0.9, 0.1),
                         profile=profile)  # fmt: skip
    h = 1e-5
    for t in np.linspace(2.05, 4.95, 13):
        s, sp, sm = m(t), m(t + h), m(t - h)
        assert s.sweep_rate == pytest.approx((sp.sweep_ratio - sm.sweep_ratio) / (2 * h), rel=1e-6)
        assert s.span_rate == pytest.approx((sp.span_ratio - sm.span_ratio) / (2 * h), rel=1e-6)
        assert s.sweep_accel == pytest.approx(
            (sp.sweep_rate - sm.sweep_rate) / (2 * h), rel=1e-5, abs=1e-9
        )
        assert s.span_accel == pytest.approx(
            (sp.span_rate - sm.span_rate) / (2 * h), rel=1e-5, abs=1e-9
        )
    # Continuity at the ends: quintic C2, cubic C1 (acceleration jumps), linear C0 (its
    # acceleration, an impulse at the ends, is reported as 0).
    for t_end in (2.0, 5.0):
        inside = m(t_end + (1e-7 if t_end == 2.0 else -1e-7))
        assert (abs(inside.sweep_rate) < 1e-5) == (order >= 1)
        if order >= 1:
            assert (abs(inside.sweep_accel) < 1e-4) == (order >= 2)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"duration_s": 0.0}, "duration_s = 0.0"), ({"duration_s": -1.0}, "duration_s"),
     ({"start_s": math.nan}, "start_s"), ({"duration_s": math.inf}, "duration_s"),
     ({"start": (1.2, 0.0)}, r"start shape: sweep ratio lambda = 1.2 is outside"),
     ({"end": (0.5, 0.9)}, r"end shape: span ratio xi = 0.9 is outside the envelope \[0, 0.8\]"),
     ({"end": (0.5,)}, "pair"), ({"profile": "septic"}, "septic")],
)  # fmt: skip
def test_schedule_rejects_bad_inputs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MorphingSchedule(**kwargs)


def test_schedule_rejects_non_finite_time():
    with pytest.raises(ValueError, match="time t = nan"):
        MorphingSchedule()(math.nan)


# Controller data ------------------------------------------------------------------------------
def test_scheduled_model_matches_artefact_and_trim_tables(data, artefact, params):
    rng = np.random.default_rng(3)
    for lam, xi in np.column_stack([rng.uniform(0, 1, 25), rng.uniform(0, 0.8, 25)]):
        np.testing.assert_allclose(data.weights(lam, xi), artefact.weights(lam, xi), atol=1e-14)
        A, B, K = data.scheduled(lam, xi)
        A_ref, B_ref = artefact.system(lam, xi)
        np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(B, B_ref, rtol=1e-12, atol=1e-14)
        K_ref = np.tensordot(artefact.weights(lam, xi), data.vertex_K, 1)
        np.testing.assert_allclose(K, K_ref, rtol=1e-12, atol=1e-12)
    # Grid nodes are the design operating points; mid-cell is the mean of the four corners.
    for i, j in ((0, 8), (10, 0), (6, 5)):
        lam, xi = data.sweep_grid[i], data.span_grid[j]
        p = operating_point(params, lam, xi)
        assert data.trim(lam, xi) == pytest.approx((p.alpha_rad, p.elevator_rad, p.throttle_pct))
    lam, xi = 0.25, 0.45
    corners = [data.trim(a, b) for a in (0.2, 0.3) for b in (0.4, 0.5)]
    assert data.trim(lam, xi) == pytest.approx(tuple(np.mean(corners, axis=0)))


def test_trims_at_many_points_equal_trim_at_each_to_the_last_bit(data):
    """The vectorized trims (what a run's metrics use) against the per-sample trim the laws
    use: inside the grid, on its nodes and clamped outside it."""
    rng = np.random.default_rng(7)
    lam = np.concatenate([rng.uniform(-0.2, 1.2, 500), data.sweep_grid, [1.0, 0.0]])
    xi = np.concatenate([rng.uniform(-0.1, 0.9, 500), np.resize(data.span_grid, lam.size - 500)])
    each = np.array([data.trim(a, b) for a, b in zip(lam, xi, strict=True)])
    assert np.array_equal(data.trims(lam, xi), each)


def test_controller_data_validation(data):
    fields = {f: getattr(data, f) for f in data.__dataclass_fields__}
    with pytest.raises(ValueError, match=r"vertex_K has shape \(12, 7, 2\); expected \(12, 2, 7\)"):
        ControllerData(**{**fields, "vertex_K": np.swapaxes(data.vertex_K, 1, 2)})
    with pytest.raises(ValueError, match=r"F = .* must be full rank"):
        ControllerData(**{**fields, "F": np.ones((2, 2))})
    with pytest.raises(ValueError, match="smc_surface must be finite"):
        ControllerData(**{**fields, "smc_surface": np.full((2, 7), np.nan)})


def test_stand_in_gains_hurwitz_outside_the_band(data):
    """Documents the LQR stand-in: Hurwitz away from the band, not inside it."""
    worst_out, worst_in = -np.inf, -np.inf
    for lam in np.linspace(0.0, 1.0, 41):
        for xi in np.linspace(0.0, 0.8, 17):
            A, B, K = data.scheduled(lam, xi)
            re = np.linalg.eigvals(A + B @ K).real.max()
            if 0.5 < lam < 0.875:
                worst_in = max(worst_in, re)
            else:
                worst_out = max(worst_out, re)
    assert worst_out < -0.02
    assert 0.0 < worst_in < 0.15  # not Hurwitz in the band: the real synthesis must fix this


# Laws: single samples -------------------------------------------------------------------------
def test_step_rejects_bad_inputs(data):
    law = HInfLaw(data)
    y = [170.15, 0.0, 0.0, 0.0, 9144.0]
    with pytest.raises(ValueError, match="measurement alpha = nan is not finite"):
        law.step(0.0, 0.002, [170.15, math.nan, 0.0, 0.0, 9144.0], 0.0, 0.8)
    with pytest.raises(ValueError, match=r"measurements have shape \(4,\)"):
        law.step(0.0, 0.002, y[:4], 0.0, 0.8)
    with pytest.raises(ValueError, match=r"dt = 0\.0 s must be > 0"):
        law.step(0.0, 0.0, y, 0.0, 0.8)
    with pytest.raises(ValueError, match="dt = inf"):
        law.step(0.0, math.inf, y, 0.0, 0.8)
    with pytest.raises(ValueError, match=r"span ratio xi = 0\.85 is outside"):
        law.step(0.0, 0.002, y, 0.0, 0.85)
    with pytest.raises(ValueError, match="V_ref = nan"):
        law.step(0.0, 0.002, y, 0.0, 0.8, V_ref=math.nan)


def test_equivalent_control_is_the_state_feedback(data):
    """Pointwise matching: with s = 0 the ISMC and AISMC give exactly du = K(p) x."""
    rng = np.random.default_rng(7)
    for lam, xi in ((0.0, 0.8), (0.3, 0.1), (0.9, 0.6), (1.0, 0.0)):
        a, _, _ = data.trim(lam, xi)
        noise = rng.normal(0.0, 1.0, 5) * [0.5, 0.01, 0.01, 0.01, 1.0]
        y = np.array([170.15, a, 0.0, a, 9144.0]) + noise
        K = data.scheduled(lam, xi)[2]
        for law in (ISMCLaw(data), AISMCLaw(data)):
            _, _, diag = law.step(0.0, 0.002, y, lam, xi)
            assert np.all(diag["s"] == 0.0)
            np.testing.assert_allclose(diag["du"], K @ diag["x"], rtol=1e-9, atol=1e-12)
            E = np.linalg.solve((law.schedule(lam, xi).A + law.schedule(lam, xi).B @ K).T,
                                data.C.T).T  # fmt: skip
            np.testing.assert_allclose(E @ (data.scheduled(lam, xi)[0]
                                            + data.scheduled(lam, xi)[1] @ K), data.C,
                                       atol=1e-9)  # fmt: skip


def test_saturation_and_anti_windup(data):
    """A long saturation freezes the integrators that push further, and lets them unwind."""
    law = HInfLaw(data)
    a = data.trim(0.0, 0.8)[0]
    K = data.scheduled(0.0, 0.8)[2]
    # A large speed deficit drives the throttle to a limit.
    y = np.array([170.15 - 40.0, a, 0.0, a, 9144.0])
    for k in range(5000):  # 10 s of samples
        elevator, throttle, diag = law.step(k * 0.002, 0.002, y, 0.0, 0.8)
        assert data.lower_limits[0] <= elevator <= data.upper_limits[0]
        assert data.lower_limits[1] <= throttle <= data.upper_limits[1]
    assert diag["saturated"][1] and diag["integrators_frozen"][0]
    assert throttle in (0.0, 100.0)
    assert law.integrals[0] == 0.0  # without anti-windup: 10 s * -40 m/s = -400 m
    # Unwinding: integrals preloaded to saturate the throttle, error of the opposite sign.
    I_sat = 200.0 / K[1, 5]  # asks for +200 % throttle
    law.reset(integrals=(I_sat, 0.0))
    dV = -0.5 * np.sign(K[1, 5])
    _, throttle, diag = law.step(0.0, 0.002, y + np.array([40.0 + dV, 0, 0, 0, 0]), 0.0, 0.8)
    assert throttle == 100.0 and not diag["integrators_frozen"][0]
    assert law.integrals[0] == pytest.approx(I_sat + 0.002 * dV)
    # ISMC: the integral of e = C x inside s is frozen too (it would reach 10 s * I_sat).
    for ismc in (ISMCLaw(data), AISMCLaw(data)):
        ismc.reset(integrals=(I_sat, 0.0))
        for k in range(5000):
            _, throttle, diag = ismc.step(k * 0.002, 0.002, y, 0.0, 0.8)
        assert throttle == 100.0 and diag["surface_integral_frozen"][0]
        assert ismc.integrals[0] == I_sat and diag["surface_integral"][0] == 0.0


def test_ill_conditioned_input_matrix_and_gain_bounds(data):
    fields = {f: getattr(data, f) for f in data.__dataclass_fields__}
    S = np.zeros((2, 7))
    S[0, 4] = S[1, 6] = 1.0  # dh and int e_h: no direct input, S B = 0
    bad = ControllerData(**{**fields, "smc_surface": S})
    with pytest.raises(IllConditionedError, match=r"S B = .* at \(lambda, xi\) = \(0, 0.8\)"):
        SMCLaw(bad).step(0.0, 0.002, [170.15, 0.0, 0.0, 0.0, 9144.0], 0.0, 0.8)
    with pytest.raises(ValueError, match="overshoot"):
        SMCLaw(data, k2=600.0).step(0.0, 0.002, [170.15, 0.0, 0.0, 0.0, 9144.0], 0.0, 0.8)
    # ISMC: mu delta dt = 2.5 at dt = 5 ms. Exponential (default): g dt = 1 - exp(-2.5);
    # the printed Euler form is clipped to 1/dt.
    y = [170.15, 0.0, 0.0, 0.0, 9144.0]
    _, _, diag = ISMCLaw(data).step(0.0, 0.005, y, 0.0, 0.8)
    assert not diag["gain_clipped"]
    assert diag["reaching_gain"] == pytest.approx(-math.expm1(-2.5) / 0.005, rel=1e-12)
    _, _, diag = ISMCLaw(data, reaching="euler").step(0.0, 0.005, y, 0.0, 0.8)
    assert diag["gain_clipped"] and diag["reaching_gain"] == pytest.approx(200.0)
    _, _, diag = ISMCLaw(data, reaching="euler").step(0.0, 0.001, y, 0.0, 0.8)
    assert not diag["gain_clipped"] and diag["reaching_gain"] == pytest.approx(500.0)
    with pytest.raises(ValueError, match="max_gain_dt"):
        ISMCLaw(data, max_gain_dt=2.0)
    with pytest.raises(ValueError, match="reaching = 'tustin'"):
        ISMCLaw(data, reaching="tustin")
    assert (PAPER_AISMC.mu, PAPER_AISMC.delta, PAPER_AISMC.eta, PAPER_AISMC.epsilon) == (
        2.5, 200.0, 0.15, 0.10)  # fmt: skip


# LPV plant ------------------------------------------------------------------------------------
def _lpv(params, law, method="rk4", dt=0.002, t_end=6.0, disturbance=None,
         schedule=LPV_MANOEUVRE):  # fmt: skip
    return run_closed_loop(params, law, schedule, t_end_s=t_end, dt_s=dt, plant="lpv",
                           initial_deviation=DEVIATION, lpv_method=method,
                           disturbance=disturbance)  # fmt: skip


def _rel(a, b):
    return float(np.max(np.abs(a - b).max(axis=0) / np.abs(b).max(axis=0)))


def test_ismc_equals_hinf_on_the_lpv_plant(data, params):
    """Morphing from an initial deviation: equal to rounding on the Euler plant, O(dt) on RK4."""
    hinf = _lpv(params, HInfLaw(data), "euler")
    ismc = _lpv(params, ISMCLaw(data), "euler")
    assert np.ptp(hinf.shapes[:, 0]) == 1.0 and np.abs(hinf.lpv_states[-1]).max() > 0.05
    assert _rel(ismc.lpv_states, hinf.lpv_states) < 1e-9
    Ex = np.abs(ismc.lpv_states).max() * ismc.diagnostics["E_norm"].max()
    assert ismc.diagnostics["s_norm"].max() < 1e-12 * Ex  # s = 0 to rounding
    # Eq. (26) read literally, E(p(t)) (x - x(0)), leaves the surface while p varies.
    literal = _lpv(params, ISMCLaw(data, surface="absolute"), "euler", t_end=3.0)
    assert _rel(literal.lpv_states, hinf.lpv_states[: literal.times.size]) > 1e-2
    # RK4 plant: the held input leaves an O(dt^2) residual in s per sample, O(dt) in x.
    errors = []
    for dt in (0.002, 0.001):
        ref = _lpv(params, HInfLaw(data), dt=dt, t_end=3.0)
        errors.append(_rel(_lpv(params, ISMCLaw(data), dt=dt, t_end=3.0).lpv_states,
                           ref.lpv_states))  # fmt: skip
    assert errors[0] < 0.05 and 1.6 < errors[0] / errors[1] < 2.6


def test_aismc_adaptation_zero_on_the_nominal_model_and_grows_with_a_disturbance(data, params):
    nominal = _lpv(params, AISMCLaw(data), "euler").diagnostics
    disturbed = _lpv(params, AISMCLaw(data), "euler",
                     disturbance=[0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0]).diagnostics  # fmt: skip
    for key in ("A_hat", "w_hat"):
        assert np.all(np.diff(disturbed[key]) >= 0.0)
        assert disturbed[key][-1] > 1.0
        assert nominal[key][-1] < 1e-6 * disturbed[key][-1]
    # At dt = 2 ms, mu delta dt = 1: ISMC's exponential reaching has g dt = 1 - 1/e; the
    # adaptive f of AISMC raises it towards (never past) 1, so AISMC acts, unlike the clipped
    # Euler form, where it equals ISMC.
    dist = [0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0]
    g_dt = disturbed["reaching_gain"] * 0.002
    assert not disturbed["gain_clipped"].any()
    assert g_dt[0] == pytest.approx(-math.expm1(-1.0), rel=1e-12)
    assert g_dt.max() > 0.9 and g_dt.max() <= 1.0 and np.all(np.diff(g_dt[1:]) > -1e-12)
    ismc = _lpv(params, ISMCLaw(data), "euler", disturbance=dist).diagnostics
    assert ismc["s_norm"][-1] > 1.5 * disturbed["s_norm"][-1]  # the adaptation acts
    euler = _lpv(params, AISMCLaw(data, reaching="euler"), "euler", disturbance=dist)
    euler_ismc = _lpv(params, ISMCLaw(data, reaching="euler"), "euler", disturbance=dist)
    assert euler.diagnostics["gain_clipped"].mean() > 0.99
    np.testing.assert_allclose(euler.diagnostics["x"], euler_ismc.diagnostics["x"], rtol=1e-9,
                               atol=1e-12)  # fmt: skip


@pytest.mark.parametrize("eta", [0.15, 1e3, 1e7])
def test_exponential_reaching_never_overshoots_whatever_the_adaptive_gain(data, eta):
    """On the law's own model (Euler at the sample period, frozen shape), once s is moved off the
    surface, s_k+1 = exp(-f delta dt) s_k exactly: each component decays monotonically and never
    changes sign, however large the adaptation makes f."""
    dt, lam, xi = 0.002, 0.0, 0.8
    law = AISMCLaw(data, AISMCGains(PAPER_AISMC.mu, PAPER_AISMC.delta, eta, eta))
    A, B, _ = data.scheduled(lam, xi)
    alpha, _, _ = data.trim(lam, xi)
    x = np.array([0.05, 2e-4, 0.0, 2e-4, 0.1, 0.0, 0.0])  # a deviation: E x != 0 adapts f
    law.reset()
    s_hist, g_hist, sat_hist = [], [], []
    for k in range(400):
        if k == 5:  # move the motion off the surface through the law's own state (FMU state)
            state = law.get_state()
            state["_J"] = state["_J"] + np.array([1e-3, -1e-3])
            law.set_state(state)
        y = [data.V0_mps + x[0], alpha + x[1], x[2], alpha + x[3], data.h0_m + x[4]]
        law._integrals = x[5:].copy()  # the plant's integrator states are the law's
        elevator, throttle, diag = law.step(k * dt, dt, y, lam, xi)
        du = np.array([elevator, throttle]) - data.trim(lam, xi)[1:]
        x = x + dt * (A @ x + B @ du)
        s_hist.append(diag["s"])
        g_hist.append(diag["reaching_gain"])
        sat_hist.append(diag["saturated"].any())
    s_, g = np.array(s_hist)[6:], np.array(g_hist)[6:]
    now, nxt = s_[:-1], s_[1:]
    assert not np.any(np.array([d for d in sat_hist]))  # unsaturated: no re-seating
    assert np.abs(now[0]).min() > 1e-5  # moved off the surface
    # Above round-off (1e-6 of the offset; below it the residual of E (A + B K) = F C shows):
    live = np.abs(now) > 1e-6 * np.abs(now[0]).max()
    assert live[0].all()
    # s_k+1 = (1 - g dt) s_k with 0 <= 1 - g dt < 1: same sign, smaller (no overshoot), up to
    # round-off once the reaching is deadbeat.
    keep = 1.0 - g[:-1] * dt
    assert np.all((keep >= 0.0) & (keep < 1.0))
    predicted = keep[:, None] * now
    # The same round-off floor as ``live``: 1e-6 of the offset.
    np.testing.assert_allclose(nxt[live], predicted[live], rtol=1e-4,
                               atol=1e-6 * np.abs(now[0]).max())  # fmt: skip
    rates = np.logspace(-3, 9, 200)
    g_dt = np.array([reaching_gain(r, dt)[0] * dt for r in rates])
    assert np.all((g_dt > 0) & (g_dt <= 1.0)) and np.all(np.diff(g_dt) >= 0.0)


def test_closed_loop_error_names_the_time(data, params):
    def blows_up(t):
        return np.full(7, math.nan if t > 0.5 else 0.0)

    with pytest.raises(ClosedLoopError, match=r"failed at t = 0.50[24] s"):
        run_closed_loop(params, HInfLaw(data), FROZEN, t_end_s=1.0, plant="lpv",
                        disturbance=blows_up)  # fmt: skip


# Nonlinear plant ------------------------------------------------------------------------------
@pytest.mark.parametrize("index", range(4), ids=["Hinf", "ISMC", "AISMC", "SMC"])
def test_laws_stabilize_the_nonlinear_plant_at_a_frozen_shape(data, params, index):
    law = _laws(data)[index]
    r = run_closed_loop(params, law, FROZEN, t_end_s=10.0, initial_deviation=DEVIATION)
    dev = r.states - r.states[0] + np.array(DEVIATION)  # deviation from trim
    last = np.abs(dev[r.times >= 8.0]).max(axis=0)
    assert last[0] < 0.25 * DEVIATION[0] and last[4] < 0.25 * DEVIATION[4]
    assert last[1] < 0.1 * DEG and last[2] < 0.1 * DEG
    assert r.metrics["max_abs_dq_degps"] < 5.0
    assert r.metrics["saturation_time_s"] < 0.5
    np.testing.assert_array_equal(r.shapes, np.tile([0.0, 0.8], (r.times.size, 1)))


_BAND = ("the LQR stand-in K / S cannot carry this law through the band near (0.65, 0.28) "
         "where eq. (17) has no trim within +-25 deg elevator")  # fmt: skip


@pytest.mark.parametrize(
    "index",
    [0, 1, 2, pytest.param(3, marks=pytest.mark.xfail(raises=ClosedLoopError, strict=True, reason=(
        "SMC: " + _BAND + ". The constant surface S (LQR at (0, 0.8)) makes the sliding motion "
        "unstable for lambda > ~0.55 on the path (+4.6 1/s at (1, 0)): |dV| < 0.02 m/s and "
        "|dH| < 0.6 m up to t = 16 s, then divergence, elevator/throttle saturated from "
        "t = 17.4 s (lambda ~ 0.89) on, no recovery, V < 0 at t = 25.7 s. "
        "The synthesized S flies it (test_controller_design.py).")))],
    ids=["Hinf", "ISMC", "AISMC", "SMC"],
)  # fmt: skip
def test_paper_manoeuvre_on_the_nonlinear_plant(data, params, index):
    """(0, 0.8) -> (1, 0) over 10 s from t = 10 s, 40 s, nominal plant, LQR stand-in gains.

    Measured (dt = 2 ms): H-inf max |dV| 0.28 m/s, |dH| 1.18 m, |dalpha| 0.35 deg, no
    saturation, |dH| 0.23 m at 40 s (slow integral modes of the stand-in). ISMC = AISMC (the
    adaptive gain is clipped at this dt): |dV| 0.020 m/s, |dH| 0.062 m, |dalpha| 2.1 deg,
    |dq| 32 deg/s and 60 ms of elevator saturation at t = 15.74-15.80 s, lambda ~ 0.645, where
    the stand-in A + B K is nearly singular and ||E|| reaches ~1e8; it recovers within 0.5 s.
    """
    law = _laws(data)[index]
    r = run_closed_loop(params, law, MorphingSchedule(), t_end_s=40.0)
    m = r.metrics
    assert r.shapes[-1].tolist() == [1.0, 0.0]
    assert m["max_abs_dV_mps"] < 0.5 and m["max_abs_dH_m"] < 2.0
    assert m["max_abs_dalpha_deg"] < 3.0 and m["saturation_time_s"] < 0.2
    assert m["final_abs_dV_mps"] < 0.05 and m["final_abs_dH_m"] < 0.5
    late = r.times >= 30.0
    assert np.abs(r.states[late, 2]).max() < 0.1 * DEG  # settled
