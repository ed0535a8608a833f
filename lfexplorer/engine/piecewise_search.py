r"""The multiplier optimizer on a piecewise-constant system itself, with its proven gap.

:class:`PiecewiseSearch` is the inner search of :class:`~lfexplorer.engine.optimizer.
MultiplierOptimizer` for a :class:`~lfexplorer.engine.piecewise.PiecewiseExtended`: the level
``gamma`` is tested on the piecewise Riccati equation, and an escape gives a cut from its
extremal signal, which runs from the conjugate point in the segment that escaped through every
later segment (in each, ``xi`` follows that segment's Hamiltonian flow with ``lambda = P xi``).
The cut of any signal is a valid minorant of ``gamma*(p)^2`` for the piecewise system (the
dissipation functional is affine in the multipliers whatever the signal), so the cut model's
minimum over the class is a proven lower bound on the best bound the IQC class can certify for
the piecewise system: :func:`optimize_piecewise` reports it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ._cutting_plane import Cut, RawCoordinates
from ._parameters import Coordinates
from .cuts import piecewise_signal_cut, r_cuts, r_matrix
from .gamma_search import Evaluation, GammaSearch, Trial
from .optimizer import MultiplierOptimizer
from .outcomes import Search
from .piecewise import PiecewiseExtended, PiecewiseSolution, solve_piecewise
from .riccati import hamiltonian
from .worstcase import escape_trajectory, segment_trajectory

#: Grid points per Hamiltonian step of the extremal signals that give the cuts.
CUT_SUBSTEPS = 4


class PiecewiseSearch(GammaSearch):
    """:class:`~lfexplorer.engine.gamma_search.GammaSearch` on the piecewise Riccati equation.

    Parameters
    ----------
    extended : PiecewiseExtended
    horizon : float
        T = the sum of the durations [s].
    nominal : float
        A proven lower bound of every ``gamma*(M)`` (the exact nominal gain).
    balance : bool
        Balance the Hamiltonian of a segment too stiff as given.
    reference : float, optional
        The problem's gain scale (where the search starts without a hint).
    """

    def __init__(
        self,
        extended: PiecewiseExtended,
        horizon: float,
        nominal: float,
        *,
        balance: bool = False,
        reference: float | None = None,
    ):
        super().__init__(extended, horizon, nominal, reference=reference, balance=balance)

    def solve(
        self,
        M: np.ndarray,
        gamma: float,
        *,
        disturbance: bool = True,
        performance: bool = True,
        record: bool = False,
    ) -> Trial:
        solution = solve_piecewise(
            self.extended,
            M,
            gamma,
            disturbance=disturbance,
            performance=performance,
            balance=self.balance,
            record=record,
        )
        if solution is None:
            return Trial(-math.inf, None, None)
        self.solves += 1
        if solution.exists:
            return Trial(1.0, solution.parts, solution)
        # Negative (an escape) however early: the margin only has to order the escapes.
        margin = -max(float(solution.escape_time) / self.horizon, 1e-300)
        return Trial(margin, solution.parts, solution)

    def escape_cut(
        self,
        raw: RawCoordinates,
        M: np.ndarray,
        level: float,
        data,
        solution: PiecewiseSolution,
        *,
        with_disturbance: bool,
        performance: bool,
        substeps: int,
    ) -> Cut | None:
        """The cut of the extremal signal of a recorded piecewise solve that escaped: from the
        conjugate point to T through the later segments (None without a trajectory)."""
        pieces = self.extremal_pieces(
            M,
            level,
            solution,
            with_disturbance=with_disturbance,
            performance=performance,
            substeps=substeps,
        )
        if pieces is None:
            return None
        signal = [(self.extended.segments[j], t, u) for j, t, _, u in pieces]
        return piecewise_signal_cut(
            signal, raw, with_disturbance=with_disturbance, performance=performance
        )

    def extremal_pieces(
        self,
        M: np.ndarray,
        level: float,
        solution: PiecewiseSolution,
        *,
        with_disturbance: bool = True,
        performance: bool = True,
        substeps: int = CUT_SUBSTEPS,
    ):
        """The extremal signal of a recorded piecewise solve that escaped at ``level``, from
        the conjugate point (zero state) to T: a list of ``(segment index, t, xi, u)``, each
        segment's times on [0, T] (K,) [s], extended states (K, n) and inputs ``u = [w; d]``
        (K, n_w + n_d) of that segment's active blocks (None without a trajectory)."""
        if solution is None or solution.exists or not solution.parts:
            return None
        starts = np.concatenate([[0.0], np.cumsum(self.extended.durations)[:-1]])
        pieces, state = [], None
        for j, segment_data, segment_solution in solution.parts:
            segment = self.extended.segments[j]
            gains = segment.feedback(
                M,
                level if with_disturbance else math.inf,
                disturbance=with_disturbance,
                performance=performance,
            )
            H = hamiltonian(segment_data)
            duration = float(self.extended.durations[j])
            if state is None:
                trajectory = escape_trajectory(
                    segment_solution, H, gains, duration, substeps=substeps
                )
                if trajectory is None:
                    return None
            else:
                trajectory = segment_trajectory(
                    segment_solution, H, gains, duration, state, substeps=substeps
                )
            t, xi, u = trajectory
            if not (np.all(np.isfinite(xi)) and np.all(np.isfinite(u))):
                return None
            state = xi[-1]
            pieces.append((j, t + starts[j], xi, u))
        return pieces

    def r_cuts(self, raw: RawCoordinates, M: np.ndarray, level: float | None) -> list[Cut]:
        """The cuts of ``R < 0`` on every segment where it fails (all segments if none does)."""
        segments = self.extended.segments
        offending = [
            segment
            for segment in segments
            if (R := r_matrix(segment, M, level)[0]).size and np.linalg.eigvalsh(R).max() >= 0
        ]
        return [cut for segment in offending or segments for cut in r_cuts(segment, raw, M, level)]


@dataclass(frozen=True, eq=False)
class PiecewiseOptimum:
    """What :func:`optimize_piecewise` found.

    Attributes
    ----------
    gamma : float
        The best level [same unit as e] at which the piecewise Riccati equation was seen to
        exist (inf if none).
    matrices : list of ndarray
        The multiplier matrices (in the IQC's order) that certify ``gamma``.
    class_lower_bound : float
        Proven: no multiplier of the IQC class certifies less than this for the piecewise
        system (at least ``nominal``).
    evaluations, solves : int
        Multipliers evaluated and piecewise Riccati solves used.
    elapsed : float
        Wall time [s].
    """

    gamma: float
    matrices: list
    class_lower_bound: float
    evaluations: int
    solves: int
    elapsed: float = math.nan

    @property
    def optimality_gap(self) -> float:
        """``1 - class_lower_bound / gamma`` (inf without a bound)."""
        if not math.isfinite(self.gamma) or self.gamma <= 0:
            return math.inf
        return max(0.0, 1.0 - self.class_lower_bound / self.gamma)


def optimize_piecewise(
    extended: PiecewiseExtended,
    nominal: float,
    start: list,
    *,
    bound: float | None = None,
    goal: float = math.inf,
    tolerance: float = 1e-3,
    optimality: float = 0.01,
    max_evaluations: int = 60,
    balance: bool = False,
    substeps: int = CUT_SUBSTEPS,
) -> PiecewiseOptimum:
    """Optimize the multipliers on the piecewise system from ``start`` and prove a gap.

    A warm start (small trust region) of the cutting-plane optimizer, then its certification
    phase (a level method with exact evaluations) until the proven gap is at most
    ``optimality``, the class lower bound reaches ``goal``, or the budget is spent.

    Parameters
    ----------
    extended : PiecewiseExtended
    nominal : float
        The exact nominal gain of the piecewise system (a lower bound of every bound).
    start : list of ndarray
        Multiplier matrices in the IQC's order, e.g. those that certify a nearby problem.
    bound : float, optional
        A level at which the piecewise Riccati equation is known to exist with ``start`` (it
        places the first search; the result is never above it).
    goal : float, optional
        A class lower bound that is enough: the certification stops once it is proven, even
        with a larger gap to this system's own bound (e.g. the one that proves the gap of a
        larger bound built on this one).
    tolerance : float
        Relative accuracy of the level searches.
    optimality : float
        Proven gap asked for.
    max_evaluations : int
        Budget of multiplier evaluations.
    balance : bool
        See :class:`PiecewiseSearch`.
    substeps : int
        Grid points per Hamiltonian step of the cuts' signals.
    """
    begin = time.perf_counter()
    horizon = float(np.sum(extended.durations))
    search = PiecewiseSearch(extended, horizon, nominal, balance=balance)
    outer = MultiplierOptimizer(
        search,
        Coordinates(extended.iqc.sizes),
        tolerance,
        cut_substeps=substeps,
        optimality=optimality,
        goal=goal,
    )
    start = [np.array(X, dtype=float) for X in start]
    if bound is not None and math.isfinite(bound):
        outer.best = Evaluation(float(bound), math.nan, Search.BOUNDED)
        outer.best_matrices = [np.array(X) for X in start]
    # One BLAS thread: the matrices are small, and threads only contend here.
    with threadpool_limits(limits=1, user_api="blas"):
        outer.run("cutting-plane", max_evaluations, start=start, warm=True)
        lower = outer.lower_bound()
    gamma = outer.best.upper
    lower = min(gamma, max(nominal, lower)) if math.isfinite(gamma) else nominal
    return PiecewiseOptimum(
        gamma,
        [np.array(X) for X in outer.best_matrices],
        lower,
        outer.evaluations,
        search.solves,
        time.perf_counter() - begin,
    )
