"""LPV model of eqs. (18)-(19): Jacobians, structure and the paper's (A.1)-(A.2) at (0, 0)."""

from __future__ import annotations

import subprocess
import sys
import types

import numpy as np
import pytest

from morphsim.aircraft.dynamics import state_derivative
from morphsim.aircraft.linearize import linearize
from morphsim.aircraft.trim import V0_MPS

SHAPES = [(0.0, 0.0), (0.0, 0.8), (0.5, 0.4), (1.0, 0.0), (0.8, 0.8)]
IDS = [f"{lam:g}-{xi:g}" for lam, xi in SHAPES]


@pytest.fixture(scope="module")
def models(params):
    return {shape: linearize(params, *shape) for shape in SHAPES}


@pytest.fixture(scope="module")
def nominal(models):
    return models[(0.0, 0.0)]


def _central_differences(params, point):
    x0 = point.state
    u0 = np.array([point.elevator_rad, point.throttle_pct])

    def f(z):
        return state_derivative(z[:5], z[5], z[6], params, point.morphing)

    z0 = np.concatenate([x0, u0])
    J = np.empty((5, 7))
    for j in range(7):
        h = 1e-6 * max(abs(z0[j]), 1.0)
        e = np.zeros(7)
        e[j] = h
        J[:, j] = (f(z0 + e) - f(z0 - e)) / (2.0 * h)
    return J[:, :5], J[:, 5:]


@pytest.mark.parametrize("shape", SHAPES, ids=IDS)
def test_jacobians_equal_central_differences(params, models, shape):
    model = models[shape]
    A_fd, B_fd = _central_differences(params, model.trim_point)
    # Relative 1e-6; the floor covers the structural zeros (A13, A33, ...), where the central
    # difference leaves rounding noise of ~1e-11.
    np.testing.assert_allclose(model.A[:5, :5], A_fd, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(model.B[:5], B_fd, rtol=1e-6, atol=1e-10)


@pytest.mark.parametrize("shape", SHAPES, ids=IDS)
def test_kinematic_and_integrator_rows(models, shape):
    A, B = models[shape].A, models[shape].B
    assert A.shape == (7, 7) and B.shape == (7, 2)
    np.testing.assert_array_equal(A[3], [0, 0, 1, 0, 0, 0, 0])
    np.testing.assert_allclose(A[4, :5], [0, -V0_MPS, 0, V0_MPS, 0], rtol=1e-14, atol=1e-12)
    np.testing.assert_array_equal(A[4, 5:], 0.0)
    np.testing.assert_array_equal(A[5], np.eye(7)[0])
    np.testing.assert_array_equal(A[6], np.eye(7)[4])
    np.testing.assert_array_equal(B[3:], 0.0)
    np.testing.assert_array_equal(A[:5, 5:], 0.0)


@pytest.mark.parametrize("shape", SHAPES, ids=IDS)
def test_structural_entries(params, models, shape):
    A, B = models[shape].A, models[shape].B
    g = params.gravity_mps2
    # q enters alphadot only through m_t q V (eq. 13), and the model has no pitch damping.
    assert abs(A[0, 2]) < 1e-12
    assert abs(A[2, 2]) < 1e-12
    assert A[1, 2] == pytest.approx(1.0, abs=1e-12)
    # Gravity acts at the system CG, so with theta = alpha it leaves qdot alone: A14 = -g.
    assert A[0, 3] == pytest.approx(-g, rel=1e-12)
    # The paper prints A21 = 0; the lift balance gives d(alphadot)/dV ~ -2 g / V0^2.
    assert A[1, 0] == pytest.approx(-2.0 * g / V0_MPS**2, rel=0.05)
    assert B[0, 1] == pytest.approx(params.thrust_per_throttle_N / params.mass_total_kg, rel=1e-3)
    assert B[0, 1] == pytest.approx(0.14252, abs=5e-5)


# (A.1)-(A.2): the LFR's nominal matrices, i.e. the LPV model at (0, 0) (notes.md).
PAPER_00 = {
    "A11": -0.0229, "A22": -2.5832, "A32": -24.3367,
    "B11": 0.0191, "B21": -0.1189, "B31": -14.3633,
}  # fmt: skip


@pytest.mark.parametrize("key", PAPER_00)
def test_nominal_matches_paper(nominal, key):
    matrix = nominal.A if key[0] == "A" else nominal.B
    i, j = int(key[1]) - 1, int(key[2]) - 1
    assert matrix[i, j] == pytest.approx(PAPER_00[key], rel=0.05)


def test_nominal_A12_is_low_in_the_paper(nominal):
    # The paper's A12 = 4.5881 is about 20 % below the model's value. A12 is the drag slope
    # (Q S C_D_alpha), and the Q S it implies (~5.9e4 N) differs from the ~7e4 N that A22 and B21
    # imply through the lift slopes; no parameter reconciles them, so the calibration leaves A12
    # unfitted (calibration.TARGETS, calibration.consistency_report).
    assert 3.4 < nominal.A[0, 1] < 3.9


def test_to_json_contract(nominal):
    data = nominal.to_json()
    assert np.array(data["A"]).shape == (7, 7)
    assert np.array(data["B"]).shape == (7, 2)
    assert data["state"][0] == "dV" and data["input"] == ["elevator", "throttle"]
    assert data["units"]["elevator"] == "rad"
    assert data["trim"]["converged"] is True


def test_measured_output_is_the_five_aircraft_states(models):
    for model in models.values():
        assert model.C.shape == (5, 7) and model.D.shape == (5, 2)
        np.testing.assert_array_equal(model.C, np.hstack([np.eye(5), np.zeros((5, 2))]))
        np.testing.assert_array_equal(model.D, 0.0)
        assert model.output == ("dV", "dalpha", "dq", "dtheta", "dh")
    first, second = (models[s] for s in SHAPES[:2])
    assert first.C is not second.C  # each model owns its arrays
    data = first.to_json()
    assert np.array(data["C"]).shape == (5, 7) and np.array(data["D"]).shape == (5, 2)
    assert data["output"] == list(first.output)
    assert all(name in data["units"] for name in (*first.state, *first.input, *first.output))


def test_to_control_round_trip(nominal):
    control = pytest.importorskip("control", minversion="0.10")
    ss = nominal.to_control()
    assert isinstance(ss, control.StateSpace) and ss.name == "aircraft"
    for mine, theirs in ((nominal.A, ss.A), (nominal.B, ss.B), (nominal.C, ss.C),
                         (nominal.D, ss.D)):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(theirs), mine)
    assert ss.state_labels == ["dV_mps", "dalpha_rad", "dq_radps", "dtheta_rad", "dh_m",
                               "int_eV_m", "int_eh_m_s"]  # fmt: skip
    assert ss.input_labels == ["elevator_rad", "throttle_pct"]
    assert ss.output_labels == ["dV_mps", "dalpha_rad", "dq_radps", "dtheta_rad", "dh_m"]
    # The model itself, not a balanced or reduced realization: the same poles (two integrators
    # at 0, hence the absolute floor).
    poles = np.sort_complex(ss.poles())
    np.testing.assert_allclose(poles, np.sort_complex(np.linalg.eigvals(nominal.A)), atol=1e-9)


def test_to_control_without_python_control_names_the_extra(nominal, monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)  # `import control` raises ImportError
    with pytest.raises(ImportError, match=r"pip install morphsim\[control\]") as info:
        nominal.to_control()
    assert "python-control >= 0.10" in str(info.value)


def test_to_control_rejects_an_old_python_control(nominal, monkeypatch):
    monkeypatch.setitem(sys.modules, "control", types.SimpleNamespace(__version__="0.9.4"))
    with pytest.raises(ImportError, match=r"'0\.9\.4' is installed: pip install morphsim\[control"):
        nominal.to_control()


def test_importing_morphsim_does_not_import_python_control():
    code = ("import sys; sys.modules['control'] = None\n"
            "import morphsim, morphsim.aircraft.linearize, morphsim.cli\n")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True)
