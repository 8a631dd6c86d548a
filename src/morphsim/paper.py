"""The main job: design (cached), FMUs, the paper's case 1 and case 2, and a Markdown report
with the figures, our metrics beside the paper's published values (Section V, eqs. 73-75).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import time
from pathlib import Path

from morphsim.reports import table

ROOT = Path(__file__).resolve().parents[2]
#: The paper's published values (Section V; notes.md).
PAPER_CASE1_AISMC = {"max_abs_dV_mps": 0.0004, "max_abs_dH_m": 0.014}
PAPER_CASE2 = {
    "aismc": {"max_abs_dV_mps": 0.01, "max_abs_dH_m": 0.02, "max_abs_dalpha_deg": 3.0,
              "max_abs_dq_degps": 0.13, "settling_time_s": 1.2},
    "hinf": {"max_abs_dV_mps": 0.20, "max_abs_dH_m": 0.15, "max_abs_dalpha_deg": 4.5,
             "max_abs_dq_degps": 0.13, "settling_time_s": 3.8},
}  # fmt: skip
KEYS = ("max_abs_dV_mps", "max_abs_dH_m", "max_abs_dalpha_deg", "max_abs_dq_degps",
        "settling_time_s", "saturation_time_s", "chattering_index")  # fmt: skip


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
        rows.append(["paper AISMC", "", "< 0.0004", "< 0.014", "", "", "", "", ""])
    return table(["controller", "status", *KEYS], rows)


def case2_table(runs: list[dict]) -> str:
    rows = []
    for law in sorted({r["controller"] for r in runs}):
        mine = [r for r in runs if r["controller"] == law]
        ok = [r["metrics"] for r in mine if r["status"] == "ok" and r["metrics"]]
        worst = {k: max((m[k] for m in ok), default=math.nan) for k in KEYS}
        rows.append([law, f"{len(ok)} of {len(mine)}", *(_fmt(worst[k]) for k in KEYS)])
        paper = PAPER_CASE2.get(law, {})
        rows.append([f"paper {law}", "", *(_fmt(paper.get(k)) for k in KEYS)])
    return table(["controller (worst case)", "completed", *KEYS], rows)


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

    body = []
    for row in rows:
        span = ("" if row["infeasible_from_s"] is None
                else f"{row['infeasible_from_s']:.2f}-{row['infeasible_to_s']:.2f}")  # fmt: skip
        v = row["variation"]
        body.append([v, f"{row['infeasible_time_s']:.2f}", span, outcome("aismc", v),
                     outcome("hinf", v)])  # fmt: skip
    return table(["variation", "s without trim", "window (s)", "aismc", "hinf"], body)


def _ok(runs: list[dict]) -> dict[str, dict]:
    return {r["name"]: r["metrics"] for r in runs if r["status"] == "ok" and r["metrics"]}


def paired_table(case2: list[dict]) -> tuple[str, dict]:
    """AISMC against H-infinity on the variations that both complete; returns the table and
    the worst case of each over those runs."""
    ok = _ok(case2)
    variations = [r["variation"] for r in case2 if r["controller"] == "aismc"]
    both = [v for v in variations if f"aismc-{v}" in ok and f"hinf-{v}" in ok]
    rows, worst = [], {"aismc": {}, "hinf": {}}
    keys = ("max_abs_dV_mps", "max_abs_dH_m", "settling_time_s")
    for v in both:
        a, h = ok[f"aismc-{v}"], ok[f"hinf-{v}"]
        rows.append([v, *(f"{_fmt(a[k])} / {_fmt(h[k])}" for k in keys),
                     *(_fmt(a[k] / h[k]) if h[k] else "" for k in keys[:2])])  # fmt: skip
        for law, m in (("aismc", a), ("hinf", h)):
            for k in keys:
                worst[law][k] = max(worst[law].get(k, 0.0), m[k])
    if both:
        rows.append(["worst", *(f"{_fmt(worst['aismc'][k])} / {_fmt(worst['hinf'][k])}"
                                for k in keys),
                     *(_fmt(worst["aismc"][k] / worst["hinf"][k]) for k in keys[:2])])  # fmt: skip
    text = table(["variation (both complete)", "dV aismc / hinf", "dH aismc / hinf",
                  "settling aismc / hinf", "dV ratio", "dH ratio"], rows)  # fmt: skip
    return text, worst


def acceptance(results: dict[str, list[dict]]) -> list[str]:
    """Issue 6's acceptance items, each with the figures that decide it."""
    c1 = {r["controller"]: r for r in results["case1"]}
    ok1 = {k: r["metrics"] for k, r in c1.items() if r["status"] == "ok"}
    items = []
    settled = [k for k, m in ok1.items() if m["settled"]]
    items.append(
        f"Case 1, bounded with no static error after morphing: {len(settled)} of "
        f"{len(c1)} controllers end inside the settling bands ({', '.join(settled)})."
    )
    if "ismc" in ok1 and "hinf" in ok1:
        i, h = ok1["ismc"], ok1["hinf"]
        items.append(f"Case 1, ISMC against H-infinity: dV {_fmt(i['max_abs_dV_mps'])} against "
                     f"{_fmt(h['max_abs_dV_mps'])} m/s, dH {_fmt(i['max_abs_dH_m'])} against "
                     f"{_fmt(h['max_abs_dH_m'])} m (they coincide on the LPV model, to 1e-8 in "
                     "tests/test_controller_design.py; on the nonlinear plant the sliding law "
                     "also rejects the matched part of the model error).")  # fmt: skip
    for key in ("max_abs_dV_mps", "max_abs_dH_m"):
        if ok1:
            best = min(ok1[k][key] for k in ok1)
            leaders = [k for k in ok1 if ok1[k][key] <= best * (1 + 1e-9)]
            items.append(f"Case 1, smallest {key}: {', '.join(leaders)} ({_fmt(best)}).")
    fast = _ok(results.get("case1_1ms", []))
    if fast:
        ranked = sorted(fast, key=lambda n: fast[n]["max_abs_dV_mps"])
        items.append("Case 1 at 1 ms sampling (scenarios/case1_1ms.toml): dV " + ", ".join(
                         f"{n.split('-')[0]} {_fmt(fast[n]['max_abs_dV_mps'])}" for n in ranked)
                     + " m/s; dH " + ", ".join(f"{n.split('-')[0]} "
                                               f"{_fmt(fast[n]['max_abs_dH_m'])}" for n in ranked)
                     + " m.")  # fmt: skip
    _, worst = paired_table(results["case2"])
    if worst["aismc"]:
        a, h = worst["aismc"], worst["hinf"]

        def pair(key: str, unit: str, ratio: bool = True) -> str:
            text = f"{_fmt(a[key])} against {_fmt(h[key])} {unit}"
            return text + (f" (ratio {_fmt(a[key] / h[key])})" if ratio and h[key] else "")

        items.append(f"Case 2, worst case over the runs both complete: dV "
                     f"{pair('max_abs_dV_mps', 'm/s')}, dH {pair('max_abs_dH_m', 'm')} (target "
                     f"ratio <= 0.2), settling {pair('settling_time_s', 's', False)}.")  # fmt: skip
    return items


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


def write_report(out: Path, results: dict[str, list[dict]], timings: dict,
                 feasibility: list[dict] | None = None) -> Path:  # fmt: skip
    """``out/report.md`` from the runs of ``results["case1"]``, ``["case2"]`` and (optional)
    ``["case1_1ms"]``, with the trim-feasibility evidence when given."""
    case1, case2 = results["case1"], results["case2"]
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
    lines = [
        "# morphsim: the paper's Section V, reproduced through FMU co-simulation",
        "",
        "Generated by `morphsim paper`. Metrics are defined in docs/scenarios.md; each run is an",
        "SSP 1.0 system of the project's FMUs run by the Gauss-Seidel master at 2 ms.",
        "",
        "## Acceptance figures",
        "",
        *(f"- {item}" for item in acceptance(results)),
        "",
        "## Case 1: nominal plant, four controllers",
        "",
        case1_table(case1),
        "",
        "![states](case1/figures/states.png)",
        "",
        "![controls](case1/figures/controls.png)",
        "",
        *sampling,
        "## Case 2: AISMC against LFR-H-infinity, 17 experiments",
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
        "![envelopes](case2/figures/envelopes.png)",
        "",
        "## Timings",
        "",
        *(f"- {k}: {v:.1f} s" for k, v in timings.items()),
        "",
    ]
    path = out / "report.md"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines))
    tmp.replace(path)
    return path


def run_paper(out: str | Path = "results", workers: int = 2) -> dict:
    """Design (reused if ``out/design`` holds one), FMUs, case 1, case 2 and the report."""
    from morphsim.runner import run_scenario
    from morphsim.scenario import load_scenario

    out = Path(out)
    timings: dict[str, float] = {}
    t = time.perf_counter()
    design = out / "design"
    if not (design / "controller_design.npz").is_file():
        from morphsim.aircraft.parameters import load_parameters
        from morphsim.design.controllers import design_controllers, save_controller_design

        design.mkdir(parents=True, exist_ok=True)
        save_controller_design(design_controllers(load_parameters()), design)
    timings["design"] = time.perf_counter() - t
    t = time.perf_counter()
    load_build_fmus().build_all(out / "fmus", design)
    timings["FMUs"] = time.perf_counter() - t
    results = {}
    for case in ("case1", "case1_1ms", "case2"):
        t = time.perf_counter()
        scenario = load_scenario(ROOT / "scenarios" / f"{case}.toml")
        results[case] = run_scenario(scenario, out / "fmus", out / case, workers=workers)
        timings[f"{case} ({workers} workers)"] = time.perf_counter() - t
    t = time.perf_counter()
    feasibility = trim_feasibility(load_scenario(ROOT / "scenarios" / "case2.toml"))
    timings["trim along the case-2 morphs"] = time.perf_counter() - t
    report = write_report(out, results, timings, feasibility)
    summary = {"report": str(report), "timings": timings, "trim_feasibility": feasibility,
               **results}  # fmt: skip
    (out / "paper.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
