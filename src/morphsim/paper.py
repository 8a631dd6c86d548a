"""The main job: design (cached), FMUs, the paper's case 1 and case 2, and a Markdown report
with the figures, our metrics beside the paper's published values (Section V, eqs. 73-75).
"""

from __future__ import annotations

import importlib.util
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

from morphsim.control.registry import AISMC, HINF, ISMC, LAWS
from morphsim.reports import table
from morphsim.util import atomic_write

__all__ = [
    "KEYS",
    "PAPER_CASE1_AISMC",
    "PAPER_CASE2",
    "PAPER_RATIOS",
    "ROOT",
    "SETTLED",
    "Verdict",
    "case1_table",
    "case2_table",
    "feasibility_table",
    "held_table",
    "held_until",
    "load_build_fmus",
    "mechanism",
    "paired_table",
    "run_paper",
    "sampling_note",
    "trim_feasibility",
    "verdict_table",
    "verdicts",
    "write_report",
]

ROOT = Path(__file__).resolve().parents[2]
#: The paper's published values (Section V; notes.md).
PAPER_CASE1_AISMC = {"max_abs_dV_mps": 0.0004, "max_abs_dH_m": 0.014}
PAPER_CASE2 = {
    AISMC.key: {
        "max_abs_dV_mps": 0.01,
        "max_abs_dH_m": 0.02,
        "max_abs_dalpha_deg": 3.0,
        "max_abs_dq_degps": 0.13,
        "settling_time_s": 1.2,
    },
    HINF.key: {
        "max_abs_dV_mps": 0.20,
        "max_abs_dH_m": 0.15,
        "max_abs_dalpha_deg": 4.5,
        "max_abs_dq_degps": 0.13,
        "settling_time_s": 3.8,
    },
}
KEYS = (
    "max_abs_dV_mps",
    "max_abs_dH_m",
    "max_abs_dalpha_deg",
    "max_abs_dq_degps",
    "settling_time_s",
    "saturation_time_s",
    "chattering_index",
)


def load_build_fmus():
    """The repository's ``build_fmus.py`` as a module (it lives beside the package, not in it)."""
    import sys

    if "build_fmus" in sys.modules:
        return sys.modules["build_fmus"]
    script = ROOT / "build_fmus.py"
    if not script.is_file():
        raise FileNotFoundError(
            f"{script} not found: building FMUs needs a source checkout (pip install -e .)"
        )
    spec = importlib.util.spec_from_file_location("build_fmus", script)
    module = importlib.util.module_from_spec(spec)
    sys.modules["build_fmus"] = module  # before executing it, as an import would (dataclasses)
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules["build_fmus"]
        raise
    return module


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def case1_table(runs: list[dict], paper_row: bool = True) -> str:
    rows = []
    for r in runs:
        m = r["metrics"] or {}
        rows.append([r["controller"], r["status"], *(_fmt(m.get(k)) for k in KEYS)])
    if paper_row:
        rows.append([f"paper {AISMC.display_name}", "", "< 0.0004", "< 0.014", "", "", "", "", ""])
    return table(["controller", "status", *KEYS], rows)


def case2_table(runs: list[dict]) -> str:
    rows = []
    for law in sorted({r["controller"] for r in runs}):
        worst = {k: _worst(runs, law, k) for k in KEYS}
        _, done, n = worst[KEYS[0]]
        rows.append([law, f"{done} of {n}", *(_fmt(worst[k][0]) for k in KEYS)])
        paper = PAPER_CASE2.get(law, {})
        rows.append([f"paper {law}", "", *(_fmt(paper.get(k)) for k in KEYS)])
    return table(["controller (worst case)", "completed", *KEYS], rows)


#: The published values the two plants are set against: (case, law, metric) -> (value, bound);
#: ``bound`` marks the paper's "<" (case 1), else the value is its "about".
PUBLISHED = {
    ("case1", AISMC.key, "max_abs_dV_mps"): (0.0004, True),
    ("case1", AISMC.key, "max_abs_dH_m"): (0.014, True),
    **{("case2", law, key): (PAPER_CASE2[law][key], False)
       for law in (AISMC.key, HINF.key) for key in ("max_abs_dV_mps", "max_abs_dH_m")},
}  # fmt: skip
#: Within this factor of a published "about" value, a plant's figure is said to fit it.
FITS_WITHIN = 2.0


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
                cells += [f"{done} of {n}", _fmt(dV), _fmt(dH)]
            for key in ("max_abs_dV_mps", "max_abs_dH_m"):
                value = PUBLISHED.get((case, law, key))
                cells.append("" if value is None else ("< " if value[1] else "") + _fmt(value[0]))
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

    from morphsim.runner import _Table

    first, which = math.inf, ""
    for r in runs:
        if r["controller"] != law or r["status"] != "ok":
            continue
        csv = r.get("csv")
        if not csv or not Path(csv).is_file():
            return None
        t = _Table(csv)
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
        cells = [case, law, key, ("< " if bound else "about ") + _fmt(value), _fmt(level)]
        for _, runs in plants:
            cells.append(_held_cell(held_until(runs, law, key, level), crossing_s))
        rows.append(cells)
    heads = ["case", "controller", "metric", "paper", "level", "nonlinear: within until",
             "LPV: within until"]  # fmt: skip
    return table(heads, rows)


def trim_feasibility(scenario, params=None) -> list[dict]:
    """Per variation of ``scenario``: how long its morph has no trim within the limits."""
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.analysis.path_trim import trim_along_schedule

    params = params or load_parameters()
    seen, rows = set(), []
    for run in scenario.runs():
        if run.variation in seen:
            continue
        seen.add(run.variation)
        found = trim_along_schedule(params, run.schedule(), run.perturbation(), samples=1001)
        rows.append({"variation": run.variation, **found.summary()})
    return rows


def _onsets(record: dict) -> str:
    """When the run first saturated the elevator and first pitched faster than 50 deg/s."""
    csv = record.get("csv")
    if not csv or not Path(csv).is_file():
        return ""
    import numpy as np

    from morphsim.runner import _Table

    t = _Table(csv)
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


def _ok(runs: list[dict]) -> dict[str, dict]:
    return {r["name"]: r["metrics"] for r in runs if r["status"] == "ok" and r["metrics"]}


def paired_table(case2: list[dict]) -> tuple[str, dict]:
    """AISMC against H-infinity on the variations that both complete; returns the table and
    the worst case of each over those runs."""
    ok = _ok(case2)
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
                *(f"{_fmt(a[k])} / {_fmt(h[k])}" for k in keys),
                *(_fmt(a[k] / h[k]) if h[k] else "" for k in keys[:2]),
            ]
        )
        for law, m in ((A, a), (H, h)):
            for k in keys:
                worst[law][k] = max(worst[law].get(k, 0.0), m[k])
    if both:
        rows.append(
            [
                "worst",
                *(f"{_fmt(worst[A][k])} / {_fmt(worst[H][k])}" for k in keys),
                *(_fmt(worst[A][k] / worst[H][k]) for k in keys[:2]),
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


@dataclass(frozen=True)
class Verdict:
    """One acceptance line of the report: the claim, its target, what we measured, and why."""

    claim: str
    target: str
    measured: str
    passed: bool | None  # None: reported, not judged
    why: str

    def row(self) -> list[str]:
        verdict = {True: "pass", False: "**fail**", None: "info"}[self.passed]
        return [self.claim, self.target, self.measured, verdict, self.why]


#: The paper's own case-2 worst-case ratios AISMC / H-infinity (eqs. 73-75).
PAPER_RATIOS = {
    k: PAPER_CASE2[AISMC.key][k] / PAPER_CASE2[HINF.key][k]
    for k in ("max_abs_dV_mps", "max_abs_dH_m", "settling_time_s")
}
#: The settling bands of docs/scenarios.md, for the sentences.
SETTLED = "final |dV| < 0.01 m/s and |dH| < 0.01 m"


def _ranking(ok: dict[str, dict], rank: dict[str, list[str]], key: str) -> str:
    return " < ".join(f"{n} {_fmt(ok[n][key])}" for n in rank[key])


def _case1_verdicts(case1: list[dict]) -> list[Verdict]:
    by_law = {r["controller"]: r for r in case1}
    ok = {k: r["metrics"] for k, r in by_law.items() if r["status"] == "ok" and r["metrics"]}
    out = []
    settled = [k for k, m in ok.items() if m["settled"]]
    n = len(by_law)
    out.append(
        Verdict(
            "Case 1: every law holds V and h through the morph",
            f"{n} of {n} complete and settled ({SETTLED})",
            f"{len(settled)} of {n} ({', '.join(settled)})",
            len(settled) == len(by_law),
            "the nominal plant trims along the whole morph, so every law can return to zero error"
            if len(settled) == len(by_law)
            else "a law that does not settle leaves a static error",
        )
    )
    if set(LAWS) <= ok.keys():
        a, ism = ok[AISMC.key], ok[ISMC.key]
        rank = {
            key: sorted(ok, key=lambda n, key=key: ok[n][key])
            for key in ("max_abs_dV_mps", "max_abs_dH_m")
        }
        best = all(rank[key][0] == AISMC.key for key in rank)
        out.append(
            Verdict(
                "Case 1: AISMC has the smallest deviations (the paper's Figs 6-7)",
                "AISMC first in max |dV| and in max |dH|",
                f"dV {_ranking(ok, rank, 'max_abs_dV_mps')} m/s; "
                f"dH {_ranking(ok, rank, 'max_abs_dH_m')} m",
                best,
                "its adaptive reaching gain rejects the matched model error between the nodes a "
                "little faster than ISMC's fixed one; SMC has no integral action on the errors"
                if best
                else "another law leads, see the table below",
            )
        )
        strict = (
            a["max_abs_dV_mps"] < ism["max_abs_dV_mps"] and a["max_abs_dH_m"] < ism["max_abs_dH_m"]
        )
        out.append(
            Verdict(
                "Case 1: AISMC's adaptation acts at the paper's 2 ms",
                "AISMC strictly below ISMC in max |dV| and max |dH|",
                f"{_fmt(a['max_abs_dV_mps'])} vs "
                f"{_fmt(ism['max_abs_dV_mps'])} m/s, {_fmt(a['max_abs_dH_m'])} vs "
                f"{_fmt(ism['max_abs_dH_m'])} m",
                strict,
                "the reaching law is sampled exactly (g dt = 1 - exp(-f delta dt) < 1), so a "
                "larger adaptive gain reaches faster without the deadbeat clip that made AISMC "
                "equal ISMC",
            )
        )
        paper = PAPER_CASE1_AISMC
        near = (
            a["max_abs_dV_mps"] <= paper["max_abs_dV_mps"]
            and a["max_abs_dH_m"] <= paper["max_abs_dH_m"]
        )
        out.append(
            Verdict(
                "Case 1: AISMC's deviations as small as the paper's",
                f"|dV| < {paper['max_abs_dV_mps']} m/s, |dH| < {paper['max_abs_dH_m']} m (paper)",
                f"{_fmt(a['max_abs_dV_mps'])} m/s, {_fmt(a['max_abs_dH_m'])} m",
                near,
                "the morph crosses the curve where eq. (17) makes trim singular; next to it the "
                "integral loop is nearly uncontrollable and the capped gains leave a slow pole, "
                "which is where the deviation is made (docs/controller_design.md)"
                if not near
                else "within the paper's bounds",
            )
        )
    return out


def _worst_run(case2: list[dict], law: str, key: str) -> dict | None:
    ok = [r for r in case2 if r["controller"] == law and r["status"] == "ok" and r["metrics"]]
    return max(ok, key=lambda r: r["metrics"][key], default=None)


def _ratio_why(case2: list[dict], key: str, ratio: float) -> str:
    a, h = (_worst_run(case2, law, key) for law in (AISMC.key, HINF.key))
    where = f"worst runs {a['name']} and {h['name']}" if a and h else "no worst run"
    if (
        key == "settling_time_s"
        and a
        and h
        and not (a["metrics"]["settled"] or h["metrics"]["settled"])
    ):
        return f"{where}: neither settles before the run ends, so both times are the run's rest"
    if ratio < 1.0:
        return f"{where}: AISMC's sliding term rejects the matched part of the perturbation"
    return f"{where}: AISMC does no better than the linear law in its worst case"


def _case2_verdicts(case2: list[dict]) -> list[Verdict]:
    ok = [r for r in case2 if r["status"] == "ok" and r["metrics"]]
    settled = [r for r in ok if r["metrics"]["settled"]]
    out = [
        Verdict(
            "Case 2: every run flies the perturbed morph",
            f"{len(case2)} of {len(case2)} complete, no departure",
            f"{len(ok)} of {len(case2)}",
            len(ok) == len(case2),
            "the gains are bounded and the integrators and the sliding integral freeze while their "
            "input is saturated, so no run winds up in the window without trim"
            if len(ok) == len(case2)
            else "see the runs that did not complete below",
        ),
        Verdict(
            "Case 2: every run settles after the morph",
            f"all ({SETTLED})",
            f"{len(settled)} of {len(case2)}",
            len(settled) == len(case2),
            "every perturbed plant trims again at (1, 0)"
            if len(settled) == len(case2)
            else "unsettled: "
            + ", ".join(r["name"] for r in ok if not r["metrics"]["settled"])
            + "; where the throttle rests at idle after the window, the speed gained there bleeds "
            "off only by drag",
        ),
    ]
    _, worst = paired_table(case2)
    a, h = worst[AISMC.key], worst[HINF.key]
    if a and h:
        names = {
            "max_abs_dV_mps": ("dV", "m/s"),
            "max_abs_dH_m": ("dH", "m"),
            "settling_time_s": ("settling time", "s"),
        }
        for key, (label, unit) in names.items():
            ratio = a[key] / h[key] if h[key] else math.nan
            out.append(
                Verdict(
                    f"Case 2: AISMC's worst {label} below H-infinity's",
                    f"ratio AISMC / H-infinity < 1 (the paper's: {PAPER_RATIOS[key]:.2f})",
                    f"{_fmt(a[key])} / {_fmt(h[key])} {unit} = {_fmt(ratio)}",
                    bool(ratio < 1.0),
                    _ratio_why(case2, key, ratio),
                )
            )
    return out


def _gamma_verdict(design: dict | None) -> list[Verdict]:
    """The L2 gain of the title: the paper's gamma = 10 beside the verified norms of our gains."""
    if not design:
        return []
    nodes = design.get("design_grid", [0, 0])
    above = len(design.get("design_points_above_target", []))
    total = nodes[0] * nodes[1]
    measured = (
        f"H-infinity norm w -> z <= 10 at {total - above} of {total} nodes; "
        f"largest {_fmt(design['gamma_verified'])}"
    )
    band = (design.get("verification") or {}).get("band") or {}
    if band.get("gamma_max_outside_band") is not None:
        lam = band.get("sweep_ratio_range") or [math.nan, math.nan]
        measured += (
            f"; on the 4x denser grid, outside the band along the curve "
            f"(lambda {_fmt(lam[0])}-{_fmt(lam[1])}): "
            f"{_fmt(band['gamma_max_outside_band'])}"
        )
    return [
        Verdict(
            "L2 gain (the title's): gamma of the frozen loops",
            "gamma <= 10 (the paper's choice, Section V)",
            measured,
            above == 0,
            "next to the singular trim curve the error integrals are nearly uncontrollable at "
            "s = 0, so no bounded gain keeps the norm to them at 10 there; elsewhere it holds"
            if above
            else "every node meets it",
        )
    ]


def verdicts(results: dict[str, list[dict]], design: dict | None = None) -> list[Verdict]:
    """The report's acceptance lines, each judged against its target."""
    return [
        *_gamma_verdict(design),
        *_case1_verdicts(results["case1"]),
        *_case2_verdicts(results["case2"]),
    ]


def verdict_table(items: list[Verdict]) -> str:
    return table(["claim", "target", "measured", "verdict", "why"], [v.row() for v in items])


def sampling_note(results: dict[str, list[dict]]) -> str | None:
    """Case 1 at 1 ms, ranked, as one sentence (informational)."""
    fast = _ok(results.get("case1_1ms", []))
    if not fast:
        return None
    ranked = sorted(fast, key=lambda n: fast[n]["max_abs_dV_mps"])
    return (
        "Case 1 at 1 ms sampling (scenarios/case1_1ms.toml): dV "
        + ", ".join(f"{n.split('-')[0]} {_fmt(fast[n]['max_abs_dV_mps'])}" for n in ranked)
        + " m/s; dH "
        + ", ".join(f"{n.split('-')[0]} {_fmt(fast[n]['max_abs_dH_m'])}" for n in ranked)
        + " m."
    )


def mechanism(case2: list[dict]) -> list[str]:
    """What the case-2 runs show about what limits them, from their own figures."""
    ok = [r for r in case2 if r["status"] == "ok" and r["metrics"]]
    if not ok:
        return ["No case-2 run completed."]
    worst = max(ok, key=lambda r: r["metrics"]["max_abs_dV_mps"])
    m = worst["metrics"]
    unsettled = [r["name"] for r in ok if not r["metrics"]["settled"]]
    lines = [
        f"{len(ok)} of {len(case2)} runs complete; "
        + (
            f"{len(unsettled)} end outside the settling bands ({', '.join(unsettled)})."
            if unsettled
            else "every one ends inside the settling bands."
        ),
        "The deviations are made in the window without trim: the elevator or the throttle",
        "saturates there, since no input within the limits balances the perturbed aircraft.",
        "The gains are bounded (one scaled gain cap for every node), every designed pole is",
        "damped (a damping sector in the pole region) and the integrators and the sliding",
        "integral are frozen while the input they drive is saturated, so the loop comes out",
        "of the window without wind-up and recovers.",
        f"The largest airspeed deviation is {worst['name']} ({_fmt(m['max_abs_dV_mps'])} m/s,",
        f"{_fmt(m['max_abs_dH_m'])} m), with an input at a limit for "
        f"{_fmt(m['saturation_time_s'])} s.",
        "Where the throttle rests at idle after the window, the speed gained in it can only",
        "bleed off by drag, which sets how long such a run takes to settle.",
    ]
    return lines


def _figures(out: Path, case: str) -> list[str]:
    """The figures the case's run drew (``figures.json``), each with its caption; none when
    it drew none."""
    from morphsim.analysis.run_figures import read_figures

    lines = []
    try:
        drawn = read_figures(out / case / "figures")
    except (OSError, ValueError):
        return []
    for f in drawn:
        lines += [f"![{f.title}]({case}/figures/{f.file})", "", f"*{f.caption}*", ""]
    return lines


def _design_summary(out: Path) -> dict | None:
    path = out / "design" / "controller_design.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _held_section(
    results: dict[str, list[dict]], crossings: list[tuple[float, float, float]] | None
) -> list[str]:
    crossing_s = crossings[0][0] if crossings else None
    at = [
        f"at t = {t:.2f} s, (lambda, xi) = ({lam:.3f}, {xi:.3f})" for t, lam, xi in crossings or ()
    ]
    where = (
        "The morph crosses the singular trim curve of eq. (17) (docs/aircraft_model.md) "
        f"{', '.join(at)}; the trim the laws are scheduled on moves fastest next to it."
        if at
        else "The morph does not cross the singular trim curve."
    )
    return [
        "### When each plant leaves the published values",
        "",
        "A worst case over a whole run says nothing of where in the morph it comes. Below, for",
        "each published value: the time at which the first of the law's runs leaves it (for an",
        f'"about", {FITS_WITHIN:g}x the value), which run, and that time against the crossing.',
        where,
        "",
        held_table(results, crossing_s),
        "",
    ]


def write_report(
    out: Path,
    results: dict[str, list[dict]],
    timings: dict,
    feasibility: list[dict] | None = None,
    notes: dict[str, str] | None = None,
    crossings: list[tuple[float, float, float]] | None = None,
) -> Path:
    """``out/report.md`` from the runs of ``results["case1"]``, ``["case2"]`` and (optional)
    ``["case1_1ms"]``, ``["case1_lpv"]``, ``["case2_lpv"]``, with the trim-feasibility evidence
    when given, the paper's morph's crossings of the singular trim curve
    (:func:`morphsim.analysis.path_trim.singular_crossings`) when given, and the design's L2
    gain from ``out/design/controller_design.json`` when there is one."""
    case1, case2 = results["case1"], results["case2"]
    judged = verdicts(results, _design_summary(out))
    failing = sum(v.passed is False for v in judged)
    note = sampling_note(results)
    failed = [r for r in case2 if r["status"] != "ok"]
    evidence = []
    if feasibility:
        evidence = [
            "### What limits case 2 with eq. (17)",
            "",
            "A controller can hold V and h only where a level-flight trim exists with the",
            "elevator within +-25 deg and the throttle within 0-100 %. Along the paper's morph,",
            "eq. (17) crosses the singular trim curve (docs/aircraft_model.md) near",
            "(0.65, 0.28). The nominal model nearly balances there; every perturbation breaks",
            "the balance, and the morph then spends the time below at shapes where no trim",
            "within the limits exists (`morphsim.analysis.path_trim`), whatever the controller.",
            "Beside it, for each run, when the elevator first reached its limit and when the",
            "pitch rate first exceeded 50 deg/s (s):",
            "",
            feasibility_table(feasibility, case2),
            "",
            *mechanism(case2),
            "",
        ]
    sampling = []
    if results.get("case1_1ms"):
        sampling = [
            "### AISMC and ISMC at 1 ms sampling",
            "",
            "The sliding laws sample their reaching dynamics exactly (g dt = 1 - exp(-f delta dt),",
            "docs/controller_design.md), so AISMC's adaptive gain acts at the paper's 2 ms as at",
            "any period. The same case with the controllers sampled at 1 ms:",
            "",
            case1_table(results["case1_1ms"], paper_row=False),
            "",
        ]
    paired, _ = paired_table(case2)
    plants = []
    if results.get("case1_lpv") or results.get("case2_lpv"):
        plants = [
            "## Both plants: the nonlinear model and the design's LPV model",
            "",
            'The paper says its case 1 assumes the LPV model (20) "established accurately", and',
            "its case 2 perturbs (20) through Delta A. `scenarios/case1_lpv.toml` and",
            "`case2_lpv.toml` fly the same runs on the design's LPV model about the scheduled",
            "trim (MorphingAircraftLPV, docs/fmus.md), perturbed by Delta A, Delta B and the",
            "forcing of eq. (72). Each law's worst case over its completed runs:",
            "",
            plants_table(results),
            "",
            f'Which reading each published value fits (within {FITS_WITHIN:g}x of an "about",',
            'at or below a "<"):',
            "",
            *readings(results),
            "",
            *_held_section(results, crossings),
        ]
    lines = [
        "# morphsim: the paper's Section V, reproduced through FMU co-simulation",
        "",
        "Generated by `morphsim paper`. Metrics are defined in docs/scenarios.md; each run is an",
        "SSP 1.0 system of the project's FMUs run by the Gauss-Seidel master at 2 ms.",
        "",
        "## Verdicts",
        "",
        f"{len(judged) - failing} of {len(judged)} claims hold; each is judged against its target "
        "from the figures below.",
        "",
        verdict_table(judged),
        "",
        "The case-2 ratios compare each law's worst case over the 17 perturbations (the runs",
        "both complete). The paper's central claim is that AISMC is the more robust law, so the",
        "target is a ratio below 1; the paper's own ratios (eqs. 73-75: 0.05, 0.13, 0.32) show",
        "the margin it reports on its model.",
        "",
        *([note, ""] if note else []),
        "## Case 1: nominal plant, four controllers",
        "",
        case1_table(case1),
        "",
        *_figures(out, "case1"),
        *sampling,
        f"## Case 2: {AISMC.display_name} against {HINF.display_name}, 17 experiments",
        "",
        "Worst case over the completed runs; the paper's eqs. (73)-(75) beside.",
        "",
        case2_table(case2),
        "",
        "Run by run where both complete:",
        "",
        paired,
        "",
        f"Runs that did not complete ({len(failed)}):",
        "",
        *(f"- {r['name']}: {r['error']}" for r in failed),
        "",
        *evidence,
        *_figures(out, "case2"),
        *plants,
        "## Timings",
        "",
        *(f"- {k}: {v:.1f} s" for k, v in timings.items()),
        *(f"- {k}: {v}" for k, v in (notes or {}).items()),
        "",
    ]
    path = out / "report.md"
    atomic_write(path, "\n".join(lines))
    return path


def run_paper(
    out: str | Path = "results", workers: int = 2, progress=None, result_format: str = "csv"
) -> dict:
    """Design (reused if ``out/design`` holds one of the same inputs and code), FMUs, case 1,
    case 2, both again on the design's LPV model, and the report.

    ``progress`` is a :class:`morphsim.progress.Reporter` (default: a silent one); every stage
    is logged through it, and the runs and the design's node solves count through it.
    """
    from morphsim.progress import Reporter
    from morphsim.runner import run_scenario
    from morphsim.scenario import load_scenario

    say = progress or Reporter(quiet=True)
    out = Path(out)
    timings: dict[str, float] = {}
    notes: dict[str, str] = {}
    t = time.perf_counter()
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.design.controllers import (
        ARTEFACT,
        design_controllers,
        design_key,
        save_controller_design,
        saved_design,
    )

    design = out / "design"
    parameters = load_parameters()
    key = design_key(parameters)
    if saved_design(design, key) is not None:
        notes["design"] = f"reused {design / ARTEFACT} (same inputs and code)"
        say.log(f"design: {notes['design']}")
    else:
        design.mkdir(parents=True, exist_ok=True)
        with say.stage("design (a few minutes with an empty cache)"):
            made = design_controllers(parameters, progress=say)
            save_controller_design(made, design, key=key)
        timings["design"] = time.perf_counter() - t
    t = time.perf_counter()
    with say.stage(f"FMUs in {out / 'fmus'}"):
        built = load_build_fmus().build_all(out / "fmus", design)
    fresh = [Path(r["fmu"]).name for r in built if r["status"] == "built"]
    notes["FMUs"] = f"built {', '.join(fresh)}" if fresh else "all up to date, reused"
    say.log(f"FMUs: {notes['FMUs']}")
    timings["FMUs"] = time.perf_counter() - t
    results = {}
    for case in ("case1", "case1_1ms", "case2", "case1_lpv", "case2_lpv"):
        t = time.perf_counter()
        scenario = load_scenario(ROOT / "scenarios" / f"{case}.toml")
        with say.stage(f"{case}: {len(scenario.runs())} runs on {workers} workers"):
            results[case] = run_scenario(
                scenario,
                out / "fmus",
                out / case,
                workers=workers,
                progress=say,
                result_format=result_format,
            )
        timings[f"{case} ({workers} workers)"] = time.perf_counter() - t
    t = time.perf_counter()
    with say.stage("trim along the 17 case-2 morphs"):
        feasibility = trim_feasibility(load_scenario(ROOT / "scenarios" / "case2.toml"))
    timings["trim along the case-2 morphs"] = time.perf_counter() - t
    from morphsim.analysis.path_trim import singular_crossings

    case1_morph = load_scenario(ROOT / "scenarios" / "case1.toml").runs()[0].schedule()
    report = write_report(out, results, timings, feasibility, notes=notes,
                          crossings=singular_crossings(case1_morph))  # fmt: skip
    say.log(f"report: {report}")
    summary = {
        "report": str(report),
        "timings": timings,
        "notes": notes,
        "trim_feasibility": feasibility,
        **results,
    }
    atomic_write(out / "paper.json", json.dumps(summary, indent=2, default=str))
    return summary
