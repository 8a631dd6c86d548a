"""The preview mode through the real FMUs and SSP archives: a short morph planned, packed
into the controller FMU and flown on a perturbed plant near its physical limit."""

from __future__ import annotations

import zipfile

import pytest

from morphsim.runner import run_scenario
from morphsim.scenario import export_ssp, parse_scenario

# A short morph (2 s) from a shape of its own (the aircraft starts trimmed there), so that its
# plan (the window: 12 s) solves in about half a minute.
SCENARIO = {
    "name": "preview_short",
    "system": {
        "controllers": ["aismc", "hinf"],
        "schedule": {"start_time_s": 1.0, "duration_s": 2.0, "from": [0.2, 0.6],
                     "to": [0.9, 0.1]},
        "controller": {"mode": "preview"},
    },
    "experiment": {"stop_time_s": 14.0, "step_s": 0.002},
    "variations": [
        {"name": "nominal"},
        {"name": "mixed", "aircraft": {"delta_CL": 0.08, "delta_CD": -0.03, "delta_CM": -0.06}},
        {"name": "paper", "aircraft": {"delta_CL": 0.08, "delta_CD": -0.03, "delta_CM": -0.06},
         "controller": {"mode": "paper"}},
    ],
}  # fmt: skip


@pytest.fixture(scope="module")
def flown(fmu_dir, tmp_path_factory):
    scenario = parse_scenario(SCENARIO)
    out = tmp_path_factory.mktemp("preview")
    return scenario, run_scenario(scenario, fmu_dir, out, workers=2, figures=False), out


def _worst(record) -> float:
    m = record["metrics"]
    return max(m["max_abs_dV_mps"], m["max_abs_dH_m"])


def _plan_s(scenario) -> float:
    """The nominal plan's own largest deviation (m/s and m): the nominal plant's limit as
    the bound's solver found it."""
    import numpy as np

    from morphsim.aircraft.dynamics import NOMINAL
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.plans import nominal_plan
    from morphsim.preview.blocks import BlockPlant

    schedule = scenario.runs()[0].schedule()
    plan, _ = nominal_plan(schedule, 0.002)  # from the cache the run filled
    plant = BlockPlant(load_parameters(), schedule, plan.t0_s, plan.step_s, plan.per,
                       plan.blocks, NOMINAL)  # fmt: skip
    path = plant.fly(plan.x[:-1], plan.u, np.arange(plan.blocks))
    return float(max(np.max(np.abs(path[..., 0] - 170.15)), np.max(np.abs(path[..., 4] - 9144.0))))


def test_preview_runs_complete_fly_the_plan_and_beat_the_paper_mode(flown):
    scenario, records, _ = flown
    by = {r["name"]: r for r in records}
    assert all(r["status"] == "ok" for r in records), [r["error"] for r in records]
    # the nominal plant flown as planned (AISMC's feedback about the plan)
    assert _worst(by["aismc-nominal"]) < 1.2 * _plan_s(scenario)
    for law in ("aismc", "hinf"):
        # a plant the controller was never told of, learnt in flight: flown closer
        assert _worst(by[f"{law}-mixed"]) < 0.6 * _worst(by[f"{law}-paper"])


def test_the_controller_is_one_across_the_variations(flown):
    """Every preview run's archive carries the same controller FMU (with the plan) and the
    same controller parameters: the plant enters only the aircraft's."""
    _, _, out = flown
    seen = set()
    for ssp in sorted((out / "ssp").glob("*.ssp")):
        if "paper" in ssp.name:
            continue
        with zipfile.ZipFile(ssp) as z:
            fmus = [n for n in z.namelist() if n.endswith(".fmu") and "preview" in n]
            assert len(fmus) == 1
            law = ssp.name.split("-")[1]
            params = [n for n in z.namelist() if "controller" in n and n.endswith(".ssv")]
            seen.add((law, z.read(fmus[0]).__len__(), *(z.read(p) for p in params)))
    assert len(seen) == 2  # one per law


def test_a_preview_run_without_its_plan_is_refused_in_one_line(fmu_dir, tmp_path):
    """The plain controller FMU carries no plan: its initialization names the morph and the
    way to add one."""
    from morphsim.cosim.execution import run as cosim_run

    scenario = parse_scenario({**SCENARIO, "variations": [{"name": "nominal"}]})
    (_, ssp), *_ = export_ssp(scenario, fmu_dir, tmp_path / "ssp")
    # rewrite the archive with the plain FMU in place of the one with the plan
    plain = tmp_path / "plain.ssp"
    with zipfile.ZipFile(ssp) as src, zipfile.ZipFile(plain, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename.endswith(".fmu") and "preview" in info.filename:
                data = (fmu_dir / "AISMC.fmu").read_bytes()
            dst.writestr(info, data)
    result = cosim_run(str(plain))
    assert result.status != "ok"
    assert "no plan of the commanded morph" in str(result.error)


def test_a_morph_from_another_shape_starts_the_aircraft_trimmed_there():
    """The aircraft FMU trims at its initial shape: a scenario whose morph starts elsewhere
    binds that shape to it; one from the default shape leaves the archive as it was."""
    elsewhere = parse_scenario(SCENARIO).runs()[0].parameters["aircraft"]
    assert (elsewhere["initial_sweep_ratio"], elsewhere["initial_span_ratio"]) == (0.2, 0.6)
    schedule = {**SCENARIO["system"]["schedule"], "from": [0.0, 0.8]}
    default = {**SCENARIO, "system": {**SCENARIO["system"], "schedule": schedule}}
    assert "initial_sweep_ratio" not in parse_scenario(default).runs()[0].parameters["aircraft"]


def test_the_mode_follows_the_command_line_then_the_variation_then_the_system():
    s = parse_scenario(SCENARIO)
    assert [r.mode for r in s.runs()] == ["preview", "preview", "paper"] * 2
    assert {r.mode for r in s.overridden(mode="preview").runs()} == {"preview"}
    assert {r.mode for r in s.overridden(mode="paper").runs()} == {"paper"}
    assert s.overridden(mode="preview").name == "preview_short_preview"
    plain = parse_scenario(
        {
            **SCENARIO,
            "system": {"controllers": ["aismc"], "schedule": SCENARIO["system"]["schedule"]},
        }
    )
    assert plain.overridden(mode="paper") is plain  # nothing changes: the same scenario


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"controller": {"mode": "previw"}}, r"system.controller.mode = 'previw' is not one of"),
        ({"sensors": {"noise_V": 0.1}}, r"system.sensors.noise_V is not one of noise_V_mps"),
        ({"sensors": {"noise_h_m": -0.2}}, r"system.sensors.noise_h_m = -0.2 must be >= 0"),
        ({"sensors": {"seed": 1.5}}, r"system.sensors.seed = 1.5 must be an integer"),
    ],
)
def test_bad_modes_and_sensors_are_refused_in_one_line(table, message):
    from morphsim.scenario import ScenarioError

    data = {**SCENARIO, "system": {**SCENARIO["system"], **table}}
    with pytest.raises(ScenarioError, match=message) as info:
        parse_scenario(data)
    assert "\n" not in str(info.value)


def test_a_sweep_takes_a_mode_and_a_mode_axis():
    from morphsim.sweep.spec import SweepError, parse_sweep

    base = {"controllers": ["aismc"], "sampling": {"method": "grid"},
            "axes": {"delta_CL": {"values": [0.1]}}}  # fmt: skip
    spec = parse_sweep({**base, "mode": "preview"})
    (sample,) = spec.draw()
    c = spec.run_parameters(sample)["controller"]
    assert c["mode"] == "preview" and c["morph_duration_s"] == 10.0
    assert "mode" not in parse_sweep(base).run_parameters(sample)["controller"]
    axis = parse_sweep({**base, "axes": {**base["axes"], "mode": {"values": ["paper", "preview"]}}})
    assert sorted(axis.preview(s) for s in axis.draw()) == [False, True]
    with pytest.raises(SweepError, match="mode = 'fast' is not one of"):
        parse_sweep({**base, "mode": "fast"})


def test_a_sweep_in_both_modes_prints_them_side_by_side(fmu_dir, tmp_path, capsys, flown):
    """`morphsim sweep --mode both`: the sweep in each mode (its own folder) and one table
    of the two; the short morph's plan is the one the module's runs cached."""
    import json

    from morphsim.cli import main

    spec = tmp_path / "short.toml"
    spec.write_text(
        'name = "short"\ncontrollers = ["hinf"]\n[experiment]\nstop_time_s = 14.0\n'
        "step_s = 0.002\n[schedule]\nstart_time_s = 1.0\nduration_s = 2.0\n"
        'from = [0.2, 0.6]\nto = [0.9, 0.1]\n[sampling]\nmethod = "grid"\n'
        "[axes]\ndelta_CL = { values = [0.05] }\n"
    )
    out = tmp_path / "sweep"
    code = main(["sweep", str(spec), "--mode", "both", "--fmus", str(fmu_dir), "--out",
                 str(out), "--workers", "1"])  # fmt: skip
    text = capsys.readouterr().out
    assert code == 0
    assert "the two modes side by side (the worst run by |dH|" in text
    rows = [line.split() for line in text.splitlines() if line.startswith("  hinf ")]
    assert [r[1] for r in rows] == ["paper", "preview"]
    summaries = {m: json.loads((tmp_path / f"sweep_{m}" / "summary.json").read_text())
                 for m in ("paper", "preview")}  # fmt: skip
    paper, preview = (summaries[m]["controllers"]["hinf"]["worst"][0] for m in summaries)
    assert preview["max_abs_dH_m"] < paper["max_abs_dH_m"]
