"""What the parsed arguments give: the scenario (:func:`scenario_from`, checked against the
offered ranges by :func:`checked_scenario`), the analysis's and the study's options, the exit
codes and :class:`BadInput`.

Values outside the ranges the interfaces offer (:mod:`lfexplorer.formation.fields`) are
analysed with a warning on stderr, or refused with ``--strict`` (exit code
:data:`EXIT_BAD_INPUT`).
"""

from __future__ import annotations

import argparse
import sys

from .._validation import integer_in_range, worker_count
from ..engine import ANALYSIS_DEFAULTS
from ..formation import Scenario, out_of_range, paper_scenario

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_UNBOUNDED = 0, 1, 2, 3
PREFIX = "scenario_"


#: The studies of ``report --disturbance both``.
BOTH = ("worst-case", "random")


class BadInput(Exception):
    """An option value the analysis rejects (exit code 2)."""


def option_flag(name: str) -> str:
    return "--" + name.replace("_", "-")


# Inputs --------------------------------------------------------------------------------------
def scenario_from(args: argparse.Namespace) -> Scenario:
    """The paper's scenario with the options given on the command line."""
    given = {
        name[len(PREFIX) :]: value for name, value in vars(args).items() if name.startswith(PREFIX)
    }
    try:
        return paper_scenario().with_values(given)
    except (TypeError, ValueError) as error:
        message = str(error)
        field = getattr(error, "argument", None)  # the checks name the field as data
        if field in given:
            message = f"argument {option_flag(field)}: {message}"
        raise BadInput(message) from error


def checked_scenario(args: argparse.Namespace) -> Scenario:
    """:func:`scenario_from`, with a warning on stderr for each value outside the ranges the
    interfaces offer (:func:`lfexplorer.formation.fields.out_of_range`); with ``--strict`` the first
    such value is refused (:class:`BadInput`)."""
    scenario = scenario_from(args)
    for message in range_warnings(args):
        if args.strict:
            raise BadInput(f"{message} (--strict)")
        print(f"lfexplorer {args.command}: warning: {message}", file=sys.stderr)
    return scenario


def range_warnings(args: argparse.Namespace) -> list[str]:
    """One message per scenario option given outside the range the dashboard offers."""
    messages = []
    for name, value in vars(args).items():
        if name.startswith(PREFIX) and value is not None:
            field = name[len(PREFIX) :]
            messages += [
                f"argument {option_flag(field)}: {text}; the analysis was not measured to be "
                "quick there" + ("" if args.strict else " (--strict refuses it)")
                for text in out_of_range({field: value})
            ]
    return messages


def analysis_options(args: argparse.Namespace) -> dict:
    """The analysis keywords given on the command line (the others keep their defaults)."""
    return {
        name: getattr(args, name)
        for name in ANALYSIS_DEFAULTS
        if getattr(args, name, None) is not None
    }


def study_options(args: argparse.Namespace) -> dict:
    try:
        runs = integer_in_range("--runs", args.runs, low=1)
        seed = integer_in_range("--seed", args.seed, low=0)
        worker_count(args.jobs, name="--n-jobs")
    except ValueError as error:
        raise BadInput(f"argument {error}") from error
    options = {"runs": runs, "seed": seed, "n_jobs": args.jobs}
    if args.scheduler:
        options.update(backend="dask", scheduler=args.scheduler)
    return options


def batch_inputs(args):
    """``(scenario, cache)`` of a command with :func:`_add_batch_options`, its ``--n-jobs``
    checked (the shared cache: None)."""
    from ..cache import ResultCache  # noqa: PLC0415

    scenario = checked_scenario(args)
    try:
        worker_count(args.n_jobs, name="--n-jobs")
    except ValueError as error:
        raise BadInput(f"argument {error}") from error
    return scenario, (ResultCache(args.cache) if args.cache is not None else None)
