"""tools/compare_sweeps.py: one spec's samples on two plants, run by run."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from morphsim.sweep.runner import COLUMNS


@pytest.fixture(scope="module")
def tool(load_tool):
    return load_tool("compare_sweeps")


def _sweep(folder: Path, rows: list[tuple]) -> Path:
    folder.mkdir()
    with open(folder / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS, restval="")
        writer.writeheader()
        for sid, law, status, dV, dH in rows:
            writer.writerow({"id": sid, "controller": law, "status": status,
                             "max_abs_dV_mps": dV, "max_abs_dH_m": dH})  # fmt: skip
    return folder


def test_rows_join_on_the_sample_and_verdicts_and_ratios_are_counted(tool, tmp_path, capsys):
    a = _sweep(
        tmp_path / "a",
        [
            ("s1", "aismc", "ok", 0.5, 0.1),
            ("s2", "aismc", "ok", 0.8, 0.2),
            ("s3", "aismc", "failed", "", ""),
            ("s4", "hinf", "ok", 2.0, 0.1),
        ],
    )
    b = _sweep(tmp_path / "b", [("s2", "aismc", "ok", 1.6, 0.2), ("s1", "aismc", "ok", 0.5, 0.3),
                                ("s3", "aismc", "ok", 0.1, 0.1), ("s4", "hinf", "ok", 0.5, 0.1),
                                ("s9", "hinf", "ok", 0.1, 0.1)])  # fmt: skip
    assert tool.main([str(a), str(b)]) == 0
    aismc, hinf = capsys.readouterr().out.splitlines()
    # s3 failed in A: 2 of 3 compared; s2 holds in A (0.8) and not in B (1.6).
    assert aismc.startswith("aismc: 2 of 3 completed in both; hold verdicts agree in 1 of 2;")
    assert "max_abs_dV_mps B/A median 1.5 [1, 2]" in aismc
    assert "max_abs_dH_m B/A median 2 [1, 3]" in aismc
    assert hinf.startswith("hinf: 1 of 1 completed in both; hold verdicts agree in 0 of 1;")
    other = _sweep(tmp_path / "c", [("x1", "aismc", "ok", 0.5, 0.1)])
    assert tool.main([str(a), str(other)]) == 1
    assert "share no sample" in capsys.readouterr().err
