"""The model kernels in their three modes (floats, arrays of lanes, complex numbers) agree."""

from __future__ import annotations

import numpy as np
import pytest

from morphsim.aircraft import aerodynamics as aero
from morphsim.aircraft import dynamics as dyn
from morphsim.aircraft.stepper import rk4_held, state_fault, state_ok
from morphsim.numerics import ARRAY, COMPLEX, FLOAT, namespace_for

STATES = np.array(
    [
        [170.0, 0.05, 0.01, 0.06, 3000.0],
        [150.0, -0.02, -0.05, 0.01, 2500.0],
        [200.0, 0.10, 0.20, 0.15, 12000.0],  # the stratosphere branch
    ]
)
MORPHS = [
    dyn.MorphingState(0.4, 0.3, 0.05, -0.02, 0.01, 0.003),
    dyn.MorphingState(0.0, 0.8),
    dyn.MorphingState(1.0, 0.0, -0.1, 0.08, -0.02, 0.01),
]
PERTURBATIONS = [
    dyn.NOMINAL,
    dyn.Perturbation(CL=0.2, CD=-0.1, CM=0.3, Q=-0.15, mass=0.05),
    dyn.Perturbation(CL=-0.5, CD=0.5, CM=-0.5, Q=0.25, mass=-0.05),
]
CONTROLS = [(-0.02, 20.0), (0.05, 55.0), (-0.3, 90.0)]


def _close(a, b, rtol=1e-12):
    a, b = np.asarray(a, dtype=complex), np.asarray(b, dtype=complex)
    scale = np.maximum(np.abs(b), 1.0)
    assert np.all(np.abs(a - b) <= rtol * scale), (a, b)


@pytest.mark.parametrize("form", ["derived", "printed"])
def test_float_array_and_complex_modes_agree(params, form):
    lanes = []
    for x, m, p, (de, dT) in zip(STATES, MORPHS, PERTURBATIONS, CONTROLS, strict=True):
        c = dyn.shape_terms(params, m, p, form, FLOAT)
        lane = dyn.derivative(FLOAT, c, *x.tolist(), de, dT)
        assert all(type(v) is float for v in lane)
        cz = dyn.shape_terms(params, m, p, form, COMPLEX)
        _close(dyn.derivative(COMPLEX, cz, *(complex(v) for v in x), de, dT), lane)
        lanes.append(lane)
    # All three as lanes of one batch: shapes, rates and perturbations differ per lane.
    fields = zip(*(_fields(m) for m in MORPHS), strict=True)
    morph = dyn.MorphingState(*(np.array(v) for v in fields))
    batch_terms = [dyn.shape_terms(params, m, p, form, FLOAT) for m, p in
                   zip(MORPHS, PERTURBATIONS, strict=True)]  # fmt: skip
    # Per-lane perturbations enter through the terms: stack them field by field.
    stacked = dyn.ShapeTerms(*(_stack(v) for v in zip(*batch_terms, strict=True)))
    de, dT = (np.array(v) for v in zip(*CONTROLS, strict=True))
    out = dyn.derivative(ARRAY, stacked, *STATES.T, de, dT)
    _close(np.array(out).T, np.array(lanes))
    # Array terms computed from arrays (the nominal plant, every shape at once).
    terms = dyn.shape_terms(params, morph, dyn.NOMINAL, form, ARRAY)
    nominal = [dyn.derivative(FLOAT, dyn.shape_terms(params, m, dyn.NOMINAL, form, FLOAT),
                              *x.tolist(), d, t) for m, x, (d, t) in
               zip(MORPHS, STATES, CONTROLS, strict=True)]  # fmt: skip
    _close(np.array(dyn.derivative(ARRAY, terms, *STATES.T, de, dT)).T, np.array(nominal))


def _fields(m):
    return (m.sweep_ratio, m.span_ratio, m.sweep_rate, m.span_rate, m.sweep_accel, m.span_accel)


def _stack(values):
    if isinstance(values[0], tuple):  # the scaled aero coefficients
        return type(values[0])(*(np.array(v) for v in zip(*values, strict=True)))
    return np.array(values)


def test_closed_form_solve_equals_the_mass_matrix_solve(params):
    for x, m, p, (de, dT) in zip(STATES, MORPHS, PERTURBATIONS, CONTROLS, strict=True):
        E = dyn.mass_matrix(x[1], x[0], params, m, p)
        rhs = dyn.generalized_forces(x, de, dT, params, m, p)
        _close(dyn.state_derivative(x, de, dT, params, m, p), np.linalg.solve(E, rhs))


def test_rk4_held_modes_agree(params):
    m, p, (de, dT) = MORPHS[0], PERTURBATIONS[1], CONTROLS[0]
    x = STATES[0]
    one = rk4_held(FLOAT, dyn.shape_terms(params, m, p, ns=FLOAT), x.tolist(), 0.002, de, dT)
    terms = dyn.shape_terms(params, m, p, ns=ARRAY)
    lanes = rk4_held(ARRAY, terms, [np.full(4, v) for v in x], 0.002, np.full(4, de), dT)
    _close(np.array(lanes).T, np.tile(one, (4, 1)))


def test_aero_coefficient_table_equals_the_polynomials():
    for lam, xi in [(0.0, 0.0), (0.37, 0.61), (1.0, 0.8)]:
        d = aero.derivatives(lam, xi)
        expected = [aero.evaluate(poly, lam, xi) for poly in aero._POLYNOMIALS]
        _close(list(d), expected, rtol=1e-15)
    lanes = aero.derivatives(np.array([0.0, 0.37]), np.array([0.0, 0.61]))
    _close(np.array(lanes)[:, 1], list(aero.derivatives(0.37, 0.61)), rtol=1e-15)


def test_state_check_is_one_rule_for_floats_and_lanes():
    good = [170.0, 0.05, 0.0, 0.05, 3000.0]
    bad = {
        "V": [-1.0, 0.05, 0.0, 0.05, 3000.0],
        "q": [170.0, 0.05, float("nan"), 0.05, 3000.0],
        "h": [170.0, 0.05, 0.0, 0.05, 25000.0],
    }
    assert state_ok(good)
    for x in bad.values():
        assert not state_ok(x)
    assert "airspeed V = -1.0 m/s must be > 0" in state_fault(bad["V"])
    assert "q = nan is not finite" in state_fault(bad["q"])
    assert "[-610, 20000] m" in state_fault(bad["h"])
    lanes = [np.array(v) for v in zip(good, *bad.values(), strict=True)]
    with np.errstate(invalid="ignore"):
        assert state_ok(lanes).tolist() == [True, False, False, False]


def test_namespace_choice():
    assert namespace_for(1.0, 2) is FLOAT
    assert namespace_for(np.float64(1.0)) is FLOAT
    assert namespace_for(1.0, 1j) is COMPLEX
    assert namespace_for(np.array(1.0 + 1j)) is COMPLEX
    assert namespace_for(1.0, np.zeros(3)) is ARRAY


@pytest.fixture(scope="module")
def controller_data(design_dir):
    from morphsim.control.data import ControllerData

    return ControllerData.from_controller_artefact(design_dir[1])


@pytest.mark.parametrize("shared", [False, True], ids=["own-shapes", "one-shape"])
@pytest.mark.parametrize("key", ["aismc", "ismc", "smc", "hinf"])
def test_law_lanes_equal_one_run_per_lane(controller_data, key, shared):
    """A law on three lanes (different shapes, or one shape for all, moving, and measurements
    that saturate one lane) gives each lane's one-run samples to 1e-12, diagnostics and state
    included. Lanes at one shape take one run's schedule, repeated."""
    from morphsim.control.registry import make_law

    data = controller_data
    shapes = [(0.4, 0.3)] * 3 if shared else [(0.0, 0.8), (0.4, 0.3), (1.0, 0.0)]
    offsets = [(0.3, 0.001), (-2.0, -0.004), (60.0, 0.05)]  # the last lane saturates
    batch = make_law(key, data)
    batch.reset(lanes=3)
    single = [make_law(key, data) for _ in shapes]
    for k in range(40):
        lam = np.array([min(s[0] + 0.002 * k, 1.0) for s in shapes])
        xi = np.array([max(s[1] - 0.001 * k, 0.0) for s in shapes])
        ys = []
        for n, (dv, da) in enumerate(offsets):
            a = data.trim(lam[n], xi[n])[0]
            V = data.V0_mps + dv * np.cos(0.1 * k)
            ys.append([V, a + da, 0.001 * k, a, data.h0_m + dv])
        lanes = batch.evaluate(
            k * 0.002, 0.002, [np.array(v) for v in zip(*ys, strict=True)], lam, xi
        )
        batch.commit(lanes)
        for n, law in enumerate(single):
            one = law.evaluate(k * 0.002, 0.002, ys[n], float(lam[n]), float(xi[n]))
            law.commit(one)
            _close([lanes.elevator_rad[n], lanes.throttle_pct[n]],
                   [one.elevator_rad, one.throttle_pct])  # fmt: skip
            for name, value in one.diagnostics.items():
                _close(np.asarray(lanes.diagnostics[name], dtype=float)[..., n],
                       np.asarray(value, dtype=float))  # fmt: skip
    assert batch.faults == {}
    assert any(np.any(d) for d in lanes.diagnostics["saturated"])
    state = batch.get_state()
    for n, law in enumerate(single):
        for name, value in law.get_state().items():
            if value is not None:
                _close(np.asarray(state[name], dtype=float)[..., n], np.asarray(value, float))


@pytest.mark.parametrize("key", ["aismc", "ismc", "smc", "hinf"])
def test_one_run_stays_on_python_floats(controller_data, key):
    """A numpy scalar leaking into one run's arithmetic makes every later operation a numpy
    call (twice the cost of the sample): the float mode must stay on floats and bools."""
    from morphsim.control.registry import make_law

    data = controller_data
    law = make_law(key, data)
    a = data.trim(0.3, 0.5)[0]
    for k in range(3):
        sample = law.evaluate(k * 0.002, 0.002, [171.0, a, 0.01, a, data.h0_m], 0.3, 0.5)
        law.commit(sample)
    assert type(sample.elevator_rad) is float and type(sample.throttle_pct) is float
    assert all(type(v) is float for v in sample.diagnostics["x"])
    assert all(type(v) is bool for v in sample.diagnostics["saturated"])


def test_lanes_at_one_shape_fail_together_where_one_run_refuses_it(controller_data):
    """An ill-conditioned E B at the lanes' common shape faults every lane, with the
    message the lanes' own computation gives."""
    from morphsim.control.laws import AISMCLaw

    law = AISMCLaw(controller_data, max_condition=1.0)  # every E B is "ill-conditioned"
    law.reset(lanes=3)
    lam, xi = np.full(3, 0.4), np.full(3, 0.3)
    sched = law.schedule(lam, xi)
    assert sorted(law.faults) == [0, 1, 2]
    assert all("E B" in m and "condition number" in m for m in law.faults.values())
    assert np.isnan(np.asarray(sched.rows["EB_inv"], dtype=float)).all()
    own = AISMCLaw(controller_data, max_condition=1.0)
    own.reset(lanes=3)
    own.schedule(np.array([0.4, 0.4, 0.4000001]), xi)  # distinct: each lane its own
    assert sorted(own.faults) == [0, 1, 2]


def test_the_shared_schedule_cache_is_keyed_by_the_code_that_computes_it(controller_data):
    """One dict per process (in sys, for every copy of the package an FMU imports), and a
    law's key holds a digest of the source of the modules its scheduled values come from: the
    shared machinery and every module of the law's class hierarchy."""
    import hashlib
    import sys
    from pathlib import Path

    from morphsim.control import base, ismc, smc

    assert sys._morphsim_law_schedules is base._SCHEDULES
    names = ["morphsim.control.antiwindup", "morphsim.control.base", "morphsim.control.data",
             "morphsim.control.linalg", "morphsim.control.smc", "morphsim.numerics",
             "morphsim.util"]  # fmt: skip
    h = hashlib.sha1()
    for name in names:
        h.update(Path(sys.modules[name].__file__).read_bytes())
    law = smc.SMCLaw(controller_data)
    assert law._configuration()[:2] == ("SMCLaw", h.hexdigest()[:16])
    assert base._code_digest(ismc.AISMCLaw) != base._code_digest(smc.SMCLaw)

    class Tuned(ismc.AISMCLaw):  # a subclass elsewhere: its module and each base's count
        pass

    shared = [n for n in names if n != "morphsim.control.smc"]
    h = hashlib.sha1()
    for name in sorted([*shared, "morphsim.control.ismc", Tuned.__module__]):
        h.update(Path(sys.modules[name].__file__).read_bytes())
    assert base._code_digest(Tuned) == h.hexdigest()[:16]
