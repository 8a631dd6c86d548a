"""Scenario files, SSP export and the scenario runner (real FMUs, real SSP, worker processes)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest

from morphsim.analysis.metrics import METRIC_KEYS
from morphsim.cli import main
from morphsim.runner import run_scenario
from morphsim.scenario import ScenarioError, export_ssp, load_scenario

ROOT = Path(__file__).resolve().parents[1]

SHORT = """
name = "short"
[system]
controllers = ["aismc", "hinf"]
[system.schedule]
start_time_s = 1.0
duration_s = 2.0
from = [0.0, 0.8]
to = [0.3, 0.6]
[experiment]
stop_time_s = 4.0
step_s = 0.002
[[variations]]
name = "nominal"
[[variations]]
name = "impossible"
aircraft = { delta_mass = 0.9 }
"""


def test_paper_scenarios_expand_to_the_papers_runs():
    case1 = load_scenario(ROOT / "scenarios" / "case1.toml")
    assert [r.name for r in case1.runs()] == [
        "aismc-nominal", "ismc-nominal", "smc-nominal", "hinf-nominal"]  # fmt: skip
    assert case1.stop_time_s == 40.0 and case1.morph_start_s == 10.0
    case2 = load_scenario(ROOT / "scenarios" / "case2.toml")
    assert len(case2.variations) == 17 and case2.controllers == ("aismc", "hinf")
    changes = [v.get("aircraft", {}) for v in case2.variations]
    assert sum(set(c) == {"delta_CL", "delta_CD", "delta_CM"} for c in changes) == 10
    assert sum(set(c) == {"delta_Q"} for c in changes) == 4
    assert sum(set(c) == {"delta_mass"} for c in changes) == 2


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[system]\ncontrollers = ["pid"]', "'pid' is not one of"),
        ("[experiment]\nstep_s = -1.0", "experiment.step_s = -1.0 must be in"),
        ('[[variations]]\nname = "a"\n[[variations]]\nname = "a"', "appears twice"),
        ('[[variations]]\nname = "a"\naircraft = { delta_CL = "x" }', "delta_CL = 'x' must be"),
        ("[system.schedule]\nspeed = 1.0", "unknown keys ['speed']"),
        ("[system.schedule]\nfrom = [0.0, 0.9]", "xi = 0.9 is outside the envelope [0, 0.8]"),
        ("[system.schedule]\nduration_s = 0", "duration_s = 0.0 s must be > 0"),
        ('[system.schedule]\nprofile = "sine"', "profile = 'sine' is not one of"),
        ('[system]\nplant = "linear"', "system.plant = 'linear' is not one of 'nonlinear', 'lpv'"),
        ('[system.aircraft]\nlpv_source = "exact"', "lpv_source = 'exact' is not one of 'samples'"),
    ],
)
def test_bad_scenarios_name_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=None) as info:
        load_scenario(path)
    assert message in str(info.value)


def test_export_writes_standard_ssp_archives(fmu_dir, tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    pairs = export_ssp(load_scenario(path), fmu_dir, tmp_path / "ssp")
    assert len(pairs) == 4
    with zipfile.ZipFile(pairs[0][1]) as z:
        names = set(z.namelist())
        assert {"SystemStructure.ssd", "resources/MorphingAircraft.fmu",
                "resources/AISMC.fmu", "resources/schedule.ssv"} <= names  # fmt: skip
        ssv = z.read("resources/schedule.ssv").decode()
        assert 'name="to_sweep_ratio"' in ssv and 'value="0.3"' in ssv
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(pairs[0][1]), validate=True)  # against the SSP 1.0 schema
    assert {e.name for e in ssd.system.elements} == {"schedule", "aircraft", "controller"}


def test_the_plant_switch_puts_the_lpv_aircraft_in_the_archive(fmu_dir, tmp_path):
    case1_lpv = load_scenario(ROOT / "scenarios" / "case1_lpv.toml")
    case1 = load_scenario(ROOT / "scenarios" / "case1.toml")
    assert (case1.plant, case1_lpv.plant) == ("nonlinear", "lpv")
    assert [r.name for r in case1_lpv.runs()] == [r.name for r in case1.runs()]
    path = tmp_path / "short_lpv.toml"
    nominal = SHORT[: SHORT.index('[[variations]]\nname = "impossible"')]
    path.write_text(nominal.replace("[system]\n", '[system]\nplant = "lpv"\n', 1))
    pairs = export_ssp(load_scenario(path), fmu_dir, tmp_path / "ssp")
    with zipfile.ZipFile(pairs[0][1]) as z:
        names = set(z.namelist())
    assert "resources/MorphingAircraftLPV.fmu" in names
    assert "resources/MorphingAircraft.fmu" not in names
    # The TP model, named in the scenario, reaches the FMU as its Integer code (2 = tp).
    tp = path.read_text().replace(
        "[experiment]", '[system.aircraft]\nlpv_source = "tp"\n[experiment]'
    )
    (tmp_path / "tp.toml").write_text(tp)
    (_, archive), *_ = export_ssp(load_scenario(tmp_path / "tp.toml"), fmu_dir, tmp_path / "tp")
    with zipfile.ZipFile(archive) as z:
        ssv = z.read("resources/aircraft.ssv").decode()
        assert '<ssv:Parameter name="lpv_source">\n      <ssv:Integer value="2"' in ssv
    from morphsim.cosim.execution import run

    assert run(archive, stop_time=0.1, step=0.002).status == "ok"
    # The nonlinear plant's parameters are not the LPV plant's: named, before any run.
    path.write_text(
        path.read_text() + '[[variations]]\nname = "p"\naircraft = { trim_V_mps = 180.0 }\n'
    )
    with pytest.raises(
        ScenarioError, match=r"trim_V_mps is not a parameter of MorphingAircraftLPV"
    ):
        export_ssp(load_scenario(path), fmu_dir, tmp_path / "ssp2")


def test_runner_isolates_a_failed_run_and_reports_every_metric(fmu_dir, tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    assert main(["run", str(path), "--fmus", str(fmu_dir), "--out", str(tmp_path / "out"),
                 "--workers", "2", "--json"]) == 1  # fmt: skip
    runs = json.loads(capsys.readouterr().out)["runs"]
    assert [r["name"] for r in runs] == [
        "aismc-nominal", "aismc-impossible", "hinf-nominal", "hinf-impossible"]  # fmt: skip
    by = {r["name"]: r for r in runs}
    for name in ("aismc-nominal", "hinf-nominal"):
        assert by[name]["status"] == "ok" and by[name]["error"] is None
        assert set(METRIC_KEYS) <= set(by[name]["metrics"])
        assert by[name]["metrics"]["max_abs_dV_mps"] < 1.0
    for name in ("aismc-impossible", "hinf-impossible"):
        assert by[name]["status"] == "failed" and "delta_mass" in by[name]["error"]
    saved = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [r["status"] for r in saved["runs"]] == ["ok", "failed", "ok", "failed"]
    # One completed run per law: states and controls, no envelope (it needs several runs).
    figures = tmp_path / "out" / "figures"
    drawn = [f["file"] for f in json.loads((figures / "figures.json").read_text())["figures"]]
    assert drawn == ["states.png", "controls.png"]
    assert sorted(p.name for p in figures.glob("*.png")) == sorted(drawn)
    for name in drawn:
        assert (figures / name).stat().st_size > 10_000


def test_runner_agrees_with_the_in_process_loop(fmu_dir, design_dir, params, tmp_path):
    from morphsim.control.closed_loop import run_closed_loop
    from morphsim.control.data import ControllerData
    from morphsim.control.registry import make_law
    from morphsim.control.schedule import MorphingSchedule

    path = tmp_path / "short.toml"
    path.write_text(SHORT.split('[[variations]]\nname = "impossible"')[0])
    scenario = load_scenario(path)
    runs = run_scenario(scenario, fmu_dir, tmp_path / "out", workers=1)
    data = ControllerData.from_controller_artefact(design_dir[1])
    for r in runs:
        ref = run_closed_loop(params, make_law(r["controller"], data),
                              MorphingSchedule(1.0, 2.0, (0.0, 0.8), (0.3, 0.6)), t_end_s=4.0,
                              dt_s=0.002, data=data)  # fmt: skip
        for key in ("max_abs_dV_mps", "max_abs_dH_m"):
            assert r["metrics"][key] == pytest.approx(ref.metrics[key], rel=1e-3, abs=1e-6)


def test_halving_the_step_changes_no_metric_beyond_its_allowance(fmu_dir, tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(SHORT.split('[[variations]]\nname = "impossible"')[0])
    assert main(["check-steps", str(path), "--fmus", str(fmu_dir), "--out", str(tmp_path / "c"),
                 "--workers", "2", "--json"]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert summary["step_s"] == 0.002 and summary["converged"]
    assert [r["name"] for r in summary["runs"]] == ["aismc-nominal", "hinf-nominal"]
    for r in summary["runs"]:
        assert set(r["metrics"]) == set(METRIC_KEYS)
        dV = r["metrics"]["max_abs_dV_mps"]
        assert dV["change"] <= max(0.05 * dV["h"], dV["floor"])
    saved = json.loads((tmp_path / "c" / "convergence.json").read_text())
    assert saved["converged"] and (tmp_path / "c" / "h_half" / "results.json").is_file()
    meta = json.loads((tmp_path / "c" / "h_half" / "runs" / "aismc-nominal.json").read_text())
    assert meta["step"] == 0.001


def test_convergence_verdict_uses_the_relative_tolerance_or_the_floor():
    from morphsim.convergence import STEP_FLOORS, compare

    a = {k: 1.0 for k in METRIC_KEYS}
    floors = {**STEP_FLOORS, "settling_time_s": 0.3}
    verdict = compare(a, {**a, "max_abs_dV_mps": 1.06, "settling_time_s": 1.25}, floors)
    assert not verdict["max_abs_dV_mps"]["converged"]  # 6 % > 5 %, floor 1e-4
    assert verdict["settling_time_s"]["converged"]  # 25 % but under the 0.3 s floor
    assert verdict["max_abs_dH_m"]["converged"] and verdict["max_abs_dH_m"]["change"] == 0.0


def test_paper_report_puts_the_published_values_beside_ours(tmp_path):
    from morphsim.paper import write_report

    metrics = {k: 0.1 for k in METRIC_KEYS} | {"settled": True}

    def record(law, variation, status="ok", **changes):
        return {"name": f"{law}-{variation}", "controller": law, "variation": variation,
                "status": status, "error": None if status == "ok" else "at t = 22 s: V < 0",
                "metrics": {**metrics, **changes} if status == "ok" else None}  # fmt: skip

    case1 = [record(c, "nominal") for c in ("aismc", "ismc", "smc", "hinf")]
    case2 = [record("aismc", "nominal", max_abs_dV_mps=0.02), record("aismc", "C+50", "failed"),
             record("hinf", "nominal", max_abs_dV_mps=0.2), record("hinf", "C+50")]  # fmt: skip
    text = write_report(tmp_path, {"case1": case1, "case2": case2}, {"design": 1.0}).read_text()
    assert "| paper AISMC |  | < 0.0004 | < 0.014 |" in text
    assert "| aismc | 1 of 2 | 0.02 |" in text
    assert "| paper hinf |  | 0.2 | 0.15 | 4.5 | 0.13 | 3.8 |" in text
    assert "- aismc-C+50: at t = 22 s: V < 0" in text
    # Paired: only the nominal run completes with both laws; its ratio is the acceptance figure.
    assert "| nominal | 0.02 / 0.2 | 0.1 / 0.1 | 0.1 / 0.1 | 0.1 | 1 |" in text
    assert (
        "| Case 2: AISMC's worst dV below H-infinity's | ratio AISMC / H-infinity < 1 "
        "(the paper's: 0.05) | 0.02 / 0.2 m/s = 0.1 | pass |"
    ) in text
    assert "| 0.1 / 0.1 m = 1 | **fail** |" in text
    assert "| 4 of 4 (aismc, ismc, smc, hinf) | pass |" in text
    assert "## Verdicts" in text and "claims hold" in text


def test_paper_report_sets_both_plants_beside_the_paper(tmp_path):
    from morphsim.paper import write_report

    metrics = {k: 0.1 for k in METRIC_KEYS} | {"settled": True}

    def record(law, variation, **changes):
        return {"name": f"{law}-{variation}", "controller": law, "variation": variation,
                "status": "ok", "error": None, "metrics": {**metrics, **changes}}  # fmt: skip

    case1 = [record(c, "nominal", max_abs_dV_mps=0.09) for c in ("aismc", "hinf")]
    case1_lpv = [record(c, "nominal", max_abs_dV_mps=0.0003) for c in ("aismc", "hinf")]
    case2 = [record(c, "C+10", max_abs_dV_mps=0.5) for c in ("aismc", "hinf")]
    case2_lpv = [record("aismc", "C+10", max_abs_dV_mps=0.015),
                 record("hinf", "C+10", max_abs_dV_mps=0.3)]  # fmt: skip
    results = {"case1": case1, "case2": case2, "case1_lpv": case1_lpv, "case2_lpv": case2_lpv}
    text = write_report(tmp_path, results, {"design": 1.0}).read_text()
    assert "## Both plants: the nonlinear model and the design's LPV model" in text
    assert (
        "| case1 | aismc | 1 of 1 | 0.09 | 0.1 | 1 of 1 | 0.0003 | 0.1 | < 0.0004 | < 0.014 |"
        in text
    )
    assert (
        "- case1, aismc, max_abs_dV_mps (< 0.0004): fits the LPV plant "
        "(nonlinear 225x, LPV 0.75x the paper's)"
    ) in text
    assert "- case2, aismc, max_abs_dV_mps (about 0.01): fits the LPV plant" in text
    assert "- case2, hinf, max_abs_dV_mps (about 0.2): fits the LPV plant" in text
    assert "- case1, aismc, max_abs_dH_m (< 0.014): fits neither plant" in text


def test_paper_report_says_when_each_plant_leaves_the_published_values(tmp_path):
    """The time the first of a law's completed runs leaves a published value, read from the
    runs' tables: the earliest run wins, a failed run does not count, a run that stays within
    it is the whole run, and a missing table is said, not guessed."""
    import math

    from morphsim.paper import held_until, write_report

    def record(law, variation, dV, dH=None, status="ok"):
        csv = tmp_path / f"{law}-{variation}.csv"
        times = [0.0, 0.5, 1.0, 1.5, 2.0]
        dH = dH or [0.0] * len(times)
        csv.write_text("time,dV_mps,dH_m\n" + "".join(
            f"{t},{v},{h}\n" for t, v, h in zip(times, dV, dH, strict=True)))  # fmt: skip
        return {"name": f"{law}-{variation}", "controller": law, "variation": variation,
                "status": status, "error": None, "csv": str(csv),
                "metrics": {k: 0.1 for k in METRIC_KEYS} | {"settled": True}}  # fmt: skip

    late = record("aismc", "nominal", [0.0, 1e-4, -3e-4, -5e-4, 0.0])  # leaves 4e-4 at 1.5 s
    early = record("aismc", "C+10", [0.0, 0.03, 0.0, 0.0, 0.0])  # leaves 2 x 0.01 at 0.5 s
    failed = record("aismc", "C-50", [1.0] * 5, status="failed")
    calm = record("hinf", "nominal", [0.0] * 5)
    assert held_until([late], "aismc", "max_abs_dV_mps", 4e-4) == (1.5, "aismc-nominal")
    assert held_until([late, early, failed], "aismc", "max_abs_dV_mps", 0.02) == (
        0.5, "aismc-C+10")  # fmt: skip
    assert held_until([calm], "hinf", "max_abs_dV_mps", 0.4) == (math.inf, "")
    gone = {**calm, "csv": str(tmp_path / "nowhere.csv")}
    assert held_until([gone], "hinf", "max_abs_dV_mps", 0.4) is None

    results = {"case1": [late, calm], "case1_lpv": [early, calm],
               "case2": [late, early, failed, calm], "case2_lpv": [failed, gone]}  # fmt: skip
    text = write_report(tmp_path, results, {}, crossings=[(2.0, 0.65, 0.28)]).read_text()
    assert "### When each plant leaves the published values" in text
    assert "at t = 2.00 s, (lambda, xi) = (0.650, 0.280)" in text
    assert (
        "| case1 | aismc | max_abs_dV_mps | < 0.0004 | 0.0004 | 1.50 s (aismc-nominal, "
        "crossing -0.50 s) | 0.50 s (aismc-C+10, crossing -1.50 s) |"
    ) in text
    assert "| case1 | aismc | max_abs_dH_m | < 0.014 | 0.014 | the whole run | the whole run |" in (
        text
    )
    assert "| case2 | hinf | max_abs_dV_mps | about 0.2 | 0.4 | the whole run | no tables |" in text


def test_plant_and_controllers_from_the_command_line_override_the_file(fmu_dir, tmp_path, capsys):
    """``--plant`` and ``--controllers`` replace the file's, checked as its keys are, and the
    scenario's name (so its default folder) says what changed."""
    case2 = load_scenario(ROOT / "scenarios" / "case2.toml")
    moved = case2.overridden("lpv", ["ismc"])
    assert (moved.name, moved.plant, moved.controllers) == ("case2_lpv_ismc", "lpv", ("ismc",))
    assert [r.name for r in moved.runs()][:2] == ["ismc-nominal", "ismc-C+10"]
    assert case2.overridden("nonlinear", list(case2.controllers)) is case2  # nothing changed
    with pytest.raises(ScenarioError, match=r"system\.plant = 'linear' is not one of"):
        case2.overridden("linear")
    with pytest.raises(ScenarioError, match="names a controller twice"):
        case2.overridden(controllers=["ismc", "ismc"])
    path = tmp_path / "short.toml"
    path.write_text(SHORT[: SHORT.index('[[variations]]\nname = "impossible"')])
    args = ["--plant", "lpv", "--controllers", "smc", "--out", str(tmp_path / "ssp"), "--json"]
    assert main(["export-ssp", str(path), "--fmus", str(fmu_dir), *args]) == 0
    (item,) = json.loads(capsys.readouterr().out)["ssp"]
    assert item["run"] == "smc-nominal" and item["ssp"].endswith("short_lpv_smc-smc-nominal.ssp")
    with zipfile.ZipFile(item["ssp"]) as z:
        assert {"resources/MorphingAircraftLPV.fmu", "resources/SMC.fmu"} <= set(z.namelist())
    with pytest.raises(SystemExit):
        main(["run", str(path), "--controllers", "aismc,pid"])
    assert "'pid' is not one of aismc, ismc, smc, hinf" in capsys.readouterr().err


def test_paper_report_sets_each_law_against_the_physical_limit(tmp_path):
    from morphsim.paper import write_report

    metrics = {k: 0.1 for k in METRIC_KEYS} | {"settled": True}

    def record(law, variation, dV, dH):
        return {"name": f"{law}-{variation}", "controller": law, "variation": variation,
                "status": "ok", "error": None,
                "metrics": {**metrics, "max_abs_dV_mps": dV, "max_abs_dH_m": dH}}  # fmt: skip

    def bound(name, s, status="Solve_Succeeded", certificates=None, certificate=None):
        return {"name": name, "bound": s, "converged": s is not None, "status": status,
                "replay_ratio": None if s is None else 1.02,
                "certificates": certificates or {}, "certificate": certificate}  # fmt: skip

    case1 = [record("aismc", "nominal", 0.09, 0.02), record("hinf", "nominal", 0.1, 0.03)]
    case2 = [record(law, v, 1.0, 0.5) for law in ("aismc", "hinf") for v in ("nominal", "C-50")]
    results = {"case1": case1, "case2": case2, "case1_lpv": case1, "case2_lpv": case2}
    bounds = {
        "case1": {"plant": "nonlinear", "runs": [bound("nominal", 1e-4)]},
        "case2": {"plant": "nonlinear", "runs": [
            bound("nominal", 1e-4), bound("C-50", 0.5), bound("C+10", None, "Infeasible")]},
        "case2_lpv": {"plant": "lpv", "runs": [
            bound("nominal", 1e-4, certificates={"aismc": 0.2, "hinf": 0.01}, certificate=0.0),
            bound("C-50", 0.4, certificates={"aismc": 1.5, "hinf": 0.5}, certificate=0.3)]},
    }  # fmt: skip
    text = write_report(tmp_path, results, {"design": 1.0}, bounds=bounds).read_text()
    assert "## The physical limit of each run" in text
    assert "| nominal | 0.0001 | 1.02 | 0.09 | 900x | 0.1 | 1e+03x |" in text
    assert "| C-50 | 0.5 | 1.02 | 1 | 2x | 1 | 2x |" in text
    assert "| C+10 | not found (Infeasible) |  |  |  |  |  |" in text
    assert "| run | bound s | replay/s | certificate aismc | certificate hinf | aismc max" in text
    assert "| C-50 | 0.4 | 1.02 | 1.5 | 0.5 | 1 | 2.5x | 1 | 2.5x |" in text
    # the verdicts: below the best found on the nonlinear plant (info), proved on the LPV one
    assert "At nominal the LPV plant's certificate is about 0: with an input at every" in text
    pair = "- aismc |dV| 0.01 m/s, |dH| 0.02 m:"
    assert f"{pair} below the best achievable value found at C-50 (0.5)." in text
    assert (
        f"{pair} **impossible on the LPV plant** (certificate) at C-50 (1.5x). Even |dV| and "
        "|dH| alone are out of reach at 1 runs: at C-50 every input has max(|dV|, |dH|) >= 0.3."
    ) in text
    assert "- hinf |dV| 0.2 m/s, |dH| 0.15 m: below the LP's global optimum at C-50 (0.4)." in text
    assert "- aismc |dV| 0.0004 m/s, |dH| 0.014 m: at or above every run's bound" in text
    assert (
        "impossible on this plant: at C-50 no input keeps the published dV, dH, dalpha, dq "
        "within 1.5x their values (certificate)"
    ) in text
    assert "below the best achievable value found (a local optimum, so not a proof) |" in text


def test_paper_report_sets_the_noisy_runs_of_both_modes_side_by_side(tmp_path):
    from morphsim.paper import write_report

    metrics = {k: 0.1 for k in METRIC_KEYS} | {"settled": True}

    def record(law, variation, worst, status="ok"):
        m = {**metrics, "max_abs_dV_mps": worst, "max_abs_dH_m": worst / 2}
        return {"name": f"{law}-{variation}", "controller": law, "variation": variation,
                "status": status, "error": None if status == "ok" else "diverged",
                "metrics": m if status == "ok" else None}  # fmt: skip

    case = [record("aismc", "nominal", 0.09), record("hinf", "nominal", 0.1)]
    noisy = [record("aismc", v, w) for v, w in (("nominal", 1.7), ("C-50", 11.9))]
    noisy += [record("hinf", "nominal", 0.16), record("hinf", "C-50", 11.3)]
    preview = [record("aismc", "nominal", 0.1), record("aismc", "C-50", 12.5)]
    preview += [record("hinf", "nominal", 0.08), record("hinf", "C-50", 0.0, "failed")]
    results = {"case1": case, "case2": case, "case2_noise": noisy,
               "case2_noise_preview": preview}  # fmt: skip
    text = write_report(tmp_path, results, {"design": 1.0}).read_text()
    assert "## Case 2 with noisy sensors, both modes" in text
    assert "| run | aismc paper | aismc preview | hinf paper | hinf preview |" in text
    assert "| C-50 | 11.9 | 12.5 | 11.3 | failed |" in text
    assert "| noisy sensors: the preview mode completes | 4 of 4 runs | 3 of 4 |" in text
    assert (
        "| no worse in every run | worse in 1 of 2 (C-50); preview/paper 0.05882 to 0.05882 |"
        in (text)
    )
