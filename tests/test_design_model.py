"""The aircraft's design model: TP polytope, LFR, artefact, command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from morphsim.cli import main
from morphsim.design import lpv
from morphsim.design.model import (
    DesignConfig,
    build_design_model,
    load_design_model,
    save_design_model,
)

SUMMARY_KEYS = ("grid", "singular_values", "vertices", "tp_error_max", "tp_error_mean",
                "lfr_sizes", "lfr_error_max", "fit_error_max", "controllable")  # fmt: skip


@pytest.fixture(scope="module")
def design(tmp_path_factory, params):
    # A coarser grid than the default keeps the test fast; the structure is the same.
    config = DesignConfig(n_sweep=21, n_span=17, n_random=300)
    return build_design_model(params, config, cache_dir=tmp_path_factory.mktemp("cache"))


def test_paper_vertex_count_and_sn_nn(design):
    assert design.summary["vertices"] == 12
    rng = np.random.default_rng(5)
    points = np.column_stack([rng.uniform(0, 1, 3000), rng.uniform(0, 0.8, 3000)])
    w = design.tp.flat_weights_at(points)
    assert w.min() >= 0.0
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)


def test_errors_within_reported_bounds(design, params):
    s = design.summary
    assert s["tp_error_max"] < 0.03 and s["tp_error_mean"] < 0.005
    assert s["fit_error_max"] < 0.03
    assert s["lfr_error_max"] < 1e-9
    assert s["lfr_normalized_error_max"] < 1e-9
    # Fresh points, not the validation set: the reported maxima hold there too (with margin).
    rng = np.random.default_rng(11)
    points = np.column_stack([rng.uniform(0, 1, 60), rng.uniform(0, 0.8, 60)])
    S, _ = lpv.sample_points(params, points)
    tp_err = np.linalg.norm(design.tp.evaluate(points) - S, axis=(1, 2)) / np.linalg.norm(
        S, axis=(1, 2)
    )
    assert tp_err.max() <= 1.5 * s["tp_error_max"]
    lfr_values = design.lfr.evaluate(points)[:, :7, :]
    lfr_err = np.linalg.norm(lfr_values - S, axis=(1, 2)) / np.linalg.norm(S, axis=(1, 2))
    assert lfr_err.max() <= 1.5 * s["fit_error_max"]


def test_lfr_is_small_and_well_posed(design):
    s = design.summary
    sizes = s["lfr_sizes"]
    # The paper's LFR has (13, 10).
    assert sizes["lambda"] <= 13 and sizes["xi"] <= 10
    assert (
        sizes["lambda"] + sizes["xi"]
        <= s["lfr_sizes_horner"]["lambda"] + s["lfr_sizes_horner"]["xi"]
    )
    assert s["lfr_well_posed"] and s["lfr_det_constant"]


def test_lfr_output_rows_are_the_paper_C(design):
    value = design.lfr.evaluate(np.array([0.3, 0.2]))
    C = np.zeros((2, 7))
    C[0, 5] = C[1, 6] = 1.0
    np.testing.assert_array_equal(value[7:, :7], C)
    np.testing.assert_array_equal(value[7:, 7:], 0.0)


def test_controllable_everywhere(design):
    assert design.summary["controllable"]
    assert design.summary["controllable_vertices"] == 12


def test_artefact_round_trip(design, tmp_path):
    _npz, js = save_design_model(design, tmp_path)
    art = load_design_model(tmp_path)
    assert json.loads(js.read_text())["vertices"] == 12
    for lam, xi in [(0.0, 0.0), (0.37, 0.61), (1.0, 0.8)]:
        A, B = art.system(lam, xi)
        expected = design.tp.evaluate(np.array([lam, xi]))
        np.testing.assert_allclose(np.hstack([A, B]), expected, rtol=1e-12, atol=1e-12)
    assert art.arrays["lfr_block_sizes"].tolist() == list(design.lfr.block_sizes)
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"n_sweep": 1}, "at least 2 points"),
        ({"hull": "tight"}, "unknown hull type 'tight'"),
        ({"fit_degrees": (4,)}, "fit degrees"),
    ],
)
def test_bad_configuration(changes, message):
    with pytest.raises(ValueError, match=message):
        DesignConfig(**changes)


def test_keep_larger_than_grid(params, tmp_path):
    config = DesignConfig(n_sweep=3, n_span=3, keep=(4, 3), n_random=0)
    with pytest.raises(ValueError, match="keep"):
        build_design_model(params, config, cache_dir=tmp_path)


def test_cli_summary_keys(capsys, tmp_path):
    assert main(["design-model", "--out", str(tmp_path), "--grid", "11,9", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in SUMMARY_KEYS:
        assert key in summary, key
    assert summary["grid"] == [11, 9]
    assert set(summary["singular_values"]) == {"lambda", "xi"}
    assert set(summary["lfr_sizes"]) == {"lambda", "xi"}
    assert isinstance(summary["controllable"], bool)
    assert (tmp_path / "tp_weights.png").stat().st_size > 10_000
    assert (tmp_path / "design_model.npz").exists()


def test_cli_bad_arguments(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["design-model", "--keep", "4"])
    assert exc.value.code == 2
    assert "keep '4' must be two integers" in capsys.readouterr().err


def test_cli_no_cache_computes_every_time_and_leaves_no_cache(tmp_path, monkeypatch):
    """``--no-cache`` hands the design model an empty cache of its own at every run (before,
    a second run reused OUT/.nocache), and leaves nothing behind."""
    import morphsim.design.model as model_module

    seen = []
    build = model_module.build_design_model

    def spy(params, config, cache_dir=None):
        seen.append((Path(cache_dir), sorted(Path(cache_dir).iterdir())))
        return build(params, config, cache_dir=cache_dir)

    monkeypatch.setattr(model_module, "build_design_model", spy)
    args = ["design-model", "--out", str(tmp_path), "--grid", "7,5", "--no-cache", "--json"]
    assert main(args) == 0 and main(args) == 0
    assert [files for _, files in seen] == [[], []]  # nothing to reuse, either time
    assert not any(folder.exists() for folder, _ in seen)
    assert not (tmp_path / ".nocache").exists()
