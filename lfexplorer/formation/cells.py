"""A guaranteed bound over a range of link delays, from bounds at fixed delays.

At a fixed delay tau the observed follower's deviation is bounded exactly in its own time
frame (:mod:`lfexplorer.formation.shift`). Between two delays ``a < b`` (a *cell*, width
``h = b - a``), for one gust and one member of the uncertainty set, write
``y(t) = C_m x_m(t)`` (the follower's part of ``delta_E``, read at ``T - tau``). Then
``delta_E(tau)`` is the chord ``lambda delta_E(a) + (1 - lambda) delta_E(b)``,
``lambda = (b - tau) / h``, plus the linear-interpolation error of y on ``[T - b, T - a]``,
which is at most ``h^2 / 8 max_t ||y''(t)||``. So over the cell

.. math:: \\|\\delta_E(T)\\| \\le \\max(\\gamma(a), \\gamma(b)) + \tfrac{h^2}{8}\\, \\kappa,

with ``gamma(a)``, ``gamma(b)`` the fixed-delay bounds and ``kappa`` a guaranteed bound on
``||y''(t)||`` for every ``t <= T`` (the undelayed formation with output y'' — it has no
feedthrough, and its terminal gain grows with the horizon, so the horizon-T bound covers
every read-out time). The cell term falls quadratically with the width: cells are split only
where their bound is within ``tolerance`` of the largest fixed-delay bound.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from threadpoolctl import threadpool_limits

from ..engine import (
    ExtendedSystem,
    PiecewiseExtended,
    nominal_terminal_gain,
    piecewise_bound,
    solve_piecewise,
)
from ._cell_arguments import checked_cover_arguments, checked_multipliers
from .cover import DelayCell, DelayCover, DelayPoint, cell_bound, nominal_curve

#: Default relative cost of the cells: split until every cell's bound is within this of the
#: largest fixed-delay bound.
CELL_TOLERANCE = 0.005
#: Largest number of fixed delays evaluated for one delay range.
MAX_POINTS = 64
#: Delays at which the exact nominal gain is drawn beside the cells.
NOMINAL_POINTS = 26
#: Relative accuracy assumed of a fixed delay's first guess from one other delay's ratio.
FIRST_SPREAD = 0.02
#: ... from the ratios of hints (a similar case's delays), at most (less when the cases'
#: ratios at delay 0 are close).
HINT_SPREAD = 0.005
#: Smallest relative accuracy assumed of a guess interpolated between delays.
MIN_SPREAD = 1e-3
#: ... of the longest delay's bound with the polished multipliers (guess: the level the polish
#: reached, where the Riccati equation exists with them).
POLISHED_SPREAD = 2e-3
#: ... of a delay's bound after a second polish (guess: its bound before).
REPOLISHED_SPREAD = 3e-3
#: Formations with this many vehicles on the analysed path or more find the delays that cannot
#: decide a cell only coarsely (``cover_delays(coarse=None)``).
COARSE_VEHICLES = 6
#: Largest relative accuracy asked of a delay whose bound is expected well below the largest
#: one so far: a cell's bound is the larger of its ends' (plus the curvature term), so such a
#: delay's bound only has to be certified below it, not found to the search's tolerance.
COARSE_TOLERANCE = 0.01


def evaluate_delay(
    shifted,
    delay: float,
    M: np.ndarray,
    *,
    ratio: float,
    tolerance: float,
    guess: float | None = None,
    spread: float = FIRST_SPREAD,
    search: str = "model",
    extended: PiecewiseExtended | None = None,
    below: float | None = None,
):
    """The fixed-delay bound at ``delay`` for the multiplier M (a :class:`DelayPoint`).

    The search starts at ``guess * (1 + spread)``: ``guess`` is the expected bound [m]
    (default: ``ratio`` times the exact nominal gain, ``ratio`` the bound / nominal ratio seen
    elsewhere) and ``spread`` its relative accuracy. The exact nominal gain is the floor of
    the search; ``search`` is that of :func:`lfexplorer.engine.piecewise_bound`.
    ``extended``: the piecewise extended system at this delay if already built.
    ``below``: the largest bound [m] of the other delays; where the first level lies well
    below it, the bound is found only to :func:`coarse_accuracy` (and to ``tolerance`` after
    all, from that bracket, if it turns out within twice that accuracy of ``below``).
    """
    system = shifted.piecewise_at(delay)
    if extended is None:
        extended = PiecewiseExtended.build(system.without_trivial_blocks(), "terminal")
    with threadpool_limits(limits=1, user_api="blas"):
        nominal = nominal_terminal_gain(system)[0]
        if guess is None:
            guess = nominal * ratio
        hint = max(guess, nominal) * (1 + spread)
        accuracy = tolerance if below is None else coarse_accuracy(hint, below, tolerance)
        found = piecewise_bound(
            extended,
            M,
            floor=nominal,
            hint=hint,
            tolerance=accuracy,
            spread=spread,
            # To a coarse accuracy bisection is quicker: the model's first samples lie above
            # the hint (measured on the chain of eight: 6 solves a delay instead of 8).
            search=search if accuracy == tolerance else "bisection",
        )
        solves = found.solves
        if accuracy > tolerance and found.upper * (1.0 + 2.0 * accuracy) > below:
            # Closer to the largest bound than expected: to the full accuracy, from the
            # bracket found (its escape level is a floor, its bound the first level).
            found = piecewise_bound(
                extended,
                M,
                floor=max(nominal, found.lower) if math.isfinite(found.lower) else nominal,
                hint=found.upper,
                tolerance=tolerance,
                spread=accuracy,
                search=search,
            )
            solves += found.solves
    lower = found.lower if math.isfinite(found.upper) else math.nan
    return DelayPoint(delay, found.upper, nominal, solves, lower)


def cover_delays(
    shifted,
    max_delay: float,
    multipliers: list,
    curvature: float,
    *,
    first: DelayPoint,
    cell_tolerance: float = CELL_TOLERANCE,
    tolerance: float = 1e-3,
    max_points: int = MAX_POINTS,
    polish: bool = True,
    progress=None,
    hints=None,
    search: str = "model",
    optimize_longest=None,
    coarse: bool | None = None,
    alternative=None,
) -> DelayCover:
    """Cells covering ``[0, max_delay]`` of the observed link, refined where they matter.

    The fixed delays are evaluated one after the other, each search started from what the
    delays evaluated so far (or ``hints``) predict for it: the bound / nominal ratio is smooth
    in the delay, so interpolating it places the first level within a few tenths of a
    percent of the bound (about 5 Riccati solves per delay). They are evaluated in this
    process: each search starts from the bounds found before it, threads only contend for the
    interpreter lock here (measured: 13.7 s with two threads against 10.4 s in one, first
    release), and the few solves left per delay do not pay for processes.

    Parameters
    ----------
    shifted : ShiftedFormation
    max_delay : float
        tau_max [s], in (0, T].
    multipliers : sequence of (m_j, m_j) array_like
        The multiplier matrices (in the IQC's order of ``shifted.system`` without its trivial
        blocks, positive semidefinite) used at every delay.
    curvature : float
        kappa [m/s^2], finite and >= 0 (see the module docstring).
    first : DelayPoint
        The bound at delay 0 (the undelayed analysis).
    cell_tolerance : float
        Split cells until each is within this relative amount of the largest point bound, > 0.
    tolerance : float
        Relative accuracy of each fixed-delay bound, in (0, 0.5].
    max_points : int
        Budget of fixed delays, >= 2; when it runs out the cover is returned as it is (still
        valid).
    polish : bool
        Rescale the multiplier matrices one at a time (:func:`polish_multipliers`) at the
        longest delay (and again at the worst delay of the first grid if that is another one),
        and use the result from then on: the multipliers come from the undelayed formation,
        whose optimum they are not at the longest delays.
    progress : callable, optional
        ``progress(points_done, cells)`` after every round.
    hints : DelayCover or sequence of DelayPoint, optional
        The fixed-delay bounds of a similar case (e.g. the previous scenario of a dashboard):
        where no delay evaluated here is on both sides, their bound / nominal ratios
        (rescaled by the ratio at delay 0) place the searches. Only the number of Riccati
        solves depends on them, never a bound (each is a bracket of the search).
    search : {"model", "bisection"}
        The search of each fixed delay (see :func:`lfexplorer.engine.piecewise_bound`).
    optimize_longest : callable, optional
        ``optimize_longest(point, multipliers)`` once the longest delay is evaluated (and
        polished): better multipliers there, as ``(point, multipliers)`` (the new
        :class:`DelayPoint` at ``max_delay`` and matrices certifying its bound), or None. The
        other delays are then evaluated with them, once (e.g. the multiplier optimizer at the
        longest delay, where the bound is largest, before the cells rather than after).
    alternative : sequence of (m_j, m_j) array_like, optional
        A second set of multiplier matrices, evaluated at the longest delay too (before the
        polish): the set with the smaller bound there is used from then on (e.g. a similar
        case's cells' multipliers and this case's undelayed optimum).
    coarse : bool, optional
        Find a delay whose bound is expected well below the largest so far only to
        :func:`coarse_accuracy` (see :func:`evaluate_delay`'s ``below``). None (default): for
        formations of :data:`COARSE_VEHICLES` or more on the analysed path only, where a
        fixed delay costs most (on the pair its coarse claims took scipy's ODE re-check of a
        certificate 4x longer, 2.7 s against 0.6 s, for 6 solves saved).
    """
    begin = time.perf_counter()
    max_delay, curvature, cell_tolerance, tolerance, max_points = checked_cover_arguments(
        shifted, max_delay, curvature, first, cell_tolerance, tolerance, max_points, search
    )
    if coarse is None:
        coarse = len(shifted.system.blocks) >= COARSE_VEHICLES
    run = _CoverRun(
        shifted, multipliers, first, hints, tolerance=tolerance, search=search, coarse=coarse
    )
    count = _first_count(first, max_delay, curvature, cell_tolerance, max_points)
    grid = first_grid(max_delay, count)
    # The longest delay first: the bound is largest there, and the polish is done there before
    # the other delays are evaluated (with the polished multipliers, once).
    last = run.start_at_longest(grid[-1], alternative, polish, optimize_longest)
    run.refine(
        grid[:-1] if math.isfinite(last.bound) else [],
        longest=grid[-1],
        curvature=curvature,
        cell_tolerance=cell_tolerance,
        max_points=max_points,
        polish=polish,
        progress=progress,
    )
    return run.cover(max_delay, curvature, begin)


def _first_count(
    first: DelayPoint, max_delay: float, curvature: float, cell_tolerance: float, max_points: int
) -> int:
    """The number of cells of the first grid over ``[0, max_delay]`` [s]: fine enough that a
    cell costs ~4 x ``cell_tolerance`` where the bound is largest (``first.bound`` [m] the
    scale), at most half of ``max_points``."""
    scale = max(first.bound, 1e-12)
    width = (
        math.sqrt(8.0 * 4.0 * cell_tolerance * scale / curvature) if curvature > 0 else max_delay
    )
    return max(1, min(max_points // 2, math.ceil(max_delay / width)))


class _CoverRun:
    """The fixed delays of one :func:`cover_delays` evaluated so far, and the multipliers.

    ``points`` maps each delay [s] evaluated to its :class:`DelayPoint`; ``solves`` counts
    the piecewise Riccati solves; ``multipliers`` (and ``M``, their multiplier matrix) are
    the ones every next delay is evaluated with, ``rescaled`` the same once they differ from
    the ones passed in (None until then).
    """

    def __init__(self, shifted, multipliers, first, hints, *, tolerance, search, coarse):
        self.shifted = shifted
        self.extended = ExtendedSystem.build(shifted.system.without_trivial_blocks(), "terminal")
        self.multipliers = checked_multipliers(self.extended.iqc, multipliers)
        self.M = self.extended.iqc.multiplier(self.multipliers)
        self.ratio = first.bound / first.nominal if first.nominal > 0 else 1.0
        self.points = {0.0: first}
        self.solves, self.rescaled = 0, None
        self.guide = _Hints(hints, self.ratio)
        self.built = _ExtendedAtDelay(shifted)
        self.tolerance, self.search, self.coarse = tolerance, search, coarse

    def use(self, multipliers) -> None:
        """Evaluate every next delay with ``multipliers`` (matrices in the IQC's order)."""
        self.multipliers = multipliers
        self.M = self.extended.iqc.multiplier(multipliers)
        self.rescaled = multipliers

    def evaluate(self, tau: float, *, guess=None, spread=None) -> DelayPoint:
        """The fixed-delay bound at ``tau`` [s] (stored in ``points``); without ``guess``, the
        search starts where the delays evaluated so far (or the hints) place it."""
        expected = self.ratio
        if guess is None:
            expected, spread = _guess(self.points, tau, self.guide)
        point = evaluate_delay(
            self.shifted,
            tau,
            self.M,
            ratio=expected,
            tolerance=self.tolerance,
            guess=guess,
            spread=spread,
            search=self.search,
            extended=self.built(tau),
            below=_largest(self.points, tau) if self.coarse else None,
        )
        self.solves += point.solves
        self.points[tau] = point
        return point

    def polished_at(self, point: DelayPoint) -> float | None:
        """Polish at ``point``: the level reached if the multipliers changed, else None."""
        found, spent, kept, level = polish_multipliers(
            self.shifted,
            point,
            self.multipliers,
            tolerance=self.tolerance,
            extended=self.built(point.delay),
        )
        self.solves += spent
        if not kept:
            return None
        self.use(found)
        return level

    def start_at_longest(self, longest, alternative, polish, optimize_longest) -> DelayPoint:
        """Evaluate the longest delay ``longest`` [s], then with ``alternative`` (kept if its
        bound is smaller), polish there and run ``optimize_longest`` (see
        :func:`cover_delays`). Returns the longest delay's point before the polish."""
        last = self.evaluate(longest)
        if alternative is not None:
            other = checked_multipliers(self.extended.iqc, alternative)
            point = evaluate_delay(
                self.shifted,
                longest,
                self.extended.iqc.multiplier(other),
                ratio=self.ratio,
                tolerance=self.tolerance,
                guess=last.bound if math.isfinite(last.bound) else None,
                spread=POLISHED_SPREAD,
                search=self.search,
                extended=self.built(longest),
            )
            self.solves += point.solves
            if point.bound < last.bound:
                self.points[longest] = last = point
                self.use(other)
        if polish and math.isfinite(last.bound):
            level = self.polished_at(last)
            if level is not None:
                # The Riccati equation exists at that level with the new multipliers: start
                # there.
                self.evaluate(longest, guess=level / (1 + POLISHED_SPREAD), spread=POLISHED_SPREAD)
        if optimize_longest is not None and math.isfinite(self.points[longest].bound):
            found = optimize_longest(self.points[longest], list(self.multipliers))
            if found is not None:
                self.points[longest] = found[0]
                self.use(list(found[1]))
        return last

    def refine(
        self, todo, *, longest, curvature, cell_tolerance, max_points, polish, progress
    ) -> None:
        """Evaluate the delays ``todo`` [s], then split every cell whose bound exceeds the
        largest point bound by more than ``cell_tolerance`` at its midpoint, round after
        round, until none does or ``max_points`` delays are evaluated (see
        :func:`cover_delays` for the other arguments; ``longest`` is ``max_delay``)."""
        first_round = True
        while True:
            for tau in todo[: max(0, max_points - len(self.points))]:
                self.evaluate(tau)
            cells = _cells(self.points, curvature)
            if progress is not None:
                progress(len(self.points), cells)
            best = max(p.bound for p in self.points.values())
            if not math.isfinite(best):
                return
            worst = max(self.points.values(), key=lambda p: p.bound)
            if first_round and polish and worst.delay not in (0.0, longest):
                # The first grid's worst delay is not the longest: polish there too, and
                # evaluate every delay but 0 again with the rescaled matrices.
                if self.polished_at(worst) is not None:
                    before = {tau: p for tau, p in self.points.items() if tau > 0}
                    for tau in sorted(before):
                        self.evaluate(tau, guess=before[tau].bound, spread=REPOLISHED_SPREAD)
                    cells = _cells(self.points, curvature)
                    best = max(p.bound for p in self.points.values())
                    if not math.isfinite(best):
                        return
            first_round = False
            target = (1.0 + cell_tolerance) * best
            todo = [0.5 * (c.low + c.high) for c in cells if c.bound > target]
            if not todo or len(self.points) >= max_points:
                return

    def cover(self, max_delay: float, curvature: float, begin: float) -> DelayCover:
        """The :class:`DelayCover` of the delays evaluated, with the nominal curve over
        ``[0, max_delay]`` [s]; ``begin`` is when the cover started (``time.perf_counter``)."""
        cells = _cells(self.points, curvature)
        ordered = tuple(self.points[tau] for tau in sorted(self.points))
        grid = np.linspace(0.0, max_delay, NOMINAL_POINTS)
        with threadpool_limits(limits=1, user_api="blas"):
            nominal = nominal_curve(self.shifted, max_delay, NOMINAL_POINTS)
        best = max(p.bound for p in ordered)
        bound = max(c.bound for c in cells)
        return DelayCover(
            points=ordered,
            cells=tuple(cells),
            curvature=curvature,
            bound=bound,
            split_cost=bound / best - 1.0 if math.isfinite(bound) else math.inf,
            elapsed=time.perf_counter() - begin,
            solves=self.solves,
            nominal_curve=(grid, nominal),
            multipliers=None if self.rescaled is None else tuple(self.rescaled),
        )


def first_grid(max_delay: float, count: int) -> list[float]:
    """The ``count`` delays ``max_delay * i / count``, i = 1 .. count, the last exactly
    ``max_delay`` (``max_delay * count / count`` can be one ulp short: 0.7 with 3 cells)."""
    return [max_delay * i / count for i in range(1, count)] + [max_delay]


class _Hints:
    """The bound / nominal ratio of a similar case's fixed delays, rescaled to this case's
    ratio at delay 0 (None where there are no hints)."""

    def __init__(self, hints, ratio: float):
        if hints is None:
            self.delays = None
            return
        points = hints.points if isinstance(hints, DelayCover) else tuple(hints)
        usable = sorted(
            (p.delay, p.bound / p.nominal)
            for p in points
            if p.nominal > 0 and math.isfinite(p.bound)
        )
        if not usable:
            self.delays = None
            return
        self.delays = np.array([d for d, _ in usable])
        ratios = np.array([r for _, r in usable])
        at_zero = ratios[0] if self.delays[0] == 0.0 else ratio
        self.ratios = ratios * (ratio / at_zero)
        # How far the cases differ (at delay 0) sets how far the hints are trusted.
        self.spread = min(HINT_SPREAD, MIN_SPREAD + 2.0 * abs(ratio / at_zero - 1.0))

    def ratio(self, tau: float) -> float | None:
        if self.delays is None or not self.delays[0] <= tau <= self.delays[-1]:
            return None
        return float(np.interp(tau, self.delays, self.ratios))


def _guess(points: dict, tau: float, hints: _Hints) -> tuple[float, float]:
    """The expected bound / nominal ratio at ``tau`` and its relative accuracy: from the
    ratios of the delays evaluated so far (quadratic through the three nearest, accuracy twice
    its distance from the linear one through the two nearest), or from the hints where the
    delays evaluated do not enclose tau (measured: interpolation between evaluated delays is
    as good as the hints for the search)."""
    known = sorted(
        (d, p.bound / p.nominal)
        for d, p in points.items()
        if p.nominal > 0 and math.isfinite(p.bound) and d != tau
    )
    enclosed = any(d < tau for d, _ in known) and any(d > tau for d, _ in known)
    hinted = hints.ratio(tau)
    if not enclosed and hinted is not None:
        return hinted, hints.spread
    nearest = sorted(known, key=lambda item: abs(item[0] - tau))[:3]
    if len(nearest) == 1:
        return nearest[0][1], FIRST_SPREAD
    linear = _lagrange(nearest[:2], tau)
    if len(nearest) == 2:
        spread = abs(linear - nearest[0][1]) / linear
        return linear, max(MIN_SPREAD, spread)
    quadratic = _lagrange(nearest, tau)
    spread = 2.0 * abs(quadratic - linear) / quadratic
    return quadratic, min(FIRST_SPREAD, max(MIN_SPREAD, spread))


def _largest(points: dict, tau: float) -> float:
    """The largest finite bound [m] of the delays evaluated other than ``tau`` (0 if none)."""
    bounds = [p.bound for d, p in points.items() if d != tau and math.isfinite(p.bound)]
    return max(bounds, default=0.0)


def coarse_accuracy(expected: float, below: float, tolerance: float) -> float:
    """The relative accuracy asked of a fixed-delay bound expected at ``expected`` [m] (its
    first level) when the largest bound so far is ``below`` [m]: ``tolerance``, or up to
    :data:`COARSE_TOLERANCE` where ``expected`` lies well below ``below`` (a quarter of the
    headroom, so that the coarse bound still stays below it): such a delay cannot decide a
    cell."""
    if not below > 0 or not math.isfinite(below):
        return tolerance
    headroom = 1.0 - expected / below
    return min(COARSE_TOLERANCE, max(tolerance, 0.25 * headroom))


def _lagrange(nodes, x: float) -> float:
    total = 0.0
    for i, (xi, yi) in enumerate(nodes):
        weight = 1.0
        for j, (xj, _) in enumerate(nodes):
            if j != i:
                weight *= (x - xj) / (xi - xj)
        total += weight * yi
    return total


class _ExtendedAtDelay:
    """``PiecewiseExtended`` of ``shifted.piecewise_at(tau)`` for any tau, built once per kind.

    Every delay in ``(0, T)`` has the same two segments (the formation, then the formation with
    the observed follower frozen) and only their durations differ, so their extended systems
    are built once and reused with each delay's durations.
    """

    def __init__(self, shifted):
        self.shifted = shifted
        self.kinds: dict = {}

    def __call__(self, tau: float) -> PiecewiseExtended:
        system = self.shifted.piecewise_at(tau).without_trivial_blocks()
        kind = (len(system.segments), system.active)
        if kind not in self.kinds:
            self.kinds[kind] = PiecewiseExtended.build(system, "terminal")
            return self.kinds[kind]
        return dataclasses.replace(self.kinds[kind], durations=system.durations)


def polish_multipliers(
    shifted,
    point: DelayPoint,
    multipliers,
    *,
    tolerance: float,
    factors=(2.0, 0.5, 1.3, 1 / 1.3),
    sweeps: int = 2,
    extended: PiecewiseExtended | None = None,
):
    """Greedy rescaling of one multiplier matrix at a time at ``point``'s delay.

    A move is kept when the piecewise Riccati equation exists at ``1 - tolerance`` times the
    level reached so far (one solve per trial). Returns ``(multipliers, solves, kept,
    level)``: the rescaled matrices, the solves spent, whether any move was kept, and the
    level at which the Riccati equation exists with the rescaled matrices.
    """
    if extended is None:
        system = shifted.piecewise_at(point.delay)
        extended = PiecewiseExtended.build(system.without_trivial_blocks(), "terminal")
    level, solves, kept = point.bound, 0, False
    current = list(multipliers)
    with threadpool_limits(limits=1, user_api="blas"):
        for _ in range(sweeps):
            moved = False
            for j in range(len(current)):
                for factor in factors:
                    trial = list(current)
                    trial[j] = current[j] * factor
                    target = level * (1.0 - tolerance)
                    solves += 1
                    found = solve_piecewise(extended, extended.iqc.multiplier(trial), target)
                    if found is not None and found.exists:
                        current, level, moved, kept = trial, target, True, True
                        break
            if not moved:
                break
    return current, solves, kept, level


def _cells(points: dict, curvature: float) -> list[DelayCell]:
    delays = sorted(points)
    cells = []
    for a, b in zip(delays[:-1], delays[1:], strict=True):
        ends = (points[a].bound, points[b].bound)
        cells.append(DelayCell(a, b, cell_bound(a, b, *ends, curvature), ends))
    return cells
