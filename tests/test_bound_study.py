"""``morphsim bound`` end to end on a short toy morph: the guesses, the replay, the cache, the
arrays, the LPV plant's linear program and its certificate, and the one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from morphsim.bounds import bound_jobs, bound_scenario
from morphsim.cli import main
from morphsim.errors import InputError
from morphsim.optimal.bound import Tolerances
from morphsim.scenario import load_scenario

TOY = """
name = "toy"
[system]
controllers = ["aismc", "hinf"]
{plant}
[system.schedule]
start_time_s = 0.5
duration_s = 1.0
from = [0.2, 0.5]
to = [0.3, 0.45]
[experiment]
stop_time_s = 2.5
step_s = 0.002
[[variations]]
name = "nominal"
[[variations]]
name = "mixed"
aircraft = {{ delta_CL = 0.05, delta_CM = -0.08, delta_mass = 0.02 }}
"""


def _toy(tmp_path, plant: str = "nonlinear"):
    path = tmp_path / f"toy_{plant}.toml"
    path.write_text(TOY.format(plant=f'plant = "{plant}"'))
    return path


def test_a_scenario_is_bounded_once_per_variation_replayed_and_cached(tmp_path):
    scenario = load_scenario(_toy(tmp_path))
    first = bound_scenario(scenario, tmp_path / "out", workers=2)
    runs = {r["name"]: r for r in first["runs"]}
    assert list(runs) == ["nominal", "mixed"]  # one per variation, not per law
    for r in runs.values():
        assert r["converged"] and r["bound"] > 1e-6, r
        assert {"blend (10 ms screen)", "path_trim (10 ms screen)"} <= set(r["guesses"])
        # the optimal inputs, flown in closed loop on the FMU's stepper, reach the bound
        assert 1.0 - 1e-6 <= r["replay_ratio"] <= 1.01
        assert not r["cached"]
        with np.load(tmp_path / "out" / f"{r['name']}.npz") as npz:
            assert set(npz.files) == {"t", "u", "x", "s", "status"}
            assert float(npz["s"]) == r["bound"] and str(npz["status"]) == r["status"]
            worst = max(np.abs(npz["x"][:, 0] - 170.15).max(), np.abs(npz["x"][:, 4] - 9144).max())
            assert worst == pytest.approx(r["bound"], abs=1e-8)
    assert runs["mixed"]["bound"] != runs["nominal"]["bound"]  # the perturbation reaches it
    again = bound_scenario(scenario, tmp_path / "again", workers=1)
    for r in again["runs"]:
        assert r["cached"] and r["bound"] == runs[r["name"]]["bound"]
    assert again["wall_time_s"] < 5.0
    saved = json.loads((tmp_path / "out" / "bounds.json").read_text())
    assert [r["name"] for r in saved["runs"]] == ["nominal", "mixed"]


def test_a_solve_that_fails_is_reported_never_as_a_bound(tmp_path, capsys):
    scenario = load_scenario(_toy(tmp_path))
    summary = bound_scenario(scenario, tmp_path / "out", tolerances=Tolerances(max_iter=3))
    for r in summary["runs"]:
        assert r["converged"] is False and r["bound"] is None
        assert r["status"] == "Maximum_Iterations_Exceeded"
    code = main(["bound", str(_toy(tmp_path)), "--max-iter", "3", "--out", str(tmp_path / "c"),
                 "--json"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 1
    printed = json.loads(captured.out)
    assert [r["bound"] for r in printed["runs"]] == [None, None]
    errors = [line for line in captured.err.splitlines() if "error" in line]
    assert errors == ["morphsim bound: error: 2 runs did not converge: nominal, mixed"]


def test_a_bad_scenario_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(_toy(tmp_path).read_text().replace("stop_time_s = 2.5", "stop_time_s = -1"))
    assert main(["bound", str(bad)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("morphsim bound: error: ")
    assert "stop_time_s" in err[0]
    unreachable = tmp_path / "unreachable.toml"
    text = _toy(tmp_path).read_text().replace('name = "mixed"', 'name = "C-90"')
    unreachable.write_text(text.replace("delta_CL = 0.05", "delta_CL = -0.9"))
    code = main(["bound", str(unreachable), "--out", str(tmp_path / "u")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert any(line.startswith("bound: C-90") and "no level-flight trim" in line for line in err)
    assert err[-1] == "morphsim bound: error: 1 runs did not converge: C-90"


def test_the_lpv_plant_is_a_linear_program_with_a_certificate(tmp_path, fmu_dir):
    scenario = load_scenario(_toy(tmp_path, "lpv"))
    (job,) = [j for j in bound_jobs(scenario, fmu_dir) if j.name == "mixed"]
    from morphsim.aircraft.lpv_plant import LPVStepper
    from morphsim.optimal.lpv_bound import affine_steps

    # the affine maps are the FMU stepper's own steps
    data, sched = job.lpv, job.problem.schedule
    steps = affine_steps(data, sched, 0.0, 0.002, 600)
    rng = np.random.default_rng(1)
    u = np.array(steps.u_base) + rng.normal(0, [0.02, 2.0], (600, 2))
    flown = steps.fly(steps.x_base, u)
    stepper = LPVStepper(data, steps.x_base)
    direct = [stepper.state_values()]
    for k in range(600):
        direct.append(stepper.advance(0.002, u[k, 0], u[k, 1], sched(0.002 * k)))
    np.testing.assert_allclose(flown, np.array(direct), rtol=0, atol=1e-9)
    reachable = {"max_abs_dV_mps": 0.01, "max_abs_dH_m": 0.02, "max_abs_dalpha_deg": 3.0}
    tight = {**reachable, "max_abs_dq_degps": 1e-4}
    summary = bound_scenario(scenario, tmp_path / "out", fmu_dir=fmu_dir,
                             targets={"reachable": reachable, "tight": tight})  # fmt: skip
    for r in summary["runs"]:
        assert r["converged"] and r["status"] == "Solved" and r["plant"] == "lpv"
        # the certificate relaxes the pinned problem: any input at every step, no end state
        assert -1e-8 < r["certificate"] <= r["bound"] * (1 + 1e-6)
        assert 1.0 - 1e-6 <= r["replay_ratio"] <= 1.01
        # a target the pinned solution meets is reachable (< 1); a pitch rate of 1e-4 deg/s
        # through a morph is not (> 1)
        assert 0.0 < r["certificates"]["reachable"] < 1.0 < r["certificates"]["tight"]
    with pytest.raises(InputError, match="target 'bad': metric 'max_abs_dT' is not one of"):
        bound_scenario(scenario, None, fmu_dir=fmu_dir, targets={"bad": {"max_abs_dT": 1.0}})
