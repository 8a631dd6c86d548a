"""Bad input files through the real command line: one line on stderr that names the file and
what is wrong with it, a non-zero exit, never a traceback and never a run on silent defaults.
And an exported SSP carries the scenario's step, so ``morphsim cosim`` reruns it exactly."""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from morphsim.cli import main
from morphsim.runner import measure_csv, run_scenario
from morphsim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]

# One controller, a 0.6 s morph, 1 s in all: cheap to run, still a morph.
SHORT = """
name = "short"
[system]
controllers = ["aismc"]
[system.schedule]
start_time_s = 0.2
duration_s = 0.6
from = [0.0, 0.8]
to = [0.1, 0.75]
[experiment]
stop_time_s = 1.0
step_s = 0.002
"""


def _one_line_error(capsys, argv: list[str], *needles: str) -> str:
    """Run the command line; it must fail with one stderr line holding every needle."""
    code = main(argv)
    err = capsys.readouterr().err
    assert code != 0
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"morphsim {argv[0]}: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        (SHORT.replace("stop_time_s", "stop_tme_s"),
         ["[experiment]", "['stop_tme_s']", "'stop_time_s'", "valid keys"]),
        (SHORT.replace("[experiment]", "[experimnt]"),
         ["the top level", "['experimnt']", "'experiment'", "valid keys"]),
        (SHORT + '[[variation]]\nname = "a"\n', ["the top level", "['variation']", "'variations'"]),
        (SHORT.replace('name = "short"', 'nme = "short"'), ["the top level", "['nme']", "'name'"]),
        (SHORT.replace("[system.schedule]", "[system.schedul]"),
         ["[system]", "['schedul']", "'schedule'"]),
        (SHORT + '[[variations]]\nname = "a"\nairplane = { delta_CL = 0.1 }\n',
         ["variations[0]", "['airplane']", "'aircraft'"]),
        (SHORT.replace("stop_time_s = 1.0", "stop_time_s = 0.5"),
         ["experiment.stop_time_s = 0.5 s ends before the morph does", "0.2 s", "0.6 s", "0.8 s"]),
        ("[experiment]\nstop_time_s = 5.0\n",  # the default morph: 10 s from t = 10 s
         ["experiment.stop_time_s = 5 s ends before the morph does", "= 20 s"]),
    ],
    ids=["stop_tme_s", "experimnt", "variation", "nme", "schedul", "airplane", "stop-0.5",
         "stop-5-default-morph"],
)  # fmt: skip
def test_scenario_typos_are_refused_at_load(tmp_path, capsys, text, needles):
    path = tmp_path / "typo.toml"
    path.write_text(text)
    out = tmp_path / "ssp"
    _one_line_error(capsys, ["export-ssp", str(path), "--fmus", str(tmp_path / "no-fmus"),
                             "--out", str(out)], str(path), *needles)  # fmt: skip
    assert not out.exists()


@pytest.mark.parametrize(
    ("table", "needles"),
    [
        ("[system.aircraft]\nmax_substep = 0.002\n",
         ["system.aircraft.max_substep is not a parameter of MorphingAircraft", "max_substep_s"]),
        ('[[variations]]\nname = "a"\ncontroller = { muu = 1.0 }\n',
         ["variations[0] (a).controller.muu is not a parameter of AISMC", "sample_period_s"]),
    ],
    ids=["aircraft", "variation-controller"],
)  # fmt: skip
def test_an_fmu_parameter_typo_fails_once_before_any_run(fmu_dir, tmp_path, capsys, table,
                                                         needles):  # fmt: skip
    path = tmp_path / "typo.toml"
    path.write_text(SHORT + table)
    out = tmp_path / "out"
    line = _one_line_error(capsys, ["run", str(path), "--fmus", str(fmu_dir), "--out", str(out)],
                           str(path), *needles)  # fmt: skip
    assert "its parameters: " in line
    assert not (out / "runs").exists() and not (out / "results.json").exists()


@pytest.fixture(scope="module")
def scenario_run(fmu_dir, tmp_path_factory):
    """SHORT run as a scenario (``run_scenario``): its folder and its one record."""
    work = tmp_path_factory.mktemp("short")
    path = work / "short.toml"
    path.write_text(SHORT)
    scenario = load_scenario(path)
    records = run_scenario(scenario, fmu_dir, work / "out", workers=1, figures=False)
    assert [r["status"] for r in records] == ["ok"]
    return scenario, work / "out", records[0]


def _rewrite(ssp: Path, dest: Path, member: str, change) -> Path:
    """A copy of the archive ``ssp`` with ``member``'s bytes replaced by ``change(bytes)``."""
    with zipfile.ZipFile(ssp) as a, zipfile.ZipFile(dest, "w") as b:
        for info in a.infolist():
            data = a.read(info.filename)
            b.writestr(info, change(data) if info.filename == member else data)
    return dest


def _without_model_description(fmu: bytes) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(fmu)) as a, zipfile.ZipFile(buffer, "w") as b:
        for info in a.infolist():
            if info.filename != "modelDescription.xml":
                b.writestr(info, a.read(info.filename))
    return buffer.getvalue()


def _half(data: bytes) -> bytes:
    return data[: len(data) // 2]


def _truncated(ssp: Path, dest: Path) -> Path:
    dest.write_bytes(_half(ssp.read_bytes()))
    return dest


#: case -> (how to spoil a good archive into dest, what the error line must say)
BAD_SYSTEMS = {
    "truncated-ssp": (_truncated, ["is not an SSP archive: not a readable zip file"]),
    "truncated-fmu-in-ssp": (lambda ssp, d: _rewrite(ssp, d, "resources/AISMC.fmu", _half),
                             ["component 'controller'", "resources/AISMC.fmu is not an FMU"]),
    "fmu-without-model-description": (
        lambda ssp, d: _rewrite(ssp, d, "resources/AISMC.fmu", _without_model_description),
        ["component 'controller'", "resources/AISMC.fmu is not an FMU",
         "no modelDescription.xml"]),
    "truncated-ssd": (lambda ssp, d: _rewrite(ssp, d, "SystemStructure.ssd", _half),
                      ["SystemStructure.ssd is not well-formed XML"]),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_SYSTEMS))
def test_a_bad_ssp_is_one_line_naming_it(scenario_run, tmp_path, capsys, case):
    make, needles = BAD_SYSTEMS[case]
    good = scenario_run[1] / "ssp" / "short-aismc-nominal.ssp"
    bad = make(good, tmp_path / f"{case}.ssp")
    _one_line_error(capsys, ["cosim", str(bad), "--out", str(tmp_path / "r.csv")], str(bad),
                    *needles)  # fmt: skip
    assert not (tmp_path / "r.csv").exists()


def test_an_fmu_given_for_an_ssp_is_one_line_naming_it(fmu_dir, tmp_path):
    """Through ``python -m morphsim``, as a user runs it (the process-exit path too)."""
    fmu = shutil.copy(fmu_dir / "AISMC.fmu", tmp_path / "AISMC.fmu")
    done = subprocess.run([sys.executable, "-m", "morphsim", "cosim", str(fmu), "--out",
                           str(tmp_path / "r.csv")], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode != 0 and "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert str(fmu) in lines[0] and "is an FMU, not an SSP archive" in lines[0]


@pytest.mark.parametrize(
    ("name", "content", "needle"),
    [  # content None: the repository's own file; "": no such file
        ("README.md", None, "is not JSON: Expecting value: line 1 column 1"),
        ("missing.json", "", "does not exist"),
        ("list.json", "[1, 2]", "holds a JSON list, not a parameter object"),
        ("binary.json", b"\xff\xfe\x00", "not UTF-8 text"),
        ("old.json", '{"format_version": 0}', "format_version = 0; the supported format is 1"),
        ("typo.json", '{"format_version": 1, "mass_totl_kg": 900}', "mass_totl_kg"),
    ],
)
def test_a_bad_parameter_file_is_one_line_naming_it(tmp_path, capsys, name, content, needle):
    if content is None:
        path = ROOT / name
    else:
        path = tmp_path / name
        if content:
            path.write_bytes(content if isinstance(content, bytes) else content.encode())
    _one_line_error(capsys, ["trim", "--sweep", "0", "--span", "0", "--params", str(path)],
                    f"parameter file {path}", needle)  # fmt: skip


@pytest.mark.parametrize("args", [["reproduce"], ["reproduce", "--json"]])
def test_a_reader_that_leaves_early_is_no_error(args):
    """``morphsim reproduce | head -1``: the pipe's reader is gone before the first write."""
    read, write = os.pipe()
    os.close(read)
    try:
        done = subprocess.run([sys.executable, "-m", "morphsim", *args], stdout=write,
                              stderr=subprocess.PIPE, text=True, timeout=120)  # fmt: skip
    finally:
        os.close(write)
    assert done.stderr == "" and done.returncode == 0


def test_an_exported_ssp_reruns_the_scenario_run_exactly(scenario_run, fmu_dir, tmp_path, capsys):
    """``morphsim export-ssp``, then ``morphsim cosim`` without ``--step``: the scenario's step
    (2 ms, not the master's 1 ms default) comes from the SSD, and every output is the same."""
    from fmpy.ssp.ssd import read_ssd

    scenario, _, record = scenario_run
    assert main(["export-ssp", str(scenario.source), "--fmus", str(fmu_dir), "--out",
                 str(tmp_path / "ssp")]) == 0  # fmt: skip
    ssp = tmp_path / "ssp" / "short-aismc-nominal.ssp"
    read_ssd(str(ssp), validate=True)  # the annotation keeps it valid SSP 1.0
    with zipfile.ZipFile(ssp) as z:
        assert 'baseStepSize="0.002"' in z.read("SystemStructure.ssd").decode()
    capsys.readouterr()
    csv = tmp_path / "again.csv"
    assert main(["cosim", str(ssp), "--out", str(csv), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "ok" and summary["step"] == 0.002
    # The run's table appends the runner's deviation columns; every master column is the same,
    # to the last digit of the text.
    ours = [line.split(",") for line in csv.read_text().splitlines()]
    theirs = [line.split(",") for line in Path(record["csv"]).read_text().splitlines()]
    keep = [theirs[0].index(name) for name in ours[0]]
    assert len(ours) == len(theirs) == 1 + 501  # the header, t = 0 .. 1 s at 2 ms
    assert ours == [[row[i] for i in keep] for row in theirs]
    assert json.loads(csv.with_suffix(".json").read_text())["step"] == 0.002
    metrics = measure_csv(csv, scenario.runs()[0], fmu_dir / "AISMC.fmu")
    assert metrics == record["metrics"]
    # An explicit --step still wins over the SSD's.
    assert main(["cosim", str(ssp), "--out", str(csv), "--step", "0.001", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["step"] == 0.001
