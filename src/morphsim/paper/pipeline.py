"""The main job's pipeline: the design (cached), the FMUs (built by the repository's
``build_fmus.py``), the five scenarios, the trim along the case-2 morphs, and the report.
"""

from __future__ import annotations

import importlib.util
import json
import time
from pathlib import Path

from morphsim.paper.report import write_report
from morphsim.util import atomic_write

__all__ = ["BOUND_CASES", "PREVIEW_CASES", "ROOT", "load_build_fmus", "paper_bounds", "run_paper",
           "trim_feasibility"]  # fmt: skip

#: The cases whose runs the report sets against their physical limit (``morphsim bound``), in
#: the order they are solved: case 1's one run is case 2's nominal one, read from the cache.
BOUND_CASES = ("case2", "case1", "case2_lpv", "case1_lpv")
#: The cases the report also flies in the preview mode (docs/controller_design.md).
PREVIEW_CASES = ("case1", "case2")

#: The source checkout: this file is src/morphsim/paper/pipeline.py.
ROOT = Path(__file__).resolve().parents[3]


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


def _bound_line(case: str, run) -> str:
    s = "not found" if run.bound is None else f"s = {run.bound:.4g}"
    how = "cached" if run.cached else f"{run.solve_time_s:.0f} s"
    return f"{case} bound {run.name}: {s}, {run.status} ({how})" + (
        f": {run.error}" if run.error else ""
    )


def paper_bounds(out: Path, workers: int, say, timings: dict) -> dict[str, dict]:
    """The bound of every run of :data:`BOUND_CASES` (cached: a repeat takes seconds), in
    ``out/<case>/bounds``; a case whose bounds fail is logged and left out of the report."""
    from morphsim.bounds import bound_scenario
    from morphsim.errors import MorphsimError
    from morphsim.paper.limits import certificate_targets
    from morphsim.scenario import load_scenario

    bounds = {}
    for case in BOUND_CASES:
        t = time.perf_counter()
        scenario = load_scenario(ROOT / "scenarios" / f"{case}.toml")
        targets = certificate_targets(case.removesuffix("_lpv"))
        with say.stage(f"{case}: the physical limit of each run"):
            try:
                bounds[case] = bound_scenario(
                    scenario, out / case / "bounds", workers, out / "fmus",
                    progress=lambda r, c=case: say.log(_bound_line(c, r)), targets=targets,
                )  # fmt: skip
            except (MorphsimError, OSError) as e:
                say.log(f"{case}: no bounds: {e}")
                continue
        missed = [r["name"] for r in bounds[case]["runs"] if not r["converged"]]
        if missed:
            say.log(f"{case}: no bound found for {', '.join(missed)}")
        timings[f"{case} bounds ({workers} workers)"] = time.perf_counter() - t
    return bounds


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
    summary = saved_design(design, key) or {}
    if summary.get("verification"):  # the preview loop along its plans (morphsim design's)
        from morphsim.design.controllers import ControllerConfig
        from morphsim.plans import preview_check

        t = time.perf_counter()
        with say.stage("the preview loop along its plans for the 17 case-2 plants"):
            preview_check(parameters, design, key,
                          ControllerConfig().verify_damping, workers, say)  # fmt: skip
        timings["preview loop check"] = time.perf_counter() - t
    t = time.perf_counter()
    with say.stage(f"FMUs in {out / 'fmus'}"):
        built = load_build_fmus().build_all(out / "fmus", design)
    fresh = [Path(r["fmu"]).name for r in built if r["status"] == "built"]
    notes["FMUs"] = f"built {', '.join(fresh)}" if fresh else "all up to date, reused"
    say.log(f"FMUs: {notes['FMUs']}")
    timings["FMUs"] = time.perf_counter() - t
    results = {}

    def fly(scenario, note: str = "") -> None:
        """The scenario's runs into ``results`` and ``out/<name>``, timed."""
        t = time.perf_counter()
        with say.stage(f"{scenario.name}: {len(scenario.runs())} runs on {workers} workers"):
            results[scenario.name] = run_scenario(
                scenario, out / "fmus", out / scenario.name, workers=workers, progress=say,
                result_format=result_format,
            )  # fmt: skip
        timings[f"{scenario.name} ({workers} workers{note})"] = time.perf_counter() - t

    from morphsim.paper.commands import COMMANDS_CASE

    for case in ("case1", "case1_1ms", "case2", "case1_lpv", "case2_lpv", COMMANDS_CASE):
        fly(load_scenario(ROOT / "scenarios" / f"{case}.toml"))
    for case in PREVIEW_CASES:  # the preview mode beside the paper's, against the same bounds
        scenario = load_scenario(ROOT / "scenarios" / f"{case}.toml")
        fly(scenario.overridden(mode="preview"), ", its plan included")
    from morphsim.paper.noise import NOISE_CASE

    noisy = load_scenario(ROOT / "scenarios" / f"{NOISE_CASE}.toml")
    for scenario in (noisy, noisy.overridden(mode="preview")):  # noisy sensors, both modes
        fly(scenario)
    bounds = paper_bounds(out, workers, say, timings)
    t = time.perf_counter()
    with say.stage("trim along the 17 case-2 morphs"):
        feasibility = trim_feasibility(load_scenario(ROOT / "scenarios" / "case2.toml"))
    timings["trim along the case-2 morphs"] = time.perf_counter() - t
    from morphsim.analysis.path_trim import singular_crossings

    case1_morph = load_scenario(ROOT / "scenarios" / "case1.toml").runs()[0].schedule()
    report = write_report(out, results, timings, feasibility, notes=notes,
                          crossings=singular_crossings(case1_morph), bounds=bounds)  # fmt: skip
    say.log(f"report: {report}")
    summary = {
        "report": str(report),
        "timings": timings,
        "notes": notes,
        "trim_feasibility": feasibility,
        "bounds": bounds,
        **results,
    }
    atomic_write(out / "paper.json", json.dumps(summary, indent=2, default=str))
    return summary
