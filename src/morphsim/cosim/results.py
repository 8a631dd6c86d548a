"""A run's results: :class:`RunResult` (what the execution returns) and, on disk, its CSV and
the metadata JSON beside it, each written atomically.

The CSV holds ``time`` then one ``component.variable`` column per recorded output: Real outputs
as ``repr`` of their float (17 significant digits, so a reread is exact), Integer outputs as
integers (an Enumeration as its item's value), Boolean outputs as 0 or 1, then String outputs as
quoted CSV text.
"""

from __future__ import annotations

import functools
import json
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morphsim.records import value_equality
from morphsim.util import atomic_write

__all__ = ["RunResult", "git_revision", "write_results"]


@value_equality
@dataclass
class RunResult:
    """One run: its outcome, what the first :class:`~morphsim.cosim.observers.Recorder`
    recorded and the metadata :func:`write_results` writes. Defined here, below the execution
    that makes it, so that the writers need not import the run loop."""

    status: str  # "ok", "terminated" (an FMU ended the run, FMI 2.0's normal end) or "failed"
    error: str | None
    last_good_time: float
    times: np.ndarray
    columns: list[str]
    values: np.ndarray
    wall_time_s: float
    metadata: dict
    types: list[str] = field(default_factory=list)  # the FMI type of each of columns
    text_columns: list[str] = field(default_factory=list)  # String outputs
    texts: list[list[str]] = field(default_factory=list)  # texts[k][i]: text_columns[i] at k

    def column(self, name: str) -> np.ndarray:
        """The recorded values of output ``name`` (``component.variable``)."""
        return self.values[:, self.columns.index(name)]


@functools.lru_cache(maxsize=1)
def git_revision() -> str | None:
    """The commit of the checkout this package runs from, or None outside a git work tree."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _quoted(text: str) -> str:
    return '"' + text.replace('"', '""') + '"'


def write_results(result: RunResult, out: str | Path) -> tuple[Path, Path]:
    """Write the recorded outputs of ``result`` as CSV to ``out`` and its metadata (with the
    wall time) as JSON to ``out`` with the suffix ``.json``; returns both paths."""
    out = Path(out)
    # Integer and Boolean columns are exact integers in the float array.
    types = result.types or ["Real"] * len(result.columns)
    exact = [t in ("Integer", "Boolean", "Enumeration") for t in types]
    lines = [",".join(["time", *result.columns, *result.text_columns])]
    texts = result.texts or [[] for _ in result.times]
    for t, row, text in zip(result.times, result.values, texts, strict=True):
        pairs = zip(row, exact, strict=True)
        numbers = (str(int(v)) if whole else repr(float(v)) for v, whole in pairs)
        lines.append(",".join([repr(float(t)), *numbers, *map(_quoted, text)]))
    atomic_write(out, "\n".join(lines) + "\n")
    return out, write_metadata(result, out)


def write_metadata(result: RunResult, table: str | Path) -> Path:
    """The metadata of ``result`` (with the wall time) as JSON beside ``table``; returns it."""
    meta = Path(table).with_suffix(".json")
    atomic_write(meta, json.dumps({**result.metadata, "wall_time_s": result.wall_time_s}, indent=2))
    return meta
