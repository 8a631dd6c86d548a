"""What a newcomer meets first: progress lines, the report's verdicts, help text, result files."""

from __future__ import annotations

import io
import json
import re

import numpy as np
import pytest

import morphsim
from morphsim import paper
from morphsim.cli import build_parser, main
from morphsim.cosim.execution import RunResult
from morphsim.progress import Reporter
from morphsim.run_tables import RunTable, write_run
from morphsim.runner import DEVIATION_COLUMNS, with_deviations


# Progress ----------------------------------------------------------------------------------------
class _Stream(io.StringIO):
    def __init__(self, tty: bool) -> None:
        super().__init__()
        self._tty = tty

    def isatty(self) -> bool:
        return self._tty


def test_progress_writes_plain_timestamped_lines_when_not_a_terminal():
    stream = _Stream(tty=False)
    say = Reporter("paper", stream=stream, every_s=3600.0)
    with say.stage("case2: 34 runs"):
        for done in range(35):
            say("case2: runs", done, 34)
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue() and "\033" not in stream.getvalue()
    assert all(re.match(r"\d\d:\d\d:\d\d paper: ", line) for line in lines)
    # start, first count, last count, end: rate-limited in between
    assert [line[9:] for line in lines] == [
        "paper: case2: 34 runs ...",
        "paper: case2: runs: 0/34, 0 s",
        "paper: case2: runs: 34/34, 0 s",
        lines[-1][9:],
    ]
    assert re.fullmatch(r"paper: case2: 34 runs: done in \d+\.\d s", lines[-1][9:])


def test_progress_in_a_terminal_rewrites_one_labelled_line_with_an_eta(monkeypatch):
    clock = iter([0.0, 10.0, 20.0, 40.0])
    monkeypatch.setattr("morphsim.progress.time.perf_counter", lambda: next(clock))
    stream = _Stream(tty=True)
    say = Reporter("run", stream=stream)
    for done in (0, 1, 2, 4):
        say("case1: runs", done, 4)
    text = stream.getvalue()
    frames = text.split("\r")[1:]
    assert len(frames) == 4 and text.endswith("\n")
    assert all(f.startswith("run: case1: runs: [") for f in frames)
    assert "1/4, 10 s, ETA 30 s" in frames[1] and "2/4, 20 s, ETA 20 s" in frames[2]
    assert "ETA" not in frames[3]


def test_a_failed_stage_says_so_and_the_error_goes_on():
    stream = _Stream(tty=False)
    say = Reporter("paper", stream=stream)
    with pytest.raises(RuntimeError), say.stage("FMUs"):
        raise RuntimeError("boom")
    assert "paper: FMUs: failed after" in stream.getvalue()


def test_a_closed_log_does_not_stop_the_work():
    stream = _Stream(tty=False)
    stream.close()
    say = Reporter("paper", stream=stream)
    say.log("still running")  # no exception
    assert say.quiet


# Report verdicts ---------------------------------------------------------------------------------
def _metrics(dV, dH, settled=True, settling=0.0):
    return {"max_abs_dV_mps": dV, "max_abs_dH_m": dH, "settled": settled,
            "settling_time_s": settling}  # fmt: skip


def _run(law, variation, dV, dH, **kw):
    return {"name": f"{law}-{variation}", "controller": law, "variation": variation,
            "status": "ok", "error": None, "metrics": _metrics(dV, dH, **kw)}  # fmt: skip


def test_verdicts_judge_each_claim_against_its_target():
    case1 = [_run("aismc", "nominal", 0.09, 0.023), _run("ismc", "nominal", 0.0903, 0.027),
             _run("smc", "nominal", 1.5, 0.11), _run("hinf", "nominal", 0.11, 0.032)]  # fmt: skip
    case2 = [_run("aismc", "C-50", 9.9, 6.8, settled=False, settling=20.0),
             _run("hinf", "C-50", 11.4, 7.7, settled=False, settling=20.0),
             _run("aismc", "Q+15", 0.3, 0.2, settling=1.0),
             _run("hinf", "Q+15", 0.4, 0.3, settling=2.0)]  # fmt: skip
    design = {"design_grid": [41, 33], "design_points_above_target": [[0.6, 0.4, 23.0]] * 75,
              "gamma_verified": 1618.5,
              "verification": {"band": {"gamma_max_outside_band": 33.6,
                                        "sweep_ratio_range": [0.45, 0.74]}}}  # fmt: skip
    judged = {v.claim: v for v in paper.verdicts({"case1": case1, "case2": case2}, design)}
    gamma = next(v for k, v in judged.items() if k.startswith("L2 gain"))
    assert gamma.passed is False and "1278 of 1353" in gamma.measured and "10" in gamma.target
    assert judged["Case 1: AISMC's adaptation acts at the paper's 2 ms"].passed is True
    assert judged["Case 1: AISMC's deviations as small as the paper's"].passed is False
    assert judged["Case 2: every run flies the perturbed morph"].passed is True
    assert judged["Case 2: every run settles after the morph"].passed is False
    dv = judged["Case 2: AISMC's worst dV below H-infinity's"]
    assert dv.passed is True and "0.05" in dv.target and "9.9 / 11.4" in dv.measured
    settling = judged["Case 2: AISMC's worst settling time below H-infinity's"]
    assert settling.passed is False and "neither settles" in settling.why
    assert all(v.why for v in judged.values())
    text = paper.verdict_table(list(judged.values()))
    assert "**fail**" in text and "| pass |" in text
    # a '|' inside a cell must not split it
    rows = [line for line in text.splitlines()[2:]]
    assert all(len(re.split(r"(?<!\\)\|", row)) == 7 for row in rows)


# The command line --------------------------------------------------------------------------------
def test_version(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"morphsim {morphsim.__version__}"
    assert morphsim.__version__ != "0+unknown"


def _options():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        for action in p._actions:
            if action.option_strings and action.dest != "help":
                yield name, action


@pytest.mark.parametrize(
    "command, action",
    list(_options()),
    ids=lambda v: v if isinstance(v, str) else v.option_strings[-1],
)
def test_every_option_has_help_text(command, action):
    assert action.help, f"morphsim {command} {action.option_strings[-1]} has no help text"


# Result tables -----------------------------------------------------------------------------------
def _Result(times, columns, values) -> RunResult:
    """A completed run's result, as the master returns it."""
    return RunResult("ok", None, float(times[-1]), times, columns, values, 0.5, {"status": "ok"})


@pytest.mark.parametrize("fmt", ["csv", "npz"])
def test_run_tables_carry_the_deviations_and_read_back_exactly(tmp_path, fmt):
    t = np.arange(5) * 0.002
    V = 170.15 + np.array([0.0, 0.1, -0.2, 1 / 3, 0.0])
    h = 9144.0 + np.array([0.0, -0.01, 0.02, 0.0, 1e-9])
    result = with_deviations(_Result(t, ["aircraft.V_mps", "aircraft.h_m"],
                                     np.column_stack([V, h])), 170.15, 9144.0)  # fmt: skip
    assert result.columns[-2:] == list(DEVIATION_COLUMNS)
    path = write_run(result, tmp_path / "runs" / "aismc-nominal.csv", fmt)
    assert path.suffix == f".{fmt}" and path.with_suffix(".json").is_file()
    assert json.loads(path.with_suffix(".json").read_text())["wall_time_s"] == 0.5
    back = RunTable(path)
    assert back.columns == result.columns
    np.testing.assert_array_equal(back.times, t)
    np.testing.assert_array_equal(back.column("dV_mps"), V - 170.15)
    np.testing.assert_array_equal(back.column("dH_m"), h - 9144.0)
    assert not list(tmp_path.rglob("*.tmp*"))


def test_an_unknown_result_format_names_the_valid_ones(tmp_path):
    with pytest.raises(ValueError, match="'parquet' is not one of csv, npz"):
        write_run(_Result(np.zeros(1), [], np.zeros((1, 0))), tmp_path / "x", "parquet")


# FMU builds from the command line -----------------------------------------------------------------
def test_fmus_missing_or_out_of_date_are_built_and_said(fmu_dir, design_dir, tmp_path, capsys):
    import shutil

    from morphsim.paper import ROOT, load_build_fmus

    build = load_build_fmus()
    fmus = tmp_path / "fmus"
    shutil.copytree(fmu_dir, fmus)
    assert build.out_of_date(fmus) == ([], design_dir[1].resolve())
    (fmus / "MorphingSchedule.fmu").unlink()
    # A controller whose fingerprint no longer matches (as after an edit of its sources).
    (fmus / ".LFRHinf.fingerprint").write_text("0" * 16)
    scenario = ROOT / "scenarios" / "case1.toml"
    assert main(["export-ssp", str(scenario), "--fmus", str(fmus),
                 "--out", str(tmp_path / "ssp")]) == 0  # fmt: skip
    err = capsys.readouterr().err
    assert "missing or out of date" in err and "MorphingSchedule, LFRHinf" in err
    assert "built MorphingSchedule, LFRHinf" in err
    assert build.out_of_date(fmus)[0] == []
    # Up to date now: nothing is said, nothing is built.
    assert main(["export-ssp", str(scenario), "--fmus", str(fmus),
                 "--out", str(tmp_path / "ssp")]) == 0  # fmt: skip
    assert "FMUs" not in capsys.readouterr().err


def test_build_fmus_command_keeps_what_is_up_to_date(fmu_dir, design_dir, tmp_path, capsys):
    import shutil

    fmus = tmp_path / "fmus"
    shutil.copytree(fmu_dir, fmus)
    assert main(["build-fmus", "--out", str(fmus), "--design", str(design_dir[1]),
                 "--json"]) == 0  # fmt: skip
    records = json.loads(capsys.readouterr().out)["fmus"]
    assert [r["status"] for r in records] == ["up to date"] * 9
