"""``report.md``: the verdicts, the tables and figures of every case, the evidence of what
limits case 2, both plants against the published values, and the timings.
"""

from __future__ import annotations

import json
from pathlib import Path

from morphsim.control.registry import AISMC, HINF
from morphsim.paper.commands import command_lines, command_report_verdicts
from morphsim.paper.limits import limit_lines, limit_verdicts
from morphsim.paper.noise import noise_lines, noise_verdicts
from morphsim.paper.published import FITS_WITHIN
from morphsim.paper.tables import (
    case1_table,
    case2_table,
    cell,
    completed_metrics,
    feasibility_table,
    held_table,
    paired_table,
    plants_table,
    readings,
)
from morphsim.paper.verdicts import verdict_table, verdicts
from morphsim.util import atomic_write

__all__ = ["mechanism", "sampling_note", "write_report"]


def sampling_note(results: dict[str, list[dict]]) -> str | None:
    """Case 1 at 1 ms, ranked, as one sentence (informational)."""
    fast = completed_metrics(results.get("case1_1ms", []))
    if not fast:
        return None
    ranked = sorted(fast, key=lambda n: fast[n]["max_abs_dV_mps"])
    return (
        "Case 1 at 1 ms sampling (scenarios/case1_1ms.toml): dV "
        + ", ".join(f"{n.split('-')[0]} {cell(fast[n]['max_abs_dV_mps'])}" for n in ranked)
        + " m/s; dH "
        + ", ".join(f"{n.split('-')[0]} {cell(fast[n]['max_abs_dH_m'])}" for n in ranked)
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
        f"The largest airspeed deviation is {worst['name']} ({cell(m['max_abs_dV_mps'])} m/s,",
        f"{cell(m['max_abs_dH_m'])} m), with an input at a limit for "
        f"{cell(m['saturation_time_s'])} s.",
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


def _preview_check(out: Path) -> dict | None:
    try:
        return json.loads((out / "design" / "preview_check.json").read_text())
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
    bounds: dict[str, dict] | None = None,
) -> Path:
    """``out/report.md`` from the runs of ``results["case1"]``, ``["case2"]`` and (optional)
    ``["case1_1ms"]``, ``["case1_lpv"]``, ``["case2_lpv"]``, with the trim-feasibility evidence
    when given, the paper's morph's crossings of the singular trim curve
    (:func:`morphsim.analysis.path_trim.singular_crossings`) when given, the physical limits
    of the runs (``bounds``, case -> :func:`morphsim.bounds.bound_scenario`'s summary)
    when given, and the design's L2 gain from ``out/design/controller_design.json`` when
    there is one."""
    case1, case2 = results["case1"], results["case2"]
    judged = (
        verdicts(results, _design_summary(out), _preview_check(out))
        + limit_verdicts(bounds or {})
        + noise_verdicts(results)
        + command_report_verdicts(results)
    )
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
        *limit_lines(results, bounds or {}),
        *noise_lines(results),
        *command_lines(results),
        "## Timings",
        "",
        *(f"- {k}: {v:.1f} s" for k, v in timings.items()),
        *(f"- {k}: {v}" for k, v in (notes or {}).items()),
        "",
    ]
    path = out / "report.md"
    atomic_write(path, "\n".join(lines))
    return path
