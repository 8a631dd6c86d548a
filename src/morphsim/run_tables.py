"""A run's table on disk: :func:`write_run` writes it (CSV or npz, its metadata JSON beside it)
and :class:`RunTable` reads it back by column.

Below the runner and the analysis that reads its tables (:mod:`morphsim.runner`,
:mod:`morphsim.analysis.run_figures`, :mod:`morphsim.paper`), so that the format is written
and read in one place.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from morphsim.errors import InputError
from morphsim.util import atomic_write

__all__ = ["RESULT_FORMATS", "RunTable", "write_run"]

#: How a run's recorded outputs are written: CSV (one row per macro step, every FMU output,
#: 17 significant digits) or compressed npz (the same numbers, about a quarter of the size).
RESULT_FORMATS = ("csv", "npz")


class RunTable:
    """A run's table (.csv or .npz, as :func:`write_run` writes it) with column access."""

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if path.suffix == ".npz":
            with np.load(path) as z:
                self.columns = [str(c) for c in z["columns"]]
                self.times, self.values = z["time"], z["values"]
            return
        with open(path) as f:
            self.columns = f.readline().strip().split(",")[1:]
        values = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        self.times, self.values = values[:, 0], values[:, 1:]

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.columns.index(name)]


def write_run(result, path: str | Path, fmt: str = "csv") -> Path:
    """Write a run's table (``fmt`` in :data:`RESULT_FORMATS`) and its metadata JSON beside it,
    each atomically; returns the table's path (``path`` with the format's suffix)."""
    # Imported here: the cosim package loads fmpy, which reading a table does not need.
    from morphsim.cosim.results import write_metadata, write_results

    if fmt not in RESULT_FORMATS:
        raise InputError(f"result format {fmt!r} is not one of {', '.join(RESULT_FORMATS)}")
    path = Path(path).with_suffix(f".{fmt}")
    if fmt == "csv":
        return write_results(result, path)[0]
    arrays = {"time": result.times, "values": result.values, "columns": np.array(result.columns)}
    if result.text_columns:  # String outputs: their own arrays beside the numbers
        arrays["text_columns"] = np.array(result.text_columns)
        arrays["texts"] = np.array(result.texts, dtype=str)
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))
    write_metadata(result, path)
    return path
