"""Scenario figures (morphsim.analysis.run_figures) from small synthetic run records."""

from __future__ import annotations

import json

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from morphsim.analysis.run_figures import (
    build_figures,
    morph_window,
    read_figures,
    scenario_figures,
)

V0, H0 = 170.15, 9144.0
COLUMNS = ("time", "schedule.sweep_ratio", "schedule.span_ratio", "aircraft.V_mps",
           "aircraft.h_m", "aircraft.alpha_deg", "aircraft.q_degps", "controller.elevator_deg",
           "controller.throttle_pct")  # fmt: skip


def _record(tmp_path, law: str, variation: str, scale: float, status: str = "ok",
            stop: float = 4.0, error: str | None = None) -> dict:  # fmt: skip
    """A run whose deviations are a bump of size ``scale`` during a morph from 1 s to 2 s."""
    t = np.arange(0.0, stop + 1e-9, 0.01)
    s = np.clip(t - 1.0, 0.0, 1.0)  # the schedule moves on [1, 2] s
    bump = scale * np.exp(-(((t - 1.8) / 0.3) ** 2))
    data = np.column_stack([t, s, 0.8 * (1 - s), V0 + bump, H0 - 0.3 * bump, -1.0 + 0.1 * bump,
                            5.0 * bump, 2.0 - bump, 17.0 - 2.0 * bump])  # fmt: skip
    csv = tmp_path / f"{law}-{variation}.csv"
    np.savetxt(csv, data, delimiter=",", header=",".join(COLUMNS), comments="")
    return {"name": f"{law}-{variation}", "controller": law, "variation": variation,
            "status": status, "error": error, "metrics": None, "csv": str(csv)}  # fmt: skip


@pytest.fixture
def case1(tmp_path):
    """One run per law; SMC's peak is 15 times the others' and AISMC nearly equals ISMC."""
    peaks = {"aismc": 0.10, "ismc": 0.11, "smc": 1.5, "hinf": 0.12}
    return [_record(tmp_path, law, "nominal", peak) for law, peak in peaks.items()]


@pytest.fixture
def case2(tmp_path):
    """Two laws over three variations, with a failed diverged run, a completed run beyond the
    flight envelope and a run that failed before writing results."""
    records = [_record(tmp_path, law, var, scale)
               for law in ("aismc", "hinf") for var, scale in (("nominal", 0.1), ("C+10", 0.3),
                                                               ("C-10", 0.5))]  # fmt: skip
    departed = "departed from the flight envelope: max_abs_dV_mps = 1.5e5 > 50"
    records.append(_record(tmp_path, "hinf", "C-50", 1.5e5, "failed", stop=1.9, error=departed))
    records.append(_record(tmp_path, "aismc", "C-50", 1.0e4))  # "ok", but beyond 50 m/s
    records.append({"name": "aismc-Q+25", "controller": "aismc", "variation": "Q+25",
                    "status": "failed", "error": "worker: lost", "metrics": None})  # fmt: skip
    return records


def _legend_labels(fig) -> list[list[str]]:
    return [[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes
            if ax.get_legend() is not None]  # fmt: skip


def test_one_run_per_law_writes_states_and_controls_only(case1, tmp_path):
    out = tmp_path / "figures"
    out.mkdir()
    (out / "envelopes.png").write_bytes(b"stale")  # from an earlier run: must not stay
    written = scenario_figures(case1, out, scenario="case1")
    assert [f.file for f in written] == ["states.png", "controls.png"]
    assert sorted(p.name for p in out.glob("*.png")) == ["controls.png", "states.png"]
    assert read_figures(out) == written
    assert json.loads((out / "figures.json").read_text())["figures"][0]["file"] == "states.png"
    states, controls = written
    assert "Fig. 6" in states.title and "Fig. 6" in states.caption
    assert "Fig. 7" in controls.title and "Fig. 7" in controls.caption
    assert "t = 1-2 s" in states.caption  # the morph window, read from the schedule columns
    assert "without SMC" in states.caption and "AISMC - ISMC" in states.caption


def test_one_run_per_law_zooms_without_the_dwarfing_law(case1):
    drawn = build_figures(case1, scenario="case1")
    try:
        assert [d.file for d in drawn] == ["states.png", "controls.png"]
        axes = drawn[0].axes
        assert {"dV", "dV zoom", "dH zoom", "dV AISMC-ISMC"} <= set(axes)
        assert axes["dV"].get_ylim()[1] > 1.4  # SMC's 1.5 m/s on the main axes
        assert axes["dV zoom"].get_ylim()[1] < 0.2  # and not on the zoom
        assert len(axes["dV zoom"].get_lines()) == 3
        diff = axes["dV AISMC-ISMC"].get_lines()[0].get_ydata()
        assert np.abs(diff).max() == pytest.approx(0.01, rel=1e-6)
        for d in drawn:
            (labels,) = _legend_labels(d.figure)
            assert labels == ["AISMC", "ISMC", "SMC", r"LFR-H$_\infty$"]
    finally:
        for d in drawn:
            plt.close(d.figure)


def test_sweep_keeps_diverged_runs_off_the_main_axes(case2, tmp_path):
    drawn = build_figures(case2, scenario="case2")
    try:
        assert [d.file for d in drawn] == ["states.png", "controls.png", "envelopes.png"]
        states, controls, envelopes = drawn
        for name in ("dV", "dH", "q"):  # the 1.5e5 m/s and 1e4 m/s runs do not set the limits
            assert max(np.abs(states.axes[name].get_ylim())) < 10.0, name
        assert max(np.abs(envelopes.axes["dV"].get_ylim())) < 1.0
        assert max(np.abs(controls.axes["elevator"].get_ylim())) < 10.0
        # They are drawn in their own log panel, up to their last sample.
        lines = states.axes["dV diverged"].get_lines()
        assert len(lines) == 2 and states.axes["dV diverged"].get_yscale() == "log"
        assert max(line.get_xdata()[-1] for line in lines) == pytest.approx(4.0)
        for d in drawn:
            assert "Fig. 8" in d.title or "Fig. 9" in d.title
            for run in ("hinf-C-50", "aismc-C-50", "aismc-Q+25"):
                assert run in d.caption
            (labels,) = _legend_labels(d.figure)
            assert len(labels) == 2  # one entry per law, not one per run
            assert labels[0].startswith("AISMC") and labels[1].startswith("LFR-H")
        assert "(3 runs)" in _legend_labels(states.figure)[0][0]
    finally:
        for d in drawn:
            plt.close(d.figure)

    out = tmp_path / "figures"
    written = scenario_figures(case2, out, scenario="case2")
    assert sorted(p.name for p in out.glob("*.png")) == sorted(f.file for f in written)
    assert len(written) == 3


def test_morph_window_and_paper_case_without_a_scenario_name(case1, case2):
    assert morph_window(case1) == pytest.approx((1.0, 2.0))
    assert morph_window([], default=(10.0, 20.0)) == (10.0, 20.0)
    for records, fig in ((case1, "Fig. 6"), (case2, "Fig. 8")):
        drawn = build_figures(records)
        try:
            assert fig in drawn[0].caption and not drawn[0].title.startswith("None")
        finally:
            for d in drawn:
                plt.close(d.figure)
    drawn = build_figures(case1, scenario="my_sweep", window=(0.5, 3.0))
    try:
        assert "Fig." not in drawn[0].caption and "t = 0.5-3 s" in drawn[0].caption
    finally:
        for d in drawn:
            plt.close(d.figure)


def test_no_results_no_figures(tmp_path):
    empty = tmp_path / "ismc-nominal.csv"
    empty.write_text(",".join(COLUMNS) + "\n")  # failed before its first communication point
    records = [{"name": "aismc-nominal", "controller": "aismc", "variation": "nominal",
                "status": "failed", "error": "worker: lost", "metrics": None},
               {"name": "ismc-nominal", "controller": "ismc", "variation": "nominal",
                "status": "failed", "error": "at t = 0 s", "metrics": None,
                "csv": str(empty)}]  # fmt: skip
    assert scenario_figures(records, tmp_path / "figures") == []
    assert read_figures(tmp_path / "figures") == []
