"""The commands that run the FMUs: ``paper``, ``build-fmus``, ``export-ssp``, ``run``,
``sweep``, ``check-steps`` and ``cosim``.

This module owns these commands' options and what they print: the paper's main job, building
the FMUs (and rebuilding those out of date before a scenario runs), a scenario's runs as SSP
archives, as co-simulations with metrics and at two steps, the Dask sweeps and their
robustness margins, and any SSP system. fmpy, dask and the co-simulation modules are
imported inside each command.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from morphsim.cli.arguments import (
    Subcommands,
    add_fmus_option,
    add_format_option,
    add_json_option,
    add_run_options,
    add_scenario_arguments,
    add_workers_option,
    command,
    ranged_float,
    scenario_of,
)

__all__ = [
    "add_build_fmus",
    "add_check_steps",
    "add_cosim",
    "add_export_ssp",
    "add_paper",
    "add_run",
    "add_sweep",
]

#: The entries of each run that ``--json`` prints.
_RUN_KEYS = ("name", "controller", "status", "error", "metrics")

_SSP_STOP_TIME = ranged_float("stop time (s)", 1e-9, 1e9)
_SSP_STEP = ranged_float("communication step (s)", 1e-9, 1e6)


def add_paper(sub: Subcommands) -> None:
    """``paper``: the main job, from the design to the report."""
    p = command(sub, "paper", "main job: design, FMUs, case 1, case 2 and the report", _paper)
    p.add_argument("--out", default="results", help="output folder (report.md there)")
    add_workers_option(p, 2, "runs in parallel, one process each (default 2)")
    add_format_option(p)
    add_json_option(p)


def _paper(args: argparse.Namespace) -> int:
    from morphsim.paper import run_paper
    from morphsim.progress import Reporter

    summary = run_paper(
        args.out, workers=args.workers, progress=Reporter("paper"), result_format=args.format
    )
    if args.json:
        runs = summary["case1"] + summary["case2"]
        print(
            json.dumps(
                {
                    "report": summary["report"],
                    "timings": summary["timings"],
                    "runs": [{k: r.get(k) for k in _RUN_KEYS} for r in runs],
                }
            )
        )
        return 0
    print(f"report: {summary['report']}")
    for key, value in summary["timings"].items():
        print(f"  {key}: {value:.1f} s")
    for key, value in summary["notes"].items():
        print(f"  {key}: {value}")
    return 0


def add_build_fmus(sub: Subcommands) -> None:
    """``build-fmus``: build the nine FMUs that are missing or out of date."""
    p = command(sub, "build-fmus", "build the nine FMUs (only those out of date)", _build_fmus)
    p.add_argument("--out", default="results/fmus", help="folder for the FMUs (results/fmus)")
    p.add_argument(
        "--design",
        default="results/design",
        help="folder of controller_design.npz, designed when missing (results/design)",
    )
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    add_json_option(p)


def _build_fmus(args: argparse.Namespace) -> int:
    from morphsim.paper import load_build_fmus

    records = load_build_fmus().build_all(Path(args.out), Path(args.design), args.force)
    _print_records(args, "fmus", records, lambda r: f"{r['status']:>10}  {r['fmu']}")
    return 0


def _print_records(
    args: argparse.Namespace, key: str, records: list[dict], line: Callable[[dict], str]
) -> None:
    """With ``--json`` one object ``{key: records}``, else ``line(record)`` for each record."""
    if args.json:
        print(json.dumps({key: records}))
    else:
        for record in records:
            print(line(record))


def ensure_fmus(args: argparse.Namespace) -> None:
    """Build the FMUs in ``args.fmus`` that are missing or out of date, and say so on stderr
    (FMUs built elsewhere, without our fingerprints, are used as they are)."""
    from morphsim.paper import load_build_fmus

    def say(message: str) -> None:
        print(f"morphsim {args.command}: {message}", file=sys.stderr, flush=True)

    built = load_build_fmus().ensure_fmus(Path(args.fmus), say=say)
    if built:
        say(f"built {', '.join(built)}")


def add_export_ssp(sub: Subcommands) -> None:
    """``export-ssp``: each run of a scenario as an SSP 1.0 archive."""
    p = command(
        sub, "export-ssp", "write each run of a scenario as an SSP 1.0 archive", _export_ssp
    )
    add_scenario_arguments(p)
    p.add_argument("--out", default="results/ssp", help="output folder")
    add_json_option(p)


def _export_ssp(args: argparse.Namespace) -> int:
    from morphsim.scenario import export_ssp

    scenario = scenario_of(args)
    ensure_fmus(args)
    pairs = export_ssp(scenario, args.fmus, args.out)
    listing = [{"run": run.name, "ssp": str(path)} for run, path in pairs]
    _print_records(args, "ssp", listing, lambda item: f"{item['run']}: {item['ssp']}")
    return 0


def add_run(sub: Subcommands) -> None:
    """``run``: a scenario's runs as co-simulations, with their metrics."""
    p = command(sub, "run", "run a scenario's runs as co-simulations, with metrics", _run)
    add_scenario_arguments(p)
    add_run_options(p, "results/<scenario>", "override the scenario's step")
    add_format_option(p)


def _run(args: argparse.Namespace) -> int:
    from morphsim.analysis.metrics import COMMANDED
    from morphsim.progress import Reporter
    from morphsim.runner import run_scenario

    scenario = scenario_of(args)
    out = args.out or f"results/{scenario.name}"
    ensure_fmus(args)
    runs = run_scenario(
        scenario,
        args.fmus,
        out,
        workers=args.workers,
        step=args.step,
        progress=Reporter("run"),
        result_format=args.format,
    )
    if args.json:
        print(json.dumps({"runs": [{k: r.get(k) for k in _RUN_KEYS} for r in runs]}))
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
            for p, suffix, unit in (COMMANDED[c] for c in ("h_ref_m", "V_ref_mps")):
                if f"{p}_settled" in m:  # a commanded channel: its step-response figures
                    print(
                        f"    {p} {m[f'{p}_command_step_{suffix}']:+g} {unit}: rise "
                        f"{m[f'{p}_rise_time_s']:.3g} s, overshoot "
                        f"{m[f'{p}_overshoot_pct']:.3g} %, "
                        f"settling {m[f'{p}_settling_time_s']:.3g} s, steady-state error "
                        f"{m[f'{p}_steady_state_error_{suffix}']:.3g} {unit}"
                    )
        if any("reference" in run.parameters for run in scenario.runs()):
            print(f"step responses: {Path(out) / 'step_responses.md'}")
    return 0 if all(r["status"] == "ok" for r in runs) else 1


def add_sweep(sub: Subcommands) -> None:
    """``sweep``: a resumable Monte Carlo or grid sweep on Dask."""
    p = command(
        sub, "sweep", "Monte Carlo / grid sweep on Dask, resumable (docs/sweeps.md)", _sweep
    )
    p.add_argument("spec", help="sweep spec (TOML), e.g. scenarios/sweeps/robustness.toml")
    add_fmus_option(p)
    add_workers_option(p, None, "local worker processes (default one per core)", most=256)
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address of an existing Dask scheduler, tls://HOST:PORT or tcp://HOST:PORT "
        "(tcp:// is unencrypted: a warning unless on the loopback)",
    )
    for flag, what, key in (
        ("--tls-ca-file", "the CA that signed the cluster's certificates", "ca-file"),
        ("--tls-cert", "this client's certificate, signed by that CA", "client.cert"),
        ("--tls-key", "its private key (not needed if in the --tls-cert file)", "client.key"),
    ):
        p.add_argument(
            flag,
            default=None,
            metavar="FILE",
            help=f"tls:// scheduler: {what}, PEM (default: distributed.comm.tls.{key} of "
            "Dask's configuration)",
        )
    p.add_argument("--out", default=None, help="output folder (default results/sweeps/<name>)")
    p.add_argument(
        "--engine",
        choices=("fmu", "batch"),
        default="fmu",
        help="fmu: every sample through the FMU co-simulation (default); batch: the samples as "
        "vectorized lanes of the same kernels, a random 2 %% (at least 3) re-run through the "
        "FMUs and compared (exit status 1 if they disagree); a sweep with preview samples "
        "runs on the FMU engine, and says so",
    )
    p.add_argument(
        "--mode",
        choices=("paper", "preview", "both"),
        default=None,
        help="the controllers' mode, over the spec's mode key (a mode axis still varies it); "
        "the default folder gains _MODE; both: the sweep in each mode, one after the other, "
        "and their summaries side by side",
    )
    add_json_option(p)


def _sweep(args: argparse.Namespace) -> int:
    if args.mode != "both":
        return _sweep_mode(args, args.mode)
    summaries, status = {}, 0
    for mode in ("paper", "preview"):
        code = _sweep_mode(args, mode, summaries)
        status = status or code
        if code == 130:
            return code
    if args.json:
        print(json.dumps(summaries))
    else:
        _print_modes(summaries)
    return status


def _print_modes(summaries: dict[str, dict]) -> None:
    """The two modes' summaries side by side, law by law."""
    print("the two modes side by side (the worst run by |dH|: its |dV| m/s and |dH| m):")
    print(f"  {'law':8s} {'mode':8s} {'held':>9s} {'failed':>7s} {'|dV|':>11s} "
          f"{'|dH|':>11s} {'wall':>8s}")  # fmt: skip
    laws = summaries["paper"]["controllers"]
    for law in laws:
        for mode, summary in summaries.items():
            c = summary["controllers"][law]
            worst = c["worst"][0] if c["worst"] else {}
            print(
                f"  {law:8s} {mode:8s} {c['held']:>4d} of {c['runs']:<2d} {c['failed']:>7d} "
                f"{worst.get('max_abs_dV_mps', float('nan')):>11.4g} "
                f"{worst.get('max_abs_dH_m', float('nan')):>11.4g} "
                f"{summary['wall_time_s']:>7.1f}s"
            )


def _sweep_mode(args: argparse.Namespace, mode: str | None, summaries: dict | None = None) -> int:
    from morphsim.progress import Reporter
    from morphsim.sweep.runner import read_table, run_sweep
    from morphsim.sweep.security import cluster_security, unencrypted_warning
    from morphsim.sweep.spec import load_sweep
    from morphsim.sweep.summary import robustness_maps, summarize

    spec = load_sweep(args.spec)
    if mode is not None and (mode != spec.mode or summaries is not None):
        spec = replace(spec, mode=mode, name=f"{spec.name}_{mode}")
    out = Path(f"{args.out}_{mode}" if args.out and summaries is not None else
               args.out or f"results/sweeps/{spec.name}")  # fmt: skip
    # The cluster's options before the FMUs are built: a bad one fails at once.
    security = cluster_security(args.scheduler, args.tls_ca_file, args.tls_cert, args.tls_key)
    warning = unencrypted_warning(args.scheduler)
    if warning:
        print(f"morphsim sweep: warning: {warning}", file=sys.stderr, flush=True)
    ensure_fmus(args)
    summary = run_sweep(spec, args.fmus, out, workers=args.workers, scheduler=args.scheduler,
                        engine=args.engine, progress=Reporter("sweep"),
                        security=security)  # fmt: skip
    ids = {s.id for s in spec.draw()}  # the table may hold runs of an earlier, wider spec
    rows = [r for r in read_table(out / "results.csv") if r["id"] in ids]
    summary["controllers"] = summarize(spec, rows)
    figure = robustness_maps(spec, rows, out / "robustness_maps.png")
    summary["figure"] = None if figure is None else str(figure)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if summaries is not None:
        summaries[mode] = summary
        if not args.json:
            _print_sweep(spec.name, summary)
    elif args.json:
        print(json.dumps(summary))
    else:
        _print_sweep(spec.name, summary)
    if summary["interrupted"]:
        return 130
    validation = summary.get("validation")
    if validation and not validation["passed"]:
        print(
            f"error: the batch engine disagrees with the FMUs on "
            f"{len(validation['mismatches'])} point(s) of {validation['runs']} validation runs "
            f"(tolerance {validation['tolerance']}):",
            file=sys.stderr,
        )
        for line in validation["mismatches"][:10]:
            print(f"  {line}", file=sys.stderr)
        return 1
    return 0


#: The sweep's hold test, as its summary line says it (a commanded sweep's is its own).
HOLD_TEST = "|dV| < 1 m/s, |dH| < 1 m"


def _print_sweep(name: str, summary: dict) -> None:
    print(
        f"{name} ({summary['plant']} plant): {summary['total']} samples, "
        f"{summary['skipped']} already done, "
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
            f"  {law}: {c['held']} of {c['runs']} hold ({summary.get('hold_test', HOLD_TEST)}), "
            f"{c['failed']} failed; margins {margins or '-'}"
        )
        box = c["box_margin"]
        if box and len(box["bounds"]) > 1:
            bounds = ", ".join(f"|{k}| < {v:.3g}" for k, v in box["bounds"].items())
            print(
                f"    box margin {box['fraction']:.2f} of the sampled extents: "
                f"every run with {bounds} holds"
            )
    validation = summary.get("validation")
    if validation:
        from morphsim.analysis.metrics import METRIC_KEYS

        relative = validation["largest_relative_difference"]
        worst = max(((k, relative[k]) for k in METRIC_KEYS), key=lambda kv: kv[1])
        verdict = "agree" if validation["passed"] else "DISAGREE"
        print(
            f"validation: {validation['runs']} samples re-run through the FMUs {verdict}; "
            f"largest relative difference {worst[1]:.3g} ({worst[0]}), tolerance "
            f"rtol {validation['tolerance']['rtol']:g}, atol {validation['tolerance']['atol']:g}"
        )
        conditioned = validation.get("ill_conditioned", [])
        if conditioned:
            print(f"  {len(conditioned)} metric(s) beyond it on ill-conditioned runs (the FMU "
                  "engine moves as far itself for a round-off nudge of the start):")  # fmt: skip
            for line in conditioned[:10]:
                print(f"    {line}")
    if summary["interrupted"]:
        print(
            f"interrupted: {summary['skipped'] + summary['ran']} of {summary['total']} "
            f"runs in the table; rerun the same command to resume"
        )


def add_check_steps(sub: Subcommands) -> None:
    """``check-steps``: a scenario at its step and half of it, compared."""
    p = command(
        sub, "check-steps", "run a scenario at its step and half of it; compare", _check_steps
    )
    add_scenario_arguments(p)
    add_run_options(p, "results/<scenario>-steps", "the coarse step (default the scenario's)")


def _check_steps(args: argparse.Namespace) -> int:
    from morphsim.convergence import step_convergence

    scenario = scenario_of(args)
    out = args.out or f"results/{scenario.name}-steps"
    ensure_fmus(args)
    summary = step_convergence(scenario, args.fmus, out, workers=args.workers, step=args.step)
    if args.json:
        print(json.dumps(summary))
        return 0 if summary["converged"] else 1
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


def add_cosim(sub: Subcommands) -> None:
    """``cosim``: run any SSP 1.0 system of FMI 2.0 co-simulation FMUs."""
    p = command(sub, "cosim", "run any SSP 1.0 system of FMI 2.0 co-simulation FMUs", _cosim)
    p.add_argument("ssp", help="an .ssp archive or a folder holding SystemStructure.ssd")
    p.add_argument(
        "--stop",
        type=_SSP_STOP_TIME,
        default=None,
        help="stop time (default: the SSD's DefaultExperiment)",
    )
    p.add_argument(
        "--step",
        type=_SSP_STEP,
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
    add_json_option(p)


def _cosim(args: argparse.Namespace) -> int:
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
    if result.status == "terminated":  # an FMU ended the run: FMI 2.0's normal early end
        summary["terminated_by"] = result.metadata["terminated_by"]
        summary["terminated_at"] = result.metadata["terminated_at"]
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key}: {value}")
    return 0 if result.status in ("ok", "terminated") else 1
