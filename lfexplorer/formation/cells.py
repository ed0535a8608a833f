r"""A guaranteed bound over a range of link delays, from bounds at fixed delays.

At a fixed delay tau the observed follower's deviation is bounded exactly in its own time
frame (:mod:`lfexplorer.formation.shift`). Between two delays ``a < b`` (a *cell*, width
``h = b - a``), for one gust and one member of the uncertainty set, write
``y(t) = C_m x_m(t)`` (the follower's part of ``delta_E``, read at ``T - tau``). Then
``delta_E(tau)`` is the chord ``lambda delta_E(a) + (1 - lambda) delta_E(b)``,
``lambda = (b - tau) / h``, plus the linear-interpolation error of y on ``[T - b, T - a]``,
which is at most ``h^2 / 8 max_t ||y''(t)||``. So over the cell

.. math:: \|\delta_E(T)\| \le \max(\gamma(a), \gamma(b)) + \tfrac{h^2}{8}\, \kappa,

with ``gamma(a)``, ``gamma(b)`` the fixed-delay bounds and ``kappa`` a guaranteed bound on
``||y''(t)||`` for every ``t <= T`` (the undelayed formation with output y'' — it has no
feedthrough, and its terminal gain grows with the horizon, so the horizon-T bound covers
every read-out time). The cell term falls quadratically with the width: cells are split only
where their bound is within ``tolerance`` of the largest fixed-delay bound.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from joblib import Parallel, delayed
from threadpoolctl import threadpool_limits

from ..engine.piecewise import (
    PiecewiseExtended,
    nominal_terminal_gain,
    solve_piecewise,
)
from ..engine.piecewise_gain import piecewise_bound
from ..extended import ExtendedSystem

#: Default relative cost of the cells: split until every cell's bound is within this of the
#: largest fixed-delay bound.
CELL_TOLERANCE = 0.005
#: Largest number of fixed delays evaluated for one delay range.
MAX_POINTS = 64
#: Delays at which the exact nominal gain is drawn beside the cells.
NOMINAL_POINTS = 26


@dataclass(frozen=True)
class DelayPoint:
    """A fixed delay of the observed link and its bounds.

    Attributes
    ----------
    delay : float
        tau [s].
    bound : float
        Guaranteed bound [m] at this exact delay (inf if not certified).
    nominal : float
        The exact gain [m] of the nominal loop at this delay (a lower bound of ``bound``).
    solves : int
        Piecewise Riccati solves used.
    lower : float
        A level [m] at which the Riccati equation escapes for the multipliers used (nan if
        none was seen): ``bound`` is accurate to ``bound / lower - 1`` for them.
    """

    delay: float
    bound: float
    nominal: float
    solves: int = 0
    lower: float = math.nan


@dataclass(frozen=True)
class DelayCell:
    """A range of the observed link's delay and the guaranteed bound over all of it.

    Attributes
    ----------
    low, high : float
        The delay interval [s].
    bound : float
        Guaranteed bound [m] for every delay in ``[low, high]``:
        ``max(end bounds) + (high - low)^2 / 8 * curvature``.
    ends : (float, float)
        The fixed-delay bounds at ``low`` and ``high`` [m].
    """

    low: float
    high: float
    bound: float
    ends: tuple

    @property
    def width(self) -> float:
        return self.high - self.low


@dataclass(frozen=True, eq=False)
class DelayCover:
    """The cells that cover ``[0, max_delay]`` and what they cost.

    Attributes
    ----------
    points : tuple of DelayPoint
        Every fixed delay evaluated, in increasing delay.
    cells : tuple of DelayCell
        Consecutive cells from 0 to ``max_delay``.
    curvature : float
        kappa [m/s^2]: the bound on the follower's acceleration part of ``delta_E``.
    bound : float
        The largest cell bound [m] (the guarantee over the whole range).
    split_cost : float
        ``bound / max(point bounds) - 1``: what covering the range costs beyond the worst
        fixed delay evaluated.
    elapsed : float
        Wall time [s].
    solves : int
        Piecewise Riccati solves in total.
    nominal_curve : ((K,) ndarray, (K,) ndarray)
        Delays [s] on a uniform grid over the range and the exact nominal gain [m] at each:
        what the bound is compared with when it is drawn against the delay.
    multipliers : tuple of ndarray or None
        The multiplier matrices (in the IQC's order) that certify every fixed delay but 0
        when they were rescaled (``polish``); None: the ones passed in certify them all.
        Delay 0 is always the undelayed analysis's.
    """

    points: tuple
    cells: tuple
    curvature: float
    bound: float
    split_cost: float
    elapsed: float
    solves: int
    nominal_curve: tuple = ()
    multipliers: tuple | None = None

    @property
    def worst_cell(self) -> DelayCell:
        return max(self.cells, key=lambda cell: cell.bound)

    @property
    def worst_point(self) -> DelayPoint:
        return max(self.points, key=lambda point: point.bound)


def cell_bound(low: float, high: float, bound_low: float, bound_high: float, curvature: float):
    """``max(bound_low, bound_high) + (high - low)^2 / 8 * curvature`` (see the module)."""
    return max(bound_low, bound_high) + (high - low) ** 2 / 8.0 * curvature


def evaluate_delay(shifted, delay: float, M: np.ndarray, *, ratio: float, tolerance: float):
    """The fixed-delay bound at ``delay`` for the multiplier M (a :class:`DelayPoint`).

    ``ratio`` (the bound / nominal ratio seen elsewhere) places the first guess; the exact
    nominal gain is the floor of the search.
    """
    system = shifted.piecewise_at(delay)
    with threadpool_limits(limits=1, user_api="blas"):
        nominal = nominal_terminal_gain(system)[0]
        found = piecewise_bound(
            PiecewiseExtended.build(system.without_trivial_blocks(), "terminal"),
            M,
            floor=nominal,
            hint=nominal * ratio * (1 + 2 * tolerance),
            tolerance=tolerance,
        )
    lower = found.lower if math.isfinite(found.upper) else math.nan
    return DelayPoint(delay, found.upper, nominal, found.solves, lower)


def cover_delays(
    shifted,
    max_delay: float,
    multipliers: list,
    curvature: float,
    *,
    first: DelayPoint,
    cell_tolerance: float = CELL_TOLERANCE,
    tolerance: float = 1e-3,
    n_jobs: int = -1,
    max_points: int = MAX_POINTS,
    polish: bool = True,
    progress=None,
) -> DelayCover:
    """Cells covering ``[0, max_delay]`` of the observed link, refined where they matter.

    Parameters
    ----------
    shifted : ShiftedFormation
    max_delay : float
        tau_max [s], > 0.
    multipliers : list of ndarray
        The multiplier matrices (in the IQC's order of ``shifted.system``) used at every delay.
    curvature : float
        kappa [m/s^2] (see the module docstring).
    first : DelayPoint
        The bound at delay 0 (the undelayed analysis).
    cell_tolerance : float
        Split cells until each is within this relative amount of the largest point bound.
    tolerance : float
        Relative accuracy of each fixed-delay bound.
    n_jobs : int
        Threads for the fixed delays of one refinement round (-1: all CPUs).
    max_points : int
        Budget of fixed delays; when it runs out the cover is returned as it is (still valid).
    polish : bool
        After the first round, rescale the multiplier matrices one at a time
        (:func:`polish_multipliers`) at the worst fixed delay, and use the result from then
        on: the multipliers come from the undelayed formation, whose optimum they are not at
        the longest delays.
    progress : callable, optional
        ``progress(points_done, cells)`` after every round.
    """
    begin = time.perf_counter()
    extended = ExtendedSystem.build(shifted.system.without_trivial_blocks(), "terminal")
    M = extended.iqc.multiplier(multipliers)
    ratio = first.bound / first.nominal if first.nominal > 0 else 1.0
    scale = max(first.bound, 1e-12)
    # A first grid fine enough that a cell costs ~4 x the tolerance where the bound is largest.
    width = (
        math.sqrt(8.0 * 4.0 * cell_tolerance * scale / curvature) if curvature > 0 else max_delay
    )
    count = max(1, min(max_points // 2, math.ceil(max_delay / width)))
    points = {0.0: first}
    multipliers = [np.asarray(X, dtype=float) for X in multipliers]
    polished, polish_solves, rescaled = False, 0, None
    todo = [max_delay * i / count for i in range(1, count + 1)]
    pool = Parallel(n_jobs=n_jobs, prefer="threads")
    while todo and len(points) < max_points:
        todo = todo[: max_points - len(points)]
        found = pool(
            delayed(evaluate_delay)(shifted, tau, M, ratio=ratio, tolerance=tolerance)
            for tau in todo
        )
        for point in found:
            points[point.delay] = point
        cells = _cells(points, curvature)
        if progress is not None:
            progress(len(points), cells)
        best = max(p.bound for p in points.values())
        if not math.isfinite(best):
            break
        if polish and not polished:
            polished = True
            worst = max(points.values(), key=lambda p: p.bound)
            if worst.delay > 0 and math.isfinite(worst.bound):
                multipliers, spent, kept = polish_multipliers(
                    shifted, worst, multipliers, tolerance=tolerance
                )
                polish_solves += spent
                if kept:
                    # Every fixed delay but 0 is evaluated (again) with the rescaled matrices.
                    M = extended.iqc.multiplier(multipliers)
                    rescaled = multipliers
                    todo = sorted(tau for tau in points if tau > 0)
                    continue
        target = (1.0 + cell_tolerance) * best
        todo = [0.5 * (c.low + c.high) for c in cells if c.bound > target]
    cells = _cells(points, curvature)
    ordered = tuple(points[tau] for tau in sorted(points))
    grid = np.linspace(0.0, max_delay, NOMINAL_POINTS)
    nominal = np.array(pool(delayed(_nominal_gain)(shifted, tau) for tau in grid))
    best = max(p.bound for p in ordered)
    bound = max(c.bound for c in cells)
    return DelayCover(
        points=ordered,
        cells=tuple(cells),
        curvature=curvature,
        bound=bound,
        split_cost=bound / best - 1.0 if math.isfinite(bound) else math.inf,
        elapsed=time.perf_counter() - begin,
        solves=sum(p.solves for p in ordered) + polish_solves,
        nominal_curve=(grid, nominal),
        multipliers=None if rescaled is None else tuple(rescaled),
    )


def _nominal_gain(shifted, delay: float) -> float:
    system = shifted.piecewise_at(delay)
    with threadpool_limits(limits=1, user_api="blas"):
        return nominal_terminal_gain(system)[0]


def polish_multipliers(
    shifted,
    point: DelayPoint,
    multipliers,
    *,
    tolerance: float,
    factors=(2.0, 0.5, 1.3, 1 / 1.3),
    sweeps: int = 2,
):
    """Greedy rescaling of one multiplier matrix at a time at ``point``'s delay.

    A move is kept when the piecewise Riccati equation exists at ``1 - tolerance`` times the
    level reached so far (one solve per trial). Returns ``(multipliers, solves)``: the
    rescaled matrices and the solves spent (0 solves kept means no move was kept).
    """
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
    return current, solves, kept


def _cells(points: dict, curvature: float) -> list[DelayCell]:
    delays = sorted(points)
    cells = []
    for a, b in zip(delays[:-1], delays[1:], strict=True):
        ends = (points[a].bound, points[b].bound)
        cells.append(DelayCell(a, b, cell_bound(a, b, *ends, curvature), ends))
    return cells
