"""A sweep's resumable results table (``results.csv``): its columns, one row per run, reading
it back (a retried run's newer row wins, a trailing partial line is dropped), appending to it
and repairing an interrupted write."""

from __future__ import annotations

import csv
import io
import math
from contextlib import contextmanager
from pathlib import Path

from morphsim.analysis.metrics import COMMAND_METRIC_KEYS, METRIC_KEYS
from morphsim.sweep.spec import AXES
from morphsim.util import atomic_write

__all__ = ["COLUMNS", "DIAGNOSTICS", "WORKER_ERROR", "read_table"]


#: Per-run values beside the metrics: whether the run ended inside the settling bands, and its
#: final deviations (a steady offset or a loop still moving).
DIAGNOSTICS = ("settled", "final_abs_dV_mps", "final_abs_dH_m")
#: The error of a run lost with its worker (it died, or the task was lost or cancelled).
WORKER_ERROR = "worker: "
COLUMNS = (
    "id",
    "index",
    "controller",
    *AXES,
    "status",
    "error",
    *METRIC_KEYS,
    *DIAGNOSTICS,
    *COMMAND_METRIC_KEYS,
    "wall_time_s",
    "worker",
)


def read_table(path: str | Path) -> list[dict]:
    """The rows of a sweep table; a trailing partial line (an interrupted write) is dropped."""
    path = Path(path)
    if not path.is_file():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = [r for r in csv.DictReader(io.StringIO(text)) if r.get("worker") is not None]
    latest = {r["id"]: r for r in rows}  # a retried run's newer row replaces the older
    return list(latest.values())


def _lost_to_a_worker(row: dict) -> bool:
    """A run whose worker died or whose task was lost: retried when the sweep is resumed."""
    return row["status"] != "ok" and row["error"].startswith(WORKER_ERROR)


def _row(sample: dict, record: dict) -> str:
    metrics = record.get("metrics") or {}
    values = {
        **sample,
        "status": record["status"],
        "error": record.get("error") or "",
        **{k: metrics.get(k, "") for k in (*METRIC_KEYS, *DIAGNOSTICS, *COMMAND_METRIC_KEYS)},
        "wall_time_s": f"{record.get('wall_time_s', math.nan):.3f}",
        "worker": record.get("worker", ""),
    }
    # One physical line per row, so that an interrupted write is a partial last line.
    cells = [" | ".join(str(values.get(c, "")).splitlines()) for c in COLUMNS]
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(cells)
    return buffer.getvalue()


@contextmanager
def _appended(table: Path):
    """The table opened for appending, its header written first if it is new."""
    new_file = not table.is_file() or table.stat().st_size == 0
    with open(table, "a", newline="") as f:
        if new_file:
            f.write(",".join(COLUMNS) + "\n")
        yield f


def _repair(table: Path) -> None:
    """Drop a trailing partial line left by an interrupted write, so appends stay aligned."""
    if not table.is_file():
        return
    data = table.read_bytes()
    if data and not data.endswith(b"\n"):
        atomic_write(table, data[: data.rfind(b"\n") + 1])
