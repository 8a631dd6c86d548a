"""Trim and eigenvalue maps over the envelope."""

from __future__ import annotations

import numpy as np
import pytest

from morphsim.aircraft.parameters import load_parameters
from morphsim.analysis.envelope import (
    control_determinant,
    envelope_maps,
    plot_eigenvalue_map,
    plot_trim_maps,
    singular_curve_report,
)


@pytest.fixture(scope="module")
def maps():
    return envelope_maps(load_parameters(), 21, 17)


def test_trim_converges_on_the_whole_grid(maps):
    assert maps.converged.all()
    assert np.nanmax(maps.residual) < 1e-8


def test_trim_outside_limits_only_near_the_singular_curve(maps):
    # Trims that need more than the actuators have lie next to the curve where eq. (17) makes
    # the alpha and elevator columns parallel; everywhere else they are within the limits.
    bad = ~maps.within_limits
    assert 0 < bad.sum() < 0.1 * bad.size
    det = maps.control_determinant
    assert np.abs(det[bad]).max() < 0.5 * np.median(np.abs(det))
    for i, j in np.argwhere(bad):
        near = det[max(i - 3, 0) : i + 4, j]  # within 0.15 in lambda
        assert near.min() < 0.0 < near.max(), (maps.sweep_ratio[i], maps.span_ratio[j])


def test_singular_curve_crosses_the_envelope():
    assert control_determinant(0.0, 0.0) < 0.0 < control_determinant(1.0, 0.0)
    rows = singular_curve_report(load_parameters())
    assert len(rows) >= 5
    for r in rows:
        assert abs(control_determinant(r["sweep_ratio"], r["span_ratio"])) < 1e-12
        # The masses and chord never give the moment a bounded trim would need there.
        assert abs(r["CM_needed_for_bounded_trim"] - r["CM_from_masses_and_chord"]) > 5e-3


def test_high_sweep_short_period_is_unstable(maps):
    # C_L_alpha < 0 at high sweep (eq. 17): the short period goes unstable there.
    i_top = len(maps.sweep_ratio) - 1
    assert maps.short_period_real[i_top, 0] > 0.3
    assert maps.short_period_real[0, :].max() < 0.0
    assert (maps.short_period_real[maps.within_limits] > 0).sum() > 20


def test_figures_are_written(maps, tmp_path):
    for plot, name in ((plot_trim_maps, "trim.png"), (plot_eigenvalue_map, "eig.png")):
        path = plot(maps, tmp_path / name)
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
