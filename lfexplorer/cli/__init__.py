"""The ``lfexplorer`` command line: ``analyze``, ``montecarlo``, ``report``, ``worst-case``,
``verify``, ``sweep``, ``sensitivity``, ``design`` and ``example``.

:mod:`.parser` builds the options (every scenario field is one), :mod:`.options` turns them
into the scenario and the analysis's options, :mod:`.commands` and :mod:`.batch` run the
commands, :mod:`.output` prints text and JSON, :mod:`.progress` draws progress on stderr.
Exit codes: :data:`EXIT_OK`, :data:`EXIT_FAILED` (e.g. an unreachable Dask scheduler, an
unwritable output file), :data:`EXIT_BAD_INPUT` (argparse errors, values the scenario rejects,
out-of-range values with ``--strict``) and :data:`EXIT_UNBOUNDED` (the IQC analysis found no
bound).

Output files are checked to be writable before any computation and written atomically
(:mod:`lfexplorer._files`): a failed write leaves no partial file, and the results computed are
printed all the same. Status messages say their remedies with the CLI's options
(:func:`cli_message`) where the library's name its keywords. Panel is imported only by
``report``.
"""

from __future__ import annotations

import sys

from .._files import OutputError, check_output, write_atomically
from .batch import run_design, run_sensitivity, run_sweep
from .commands import (
    run_analyze,
    run_example,
    run_montecarlo,
    run_report,
    run_verify,
    run_worst_case,
)
from .options import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_OK,
    EXIT_UNBOUNDED,
    BadInput,
    checked_scenario,
    scenario_from,
)
from .output import cli_message
from .parser import build_parser

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_FAILED",
    "EXIT_OK",
    "EXIT_UNBOUNDED",
    "BadInput",
    "OutputError",
    "build_parser",
    "check_output",
    "checked_scenario",
    "cli_message",
    "main",
    "scenario_from",
    "write_atomically",
]

#: The function of each command.
COMMANDS = {
    "worst-case": run_worst_case,
    "design": run_design,
    "sensitivity": run_sensitivity,
    "sweep": run_sweep,
    "analyze": run_analyze,
    "montecarlo": run_montecarlo,
    "report": run_report,
    "example": run_example,
    "verify": run_verify,
}


def main(argv: list[str] | None = None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parser.parse_args(argv or ["example"])  # no arguments: the built-in example
    except SystemExit as exit_:  # argparse: 0 after --help/--version, 2 for errors
        return exit_.code if isinstance(exit_.code, int) else EXIT_BAD_INPUT
    try:
        return COMMANDS[args.command](args)
    except BadInput as error:
        print(f"lfexplorer {args.command}: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (ConnectionError, ImportError, OSError) as error:
        print(f"lfexplorer {args.command}: failed: {error}", file=sys.stderr)
        return EXIT_FAILED
