"""The formation's guaranteed bound with exact link delays (the ``"shift"`` delay model).

1. The undelayed formation (:mod:`lfexplorer.formation.shift`) is analysed with the
   multiplier optimizer: the bound at delay 0 and the multipliers used at every delay.
2. At the same time, in a second process, the curvature bound kappa: the undelayed formation
   with the observed follower's acceleration part of ``delta_E`` as output (any valid bound
   serves; a looser one only makes the cells a little wider apart: kappa enters the bound as
   ``h^2 / 8 kappa``, 0.3 % of it on the paper's scenario, so 1 % on kappa is 3e-5 on the
   bound). Where the two cannot run side by side (one CPU, ``n_jobs=1``, a daemonic process
   such as the dashboard's jobs), the curvature runs after the undelayed analysis, from the
   same start: a warm start of the undelayed analysis (``initial_multipliers``) is the
   curvature's too, and the bound does not depend on ``n_jobs`` (starting the curvature from
   the undelayed multipliers would save 0.6 s of 2.7 s on the paper's scenario, and moved its
   bound in the sixth digit).
3. The observed link's delay range ``[0, tau_max]`` is covered by cells
   (:mod:`lfexplorer.formation.cells`); the bound is the largest cell bound. At the longest
   delay, where the bound is largest, the multipliers are polished and then optimized on its
   own piecewise system (which also proves the formation's gap) before the other delays are
   evaluated, once, with them.

The upstream links of a chain need no cells: their delays only shift the read-out time of the
parent, and the worst case over them is no shift (see :mod:`lfexplorer.formation.shift`).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import multiprocessing
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .._validation import (
    ArgumentError,
    ArgumentTypeError,
    integer_in_range,
    real_in_range,
    worker_count,
)
from ..engine import (
    MAX_STARTS,
    ExtendedSystem,
    PiecewiseExtended,
    PiecewiseOptimum,
    Remedy,
    Status,
    WorstCaseGainResult,
    advice,
    merged,
    nominal_worst_disturbance,
    optimize_piecewise,
    worst_case_gain,
    worst_case_gains,
)
from .cells import CELL_TOLERANCE, cover_delays
from .cover import DelayCover, DelayPoint
from .shift import ShiftedFormation

#: Relative accuracy of the curvature bound (it only sets how finely cells must be split).
CURVATURE_TOLERANCE = 1e-2
#: Optimizer budget of the curvature bound.
CURVATURE_EVALUATIONS = 120
#: ... at least (where the undelayed analysis's own budget is smaller).
CURVATURE_FLOOR = 40
#: Optimality gap asked of the curvature bound.
CURVATURE_OPTIMALITY = 0.5
#: Least relative improvement of the worst delay's bound by the optimizer there for which the
#: cells are evaluated again with its multipliers (when the formation's gap is not proven).
NEW_CELLS_GAIN = 1e-3
#: Budget of multiplier evaluations of the optimizer at the worst fixed delay (at least; a
#: larger ``max_evaluations`` of the analysis raises it: 1/15 of that).
REFINE_EVALUATIONS = 40


@dataclass(frozen=True, eq=False)
class ShiftedBound:
    """What the time-shift analysis found.

    Attributes
    ----------
    result : WorstCaseGainResult
        The overall bound (``gamma`` = the largest cell bound) with the multipliers that
        certify the worst cell's critical delay (the undelayed analysis's, rescaled at the
        worst delay when that helped: ``cover.multipliers``), the worst cell's worst-case gust
        and the solve counts of every step.
    undelayed : WorstCaseGainResult
        The analysis at delay 0.
    curvature : WorstCaseGainResult or None
        The bound kappa on the follower's acceleration part of ``delta_E`` (None without delay).
    cover : DelayCover or None
        The cells (None without delay, or when a step before them was not bounded).
    refined : PiecewiseOptimum or None
        The multiplier optimizer on the worst fixed delay's piecewise system (run at the
        longest delay before the other delays are evaluated, and again at the worst one if
        that is another delay but 0), whose class lower bound is the formation's (None when
        no delay but 0 was optimized; see :func:`worst_delay_optimum`).
    """

    result: WorstCaseGainResult
    undelayed: WorstCaseGainResult
    curvature: WorstCaseGainResult | None
    cover: DelayCover | None
    refined: PiecewiseOptimum | None = None


def shifted_bound(
    shifted: ShiftedFormation,
    max_delay: float,
    options: dict,
    *,
    cell_tolerance: float = CELL_TOLERANCE,
    n_jobs: int | None = None,
    cover_hints=None,
    prove_gap: bool = True,
) -> ShiftedBound:
    """Guaranteed bound over link delays in ``[0, max_delay]`` by time shifts and cells.

    Parameters
    ----------
    shifted : ShiftedFormation
    max_delay : float
        tau_max [s] of every link, in [0, T].
    options : dict
        Keywords of :func:`lfexplorer.worst_case_gain` for the undelayed analysis, checked by
        :func:`checked_options` before any work starts. ``measure`` must be ``"terminal"``
        and ``riccati`` ``"hamiltonian"`` (the only ones the cells can honour); ``starts``
        and ``n_jobs`` are checked and dropped (the undelayed and the curvature analysis take
        one start and one process each); ``disturbance`` applies to the undelayed analysis
        only (the result's worst-case gust, when there are cells, is the nominal worst gust
        at the worst cell's critical delay, always computed).
    cell_tolerance : float
        See :func:`lfexplorer.formation.cells.cover_delays`.
    n_jobs : int, optional
        Processes for the undelayed and the curvature analysis; None: one per CPU. The
        result does not depend on it.
    cover_hints : DelayCover, optional
        A similar case's cells (e.g. the previous scenario's ``cover``): see ``hints`` of
        :func:`lfexplorer.formation.cells.cover_delays` (fewer Riccati solves, same bound).
    prove_gap : bool
        Run the optimizer at the worst fixed delay (:func:`worst_delay_optimum`), whose class
        lower bound proves the formation's gap; False: a provisional bound, its gap proven by
        the undelayed analysis and the nominal deviations only (the message says so).

    Raises
    ------
    TypeError
        ``shifted`` is not a :class:`ShiftedFormation`, ``options`` not a dict, or an option
        unknown.
    ValueError
        A value out of range or an option the analysis cannot honour (the message names it).
    """
    begin = time.perf_counter()
    max_delay, options = _checked_arguments(shifted, max_delay, options, cell_tolerance, n_jobs)
    horizon = shifted.horizon
    if max_delay == 0:
        (undelayed,) = worst_case_gains([(shifted.system, horizon, options)], n_jobs=n_jobs)
        return ShiftedBound(undelayed, undelayed, None, None)
    undelayed, curvature = _undelayed_and_curvature(shifted, options, n_jobs)
    failed = _unbounded(undelayed, curvature)
    if failed is not None:
        return failed
    labels = ExtendedSystem.build(shifted.system.without_trivial_blocks(), "terminal").iqc.labels
    matrices = [undelayed.multipliers[label] for label in labels]
    first = DelayPoint(0.0, undelayed.gamma, undelayed.nominal_gamma, lower=undelayed.lower_gamma)
    tolerance = float(options.get("tolerance", 1e-3))
    cells = _Cells(shifted, max_delay, curvature.gamma, first, cell_tolerance, tolerance)
    if not prove_gap:
        cover = cells(matrices, hints=cover_hints)
        result = _combined(shifted, undelayed, curvature, cover, None, time.perf_counter() - begin)
        skipped = (
            f"{result.message} (a provisional bound: the optimizer at the worst fixed delay, "
            "which proves the formation's gap, was not run)"
        )
        return ShiftedBound(_with_message(result, skipped), undelayed, curvature, cover)
    optimizer = dict(
        optimality=undelayed.optimality,
        tolerance=tolerance,
        balance=bool(options.get("balance", False)),
        max_evaluations=max(REFINE_EVALUATIONS, int(options.get("max_evaluations", 0)) // 15),
    )
    cover, refined = _proven_cover(shifted, cells, matrices, undelayed, optimizer, cover_hints)
    return ShiftedBound(
        _combined(shifted, undelayed, curvature, cover, refined, time.perf_counter() - begin),
        undelayed,
        curvature,
        cover,
        refined,
    )


def _curvature_options(options: dict) -> dict:
    """The options of the curvature analysis beside the undelayed analysis of ``options``
    (checked, see :func:`checked_options`)."""
    curvature_options = dict(
        measure="terminal",
        tolerance=CURVATURE_TOLERANCE,
        # No more than the undelayed analysis beside it may spend where its budget is small
        # (a long chain's), down to CURVATURE_FLOOR: the cells wait for both (measured on the
        # chain of ten: 80 evaluations, 90 s, against the undelayed analysis's 43 in 67 s).
        max_evaluations=min(
            CURVATURE_EVALUATIONS,
            max(CURVATURE_FLOOR, int(options.get("max_evaluations", CURVATURE_EVALUATIONS))),
        ),
        disturbance=False,
        balance=bool(options.get("balance", False)),
        # Any valid bound serves (a looser one only splits the cells a little more): no
        # certification phase.
        optimality=CURVATURE_OPTIMALITY,
    )
    # A warm start of the undelayed analysis (a similar case's multipliers) is a warm start
    # of the curvature's too, whether they run side by side or one after the other.
    if options.get("initial_multipliers") is not None:
        curvature_options["initial_multipliers"] = options["initial_multipliers"]
    return curvature_options


def _undelayed_and_curvature(shifted: ShiftedFormation, options: dict, n_jobs):
    """``(undelayed, curvature)``: the analysis of the undelayed formation with ``options``
    and the curvature bound kappa (its ``derivative_system(2)``), side by side in two
    processes where possible (see the module docstring)."""
    horizon = shifted.horizon
    curvature_options = _curvature_options(options)
    derivative = shifted.derivative_system(2)  # same blocks, so the same multiplier labels
    if _one_process(n_jobs):
        (undelayed,) = worst_case_gains([(shifted.system, horizon, options)], n_jobs=1)
        (curvature,) = worst_case_gains([(derivative, horizon, curvature_options)], n_jobs=1)
        return undelayed, curvature
    return worst_case_gains(
        [(shifted.system, horizon, options), (derivative, horizon, curvature_options)],
        n_jobs=n_jobs,
    )


def _unbounded(undelayed, curvature) -> ShiftedBound | None:
    """The result when the undelayed analysis or the curvature found no bound (no cells
    then), or None when both are bounded."""
    if not undelayed.bounded:
        return ShiftedBound(
            _with_message(undelayed, f"{undelayed.message} (the undelayed formation)"),
            undelayed,
            curvature,
            None,
        )
    if not curvature.bounded:
        message = (
            f"no bound on the follower's acceleration, which the delay cells need "
            f"({curvature.message}); the undelayed formation is bounded by "
            f"{undelayed.gamma:.6g} m, but no guarantee over the delays is claimed: "
            f"{advice(Remedy.COVER_DELAYS)}"
        )
        failed = dataclasses.replace(
            undelayed,
            gamma=math.inf,
            status=curvature.status,
            message=message,
            remedies=merged(curvature.remedies, (Remedy.COVER_DELAYS,)),
        )
        return ShiftedBound(failed, undelayed, curvature, None)
    return None


@dataclass(frozen=True, eq=False)
class _Cells:
    """The cells over ``[0, max_delay]`` [s] for given multipliers: ``cells(multipliers,
    **choices)`` is :func:`~lfexplorer.formation.cells.cover_delays` with ``curvature``
    (kappa [m/s^2]), ``first`` (the undelayed bound) and the accuracies fixed."""

    shifted: ShiftedFormation
    max_delay: float
    curvature: float
    first: DelayPoint
    cell_tolerance: float
    tolerance: float

    def __call__(self, multipliers, **choices) -> DelayCover:
        return cover_delays(
            self.shifted,
            self.max_delay,
            multipliers,
            self.curvature,
            first=self.first,
            cell_tolerance=self.cell_tolerance,
            # The cells compare fixed-delay bounds with each other: ten times finer than the
            # optimizer's tolerance, so that bisection noise does not decide a comparison.
            tolerance=0.1 * self.tolerance,
            **choices,
        )


def _proven_cover(
    shifted: ShiftedFormation, cells: _Cells, matrices, undelayed, optimizer: dict, hints
) -> tuple[DelayCover, PiecewiseOptimum | None]:
    """``(cover, refined)``: the cells with the optimizer (keywords ``optimizer`` of
    :func:`optimum_at`) run at the longest delay before the other delays, again at the worst
    fixed delay if that is another one, and the cells evaluated again with its multipliers
    where that is worth it (:func:`_worth_new_cells`)."""
    at_longest = []

    def optimize_longest(point, start):
        # The bound is largest at the longest delay (almost always): the optimizer runs there
        # before the other delays are evaluated, so that they are evaluated once, with its
        # multipliers.
        found = optimum_at(
            shifted, point, start, goal=(1.0 - undelayed.optimality) * point.bound, **optimizer
        )
        at_longest.append(found)
        if not found.gamma < point.bound:
            return None
        return DelayPoint(point.delay, found.gamma, point.nominal), found.matrices

    cover = cells(matrices, hints=hints, optimize_longest=optimize_longest)
    refined = at_longest[0] if at_longest else None
    if refined is None or cover.worst_point.delay != cells.max_delay:
        # The worst fixed delay is another one: the optimizer there proves the gap.
        refined = worst_delay_optimum(shifted, cover, matrices, **optimizer) or refined
    if refined is not None and _worth_new_cells(cover, refined, undelayed):
        # The optimizer found better multipliers at the worst delay, and without them the
        # formation's gap is not proven: evaluate the cells again with them.
        again = cells(refined.matrices, hints=cover, polish=False)
        spent = dict(elapsed=cover.elapsed + again.elapsed, solves=cover.solves + again.solves)
        if again.bound < cover.bound:
            cover = dataclasses.replace(again, multipliers=tuple(refined.matrices), **spent)
        else:
            cover = dataclasses.replace(cover, **spent)
    return cover, refined


def worst_delay_optimum(
    shifted: ShiftedFormation,
    cover: DelayCover,
    multipliers: list,
    *,
    optimality: float,
    tolerance: float = 1e-3,
    balance: bool = False,
    max_evaluations: int = REFINE_EVALUATIONS,
) -> PiecewiseOptimum | None:
    """The multiplier optimizer on the worst fixed delay's own piecewise system.

    The cells' multipliers come from the undelayed formation (rescaled at the longest
    delays), whose optimum they are not at that delay; this optimizer's cuts come from the
    piecewise Riccati escapes at that delay, so the minimum of its cut model is a proven lower
    bound on what the IQC class can certify there, and so over the delays: the formation's
    own class lower bound. It starts from the multipliers that certified the delay and stops
    once that bound is within ``optimality`` of the cells' bound (or after
    ``max_evaluations`` multipliers). None when the worst delay is 0 (the undelayed
    analysis has proven its gap) or no delay is bounded.

    Parameters
    ----------
    shifted : ShiftedFormation
    cover : DelayCover
    multipliers : list of ndarray
        The undelayed analysis's matrices in the IQC's order (used where the cover did not
        rescale them).
    optimality : float
        The gap asked of the formation.
    tolerance : float
        Relative accuracy of the optimizer's level searches.
    balance : bool
        Balance Hamiltonians too stiff as given.
    max_evaluations : int
        Budget of multiplier evaluations.
    """
    point = cover.worst_point
    if point.delay == 0.0 or not math.isfinite(cover.bound) or not math.isfinite(point.bound):
        return None
    start = list(cover.multipliers) if cover.multipliers is not None else list(multipliers)
    # The formation's gap is 1 - lower / cover.bound: its class lower bound is proven once
    # the optimizer's reaches (1 - optimality) cover.bound, whatever the gap to its own bound.
    return optimum_at(
        shifted,
        point,
        start,
        goal=(1.0 - optimality) * cover.bound,
        optimality=optimality,
        tolerance=tolerance,
        balance=balance,
        max_evaluations=max_evaluations,
    )


def optimum_at(
    shifted: ShiftedFormation,
    point: DelayPoint,
    start: list,
    *,
    goal: float,
    optimality: float,
    tolerance: float,
    balance: bool,
    max_evaluations: int,
) -> PiecewiseOptimum:
    """The multiplier optimizer on the piecewise system of ``point``'s delay, started from
    ``start`` (matrices that certify ``point.bound`` there); see :func:`worst_delay_optimum`
    for the other arguments and :func:`~lfexplorer.engine.piecewise_search.optimize_piecewise`
    for ``goal``."""
    system = shifted.piecewise_at(point.delay).without_trivial_blocks()
    return optimize_piecewise(
        PiecewiseExtended.build(system, "terminal"),
        point.nominal,
        list(start),
        bound=point.bound,
        goal=goal,
        tolerance=tolerance,
        optimality=optimality,
        max_evaluations=max_evaluations,
        balance=balance,
    )


#: Options of :func:`~lfexplorer.engine.analysis.worst_case_gain` the time shift cannot
#: honour, with the only value it accepts and why.
_FIXED_OPTIONS = {
    "measure": (
        "terminal",
        "a formation's performance is the observed follower's terminal deviation delta_E(T), "
        "and the delay cells bound only that",
    ),
    "riccati": (
        "hamiltonian",
        "the fixed delays and the curvature are solved with the Hamiltonian flow only; the "
        "ODE cross-check is available with delay_model='cover'",
    ),
}


def checked_options(options) -> dict:
    """``options`` for the undelayed analysis of :func:`shifted_bound`, checked before any
    work starts: known keywords of :func:`~lfexplorer.engine.analysis.worst_case_gain`, the
    ones the time shift cannot honour at their only accepted value (``measure="terminal"``,
    ``riccati="hamiltonian"``), ``starts`` and ``n_jobs`` checked and dropped.

    Raises
    ------
    TypeError
        Not a dict, or an unknown option.
    ValueError
        An option out of range or one the time shift cannot honour (named in the message).
    """
    if not isinstance(options, Mapping):
        raise ArgumentTypeError(
            "options",
            f"options must be a dict of worst_case_gain keywords; got {type(options).__name__}",
        )
    known = set(inspect.signature(worst_case_gain).parameters) - {"system", "horizon"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ArgumentTypeError(
            "options",
            f"options has unknown keywords {unknown}; the keywords of worst_case_gain are "
            f"{sorted(known)}",
        )
    for name, (only, why) in _FIXED_OPTIONS.items():
        if name in options and options[name] != only:
            raise ArgumentError(
                name, f"{name} must be {only!r} here ({why}); got {options[name]!r}"
            )
    both = ("initial_multipliers", "start_multipliers")
    if all(options.get(name) is not None for name in both):
        raise ArgumentError(
            "initial_multipliers",
            "initial_multipliers (a warm start) and start_multipliers (a cold start) cannot be "
            "combined; pass one of them",
        )
    if "starts" in options:
        integer_in_range("starts", options["starts"], low=1, high=MAX_STARTS)
    if "n_jobs" in options:
        worker_count(options["n_jobs"])
    return {k: v for k, v in options.items() if k not in ("starts", "n_jobs")}


def _checked_arguments(shifted, max_delay, options, cell_tolerance, n_jobs):
    """``(max_delay, options)`` of :func:`shifted_bound` after checking every argument."""
    if not isinstance(shifted, ShiftedFormation):
        raise ArgumentTypeError(
            "shifted",
            f"shifted must be a ShiftedFormation (e.g. shifted_formation(scenario)); got "
            f"{type(shifted).__name__}",
        )
    max_delay = real_in_range("max_delay", max_delay, low=0.0, high=shifted.horizon)
    real_in_range("cell_tolerance", cell_tolerance, low=0.0, low_open=True)
    worker_count(n_jobs)
    return max_delay, checked_options(options)


def _worth_new_cells(cover: DelayCover, refined: PiecewiseOptimum, undelayed) -> bool:
    """Whether the cells should be evaluated again with the worst delay's optimized
    multipliers: the formation's gap is not proven with the cells as they are, and those
    multipliers lower the worst delay's bound by more than ``NEW_CELLS_GAIN``."""
    lower = max(refined.class_lower_bound, undelayed.class_lower_bound)
    unproven = lower < (1.0 - undelayed.optimality) * cover.bound
    return unproven and refined.gamma < (1.0 - NEW_CELLS_GAIN) * cover.worst_point.bound


def _one_process(n_jobs) -> bool:
    """Whether :func:`~lfexplorer.engine.analysis.worst_case_gains` would run two problems one after
    the other in this process (one job, one CPU, or a daemonic process: no children)."""
    if n_jobs == 1 or (os.cpu_count() or 1) == 1:
        return True
    return bool(multiprocessing.current_process().daemon)


def _with_message(result: WorstCaseGainResult, message: str) -> WorstCaseGainResult:
    return dataclasses.replace(result, message=message)


def _combined(
    shifted, undelayed, curvature, cover: DelayCover, refined, elapsed
) -> WorstCaseGainResult:
    worst = cover.worst_cell
    point = cover.worst_point
    gust = None
    critical = worst.high if worst.ends[1] >= worst.ends[0] else worst.low
    at_critical = next(p for p in cover.points if p.delay == critical)
    # Any bound over the delays is at least the class's best at delay 0, the class's best at
    # the worst fixed delay (the optimizer there) and the exact nominal deviation at every
    # delay (a lower bound of the true worst case).
    lowers = [undelayed.class_lower_bound] + [p.nominal for p in cover.points]
    if refined is not None:
        lowers.append(refined.class_lower_bound)
    class_lower = max(lowers)
    if math.isfinite(cover.bound):
        system = shifted.piecewise_at(critical)
        gust = nominal_worst_disturbance(system)
        gap = max(0.0, 1.0 - class_lower / cover.bound)
        head = (
            f"worst-case deviation <= {cover.bound:.6g} m over T = {shifted.horizon:g} s for "
            f"every link delay in [0, {cover.cells[-1].high:g}] s (exact time shifts, "
            f"{len(cover.cells)} delay cells; the worst fixed delay {point.delay:.4g} s gives "
            f"{point.bound:.6g} m, the cells add {100 * cover.split_cost:.2f} %)"
        )
        where = "" if refined is None else ", the optimum at the worst fixed delay included"
        if gap <= undelayed.optimality:
            status, remedies = Status.BOUNDED, ()
            message = (
                f"{head}; proven within {100 * gap:.2f} % of the best bound of this IQC class "
                f"over the delays (no multiplier of it certifies less than {class_lower:.6g} "
                f"m{where})"
            )
        else:
            status = Status.STOPPED_EARLY
            remedies = (Remedy.MORE_EVALUATIONS, Remedy.LARGER_GAP, Remedy.OTHER_BASIS)
            message = (
                f"{head}, valid but maybe loose: proven gap {100 * gap:.2f} % (asked: "
                f"{100 * undelayed.optimality:.2f} %); the best bound of this IQC class over "
                f"the delays lies in [{class_lower:.6g}, {cover.bound:.6g}] m{where}: "
                f"{advice(*remedies)}"
            )
        message += f"; undelayed analysis: {undelayed.message}"
        remedies = merged(remedies, undelayed.remedies)
    else:
        status, remedies = Status.NOT_ROBUSTLY_STABLE, (Remedy.COVER_DELAYS,)
        bad = [p.delay for p in cover.points if not math.isfinite(p.bound)]
        message = (
            f"the undelayed formation's multipliers certify no bound at delay(s) "
            f"{', '.join(f'{d:.4g}' for d in bad)} s; {advice(*remedies)}"
        )
    multipliers = undelayed.multipliers
    if cover.multipliers is not None and critical > 0:
        multipliers = {}
        for label, X in zip(undelayed.multipliers, cover.multipliers, strict=True):
            X = np.array(X, dtype=float)
            X.setflags(write=False)
            multipliers[label] = X
    refined_solves = 0 if refined is None else refined.solves
    refined_evaluations = 0 if refined is None else refined.evaluations
    return dataclasses.replace(
        undelayed,
        gamma=cover.bound,
        multipliers=multipliers,
        status=status,
        message=message,
        remedies=remedies,
        elapsed=elapsed,
        worst_case_disturbance=gust,
        nominal_gamma=max(p.nominal for p in cover.points),
        lower_gamma=at_critical.lower,
        riccati_solves=undelayed.riccati_solves
        + curvature.riccati_solves
        + cover.solves
        + refined_solves,
        evaluations=undelayed.evaluations
        + curvature.evaluations
        + len(cover.points)
        - 1
        + refined_evaluations,
        class_lower_bound=class_lower if math.isfinite(cover.bound) else math.nan,
        system=None,  # several claims (the delay points, the curvature): no single certificate
    )
