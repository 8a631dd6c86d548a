"""The ``morphsim`` argument parser.

This module owns :func:`build_parser`: the top-level parser with ``--version`` and the
subcommands in the order ``morphsim --help`` lists them. Each subcommand's options are added
by the command module that runs it.
"""

from __future__ import annotations

import argparse

from morphsim import __version__
from morphsim.cli import bound_commands as bound
from morphsim.cli import cosim_commands as cosim
from morphsim.cli import design_commands as design
from morphsim.cli import model_commands as model
from morphsim.cli.arguments import Parser

__all__ = ["build_parser"]

#: Each adds one subcommand (two for ``trim`` and ``linearize``), in the order of the help.
_SUBCOMMANDS = (
    model.add_reproduce,
    model.add_trim_and_linearize,
    model.add_calibrate,
    model.add_openloop,
    design.add_design_model,
    design.add_design,
    model.add_simulate,
    cosim.add_paper,
    cosim.add_build_fmus,
    cosim.add_export_ssp,
    cosim.add_run,
    cosim.add_sweep,
    cosim.add_check_steps,
    cosim.add_cosim,
    bound.add_bound,
    model.add_envelope,
)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``morphsim``; the parsed ``args.func(args)`` runs the command."""
    parser = Parser(prog="morphsim", description="The ``morphsim`` command line.")
    parser.add_argument("--version", action="version", version=f"morphsim {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for add in _SUBCOMMANDS:
        add(sub)
    return parser
