"""The commands on the aircraft model itself: ``reproduce``, ``trim``, ``linearize``,
``calibrate``, ``openloop``, ``simulate`` and ``envelope``.

This module owns each of these commands' options and what it prints: the published numbers
beside the model's, trim and linearization at one shape, the parameter fit, the open-loop and
in-process closed-loop responses, and the envelope maps. The library modules they call are
imported inside each command, so that the command line starts fast.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from morphsim.cli.arguments import (
    Subcommands,
    add_json_option,
    add_params_option,
    add_point_arguments,
    add_valued_options,
    command,
    flight,
    grid_size,
    params,
    ranged_float,
)
from morphsim.control.registry import LAWS

__all__ = [
    "add_calibrate",
    "add_envelope",
    "add_openloop",
    "add_reproduce",
    "add_simulate",
    "add_trim_and_linearize",
]

#: ``trim --json``: the trimmed flight first, then the shape and how the trim was found.
_TRIM_FLIGHT = ("alpha_deg", "theta_deg", "elevator_deg", "throttle_pct", "V_mps", "h_m")
_TRIM_SOLVE = ("residual", "sweep_ratio", "span_ratio", "iterations", "converged")

_OPENLOOP_DT = ranged_float("step dt (s)", 1e-4, 0.05)
_CONTROLLER_DT = ranged_float("controller period dt (s)", 1e-4, 0.02)
_STOP_TIME = ranged_float("stop time (s)", 0.1, 600.0)


def add_reproduce(sub: Subcommands) -> None:
    """``reproduce``: the paper's Table 3 and (A.1)-(A.2) beside the model's numbers."""
    p = command(sub, "reproduce", "the paper's published numbers beside the model's", _reproduce)
    add_json_option(p)
    p.add_argument(
        "--update-doc",
        nargs="?",
        const="docs/aircraft_model.md",
        default=None,
        metavar="PATH",
        help="rewrite the comparison table in this Markdown file",
    )
    add_params_option(p)


def _reproduce(args: argparse.Namespace) -> int:
    from morphsim.aircraft.calibration import comparison_table, consistency_report
    from morphsim.reports import markdown_table, update_marked_block

    aircraft = params(args)
    rows = comparison_table(aircraft)
    result = {"comparison": rows, "consistency": consistency_report(aircraft)}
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


def add_trim_and_linearize(sub: Subcommands) -> None:
    """``trim`` and ``linearize``: the same shape and flight condition, the same outputs."""
    for name, help, run in (
        ("trim", "trim steady level flight at a shape", _trim),
        ("linearize", "the 7-state LPV model (A, B) at a shape", _linearize),
    ):
        p = command(sub, name, help, run)
        add_point_arguments(p)
        add_json_option(p, "one JSON object")


def _trim(args: argparse.Namespace) -> int:
    from morphsim.aircraft.trim import trim

    point = trim(params(args), args.sweep, args.span, **flight(args))
    s = point.summary()
    if args.json:
        print(json.dumps({k: s[k] for k in _TRIM_FLIGHT + _TRIM_SOLVE}))
        return 0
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


def _linearize(args: argparse.Namespace) -> int:
    from morphsim.aircraft.linearize import linearize

    model = linearize(params(args), args.sweep, args.span, **flight(args))
    if args.json:
        print(json.dumps(model.to_json()))
        return 0
    with np.printoptions(precision=5, suppress=True, linewidth=120):
        print(f"x = {list(model.state)}, u = {list(model.input)} (SI, rad, throttle in %)")
        print("A =")
        print(model.A)
        print("B =")
        print(model.B)
    return 0


def add_calibrate(sub: Subcommands) -> None:
    """``calibrate``: rerun the parameter fit and compare it with a parameter file."""
    p = command(
        sub, "calibrate", "rerun the parameter fit; compare with the shipped file", _calibrate
    )
    p.add_argument("--out", default=None, help="write the fitted parameter file here")
    add_params_option(p, "parameter file to compare with")
    add_json_option(p)


def _calibrate(args: argparse.Namespace) -> int:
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


def add_openloop(sub: Subcommands) -> None:
    """``openloop``: nonlinear against linearized responses from a small deviation."""
    p = command(sub, "openloop", "nonlinear vs linearized open-loop responses", _openloop)
    p.add_argument(
        "--dt", type=_OPENLOOP_DT, default=0.01, help="integration step, s (default 0.01)"
    )
    p.add_argument("--out", default=None, help="write openloop.png here")
    p.add_argument(
        "--fmus",
        default=None,
        help="also run the check through MorphingAircraft and MorphingAircraftLPV in this "
        "folder (built when missing or out of date)",
    )
    add_params_option(p)
    add_json_option(p)


def _openloop(args: argparse.Namespace) -> int:
    from morphsim.analysis import openloop

    aircraft = params(args)
    checks = openloop.run_cases(aircraft, args.dt)
    rows = openloop.summary(checks)
    fmu_rows, disagree = None, []
    if args.fmus:
        from morphsim.cli.cosim_commands import ensure_fmus

        ensure_fmus(args)
        through = openloop.fmu_cases(aircraft, args.fmus, args.dt)
        disagree = openloop.fmu_disagreements(checks, through)
        fmu_rows = [
            {"sweep_ratio": c.sweep_ratio, "span_ratio": c.span_ratio,
             "horizon_s": float(c.times[-1]),
             "relative_error": dict(zip(openloop.STATE_LABELS, c.relative_error.tolist(),
                                        strict=True))}
            for c in through
        ]  # fmt: skip
    figure = None
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        figure = str(openloop.plot(checks, Path(args.out) / "openloop.png"))
    if args.json:
        out = {"deviation": "dV = 1 m/s, dalpha = 0.5 deg", "cases": rows, "figure": figure}
        if fmu_rows is not None:
            out["fmus"] = fmu_rows
            out["fmus_disagree"] = disagree
        print(json.dumps(out))
        return 1 if disagree else 0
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
    if fmu_rows is not None:
        print("through the FMUs: MorphingAircraft against MorphingAircraftLPV, as above")
        for r in fmu_rows:
            errors = r["relative_error"]
            cells = " ".join(f"{100 * errors[s]:16.2f}%" for s in openloop.STATE_LABELS)
            shape = f"({r['sweep_ratio']:4.2f}, {r['span_ratio']:4.2f})"
            print(f"{shape} {r['horizon_s']:7.1f}s {cells}")
        tol = 100 * openloop.FMU_AGREEMENT
        if disagree:
            print(f"FAIL: {len(disagree)} figure(s) through the FMUs off the in-process check:")
            print("\n".join(f"  {line}" for line in disagree))
        else:
            print(f"pass: every figure through the FMUs within {tol:g} % of the in-process one")
    if figure:
        print(f"wrote {figure}")
    return 1 if disagree else 0


def add_simulate(sub: Subcommands) -> None:
    """``simulate``: the paper manoeuvre in process, with a designed control law."""
    p = command(
        sub, "simulate", "in-process nonlinear closed loop of the paper manoeuvre", _simulate
    )
    p.add_argument("--controller", choices=tuple(LAWS), required=True, help="control law")
    add_valued_options(
        p,
        ("--design", None, "results/design", "folder of `morphsim design`"),
        ("--dt", _CONTROLLER_DT, 0.002, "controller sample period, s (default 0.002)"),
        ("--t-end", _STOP_TIME, 40.0, "stop time, s (default 40)"),
    )
    add_params_option(p)
    add_json_option(p)


def _simulate(args: argparse.Namespace) -> int:
    from morphsim.control.closed_loop import run_closed_loop
    from morphsim.control.data import ControllerData
    from morphsim.control.registry import make_law
    from morphsim.control.schedule import MorphingSchedule

    path = Path(args.design) / "controller_design.npz"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist; run `morphsim design --out {args.design}`")
    data = ControllerData.from_controller_artefact(path)
    law = make_law(args.controller, data)
    result = run_closed_loop(
        params(args), law, MorphingSchedule(), t_end_s=args.t_end, dt_s=args.dt, data=data
    )
    metrics = {"controller": args.controller, **result.metrics, "wall_time_s": result.wall_time_s}
    if args.json:
        print(json.dumps(metrics, default=float))
    else:
        for key, value in metrics.items():
            print(f"  {key:30s} {value}")
    return 0


def add_envelope(sub: Subcommands) -> None:
    """``envelope``: trim and eigenvalue maps over the morphing envelope."""
    p = command(
        sub, "envelope", "trim and eigenvalue maps over the envelope (PNG, JSON)", _envelope
    )
    p.add_argument("--out", default="results/envelope", help="output folder")
    p.add_argument("--n-sweep", type=grid_size, default=21, help="grid points in lambda (21)")
    p.add_argument("--n-span", type=grid_size, default=17, help="grid points in xi (17)")
    add_params_option(p)
    add_json_option(p)


def _envelope(args: argparse.Namespace) -> int:
    from morphsim.analysis.envelope import (
        envelope_maps,
        plot_eigenvalue_map,
        plot_trim_maps,
        singular_curve_report,
    )

    aircraft = params(args)
    maps = envelope_maps(aircraft, args.n_sweep, args.n_span)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        plot_trim_maps(maps, out / "trim_map.png"),
        plot_eigenvalue_map(maps, out / "eigenvalue_map.png"),
    ]
    summary = {**maps.summary(), "singular_curve": singular_curve_report(aircraft)}
    (out / "envelope.json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps({**summary, "figures": [str(p) for p in paths]}))
        return 0
    _print_envelope(summary)
    for p in paths:
        print(f"wrote {p}")
    return 0


def _print_envelope(summary: dict) -> None:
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
