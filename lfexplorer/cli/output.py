"""The command line's text and JSON output: the analysis, the studies, the records, and status
messages whose remedies name the CLI's options (:func:`cli_message`).
"""

from __future__ import annotations

import json
import math

from .._records import (
    analysis_record,
    gap,
    multiplier_summaries,
)
from ..engine import ANALYSIS_DEFAULTS, Interface, rendered
from ..formation import Scenario
from .options import EXIT_OK, EXIT_UNBOUNDED


# Advice --------------------------------------------------------------------------------------
def cli_message(outcome) -> str:
    """An outcome's message with its remedies in terms of this CLI's options.

    ``outcome`` is an analysis (or any result with ``message`` and ``remedies``); the
    library's messages name its Python keywords (``max_evaluations``), the command line
    the options that do the same (``--max-evaluations``), from the one table
    :data:`lfexplorer.engine.remedies.WORDS`, or says that only the Python API offers it.
    """
    return rendered(outcome.message, outcome.remedies, Interface.CLI, **ANALYSIS_DEFAULTS)


def exit_code(analysis) -> int:
    return EXIT_OK if analysis is None or math.isfinite(analysis.gamma) else EXIT_UNBOUNDED


def scenario_line(scenario: Scenario) -> str:
    return (
        f"b = {scenario.bound:g}, tau_max = {scenario.max_delay:g} s, T = {scenario.horizon:g} s, "
        f"d_ref = {scenario.separation:g} m at {scenario.bearing_deg:g} deg, "
        f"K_v = {scenario.k_v:g} 1/s, K_omega = {scenario.k_omega:g} rad/(s m), "
        f"{scenario.speed:g} m/s at {scenario.altitude:g} m"
    )


def print_analysis(analysis) -> None:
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


def print_study(study, upper: float) -> None:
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


def emit(record: dict) -> None:
    print(json.dumps(record, indent=2, allow_nan=False))


def cli_analysis_record(analysis) -> dict:
    """:func:`analysis_record` with the status message in terms of the CLI's options."""
    record = analysis_record(analysis)
    record["message"] = cli_message(analysis)
    return record


def finite_or_none(value: float):
    return value if math.isfinite(value) else None


def metres_text(value: float) -> str:
    if math.isnan(value):
        return f"{'-':>9}"
    return f"{'none':>9}" if math.isinf(value) else f"{value:>9.4f}"
