"""The report's noisy-sensor section: case 2 with `scenarios/case2_noise.toml`'s sensor noise,
flown in the paper mode and in the preview mode, run by run, and its verdicts."""

from __future__ import annotations

from morphsim.control.registry import AISMC
from morphsim.paper.tables import cell
from morphsim.paper.verdicts import Verdict
from morphsim.reports import table

__all__ = ["NOISE_CASE", "noise_lines", "noise_verdicts"]

#: The scenario the section flies, in both modes.
NOISE_CASE = "case2_noise"


def _worst(record: dict) -> float | None:
    m = record.get("metrics")
    if record["status"] != "ok" or not m:
        return None
    return max(m["max_abs_dV_mps"], m["max_abs_dH_m"])


def _by_run(results: dict[str, list[dict]]) -> tuple[list[str], list[str], dict]:
    """The variations, the laws and {(mode, law, variation): record}."""
    runs = {}
    for mode, key in (("paper", NOISE_CASE), ("preview", f"{NOISE_CASE}_preview")):
        for r in results.get(key) or []:
            runs[(mode, r["controller"], r["variation"])] = r
    variations = list(dict.fromkeys(v for _, _, v in runs))
    laws = list(dict.fromkeys(law for _, law, _ in runs))
    return variations, laws, runs


def noise_lines(results: dict[str, list[dict]]) -> list[str]:
    """The section: max(|dV|, |dH|) (m/s and m) per run in both modes, law by law."""
    variations, laws, runs = _by_run(results)
    if not runs:
        return []
    header = ["run"] + [f"{law} {mode}" for law in laws for mode in ("paper", "preview")]
    rows = []
    for v in variations:
        row = [v]
        for law in laws:
            for mode in ("paper", "preview"):
                r = runs.get((mode, law, v))
                worst = None if r is None else _worst(r)
                row.append("failed" if r is not None and worst is None else cell(worst))
        rows.append(row)
    return [
        "## Case 2 with noisy sensors, both modes",
        "",
        f"`scenarios/{NOISE_CASE}.toml`: case 2 with seeded white noise on every measurement",
        "(sigma_V 0.05 m/s, sigma_alpha = sigma_theta 0.02 deg, sigma_q 0.05 deg/s, sigma_h",
        "0.2 m; the Sensors FMU); the metrics measure the true states. max(|dV|, |dH|) per run,",
        "in the paper mode and in the preview mode (`--mode preview`):",
        "",
        table(header, rows),
        "",
    ]


def noise_verdicts(results: dict[str, list[dict]]) -> list[Verdict]:
    """Every preview run completes; AISMC-preview is no worse than paper-mode AISMC in every
    run."""
    variations, laws, runs = _by_run(results)
    if not any(mode == "preview" for mode, _, _ in runs):
        return []
    preview = [r for (mode, _, _), r in runs.items() if mode == "preview"]
    done = sum(_worst(r) is not None for r in preview)
    out = [
        Verdict(
            "noisy sensors: the preview mode completes",
            f"{len(preview)} of {len(preview)} runs",
            f"{done} of {len(preview)}",
            done == len(preview),
            "the law is fed a Kalman filter of the measurements on its estimated model",
        )
    ]
    law = AISMC.key
    if law in laws:
        worse = []
        for v in variations:
            a, b = runs.get(("paper", law, v)), runs.get(("preview", law, v))
            wa, wb = (None if a is None else _worst(a)), (None if b is None else _worst(b))
            if wb is None or (wa is not None and wb > wa):
                worse.append(v)
        ratios = [
            _worst(runs[("preview", law, v)]) / _worst(runs[("paper", law, v)])
            for v in variations
            if v not in worse and _worst(runs.get(("paper", law, v)) or {"status": ""})
        ]
        out.append(
            Verdict(
                f"noisy sensors: {AISMC.display_name}-preview against paper-mode "
                f"{AISMC.display_name}",
                "no worse in every run",
                f"worse in {len(worse)} of {len(variations)}"
                + (f" ({', '.join(worse)})" if worse else "")
                + (f"; preview/paper {cell(min(ratios))} to {cell(max(ratios))}" if ratios else ""),
                not worse,
                "run by run, max(|dV|, |dH|)",
            )
        )
    return out
