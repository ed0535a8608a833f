"""The ``lfexplorer`` argument parser: every command's options and their converters.

Every scenario parameter is an option (built from :func:`lfexplorer._records.scenario_fields`,
so a new :class:`~lfexplorer.Scenario` field becomes an option by itself); options that are
not given keep the paper's values.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from .._records import (
    scenario_fields,
)
from .._version import __version__
from ..engine import ANALYSIS_DEFAULTS, MAX_STARTS, OPTIMIZERS
from ..formation import ALL_FIELDS, FORMATION_CHOICES
from ..montecarlo import DEFAULT_DISTURBANCE, DISTURBANCES
from ..sensitivities import DEFAULT_STEP
from .options import PREFIX, option_flag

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
    worst = _add_worst_case(command)
    for sub in (analyze_, mc, report, worst):
        _add_scenario_options(sub)
    _add_monte_carlo_options(mc, runs=8000, disturbances=DISTURBANCES)
    _add_monte_carlo_options(report, runs=1000, disturbances=(*DISTURBANCES, "both"))
    _add_outputs(report, analyze_)
    verify = _add_verify(command)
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


def _add_worst_case(command) -> argparse.ArgumentParser:
    """The ``worst-case`` command and its own options (``command`` adds a sub-parser)."""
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
    return worst


def _add_outputs(report: argparse.ArgumentParser, analyze_: argparse.ArgumentParser) -> None:
    """The report's ``--sensitivity`` and ``--output``; both commands' ``--certificate``."""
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


def _add_verify(command) -> argparse.ArgumentParser:
    """The ``verify`` command and its certificate argument."""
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
    return verify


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
        group.add_argument(option_flag(field.name), help=text, **options)
    for name, convert, metavar, text in _TREE_OPTIONS:
        group.add_argument(
            option_flag(name),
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
