"""Sweeps: specs and samples, and real runs on Dask (LocalCluster and a localhost cluster)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time

import numpy as np
import pytest

from morphsim.sweep.runner import read_table, run_sweep
from morphsim.sweep.spec import SweepError, parse_sweep

SHORT = {
    "name": "short",
    "experiment": {"stop_time_s": 4.0},
    "schedule": {"start_time_s": 1.0, "duration_s": 2.0, "from": [0.0, 0.8], "to": [0.3, 0.6]},
}


def _spec(**changes):
    return parse_sweep({**SHORT, **changes})


def test_the_same_seed_gives_the_same_samples_and_lhs_fills_every_stratum():
    axes = {"delta_CL": {"range": [-0.3, 0.3]}, "duration_s": {"range": [2.0, 20.0]}}

    def spec(seed: int, controllers=("aismc", "hinf")):
        return _spec(controllers=list(controllers), seed=seed, axes=axes,
                     sampling={"method": "lhs", "samples": 10},
                     experiment={"stop_time_s": 25.0})  # fmt: skip

    a, b, c = spec(4), spec(4), spec(5)
    assert [s.to_dict() for s in a.draw()] == [s.to_dict() for s in b.draw()]
    assert [s.id for s in a.draw()] != [s.id for s in c.draw()]
    cl = np.array([s.values["delta_CL"] for s in a.draw() if s.controller == "aismc"])
    strata = np.floor((cl + 0.3) / 0.6 * 10).astype(int)
    assert sorted(strata) == list(range(10))  # one sample in each tenth of the range
    # Another controller added: the first controller's samples do not move.
    d = spec(4, ["aismc"])
    assert [s.id for s in d.draw()] == [s.id for s in a.draw() if s.controller == "aismc"]


def test_grid_and_manoeuvre_axes_become_fmu_parameters():
    spec = _spec(sampling={"method": "grid"}, axes={
        "delta_Q": {"range": [-0.2, 0.2], "points": 3},
        "direction": {"values": ["forward", "reverse"]},
        "extent": {"values": [0.5]}, "mu": {"values": [1.0, 2.5]}})  # fmt: skip
    samples = spec.draw()
    assert len(samples) == 3 * 2 * 1 * 2
    reverse = next(s for s in samples if s.values["direction"] == "reverse")
    p = spec.run_parameters(reverse)
    assert p["schedule"]["from_sweep_ratio"] == pytest.approx(0.15)  # half way to (0.3, 0.6)
    assert p["schedule"]["from_span_ratio"] == pytest.approx(0.7)
    assert (p["schedule"]["to_sweep_ratio"], p["schedule"]["to_span_ratio"]) == (0.0, 0.8)
    assert p["aircraft"]["delta_Q"] == reverse.values["delta_Q"] and "mu" in p["controller"]


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"axes": {"delta_CX": {"range": [0, 1]}}}, "axes.delta_CX: unknown axis"),
        ({"axes": {"delta_CL": {"range": [-2.0, 0.0]}}}, "must lie in [-0.9, 1]"),
        ({"axes": {"duration_s": {"range": [1.0, 5.0]}}}, "must lie in [2, 20]"),
        ({"axes": {"direction": {"values": ["sideways"]}}}, "'sideways' is not one of"),
        ({"controllers": ["hinf"], "axes": {"mu": {"values": [1.0]}}}, "has no gain 'mu'"),
        ({"sampling": {"method": "sobol"}}, "sampling.method = 'sobol' is not one of"),
        ({"seed": -1}, "seed = -1 must be an integer >= 0"),
        ({"controllers": ["aismc", "aismc"]}, "names a controller twice"),
        ({"experiment": 5}, "experiment = 5 must be a table"),
        ({"axes": 3}, "axes = 3 must be a table"),
        ({"sampling": {"sample": 200}}, "sampling: unknown keys ['sample']"),
        ({"schedule": {"start_time_s": "10"}}, "schedule.start_time_s = '10' must be a number"),
        ({"schedule": {"duration_s": 0}}, "schedule.duration_s = 0 must be a number in [2, 20]"),
        ({"schedule": {"from": [True, 0.5]}}, "schedule.from[0] (lambda) = True must be a number"),
        ({"schedule": {"to": [0.5, 0.9]}}, "schedule.to[1] (xi) = 0.9 must be a number in"),
        ({"schedule": {"profile": "sine"}}, "schedule.profile = 'sine' is not one of"),
        ({"plant": "linear"}, "plant = 'linear' is not one of 'nonlinear', 'lpv'"),
        (
            {"axes": {"duration_s": {"values": [2.0, 5.0]}}},
            "stop_time_s = 4 ends before the longest morph does (start 1 s + 5 s)",
        ),
    ],
)
def test_bad_specs_name_the_key_and_the_valid_range(changes, message):
    with pytest.raises(SweepError) as info:
        _spec(**changes)
    assert message in str(info.value)


def test_repeated_points_are_one_run():
    grid = _spec(sampling={"method": "grid"}, axes={"delta_CM": {"values": [0.1, 0.1, 0.2]}})
    assert [s.values["delta_CM"] for s in grid.draw()] == [0.1, 0.2]
    lhs = _spec(sampling={"method": "lhs", "samples": 10},
                axes={"direction": {"values": ["forward", "reverse"]}})  # fmt: skip
    samples = lhs.draw()
    assert sorted(s.values["direction"] for s in samples) == ["forward", "reverse"]
    assert [s.index for s in samples] == [0, 1] and len({s.id for s in samples}) == 2


def test_workers_and_a_scheduler_exclude_each_other(tmp_path):
    with pytest.raises(ValueError, match="exclude each other"):
        run_sweep(_spec(), tmp_path, tmp_path / "out", workers=2, scheduler="tcp://127.0.0.1:1")


def test_sweep_resumes_isolates_failures_and_is_deterministic(fmu_dir, tmp_path, monkeypatch):
    """Six runs on a LocalCluster of two workers: one impossible perturbation (1 % of the lift;
    it leaves the envelope), one whose worker dies at every attempt; then resume
    after an interrupted write, and the same metrics again."""
    spec = _spec(controllers=["aismc"], sampling={"method": "grid"},
                 axes={"delta_CL": {"values": [0.0, 0.1, -0.9]},
                       "delta_Q": {"values": [0.0, -0.9]}})  # fmt: skip
    samples = spec.draw()
    pick = {(s.values["delta_CL"], s.values["delta_Q"]): s for s in samples}
    impossible, killed = pick[(-0.9, -0.9)], pick[(0.1, 0.0)]
    monkeypatch.setenv("MORPHSIM_SWEEP_CRASH_SAMPLE", killed.id)
    out = tmp_path / "sweep"
    first = run_sweep(spec, fmu_dir, out, workers=2, progress=False)
    assert (first["ran"], first["skipped"]) == (6, 0)
    rows = {r["id"]: r for r in read_table(out / "results.csv")}
    assert set(rows) == {s.id for s in samples}
    why = rows[impossible.id]["error"]
    assert rows[impossible.id]["status"] == "failed" and ("trim" in why or "departed" in why)
    assert rows[killed.id]["status"] == "failed" and "KilledWorker" in rows[killed.id]["error"]
    for key in ((0.0, 0.0), (-0.9, 0.0), (0.0, -0.9)):  # the others ran, whatever died
        row = rows[pick[key].id]
        assert row["worker"] and not row["error"].startswith("worker: "), row
    assert rows[pick[(0.0, 0.0)].id]["status"] == "ok"

    # Resume: only the run lost to a dead worker is tried again (and dies again).
    retried = run_sweep(spec, fmu_dir, out, workers=1, progress=False)
    assert (retried["ran"], retried["skipped"], retried["failed"]) == (1, 5, 1)
    latest = {r["id"]: r for r in read_table(out / "results.csv")}
    assert len(latest) == 6 and latest[killed.id]["error"].startswith("worker: ")
    # Then an interrupted write (a partial last line, rows lost).
    lines = (out / "results.csv").read_text().splitlines(keepends=True)
    kept = [line for line in lines if killed.id not in line and impossible.id not in line]
    # The run whose row is cut: every row of it goes (a run lost with a dying worker along
    # with another is run again in the same sweep, so it may have two rows).
    cut = kept[-1].split(",")[0]
    kept = [line for line in kept[:-1] if not line.startswith(cut + ",")] + [kept[-1]]
    (out / "results.csv").write_text("".join(kept[:-1]) + kept[-1][:25])
    lost = {s.id for s in samples} - {r["id"] for r in read_table(out / "results.csv")}
    assert len(lost) == 3
    monkeypatch.delenv("MORPHSIM_SWEEP_CRASH_SAMPLE")
    again = run_sweep(spec, fmu_dir, out, workers=2, progress=False)
    assert again["ran"] == 3 and again["skipped"] == 3
    final = {r["id"]: r for r in read_table(out / "results.csv")}
    assert set(final) == {s.id for s in samples} and final[killed.id]["status"] == "ok"
    for sid, row in rows.items():  # the same sample gives the same metrics, on any worker
        assert final[sid]["status"] == row["status"] or sid == killed.id
        if row["status"] == "ok":
            assert final[sid]["max_abs_dV_mps"] == row["max_abs_dV_mps"]
            assert final[sid]["max_abs_dH_m"] == row["max_abs_dH_m"]


def test_sweep_runs_on_a_dask_cluster_started_on_localhost(fmu_dir, tmp_path):
    """dask scheduler and two dask worker processes, as on a cluster; bounded in time."""
    dask = shutil.which("dask") or pytest.fail("the dask command line (distributed) is missing")
    scheduler_file = tmp_path / "scheduler.json"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    quiet = {"env": env, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen([dask, "scheduler", "--scheduler-file", str(scheduler_file),
                               "--no-dashboard", "--host", "127.0.0.1", "--port", "0"],
                              **quiet)]  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(scheduler_file.read_text())["address"]
        for _ in range(2):
            worker = [dask, "worker", address, "--nthreads", "1", "--nworkers", "1",
                      "--no-dashboard", "--local-directory", str(tmp_path / "workers")]  # fmt: skip
            procs.append(subprocess.Popen(worker, **quiet))
        from distributed import Client

        with Client(address) as client:
            client.wait_for_workers(2, timeout=60)
        spec = _spec(controllers=["aismc", "hinf"], sampling={"method": "grid"},
                     axes={"delta_CM": {"values": [-0.1, 0.1]}})  # fmt: skip
        summary = run_sweep(spec, fmu_dir, tmp_path / "cluster", scheduler=address,
                            progress=False)  # fmt: skip
        assert summary["ran"] == 4 and summary["failed"] == 0
        rows = read_table(tmp_path / "cluster" / "results.csv")
        assert len({r["worker"] for r in rows}) == 2 and all(r["status"] == "ok" for r in rows)
        local = run_sweep(spec, fmu_dir, tmp_path / "local", workers=2, progress=False)
        assert local["ran"] == 4
        by_id = {r["id"]: r for r in read_table(tmp_path / "local" / "results.csv")}
        for r in rows:  # the same results as on the LocalCluster
            assert r["max_abs_dH_m"] == by_id[r["id"]]["max_abs_dH_m"]
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


HELD_OUT = {  # manoeuvres the design never saw, on the paper's 40 s experiment
    "reverse": {"schedule": {"from": [1.0, 0.0], "to": [0.0, 0.8]}},
    "fast": {"axes": {"duration_s": {"values": [3.0]}}},
    "combined": {"axes": {"delta_CL": {"values": [0.3]}, "delta_CD": {"values": [0.3]},
                          "delta_CM": {"values": [0.3]}, "delta_Q": {"values": [-0.15]},
                          "delta_mass": {"values": [0.05]}}},
}  # fmt: skip


def test_held_out_manoeuvres_give_sane_results_for_all_four_controllers(fmu_dir, tmp_path):
    """Reverse morph (1, 0) -> (0, 0.8), a 3 s morph, and Delta C = +30 %, Delta Q = -15 %,
    Delta m = +5 % together. The integral laws hold V and h to < 1 m/s and < 1 m and end back
    in the bands; SMC, whose surface has no integral action, stays bounded and settles on the
    nominal plant but holds a steady offset under the combined perturbation."""
    from morphsim.sweep.runner import local_cluster

    laws = ["aismc", "ismc", "smc", "hinf"]
    rows = {}
    with local_cluster(2) as cluster:  # one cluster, three sweeps
        for name, extra in HELD_OUT.items():
            spec = parse_sweep({"name": name, "controllers": laws,
                                "sampling": {"method": "grid"}, **extra})  # fmt: skip
            summary = run_sweep(spec, fmu_dir, tmp_path / name, scheduler=cluster.scheduler_address,
                                progress=False)  # fmt: skip
            assert summary["ran"] == 4
            for r in read_table(tmp_path / name / "results.csv"):
                rows[name, r["controller"]] = r
    for (name, law), r in rows.items():
        where = f"{law} on the {name} manoeuvre: {r['error']}"
        assert r["status"] == "ok", where
        values = {k: float(r[k]) for k in ("max_abs_dV_mps", "max_abs_dH_m", "max_abs_dq_degps",
                                           "final_abs_dV_mps", "final_abs_dH_m")}  # fmt: skip
        assert all(np.isfinite(v) for v in values.values()), where
        if law != "smc":
            assert values["max_abs_dV_mps"] < 1.0 and values["max_abs_dH_m"] < 1.0, (where, values)
            assert r["settled"] == "True" and values["final_abs_dV_mps"] < 0.01, (where, values)
        elif name == "combined":  # bounded, calm, and off by the offset it cannot integrate away
            assert values["max_abs_dV_mps"] < 10.0 and values["max_abs_dH_m"] < 5.0, values
            assert values["max_abs_dq_degps"] < 10.0 and values["final_abs_dV_mps"] > 1.0, values
            assert r["settled"] == "False"
        else:
            assert values["max_abs_dV_mps"] < 5.0 and values["max_abs_dH_m"] < 1.0, (where, values)
            assert r["settled"] == "True", (where, values)


def test_a_folder_of_another_experiment_is_refused(fmu_dir, tmp_path):
    """Sample ids name only the controller and the axis values: another stop time, another
    build of an FMU, or a table of other columns must not mix into the same folder; another
    controller may join."""
    out = tmp_path / "sweep"
    spec = _spec(controllers=["hinf"], sampling={"method": "grid"})
    assert run_sweep(spec, fmu_dir, out, workers=1, progress=False)["ran"] == 1
    held = json.loads((out / "experiment.json").read_text())
    assert held["stop_time_s"] == 4.0 and set(held["fmus"]) == {
        "MorphingSchedule.fmu",
        "MorphingAircraft.fmu",
        "LFRHinf.fmu",
    }
    longer = _spec(controllers=["hinf"], sampling={"method": "grid"},
                   experiment={"stop_time_s": 8.0})  # fmt: skip
    with pytest.raises(SweepError, match="holds the results of another experiment"):
        run_sweep(longer, fmu_dir, out, progress=False)
    rebuilt = tmp_path / "rebuilt"
    shutil.copytree(fmu_dir, rebuilt)
    with open(rebuilt / "LFRHinf.fmu", "ab") as f:
        f.write(b"\0")  # other bytes, as a rebuild gives
    with pytest.raises(SweepError, match=r"other builds of LFRHinf\.fmu"):
        run_sweep(spec, rebuilt, out, progress=False)
    table = (out / "results.csv").read_text()
    (out / "results.csv").write_text("id,status\n")
    with pytest.raises(SweepError, match="has the columns of another version"):
        run_sweep(spec, fmu_dir, out, progress=False)
    (out / "results.csv").write_text(table)
    assert run_sweep(spec, fmu_dir, out, progress=False)["skipped"] == 1


def test_plant_lpv_flies_the_lpv_fmu_as_the_scenario_runner_does(fmu_dir, tmp_path):
    """``plant = "lpv"``: the runs fly MorphingAircraftLPV. Each row equals the same run made
    by the scenario runner (another path: an exported SSP archive per run) and differs from
    the nonlinear plant's; the folder records its plant. The batch engine flies the LPV plant
    on lanes and gives the FMU engine's rows, perturbed and not, its validation passing."""
    from morphsim.runner import run_scenario
    from morphsim.scenario import parse_scenario

    axes = {"delta_CM": {"values": [0.0, 0.2]}}
    lpv = _spec(controllers=["aismc"], plant="lpv", sampling={"method": "grid"}, axes=axes)
    assert lpv.aircraft_fmu == "MorphingAircraftLPV"
    seen = []
    assert run_sweep(lpv, fmu_dir, tmp_path / "lpv", workers=1,
                     progress=lambda *a: seen.append(a))["ran"] == 2  # fmt: skip
    label = "short: runs (fmu engine, lpv plant)"
    assert seen[0] == ("short: 2 of 2 samples to run; starting a local cluster",)
    assert seen[1:] == [(label, 0, 2), (label, 1, 2), (label, 2, 2)]  # counted as they finish
    held = json.loads((tmp_path / "lpv" / "experiment.json").read_text())
    assert held["plant"] == "lpv" and "MorphingAircraftLPV.fmu" in held["fmus"]
    rows = {float(r["delta_CM"]): r for r in read_table(tmp_path / "lpv" / "results.csv")}
    assert all(r["status"] == "ok" for r in rows.values()), rows

    scenario = parse_scenario({
        "name": "lpv", "system": {"controllers": ["aismc"], "plant": "lpv",
                                  "schedule": SHORT["schedule"]},
        "experiment": {"stop_time_s": 4.0, "step_s": 0.002},
        "variations": [{"name": "nominal"}, {"name": "cm", "aircraft": {"delta_CM": 0.2}}],
    })  # fmt: skip
    runs = run_scenario(scenario, fmu_dir, tmp_path / "scenario", figures=False)
    for record, cm in zip(runs, (0.0, 0.2), strict=True):
        for key in ("max_abs_dV_mps", "max_abs_dH_m", "max_abs_dq_degps"):
            assert float(rows[cm][key]) == pytest.approx(record["metrics"][key], rel=1e-9), key

    nonlinear = _spec(controllers=["aismc"], sampling={"method": "grid"}, axes=axes)
    run_sweep(nonlinear, fmu_dir, tmp_path / "nonlinear", workers=1, progress=False)
    other = {float(r["delta_CM"]): r for r in read_table(tmp_path / "nonlinear" / "results.csv")}
    for cm in rows:
        assert float(other[cm]["max_abs_dV_mps"]) != float(rows[cm]["max_abs_dV_mps"])
    with pytest.raises(SweepError, match="holds the results of another experiment"):
        run_sweep(nonlinear, fmu_dir, tmp_path / "lpv", progress=False)
    batch = run_sweep(lpv, fmu_dir, tmp_path / "batch", workers=1, engine="batch", progress=False)
    assert batch["validation"]["passed"], batch["validation"]
    lanes = {float(r["delta_CM"]): r for r in read_table(tmp_path / "batch" / "results.csv")}
    for cm, row in rows.items():
        assert lanes[cm]["status"] == "ok"
        for key in ("max_abs_dV_mps", "max_abs_dH_m", "max_abs_dq_degps", "control_effort"):
            assert float(lanes[cm][key]) == pytest.approx(float(row[key]), rel=1e-9), (cm, key)


def test_ctrl_c_leaves_a_readable_table_that_the_next_run_completes(fmu_dir, tmp_path):
    """SIGINT to ``morphsim sweep`` once a row is in: exit 130, every row readable; a rerun
    runs only what is missing."""
    import signal
    import sys

    spec = tmp_path / "spec.toml"
    spec.write_text('name = "interrupted"\ncontrollers = ["hinf"]\n'
                    '[experiment]\nstop_time_s = 4.0\n'
                    '[schedule]\nstart_time_s = 1.0\nduration_s = 2.0\n'
                    '[sampling]\nmethod = "grid"\n'
                    '[axes]\ndelta_CM = { range = [-0.1, 0.1], points = 12 }\n')  # fmt: skip
    out = tmp_path / "out"
    command = [sys.executable, "-m", "morphsim", "sweep", str(spec), "--fmus", str(fmu_dir),
               "--out", str(out), "--workers", "1"]  # fmt: skip

    # As from a terminal: a shell starts a background job (a CI runner's, say) with SIGINT
    # ignored, the child inherits that, and Python then installs no KeyboardInterrupt handler.
    def as_in_a_terminal() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=as_in_a_terminal)  # fmt: skip
    deadline = time.monotonic() + 120
    while len(read_table(out / "results.csv")) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    output = proc.communicate(timeout=60)[0]
    assert proc.returncode == 130, output
    assert "rerun the same command to resume" in output
    kept = read_table(out / "results.csv")
    assert 2 <= len(kept) < 12 and all(r["status"] == "ok" for r in kept)
    done = subprocess.run([*command, "--json"], capture_output=True, text=True, timeout=300)
    summary = json.loads(done.stdout)
    assert summary["skipped"] == len(kept) and summary["ran"] == 12 - len(kept)
    assert len(read_table(out / "results.csv")) == 12


def test_summary_margins_box_margin_worst_cases_and_maps(tmp_path):
    """Synthetic table: runs at (CL, CM) = (0.05, 0.3) and (0.15, 0.0) exceed the bounds, one at
    (-0.3, 0.0) fails; the others hold."""
    from morphsim.sweep.summary import robustness_maps, summarize

    axes = {"delta_CL": {"range": [-0.3, 0.3]}, "delta_CM": {"range": [-0.3, 0.3]}}
    spec = _spec(controllers=["aismc"], sampling={"method": "grid"}, axes=axes)
    table = [
        (0.0, 0.0, "ok", 0.1),
        (0.1, -0.1, "ok", 0.4),
        (0.05, 0.3, "ok", 1.5),
        (0.15, 0.0, "ok", 1.2),
        (-0.3, 0.0, "failed", None),
        (0.2, 0.15, "ok", 0.6),
    ]
    rows = [
        {"id": f"{cl}/{cm}", "controller": "aismc", "delta_CL": str(cl), "delta_CM": str(cm),
         "status": status, "error": "" if dH else "boom", "max_abs_dV_mps": "0.2" if dH else "",
         "max_abs_dH_m": "" if dH is None else str(dH)}
        for cl, cm, status, dH in table
    ]  # fmt: skip
    s = summarize(spec, rows)["aismc"]
    assert (s["runs"], s["failed"], s["held"]) == (6, 1, 3)
    # One-axis margins: CL is cut by the run at |CL| = 0.05 that broke the bounds through CM.
    assert s["margins"]["delta_CL"] == pytest.approx(0.05)
    assert s["margins"]["delta_CM"] == pytest.approx(0.0)  # the failures at CM = 0
    # Box margin: the nearest run that does not hold, in box distance, is (0.15, 0) at 0.5.
    assert s["box_margin"]["fraction"] == pytest.approx(0.5)
    assert s["box_margin"]["bounds"] == pytest.approx({"delta_CL": 0.15, "delta_CM": 0.15})
    assert [w["max_abs_dH_m"] for w in s["worst"]] == [1.5, 1.2, 0.6]
    assert s["worst"][0]["delta_CM"] == 0.3 and s["failures"][0]["error"] == "boom"
    figure = robustness_maps(spec, rows, tmp_path / "maps.png")
    assert figure.is_file() and figure.stat().st_size > 10_000
