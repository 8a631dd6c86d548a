"""The report's physical limits: each run's bound (``morphsim bound``), each law's distance to
it, and which published values lie below it.

A law's distance is ``max(max |dV|, max |dH|) / s``, the figure the bound minimises, in m/s
and m alike. On the nonlinear plant ``s`` is the best value *found* (a local optimum over
0.1 s inputs): an upper estimate of the limit, so a published value below it is "below the
best achievable value found", not impossible. On the LPV plant the problem is a linear
program, and its certificate of a law's published values (any input at every 2 ms step, from
the run's start, no end condition) is a lower bound for every controller: above 1, the
published values are impossible on that plant.
"""

from __future__ import annotations

from morphsim.control.registry import AISMC
from morphsim.paper.published import PAPER_CASE1_AISMC, PAPER_CASE2
from morphsim.paper.tables import cell, completed_metrics
from morphsim.paper.verdicts import Verdict
from morphsim.reports import table

__all__ = [
    "CERTIFIED",
    "PUBLISHED_RUNS",
    "certificate_targets",
    "limit_lines",
    "limit_table",
    "limit_verdicts",
    "published_against_limits",
]

#: The metrics a published run's values bound (what the LPV certificate tests together).
CERTIFIED = ("max_abs_dV_mps", "max_abs_dH_m", "max_abs_dalpha_deg", "max_abs_dq_degps")
#: The published values per (case, law): case 1 AISMC's "<", case 2's "about".
PUBLISHED_RUNS = {
    ("case1", AISMC.key): dict(PAPER_CASE1_AISMC),
    **{("case2", law): {k: v[k] for k in CERTIFIED} for law, v in PAPER_CASE2.items()},
}
_PAIRS = {key: (v["max_abs_dV_mps"], v["max_abs_dH_m"]) for key, v in PUBLISHED_RUNS.items()}


def certificate_targets(case: str) -> dict[str, dict[str, float]]:
    """The published values of ``case`` (``case1`` or ``case2``) per law, as
    :func:`morphsim.bounds.bound_scenario`'s ``targets``."""
    return {law: dict(v) for (c, law), v in PUBLISHED_RUNS.items() if c == case}


def _worst(m: dict) -> float:
    return max(m["max_abs_dV_mps"], m["max_abs_dH_m"])


def limit_table(runs: list[dict], bounds: dict) -> str:
    """Per variation: the bound, its replay ratio (and the certificate on the LPV plant), and
    each law's ``max(|dV|, |dH|)`` with its ratio to the bound."""
    ok = completed_metrics(runs)
    laws = list(dict.fromkeys(r["controller"] for r in runs))
    lpv = bounds.get("plant") == "lpv"
    certified = sorted({k for b in bounds["runs"] for k in (b.get("certificates") or {})})
    rows = []
    for b in bounds["runs"]:
        s = b["bound"]
        cells = [b["name"], cell(s) if s is not None else f"not found ({b['status']})"]
        cells.append(cell(b["replay_ratio"]))
        if lpv:
            cells += [cell((b.get("certificates") or {}).get(law)) for law in certified]
        for law in laws:
            m = ok.get(f"{law}-{b['name']}")
            if m is None:
                cells += ["", ""]
                continue
            cells += [cell(_worst(m)), f"{_worst(m) / s:.3g}x" if s else ""]
        rows.append(cells)
    heads = ["run", "bound s", "replay/s", *(f"certificate {law}" for law in certified)]
    for law in laws:
        heads += [f"{law} max(dV, dH)", f"{law}/s"]
    return table(heads, rows)


def published_against_limits(case: str, bounds: dict) -> list[str]:
    """One sentence per published pair of ``case``: the runs whose bound (or certificate) lies
    above the pair's larger value."""
    lines = []
    lpv = bounds.get("plant") == "lpv"
    for (c, law), (dV, dH) in _PAIRS.items():
        if c != case.removesuffix("_lpv"):
            continue
        worst = max(dV, dH)
        above = [b for b in bounds["runs"] if b["bound"] is not None and b["bound"] > worst]
        proved = _proved(bounds, law)
        pair = f"{law} |dV| {cell(dV)} m/s, |dH| {cell(dH)} m"
        if proved:
            names = ", ".join(f"{b['name']} ({cell(b['certificates'][law])}x)" for b in proved)
            alone = [b for b in bounds["runs"] if (b.get("certificate") or 0.0) > worst]
            extra = ""
            if alone:
                top = max(alone, key=lambda b: b["certificate"])
                extra = (
                    f" Even |dV| and |dH| alone are out of reach at {len(alone)} runs: at "
                    f"{top['name']} every input has max(|dV|, |dH|) >= {cell(top['certificate'])}."
                )
            lines.append(
                f"- {pair}: **impossible on the LPV plant** (certificate) at {names}.{extra}"
            )
        elif above:
            names = ", ".join(f"{b['name']} ({cell(b['bound'])})" for b in above)
            what = "the LP's global optimum" if lpv else "the best achievable value found"
            lines.append(f"- {pair}: below {what} at {names}.")
        else:
            lines.append(f"- {pair}: at or above every run's bound: reachable in principle.")
    return lines


def limit_lines(results: dict[str, list[dict]], bounds: dict[str, dict]) -> list[str]:
    """The report's section on the physical limits of the cases in ``bounds``."""
    if not bounds:
        return []
    lines = [
        "## The physical limit of each run",
        "",
        "`morphsim bound` solves, for each run, the minimax optimal control through its morph:",
        "the smallest s with max |dV| <= s (m/s) and max |dH| <= s (m) over the run, any inputs",
        "held for 0.1 s within the actuator limits, from the perturbed trim at the first shape",
        "to the perturbed trim at the last (docs/bound.md). On the nonlinear plant it is",
        "CasADi multiple shooting with IPOPT from two starting guesses, and s is the best value",
        "*found*: a local optimum, so an upper estimate of the limit, not a lower bound. On the",
        "LPV plant it is a linear program, solved to its global optimum over 0.1 s inputs.",
        "replay/s is the plan flown in closed loop (time-varying LQR along it) on the FMU's",
        "stepper. The LPV plant's certificate of a law is the smallest factor t for which some",
        "input, free at every 2 ms step from the run's start with no end condition, keeps each",
        "of the law's published values (|dV|, |dH|, and in case 2 |dalpha| and |dq|) within t",
        "times that value: every controller that flies the plant at its 2 ms step is such an",
        "input, so above 1 no controller reaches the published values on that plant.",
        "",
        "Each law's distance to the limit is max(max |dV|, max |dH|) / s.",
        "",
    ]
    for case in sorted(bounds, key=lambda c: (c.endswith("_lpv"), c)):
        b = bounds[case]
        if case not in results:
            continue
        lines += [f"### {case}", "", limit_table(results[case], b), ""]
        preview = results.get(f"{case}_preview")
        if preview:
            lines += [
                f"The same runs in the preview mode (`morphsim run scenarios/{case}.toml --mode "
                "preview`: a plan through the commanded morph, re-planned in flight on the plant "
                "the controller learns; docs/controller_design.md):",
                "",
                limit_table(preview, b),
                "",
            ]
        lines += ["Published values:", ""]
        lines += [*published_against_limits(case, b), ""]
        lines += _grid_limited(bounds.get(case if case.endswith("_lpv") else f"{case}_lpv"))
    return lines


def _grid_limited(lpv: dict | None) -> list[str]:
    """Where the LPV plant's inputs never saturate, its plain certificate is about 0: with
    inputs at every 2 ms step the limit is about 0, and a bound over 0.1 s inputs is set by
    that grid (docs/bound.md)."""
    if not lpv:
        return []
    free = [r["name"] for r in lpv["runs"]
            if r["bound"] and r.get("certificate") is not None
            and r["certificate"] < 1e-3 * r["bound"]]  # fmt: skip
    if not free:
        return []
    return [
        f"At {', '.join(free)} the LPV plant's certificate is about 0: with an input at every",
        "2 ms step, V and h can be held almost exactly, so the bound over 0.1 s inputs is set",
        "by that grid (`python bench/bound_solve.py` halves it; docs/bound.md has the",
        "figures), and the laws' ratios there understate their distance from the limit.",
        "",
    ]


def _proved(bounds: dict, law: str) -> list[dict]:
    """The runs whose certificate puts the law's published values out of reach (> 1x)."""
    return [r for r in bounds["runs"] if ((r.get("certificates") or {}).get(law) or 0.0) > 1.0]


def _short(metric: str) -> str:
    return {"max_abs_dV_mps": "dV", "max_abs_dH_m": "dH", "max_abs_dalpha_deg": "dalpha",
            "max_abs_dq_degps": "dq"}[metric]  # fmt: skip


def limit_verdicts(bounds: dict[str, dict]) -> list[Verdict]:
    """Per published pair and plant: is it at or above every run's limit? Proved impossible
    (fail) only by a certificate; below the best value found, reported (info)."""
    out = []
    for (case, law), (dV, dH) in _PAIRS.items():
        for plant, key in (("nonlinear", case), ("LPV", f"{case}_lpv")):
            b = bounds.get(key)
            if not b:
                continue
            worst = max(dV, dH)
            runs = [r for r in b["runs"] if r["bound"] is not None]
            proved = _proved(b, law)
            above = [r for r in runs if r["bound"] > worst]
            top = max(runs, key=lambda r: r["bound"], default=None)
            measured = "no bound found" if top is None else (
                f"largest bound {cell(top['bound'])} ({top['name']}); "
                f"{len(above)} of {len(b['runs'])} runs' bounds above {cell(worst)}"
            )  # fmt: skip
            if proved:
                best = max(proved, key=lambda r: r["certificates"][law])
                passed, why = False, (
                    f"impossible on this plant: at {best['name']} no input keeps the published "
                    f"{', '.join(_short(k) for k in PUBLISHED_RUNS[case, law])} within "
                    f"{cell(best['certificates'][law])}x their values (certificate)"
                )  # fmt: skip
            elif above:
                passed, why = None, (
                    "below the best achievable value found (a local optimum, so not a proof)"
                    if plant == "nonlinear"
                    else "below the LP optimum over 0.1 s inputs, above the certificate"
                )  # fmt: skip
            else:
                passed, why = True, "at or above every run's limit: reachable in principle"
            out.append(
                Verdict(
                    f"{case.capitalize()} {law} published |dV| {cell(dV)} m/s, |dH| {cell(dH)} m "
                    f"against the physical limit ({plant} plant)",
                    "max of the pair at or above every run's bound s",
                    measured,
                    passed,
                    why,
                )
            )
    return out
