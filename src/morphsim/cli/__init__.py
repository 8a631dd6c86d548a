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

This package owns :func:`main`, which runs one command and turns its errors into that line and
status. :mod:`~morphsim.cli.parser` builds the parser, :mod:`~morphsim.cli.arguments` holds the
value types and the options commands share, and the commands live by what they work on:
:mod:`~morphsim.cli.model_commands` (the aircraft model), :mod:`~morphsim.cli.design_commands`
(the controller design) and :mod:`~morphsim.cli.cosim_commands` (the FMUs and scenarios).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

from morphsim.cli.parser import build_parser

__all__ = ["build_parser", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command that ``argv`` names.

    Parameters
    ----------
    argv
        The arguments after ``morphsim``; ``None`` for the process's own (``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: 0 done, 1 a bad file or a failed computation (one line on stderr),
        or the command's own (``design`` 1 for unmet acceptance, ``sweep`` 130 interrupted).
    """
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
