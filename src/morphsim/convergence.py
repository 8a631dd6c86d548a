"""Step convergence of a scenario: run it at its communication step h and at h / 2, compare.

Each reported metric must change by less than 5 % of its value at h, or by less than an
absolute floor (:data:`STEP_FLOORS`), fixed here from each metric's resolution:

* ``max_abs_dV_mps`` 1e-4 m/s (the paper prints 0.0004 m/s), ``max_abs_dH_m`` 1e-3 m,
  ``max_abs_dalpha_deg`` 1e-3 deg, ``max_abs_dq_degps`` 1e-2 deg/s, ``control_effort`` 1e-6;
* ``chattering_index`` 0.1 deg, ``saturation_time_s`` 0.01 s (five 2 ms samples: saturation
  is counted in whole steps and each episode's ends move by up to a step);
* ``settling_time_s``: a threshold crossing of a slowly decaying deviation, so its resolution
  is that of its own definition. The floor is the larger shift of the settling time (at h) when
  the bands are moved by 5 % either way: a step change that moves it less is below what the
  metric resolves.

The controllers keep their sample period (a discrete-time design); the halved step refines the
plant integration and the exchange between the FMUs.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from morphsim.analysis.metrics import METRIC_KEYS
from morphsim.scenario import CONTROLLER_FMUS, Scenario
from morphsim.util import atomic_write

__all__ = ["BAND_SHIFT", "RELATIVE_TOLERANCE", "STEP_FLOORS", "compare", "step_convergence"]

RELATIVE_TOLERANCE = 0.05
STEP_FLOORS = {
    "max_abs_dV_mps": 1e-4,
    "max_abs_dH_m": 1e-3,
    "max_abs_dalpha_deg": 1e-3,
    "max_abs_dq_degps": 1e-2,
    "control_effort": 1e-6,
    "chattering_index": 0.1,
    "saturation_time_s": 0.01,
}
#: Relative shift of the settling bands that sets the settling time's floor.
BAND_SHIFT = 0.05


def compare(coarse: dict, fine: dict, floors: dict[str, float]) -> dict[str, dict]:
    """Per metric: the values at h and h / 2, the change, the allowance and the verdict."""
    out = {}
    for key in METRIC_KEYS:
        a, b = coarse[key], fine[key]
        allowed = max(RELATIVE_TOLERANCE * abs(a), floors[key])
        change = abs(b - a)
        out[key] = {
            "h": a,
            "h/2": b,
            "change": change,
            "relative_change": change / abs(a) if a else (0.0 if b == a else math.inf),
            "floor": floors[key],
            "converged": change <= allowed,
        }
    return out


def step_convergence(
    scenario: Scenario,
    fmu_dir: str | Path,
    out_dir: str | Path,
    workers: int = 1,
    step: float | None = None,
) -> dict:
    """Run ``scenario`` at ``step`` (default its own) and at half of it; compare every metric.

    Writes ``out_dir/h`` and ``out_dir/h_half`` (each a :func:`run_scenario` folder) and
    ``out_dir/convergence.json``. Returns ``{"step_s", "runs": [...], "converged"}``; a run
    converges when it completes at both steps and every metric passes.
    """
    from morphsim.runner import measure_csv, run_scenario

    out_dir = Path(out_dir)
    h = step or scenario.step_s
    coarse = run_scenario(scenario, fmu_dir, out_dir / "h", workers=workers, step=h, figures=False)
    fine = run_scenario(
        scenario, fmu_dir, out_dir / "h_half", workers=workers, step=h / 2, figures=False
    )
    runs = []
    for run, a, b in zip(scenario.runs(), coarse, fine, strict=True):
        record = {"name": run.name, "status": (a["status"], b["status"])}
        if a["status"] == "ok" and b["status"] == "ok":
            fmu = Path(fmu_dir) / f"{CONTROLLER_FMUS[run.controller]}.fmu"
            shifted = [
                measure_csv(a["csv"], run, fmu, 1.0 + s)["settling_time_s"]
                for s in (-BAND_SHIFT, BAND_SHIFT)
            ]
            ts = a["metrics"]["settling_time_s"]
            floors = {**STEP_FLOORS, "settling_time_s": max(abs(x - ts) for x in shifted)}
            record["metrics"] = compare(a["metrics"], b["metrics"], floors)
            record["converged"] = all(m["converged"] for m in record["metrics"].values())
        else:
            record["converged"] = False
            record["error"] = a.get("error") or b.get("error")
        runs.append(record)
    summary = {
        "scenario": scenario.name,
        "step_s": h,
        "runs": runs,
        "converged": all(r["converged"] for r in runs),
    }
    path = out_dir / "convergence.json"
    atomic_write(path, json.dumps(summary, indent=2))
    return summary
