"""The inner loop of the analysis: for fixed multipliers, the smallest level gamma at which
the Riccati equation exists on [0, T] (a safeguarded bisection), each tested level a
:class:`Trial`; and the final tightening of a bound (:func:`tighten`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ._cutting_plane import Cut, RawCoordinates
from .cuts import r_cuts, signal_cut
from .extended import ExtendedSystem
from .outcomes import Search
from .riccati import (
    RiccatiData,
    RiccatiOutcome,
    RiccatiSolution,
    feasibility_margin,
    hamiltonian,
    solve_rde,
)
from .worstcase import escape_trajectory, from_escape

#: Largest bound / nominal gain ratio searched before declaring "not robustly stable".
GAMMA_RANGE = 1e6


class Trial(NamedTuple):
    """One level tested for one multiplier."""

    margin: float  #: > 0: the Riccati equation exists on [0, T] (see ``feasibility_margin``)
    data: RiccatiData | None  #: None: R is not negative definite (no equation, the level fails)
    solution: RiccatiSolution | None

    @property
    def exists(self) -> bool:
        return self.margin > 0

    @property
    def r_indefinite(self) -> bool:
        return self.data is None


@dataclass
class Evaluation:
    upper: float  # a level at which the RDE exists (the bound); inf if none found
    lower: float  # a level below which the bound cannot be (escape seen, or a proven floor)
    search: Search
    escape: tuple | None = None  # (level, RiccatiData, recorded escaping RiccatiSolution)


class GammaSearch:
    """The inner loop: gamma*(M) by a safeguarded secant / bisection on RDE existence."""

    def __init__(
        self,
        extended: ExtendedSystem,
        horizon: float,
        nominal: float,
        *,
        riccati: str = "hamiltonian",
        reference: float | None = None,
        balance: bool = False,
    ):
        self.extended = extended
        self.horizon = horizon
        self.nominal = nominal  # a proven lower bound of every gamma*(M)
        self.reference = max(nominal, reference or 0.0, 1e-12)  # the problem's gain scale
        self.riccati = riccati
        self.balance = balance
        self.solves = 0
        self.stiff = 0  # solves too stiff to resolve without balancing (counted as escapes)
        self.steps = None  # Hamiltonian steps of the last solve: the first guess for the next

    @property
    def iqc(self):
        return self.extended.iqc

    def escape_cut(
        self,
        raw: RawCoordinates,
        M: np.ndarray,
        level: float,
        data: RiccatiData,
        solution: RiccatiSolution,
        *,
        with_disturbance: bool,
        performance: bool,
        substeps: int,
    ) -> Cut | None:
        """The cut of the extremal signal of a recorded solve that escaped at ``level`` (inf
        and ``with_disturbance=False``: the problem with d dropped); None without a
        trajectory."""
        gains = self.extended.feedback(
            M,
            level if with_disturbance else math.inf,
            disturbance=with_disturbance,
            performance=performance,
        )
        trajectory = escape_trajectory(
            solution, hamiltonian(data), gains, self.horizon, substeps=substeps
        )
        if trajectory is None:
            return None
        t, _, u = trajectory
        return signal_cut(
            self.extended, raw, t, u, with_disturbance=with_disturbance, performance=performance
        )

    def r_cuts(self, raw: RawCoordinates, M: np.ndarray, level: float | None) -> list[Cut]:
        """The cuts of ``R < 0`` at ``level`` (None: its w-part); see
        :func:`lfexplorer.engine.cuts.r_cuts`."""
        return r_cuts(self.extended, raw, M, level)

    def solve(
        self,
        M: np.ndarray,
        gamma: float,
        *,
        disturbance: bool = True,
        performance: bool = True,
        record: bool = False,
    ):
        """The level ``gamma`` tested for ``M``."""
        data = self.extended.riccati_data(
            M, gamma, disturbance=disturbance, performance=performance
        )
        if data is None:
            return Trial(-math.inf, None, None)
        self.solves += 1
        if record or self.riccati == "hamiltonian":
            solution = solve_rde(
                data, self.horizon, record=record, steps_hint=self.steps, balance=self.balance
            )
            if solution.outcome is RiccatiOutcome.TOO_STIFF and not self.balance:
                self.stiff += 1
            if solution.balanced == 1.0 and (solution.exists or solution.steps > 1):
                self.steps = solution.steps if solution.exists else self.steps
        else:
            solution = solve_rde(data, self.horizon, method="ode")
        return Trial(feasibility_margin(solution, self.horizon, data.scale), data, solution)

    def gamma_star(
        self,
        M: np.ndarray,
        hint: float | None,
        *,
        tolerance: float,
        lower: float = 0.0,
        record: bool = False,
    ) -> Evaluation:
        """Smallest level (to a relative ``tolerance``) at which the RDE exists for M.

        ``hint`` is a first guess of the upper end, ``lower`` a level known to be infeasible or
        a proven lower bound; with ``record`` the highest escaping solve is kept for cuts.
        """
        floor = self.extended.gamma_floor(M)
        if math.isnan(floor):
            return Evaluation(math.inf, math.nan, Search.R_INDEFINITE)
        lo = max(floor, self.nominal, lower)
        reference = max(lo, self.reference)
        ceiling = GAMMA_RANGE * max(floor, self.reference)
        escape = None

        def trial_at(gamma) -> bool:
            nonlocal escape
            trial = self.solve(M, gamma, record=record)
            if not trial.exists and record and not trial.r_indefinite:
                escape = (gamma, trial.data, trial.solution)
            return trial.exists

        if hint is not None and hint > lo * (1 + tolerance):
            hi = hint
        else:
            hi = lo * (1 + 4 * tolerance) if lower > 0 else 2.0 * reference
        exists_hi = trial_at(hi)
        if not exists_hi:
            stability = self.solve(M, math.inf, disturbance=False, record=record)
            if not stability.exists:
                domain = None if stability.r_indefinite else (math.inf, *stability[1:])
                return Evaluation(math.inf, math.inf, Search.UNSTABLE, domain)
        growth = 1.25
        while not exists_hi:
            lo = hi
            if hi >= ceiling:
                return Evaluation(math.inf, lo, Search.UNSTABLE, escape)
            hi = min(ceiling, growth * hi)
            growth = min(growth**2, 16.0)
            exists_hi = trial_at(hi)
        while hi - lo > tolerance * hi:
            level = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
            if trial_at(level):
                hi = level
            else:
                lo = level
        return Evaluation(hi, lo, Search.BOUNDED, escape)


def tighten(search: GammaSearch, M: np.ndarray, gamma: float, tolerance: float, want_signal: bool):
    """Look just below the bound for the final multipliers.

    Returns ``(gamma, lower, signal)``: a level at which the RDE exists (the bound, possibly
    lowered here), the level below it at which it escapes (nan if none was found), and the
    worst-case disturbance extracted from that escape.
    """
    extended = search.extended
    for factor in (1 - tolerance, 1 - 4 * tolerance, 1 - 16 * tolerance, 1 - 64 * tolerance):
        level = gamma * factor
        trial = search.solve(M, level, record=True)
        if trial.exists:
            gamma = level
            continue
        signal = None
        if want_signal and not trial.r_indefinite:
            signal = from_escape(
                trial.solution,
                hamiltonian(trial.data),
                extended.feedback(M, level),
                search.horizon,
                extended.n_w,
                level,
            )
        return gamma, level, signal
    return gamma, math.nan, None
