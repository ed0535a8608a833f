"""What a delay cover is: the fixed delays evaluated (:class:`DelayPoint`), the cells between them
and their bounds (:class:`DelayCell`, :func:`cell_bound`), the cover of a link's delay range
(:class:`DelayCover`), and the exact nominal deviation along the delays (:func:`nominal_curve`).
How the cover is computed is :mod:`lfexplorer.formation.cells`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..engine import finite_gramian, nominal_terminal_gain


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
        when they were rescaled (``polish``), or when the time-shift analysis evaluated the
        cells again with the worst delay's optimized multipliers; None: the ones passed in
        certify them all.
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


def nominal_curve(shifted, max_delay: float, count: int) -> np.ndarray:
    """The exact nominal gain [m] at ``count`` delays evenly spaced on ``[0, max_delay]``.

    What :func:`~lfexplorer.engine.piecewise.nominal_terminal_gain` gives at each delay,
    from four Gramians instead of two per delay: with ``delta`` the grid step, the formation's
    ``W(T - tau)`` is stepped down the grid by ``W(t + delta) = E W(t) E^T + W(delta)`` and the
    frozen formation's ``W(tau)``, ``e^{A tau}`` up it the same way.
    """
    T = shifted.horizon
    system, frozen = shifted.system, shifted.frozen()
    C = frozen.C_e
    if shifted.own_gust.size:  # three segments a delay: the gains one by one
        delays = np.linspace(0.0, max_delay, count) if count > 1 else np.zeros(1)
        return np.array([nominal_terminal_gain(shifted.piecewise_at(t))[0] for t in delays])
    if count == 1 or max_delay == 0:
        return np.full(count, nominal_terminal_gain(shifted.piecewise_at(0.0))[0])
    step = max_delay / (count - 1)
    W1_step, E1_step = finite_gramian(system.A, system.B_d, step)
    W2_step, E2_step = finite_gramian(frozen.A, frozen.B_d, step)
    if max_delay < T:
        W1, _ = finite_gramian(system.A, system.B_d, T - max_delay)
    else:
        W1 = np.zeros_like(W1_step)
    # W1[k] = W(T - k step) of the formation, k = count - 1 ... 0.
    first = [None] * count
    first[-1] = W1
    for k in range(count - 2, -1, -1):
        W1 = E1_step @ W1 @ E1_step.T + W1_step
        first[k] = W1
    gains = np.empty(count)
    W2, E2 = np.zeros_like(W2_step), np.eye(W2_step.shape[0])
    for k in range(count):
        W = E2 @ first[k] @ E2.T + W2
        top = np.linalg.eigvalsh(C @ (0.5 * (W + W.T)) @ C.T)[-1]
        gains[k] = math.sqrt(max(float(top), 0.0))
        W2 = E2_step @ W2 @ E2_step.T + W2_step
        E2 = E2_step @ E2
    return gains
