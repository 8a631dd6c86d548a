"""The results on disk: a run's CSV and the metadata JSON beside it, each written atomically.

The CSV holds ``time`` then one ``component.variable`` column per recorded output: Real outputs
as ``repr`` of their float (17 significant digits, so a reread is exact), Integer outputs as
integers (an Enumeration as its item's value), Boolean outputs as 0 or 1, then String outputs as
quoted CSV text.
"""

from __future__ import annotations

import functools
import json
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING

from morphsim.util import atomic_write

if TYPE_CHECKING:
    from morphsim.cosim.execution import RunResult

__all__ = ["git_revision", "write_results"]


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
