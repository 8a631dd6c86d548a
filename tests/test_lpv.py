"""LPV sampling: operating points, caching and its invalidation, controllability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.aircraft.linearize import linearize
from morphsim.aircraft.trim import TrimError, elevator_saturated_point, operating_point, trim
from morphsim.design import lpv
from morphsim.design.controllability import controllability


def test_operating_point_is_the_trim_where_one_exists(params):
    point = operating_point(params, 0.0, 0.8)
    reference = trim(params, 0.0, 0.8)
    assert point.converged and point == reference


def test_operating_point_saturates_the_elevator_in_the_band(params):
    with pytest.raises(TrimError):
        trim(params, 0.5, 0.8)
    point = operating_point(params, 0.5, 0.8)
    assert not point.converged
    assert math.degrees(point.elevator_rad) in (params.elevator_min_deg, params.elevator_max_deg)
    assert 0.0 <= point.throttle_pct <= 100.0
    assert point.residual > 0.1  # the pitch acceleration that cannot be trimmed away
    other = elevator_saturated_point(params, 0.0, 0.8)
    assert other.residual > 0.0 and not other.converged


def test_sample_point_matches_linearize(params):
    S, _ = lpv.sample_point(params, 0.3, 0.2)
    model = linearize(params, 0.3, 0.2)
    np.testing.assert_array_equal(S, np.hstack([model.A, model.B]))


def test_cache_round_trip_and_invalidation(params, tmp_path):
    first = lpv.sample_lpv(params, 3, 2, cache_dir=tmp_path)
    files = list(tmp_path.glob("lpv-*.npz"))
    assert len(files) == 1
    again = lpv.sample_lpv(params, 3, 2, cache_dir=tmp_path)
    np.testing.assert_array_equal(first.A, again.A)
    assert again.key == first.key
    changed = params.replace(body_inertia_kgm2=params.body_inertia_kgm2 * 1.1)
    other = lpv.sample_lpv(changed, 3, 2, cache_dir=tmp_path)
    assert other.key != first.key
    assert len(list(tmp_path.glob("lpv-*.npz"))) == 2
    assert not np.allclose(other.A, first.A)
    assert lpv.model_key(params, 3, 3) != first.key


def test_damaged_cache_is_recomputed(params, tmp_path):
    first = lpv.sample_lpv(params, 2, 2, cache_dir=tmp_path)
    (path,) = tmp_path.glob("lpv-*.npz")
    path.write_bytes(b"not an npz file")
    again = lpv.sample_lpv(params, 2, 2, cache_dir=tmp_path)
    np.testing.assert_array_equal(first.B, again.B)


@pytest.mark.parametrize(("n_sweep", "n_span"), [(1, 5), (5, 1), (0, 3)])
def test_grid_too_small(params, n_sweep, n_span):
    with pytest.raises(ValueError, match="at least 2 points per axis"):
        lpv.sample_lpv(params, n_sweep, n_span, use_cache=False)


def test_controllability_pbh_and_kalman():
    A = np.diag([-1.0, -2.0, -3.0])
    B = np.array([[1.0], [1.0], [0.0]])
    result = controllability(A, B)
    assert not result.controllable and result.rank == 2
    B2 = np.array([[1.0], [1.0], [1.0]])
    assert controllability(A, B2).controllable


def test_aircraft_is_controllable_on_a_coarse_grid(params, tmp_path):
    samples = lpv.sample_lpv(params, 6, 5, cache_dir=tmp_path)
    for i in range(6):
        for j in range(5):
            assert controllability(samples.A[i, j], samples.B[i, j]).controllable


def test_non_finite_jacobian_is_reported(params, monkeypatch):
    def broken(point, params, perturbation=None):
        A = np.full((5, 5), np.nan)
        return A, np.zeros((5, 2))

    monkeypatch.setattr(lpv, "nonlinear_jacobians", broken)
    with pytest.raises(
        ValueError, match=r"non-finite Jacobian sample at \(lambda, xi\) = \(0.2, 0.3\)"
    ):
        lpv.sample_point(params, 0.2, 0.3)


def test_validation_samples_are_cached_by_points_and_parameters(params, tmp_path, monkeypatch):
    from morphsim.design import lpv

    points = np.array([[0.1, 0.2], [0.5, 0.7]])
    S, trimmed = lpv.sample_points(params, points, tmp_path)
    assert len(list(tmp_path.glob("points-*.npz"))) == 1

    def fail(*args, **kwargs):
        raise AssertionError("recomputed although cached")

    monkeypatch.setattr(lpv, "sample_point", fail)
    again, flags = lpv.sample_points(params, points, tmp_path)
    np.testing.assert_array_equal(again, S)
    np.testing.assert_array_equal(flags, trimmed)
    with pytest.raises(AssertionError, match="recomputed"):  # other points: computed
        lpv.sample_points(params, points[:1], tmp_path)
