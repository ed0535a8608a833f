"""The ``lfexplorer`` command line: ``analyze``, ``montecarlo``, ``report`` (and ``example``).

Every scenario parameter is an option (built from :func:`lfexplorer._records.scenario_fields`,
so a new :class:`~lfexplorer.Scenario` field becomes an option by itself); options that are
not given keep the paper's values. Values outside the ranges the interfaces offer
(:mod:`lfexplorer.formation.fields`) are analysed with a warning on stderr, or refused with
``--strict``. Exit codes: :data:`EXIT_OK`, :data:`EXIT_FAILED` (e.g. an unreachable Dask scheduler,
an unwritable output file), :data:`EXIT_BAD_INPUT` (argparse errors, values the scenario rejects,
out-of-range values with ``--strict``) and :data:`EXIT_UNBOUNDED` (the IQC analysis found no
bound).

Output files are checked to be writable before any computation and written atomically (a
temporary file in the same folder, then :func:`os.replace`): a failed write leaves no partial
file, and the results computed are printed all the same. Status messages say their remedies
with the CLI's options (:func:`cli_message`) where the library's name its keywords. Panel is
imported only by ``report``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import secrets
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

from ._records import (
    analysis_record,
    check_record,
    finite,
    gap,
    monte_carlo_record,
    multiplier_summaries,
    scenario_fields,
)
from ._validation import integer_in_range, worker_count
from ._version import __version__
from .bounds import analyze
from .engine.analysis import ANALYSIS_DEFAULTS, MAX_STARTS, OPTIMIZERS
from .engine.remedies import Interface, rendered
from .formation.fields import ALL_FIELDS, FORMATION_CHOICES, field_value, out_of_range
from .formation.scenario import Scenario, paper_scenario
from .montecarlo.study import DEFAULT_DISTURBANCE, DISTURBANCES, monte_carlo
from .sensitivities import DEFAULT_STEP

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_UNBOUNDED = 0, 1, 2, 3
PREFIX = "scenario_"

UNITS = """\
units: lengths in m, times in s, angles in deg, speeds in m/s. The wind gust d is a force on
the leader [N] of energy ||d||_2 = 1 N s^0.5; both bounds are on the follower's deviation
||delta_E(T)|| [m] from its formation point at the end of the horizon T, relative to the
nominal run. The upper bound is guaranteed for the linearized loop; the Monte-Carlo lower
bound comes from nonlinear simulations of sampled members of the uncertainty set.

ranges: the scenario options show the range the dashboard offers; values outside it are
analysed with a warning on stderr (--strict refuses them with exit code 2).

exit codes: 0 ok, 1 failed (e.g. unreachable Dask scheduler, unwritable output file),
2 bad input, 3 the IQC analysis found no bound."""


#: The studies of ``report --disturbance both``.
BOTH = ("worst-case", "random")


class BadInput(Exception):
    """An option value the analysis rejects (exit code 2)."""


# Parser --------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of all commands."""
    parser = argparse.ArgumentParser(
        prog="lfexplorer",
        description="Guaranteed upper bound (IQC + Riccati) and Monte-Carlo lower bound on how "
        "far a follower quadcopter drifts from its formation point.",
        epilog=UNITS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"lfexplorer {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    def command(name: str, text: str, description: str):
        return commands.add_parser(
            name,
            help=text,
            description=description,
            epilog=UNITS,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )

    analyze_ = command(
        "analyze",
        "guaranteed upper bound on ||delta_E(T)|| [m] (IQC analysis)",
        "Bound the follower's deviation ||delta_E(T)|| [m] for every gust with ||d||_2 <= 1, "
        "every delay in [0, tau_max] and every vehicle uncertainty ||Delta_i||_inf <= b.",
    )
    mc = command(
        "montecarlo",
        "Monte-Carlo lower bound on ||delta_E(T)|| [m] (nonlinear simulations)",
        "Simulate sampled members of the uncertainty set with unit-energy gusts; the largest "
        "||delta_E(T)|| [m] is a lower bound on the worst case. With worst-case gusts (the "
        "default) or --disturbance search the IQC analysis runs first and its upper bound is "
        "printed too.",
    )
    report = command(
        "report",
        "standalone HTML report: both bounds, certificate, Fig. 7 and Fig. 8",
        "Run the IQC analysis and the Monte-Carlo study and write one HTML file that opens "
        "offline (all JavaScript and CSS inline).",
    )
    worst = command(
        "worst-case",
        "the worst member found, replayed on the nonlinear vehicles and animated (HTML)",
        "Run the IQC analysis, start the member search from its extremal signal, and replay "
        "the member whose nonlinear deviation at T is the largest found, with its own "
        "worst-case gust. -o writes the animation (plan view, gust, ||delta_E(t)|| against "
        "the bound) as one HTML file that plays offline.",
    )
    worst.add_argument(
        "--seed", type=int, default=0, help="seed of the member search, >= 0 (default 0)"
    )
    worst.add_argument(
        "-o",
        "--output",
        type=Path,
        default=None,
        help="the HTML file of the animation to write (default: none, print only)",
    )
    for sub in (analyze_, mc, report, worst):
        _add_scenario_options(sub)
    _add_monte_carlo_options(mc, runs=8000, disturbances=DISTURBANCES)
    _add_monte_carlo_options(report, runs=1000, disturbances=(*DISTURBANCES, "both"))
    report.add_argument(
        "--sensitivity",
        action="store_true",
        help="also certify every field a 5 %% step either side and add the ranked "
        "elasticities and the tornado chart (lf.sensitivity; about 30 s on the paper's pair)",
    )
    report.add_argument(
        "-o",
        "--output",
        type=Path,
        default=Path("lfexplorer-report.html"),
        help="the HTML file to write (default lfexplorer-report.html)",
    )
    for sub in (analyze_, report):
        sub.add_argument(
            "--certificate",
            type=Path,
            default=None,
            metavar="PATH",
            help="also write the bound's certificate as JSON (re-check it with "
            "'lfexplorer verify PATH')",
        )
    verify = command(
        "verify",
        "re-check a certificate file independently (scipy's ODE solver)",
        "Rebuild the system and the IQC multipliers from a certificate written by "
        "'analyze --certificate' or result.save_certificate(), and integrate the Riccati "
        "equation at its gamma with scipy's ODE solver. A formation's certificate is a proof "
        "about its scenario: the scenario is re-linearized and compared with the base system, "
        "and every fixed-delay and curvature system is rebuilt from the base, before any "
        "Riccati equation is solved. Exit 0: the claim holds; 3: it does not (including a "
        "claim whose re-check fails numerically); 2: the file is malformed.",
    )
    verify.add_argument("path", type=Path, metavar="PATH", help="the certificate (JSON)")
    _add_sweep(command)
    _add_sensitivity(command)
    _add_design(command)
    verify.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    for sub in (analyze_, mc, report, worst):
        _add_analysis_options(sub)
        sub.add_argument("--json", action="store_true", help="print one JSON object to stdout")
        sub.add_argument(
            "--progress",
            action=argparse.BooleanOptionalAction,
            default=None,
            help="progress on stderr (default: when stderr is a terminal and not --json)",
        )
    _add_example(commands)
    return parser


def _add_analysis_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("IQC analysis (the upper bound)")
    group.add_argument(
        "--starts",
        type=_starts,
        default=2,
        metavar="INT",
        help=f"independent runs of the IQC multiplier optimizer, 1 to {MAX_STARTS}, in "
        "parallel processes; the smallest verified bound is kept (default 2; with --delay-model "
        "shift the undelayed and the curvature analysis run one start each)",
    )
    group.add_argument(
        "--max-evaluations",
        type=_evaluations,
        default=None,
        metavar="INT",
        help="budget of multiplier evaluations of the optimizer, >= 0 (default "
        f"{ANALYSIS_DEFAULTS['max_evaluations']})",
    )
    group.add_argument(
        "--optimality",
        type=_optimality,
        default=None,
        metavar="FLOAT",
        help="largest proven optimality gap 1 - class lower bound / bound for status "
        f"'bounded', in (0, 1) (default {ANALYSIS_DEFAULTS['optimality']:g}); the optimizer "
        "keeps going while the gap is larger",
    )
    group.add_argument(
        "--optimizer",
        choices=OPTIMIZERS,
        default=None,
        help="optimizer of the multiplier parameters: the cutting-plane method, or one of "
        f"scipy's derivative-free methods (default {ANALYSIS_DEFAULTS['optimizer']})",
    )
    group.add_argument(
        "--strict",
        action="store_true",
        help="refuse (exit code 2) scenario values outside the ranges the dashboard offers, "
        "instead of a warning on stderr",
    )


def _starts(text: str) -> int:
    try:
        starts = int(text)
    except ValueError:
        starts = None
    if starts is None or not 1 <= starts <= MAX_STARTS:
        raise argparse.ArgumentTypeError(f"must be an integer in [1, {MAX_STARTS}]; got {text!r}")
    return starts


def _evaluations(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0; got {text!r}")
    return value


def _optimality(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1); got {text!r}")
    return value


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def _add_scenario_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "scenario (defaults: the paper's Section IV; 'offered': the dashboard's range)"
    )
    for field in scenario_fields():
        info = field.info
        unit = f" [{info.unit}]" if info.unit else ""
        default = "auto" if field.default is None else field.default
        options = {"dest": PREFIX + field.name, "default": argparse.SUPPRESS}
        if field.kind is bool:
            options["action"] = argparse.BooleanOptionalAction
            text = f"{info.text} (default: {'yes' if field.default else 'no'})"
        else:
            options["type"] = _optional(field.kind) if field.optional else field.kind
            choices = info.choices or _formation_choices(field.name)
            if choices:
                options["choices"] = choices
            else:
                options["metavar"] = field.kind.__name__.upper()
            text = f"{info.text}{unit} (default {default}{_offered(field.name)})"
        group.add_argument(_option(field.name), help=text, **options)
    for name, convert, metavar, text in _TREE_OPTIONS:
        group.add_argument(
            _option(name),
            dest=PREFIX + name,
            default=argparse.SUPPRESS,
            type=convert,
            metavar=metavar,
            help=text,
        )


def _parents(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be vehicle indices separated by commas, e.g. 0,0,1,1; got {text!r}"
        ) from None


def _geometry(text: str) -> tuple[tuple[float, float], ...]:
    try:
        pairs = [part.split(":") for part in text.split(",")]
        return tuple((float(d), float(phi)) for d, phi in pairs)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be separation:bearing pairs separated by commas, e.g. 2:45,4:-45; got {text!r}"
        ) from None


#: The scenario's tree fields on the command line: (field, parser, metavar, help).
_TREE_OPTIONS = (
    (
        "parents",
        _parents,
        "P1,P2,...",
        "any tree: the vehicle each follower 1, 2, ... follows, one ahead of it (the leader "
        "is 0), e.g. 0,0,1,1 (default: the topology's)",
    ),
    (
        "geometry",
        _geometry,
        "D1:PHI1,D2:PHI2,...",
        "each follower's separation [m] and bearing [deg] behind the vehicle it follows, e.g. "
        "2:45,4:-45 (default: the rule of the topology from --separation and --bearing-deg)",
    ),
)


def _formation_choices(name: str) -> tuple[str, ...]:
    """The choices of a formation field given as strings (the topologies), else ()."""
    choices = FORMATION_CHOICES.get(name, ())
    return tuple(choices) if all(isinstance(c, str) for c in choices) else ()


def _offered(name: str) -> str:
    """``"; offered [0, 1.5] s"``: the range the dashboard offers for a field ('' if none)."""
    if name in ALL_FIELDS:
        field = ALL_FIELDS[name]
        unit = f" {field.unit}" if field.unit else ""
        return f"; offered {field.range_text()}{unit}"
    choices = FORMATION_CHOICES.get(name, ())
    if len(choices) == 2 and all(isinstance(c, int) for c in choices):
        return f"; offered [{choices[0]}, {choices[1]}]"
    return ""


def _optional(kind: type):
    def convert(text: str):
        return None if text.lower() in ("auto", "none") else kind(text)

    convert.__name__ = kind.__name__  # argparse names the type in "invalid float value"
    return convert


def _add_monte_carlo_options(parser, *, runs: int, disturbances: tuple[str, ...]) -> None:
    group = parser.add_argument_group("Monte-Carlo")
    group.add_argument(
        "--runs", type=int, default=runs, help=f"number of runs, >= 1 (default {runs})"
    )
    group.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the study, >= 0; it fixes every draw (default 0)",
    )
    group.add_argument(
        "--n-jobs",
        "--jobs",
        dest="jobs",
        type=int,
        default=-1,
        help="worker processes, >= 1, or negative: all cores (-1, default), all but one (-2) ...",
    )
    group.add_argument(
        "--disturbance",
        choices=disturbances,
        default=DEFAULT_DISTURBANCE,
        help="worst-case: each member's own worst-case gust and, for a tenth of the runs, the "
        "IQC worst case (default: the lower bound that makes the gap meaningful); random: step "
        "gusts of random start, duration and direction (the paper's); search: the member "
        "search's best members, each with its own worst-case gust"
        + ("; both: a worst-case and a random study" if "both" in disturbances else ""),
    )
    group.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the chunks on a Dask cluster, e.g. tcp://host:8786 (needs lfexplorer[dask])",
    )


def _add_example(commands) -> None:
    example = commands.add_parser(
        "example",
        help="analyse the built-in loop: mass-spring plant, PD control, uncertain actuator, "
        "delayed position measurement, force disturbance",
        description="Bound ||p(T)|| [m] of the built-in loop for every force disturbance with "
        "||d||_2 <= 1 N s^0.5, every actuator uncertainty ||Delta||_inf <= BOUND and every "
        "measurement delay in [0, MAX_DELAY] s.",
    )
    example.add_argument(
        "--bound",
        type=float,
        default=0.2,
        help="relative actuator uncertainty ||Delta||_inf, >= 0 (default 0.2)",
    )
    example.add_argument(
        "--max-delay",
        type=float,
        default=0.3,
        help="largest measurement delay [s], >= 0 (default 0.3)",
    )
    example.add_argument(
        "--horizon", type=float, default=10.0, help="horizon T [s], > 0 (default 10)"
    )
    example.add_argument(
        "--measure",
        choices=("terminal", "energy"),
        default="terminal",
        help="terminal: ||e(T)||; energy: ||e||_2 on [0, T] (default terminal)",
    )
    example.add_argument("--json", action="store_true", help="print one JSON object")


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
            message = f"argument {_option(field)}: {message}"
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
                f"argument {_option(field)}: {text}; the analysis was not measured to be "
                "quick there" + ("" if args.strict else " (--strict refuses it)")
                for text in out_of_range({field: value})
            ]
    return messages


def _analysis_options(args: argparse.Namespace) -> dict:
    """The analysis keywords given on the command line (the others keep their defaults)."""
    return {
        name: getattr(args, name)
        for name in ANALYSIS_DEFAULTS
        if getattr(args, name, None) is not None
    }


def _study_options(args: argparse.Namespace) -> dict:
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


# Advice --------------------------------------------------------------------------------------
def cli_message(outcome) -> str:
    """An outcome's message with its remedies in terms of this CLI's options.

    ``outcome`` is an analysis (or any result with ``message`` and ``remedies``); the
    library's messages name its Python keywords (``max_evaluations``), the command line
    the options that do the same (``--max-evaluations``), from the one table
    :data:`lfexplorer.engine.remedies.WORDS`, or says that only the Python API offers it.
    """
    return rendered(outcome.message, outcome.remedies, Interface.CLI, **ANALYSIS_DEFAULTS)


# Progress ------------------------------------------------------------------------------------
class ProgressBar:
    """``progress(done, total)`` as a text bar on ``stream``.

    On a terminal the bar is redrawn in place; elsewhere a line is written every 10 %.
    """

    def __init__(self, stream, what: str, *, width: int = 30):
        self.stream, self.what, self.width = stream, what, width
        self._start = time.perf_counter()
        self._tty = bool(getattr(stream, "isatty", lambda: False)())
        self._last_tenth = -1
        self._drawn = False

    def __call__(self, done: int, total: int) -> None:
        share = done / total if total else 1.0
        tenth = int(10 * share)
        if not self._tty and tenth == self._last_tenth:
            return
        self._last_tenth = tenth
        filled = round(self.width * share)
        bar = "#" * filled + "." * (self.width - filled)
        elapsed = time.perf_counter() - self._start
        line = f"{self.what} [{bar}] {done}/{total} {100 * share:3.0f} % {elapsed:6.1f} s"
        self.stream.write(("\r" + line) if self._tty else line + "\n")
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self._tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()


class Ticker:
    """Elapsed seconds of work that has no progress of its own, redrawn every ``interval``."""

    def __init__(self, stream, what: str, *, interval: float = 0.5):
        self.stream, self.what, self.interval = stream, what, interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._tty = bool(getattr(stream, "isatty", lambda: False)())

    def _run(self):
        start = time.perf_counter()
        if not self._tty:
            self.stream.write(f"{self.what} ...\n")
            self.stream.flush()
            return
        while not self._stop.wait(self.interval):
            self.stream.write(f"\r{self.what} ... {time.perf_counter() - start:5.1f} s")
            self.stream.flush()

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *_):
        self._stop.set()
        self._thread.join()
        if self._tty:
            self.stream.write("\n")
            self.stream.flush()


def _show_progress(args) -> bool:
    if args.progress is not None:
        return args.progress
    return not args.json and sys.stderr.isatty()


# Commands ------------------------------------------------------------------------------------
def _run_analysis(scenario: Scenario, args):
    options = _analysis_options(args)
    if not _show_progress(args):
        return analyze(scenario, starts=args.starts, **options)
    with Ticker(sys.stderr, "IQC analysis"):
        return analyze(scenario, starts=args.starts, **options)


def _run_study(scenario: Scenario, options: dict, disturbance: str, analysis, args):
    bar = ProgressBar(sys.stderr, f"Monte-Carlo ({disturbance})") if _show_progress(args) else None
    try:
        return monte_carlo(
            scenario,
            **options,
            disturbance=disturbance,
            analysis=analysis,
            progress=bar,
        )
    finally:
        if bar is not None:
            bar.close()


def _exit_code(analysis) -> int:
    return EXIT_OK if analysis is None or math.isfinite(analysis.gamma) else EXIT_UNBOUNDED


def _scenario_line(scenario: Scenario) -> str:
    return (
        f"b = {scenario.bound:g}, tau_max = {scenario.max_delay:g} s, T = {scenario.horizon:g} s, "
        f"d_ref = {scenario.separation:g} m at {scenario.bearing_deg:g} deg, "
        f"K_v = {scenario.k_v:g} 1/s, K_omega = {scenario.k_omega:g} rad/(s m), "
        f"{scenario.speed:g} m/s at {scenario.altitude:g} m"
    )


def _print_analysis(analysis) -> None:
    result = analysis.result
    if math.isfinite(analysis.gamma):
        print(f"upper bound   {analysis.gamma:.4f} m (guaranteed for the linearized loop)")
    else:
        print("upper bound   none: the analysis found no bound")
    where = ", at the worst delay evaluated" if analysis.cover is not None else ""
    print(f"nominal       {result.nominal_gamma:.4f} m (no uncertainty, exact{where})")
    if math.isfinite(result.lower_gamma) and math.isfinite(analysis.gamma):
        accuracy = analysis.gamma / result.lower_gamma - 1
        print(
            f"accuracy      the RDE escapes at {result.lower_gamma:.4f} m with these multipliers "
            f"({100 * accuracy:.2f} %)"
        )
    if math.isfinite(analysis.optimality_gap):
        print(
            f"optimality    no multiplier of this IQC class certifies less than "
            f"{analysis.class_lower_bound:.4f} m (proven gap {100 * analysis.optimality_gap:.2f} %)"
        )
    print(f"status        {analysis.status.value}: {cli_message(analysis)}")
    for line in _delay_lines(analysis):
        print(line)
    summaries = multiplier_summaries(result)
    if summaries and math.isfinite(analysis.gamma):
        low = min(float(m.eigenvalues.min()) for m in summaries)
        high = max(float(m.eigenvalues.max()) for m in summaries)
        print(
            f"certificate   {len(summaries)} multiplier matrices, eigenvalues in "
            f"[{low:.3g}, {high:.3g}] (--json lists them)"
        )
    print(
        f"IQC runtime   {analysis.elapsed:.1f} s ({result.riccati_solves} Riccati solves, "
        f"{result.evaluations} multiplier evaluations, {result.states} states)"
    )


def _delay_lines(analysis) -> list[str]:
    """The delay cells of a time-shift analysis, one line per cell."""
    cover = analysis.cover
    if cover is None:
        how = "exact time shifts" if analysis.delay_model == "shift" else "delay cover IQC"
        return [f"delays        {how}"]
    worst = cover.worst_cell
    lines = [
        f"delays        exact time shifts, {len(cover.cells)} cells over [0, "
        f"{cover.cells[-1].high:g}] s; worst [{worst.low:.4g}, {worst.high:.4g}] s: "
        f"{worst.bound:.4f} m (cells add {100 * cover.split_cost:.2f} % to the worst fixed "
        f"delay; curvature {cover.curvature:.3g} m/s^2)"
    ]
    for cell in cover.cells:
        lines.append(
            f"  tau in [{cell.low:.4f}, {cell.high:.4f}] s   bound {cell.bound:.4f} m   "
            f"(ends {cell.ends[0]:.4f} / {cell.ends[1]:.4f} m)"
        )
    return lines


def _print_study(study, upper: float) -> None:
    print(
        f"lower bound   {study.lower_bound:.4f} m (largest of {study.runs} runs, run "
        f"{study.worst_run})"
    )
    print(f"gusts         {study.gusts}")
    if len(study.lower_bound_by_kind) > 1:
        kinds = ", ".join(f"{k} {v:.4f} m" for k, v in study.lower_bound_by_kind.items())
        print(f"by gust kind  {kinds}")
    if math.isfinite(study.linear_lower_bound):
        print(f"linearized    {study.linear_lower_bound:.4f} m (the same members' worst case)")
    if math.isfinite(gap(upper, study.lower_bound)):
        print(f"gap           {100 * gap(upper, study.lower_bound):.1f} % of the upper bound")
    check = study.against(upper)
    if check.exceeded:
        print(f"NOTE          {check.message}")
    print(
        f"MC runtime    {study.elapsed:.1f} s ({study.runs_per_second:.0f} runs/s, "
        f"{_workers(study.n_jobs)}, {study.backend}, seed {study.seed})"
    )


def _workers(n_jobs: int) -> str:
    if n_jobs == -1:
        return "all cores"
    if n_jobs < 0:
        return f"all cores but {-n_jobs - 1}"
    return f"{n_jobs} job{'s' if n_jobs > 1 else ''}"


def _emit(record: dict) -> None:
    print(json.dumps(record, indent=2, allow_nan=False))


def _analysis_record(analysis) -> dict:
    """:func:`analysis_record` with the status message in terms of the CLI's options."""
    record = analysis_record(analysis)
    record["message"] = cli_message(analysis)
    return record


# Output files --------------------------------------------------------------------------------
class OutputError(OSError):
    """An output file that cannot be written (exit code 1, like other failures)."""


def check_output(path: Path | None, option: str) -> None:
    """Fail before a long computation when ``path`` cannot be written.

    Its folder must exist, be a folder and take a new file (tried with a temporary file, so
    read-only file systems and permissions are caught as the write would meet them), and
    ``path`` must not be a folder. Raises :class:`OutputError` naming the option and path.
    """
    if path is None:
        return
    where = f"{option} {path}"
    folder = path.parent
    if not folder.exists():
        raise OutputError(f"{where}: the folder {str(folder)!r} does not exist")
    if not folder.is_dir():
        raise OutputError(f"{where}: {str(folder)!r} is not a folder")
    if path.is_dir():
        raise OutputError(f"{where}: is a folder; give a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{where}: the file exists and is not writable")
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=f".{path.name}.", suffix=".tmp"):
            pass
    except OSError as error:
        reason = error.strerror or str(error)
        raise OutputError(
            f"{where}: the folder {str(folder)!r} is not writable ({reason})"
        ) from error


def write_atomically(path: Path, write) -> Path:
    """Call ``write(temporary_path)`` for a new file in ``path``'s folder, then move it to
    ``path``.

    :func:`os.replace` is atomic within a file system: ``path`` keeps its old content or gets
    the complete new one, never a partial file; the temporary file is removed on failure. The
    new file has the permissions of the file it replaces, or those of a plain
    ``open(path, "w")``.
    """
    path = Path(path)
    temporary = _new_temporary(path)
    try:
        write(temporary)
        if path.exists():
            shutil.copymode(path, temporary)
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise
    return path


def _new_temporary(path: Path) -> Path:
    """A new empty file beside ``path`` (created as ``open`` would: mode 0o666 less umask)."""
    while True:
        candidate = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            os.close(os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return candidate


def _write_certificate(analysis, path: Path | None) -> str | None:
    """Write the certificate if asked; returns why not (None when written or not asked)."""
    if path is None or not math.isfinite(analysis.gamma):
        return None if path is None else "no certificate: there is no bound"
    try:
        write_atomically(path, analysis.save_certificate)
    except ValueError as error:
        return f"no certificate: {error}"
    except OSError as error:
        return f"failed: --certificate {path}: {error}"
    return None


def run_analyze(args) -> int:
    scenario = checked_scenario(args)
    check_output(args.certificate, "--certificate")
    analysis = _run_analysis(scenario, args)
    problem = _write_certificate(analysis, args.certificate)
    if args.json:
        record = {"command": "analyze", **_analysis_record(analysis)}
        if args.certificate is not None:
            record["certificate"] = None if problem else str(args.certificate)
        _emit(record)
    else:
        print(f"scenario      {_scenario_line(scenario)}")
        _print_analysis(analysis)
        if args.certificate is not None and problem is None:
            print(f"certificate   written to {args.certificate} (lfexplorer verify PATH)")
    if problem is not None:
        print(f"lfexplorer analyze: {problem}", file=sys.stderr)
        return EXIT_FAILED
    return _exit_code(analysis)


def run_verify(args) -> int:
    from .engine.certificate import CertificateError  # noqa: PLC0415
    from .formation.certificate import verify_formation_certificate  # noqa: PLC0415

    try:
        verification = verify_formation_certificate(args.path)
    except CertificateError as error:
        raise BadInput(f"{args.path}: {error}") from error
    if args.json:
        _emit(
            {
                "command": "verify",
                "path": str(args.path),
                "verdict": verification.verdict.value,
                "holds": verification.holds,
                "gamma": verification.gamma,
                "message": verification.message,
            }
        )
    else:
        print(f"certificate   {args.path}")
        print(f"verdict       {verification.verdict.value}: {verification.message}")
    if verification.holds:
        return EXIT_OK
    return EXIT_BAD_INPUT if verification.verdict.value == "refused" else EXIT_UNBOUNDED


def run_montecarlo(args) -> int:
    scenario = checked_scenario(args)
    options = _study_options(args)
    analysis = None
    if args.disturbance in ("worst-case", "search"):
        analysis = _run_analysis(scenario, args)
    study = _run_study(scenario, options, args.disturbance, analysis, args)
    upper = analysis.gamma if analysis is not None else math.nan
    if args.json:
        _emit(
            {
                "command": "montecarlo",
                "scenario": dataclasses.asdict(scenario),
                "monte_carlo": monte_carlo_record(study),
                "analysis": None if analysis is None else _analysis_record(analysis),
                "gap": finite(gap(upper, study.lower_bound)),
                "check": check_record(study.against(upper)),
            }
        )
    else:
        print(f"scenario      {_scenario_line(scenario)}")
        if analysis is not None:
            _print_analysis(analysis)
        _print_study(study, upper)
    return _exit_code(analysis)


def run_report(args) -> int:
    scenario = checked_scenario(args)
    options = _study_options(args)
    check_output(args.output, "--output")
    check_output(args.certificate, "--certificate")
    from . import report  # noqa: PLC0415 (Panel is imported only for reports)

    analysis = _run_analysis(scenario, args)
    problems = []
    problem = _write_certificate(analysis, args.certificate)
    if problem is not None:
        problems.append(problem)
    kinds = BOTH if args.disturbance == "both" else (args.disturbance,)
    studies = [_run_study(scenario, options, kind, analysis, args) for kind in kinds]
    sensitivities = None
    if args.sensitivity:
        from .sensitivities import sensitivity  # noqa: PLC0415

        bar = None if args.json else ProgressBar(sys.stderr, "sensitivity")
        try:
            sensitivities = sensitivity(scenario, base=analysis, progress=bar)
        finally:
            if bar is not None:
                bar.close()
    actuators = None
    if math.isfinite(analysis.gamma) and analysis.delay_model == "shift":
        from .formation.actuators import actuator_peak  # noqa: PLC0415

        actuators = actuator_peak(scenario, analysis=analysis)
    first, replay = studies[0], None
    if first.worst_run >= 0:
        try:
            replay = first.replay(first.worst_run, bound=analysis.gamma)
        except (ValueError, RuntimeError) as error:  # the report is written without it
            problems.append(f"the replay of run {first.worst_run} failed: {error}")
    try:
        report.save_report(
            args.output,
            scenario,
            analysis=analysis,
            studies=studies,
            interface=Interface.CLI,
            sensitivities=sensitivities,
            actuators=actuators,
            replay=replay,
        )
    except OSError as error:  # the results are printed all the same
        problems.append(f"failed: --output {args.output}: {error}")
        written = False
    else:
        written = True
    upper = analysis.gamma
    if args.json:
        record = {
            "command": "report",
            "output": str(args.output) if written else None,
            "analysis": _analysis_record(analysis),
            "monte_carlo": [monte_carlo_record(s) for s in studies],
            "gap": [finite(gap(upper, s.lower_bound)) for s in studies],
        }
        if actuators is not None:
            record["actuators"] = actuators.rows()[0]
        if sensitivities is not None:
            record["sensitivity"] = {
                "status": sensitivities.status,
                "message": sensitivities.message,
                "fields": sensitivities.rows(),
            }
        if args.certificate is not None:
            record["certificate"] = None if problem else str(args.certificate)
        _emit(record)
    else:
        print(f"scenario      {_scenario_line(scenario)}")
        _print_analysis(analysis)
        for study in studies:
            _print_study(study, upper)
        if actuators is not None:
            print(f"actuators     {actuators.message}")
        if args.certificate is not None and problem is None:
            print(f"certificate   written to {args.certificate} (lfexplorer verify PATH)")
        print(f"report        {args.output}" if written else "report        not written")
    for problem in problems:
        print(f"lfexplorer report: {problem}", file=sys.stderr)
    if any(p.startswith("failed:") for p in problems):
        return EXIT_FAILED
    return _exit_code(analysis)


def run_example(args) -> int:
    from .engine.analysis import worst_case_gain  # noqa: PLC0415
    from .engine.examples import actuator_delay_loop  # noqa: PLC0415

    start = time.perf_counter()
    try:
        system = actuator_delay_loop(bound=args.bound, max_delay=args.max_delay)
        result = worst_case_gain(system, args.horizon, measure=args.measure)
    except (ValueError, TypeError) as error:
        raise BadInput(str(error)) from error
    elapsed = time.perf_counter() - start
    if args.json:
        _emit(
            {
                "bound": finite(result.gamma),
                "nominal_gain": result.nominal_gamma,
                "status": result.status.value,
                "message": result.message,
                "elapsed_s": elapsed,
                "riccati_solves": result.riccati_solves,
                "horizon_s": result.horizon,
                "measure": result.measure,
            }
        )
    else:
        print(f"system        {system.describe()}")
        print(f"horizon       T = {result.horizon:g} s, measure = {result.measure}")
        print(f"nominal gain  {result.nominal_gamma:.6g} m per unit ||d||_2 (no uncertainty)")
        if result.bounded:
            print(f"upper bound   {result.gamma:.6g} m per unit ||d||_2 (guaranteed)")
        print(f"status        {result.status.value}: {result.message}")
        print(
            f"runtime       {elapsed:.3f} s ({result.riccati_solves} Riccati solves, "
            f"{result.states} states in the extended system)"
        )
    return EXIT_OK if result.bounded else EXIT_UNBOUNDED


#: Short names of sweep parameters (the Scenario field names work too).
SWEEP_ALIASES = {"b": "bound", "tau": "max_delay", "tau_max": "max_delay", "T": "horizon"}


def _add_sweep(command) -> None:
    sweep = command(
        "sweep",
        "bounds along one scenario parameter, in parallel, through the shared cache",
        "Analyse the scenario at every value of one parameter (lf.sweep): in parallel "
        "processes (joblib) or on a Dask cluster; results are stored in the cache the "
        "dashboard and the notebooks read ($LFEXPLORER_CACHE, default ~/.cache/lfexplorer), "
        "and values already stored are read, not recomputed.",
    )
    _add_scenario_options(sweep)
    sweep.add_argument(
        "--param",
        nargs=2,
        required=True,
        metavar=("NAME", "VALUES"),
        help="the parameter (b, tau, T or a scenario option's name such as k_v) and its "
        "values: 'start:stop:count' (both ends included, e.g. 0.1:0.3:11) or a comma list",
    )
    _add_batch_options(sweep, "scenarios")


def run_sweep(args) -> int:
    from .cache import ResultCache  # noqa: PLC0415
    from .sweep import parse_range, scenarios_along, sweep  # noqa: PLC0415

    base = checked_scenario(args)
    name = SWEEP_ALIASES.get(args.param[0], args.param[0])
    try:
        values = parse_range(args.param[1])
        scenarios = scenarios_along(base, name, values)
    except (TypeError, ValueError) as error:
        raise BadInput(f"argument --param: {error}") from error
    for value in values:
        for message in out_of_range({name: value}):
            if args.strict:
                raise BadInput(f"argument --param: {message} (--strict)")
            print(f"lfexplorer sweep: warning: argument --param: {message}", file=sys.stderr)
    try:
        worker_count(args.n_jobs, name="--n-jobs")
    except ValueError as error:
        raise BadInput(f"argument {error}") from error
    cache = ResultCache(args.cache) if args.cache is not None else None

    def progress(done, total):
        if not args.json and sys.stderr.isatty():
            print(f"\r{done} of {total} scenarios", end="", file=sys.stderr, flush=True)

    result = sweep(
        scenarios,
        n_jobs=args.n_jobs,
        backend=args.backend,
        scheduler=args.scheduler,
        cache=cache,
        progress=progress,
    )
    if args.json:
        _emit(
            {
                "command": "sweep",
                "parameter": name,
                "status": result.status,
                "message": result.message,
                "elapsed_s": result.elapsed,
                "rows": [
                    {**row, "message": row["message"] if a is None else cli_message(a)}
                    for row, a in zip(result.rows(), result.analyses, strict=True)
                ],
            }
        )
    else:
        print(f"sweep of {name}: {result.message}")
        width = max(12, len(name))
        print(f"{name:>{width}}  {'bound [m]':>10}  {'status':<24}  cached")
        for row in result.rows():
            bound = "none" if row["bound_m"] is None else f"{row['bound_m']:.4f}"
            print(f"{row[name]:>{width}g}  {bound:>10}  {row['status']:<24}  {row['cached']}")
    if result.status == "failed":
        return EXIT_FAILED
    return EXIT_OK if all(math.isfinite(g) for g in result.gammas) else EXIT_UNBOUNDED


def _add_batch_options(parser, what: str) -> None:
    """The options of a command that analyses many scenarios through the cache (``sweep``,
    ``sensitivity``): where they run, the cache, JSON output and ``--strict``."""
    parser.add_argument(
        "--n-jobs",
        "--jobs",
        dest="n_jobs",
        type=int,
        default=None,
        help=f"{what} at a time, >= 1, or negative: all cores (-1), all but one (-2) ... "
        "(default: one per CPU)",
    )
    parser.add_argument(
        "--backend", choices=("loky", "dask"), default="loky", help="where the analyses run"
    )
    parser.add_argument(
        "--scheduler", default=None, help="with --backend dask: the scheduler's address"
    )
    parser.add_argument(
        "--cache", type=Path, default=None, metavar="DIR", help="the cache folder to use"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument(
        "--strict", action="store_true", help="refuse values outside the offered ranges"
    )


def _add_sensitivity(command) -> None:
    sensitivity = command(
        "sensitivity",
        "certified bounds a step either side of every field, and the elasticities",
        "Analyse the scenario, then every numeric field (the sliders' and the vehicle's and "
        "controller's parameters) a relative step below and above, each bound certified and "
        "started from the scenario's own multipliers (lf.sensitivity); print them ranked by "
        "elasticity d ln(bound) / d ln(field), the fields that lose the bound first. Results "
        "are stored in the shared cache.",
    )
    _add_scenario_options(sensitivity)
    sensitivity.add_argument(
        "--fields",
        nargs="+",
        default=None,
        metavar="NAME",
        help="the fields to move (default: every numeric field whose value is not 0), e.g. "
        "controller.velocity k_v",
    )
    sensitivity.add_argument(
        "--step",
        type=float,
        default=DEFAULT_STEP,
        help=f"relative step, in (0, 0.5] (default {DEFAULT_STEP:g})",
    )
    _add_batch_options(sensitivity, "analyses")


def _batch_inputs(args):
    """``(scenario, cache)`` of a command with :func:`_add_batch_options`, its ``--n-jobs``
    checked (the shared cache: None)."""
    from .cache import ResultCache  # noqa: PLC0415

    scenario = checked_scenario(args)
    try:
        worker_count(args.n_jobs, name="--n-jobs")
    except ValueError as error:
        raise BadInput(f"argument {error}") from error
    return scenario, (ResultCache(args.cache) if args.cache is not None else None)


def run_sensitivity(args) -> int:
    from .sensitivities import sensitivity  # noqa: PLC0415

    scenario, cache = _batch_inputs(args)
    bar = None if args.json else ProgressBar(sys.stderr, "sensitivity")
    try:
        result = sensitivity(
            scenario,
            args.fields,
            step=args.step,
            n_jobs=args.n_jobs,
            backend=args.backend,
            scheduler=args.scheduler,
            cache=cache,
            progress=bar,
        )
    except (TypeError, ValueError) as error:
        name = getattr(error, "argument", None)
        option = f"--{name}" if name in ("fields", "step") else "input"
        raise BadInput(f"argument {option}: {error}") from error
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        _emit(
            {
                "command": "sensitivity",
                "status": result.status,
                "message": result.message,
                "elapsed_s": result.elapsed,
                "step": result.step,
                "bound_m": _finite_or_none(result.base.gamma),
                "base_status": result.base.status.value,
                "fields": result.rows(),
            }
        )
    else:
        print(f"bound {result.base.gamma:.4f} m ({result.base.status.value}); {result.message}")
        width = max([len(f.name) for f in result.fields] + [5])
        print(
            f"{'field':<{width}}  {'value':>9}  {'below [m]':>9}  {'above [m]':>9}  "
            f"{'elasticity':>10}  status"
        )
        for entry in result.ranked():
            elasticity = (
                f"{round(entry.elasticity, 3) + 0.0:+.3f}"
                if math.isfinite(entry.elasticity)
                else "-"
            )
            print(
                f"{entry.name:<{width}}  {entry.value:>9.4g}  {_metres_text(entry.bound_below)}"
                f"  {_metres_text(entry.bound_above)}  {elasticity:>10}  {entry.status}"
            )
    if result.status == "failed":
        return EXIT_FAILED
    return EXIT_OK if result.status == "complete" else EXIT_UNBOUNDED


def _add_design(command) -> None:
    design = command(
        "design",
        "the gains with the lowest certified drift under actuator and robustness constraints",
        "Minimize the certified drift over the chosen fields (lf.design: a pattern search, "
        "every candidate's bound certified at the current design's multipliers) subject to "
        "the guaranteed rotor-command peak staying within the margin to the rotor limits and "
        "the bound surviving 1.25 x b and 1.25 x tau_max; then a worst-case Monte-Carlo of the "
        "design on the nonlinear simulator with rotor saturation. Prints the design and every "
        "poll; exit 0 with a design, 3 if the start has no bound or breaks a constraint.",
    )
    _add_scenario_options(design)
    design.add_argument(
        "--over",
        nargs="+",
        default=None,
        metavar="NAME",
        help="the fields to design (default: k_v k_omega controller.velocity "
        "controller.velocity_integral)",
    )
    design.add_argument(
        "--margin-share",
        type=float,
        default=1.0,
        help="largest guaranteed rotor-command peak as a share of the margin, in (0, 1]",
    )
    design.add_argument(
        "--robustness",
        type=float,
        default=1.25,
        help="the design must keep a bound at this times b and tau_max, in [1, 2] (default 1.25)",
    )
    design.add_argument(
        "--time-budget",
        type=float,
        default=120.0,
        help="wall time of the whole design [s] (default 120)",
    )
    design.add_argument(
        "--runs", type=int, default=400, help="worst-case Monte-Carlo runs of the design (0: none)"
    )
    design.add_argument(
        "--polish", action="store_true", help="also analyse the design cold (proves the gap)"
    )
    _add_batch_options(design, "candidates")


def run_design(args) -> int:
    from .design import DEFAULT_OVER, design  # noqa: PLC0415

    scenario, cache = _batch_inputs(args)

    def progress(iteration, drift, message):
        if not args.json:
            print(f"  {message} (certified drift {drift:.4f} m)", file=sys.stderr, flush=True)

    try:
        result = design(
            scenario,
            DEFAULT_OVER if args.over is None else tuple(args.over),
            margin_share=args.margin_share,
            robustness=args.robustness,
            time_budget=args.time_budget,
            runs=args.runs,
            n_jobs=args.n_jobs,
            backend=args.backend,
            scheduler=args.scheduler,
            cache=cache,
            progress=progress,
            polish=args.polish,
        )
    except (TypeError, ValueError) as error:
        name = getattr(error, "argument", None)
        options = ("over", "margin_share", "robustness", "time_budget", "runs")
        option = f"--{name.replace('_', '-')}" if name in options else "input"
        raise BadInput(f"argument {option}: {error}") from error
    peak = result.peak
    if args.json:
        _emit(
            {
                "command": "design",
                "status": result.status,
                "message": result.message,
                "elapsed_s": result.elapsed,
                "start_drift_m": _finite_or_none(result.start_drift),
                "drift_m": _finite_or_none(result.drift),
                "improvement": None if math.isnan(result.improvement) else result.improvement,
                "feasible": result.feasible,
                "values": result.values,
                "actuators": None if peak is None else peak.rows()[0],
                "robust_drift_m": None
                if result.robust is None
                else _finite_or_none(result.robust.gamma),
                "monte_carlo": None
                if result.monte_carlo is None
                else monte_carlo_record(result.monte_carlo),
                "iterates": result.rows(),
            }
        )
    else:
        print(result.message)
        width = max(len(name) for name in result.over)
        for name in result.over:
            before, after = float(field_value(scenario, name)), result.values[name]
            print(f"  {name:<{width}}  {before:>8.4g} -> {after:<8.4g}")
        if peak is not None:
            print(f"actuators     {peak.message}")
    if result.status in ("no bound", "infeasible start"):
        return EXIT_UNBOUNDED
    return EXIT_OK


def _finite_or_none(value: float):
    return value if math.isfinite(value) else None


def _metres_text(value: float) -> str:
    if math.isnan(value):
        return f"{'-':>9}"
    return f"{'none':>9}" if math.isinf(value) else f"{value:>9.4f}"


def run_worst_case(args) -> int:
    from .montecarlo.worst_case import worst_case  # noqa: PLC0415

    scenario = checked_scenario(args)
    try:
        seed = integer_in_range("--seed", args.seed, low=0)
    except ValueError as error:
        raise BadInput(f"argument {error}") from error
    check_output(args.output, "--output")
    analysis = _run_analysis(scenario, args)
    if _show_progress(args):
        with Ticker(sys.stderr, "member search"):
            found = worst_case(scenario, analysis=analysis, seed=seed)
    else:
        found = worst_case(scenario, analysis=analysis, seed=seed)
    problem = None
    if args.output is not None:
        from . import report  # noqa: PLC0415 (Panel is imported only for HTML)

        try:
            report.save_replay(args.output, found.replay, title=found.message)
        except OSError as error:
            problem = f"failed: --output {args.output}: {error}"
    if args.json:
        _emit(
            {
                "command": "worst-case",
                "scenario": dataclasses.asdict(scenario),
                "analysis": _analysis_record(analysis),
                "worst_case": found.rows(),
                "output": None if args.output is None or problem else str(args.output),
            }
        )
    else:
        print(f"scenario      {_scenario_line(scenario)}")
        _print_analysis(analysis)
        replay = found.replay
        print(
            f"worst member  ||delta_E(T)|| = {replay.final:.4f} m nonlinear, "
            f"{found.linear:.4f} m linearized"
            + (
                f" ({100 * found.of_bound:.1f} % of the bound)"
                if math.isfinite(found.of_bound)
                else ""
            )
        )
        print(f"delays        {', '.join(f'{tau:.4f}' for tau in replay.delays)} s")
        print(f"check         {found.check.status}: {found.check.message}")
        print(f"search        {found.search.evaluations} members scored in {found.elapsed:.1f} s")
        if args.output is not None and problem is None:
            print(f"animation     {args.output}")
    if problem is not None:
        print(f"lfexplorer worst-case: {problem}", file=sys.stderr)
        return EXIT_FAILED
    return _exit_code(analysis)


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
