"""How the ``morphsim`` commands read their arguments.

This module owns the parser class whose errors are one line (exit status 2), the value types
that check a number's range and name the value in their error, the options several commands
share (a shape and flight condition, a scenario and its FMUs, the run options, ``--json``,
``--params``, ``--workers``, ``--format``), :func:`command` that adds one subcommand, and the
helpers that turn the shared options into the library's arguments.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from morphsim.aircraft.parameters import (
    SPAN_RATIO_RANGE,
    SWEEP_RATIO_RANGE,
    AircraftParameters,
)

__all__ = [
    "Parser",
    "Run",
    "Subcommands",
    "ValuedOption",
    "add_fmus_option",
    "add_format_option",
    "add_json_option",
    "add_params_option",
    "add_point_arguments",
    "add_run_options",
    "add_scenario_arguments",
    "add_valued_options",
    "add_workers_option",
    "command",
    "flight",
    "grid_size",
    "pair",
    "params",
    "ranged_float",
    "ranged_int",
    "scenario_of",
]

#: What a subcommand runs: the parsed arguments in, the exit status out.
Run = Callable[[argparse.Namespace], int]
#: The subcommands of a parser, as ``add_subparsers`` returns them.
Subcommands = argparse._SubParsersAction
#: An option that takes a value: flag, value type (``None``: the string as given), default, help.
ValuedOption = tuple[str, Callable[[str], object] | None, object, str]


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, without the usage block."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def ranged_float(name: str, low: float, high: float) -> Callable[[str], float]:
    """The value type of a finite number in ``[low, high]``, called ``name`` in its errors."""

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


def ranged_int(name: str, low: int, high: int) -> Callable[[str], int]:
    """The value type of an integer in ``[low, high]``, called ``name`` in its errors."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = low - 1  # not an integer: the same error as one out of range
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} is not an integer in [{low}, {high}]"
            )
        return value

    return parse


def pair(name: str, low: int, high: int) -> Callable[[str], tuple[int, int]]:
    """The value type of two integers in ``[low, high]``, written ``4,3`` or ``4x3``."""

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


grid_size = ranged_int("grid size", 2, 401)
_SWEEP_RATIO = ranged_float("sweep ratio lambda", *SWEEP_RATIO_RANGE)
_SPAN_RATIO = ranged_float("span ratio xi", *SPAN_RATIO_RANGE)
_AIRSPEED = ranged_float("airspeed V (m/s)", 50.0, 350.0)
_ALTITUDE = ranged_float("altitude h (m)", 0.0, 20000.0)
_COMMUNICATION_STEP = ranged_float("communication step (s)", 1e-5, 1.0)


def command(sub: Subcommands, name: str, help: str, run: Run) -> argparse.ArgumentParser:
    """Add the subcommand ``name`` that ``run(args)`` carries out; return its parser."""
    p = sub.add_parser(name, help=help)
    p.set_defaults(func=run)
    return p


def add_valued_options(p: argparse.ArgumentParser, *options: ValuedOption) -> None:
    """Add options that take a value, each ``(flag, value type, default, help)``, in order."""
    for flag, value, default, help in options:
        p.add_argument(flag, type=value, default=default, help=help)


def add_json_option(
    p: argparse.ArgumentParser, help: str = "print one JSON object instead of text"
) -> None:
    """``--json``: the result as one JSON object on stdout."""
    p.add_argument("--json", action="store_true", help=help)


def add_params_option(
    p: argparse.ArgumentParser,
    help: str = "aircraft parameter file (JSON; default: the shipped one)",
) -> None:
    """``--params``: the aircraft parameter file, read by :func:`params`."""
    p.add_argument("--params", default=None, help=help)


def add_workers_option(
    p: argparse.ArgumentParser, default: int | None, help: str, most: int = 64
) -> None:
    """``--workers``: how many processes, 1 to ``most``."""
    p.add_argument("--workers", type=ranged_int("workers", 1, most), default=default, help=help)


def add_fmus_option(p: argparse.ArgumentParser) -> None:
    """``--fmus``: the FMUs' folder, where the commands build those missing or out of date."""
    p.add_argument(
        "--fmus",
        default="results/fmus",
        help="folder of the FMUs, built there when missing or out of date (results/fmus)",
    )


def add_point_arguments(p: argparse.ArgumentParser, required: bool = True) -> None:
    """A shape (``--sweep``, ``--span``) and a flight condition (``--V``, ``--h``)."""
    for flag, value, metavar, help in (
        ("--sweep", _SWEEP_RATIO, "LAMBDA", "sweep ratio Lambda/45 deg, [0, 1]"),
        ("--span", _SPAN_RATIO, "XI", "span ratio Delta/l1, [0, 0.8]"),
    ):
        p.add_argument(flag, type=value, required=required, metavar=metavar, help=help)
    p.add_argument("--V", dest="V_mps", type=_AIRSPEED, help="airspeed, m/s (default 170.15)")
    p.add_argument("--h", dest="h_m", type=_ALTITUDE, help="altitude, m (default 9144)")
    add_params_option(p, "parameter file (default: the shipped one)")


def flight(args: argparse.Namespace) -> dict:
    """The airspeed and altitude of ``--V`` and ``--h``, the trim's defaults where not given."""
    from morphsim.aircraft.trim import H0_M, V0_MPS

    return {
        "V_mps": V0_MPS if args.V_mps is None else args.V_mps,
        "h_m": H0_M if args.h_m is None else args.h_m,
    }


def params(args: argparse.Namespace) -> AircraftParameters:
    """The aircraft parameters of ``--params``, the shipped ones where not given."""
    from morphsim.aircraft.parameters import load_parameters

    return load_parameters(getattr(args, "params", None))


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """The scenario file, ``--plant`` and ``--controllers`` over its own, and ``--fmus``, where
    its runs find the FMUs."""
    from morphsim.scenario import CONTROLLER_FMUS, PLANT_FMUS

    p.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/case1.toml")
    p.add_argument(
        "--plant",
        choices=tuple(PLANT_FMUS),
        default=None,
        help="fly this plant instead of the scenario's [system] plant (the name, and so the "
        "default output folder, gains _PLANT)",
    )
    p.add_argument(
        "--controllers",
        type=_names(tuple(CONTROLLER_FMUS)),
        default=None,
        metavar="LIST",
        help=f"comma-separated, of {', '.join(CONTROLLER_FMUS)}: these instead of the "
        "scenario's (the name gains _LIST)",
    )
    p.add_argument(
        "--mode",
        choices=("paper", "preview"),
        default=None,
        help="the controllers' mode for every run, over a variation's and [system.controller]'s:"
        " paper (the paper's laws about the trim) or preview (a plan through the commanded "
        "morph, re-planned in flight; the name gains _MODE unless nothing changes)",
    )
    add_fmus_option(p)


def _names(choices: tuple[str, ...]):
    """An argument type: a comma-separated list of ``choices``, each named when it is not."""

    def parse(text: str) -> list[str]:
        names = [n.strip() for n in text.split(",") if n.strip()]
        bad = [n for n in names if n not in choices]
        if not names or bad:
            raise argparse.ArgumentTypeError(
                f"{text!r}: {', '.join(map(repr, bad)) or 'no name'} is not one of "
                f"{', '.join(choices)}"
            )
        return names

    return parse


def scenario_of(args: argparse.Namespace):
    """The scenario file of ``args`` with its ``--plant``, ``--controllers`` and ``--mode``."""
    from morphsim.scenario import load_scenario

    return load_scenario(args.scenario).overridden(
        args.plant, args.controllers, getattr(args, "mode", None)
    )


def add_run_options(p: argparse.ArgumentParser, out: str, step_help: str) -> None:
    """``--out``, ``--workers``, ``--step`` and ``--json`` of the commands that run scenarios."""
    p.add_argument("--out", default=None, help=f"output folder (default {out})")
    add_workers_option(p, 1, "runs in parallel, one process each (default 1)")
    p.add_argument("--step", type=_COMMUNICATION_STEP, default=None, help=step_help)
    add_json_option(p)


def add_format_option(p: argparse.ArgumentParser) -> None:
    """``--format``: the per-run tables as CSV or npz."""
    p.add_argument(
        "--format",
        choices=("csv", "npz"),
        default="csv",
        help="per-run tables: csv (default) or compressed npz, about 4x smaller; "
        "both hold every FMU output plus dV_mps and dH_m",
    )
