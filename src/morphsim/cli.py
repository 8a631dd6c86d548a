"""The ``morphsim`` command line.

``morphsim paper`` is the main job (design, FMUs, the paper's case 1 and case 2, the report).
The other subcommands expose its steps and tools: ``trim`` and ``linearize`` at one shape,
``reproduce`` and ``calibrate`` for the published numbers, ``envelope`` and ``openloop`` maps,
``design-model`` and ``design`` for the pipeline, ``simulate`` in process, ``build-fmus``,
``export-ssp``, ``run``, ``check-steps`` and ``sweep`` for scenarios through the FMUs, and
``cosim`` for any SSP system. ``morphsim COMMAND --help`` documents each option.

Bad arguments exit with status 2 and bad files or failed computations with status 1, each with
one line on stderr that names the value or the file and what is wrong. Progress goes to stderr
(:mod:`morphsim.progress`), results and ``--json`` to stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from morphsim import __version__
from morphsim.aircraft.parameters import SPAN_RATIO_RANGE, SWEEP_RATIO_RANGE
from morphsim.control.registry import LAWS


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, without the usage block."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def _ranged_float(name: str, low: float, high: float):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} is not a number; valid range [{low:g}, {high:g}]"
            ) from None
        if not math.isfinite(value) or not (low <= value <= high):
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} is outside the valid range [{low:g}, {high:g}]"
            )
        return value

    return parse


def _ranged_int(name: str, low: int, high: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = low - 1
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} is not an integer in [{low}, {high}]"
            )
        return value

    return parse


_grid_size = _ranged_int("grid size", 2, 401)


def _add_point_arguments(p: argparse.ArgumentParser, required: bool = True) -> None:
    p.add_argument(
        "--sweep",
        type=_ranged_float("sweep ratio lambda", *SWEEP_RATIO_RANGE),
        required=required,
        metavar="LAMBDA",
        help="sweep ratio Lambda/45 deg, [0, 1]",
    )
    p.add_argument(
        "--span",
        type=_ranged_float("span ratio xi", *SPAN_RATIO_RANGE),
        required=required,
        metavar="XI",
        help="span ratio Delta/l1, [0, 0.8]",
    )
    p.add_argument(
        "--V",
        dest="V_mps",
        type=_ranged_float("airspeed V (m/s)", 50.0, 350.0),
        default=None,
        help="airspeed, m/s (default 170.15)",
    )
    p.add_argument(
        "--h",
        dest="h_m",
        type=_ranged_float("altitude h (m)", 0.0, 20000.0),
        default=None,
        help="altitude, m (default 9144)",
    )
    p.add_argument("--params", default=None, help="parameter file (default: the shipped one)")


def _flight(args) -> dict:
    from morphsim.aircraft.trim import H0_M, V0_MPS

    return {
        "V_mps": V0_MPS if args.V_mps is None else args.V_mps,
        "h_m": H0_M if args.h_m is None else args.h_m,
    }


def _params(args):
    from morphsim.aircraft.parameters import load_parameters

    return load_parameters(getattr(args, "params", None))


def _cmd_trim(args) -> int:
    from morphsim.aircraft.trim import trim

    point = trim(_params(args), args.sweep, args.span, **_flight(args))
    s = point.summary()
    if args.json:
        keys = (
            "alpha_deg",
            "theta_deg",
            "elevator_deg",
            "throttle_pct",
            "V_mps",
            "h_m",
            "residual",
            "sweep_ratio",
            "span_ratio",
            "iterations",
            "converged",
        )
        print(json.dumps({k: s[k] for k in keys}))
    else:
        print(
            f"trim at (lambda, xi) = ({args.sweep:g}, {args.span:g}), "
            f"V = {s['V_mps']:g} m/s, h = {s['h_m']:g} m"
        )
        print(f"  alpha = theta  {s['alpha_deg']:9.4f} deg")
        print(f"  elevator       {s['elevator_deg']:9.4f} deg")
        print(f"  throttle       {s['throttle_pct']:9.4f} %")
        print(
            f"  residual       {s['residual']:9.2e} (max |xdot|, converged in "
            f"{s['iterations']} Newton steps)"
        )
    return 0


def _cmd_linearize(args) -> int:
    from morphsim.aircraft.linearize import linearize

    model = linearize(_params(args), args.sweep, args.span, **_flight(args))
    if args.json:
        print(json.dumps(model.to_json()))
    else:
        with np.printoptions(precision=5, suppress=True, linewidth=120):
            print(f"x = {list(model.state)}, u = {list(model.input)} (SI, rad, throttle in %)")
            print("A =")
            print(model.A)
            print("B =")
            print(model.B)
    return 0


def _cmd_reproduce(args) -> int:
    from morphsim.aircraft.calibration import comparison_table, consistency_report
    from morphsim.reports import markdown_table, update_marked_block

    params = _params(args)
    rows = comparison_table(params)
    result = {"comparison": rows, "consistency": consistency_report(params)}
    if args.update_doc:
        update_marked_block(args.update_doc, "comparison", markdown_table(rows))
    if args.json:
        print(json.dumps(result, default=float))
        return 0
    print(
        "Paper Table 3 and (A.1)-(A.2) against the model (docs/aircraft_model.md explains each row)"
    )
    print(markdown_table(rows))
    print()
    print("Why some published numbers cannot all hold:")
    for key, value in result["consistency"].items():
        print(f"  {key:40s} {value:.6g}" if isinstance(value, float) else f"  {key:40s} {value}")
    return 0


def _cmd_calibrate(args) -> int:
    from morphsim.aircraft.calibration import calibrate, comparison_table, variables_of
    from morphsim.aircraft.parameters import load_parameters, save_parameters
    from morphsim.reports import markdown_table

    fitted = calibrate()
    shipped = load_parameters(args.params)
    a, b = variables_of(fitted), variables_of(shipped)
    worst = max(abs(a[k] - b[k]) / max(abs(b[k]), 1e-12) for k in a)
    if args.out:
        save_parameters(fitted, args.out)
    if args.json:
        print(json.dumps({"variables": a, "max_relative_change_vs_shipped": worst}))
        return 0
    for k in a:
        print(f"  {k:28s} {a[k]:12.6g}   (shipped {b[k]:.6g})")
    print(f"max relative difference from the shipped parameter file: {worst:.2e}")
    print(markdown_table(comparison_table(fitted)))
    return 0


def _cmd_envelope(args) -> int:
    from morphsim.analysis.envelope import (
        envelope_maps,
        plot_eigenvalue_map,
        plot_trim_maps,
        singular_curve_report,
    )

    params = _params(args)
    maps = envelope_maps(params, args.n_sweep, args.n_span)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        plot_trim_maps(maps, out / "trim_map.png"),
        plot_eigenvalue_map(maps, out / "eigenvalue_map.png"),
    ]
    summary = {**maps.summary(), "singular_curve": singular_curve_report(params)}
    (out / "envelope.json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps({**summary, "figures": [str(p) for p in paths]}))
    else:
        for key, value in summary.items():
            if key not in ("outside_limits", "singular_curve"):
                print(f"  {key:34s} {value}")
        print("  trim outside the actuator limits at (lambda, xi, elevator_deg):")
        for row in summary["outside_limits"]:
            print(f"    ({row[0]:.2f}, {row[1]:.2f})  {row[2]:10.1f}")
        print("  on the curve C_La C_Mde = C_Lde C_Ma: C_M a bounded trim needs vs the model's")
        for r in summary["singular_curve"]:
            need = (
                "impossible (C_M > 0)"
                if r["chord_needed_m"] is None
                else (f"chord {r['chord_needed_m']:.2f} m")
            )
            print(
                f"    xi {r['span_ratio']:.2f} lambda {r['sweep_ratio']:.3f}: "
                f"{r['CM_needed_for_bounded_trim']:+.4f} vs {r['CM_from_masses_and_chord']:+.4f}"
                f" -> {need} (model {r['model_chord_m']:.2f} m), or area "
                f"{r['area_needed_m2']:.2f} m^2 (model {r['model_area_m2']:.2f})"
            )
        for p in paths:
            print(f"wrote {p}")
    return 0


def _cmd_openloop(args) -> int:
    from morphsim.analysis import openloop

    checks = openloop.run_cases(_params(args), args.dt)
    rows = openloop.summary(checks)
    figure = None
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        figure = str(openloop.plot(checks, Path(args.out) / "openloop.png"))
    if args.json:
        print(
            json.dumps(
                {"deviation": "dV = 1 m/s, dalpha = 0.5 deg", "cases": rows, "figure": figure}
            )
        )
        return 0
    print("open loop from dV = 1 m/s, dalpha = 0.5 deg, trim controls held: nonlinear vs linear")
    print("max |error| / max |deviation| per state (and max |error| in m/s, deg, deg/s, deg, m)")
    print(
        f"{'(lambda, xi)':>13s} {'horizon':>8s} "
        + " ".join(f"{s:>17s}" for s in openloop.STATE_LABELS)
    )
    for r in rows:
        cells = " ".join(
            f"{100 * r['relative_error'][s]:6.2f}% ({r['max_abs_error'][s]:7.1e})"
            for s in openloop.STATE_LABELS
        )
        print(f"({r['sweep_ratio']:4.2f}, {r['span_ratio']:4.2f}) {r['horizon_s']:7.1f}s {cells}")
    if figure:
        print(f"wrote {figure}")
    return 0


def _pair(name: str, low: int, high: int):
    def parse(text: str) -> tuple[int, int]:
        parts = text.replace("x", ",").split(",")
        try:
            values = tuple(int(v) for v in parts)
        except ValueError:
            values = ()
        if len(values) != 2 or not all(low <= v <= high for v in values):
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} must be two integers in [{low}, {high}], like 4,3"
            )
        return values

    return parse


def _cmd_design_model(args) -> int:
    from morphsim.analysis.weights import plot_weights
    from morphsim.design.model import DesignConfig, build_design_model, save_design_model

    config = DesignConfig(
        n_sweep=args.grid[0],
        n_span=args.grid[1],
        keep=args.keep,
        hull=args.hull,
        fit_degrees=args.degrees,
    )
    cache = None if not args.no_cache else Path(args.out) / ".nocache"
    model = build_design_model(_params(args), config, cache_dir=cache)
    npz, summary_path = save_design_model(model, args.out)
    figure = plot_weights(
        model.tp.grids, model.tp.weights, Path(args.out) / "tp_weights.png", hull=config.hull
    )
    summary = {
        **model.summary,
        "artefact": str(npz),
        "summary_file": str(summary_path),
        "weights_figure": str(figure),
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    for key in (
        "grid",
        "vertices",
        "tp_error_max",
        "tp_error_mean",
        "tp_error_max_trimmed_points",
        "fit_degrees",
        "fit_error_max",
        "fit_error_max_trimmed_points",
        "lfr_sizes",
        "lfr_sizes_horner",
        "lfr_sizes_naive",
        "lfr_sizes_paper",
        "lfr_error_max",
        "lfr_well_posed",
        "controllable",
        "controllability_min_pbh_margin",
        "grid_elevator_saturated_points",
    ):
        print(f"  {key:32s} {summary[key]}")
    for name, values in summary["singular_values"].items():
        print(f"  singular values ({name:6s})       " + " ".join(f"{v:.3g}" for v in values[:8]))
    print(f"wrote {npz}, {summary_path}, {figure}")
    return 0


def _cmd_design(args) -> int:
    from morphsim.design.controllers import (
        ControllerConfig,
        compare_routes,
        design_controllers,
        save_controller_design,
    )

    config = ControllerConfig(
        stride=args.stride, workers=args.workers, verify_factor=0 if args.stride > 1 else 4
    )
    from morphsim.progress import Reporter

    design = design_controllers(_params(args), config=config, progress=Reporter("design"))
    comparison = compare_routes(design.model) if args.compare else None
    npz, js = save_controller_design(design, args.out, comparison)
    summary = {**design.summary, "artefact": str(npz), "summary_file": str(js)}
    if comparison is not None:
        summary["route_comparison"] = comparison
    failures = summary.get("acceptance_failures", [])
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        _print_design(summary)
        for row in comparison or []:
            print("  route", {k: v for k, v in row.items() if k != "error"})
        print(f"wrote {npz}, {js}")
    for failure in failures:
        print(f"morphsim design: acceptance not met: {failure}", file=sys.stderr)
    return 1 if failures else 0


def _num(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _print_design(summary: dict) -> None:
    for key in (
        "route",
        "gamma_verified",
        "points_above_target",
        "max_gain_abs",
        "median_gain_abs",
        "closed_loop_max_real_eig",
        "closed_loop_not_hurwitz",
        "outside_pole_region",
        "min_sigma_EB",
        "smc_worst_sliding_pole",
        "solve_seconds",
        "total_seconds",
    ):
        print(f"  {key:34s} {summary[key]}")
    ver = summary.get("verification")
    if not ver:
        print("  flown-loop verification            skipped (stride > 1)")
        return
    dense, band = ver["dense_grid"], ver["band"]
    print(
        f"  flown loop, dense grid {dense['grid'][0]} x {dense['grid'][1]}: "
        f"{dense['unstable_avoidable']} unstable where the plant allows stability "
        f"({dense['unstable_forced_by_the_curve']} forced by the singular curve), "
        f"min damping {_num(dense['min_damping_stable'])} (required "
        f"{ver['damping_required']}), max Re {dense['max_real_eig_outside_forced']:.4f} 1/s"
    )
    print(
        f"  gamma: {band['gamma_max_outside_band']:.3f} outside the band, "
        f"{band['gamma_max_in_band']:.4g} in the band (lambda {band['sweep_ratio_range']}, "
        f"xi {band['span_ratio_range']}, {band['points']} points)"
    )
    print(f"  node decay bounds (1/s: nodes)     {ver['node_decays']}")
    for name, path in ver["paths"].items():
        print(
            f"  path, plant {name:8s}: {path['unstable_avoidable']} unstable where avoidable, "
            f"{path['unstable_forced_by_the_curve']} forced, max Re "
            f"{path['max_real_eig_outside_forced']:.4f} 1/s, min damping "
            f"{_num(path['min_damping_stable'])}"
        )


def _cmd_paper(args) -> int:
    from morphsim.paper import run_paper
    from morphsim.progress import Reporter

    summary = run_paper(
        args.out, workers=args.workers, progress=Reporter("paper"), result_format=args.format
    )
    if args.json:
        keys = ("name", "controller", "status", "error", "metrics")
        print(
            json.dumps(
                {
                    "report": summary["report"],
                    "timings": summary["timings"],
                    "runs": [
                        {k: r.get(k) for k in keys} for r in summary["case1"] + summary["case2"]
                    ],
                }
            )
        )
    else:
        print(f"report: {summary['report']}")
        for key, value in summary["timings"].items():
            print(f"  {key}: {value:.1f} s")
        for key, value in summary["notes"].items():
            print(f"  {key}: {value}")
    return 0


def _ensure_fmus(args) -> None:
    """Build the FMUs in ``args.fmus`` that are missing or out of date, and say so on stderr
    (FMUs built elsewhere, without our fingerprints, are used as they are)."""
    from morphsim.paper import load_build_fmus

    def say(message: str) -> None:
        print(f"morphsim {args.command}: {message}", file=sys.stderr, flush=True)

    built = load_build_fmus().ensure_fmus(Path(args.fmus), say=say)
    if built:
        say(f"built {', '.join(built)}")


def _cmd_build_fmus(args) -> int:
    from morphsim.paper import load_build_fmus

    records = load_build_fmus().build_all(Path(args.out), Path(args.design), args.force)
    if args.json:
        print(json.dumps({"fmus": records}))
    else:
        for r in records:
            print(f"{r['status']:>10}  {r['fmu']}")
    return 0


def _cmd_export_ssp(args) -> int:
    from morphsim.scenario import export_ssp, load_scenario

    scenario = load_scenario(args.scenario)
    _ensure_fmus(args)
    pairs = export_ssp(scenario, args.fmus, args.out)
    listing = [{"run": run.name, "ssp": str(path)} for run, path in pairs]
    if args.json:
        print(json.dumps({"ssp": listing}))
    else:
        for item in listing:
            print(f"{item['run']}: {item['ssp']}")
    return 0


def _cmd_run(args) -> int:
    from morphsim.runner import run_scenario
    from morphsim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = args.out or f"results/{scenario.name}"
    from morphsim.progress import Reporter

    _ensure_fmus(args)
    runs = run_scenario(
        scenario,
        args.fmus,
        out,
        workers=args.workers,
        step=args.step,
        progress=Reporter("run"),
        result_format=args.format,
    )
    keys = ("name", "controller", "status", "error", "metrics")
    if args.json:
        print(json.dumps({"runs": [{k: r.get(k) for k in keys} for r in runs]}))
    else:
        nan = float("nan")
        for r in runs:
            m = r["metrics"] or {}
            dV, dH = m.get("max_abs_dV_mps", nan), m.get("max_abs_dH_m", nan)
            ts = m.get("settling_time_s", nan)
            print(
                f"{r['name']:<16} {r['status']:<7} |dV| {dV:.4g} m/s  |dH| {dH:.4g} m  "
                f"t_s {ts:.3g} s  {r['error'] or ''}"
            )
    return 0 if all(r["status"] == "ok" for r in runs) else 1


def _cmd_check_steps(args) -> int:
    from morphsim.convergence import step_convergence
    from morphsim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = args.out or f"results/{scenario.name}-steps"
    _ensure_fmus(args)
    summary = step_convergence(scenario, args.fmus, out, workers=args.workers, step=args.step)
    if args.json:
        print(json.dumps(summary))
    else:
        h = summary["step_s"]
        print(f"{scenario.name}: step {h:g} s against {h / 2:g} s")
        for r in summary["runs"]:
            if "metrics" not in r:
                print(f"  {r['name']:<16} not comparable: {r['status']} {r.get('error') or ''}")
                continue
            for key, m in r["metrics"].items():
                verdict = "ok" if m["converged"] else "NOT CONVERGED"
                print(
                    f"  {r['name']:<16} {key:<20} {m['h']:<12.6g} {m['h/2']:<12.6g} "
                    f"change {m['relative_change']:7.2%} (floor {m['floor']:.3g})  {verdict}"
                )
    return 0 if summary["converged"] else 1


def _cmd_sweep(args) -> int:
    from morphsim.sweep.runner import read_table, run_sweep
    from morphsim.sweep.spec import load_sweep
    from morphsim.sweep.summary import robustness_maps, summarize

    spec = load_sweep(args.spec)
    out = Path(args.out or f"results/sweeps/{spec.name}")
    _ensure_fmus(args)
    summary = run_sweep(spec, args.fmus, out, workers=args.workers, scheduler=args.scheduler)
    ids = {s.id for s in spec.draw()}  # the table may hold runs of an earlier, wider spec
    rows = [r for r in read_table(out / "results.csv") if r["id"] in ids]
    summary["controllers"] = summarize(spec, rows)
    figure = robustness_maps(spec, rows, out / "robustness_maps.png")
    summary["figure"] = None if figure is None else str(figure)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{spec.name}: {summary['total']} samples, {summary['skipped']} already done, "
            f"{summary['ran']} run ({summary['failed']} failed) in "
            f"{summary['wall_time_s']:.1f} s; table {summary['table']}"
        )
        for law, c in summary["controllers"].items():
            m = c["margins"]
            margins = ", ".join(
                (
                    f"|{k}| < {v:.3g}"
                    if m[f"{k}_bounded_by_failure"]
                    else f"|{k}| >= {v:.3g} (every sample held)"
                )
                for k, v in m.items()
                if not k.endswith("_failure") and v is not None
            )
            print(
                f"  {law}: {c['held']} of {c['runs']} hold (|dV| < 1 m/s, |dH| < 1 m), "
                f"{c['failed']} failed; margins {margins or '-'}"
            )
            box = c["box_margin"]
            if box and len(box["bounds"]) > 1:
                bounds = ", ".join(f"|{k}| < {v:.3g}" for k, v in box["bounds"].items())
                print(
                    f"    box margin {box['fraction']:.2f} of the sampled extents: "
                    f"every run with {bounds} holds"
                )
        if summary["interrupted"]:
            print(
                f"interrupted: {summary['skipped'] + summary['ran']} of {summary['total']} "
                f"runs in the table; rerun the same command to resume"
            )
    return 130 if summary["interrupted"] else 0


def _cmd_cosim(args) -> int:
    from morphsim.cosim.execution import run

    result = run(
        args.ssp, stop_time=args.stop, step=args.step, out=args.out, algorithm=args.algorithm
    )
    summary = {
        "status": result.status,
        "algorithm": result.metadata["algorithm"],
        "step": result.metadata["step"],
        "error": result.error,
        "last_good_time": result.last_good_time,
        "samples": len(result.times),
        "out": args.out,
        "wall_time_s": result.wall_time_s,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key}: {value}")
    return 0 if result.status == "ok" else 1


def _cmd_simulate(args) -> int:
    from morphsim.control.closed_loop import run_closed_loop
    from morphsim.control.laws import ControllerData
    from morphsim.control.registry import make_law
    from morphsim.control.schedule import MorphingSchedule

    path = Path(args.design) / "controller_design.npz"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist; run `morphsim design --out {args.design}`")
    data = ControllerData.from_controller_artefact(path)
    law = make_law(args.controller, data)
    result = run_closed_loop(
        _params(args), law, MorphingSchedule(), t_end_s=args.t_end, dt_s=args.dt, data=data
    )
    metrics = {"controller": args.controller, **result.metrics, "wall_time_s": result.wall_time_s}
    if args.json:
        print(json.dumps(metrics, default=float))
    else:
        for key, value in metrics.items():
            print(f"  {key:30s} {value}")
    return 0


def _scenario_arguments(p) -> None:
    p.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/case1.toml")
    p.add_argument(
        "--fmus",
        default="results/fmus",
        help="folder of the FMUs, built there when missing or out of date (results/fmus)",
    )


def _run_options(p, out: str, step_help: str) -> None:
    p.add_argument("--out", default=None, help=f"output folder (default {out})")
    p.add_argument(
        "--workers",
        type=_ranged_int("workers", 1, 64),
        default=1,
        help="runs in parallel, one process each (default 1)",
    )
    p.add_argument(
        "--step",
        type=_ranged_float("communication step (s)", 1e-5, 1.0),
        default=None,
        help=step_help,
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")


def _format_option(p) -> None:
    p.add_argument(
        "--format",
        choices=("csv", "npz"),
        default="csv",
        help="per-run tables: csv (default) or compressed npz, about 4x smaller; "
        "both hold every FMU output plus dV_mps and dH_m",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="morphsim", description=__doc__.split("\n\n")[0])
    parser.add_argument("--version", action="version", version=f"morphsim {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("reproduce", help="the paper's published numbers beside the model's")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument(
        "--update-doc",
        nargs="?",
        const="docs/aircraft_model.md",
        default=None,
        metavar="PATH",
        help="rewrite the comparison table in this Markdown file",
    )
    p.add_argument(
        "--params", default=None, help="aircraft parameter file (JSON; default: the shipped one)"
    )
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("trim", help="trim steady level flight at a shape")
    _add_point_arguments(p)
    p.add_argument("--json", action="store_true", help="one JSON object")
    p.set_defaults(func=_cmd_trim)

    p = sub.add_parser("linearize", help="the 7-state LPV model (A, B) at a shape")
    _add_point_arguments(p)
    p.add_argument("--json", action="store_true", help="one JSON object")
    p.set_defaults(func=_cmd_linearize)

    p = sub.add_parser("calibrate", help="rerun the parameter fit; compare with the shipped file")
    p.add_argument("--out", default=None, help="write the fitted parameter file here")
    p.add_argument("--params", default=None, help="parameter file to compare with")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_calibrate)

    p = sub.add_parser("openloop", help="nonlinear vs linearized open-loop responses")
    p.add_argument(
        "--dt",
        type=_ranged_float("step dt (s)", 1e-4, 0.05),
        default=0.01,
        help="integration step, s (default 0.01)",
    )
    p.add_argument("--out", default=None, help="write openloop.png here")
    p.add_argument(
        "--params", default=None, help="aircraft parameter file (JSON; default: the shipped one)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_openloop)

    p = sub.add_parser("design-model", help="LPV grid, TP polytope and LFR (artefact + summary)")
    p.add_argument("--out", default="results/design-model", help="output folder")
    p.add_argument(
        "--grid",
        type=_pair("grid", 2, 401),
        default=(41, 33),
        help="LPV grid points in lambda and xi (default 41,33)",
    )
    p.add_argument(
        "--keep",
        type=_pair("keep", 1, 50),
        default=(4, 3),
        help="singular values kept per parameter (4,3: 12 vertices)",
    )
    p.add_argument("--hull", default="minvol", help="convex hull: snnn, minvol or cno")
    p.add_argument(
        "--degrees",
        type=_pair("fit degrees", 0, 12),
        default=(4, 4),
        help="polynomial degrees in lambda and xi of the LFR fit (4,4)",
    )
    p.add_argument("--no-cache", action="store_true", help="recompute the LPV samples")
    p.add_argument(
        "--params", default=None, help="aircraft parameter file (JSON; default: the shipped one)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_design_model)

    p = sub.add_parser("design", help="design model plus H-infinity, sliding surfaces, SMC")
    p.add_argument("--out", default="results/design", help="output folder")
    p.add_argument(
        "--stride",
        type=_ranged_int("stride", 1, 8),
        default=1,
        help="design on every stride-th LPV grid node (1: all)",
    )
    p.add_argument("--compare", action="store_true", help="also compare the synthesis routes")
    p.add_argument(
        "--workers",
        type=_ranged_int("workers", 1, 64),
        default=None,
        help="solver processes (default: the cores, at most 2)",
    )
    p.add_argument(
        "--params", default=None, help="aircraft parameter file (JSON; default: the shipped one)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_design)

    p = sub.add_parser("simulate", help="in-process nonlinear closed loop of the paper manoeuvre")
    p.add_argument("--controller", choices=tuple(LAWS), required=True, help="control law")
    p.add_argument("--design", default="results/design", help="folder of `morphsim design`")
    p.add_argument(
        "--dt",
        type=_ranged_float("controller period dt (s)", 1e-4, 0.02),
        default=0.002,
        help="controller sample period, s (default 0.002)",
    )
    p.add_argument(
        "--t-end",
        type=_ranged_float("stop time (s)", 0.1, 600.0),
        default=40.0,
        help="stop time, s (default 40)",
    )
    p.add_argument(
        "--params", default=None, help="aircraft parameter file (JSON; default: the shipped one)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("paper", help="main job: design, FMUs, case 1, case 2 and the report")
    p.add_argument("--out", default="results", help="output folder (report.md there)")
    p.add_argument(
        "--workers",
        type=_ranged_int("workers", 1, 64),
        default=2,
        help="runs in parallel, one process each (default 2)",
    )
    _format_option(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_paper)

    p = sub.add_parser("build-fmus", help="build the six FMUs (only those out of date)")
    p.add_argument("--out", default="results/fmus", help="folder for the FMUs (results/fmus)")
    p.add_argument(
        "--design",
        default="results/design",
        help="folder of controller_design.npz, designed when missing (results/design)",
    )
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_build_fmus)

    p = sub.add_parser("export-ssp", help="write each run of a scenario as an SSP 1.0 archive")
    _scenario_arguments(p)
    p.add_argument("--out", default="results/ssp", help="output folder")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_export_ssp)

    p = sub.add_parser("run", help="run a scenario's runs as co-simulations, with metrics")
    _scenario_arguments(p)
    _run_options(p, "results/<scenario>", "override the scenario's step")
    _format_option(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("sweep", help="Monte Carlo / grid sweep on Dask, resumable (docs/sweeps.md)")
    p.add_argument("spec", help="sweep spec (TOML), e.g. scenarios/sweeps/robustness.toml")
    p.add_argument(
        "--fmus",
        default="results/fmus",
        help="folder of the FMUs, built there when missing or out of date (results/fmus)",
    )
    p.add_argument(
        "--workers",
        type=_ranged_int("workers", 1, 256),
        default=None,
        help="local worker processes (default one per core)",
    )
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    p.add_argument("--out", default=None, help="output folder (default results/sweeps/<name>)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("check-steps", help="run a scenario at its step and half of it; compare")
    _scenario_arguments(p)
    _run_options(p, "results/<scenario>-steps", "the coarse step (default the scenario's)")
    p.set_defaults(func=_cmd_check_steps)

    p = sub.add_parser("cosim", help="run any SSP 1.0 system of FMI 2.0 co-simulation FMUs")
    p.add_argument("ssp", help="an .ssp archive or a folder holding SystemStructure.ssd")
    p.add_argument(
        "--stop",
        type=_ranged_float("stop time (s)", 1e-9, 1e9),
        default=None,
        help="stop time (default: the SSD's DefaultExperiment)",
    )
    p.add_argument(
        "--step",
        type=_ranged_float("communication step (s)", 1e-9, 1e6),
        default=None,
        help="communication step (s; default: the SSD's DefaultExperiment annotation "
        "osp:FixedStepAlgorithm baseStepSize, which `morphsim export-ssp` sets "
        "to the scenario's step; 1e-3 if the SSD has none)",
    )
    p.add_argument(
        "--algorithm",
        choices=("gauss-seidel", "jacobi"),
        default="gauss-seidel",
        help="coupling: dependency-ordered Gauss-Seidel (default) or Jacobi",
    )
    p.add_argument("--out", default="results/cosim.csv", help="CSV of the outputs (+ .json)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_cosim)

    p = sub.add_parser("envelope", help="trim and eigenvalue maps over the envelope (PNG, JSON)")
    p.add_argument("--out", default="results/envelope", help="output folder")
    p.add_argument("--n-sweep", type=_grid_size, default=21, help="grid points in lambda (21)")
    p.add_argument("--n-span", type=_grid_size, default=17, help="grid points in xi (17)")
    p.add_argument(
        "--params", default=None, help="aircraft parameter file (JSON; default: the shipped one)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_cmd_envelope)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from morphsim.errors import MorphsimError
    from morphsim.util import exit_now

    args = build_parser().parse_args(argv)
    try:
        code = args.func(args)
        sys.stdout.flush()  # a reader that left early shows here, not in the exit-time flush
    except BrokenPipeError:  # before OSError, its base class
        # The reader (``| head``) closed early; that is not an error of ours. What is still
        # buffered goes to devnull, or the interpreter's exit flush would report the pipe again.
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):  # stdout is not a file (a test's capture)
            pass
        code = 0
    # MorphsimError is ours; ValueError, RuntimeError and OSError also come from numpy, the
    # solver, fmpy and the file system with messages that name what failed.
    except (MorphsimError, ValueError, RuntimeError, OSError) as exc:
        # One line, even where a library's message (lxml, an FMU's log) spans several.
        text = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        print(f"morphsim {args.command}: error: {text or type(exc).__name__}", file=sys.stderr)
        code = 1
    system = sys.modules.get("morphsim.cosim.system")  # not imported: no FMU was loaded
    if argv is None and system is not None and system.fmus_loaded():
        # Done, results written: skip the FMU binaries' exit-time destructors (docs/fmus.md).
        exit_now(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
