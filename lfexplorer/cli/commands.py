"""The commands that analyse one scenario: ``analyze``, ``verify``, ``montecarlo``, ``report``,
``worst-case`` and ``example``. Each takes the parsed arguments and returns the exit code.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

from .._files import check_output, write_atomically
from .._records import (
    check_record,
    finite,
    gap,
    monte_carlo_record,
)
from .._validation import integer_in_range
from ..bounds import analyze
from ..engine import Interface
from ..formation import Scenario
from ..montecarlo import monte_carlo
from .options import (
    BOTH,
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_OK,
    EXIT_UNBOUNDED,
    BadInput,
    analysis_options,
    checked_scenario,
    study_options,
)
from .output import cli_analysis_record, emit, exit_code, print_analysis, print_study, scenario_line
from .progress import elapsed, progress_bar, show_progress


# Commands ------------------------------------------------------------------------------------
def _run_analysis(scenario: Scenario, args):
    options = analysis_options(args)
    with elapsed("IQC analysis", shown=show_progress(args)):
        return analyze(scenario, starts=args.starts, **options)


def _run_study(scenario: Scenario, options: dict, disturbance: str, analysis, args):
    with progress_bar(f"Monte-Carlo ({disturbance})", shown=show_progress(args)) as bar:
        return monte_carlo(
            scenario,
            **options,
            disturbance=disturbance,
            analysis=analysis,
            progress=bar,
        )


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
        record = {"command": "analyze", **cli_analysis_record(analysis)}
        if args.certificate is not None:
            record["certificate"] = None if problem else str(args.certificate)
        emit(record)
    else:
        print(f"scenario      {scenario_line(scenario)}")
        print_analysis(analysis)
        if args.certificate is not None and problem is None:
            print(f"certificate   written to {args.certificate} (lfexplorer verify PATH)")
    if problem is not None:
        print(f"lfexplorer analyze: {problem}", file=sys.stderr)
        return EXIT_FAILED
    return exit_code(analysis)


def run_verify(args) -> int:
    from ..engine import CertificateError  # noqa: PLC0415
    from ..formation import verify_formation_certificate  # noqa: PLC0415

    try:
        verification = verify_formation_certificate(args.path)
    except CertificateError as error:
        raise BadInput(f"{args.path}: {error}") from error
    if args.json:
        emit(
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
    options = study_options(args)
    analysis = None
    if args.disturbance in ("worst-case", "search"):
        analysis = _run_analysis(scenario, args)
    study = _run_study(scenario, options, args.disturbance, analysis, args)
    upper = analysis.gamma if analysis is not None else math.nan
    if args.json:
        emit(
            {
                "command": "montecarlo",
                "scenario": dataclasses.asdict(scenario),
                "monte_carlo": monte_carlo_record(study),
                "analysis": None if analysis is None else cli_analysis_record(analysis),
                "gap": finite(gap(upper, study.lower_bound)),
                "check": check_record(study.against(upper)),
            }
        )
    else:
        print(f"scenario      {scenario_line(scenario)}")
        if analysis is not None:
            print_analysis(analysis)
        print_study(study, upper)
    return exit_code(analysis)


def run_report(args) -> int:
    scenario = checked_scenario(args)
    options = study_options(args)
    check_output(args.output, "--output")
    check_output(args.certificate, "--certificate")
    from .. import report  # noqa: PLC0415 (Panel is imported only for reports)

    analysis = _run_analysis(scenario, args)
    problems = []
    problem = _write_certificate(analysis, args.certificate)
    if problem is not None:
        problems.append(problem)
    kinds = BOTH if args.disturbance == "both" else (args.disturbance,)
    studies = [_run_study(scenario, options, kind, analysis, args) for kind in kinds]
    sensitivities = None
    if args.sensitivity:
        from ..sensitivities import sensitivity  # noqa: PLC0415

        with progress_bar("sensitivity", shown=not args.json) as bar:
            sensitivities = sensitivity(scenario, base=analysis, progress=bar)
    actuators = None
    if math.isfinite(analysis.gamma) and analysis.delay_model == "shift":
        from ..formation import actuator_peak  # noqa: PLC0415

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
        emit(_report_record(args, analysis, studies, actuators, sensitivities, written, problem))
    else:
        print(f"scenario      {scenario_line(scenario)}")
        print_analysis(analysis)
        for study in studies:
            print_study(study, upper)
        if actuators is not None:
            print(f"actuators     {actuators.message}")
        if args.certificate is not None and problem is None:
            print(f"certificate   written to {args.certificate} (lfexplorer verify PATH)")
        print(f"report        {args.output}" if written else "report        not written")
    for problem in problems:
        print(f"lfexplorer report: {problem}", file=sys.stderr)
    if any(p.startswith("failed:") for p in problems):
        return EXIT_FAILED
    return exit_code(analysis)


def _report_record(args, analysis, studies, actuators, sensitivities, written, problem) -> dict:
    """The JSON object of ``report --json``."""
    record = {
        "command": "report",
        "output": str(args.output) if written else None,
        "analysis": cli_analysis_record(analysis),
        "monte_carlo": [monte_carlo_record(s) for s in studies],
        "gap": [finite(gap(analysis.gamma, s.lower_bound)) for s in studies],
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
    return record


def run_example(args) -> int:
    from ..engine import (
        actuator_delay_loop,  # noqa: PLC0415
        worst_case_gain,  # noqa: PLC0415
    )

    start = time.perf_counter()
    try:
        system = actuator_delay_loop(bound=args.bound, max_delay=args.max_delay)
        result = worst_case_gain(system, args.horizon, measure=args.measure)
    except (ValueError, TypeError) as error:
        raise BadInput(str(error)) from error
    elapsed = time.perf_counter() - start
    if args.json:
        emit(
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


def run_worst_case(args) -> int:
    from ..montecarlo import worst_case  # noqa: PLC0415

    scenario = checked_scenario(args)
    try:
        seed = integer_in_range("--seed", args.seed, low=0)
    except ValueError as error:
        raise BadInput(f"argument {error}") from error
    check_output(args.output, "--output")
    analysis = _run_analysis(scenario, args)
    with elapsed("member search", shown=show_progress(args)):
        found = worst_case(scenario, analysis=analysis, seed=seed)
    problem = None
    if args.output is not None:
        from .. import report  # noqa: PLC0415 (Panel is imported only for HTML)

        try:
            report.save_replay(args.output, found.replay, title=found.message)
        except OSError as error:
            problem = f"failed: --output {args.output}: {error}"
    if args.json:
        emit(
            {
                "command": "worst-case",
                "scenario": dataclasses.asdict(scenario),
                "analysis": cli_analysis_record(analysis),
                "worst_case": found.rows(),
                "output": None if args.output is None or problem else str(args.output),
            }
        )
    else:
        print(f"scenario      {scenario_line(scenario)}")
        print_analysis(analysis)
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
    return exit_code(analysis)
