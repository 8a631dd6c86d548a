"""``morphsim bound``: the physical limit of every run of a scenario.

This module owns the command's options and what it prints. The solves are
:mod:`morphsim.bounds`'s; CasADi is imported only when a run is solved.
"""

from __future__ import annotations

import argparse
import json
import sys

from morphsim.cli.arguments import (
    Subcommands,
    add_fmus_option,
    add_json_option,
    add_workers_option,
    command,
    ranged_int,
)

__all__ = ["add_bound"]


def add_bound(sub: Subcommands) -> None:
    """``bound``: the minimax optimal control through each run's morph."""
    p = command(
        sub,
        "bound",
        "the physical limit of each run: the best max(|dV|, |dH|) any input reaches",
        _bound,
    )
    p.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/case2.toml")
    p.add_argument(
        "--plant",
        choices=("nonlinear", "lpv"),
        default=None,
        help="bound this plant instead of the scenario's [system] plant",
    )
    p.add_argument("--out", default=None, help="output folder (default results/<scenario>/bounds)")
    add_workers_option(p, 2, "runs solved in parallel, one process each (default 2)")
    p.add_argument(
        "--max-iter",
        type=ranged_int("max-iter", 1, 100000),
        default=None,
        help="IPOPT's iteration limit per solve (default 1500)",
    )
    add_fmus_option(p)
    add_json_option(p)


def _line(r: dict) -> str:
    bound = "-" if r["bound"] is None else f"{r['bound']:.4g}"
    ratio = "-" if r["replay_ratio"] is None else f"{r['replay_ratio']:.3f}"
    extra = "" if r.get("certificate") is None else f"  certificate {r['certificate']:.4g}"
    note = " (cached)" if r["cached"] else f" ({r['solve_time_s']:.0f} s)"
    tail = f"  {r['error']}" if r["error"] else ""
    return (
        f"{r['name']:<12} s {bound:>10}  {r['status']:<26} replay/s {ratio:>6}{extra}{note}{tail}"
    )


def _bound(args: argparse.Namespace) -> int:
    from morphsim.bounds import bound_scenario
    from morphsim.optimal.bound import Tolerances
    from morphsim.scenario import load_scenario

    scenario = load_scenario(args.scenario).overridden(args.plant)
    if scenario.plant == "lpv":
        from morphsim.cli.cosim_commands import ensure_fmus

        ensure_fmus(args)
    out = args.out or f"results/{scenario.name}/bounds"

    def progress(run) -> None:
        print(f"bound: {_line(run.record())}", file=sys.stderr, flush=True)

    tolerances = Tolerances() if args.max_iter is None else Tolerances(max_iter=args.max_iter)
    summary = bound_scenario(scenario, out, args.workers, args.fmus, progress=progress,
                             tolerances=tolerances)  # fmt: skip
    if args.json:
        print(json.dumps(summary))
    else:
        for r in summary["runs"]:
            print(_line(r))
        print(f"{len(summary['runs'])} runs in {summary['wall_time_s']:.0f} s; arrays in {out}")
    failed = [r["name"] for r in summary["runs"] if not r["converged"]]
    if failed:
        print(
            f"morphsim bound: error: {len(failed)} runs did not converge: {', '.join(failed)}",
            file=sys.stderr,
        )
        return 1
    return 0
