"""The batch engine against the FMU engine: the same samples, the same metrics and errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphsim.analysis.metrics import METRIC_KEYS
from morphsim.sweep.runner import (
    VALIDATION_TOLERANCE,
    _chunks,
    read_table,
    run_sweep,
    same_error,
)
from morphsim.sweep.spec import parse_sweep

METRICS = METRIC_KEYS


def _spec(**changes):
    base = {
        "name": "batch",
        "controllers": ["aismc"],
        "experiment": {"stop_time_s": 8.0},
        "schedule": {"start_time_s": 2.0, "duration_s": 3.0, "from": [0.0, 0.8], "to": [0.6, 0.3]},
        "sampling": {"method": "grid"},
    }
    return parse_sweep({**base, **changes})


def _both(spec, fmu_dir, tmp_path):
    batch = run_sweep(spec, fmu_dir, tmp_path / "batch", workers=1, progress=False,
                      engine="batch")  # fmt: skip
    fmu = run_sweep(spec, fmu_dir, tmp_path / "fmu", workers=1, progress=False)
    rows = {r["id"]: r for r in read_table(tmp_path / "batch" / "results.csv")}
    ref = {r["id"]: r for r in read_table(tmp_path / "fmu" / "results.csv")}
    assert set(rows) == set(ref) == {s.id for s in spec.draw()}
    return batch, fmu, rows, ref


def _agree(row: dict, ref: dict) -> None:
    assert row["status"] == ref["status"]
    assert same_error(row["error"], ref["error"]), (row["error"], ref["error"])
    if ref["status"] != "ok" and not ref["max_abs_dV_mps"]:
        return
    for key in METRICS:
        a, b = float(row[key]), float(ref[key])
        assert abs(a - b) <= VALIDATION_TOLERANCE["rtol"] * abs(b) + VALIDATION_TOLERANCE["atol"]


def test_batch_rows_equal_the_fmu_rows_forward_reverse_and_perturbed(fmu_dir, tmp_path):
    """Three lanes (a perturbed forward morph, a reverse one and the nominal plant) give the
    FMU engine's metrics to round-off, and the sweep validates them itself."""
    spec = _spec(axes={"delta_CM": {"values": [0.0, -0.2]},
                       "direction": {"values": ["forward", "reverse"]}})  # fmt: skip
    batch, _, rows, ref = _both(spec, fmu_dir, tmp_path)
    for sid, row in rows.items():
        assert row["status"] == "ok", row
        _agree(row, ref[sid])
        for key in METRICS:  # round-off, far inside the stated tolerance
            a, b = float(row[key]), float(ref[sid][key])
            assert abs(a - b) <= 1e-9 * max(abs(b), 1e-3), (key, a, b)
    check = batch["validation"]
    assert check["passed"] and check["runs"] == 3 and not check["mismatches"]
    assert batch["engine"] == "batch" and batch["ran"] == 4
    assert max(check["largest_relative_difference"][k] for k in METRICS) < 1e-9


def test_a_failing_lane_fails_alone_with_the_fmu_engines_status_and_error(fmu_dir, tmp_path):
    """SMC on -90 % lift and dynamic pressure: lanes that depart or leave the model's domain
    fail with the FMU engine's status and error, beside a lane that flies."""
    spec = _spec(controllers=["smc"], experiment={"stop_time_s": 40.0},
                 schedule={"start_time_s": 10.0, "duration_s": 10.0, "from": [0.0, 0.8],
                           "to": [1.0, 0.0]},
                 axes={"delta_CL": {"values": [-0.9, 0.0]},
                       "delta_Q": {"values": [-0.9, 0.0]}})  # fmt: skip
    _, _, rows, ref = _both(spec, fmu_dir, tmp_path)
    statuses = sorted(r["status"] for r in ref.values())
    assert "ok" in statuses and "failed" in statuses
    for sid, row in rows.items():
        _agree(row, ref[sid])


def test_validation_flags_a_metric_status_or_error_beyond_the_tolerance(tmp_path):
    """The comparison of batch rows with FMU records: round-off passes; 1e-4 of a metric, a
    status or another error is a mismatch that fails the sweep."""
    from morphsim.sweep.runner import COLUMNS, _compare, _row

    spec = _spec(axes={"delta_CM": {"values": [0.0, -0.1, 0.1]}})
    samples = spec.draw()
    metrics = dict.fromkeys(METRICS, 0.5) | {"final_abs_dV_mps": 1e-13, "final_abs_dH_m": 0.0}
    record = {"status": "ok", "error": None, "metrics": metrics, "worker": 1, "wall_time_s": 1.0}
    table = tmp_path / "results.csv"
    table.write_text(",".join(COLUMNS) + "\n" + "".join(_row(s.to_dict(), record)
                                                         for s in samples))  # fmt: skip
    same = [{**record, "metrics": {k: v * (1 + 1e-12) for k, v in metrics.items()}}] * 3
    assert _compare(samples, same, table)["passed"]
    off = [dict(same[0]), {**record, "metrics": {**metrics, "max_abs_dH_m": 0.5 * (1 + 1e-4)}},
           {**record, "status": "failed", "error": "departed"}]  # fmt: skip
    check = _compare(samples, off, table)
    assert not check["passed"] and len(check["mismatches"]) == 2
    assert "max_abs_dH_m" in check["mismatches"][0] and "FMUs failed" in check["mismatches"][1]
    assert check["largest_difference"]["max_abs_dH_m"] == pytest.approx(5e-5)
    assert check["beyond"] == [samples[1].id]
    # The same 5e-5 on a run that its own FMU run moves by 4e-5 for one of the two nudges of
    # the start is that run's conditioning; a run the nudges do not move, or a status, stays a
    # mismatch.
    moved = {**record, "metrics": {**metrics, "max_abs_dH_m": 0.5 * (1 + 2e-5)}}
    check = _compare(samples, off, table, {samples[1].id: [off[1], moved]})
    assert len(check["mismatches"]) == 1 and "FMUs failed" in check["mismatches"][0]
    (line,) = check["ill_conditioned"]
    assert line.startswith(f"{samples[1].id}: max_abs_dH_m batch 0.5, FMUs 0.50005")
    assert "moves 4e-05 for a +-1e-12 m/s nudge of its start" in line
    still = _compare(samples, off, table, {samples[1].id: [off[1], off[1]]})  # nothing moved
    assert len(still["mismatches"]) == 2 and not still["ill_conditioned"]
    failed = {**record, "status": "failed", "error": "departed"}  # a nudge that ends otherwise
    assert len(_compare(samples, off, table, {samples[1].id: [moved, failed]})["mismatches"]) == 2


def test_chunks_keep_one_controller_and_gain_set_and_feed_every_worker():
    axes = {"mu": {"values": [1.0, 2.5]}, "delta_Q": {"values": [0.0, 0.1, 0.2]}}
    spec = _spec(controllers=["aismc", "ismc"], axes=axes)
    samples = spec.draw()
    chunks = _chunks(spec, samples, workers=2)
    for chunk in chunks:
        assert len({s.controller for s in chunk}) == 1
        assert len({spec.run_parameters(s)["controller"].get("mu") for s in chunk}) == 1
    assert sorted(s.id for c in chunks for s in c) == sorted(s.id for s in samples)
    assert max(len(c) for c in chunks) <= math.ceil(len(samples) / 2)


def test_fmu_loop_matches_the_in_process_loop_through_the_sample_clock(fmu_dir, design_dir,
                                                                        params):  # fmt: skip
    """17 s of case 1 through our master: the controller FMU samples at every step (its
    instants counted, not summed: a sum skipped the sample at step 7985, t = 15.97 s)."""
    from morphsim.control.closed_loop import run_closed_loop
    from morphsim.control.data import ControllerData
    from morphsim.control.registry import make_law
    from morphsim.control.schedule import MorphingSchedule
    from morphsim.cosim.execution import run
    from morphsim.scenario import export_ssp, load_scenario

    case1 = load_scenario("scenarios/case1.toml")
    ssp = {r.controller: p for r, p in export_ssp(case1, fmu_dir, tmp_path_of(fmu_dir))}
    result = run(ssp["aismc"], stop_time=17.0, step=0.002)
    data = ControllerData.from_controller_artefact(design_dir[1])
    ref = run_closed_loop(params, make_law("aismc", data), MorphingSchedule(), 17.0, 0.002,
                          data=data)  # fmt: skip
    V = result.column("aircraft.V_mps")
    assert V.shape == ref.states[:, 0].shape
    assert np.abs(V - ref.states[:, 0]).max() < 1e-9


def tmp_path_of(fmu_dir):
    path = fmu_dir.parent / "batch-ssp"
    path.mkdir(exist_ok=True)
    return path


@pytest.mark.parametrize("bad", [{"sample_period_s": 0.004}])
def test_the_batch_engine_names_what_it_cannot_run(design_dir, bad):
    from morphsim.control.data import ControllerData
    from morphsim.sweep import batch

    data = ControllerData.from_controller_artefact(design_dir[1])
    spec = _spec()
    sample = spec.draw()[0]
    params = spec.run_parameters(sample)
    params["controller"].update(bad)
    with pytest.raises(ValueError, match=r"sample_period_s = 0\.004 s must equal the step"):
        batch.run_chunk("aismc", [sample.to_dict()], [params], data, 8.0, 0.002)


def test_errors_are_the_same_up_to_the_round_off_of_their_numbers():
    a = "at t = 35.36 s: the step gave the state [ 7.6e+02 -6.1e+02]: h = -610.0199310550902 m"
    b = "at t = 35.36 s: the step gave the state [ 7.6e+02 -6.1e+02]: h = -610.0199310551094 m"
    assert same_error(a, b) and same_error("", "")
    assert not same_error(a, b.replace("35.36", "35.38"))
    assert not same_error(a, b.replace("the step", "a step"))
    assert not same_error(
        "departed: max_abs_dV_mps = 281 > 50", "departed: max_abs_dV_mps = 282 > 50"
    )


def test_lanes_of_one_morph_share_its_trims_and_keep_their_metrics(design_dir, monkeypatch):
    """The trims along a recorded morph are interpolated once for the lanes that fly it, and
    each lane's metrics are those measure() gives it alone."""
    from morphsim.control.data import ControllerData
    from morphsim.runner import measure
    from morphsim.sweep import batch

    data = ControllerData.from_controller_artefact(design_dir[1])
    spec = _spec(axes={"delta_CM": {"values": [0.0, -0.1, 0.1]},
                       "direction": {"values": ["forward", "reverse"]}})  # fmt: skip
    samples = spec.draw()
    calls, tables = [], []
    trims = type(data).trims
    monkeypatch.setattr(type(data), "trims", lambda self, *a: calls.append(1) or trims(self, *a))
    real = batch.measure
    monkeypatch.setattr(batch, "measure", lambda t, *a, **k: tables.append(t) or real(t, *a, **k))
    out = batch.run_chunk("aismc", [s.to_dict() for s in samples],
                          [spec.run_parameters(s) for s in samples], data, 8.0, 0.002)  # fmt: skip
    assert len(samples) == 6 and len(calls) == 2  # two morphs: forward and reverse
    for rec, table, sample in zip(out, tables, samples, strict=True):
        alone = measure(table, batch.Run(sample.id, "aismc", sample.id,
                                         spec.run_parameters(sample)), data)  # fmt: skip
        assert rec["metrics"] == alone


def test_lpv_lanes_give_the_lpv_fmu_rows_and_fail_as_it_does(fmu_dir, tmp_path):
    """On the LPV plant: forward and reverse morphs, nominal and perturbed (Delta A, Delta B and
    the forcing of eq. (72) on each lane), give the LPV FMU's metrics to round-off; SMC on a
    -90 % lift and dynamic pressure fails as the FMU engine does, beside lanes that fly."""
    spec = _spec(plant="lpv", axes={"delta_CM": {"values": [0.0, -0.2]},
                                    "direction": {"values": ["forward", "reverse"]}})  # fmt: skip
    batch, _, rows, ref = _both(spec, fmu_dir, tmp_path / "fly")
    for sid, row in rows.items():
        assert row["status"] == "ok", row
        for key in METRICS:
            a, b = float(row[key]), float(ref[sid][key])
            assert abs(a - b) <= 1e-9 * max(abs(b), 1e-3), (key, a, b)
    assert batch["validation"]["passed"] and batch["plant"] == "lpv"
    hard = _spec(plant="lpv", controllers=["smc"], experiment={"stop_time_s": 40.0},
                 schedule={"start_time_s": 10.0, "duration_s": 10.0, "from": [0.0, 0.8],
                           "to": [1.0, 0.0]},
                 axes={"delta_CL": {"values": [-0.9, 0.0]},
                       "delta_Q": {"values": [-0.9, 0.0]}})  # fmt: skip
    _, _, rows, ref = _both(hard, fmu_dir, tmp_path / "fail")
    statuses = sorted(r["status"] for r in ref.values())
    assert "ok" in statuses and "failed" in statuses
    for sid, row in rows.items():
        _agree(row, ref[sid])
