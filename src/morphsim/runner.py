"""Run a scenario: export each run as SSP, co-simulate it with :mod:`morphsim.cosim` in
worker processes, and measure it (:mod:`morphsim.analysis.metrics`).

pythonfmu FMUs serialize on the GIL within one process, so runs go to separate processes
(spawned, so that each worker starts clean). A failed run is recorded with its error and its
partial results; the others go on. The metrics use the trim tables of the design artefact that
the controller FMU itself carries, so the measure and the controller agree.
"""

from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from morphsim.analysis.metrics import (
    BAND_H_M,
    BAND_V_MPS,
    command_metrics,
    departure,
    run_metrics,
    unsettled_commands,
)
from morphsim.errors import InputError
from morphsim.fmu_resources import design_of  # re-exported
from morphsim.run_tables import RESULT_FORMATS, RunTable, write_run  # the last two re-exported
from morphsim.scenario import CONTROLLER_FMUS, Scenario, export_ssp
from morphsim.util import atomic_write

__all__ = [
    "DEVIATION_COLUMNS",
    "MEASURED_COLUMNS",
    "RESULT_FORMATS",
    "design_of",
    "measure",
    "measure_csv",
    "run_scenario",
    "with_deviations",
    "write_run",
]


#: Columns the runner adds to every table: the deviations the metrics are about.
DEVIATION_COLUMNS = ("dV_mps", "dH_m")


def with_deviations(result, V_ref_mps, h_ref_m):
    """``result`` with ``dV_mps = V - V_ref`` and ``dH_m = h - h_ref`` appended (a new result;
    the commands constants, or arrays at the result's times)."""
    from dataclasses import replace

    if not {"aircraft.V_mps", "aircraft.h_m"} <= set(result.columns):
        return result
    extra = np.column_stack(
        [result.column("aircraft.V_mps") - V_ref_mps, result.column("aircraft.h_m") - h_ref_m]
    )
    values = np.hstack([result.values.reshape(len(result.times), -1), extra])
    changes = {"columns": [*result.columns, *DEVIATION_COLUMNS], "values": values}
    if result.types:  # the FMI type of each column
        changes["types"] = [*result.types, *("Real" for _ in DEVIATION_COLUMNS)]
    return replace(result, **changes)


def measure_csv(csv: str | Path, run, controller_fmu: str | Path, band_scale: float = 1.0) -> dict:
    """The metrics of a completed run from its CSV, with the settling bands scaled."""
    return measure(RunTable(csv), run, design_of(Path(controller_fmu)), band_scale)


#: The columns of a run's table that :func:`measure` reads (theta besides, for the record): a
#: run that only needs its metrics records these (a sweep's runs do).
MEASURED_COLUMNS = (
    "aircraft.V_mps",
    "aircraft.alpha_deg",
    "aircraft.q_degps",
    "aircraft.theta_deg",
    "aircraft.h_m",
    "controller.elevator_deg",
    "controller.throttle_pct",
    "schedule.sweep_ratio",
    "schedule.span_ratio",
)


def measure(result, run, data, band_scale: float = 1.0, trims: np.ndarray | None = None) -> dict:
    """The metrics (:func:`~morphsim.analysis.metrics.run_metrics`) of a completed co-simulation
    ``result`` of ``run``, with the trims of the controller data ``data``; it reads the
    :data:`MEASURED_COLUMNS`. ``trims``: ``data.trims`` at the run's recorded shapes, when the
    caller has them already (runs of one morph share them)."""
    c = result.column
    commands = run.commands(data.V0_mps, data.h0_m) if "reference" in run.parameters else None
    V_ref, h_ref = commands(result.times) if commands else (data.V0_mps, data.h0_m)
    if trims is None:
        trims = data.trims(c("schedule.sweep_ratio"), c("schedule.span_ratio"))
    deg = 180.0 / np.pi
    sched = run.parameters["schedule"]
    start = float(sched.get("start_time_s", 10.0))
    end = start + float(sched.get("duration_s", 10.0))
    ctl = run.parameters["controller"]
    metrics = run_metrics(
        result.times,
        c("aircraft.V_mps"),
        c("aircraft.h_m"),
        c("aircraft.alpha_deg"),
        c("aircraft.q_degps"),
        c("controller.elevator_deg"),
        c("controller.throttle_pct"),
        trims[:, 0] * deg,
        trims[:, 1] * deg,
        trims[:, 2],
        V_ref_mps=V_ref,
        h_ref_m=h_ref,
        morph_start_s=start,
        morph_end_s=end,
        elevator_limits_deg=(ctl.get("elevator_min_deg", -25.0), ctl.get("elevator_max_deg", 25.0)),
        throttle_limits_pct=(ctl.get("throttle_min_pct", 0.0), ctl.get("throttle_max_pct", 100.0)),
        band_V_mps=BAND_V_MPS * band_scale,
        band_h_m=BAND_H_M * band_scale,
    )
    if commands:
        metrics.update(command_metrics(result.times, c("aircraft.V_mps"), c("aircraft.h_m"),
                                       commands))  # fmt: skip
    return metrics


def _execute(ssp: str, table: str, step: float, run, controller_fmu: str, fmt: str = "csv"):
    """One run in a worker: co-simulate, write its table (with the deviation columns) and
    metadata, measure. A failed run keeps its table up to the failure."""
    from morphsim.cosim.execution import run as cosim_run

    try:
        result = cosim_run(ssp, step=step)
        data = design_of(Path(controller_fmu))
        refs = (data.V0_mps, data.h0_m)
        if "reference" in run.parameters:  # the command at each recorded time
            refs = run.commands(*refs)(result.times)
        result = with_deviations(result, *refs)
        path = str(write_run(result, table, fmt))
    except Exception as exc:
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "metrics": None}
    # "csv" is the table's path whatever its format (the key predates npz).
    record = {
        "status": result.status,
        "error": result.error,
        "metrics": None,
        "wall_time_s": result.wall_time_s,
        "csv": path,
    }
    if result.status == "ok":
        try:
            record["metrics"] = measure(result, run, data)
        except Exception as exc:
            record.update(status="failed", error=f"metrics: {exc}")
        else:
            # Completed but out of control: failed, with the metrics kept for inspection.
            departed = departure(record["metrics"]) or unsettled_commands(record["metrics"])
            if departed:
                record.update(status="failed", error=departed)
    return record


def _worker_init() -> None:
    """Workers leave at once (:func:`morphsim.util.exit_now`) when the pool stops them: their
    results are sent by then, and an FMU with pythonfmu's prebuilt binary corrupts the heap in
    its exit-time teardown (docs/fmus.md)."""
    import atexit

    from morphsim.util import exit_now

    atexit.register(exit_now, 0)


def run_scenario(
    scenario: Scenario,
    fmu_dir: str | Path,
    out_dir: str | Path,
    workers: int = 1,
    step: float | None = None,
    progress=None,
    figures: bool = True,
    result_format: str = "csv",
) -> list[dict]:
    """Every run of ``scenario``; returns one record per run, in the scenario's order.

    ``progress``: a report function ``(label, done, total)`` (:mod:`morphsim.progress`), True
    for the default reporter on stderr (a bar in a terminal, log lines otherwise), False or
    None for none.

    Writes ``out_dir/ssp/*.ssp`` (the systems), ``out_dir/runs/*.csv`` or ``*.npz``
    (``result_format``, :data:`RESULT_FORMATS`; every FMU output plus ``dV_mps`` and ``dH_m``)
    with a ``.json`` of metadata beside each, and
    ``out_dir/results.json`` (all records), each atomically, then (``figures``) the states,
    controls and envelope figures into ``out_dir/figures``. A scenario that commands a
    reference adds ``out_dir/step_responses.md``, the step-response figures of each run
    (:mod:`morphsim.analysis.step_responses`), and its figure.
    """
    if result_format not in RESULT_FORMATS:
        raise InputError(
            f"result format {result_format!r} is not one of {', '.join(RESULT_FORMATS)}"
        )
    out_dir = Path(out_dir)
    step = step or scenario.step_s
    pairs = export_ssp(scenario, fmu_dir, out_dir / "ssp", step_s=step)
    (out_dir / "runs").mkdir(parents=True, exist_ok=True)
    jobs = []
    for run, ssp in pairs:
        fmu = Path(fmu_dir) / f"{CONTROLLER_FMUS[run.controller]}.fmu"
        jobs.append(
            (
                str(ssp),
                str(out_dir / "runs" / f"{run.name}.{result_format}"),
                step,
                run,
                str(fmu),
                result_format,
            )
        )
    from morphsim.progress import report_function

    report = report_function(progress)
    label = f"{scenario.name}: runs ({workers} worker{'s' if workers > 1 else ''})"
    records: list[dict | None] = [None] * len(jobs)
    report(label, 0, len(jobs))
    if workers <= 1:
        for i, job in enumerate(jobs):
            records[i] = _execute(*job)
            report(label, i + 1, len(jobs))
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_worker_init) as pool:
            futures = {pool.submit(_execute, *job): i for i, job in enumerate(jobs)}
            for done, future in enumerate(as_completed(futures), start=1):
                i = futures[future]
                try:
                    records[i] = future.result()
                except Exception as exc:
                    records[i] = {"status": "failed", "error": f"worker: {exc}", "metrics": None}
                report(label, done, len(jobs))
    out = []
    for (run, _), record in zip(pairs, records, strict=True):
        out.append(
            {"name": run.name, "controller": run.controller, "variation": run.variation, **record}
        )
    path = out_dir / "results.json"
    atomic_write(
        path, json.dumps({"scenario": scenario.name, "step_s": step, "runs": out}, indent=2)
    )
    if figures:
        from morphsim.analysis.run_figures import scenario_figures

        morph = scenario.runs()[0].schedule() if out else None
        window = (morph.start_s, morph.start_s + morph.duration_s) if morph else None
        scenario_figures(out, out_dir / "figures", scenario=scenario.name, window=window)
    if any("reference" in run.parameters for run, _ in pairs):
        _step_responses(scenario, pairs, out, out_dir, fmu_dir, figures)
    return out


def _step_responses(scenario, pairs, records, out_dir: Path, fmu_dir, figures: bool) -> Path:
    """``out_dir/step_responses.md`` (and with ``figures`` the figure of the commanded
    channels, ``figures/step_responses.png``) of a commanded scenario's completed runs."""
    from morphsim.analysis.step_responses import (
        FIGURE,
        step_response_figure,
        step_response_lines,
    )

    drawn = None
    if figures:
        entries, designs = [], {}  # one read of each controller FMU's design
        for (run, _), record in zip(pairs, records, strict=True):
            if record["status"] != "ok" or not record.get("csv"):
                continue
            if run.controller not in designs:
                fmu = Path(fmu_dir) / f"{CONTROLLER_FMUS[run.controller]}.fmu"
                designs[run.controller] = design_of(fmu)
            data = designs[run.controller]
            t = RunTable(record["csv"])
            entries.append((record, t.times, t.column("aircraft.V_mps"), t.column("aircraft.h_m"),
                            run.commands(data.V0_mps, data.h0_m)))  # fmt: skip
        if step_response_figure(entries, out_dir / "figures" / FIGURE) is not None:
            drawn = f"figures/{FIGURE}"
    lines = [f"# {scenario.name}: step responses", "", *step_response_lines(records, drawn)]
    path = out_dir / "step_responses.md"
    atomic_write(path, "\n".join(lines))
    return path
