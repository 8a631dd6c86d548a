"""The synthesized controllers end to end: design, artefact, and the four laws in closed loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from morphsim.control.closed_loop import run_closed_loop
from morphsim.control.data import ControllerData
from morphsim.control.registry import LAWS, make_law
from morphsim.control.schedule import MorphingSchedule


@pytest.fixture(scope="module")
def artefact(design_dir):
    return design_dir


def test_design_summary_and_artefact(artefact):
    design, out = artefact
    s = design.summary
    assert s["route"] == "frozen"
    assert s["closed_loop_not_hurwitz"] == 0 and s["outside_pole_region"] == 0
    assert s["gamma_target"] == 10.0
    f = design.frozen
    # The LMI bound holds wherever it is deployed; nodes above gamma = 10 are the ones the
    # cap and the curve force (a decay fallback, or next to one).
    assert np.all(f.verified_norm[~f.refined] <= 1.01 * f.gamma[~f.refined])
    above = f.verified_norm > 10.0
    assert s["points_above_target"] == int(above.sum())
    assert np.all(f.decay[f.decay < design.settings.decay] >= min(design.settings.decays))
    assert s["min_sigma_EB"] > 0.0
    assert s["smc_unstable_points"] == 0 and s["smc_worst_sliding_pole"] < 0.0
    summary = json.loads((out / "controller_design.json").read_text())
    for key in (
        "gamma_lmi",
        "gamma_verified",
        "max_gain_abs",
        "closed_loop_max_real_eig",
        "min_sigma_EB",
        "route",
        "solve_seconds",
        "settings",
    ):
        assert key in summary, key
    with np.load(out / "controller_design.npz") as a:
        for key in (
            "vertex_A",
            "vertex_B",
            "gain_table",
            "E_table",
            "smc_surface",
            "weights_lambda",
            "weights_xi",
            "trim_alpha_rad",
            "trim_elevator_rad",
            "trim_throttle_pct",
            "B2",
            "C",
            "F",
        ):
            assert key in a.files, key
        assert int(a["format_version"]) == 1


@pytest.mark.parametrize("name", list(LAWS))
def test_law_flies_the_paper_manoeuvre(artefact, params, name):
    _, out = artefact
    data = ControllerData.from_controller_artefact(out)
    result = run_closed_loop(
        params, make_law(name, data), MorphingSchedule(), t_end_s=40.0, dt_s=0.002, data=data
    )
    m = result.metrics
    assert m["max_abs_dH_m"] < 5.0 and m["max_abs_dV_mps"] < 10.0
    assert m["final_abs_dH_m"] < 0.1 and m["final_abs_dV_mps"] < 0.1
    assert np.all(np.isfinite(result.states))


def test_ismc_equals_hinf_on_the_nominal_lpv_model(artefact, params):
    _, out = artefact
    data = ControllerData.from_controller_artefact(out)
    runs = [run_closed_loop(params, make_law(name, data), MorphingSchedule(start_s=1.0,
                            duration_s=4.0), t_end_s=8.0, dt_s=0.002, plant="lpv", data=data,
                            initial_deviation=[1.0, 0.005, 0.0, 0.0, 2.0], lpv_method="euler")
            for name in ("hinf", "ismc")]  # fmt: skip
    a, b = runs[0].lpv_states, runs[1].lpv_states
    assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(a))


def test_the_design_key_follows_the_inputs_and_not_the_worker_count(params):
    from dataclasses import replace

    from morphsim.design.controllers import ControllerConfig, design_key
    from morphsim.design.model import DesignConfig

    base = design_key(params)
    assert design_key(params) == base
    assert design_key(params, config=ControllerConfig(workers=1)) == base
    assert design_key(params, config=ControllerConfig(smc_decay=0.4)) != base
    assert design_key(params, design=DesignConfig(n_sweep=11)) != base
    assert design_key(replace(params, body_inertia_kgm2=params.body_inertia_kgm2 * 1.01)) != base


def test_a_saved_design_is_reused_only_for_its_own_key(artefact, tmp_path, capsys):
    import shutil

    from morphsim.cli import main
    from morphsim.design.controllers import (
        ARTEFACT,
        SUMMARY,
        ControllerConfig,
        save_controller_design,
        saved_design,
    )

    design, _ = artefact
    out = tmp_path / "design"
    save_controller_design(design, out, key="k1")
    assert saved_design(out, "k1")["design_key"] == "k1"
    assert saved_design(out, "k2") is None
    assert saved_design(tmp_path / "none", "k1") is None
    broken = tmp_path / "broken"
    shutil.copytree(out, broken)
    (broken / SUMMARY).write_text("{not json")
    assert saved_design(broken, "k1") is None
    (broken / SUMMARY).write_text((out / SUMMARY).read_text())
    (broken / ARTEFACT).unlink()
    assert saved_design(broken, "k1") is None
    # The command line reuses a design saved with the key of its own inputs, and says so.
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.design.controllers import design_key

    key = design_key(load_parameters(), config=ControllerConfig())
    save_controller_design(design, out, key=key)
    before = (out / ARTEFACT).stat().st_mtime_ns
    code = main(["design", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert "reused the design in" in captured.err
    summary = json.loads(captured.out)
    assert summary["design_key"] == key and summary["artefact"] == str(out / ARTEFACT)
    # only the preview mode's checks decide the exit status (the paper mode's are reported)
    assert code == (1 if (summary.get("preview_check") or {}).get("failures") else 0)
    assert (out / ARTEFACT).stat().st_mtime_ns == before


def test_the_route_comparison_runs_at_a_decay_below_the_first_fallback():
    """`morphsim design --compare` compares the routes at 0.05 1/s too, below the default
    fallbacks' first (0.2): those at or above the bound are dropped, not refused."""
    from morphsim.design.controllers import COMPARISON_DECAYS, at_decay
    from morphsim.design.synthesis import SynthesisSettings

    settings = SynthesisSettings()
    for decay in (*COMPARISON_DECAYS, settings.decay):
        slower = at_decay(settings, decay)
        assert slower.decay == decay and slower.decays == (decay, *slower.decay_fallbacks)
        assert all(d < decay for d in slower.decay_fallbacks)
    assert at_decay(settings, 0.05).decay_fallbacks == (0.01, 0.002)
    assert at_decay(settings, settings.decay) == settings
