"""Per-controller robustness summary of a sweep table, and robustness maps.

A run *holds* when it completes (status ``ok``) with ``max_abs_dV_mps < 1`` and
``max_abs_dH_m < 1`` (:data:`BOUNDS`). A commanded channel is judged relative to its command
instead: its largest step settles, within 10 % overshoot and 1 % steady-state error
(:data:`~morphsim.analysis.metrics.COMMAND_LIMITS`; an altitude step within 20 s), and the
other channel keeps to its bound. For each perturbation axis of the sweep, the margin is the
largest magnitude r such that every sampled run with ``|Delta| <= r`` on that axis holds: just
below the smallest magnitude at which a run does not hold (whatever the other axes were), or the
largest sampled magnitude if every run holds. Margins are therefore conservative and as fine as
the sampling.

With several perturbation axes sampled together a one-axis margin is set by the worst of the
other axes, so the summary also gives the *box margin*: the largest fraction r of each axis's
sampled extent (its largest sampled magnitude) such that every run inside the box
``|Delta_i| < r * extent_i`` holds, i.e. the box distance of the nearest run that does not hold.
"""

from __future__ import annotations

import math
from pathlib import Path

from morphsim.analysis.metrics import command_verdicts
from morphsim.sweep.spec import AXES, SweepSpec

__all__ = ["BOUNDS", "PERTURBATIONS", "holds", "robustness_maps", "summarize"]

BOUNDS = {"max_abs_dV_mps": 1.0, "max_abs_dH_m": 1.0}
PERTURBATIONS = ("delta_CL", "delta_CD", "delta_CM", "delta_Q", "delta_mass")


def _number(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def holds(row: dict) -> bool:
    """Whether a sweep table's row holds (module docstring)."""
    if row["status"] != "ok":
        return False
    commanded = {p for p in ("h", "V") if str(row.get(f"{p}_settled", "")) not in ("", "nan")}
    for key, bound in BOUNDS.items():
        p = "V" if "dV" in key else "h"
        if p not in commanded and not _number(row[key]) < bound:
            return False
    if not commanded:
        return True
    metrics = {k: _flag(v) if k.endswith("_settled") else _number(v)
               for k, v in row.items() if k[:2] in {f"{p}_" for p in commanded}}  # fmt: skip
    return not command_verdicts(metrics)


def _flag(value) -> bool:
    """A table's boolean cell (``True``/``False`` as the CSV writes them)."""
    return value is True or str(value).strip().lower() in ("true", "1", "yes")


def _value(text: str):
    number = _number(text)
    return text if math.isnan(number) else number


def _box_margin(rows: list[dict], axes: list[str]) -> dict | None:
    """``{"fraction", "bounds"}``: the box margin (module docstring) and its bound per axis."""
    extent = {a: max((abs(_number(r[a])) for r in rows), default=0.0) for a in axes}
    axes = [a for a in axes if extent[a] > 0]
    if not axes or not rows:
        return None

    def distance(row: dict) -> float:
        return max(abs(_number(row[a])) / extent[a] for a in axes)

    broken = [distance(r) for r in rows if not holds(r)]
    fraction = min(broken, default=1.0)
    return {
        "fraction": fraction,
        "bounds": {a: fraction * extent[a] for a in axes},
        "bounded_by_failure": bool(broken),
    }


def summarize(spec: SweepSpec, rows: list[dict]) -> dict:
    """``{controller: {"runs", "failed", "held", "margins", "worst"}}`` over the table's rows."""
    axes = [a.name for a in spec.axes if a.name in PERTURBATIONS]
    out = {}
    for law in spec.controllers:
        mine = [r for r in rows if r["controller"] == law]
        margins = {}
        for axis in axes:
            sizes = [abs(_number(r[axis])) for r in mine if r.get(axis) not in (None, "")]
            broken = [abs(_number(r[axis])) for r in mine if not holds(r)]
            margins[axis] = min(broken) if broken else (max(sizes) if sizes else None)
            margins[f"{axis}_bounded_by_failure"] = bool(broken)
        box = _box_margin(mine, axes)
        completed = [r for r in mine if r["status"] == "ok"]
        worst = sorted(completed, key=lambda r: -_number(r["max_abs_dH_m"]))[:3]
        out[law] = {
            "runs": len(mine),
            "failed": sum(r["status"] != "ok" for r in mine),
            "held": sum(holds(r) for r in mine),
            "margins": margins,
            "box_margin": box,
            "worst": [
                {
                    "id": r["id"],
                    **{a.name: _value(r[a.name]) for a in spec.axes},
                    "max_abs_dV_mps": _number(r["max_abs_dV_mps"]),
                    "max_abs_dH_m": _number(r["max_abs_dH_m"]),
                }
                for r in worst
            ],
            "failures": [
                {"id": r["id"], "error": r["error"][:200]} for r in mine if r["status"] != "ok"
            ][:5],
        }
    return out


def robustness_maps(
    spec: SweepSpec, rows: list[dict], path: str | Path, metric: str = "max_abs_dH_m"
) -> Path | None:
    """``metric`` over the first two continuous axes, one panel per controller, side by side;
    runs that did not complete are crosses. None when the sweep has fewer than two such axes."""
    continuous = [a.name for a in spec.axes if a.values is None or not isinstance(a.values[0], str)]
    if len(continuous) < 2:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    x_axis, y_axis = continuous[:2]
    n = len(spec.controllers)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4.0), squeeze=False, sharey=True)
    values = [_number(r[metric]) for r in rows if r["status"] == "ok"]
    finite = [v for v in values if v > 0 and math.isfinite(v)]
    norm = LogNorm(min(finite), max(finite)) if len(finite) > 1 else None
    scatter = None
    for ax, law in zip(axes[0], spec.controllers, strict=True):
        ok = [r for r in rows if r["controller"] == law and r["status"] == "ok"]
        bad = [r for r in rows if r["controller"] == law and r["status"] != "ok"]
        if ok:
            scatter = ax.scatter(
                [_number(r[x_axis]) for r in ok],
                [_number(r[y_axis]) for r in ok],
                c=[max(_number(r[metric]), 1e-12) for r in ok],
                norm=norm,
                cmap="viridis",
                s=28,
            )
        if bad:
            ax.scatter(
                [_number(r[x_axis]) for r in bad],
                [_number(r[y_axis]) for r in bad],
                marker="x",
                color="crimson",
                s=36,
                label="failed",
            )
            ax.legend(loc="upper right", fontsize=8)
        ax.set_title(f"{law}: {len(ok)} completed, {len(bad)} failed")
        ax.set_xlabel(f"{x_axis} ({AXES[x_axis][0]})")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"{y_axis} ({AXES[y_axis][0]})")
    if scatter is not None:
        fig.colorbar(scatter, ax=axes[0].tolist(), label=metric)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
