"""The best gains with a guarantee: minimize the certified drift under actuator and robustness
constraints.

:func:`design` runs a pattern (compass) search over the chosen fields on their grids: each
iteration polls every field a step up and a step down (relative steps, 25 % at first), each
candidate's drift certified at the current design's multipliers
(:meth:`lfexplorer.ResultCache.recertified`: about a second on the paper's pair; a candidate
they certify nothing for is passed over), the candidates evaluated side by side on the sweep's
backends. A candidate that lowers the drift is checked against the constraints, each with a
certified bound:

* **actuator peak**: the guaranteed rotor-command peak (:func:`lfexplorer.actuator_peak`, at
  the current design's multipliers for the commands) at most ``margin_share`` of the margin to
  the rotor limits: no admissible gust saturates a rotor;
* **robustness**: still a bound with the uncertainty bound and the delay margin times
  ``robustness`` (1.25: bounded at 1.25 b and 1.25 tau_max).

The best feasible candidate becomes the design, the step of the field that moved doubles (the
search accelerates along a direction that keeps paying), and a poll with no feasible
improvement halves every step; the search ends when the steps fall below the fields' grids,
at ``max_iterations``, or at ``time_budget``. Why this method: the drift is a certified bound
whose optimizer has a tolerance (a gradient from differences of bounds is noisy at small
steps), the constraints are pass/fail, and every poll point is a warm start one step from the
current certificate, where re-certification is cheap and tight (measured on the paper's pair:
within 2e-4 of a cold analysis a 5 % step away, see :mod:`lfexplorer.sensitivities`).

The design's bound, rotor-command peak and robust bound are those certified when it was
accepted (``polish=True`` adds a cold analysis of the design, which proves the optimizer's gap
but takes up to a minute); unless ``runs=0``, a worst-case Monte-Carlo of the design on the
nonlinear simulator with rotor saturation compares the lower bound with the bound.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from joblib import Parallel, delayed

from .._validation import (
    ArgumentError,
    ArgumentTypeError,
    integer_in_range,
    real_in_range,
    worker_count,
)
from ..cache import ResultCache, shared_cache
from ..formation import (
    ALL_FIELDS,
    LIMIT_FIELDS,
    ActuatorPeak,
    FormationAnalysis,
    Scenario,
    actuator_peak,
    field_value,
    replace_fields,
)
from ..montecarlo import BACKENDS, backend_context
from ._assembly import designed_result, unsearched_result
from .results import DesignIterate, DesignResult

#: The default fields of :func:`design`: the formation gains and the inner velocity loop.
DEFAULT_OVER = ("k_v", "k_omega", "controller.velocity", "controller.velocity_integral")
#: Fields that are not design choices: the uncertainty set, the mission, the rotor limits.
FIXED_FIELDS = ("bound", "max_delay", "horizon", *LIMIT_FIELDS)
#: First relative step of every field (25 %) and the largest (60 %).
FIRST_STEP, LARGEST_STEP = 0.25, 0.6
#: Seconds kept free at the end of ``time_budget`` (plus 10 ms per Monte-Carlo run).
FINAL_RESERVE = 5.0
#: The search ends when every field's relative step is below this (2 %).
SMALLEST_STEP = 0.02
#: Smallest relative improvement of the drift that counts (below the bounds' tolerance).
IMPROVEMENT = 1e-3


@dataclass(frozen=True, eq=False)
class _Point:
    """A design point with the certificates its neighbours start from."""

    scenario: Scenario
    analysis: FormationAnalysis
    peak: ActuatorPeak
    robust: FormationAnalysis


def design(
    scenario: Scenario,
    *,
    over=DEFAULT_OVER,
    limits: dict | None = None,
    margin_share: float = 1.0,
    robustness: float = 1.25,
    max_iterations: int = 30,
    time_budget: float = 120.0,
    runs: int = 400,
    seed: int = 0,
    n_jobs: int | None = None,
    backend: str = "loky",
    scheduler=None,
    cache: ResultCache | None = None,
    progress=None,
    cancel: threading.Event | None = None,
    polish: bool = False,
) -> DesignResult:
    """Minimize the certified drift over ``over`` subject to the actuator and robustness
    constraints (see the module docstring for the method).

    Parameters
    ----------
    scenario : Scenario
        The starting design; it must meet the constraints itself.
    over : sequence of str
        Fields to design (:data:`lfexplorer.formation.fields.ALL_FIELDS` but
        :data:`FIXED_FIELDS`: the uncertainty set, the horizon and the rotor limits are what
        the design must cope with), default :data:`DEFAULT_OVER`.
    limits : dict of str to (float, float), optional
        Each designed field's allowed ``(low, high)``; default: the field's interface range.
    margin_share : float
        Largest guaranteed rotor-command peak as a share of the margin to the rotor limits, in
        (0, 1].
    robustness : float
        The design must keep a bound with b and tau_max times this (1.25 by default), in
        [1, 2]; b times it must stay below 1 and tau_max times it is capped at T.
    max_iterations : int
        Polls at most.
    time_budget : float
        Wall time [s] of the whole design: no poll starts that would end, by the last poll's
        duration, less than the study of the design needs before it.
    runs : int
        Worst-case Monte-Carlo runs of the design (0: none).
    seed : int
        The Monte-Carlo's seed.
    n_jobs : int, optional
        Candidates evaluated at a time (None: one per CPU).
    backend, scheduler :
        As for :func:`lfexplorer.sweep` (``"loky"``, ``"threading"`` or ``"dask"``).
    cache : ResultCache, optional
        None: the shared cache.
    progress : callable, optional
        ``progress(iteration, drift, message)`` after the start and after every poll, with the
        design's certified drift [m].
    cancel : threading.Event, optional
        Set it to stop after the current poll; the result holds the best design so far
        (status "cancelled").
    polish : bool
        Also analyse the design cold (the full optimizer, whose gap it proves; from seconds to
        a minute, after ``time_budget``) and keep the tighter bound. By default the design's
        bound is the one certified at the search's multipliers.

    Raises
    ------
    TypeError, ValueError
        An argument of the wrong type or out of range (named in the message).
    """
    begin = time.perf_counter()
    checked = _checked_arguments(
        scenario,
        over,
        limits,
        margin_share=margin_share,
        robustness=robustness,
        max_iterations=max_iterations,
        time_budget=time_budget,
        runs=runs,
        backend=backend,
    )
    names = checked.names
    workers = worker_count(n_jobs)
    cache = shared_cache() if cache is None else cache
    iterates: list[DesignIterate] = []

    report = progress or (lambda *_: None)
    with (
        backend_context(backend, scheduler=scheduler),
        Parallel(n_jobs=-1 if n_jobs is None else n_jobs, return_as="list") as parallel,
    ):
        base, peak, robust = _started(parallel, cache, scenario, checked.robust_of, n_jobs)
        if peak is None:
            return unsearched_result(
                begin,
                scenario,
                base,
                iterates,
                "no bound",
                f"no design: the starting scenario has no bound ({base.message})",
                checked,
            )
        iterates.append(_start_iterate(scenario, names, base, peak, robust))
        report(0, base.gamma, f"start: {base.gamma:.4f} m")
        problem = _feasibility(peak, robust, checked.margin_share)
        if problem:
            return unsearched_result(
                begin,
                scenario,
                base,
                iterates,
                "infeasible start",
                f"no design: the starting scenario does not meet the constraints ({problem})",
                checked,
                peak,
                robust,
            )
        start = _Point(scenario, base, peak, robust)
        current, status = _search(
            parallel, workers, cache, start, checked, begin, cancel, report, iterates
        )
    return designed_result(
        begin,
        scenario,
        current,
        base,
        iterates,
        status,
        checked,
        seed=seed,
        cache=cache,
        n_jobs=n_jobs,
        polish=polish,
    )


class _Arguments(NamedTuple):
    """The arguments of :func:`design` once checked."""

    #: The designed fields.
    names: tuple[str, ...]
    #: Each designed field's allowed ``(low, high)``.
    ranges: dict
    margin_share: float
    robustness: float
    max_iterations: int
    #: [s]
    time_budget: float
    runs: int
    #: The function scenario -> its robustness check's scenario (:func:`_robust_scenario`).
    robust_of: Callable[[Scenario], Scenario]


def _checked_arguments(
    scenario, over, limits, *, margin_share, robustness, max_iterations, time_budget, runs, backend
) -> _Arguments:
    """The arguments of :func:`design` checked, in the order they are named there (raises
    :class:`TypeError` or :class:`ValueError` naming the first one wrong)."""
    if not isinstance(scenario, Scenario):
        raise ArgumentTypeError(
            "scenario", f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}"
        )
    names = _checked_over(over)
    ranges = _checked_limits(scenario, names, limits)
    margin_share = real_in_range("margin_share", margin_share, low=0.0, high=1.0, low_open=True)
    robustness = real_in_range("robustness", robustness, low=1.0, high=2.0)
    max_iterations = integer_in_range("max_iterations", max_iterations, low=0)
    time_budget = real_in_range("time_budget", time_budget, low=0.0)
    runs = integer_in_range("runs", runs, low=0)
    if backend not in BACKENDS:
        raise ArgumentError(
            "backend", f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}"
        )
    if scenario.delay_model != "shift":
        raise ArgumentError(
            "scenario",
            "design needs delay_model='shift' (its candidates start from the time-shift "
            f"analysis's multipliers); got {scenario.delay_model!r}",
        )
    robust_of = _robust_scenario(scenario, robustness)  # checks b * robustness < 1
    return _Arguments(
        names, ranges, margin_share, robustness, max_iterations, time_budget, runs, robust_of
    )


def _started(parallel, cache, scenario, robust_of, n_jobs):
    """``(analysis, peak, robust)`` of the starting design: its analysis, then side by side
    its guaranteed rotor-command peak and its robustness check's analysis (both None where
    the analysis has no bound)."""
    base = cache.analysis(scenario, n_jobs=n_jobs)
    if not math.isfinite(base.gamma):
        return base, None, None
    peak, robust = parallel(
        [
            delayed(actuator_peak)(scenario, analysis=base, n_jobs=1),
            delayed(cache.analysis)(robust_of(scenario), n_jobs=1),
        ]
    )
    return base, peak, robust


def _start_iterate(scenario, names, base, peak, robust) -> DesignIterate:
    """The starting design's row (iteration 0, accepted): its ``names``' values, the drift of
    its analysis ``base``, its rotor-command ``peak`` and ``robust`` check's bound."""
    return DesignIterate(
        0,
        _values(scenario, names),
        base.gamma,
        peak.peak,
        robust.gamma,
        True,
        "the starting design",
    )


def _search(parallel, workers, cache, current, checked, begin, cancel, report, iterates):
    """The pattern search from the design ``current`` (a :class:`_Point`), polls until the
    steps fall below the grids, ``cancel`` is set or the budget of ``checked`` (from
    ``begin``, ``time.perf_counter``) is spent; each poll's iterates appended to ``iterates``
    and reported. Returns ``(current, status)``: the design reached and "complete",
    "cancelled" or "budget"."""
    names, max_iterations, time_budget = checked.names, checked.max_iterations, checked.time_budget
    steps = dict.fromkeys(names, math.log1p(FIRST_STEP))
    # Time the design's study and the result's assembly take, with room to spare.
    reserve = FINAL_RESERVE + checked.runs * 0.01
    status, iteration, last_poll = "complete", 0, 0.0
    while True:
        if cancel is not None and cancel.is_set():
            status = "cancelled"
            break
        candidates = _poll(current.scenario, names, steps, checked.ranges)
        if not candidates:
            break
        elapsed = time.perf_counter() - begin
        if iteration >= max_iterations or elapsed + last_poll + reserve > time_budget:
            status = "budget"
            break
        iteration += 1
        poll_began = time.perf_counter()
        accepted, evaluated = _one_poll(
            parallel, workers, cache, candidates, current, checked, iteration
        )
        iterates.extend(evaluated)
        if accepted is None:
            for name in steps:
                steps[name] /= 2
            message = f"poll {iteration}: no feasible improvement, steps halved"
        else:
            name, current = accepted
            steps[name] = min(2 * steps[name], math.log1p(LARGEST_STEP))
            message = f"poll {iteration}: {name} -> {field_value(current.scenario, name):g}"
        last_poll = time.perf_counter() - poll_began
        report(iteration, current.analysis.gamma, message)
    return current, status


def _one_poll(parallel, workers, cache, candidates, current, checked, iteration):
    """Evaluate poll ``iteration``: every candidate's drift side by side, then the constraints
    of the improving ones, best first, ``workers`` at a time, until one is feasible.

    Returns ``(accepted, iterates)``: ``(name, _Point)`` of the accepted candidate or None,
    and a DesignIterate per candidate, in order.
    """
    margin_share, robust_of, names = checked.margin_share, checked.robust_of, checked.names
    drifts = parallel(delayed(_drift)(cache, point, current) for _, _, point in candidates)
    rows = {}
    improving = []
    for k, (drift, analysis) in enumerate(drifts):
        if drift < current.analysis.gamma * (1 - IMPROVEMENT):
            improving.append((drift, k, analysis))
            rows[k] = (drift, math.nan, math.nan, "lower drift, constraints not checked")
        elif math.isinf(drift):
            rows[k] = (drift, math.nan, math.nan, "no bound at the current design's multipliers")
        else:
            rows[k] = (drift, math.nan, math.nan, "no lower drift")
    improving.sort(key=lambda item: item[0])
    accepted = None
    for first in range(0, len(improving), workers):
        batch = improving[first : first + workers]
        checks = parallel(
            delayed(_constraints)(cache, candidates[k][2], current, margin_share, robust_of)
            for _, k, _ in batch
        )
        for (drift, k, analysis), (peak, robust, problem) in zip(batch, checks, strict=True):
            reason = problem or "lower drift, feasible"
            if not problem and accepted is None:
                reason = "the best feasible improvement"
                accepted = (candidates[k][0], _Point(candidates[k][2], analysis, peak, robust))
            rows[k] = (drift, peak.peak, robust.gamma, reason)
        if accepted is not None:
            break
    chosen = None if accepted is None else accepted[1].scenario
    return accepted, [
        DesignIterate(iteration, _values(point, names), *rows[k][:3], point is chosen, rows[k][3])
        for k, (_, _, point) in enumerate(candidates)
    ]


def _checked_over(over) -> tuple[str, ...]:
    if isinstance(over, str):
        over = (over,)
    try:
        names = tuple(over)
    except TypeError:
        raise ArgumentTypeError(
            "over", f"over must be a sequence of field names; got {over!r}"
        ) from None
    if not names:
        raise ArgumentError("over", "over must name at least one field")
    for name in names:
        if name not in ALL_FIELDS or name in FIXED_FIELDS:
            offered = ", ".join(n for n in ALL_FIELDS if n not in FIXED_FIELDS)
            raise ArgumentError(
                "over", f"over: {name!r} is not a field that can be designed; offered: {offered}"
            )
    if len(set(names)) != len(names):
        raise ArgumentError("over", f"over names a field twice: {names!r}")
    return names


def _checked_limits(scenario, names, limits) -> dict:
    limits = {} if limits is None else dict(limits)
    unknown = set(limits) - set(names)
    if unknown:
        raise ArgumentError(
            "limits", f"limits names fields not designed: {', '.join(sorted(unknown))}"
        )
    ranges = {}
    for name in names:
        field_ = ALL_FIELDS[name]
        pair = limits.get(name, (field_.low, field_.high))
        try:
            low, high = (float(real_in_range("limits", end)) for end in pair)
        except (TypeError, ValueError):
            raise ArgumentError(
                "limits",
                f"limits[{name!r}] must be a pair (low, high) of numbers; got {pair!r}",
            ) from None
        if low > high:
            raise ArgumentError("limits", f"limits[{name!r}] = {pair!r}: low is above high")
        value = float(field_value(scenario, name))
        if not low <= value <= high:
            raise ArgumentError(
                "limits",
                f"limits[{name!r}] = ({low:g}, {high:g}) must hold the starting value {value:g}",
            )
        ranges[name] = (low, high)
    return ranges


def _robust_scenario(scenario: Scenario, robustness: float):
    """The function scenario -> the scenario with b and tau_max times ``robustness``."""

    def robust_of(point: Scenario) -> Scenario:
        return dataclasses.replace(
            point,
            bound=point.bound * robustness,
            max_delay=min(point.max_delay * robustness, point.horizon),
        )

    if scenario.bound * robustness >= 1:
        raise ArgumentError(
            "robustness",
            f"robustness {robustness:g} takes b = {scenario.bound:g} to "
            f"{scenario.bound * robustness:g}; it must stay below 1",
        )
    return robust_of


def _values(scenario, names) -> dict:
    return {name: float(field_value(scenario, name)) for name in names}


def _on_grid(name: str, value: float, low: float, high: float) -> float:
    step = ALL_FIELDS[name].step
    snapped = round(round(value / step) * step, ALL_FIELDS[name].decimals + 2)
    return min(max(snapped, low), high)


def _poll(scenario, names, steps, ranges) -> list:
    """``(name, direction, candidate)`` a step up and down each field whose step is still at
    least :data:`SMALLEST_STEP` (relative; a field at 0 moves by its grid), on its grid and at
    least one grid step away, in its range; none the model refuses."""
    candidates = []
    for name in names:
        if steps[name] < math.log1p(SMALLEST_STEP):
            continue
        value = float(field_value(scenario, name))
        low, high = ranges[name]
        grid = ALL_FIELDS[name].step
        for direction in (+1, -1):
            if value != 0:  # relative: a negative value moves away from 0 and back alike
                moved = value * math.exp(direction * steps[name])
            else:
                moved = direction * grid
            moved = _on_grid(name, moved, low, high)
            if moved == value:  # the step is below the grid here: one grid step
                moved = _on_grid(name, value + direction * grid, low, high)
            if moved == value:  # at the end of the range
                continue
            try:
                point = replace_fields(scenario, {name: moved})
            except (TypeError, ValueError):
                continue
            candidates.append((name, direction, point))
    return candidates


def _feasibility(peak: ActuatorPeak, robust: FormationAnalysis, margin_share: float) -> str:
    """'' if both constraints hold, else what fails."""
    if not peak.peak < margin_share * peak.margin:
        return (
            f"guaranteed rotor-command peak {peak.peak:.4g} N not below {margin_share:g} x the "
            f"{peak.margin:.4g} N margin"
        )
    if not math.isfinite(robust.gamma):
        return (
            f"no bound at b = {robust.scenario.bound:g}, tau_max = {robust.scenario.max_delay:g} s"
        )
    return ""


def _drift(cache, point, current: _Point):
    """``(drift, analysis)`` of a candidate at the current design's multipliers (inf, None or
    an analysis without a bound, where they certify none)."""
    analysis = cache.recertified(point, current.analysis, cold=False)
    return (math.inf if analysis is None else float(analysis.gamma)), analysis


def _constraints(cache, point, current: _Point, margin_share, robust_of):
    """``(peak, robust analysis, problem)`` of a candidate (problem '' if feasible)."""
    peak = actuator_peak(
        point, initial_multipliers=current.peak.result.multipliers, max_evaluations=0, n_jobs=1
    )
    if not peak.peak < margin_share * peak.margin:
        # The fixed multipliers may be poor this far away: let the optimizer move them a bit.
        peak = actuator_peak(
            point,
            initial_multipliers=current.peak.result.multipliers,
            max_evaluations=8,
            n_jobs=1,
        )
    robust = cache.recertified(robust_of(point), current.robust, cold=False)
    if robust is None or not math.isfinite(robust.gamma):
        robust = cache.analysis(robust_of(point), n_jobs=1)  # before calling it infeasible
    return peak, robust, _feasibility(peak, robust, margin_share)
