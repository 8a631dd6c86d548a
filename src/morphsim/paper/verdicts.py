"""The report's verdicts: each claim of the paper judged against its target from our runs (the
L2 gain of the design, case 1 and case 2), with what was measured and why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from morphsim.control.registry import AISMC, HINF, ISMC, LAWS
from morphsim.paper.published import PAPER_CASE1_AISMC, PAPER_RATIOS
from morphsim.paper.tables import cell, paired_table
from morphsim.reports import table

__all__ = ["SETTLED", "Verdict", "verdict_table", "verdicts"]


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


#: The settling bands of docs/scenarios.md, for the sentences.
SETTLED = "final |dV| < 0.01 m/s and |dH| < 0.01 m"


def _ranking(ok: dict[str, dict], rank: dict[str, list[str]], key: str) -> str:
    return " < ".join(f"{n} {cell(ok[n][key])}" for n in rank[key])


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
                f"{cell(a['max_abs_dV_mps'])} vs "
                f"{cell(ism['max_abs_dV_mps'])} m/s, {cell(a['max_abs_dH_m'])} vs "
                f"{cell(ism['max_abs_dH_m'])} m",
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
                f"{cell(a['max_abs_dV_mps'])} m/s, {cell(a['max_abs_dH_m'])} m",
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
                    f"{cell(a[key])} / {cell(h[key])} {unit} = {cell(ratio)}",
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
        f"largest {cell(design['gamma_verified'])}"
    )
    band = (design.get("verification") or {}).get("band") or {}
    if band.get("gamma_max_outside_band") is not None:
        lam = band.get("sweep_ratio_range") or [math.nan, math.nan]
        measured += (
            f"; on the 4x denser grid, outside the band along the curve "
            f"(lambda {cell(lam[0])}-{cell(lam[1])}): "
            f"{cell(band['gamma_max_outside_band'])}"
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


def _loop_verdicts(design: dict | None, preview: dict | None) -> list[Verdict]:
    """The flown loop along the morph: the paper mode's known limit next to the singular
    curve, and the preview mode's loop along its plans (``morphsim design``'s checks)."""
    out = []
    paths = ((design or {}).get("verification") or {}).get("paths") or {}
    if paths:
        total = sum(p["points"] for p in paths.values())
        avoidable = sum(p["unstable_avoidable"] for p in paths.values())
        forced = sum(p["unstable_forced_by_the_curve"] for p in paths.values())
        hit = sum(1 for p in paths.values() if p["unstable"])
        out.append(
            Verdict(
                "paper mode: the loop along the morph (known limit)",
                "A + B K(p) stable at every sample, 17 plants",
                f"unstable at {forced + avoidable} of {total} samples on {hit} of "
                f"{len(paths)} plants ({forced} where the curve forces it, {avoidable} next "
                "to it)",
                None,
                "the gains follow the trim of the current shape, singular on the curve the "
                "morph crosses: the limit the preview mode exists to pass",
            )
        )
    if preview:
        plants = preview["plants"]
        total = sum(p["points"] for p in plants.values())
        unstable = sum(p["unstable_avoidable"] for p in plants.values())
        forced = sum(p["unstable_forced_by_the_curve"] for p in plants.values())
        low = sum(p["below_damping"] for p in plants.values())
        out.append(
            Verdict(
                "preview mode: the loop along its plans",
                f"stable, damping >= {preview['damping_required']}, 17 plants",
                f"{unstable} of {total} samples unstable where avoidable ({forced} forced), "
                f"{low} damped below {preview['damping_required']}",
                not preview["failures"],
                _preview_why(plants) if preview["failures"] else "every sample",
            )
        )
    return out


def _preview_why(plants: dict[str, dict]) -> str:
    """Where the preview loop misses, from the check's own counts."""
    near = sorted(n for n, p in plants.items() if p["unstable_avoidable"])
    wide = sorted(n for n, p in plants.items() if p["below_damping"] > p["points"] / 2)
    text = (
        f"the paper's K(p) about the plan: unstable for a few samples next to the curve on "
        f"{len(near)} plants"
    )
    if wide:
        text += f"; damped below the sector on most of the window on {', '.join(wide)}"
    return text + " (docs/controller_design.md)"


def verdicts(
    results: dict[str, list[dict]], design: dict | None = None, preview: dict | None = None
) -> list[Verdict]:
    """The report's acceptance lines, each judged against its target."""
    return [
        *_gamma_verdict(design),
        *_loop_verdicts(design, preview),
        *_case1_verdicts(results["case1"]),
        *_case2_verdicts(results["case2"]),
    ]


def verdict_table(items: list[Verdict]) -> str:
    return table(["claim", "target", "measured", "verdict", "why"], [v.row() for v in items])
