"""The result of :func:`lfexplorer.design`: a :class:`~lfexplorer.design.DesignResult` of the
search's end (the optional cold analysis, the design's Monte-Carlo and the summary), or of a
start that could not be searched from."""

from __future__ import annotations

import math
import time

from ..formation import field_value
from ..montecarlo import monte_carlo
from .results import DesignResult


def unsearched_result(
    begin, start, base, iterates, status, message, checked, peak=None, robust=None
):
    """The DesignResult of a start that could not be searched from (no bound, infeasible);
    ``checked`` the design's checked arguments."""
    return DesignResult(
        start=start,
        scenario=start,
        over=checked.names,
        analysis=base,
        start_drift=base.gamma,
        peak=peak,
        robust=robust,
        iterates=tuple(iterates),
        monte_carlo=None,
        status=status,
        message=message,
        elapsed=time.perf_counter() - begin,
        margin_share=checked.margin_share,
        robustness=checked.robustness,
    )


def designed_result(
    begin,
    start,
    current,
    base,
    iterates,
    status,
    checked,
    *,
    seed,
    cache,
    n_jobs,
    polish,
):
    """The DesignResult of a search that ended at ``current`` (a _Point): the optional cold
    analysis, the design's Monte-Carlo and the summary; ``checked`` the design's checked
    arguments."""
    names, runs, robustness = checked.names, checked.runs, checked.robustness
    start_drift = base.gamma
    designed = current.scenario
    analysis = current.analysis
    if polish and status != "cancelled":  # its own optimizer, with its gap (up to a minute)
        cold = cache.analysis(designed, n_jobs=n_jobs)
        if cold.gamma <= analysis.gamma:
            analysis = cold
    peak, robust = current.peak, current.robust  # certified for the design already
    study = None
    if runs and math.isfinite(analysis.gamma) and status != "cancelled":
        study = monte_carlo(
            designed,
            runs=runs,
            seed=seed,
            disturbance="worst-case",
            analysis=analysis,
            n_jobs=-1 if n_jobs is None else n_jobs,
        )
    elapsed = time.perf_counter() - begin
    change = 1.0 - analysis.gamma / start_drift
    moved = ", ".join(
        f"{name} {field_value(start, name):g} -> {field_value(designed, name):g}"
        for name in names
        if field_value(start, name) != field_value(designed, name)
    )
    text = (
        f"certified drift {start_drift:.4f} -> {analysis.gamma:.4f} m ({100 * change:.1f} % "
        f"lower) in {elapsed:.0f} s, {sum(1 for it in iterates if it.iteration)} candidates"
        + (f" ({moved})" if moved else " (no feasible improvement on the start)")
        + f"; rotor-command peak {peak.peak:.3g} N of the {peak.margin:.3g} N margin; bound at "
        f"{robustness:g} x b and tau_max {robust.gamma:.4f} m"
    )
    if study is not None:
        check = study.against(analysis.gamma)
        text += f"; worst-case Monte-Carlo ({study.runs} runs): {check.message}"
        if study.saturated_runs:
            text += f"; {study.saturated_runs} runs saturated a rotor"
    if status == "cancelled":
        text = "cancelled: best design so far: " + text
    elif status == "budget":
        text = "stopped by the budget: " + text
    return DesignResult(
        start=start,
        scenario=designed,
        over=names,
        analysis=analysis,
        start_drift=start_drift,
        peak=peak,
        robust=robust,
        iterates=tuple(iterates),
        monte_carlo=study,
        status=status,
        message=text,
        elapsed=elapsed,
        margin_share=checked.margin_share,
        robustness=robustness,
    )
