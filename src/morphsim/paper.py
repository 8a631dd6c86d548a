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


def case1_table(runs: list[dict]) -> str:
    rows = []
    for r in runs:
        m = r["metrics"] or {}
        rows.append([r["controller"], r["status"], *(_fmt(m.get(k)) for k in KEYS)])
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


def feasibility_table(rows: list[dict], case2: list[dict]) -> str:
    status = {(r["controller"], r["variation"]): r for r in case2 if "variation" in r}

    def outcome(law: str, variation: str) -> str:
        r = status.get((law, variation))
        if r is None:
            return ""
        if r["status"] == "ok":
            return f"ok, dV {r['metrics']['max_abs_dV_mps']:.3g}"
        return "departed" if "departed" in (r["error"] or "") else "failed"

    body = []
    for row in rows:
        span = ("" if row["infeasible_from_s"] is None
                else f"{row['infeasible_from_s']:.2f}-{row['infeasible_to_s']:.2f}")  # fmt: skip
        v = row["variation"]
        body.append([v, f"{row['infeasible_time_s']:.2f}", span, outcome("aismc", v),
                     outcome("hinf", v)])  # fmt: skip
    return table(["variation", "s without trim", "window (s)", "aismc", "hinf"], body)


def write_report(out: Path, case1: list[dict], case2: list[dict], timings: dict,
                 feasibility: list[dict] | None = None) -> Path:  # fmt: skip
    failed = [r for r in case2 if r["status"] != "ok"]
    evidence = []
    if feasibility:
        evidence = [
            "### Why case 2 cannot reach the paper's figures with eq. (17)",
            "",
            "A controller can hold V and h only where a level-flight trim exists with the",
            "elevator within +-25 deg and the throttle within 0-100 %. Along the paper's morph,",
            "eq. (17) crosses the singular trim curve (docs/aircraft_model.md) near",
            "(0.65, 0.28). The nominal model nearly balances there; every perturbation breaks",
            "the balance, and the morph then spends the time below at shapes where no trim",
            "within the limits exists (`morphsim.analysis.path_trim`), whatever the controller:",
            "",
            feasibility_table(feasibility, case2),
            "",
        ]
    lines = [
        "# morphsim: the paper's Section V, reproduced through FMU co-simulation",
        "",
        "Generated by `morphsim paper`. Metrics are defined in docs/scenarios.md; each run is an",
        "SSP 1.0 system of the project's FMUs run by the Gauss-Seidel master at 2 ms.",
        "",
        "## Case 1: nominal plant, four controllers",
        "",
        case1_table(case1),
        "",
        "![states](case1/figures/states.png)",
        "",
        "![controls](case1/figures/controls.png)",
        "",
        "## Case 2: AISMC against LFR-H-infinity, 17 experiments",
        "",
        "Worst case over the completed runs; the paper's eqs. (73)-(75) beside.",
        "",
        case2_table(case2),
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
    for case in ("case1", "case2"):
        t = time.perf_counter()
        scenario = load_scenario(ROOT / "scenarios" / f"{case}.toml")
        results[case] = run_scenario(scenario, out / "fmus", out / case, workers=workers)
        timings[f"{case} ({workers} workers)"] = time.perf_counter() - t
    t = time.perf_counter()
    feasibility = trim_feasibility(load_scenario(ROOT / "scenarios" / "case2.toml"))
    timings["trim along the case-2 morphs"] = time.perf_counter() - t
    report = write_report(out, results["case1"], results["case2"], timings, feasibility)
    summary = {"report": str(report), "timings": timings, "trim_feasibility": feasibility,
               "case1": results["case1"], "case2": results["case2"]}  # fmt: skip
    (out / "paper.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
