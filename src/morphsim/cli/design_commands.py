"""The commands of the controller design pipeline: ``design-model`` and ``design``.

This module owns their options and what they print: the design model (LPV grid, TP polytope,
LFR) with its summary and weights figure, and the controller design (H-infinity, sliding
surfaces, SMC) with its acceptance checks and the flown-loop verification. The design
modules, with cvxpy behind them, are imported inside each command.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from morphsim.cli.arguments import (
    Subcommands,
    add_json_option,
    add_params_option,
    add_valued_options,
    add_workers_option,
    command,
    pair,
    params,
    ranged_int,
)

__all__ = ["add_design", "add_design_model"]

_GRID = pair("grid", 2, 401)
_KEEP = pair("keep", 1, 50)
_DEGREES = pair("fit degrees", 0, 12)
_STRIDE = ranged_int("stride", 1, 8)

#: The design model's summary entries that ``design-model`` prints, in order.
_MODEL_KEYS = (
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
)

#: The controller design's summary entries that ``design`` prints, in order.
_DESIGN_KEYS = (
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
)


def add_design_model(sub: Subcommands) -> None:
    """``design-model``: the LPV grid, TP polytope and LFR, saved with a summary."""
    p = command(
        sub, "design-model", "LPV grid, TP polytope and LFR (artefact + summary)", _design_model
    )
    add_valued_options(
        p,
        ("--out", None, "results/design-model", "output folder"),
        ("--grid", _GRID, (41, 33), "LPV grid points in lambda and xi (default 41,33)"),
        ("--keep", _KEEP, (4, 3), "singular values kept per parameter (4,3: 12 vertices)"),
        ("--hull", None, "minvol", "convex hull: snnn, minvol or cno"),
        ("--degrees", _DEGREES, (4, 4), "polynomial degrees in lambda and xi of the LFR fit (4,4)"),
    )
    p.add_argument("--no-cache", action="store_true", help="recompute the LPV samples")
    add_params_option(p)
    add_json_option(p)


def _design_model(args: argparse.Namespace) -> int:
    from morphsim.analysis.weights import plot_weights
    from morphsim.design.model import DesignConfig, build_design_model, save_design_model

    config = DesignConfig(
        n_sweep=args.grid[0],
        n_span=args.grid[1],
        keep=args.keep,
        hull=args.hull,
        fit_degrees=args.degrees,
    )
    with tempfile.TemporaryDirectory(prefix="morphsim_nocache_") as empty:
        # --no-cache: an empty cache of this run's own, gone after it (the shared one untouched)
        cache = Path(empty) if args.no_cache else None
        model = build_design_model(params(args), config, cache_dir=cache)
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
    for key in _MODEL_KEYS:
        print(f"  {key:32s} {summary[key]}")
    for name, values in summary["singular_values"].items():
        print(f"  singular values ({name:6s})       " + " ".join(f"{v:.3g}" for v in values[:8]))
    print(f"wrote {npz}, {summary_path}, {figure}")
    return 0


def add_design(sub: Subcommands) -> None:
    """``design``: the design model plus the H-infinity and sliding-mode controllers."""
    p = command(sub, "design", "design model plus H-infinity, sliding surfaces, SMC", _design)
    add_valued_options(
        p,
        ("--out", None, "results/design", "output folder"),
        ("--stride", _STRIDE, 1, "design on every stride-th LPV grid node (1: all)"),
    )
    p.add_argument("--compare", action="store_true", help="also compare the synthesis routes")
    p.add_argument(
        "--force",
        action="store_true",
        help="design again even when --out holds a design of the same inputs and code",
    )
    add_workers_option(p, None, "solver processes (default: the cores, at most 2)")
    add_params_option(p)
    add_json_option(p)


def _design(args: argparse.Namespace) -> int:
    from morphsim.design.controllers import (
        ARTEFACT,
        SUMMARY,
        ControllerConfig,
        compare_routes,
        design_controllers,
        design_key,
        save_controller_design,
        saved_design,
    )
    from morphsim.progress import Reporter

    config = ControllerConfig(
        stride=args.stride, workers=args.workers, verify_factor=0 if args.stride > 1 else 4
    )
    key = design_key(params(args), config=config)
    out = Path(args.out)
    summary = None if args.force or args.compare else saved_design(out, key)
    comparison, verb = None, "reused" if summary is not None else "wrote"
    if summary is not None:
        print(
            f"morphsim design: reused the design in {out} (same inputs and code; --force designs "
            "again)",
            file=sys.stderr,
        )
        npz, js = out / ARTEFACT, out / SUMMARY
    else:
        design = design_controllers(params(args), config=config, progress=Reporter("design"))
        comparison = compare_routes(design.model) if args.compare else None
        npz, js = save_controller_design(design, out, comparison, key=key)
        summary = design.summary
    summary = {**summary, "artefact": str(npz), "summary_file": str(js)}
    if comparison is not None:
        summary["route_comparison"] = comparison
    failures = summary.get("acceptance_failures", [])
    if summary.get("verification"):
        from morphsim.design.flown import default_workers
        from morphsim.plans import preview_check
        from morphsim.progress import Reporter

        summary["preview_check"] = preview_check(
            params(args), out, key, config.verify_damping,
            config.workers or default_workers(), Reporter("design"))  # fmt: skip
    preview = (summary.get("preview_check") or {}).get("failures", [])
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        _print_design(summary)
        for row in comparison or []:
            print("  route", {k: v for k, v in row.items() if k != "error"})
        print(f"{verb} {npz}, {js}")
    # The paper mode's misses are that mode's known limit (next to the singular curve no gain
    # scheduled on the shape passes), reported; the preview mode exists to pass them, so only
    # its checks decide the exit status.
    for failure in failures:
        print(f"morphsim design: paper mode (known limit): {failure}", file=sys.stderr)
    for failure in preview:
        print(f"morphsim design: preview check failed: {failure}", file=sys.stderr)
    return 1 if preview else 0


def _num(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _print_design(summary: dict) -> None:
    for key in _DESIGN_KEYS:
        print(f"  {key:34s} {summary[key]}")
    ver = summary.get("verification")
    if not ver:
        print("  flown-loop verification            skipped (stride > 1)")
        return
    _print_verification(ver)
    _print_known_limit(ver)
    if summary.get("preview_check"):
        _print_preview(summary["preview_check"])


def _print_known_limit(ver: dict) -> None:
    """The paper mode's loop along the morph, unstable next to the singular curve: the limit
    the preview mode exists to pass."""
    paths = ver["paths"]
    forced = sum(p["unstable_forced_by_the_curve"] for p in paths.values())
    near = sum(p["unstable_avoidable"] for p in paths.values())
    total = sum(p["points"] for p in paths.values())
    hit = sum(1 for p in paths.values() if p["unstable"])
    print(
        f"  paper mode, known limit: along the morph its loop is unstable at {forced + near} of "
        f"{total} samples on {hit} of {len(paths)} plants ({forced} where the singular curve "
        f"forces it, {near} where a gain could stabilize it: next to the curve the "
        "interpolated K_I changes the sign of its determinant elsewhere than phi does; "
        "docs/controller_design.md)"
    )


def _print_preview(check: dict) -> None:
    """The preview loop along its plans, per plant."""
    print(
        f"  preview loop along its plans (every {check['stride_samples']} samples; nominal "
        f"plan {check['plan_seconds']:.1f} s, check {check['seconds']:.1f} s; damping "
        f"required {check['damping_required']}):"
    )
    for name, p in check["plants"].items():
        print(
            f"    plant {name:8s}: {p['unstable_avoidable']} unstable where avoidable, "
            f"{p['unstable_forced_by_the_curve']} forced, {p['below_damping']} below the "
            f"damping, of {p['points']}; max Re {p['max_real_eig_outside_forced']:.4f} 1/s, "
            f"min damping {_num(p['min_damping_stable'])}, plan s {p['plan_s']:.3g}"
        )


def _print_verification(ver: dict) -> None:
    """The flown loop on the dense grid, in the band and along each path."""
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
