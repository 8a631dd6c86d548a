"""The report's tables of the runs: case 1, case 2, AISMC against H-infinity run by run, the
trim feasibility of the case-2 morphs, and the two plants against the published values
(:mod:`morphsim.paper.published`), with the cell format they share.
"""

from __future__ import annotations

import math
from pathlib import Path

from morphsim.control.registry import AISMC, HINF
from morphsim.paper.published import FITS_WITHIN, PAPER_CASE2, PUBLISHED
from morphsim.reports import table

__all__ = [
    "KEYS",
    "SIGNALS",
    "case1_table",
    "case2_table",
    "cell",
    "completed_metrics",
    "feasibility_table",
    "held_table",
    "held_until",
    "paired_table",
    "plants_table",
    "readings",
]

KEYS = (
    "max_abs_dV_mps",
    "max_abs_dH_m",
    "max_abs_dalpha_deg",
    "max_abs_dq_degps",
    "settling_time_s",
    "saturation_time_s",
    "chattering_index",
)


def cell(v) -> str:
    """A value as a table or sentence shows it: blank for none or NaN, a float to 4 digits."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def case1_table(runs: list[dict], paper_row: bool = True) -> str:
    rows = []
    for r in runs:
        m = r["metrics"] or {}
        rows.append([r["controller"], r["status"], *(cell(m.get(k)) for k in KEYS)])
    if paper_row:
        rows.append([f"paper {AISMC.display_name}", "", "< 0.0004", "< 0.014", "", "", "", "", ""])
    return table(["controller", "status", *KEYS], rows)


def case2_table(runs: list[dict]) -> str:
    rows = []
    for law in sorted({r["controller"] for r in runs}):
        worst = {k: _worst(runs, law, k) for k in KEYS}
        _, done, n = worst[KEYS[0]]
        rows.append([law, f"{done} of {n}", *(cell(worst[k][0]) for k in KEYS)])
        paper = PAPER_CASE2.get(law, {})
        rows.append([f"paper {law}", "", *(cell(paper.get(k)) for k in KEYS)])
    return table(["controller (worst case)", "completed", *KEYS], rows)


def _worst(runs: list[dict], law: str, key: str) -> tuple[float, int, int]:
    """The largest ``key`` over ``law``'s completed runs, their count and the runs'."""
    mine = [r for r in runs if r["controller"] == law]
    ok = [r["metrics"][key] for r in mine if r["status"] == "ok" and r["metrics"]]
    return max(ok, default=math.nan), len(ok), len(mine)


def plants_table(results: dict[str, list[dict]]) -> str:
    """Case 1 and case 2 on the nonlinear plant and on the design's LPV model, side by side:
    each law's worst |dV| and |dH| over its completed runs, and the paper's values."""
    rows = []
    for case in ("case1", "case2"):
        lpv = results.get(f"{case}_lpv")
        if not lpv:
            continue
        for law in dict.fromkeys(r["controller"] for r in results[case]):
            cells = [case, law]
            for runs in (results[case], lpv):
                dV, done, n = _worst(runs, law, "max_abs_dV_mps")
                dH = _worst(runs, law, "max_abs_dH_m")[0]
                cells += [f"{done} of {n}", cell(dV), cell(dH)]
            for key in ("max_abs_dV_mps", "max_abs_dH_m"):
                value = PUBLISHED.get((case, law, key))
                cells.append("" if value is None else ("< " if value[1] else "") + cell(value[0]))
            rows.append(cells)
    heads = ["case", "controller", "nonlinear: completed", "|dV| m/s", "|dH| m",
             "LPV: completed", "|dV| m/s", "|dH| m", "paper |dV| m/s", "paper |dH| m"]  # fmt: skip
    return table(heads, rows)


def _fits(ours: float, value: float, bound: bool) -> bool:
    return ours <= value if bound else 1 / FITS_WITHIN <= ours / value <= FITS_WITHIN


def _on_both_plants(results: dict[str, list[dict]]):
    """The published values whose case ran on both plants: ``(case, law, key, value, bound,
    plants)``, ``plants`` the (label, runs) of the nonlinear and of the LPV plant."""
    for (case, law, key), (value, bound) in PUBLISHED.items():
        if results.get(f"{case}_lpv"):
            plants = (("nonlinear", results[case]), ("LPV", results[f"{case}_lpv"]))
            yield case, law, key, value, bound, plants


def readings(results: dict[str, list[dict]]) -> list[str]:
    """For each published value, which plant's figure fits it (a "<" bound: at or below it; an
    "about": within a factor :data:`FITS_WITHIN`), and how far each is, as a ratio."""
    lines = []
    for case, law, key, value, bound, plants in _on_both_plants(results):
        ours = {plant: _worst(runs, law, key)[0] for plant, runs in plants}
        fitting = [plant for plant, v in ours.items() if _fits(v, value, bound)]
        verdict = f"fits the {' and the '.join(fitting)} plant" if fitting else "fits neither plant"
        ratios = ", ".join(f"{plant} {v / value:.3g}x" for plant, v in ours.items())
        sign = "< " if bound else "about "
        lines.append(f"- {case}, {law}, {key} ({sign}{value:g}): {verdict} ({ratios} the paper's)")
    return lines


#: The column of a run's table whose largest magnitude each published metric is.
SIGNALS = {"max_abs_dV_mps": "dV_mps", "max_abs_dH_m": "dH_m"}


def held_until(runs: list[dict], law: str, key: str, level: float) -> tuple[float, str] | None:
    """The earliest time at which one of ``law``'s completed runs has ``|signal| > level``
    (:data:`SIGNALS` of ``key``, from the run's table), and that run's name: ``(inf, "")``
    when every run stays within ``level``; None when a run's table cannot be read."""
    import numpy as np

    from morphsim.run_tables import RunTable

    first, which = math.inf, ""
    for r in runs:
        if r["controller"] != law or r["status"] != "ok":
            continue
        csv = r.get("csv")
        if not csv or not Path(csv).is_file():
            return None
        t = RunTable(csv)
        over = np.flatnonzero(np.abs(t.column(SIGNALS[key])) > level)
        if over.size and t.times[over[0]] < first:
            first, which = float(t.times[over[0]]), r["name"]
    return first, which


def _held_cell(held: tuple[float, str] | None, crossing_s: float | None) -> str:
    if held is None:
        return "no tables"
    t, run = held
    if math.isinf(t):
        return "the whole run"
    where = "" if crossing_s is None else f", crossing {t - crossing_s:+.2f} s"
    return f"{t:.2f} s ({run}{where})"


def held_table(results: dict[str, list[dict]], crossing_s: float | None = None) -> str:
    """For each published value, how long each plant's runs stay within it: the time the
    first of the law's runs leaves (a "<" bound: the value; an "about": :data:`FITS_WITHIN`
    times it), the run, and that time against the singular-curve crossing ``crossing_s``."""
    rows = []
    for case, law, key, value, bound, plants in _on_both_plants(results):
        level = value if bound else FITS_WITHIN * value
        cells = [case, law, key, ("< " if bound else "about ") + cell(value), cell(level)]
        for _, runs in plants:
            cells.append(_held_cell(held_until(runs, law, key, level), crossing_s))
        rows.append(cells)
    heads = ["case", "controller", "metric", "paper", "level", "nonlinear: within until",
             "LPV: within until"]  # fmt: skip
    return table(heads, rows)


def _onsets(record: dict) -> str:
    """When the run first saturated the elevator and first pitched faster than 50 deg/s."""
    csv = record.get("csv")
    if not csv or not Path(csv).is_file():
        return ""
    import numpy as np

    from morphsim.run_tables import RunTable

    t = RunTable(csv)
    de, q = t.column("controller.elevator_deg"), t.column("aircraft.q_degps")
    sat = np.flatnonzero(np.abs(de) >= 25.0 - 1e-9)
    fast = np.flatnonzero(np.abs(q) > 50.0)
    fmt = [f"{t.times[i[0]]:.2f}" if i.size else "-" for i in (sat, fast)]
    return f"sat {fmt[0]}, q {fmt[1]}"


def feasibility_table(rows: list[dict], case2: list[dict]) -> str:
    status = {(r["controller"], r["variation"]): r for r in case2 if "variation" in r}

    def outcome(law: str, variation: str) -> str:
        r = status.get((law, variation))
        if r is None:
            return ""
        onsets = _onsets(r)
        if r["status"] == "ok":
            return f"ok, dV {r['metrics']['max_abs_dV_mps']:.3g}; {onsets}"
        ended = "departed" if "departed" in (r["error"] or "") else "failed"
        return f"{ended}; {onsets}"

    a, h = AISMC.key, HINF.key
    body = []
    for row in rows:
        span = (
            ""
            if row["infeasible_from_s"] is None
            else f"{row['infeasible_from_s']:.2f}-{row['infeasible_to_s']:.2f}"
        )
        v = row["variation"]
        body.append([v, f"{row['infeasible_time_s']:.2f}", span, outcome(a, v), outcome(h, v)])
    return table(["variation", "s without trim", "window (s)", a, h], body)


def completed_metrics(runs: list[dict]) -> dict[str, dict]:
    """The metrics of the completed runs, by run name."""
    return {r["name"]: r["metrics"] for r in runs if r["status"] == "ok" and r["metrics"]}


def paired_table(case2: list[dict]) -> tuple[str, dict]:
    """AISMC against H-infinity on the variations that both complete; returns the table and
    the worst case of each over those runs."""
    ok = completed_metrics(case2)
    A, H = AISMC.key, HINF.key  # run names are "<law key>-<variation>" (Scenario.runs)
    variations = [r["variation"] for r in case2 if r["controller"] == A]
    both = [v for v in variations if f"{A}-{v}" in ok and f"{H}-{v}" in ok]
    rows, worst = [], {A: {}, H: {}}
    keys = ("max_abs_dV_mps", "max_abs_dH_m", "settling_time_s")
    for v in both:
        a, h = ok[f"{A}-{v}"], ok[f"{H}-{v}"]
        rows.append(
            [
                v,
                *(f"{cell(a[k])} / {cell(h[k])}" for k in keys),
                *(cell(a[k] / h[k]) if h[k] else "" for k in keys[:2]),
            ]
        )
        for law, m in ((A, a), (H, h)):
            for k in keys:
                worst[law][k] = max(worst[law].get(k, 0.0), m[k])
    if both:
        rows.append(
            [
                "worst",
                *(f"{cell(worst[A][k])} / {cell(worst[H][k])}" for k in keys),
                *(cell(worst[A][k] / worst[H][k]) for k in keys[:2]),
            ]
        )
    text = table(
        [
            "variation (both complete)",
            f"dV {A} / {H}",
            f"dH {A} / {H}",
            f"settling {A} / {H}",
            "dV ratio",
            "dH ratio",
        ],
        rows,
    )
    return text, worst
