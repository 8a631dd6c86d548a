"""tools/compare_results.py: what shows that a change left every metric alone."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def tool(load_tool):
    return load_tool("compare_results")


def _write(folder: Path, runs: list[dict]) -> Path:
    (folder / "case1").mkdir(parents=True)
    (folder / "case1" / "results.json").write_text(json.dumps({"runs": runs}))
    return folder


def _run(name="aismc", dV=0.09007206757209474, status="ok"):
    return {"name": name, "status": status, "error": None, "metrics": {"dV": dV, "x": math.nan}}


def test_identical_outputs_pass(tool, tmp_path, capsys):
    a = _write(tmp_path / "a", [_run()])
    b = _write(tmp_path / "b", [_run()])
    assert tool.main([str(a), str(b), "--cases", "case1"]) == 0
    assert "0 beyond 1e-12" in capsys.readouterr().out


@pytest.mark.parametrize(
    "after, what",
    [
        ([_run(dV=0.09007206757209474 + 1e-10)], "dV"),
        ([_run(status="failed")], "status"),
        ([_run(name="ismc")], "only in"),
    ],
)
def test_a_changed_metric_status_or_run_fails(tool, tmp_path, capsys, after, what):
    a = _write(tmp_path / "a", [_run()])
    b = _write(tmp_path / "b", after)
    assert tool.main([str(a), str(b), "--cases", "case1"]) == 1
    assert what in capsys.readouterr().out


def test_a_tolerance_admits_rounding(tool, tmp_path):
    a = _write(tmp_path / "a", [_run()])
    b = _write(tmp_path / "b", [_run(dV=0.09007206757209474 + 1e-14)])
    assert tool.main([str(a), str(b), "--cases", "case1"]) == 0


def _with_table(folder: Path, rows: list[list[float]]) -> Path:
    _write(folder, [_run()])
    runs = folder / "case1" / "runs"
    runs.mkdir()
    lines = ["time,aircraft.V_mps"] + [",".join(map(repr, r)) for r in rows]
    (runs / "aismc.csv").write_text("\n".join(lines) + "\n")
    return folder


def test_tables_are_compared_column_by_column(tool, tmp_path, capsys):
    a = _with_table(tmp_path / "a", [[0.0, 170.15], [0.002, 170.16]])
    b = _with_table(tmp_path / "b", [[0.0, 170.15], [0.002, 170.16 + 1e-6]])
    same = _with_table(tmp_path / "c", [[0.0, 170.15], [0.002, 170.16 + 1e-12]])
    args = ["--cases", "case1", "--tables", "1e-9"]
    assert tool.main([str(a), str(same), *args]) == 0
    assert tool.main([str(a), str(b), *args]) == 1
    assert "aircraft.V_mps differs by" in capsys.readouterr().out
