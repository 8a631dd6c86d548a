"""The ``morphsim`` command line: its JSON contracts and its one-line errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from morphsim.cli import main

PAPER_A00 = {"A11": -0.0229, "A22": -2.5832, "A32": -24.3367}


def run(*args: str) -> subprocess.CompletedProcess:
    """Run the installed console entry point as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "morphsim.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_trim_json_contract():
    out = run("trim", "--sweep", "0", "--span", "0.8", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    for key in (
        "alpha_deg",
        "theta_deg",
        "elevator_deg",
        "throttle_pct",
        "V_mps",
        "h_m",
        "residual",
    ):
        assert key in data and math.isfinite(data[key])
    assert data["alpha_deg"] == pytest.approx(-0.99, abs=0.1)
    assert data["elevator_deg"] == pytest.approx(2.16, abs=0.3)
    assert data["throttle_pct"] == pytest.approx(16.75, abs=0.5)
    assert data["theta_deg"] == data["alpha_deg"]
    assert data["V_mps"] == 170.15 and data["h_m"] == 9144.0
    assert data["residual"] < 1e-8


def test_trim_text(capsys):
    assert main(["trim", "--sweep", "1", "--span", "0"]) == 0
    text = capsys.readouterr().out
    assert "elevator" in text and "throttle" in text


def test_linearize_json_contract(capsys):
    assert main(["linearize", "--sweep", "0", "--span", "0", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    A, B = data["A"], data["B"]
    assert len(A) == 7 and all(len(row) == 7 for row in A)
    assert len(B) == 7 and all(len(row) == 2 for row in B)
    assert data["state"] == ["dV", "dalpha", "dq", "dtheta", "dh", "int_eV", "int_eh"]
    assert data["input"] == ["elevator", "throttle"]
    assert data["units"]["elevator"] == "rad" and data["units"]["throttle"] == "%"
    for key, value in PAPER_A00.items():
        i, j = int(key[1]) - 1, int(key[2]) - 1
        assert A[i][j] == pytest.approx(value, rel=0.05)
    assert B[0][1] == pytest.approx(0.1425, rel=1e-3)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["trim", "--sweep", "1.5", "--span", "0"], "[0, 1]"),
        (["trim", "--sweep", "-0.1", "--span", "0"], "[0, 1]"),
        (["trim", "--sweep", "0", "--span", "0.9"], "[0, 0.8]"),
        (["trim", "--sweep", "nan", "--span", "0"], "'nan'"),
        (["trim", "--sweep", "0", "--span", "inf"], "'inf'"),
        (["linearize", "--sweep", "abc", "--span", "0", "--json"], "'abc'"),
        (["linearize", "--sweep", "0", "--span", "x1", "--json"], "'x1'"),
        (["trim", "--sweep", "0", "--span", "0", "--V", "-5"], "'-5'"),
        (["envelope", "--n-sweep", "1"], "'1'"),
    ],
)
def test_bad_arguments_give_one_line(args, needle):
    out = run(*args)
    assert out.returncode != 0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert needle in lines[0]
    assert out.stdout == ""


def test_no_trim_is_one_line_error():
    # Near the curve where eq. (17)'s alpha and elevator columns are parallel, trim needs far
    # more elevator and throttle than the actuators have.
    out = run("trim", "--sweep", "0.5", "--span", "0.8", "--json")
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "no trim" in lines[0] and "[0, 100] %" in lines[0]


def test_reproduce_lists_every_published_number(capsys):
    assert main(["reproduce", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    keys = {row["key"] for row in data["comparison"]}
    assert {"table3_a.alpha_deg", "table3_b.throttle_pct", "A12", "B31", "A21"} <= keys
    consistency = data["consistency"]
    # Table 3's (1, 0) column needs a CG ahead of what non-negative masses allow.
    assert (
        consistency["table3_b_first_moment_needed_kgm"]
        < consistency["table3_b_first_moment_min_nonneg_masses_kgm"]
    )


def test_openloop_json(capsys, tmp_path):
    assert main(["openloop", "--json", "--out", str(tmp_path)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["cases"]) == 5
    for case in data["cases"]:
        bound = 0.025 if case["horizon_s"] > 5 and case["sweep_ratio"] == 0 else 0.08
        assert max(case["relative_error"].values()) < bound, case
    assert (tmp_path / "openloop.png").stat().st_size > 10_000


def test_simulate_without_a_design_is_one_line_error(tmp_path):
    out = run("simulate", "--controller", "hinf", "--design", str(tmp_path / "none"))
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "morphsim design" in lines[0]


def test_simulate_rejects_unknown_controller():
    out = run("simulate", "--controller", "pid")
    assert out.returncode == 2
    assert "pid" in out.stderr.strip().splitlines()[-1]


def test_a_reader_that_leaves_early_is_not_an_error():
    """``morphsim reproduce | head -0``: the pipe closed before the first line exits 0, with
    nothing on stderr."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "morphsim", "reproduce"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    proc.stdout.close()  # before the command has written anything: its first write fails
    assert proc.wait(timeout=120) == 0
    assert proc.stderr.read() == b""
