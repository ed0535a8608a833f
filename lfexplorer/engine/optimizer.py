"""The outer loop of the analysis: the multiplier optimizer (:class:`MultiplierOptimizer`).

A robustly stabilizing start from a largest-margin LP, a scan of scales, then a trust-region
level method on the cuts that every Riccati escape gives (:mod:`lfexplorer.engine.cuts`; the
search, time-invariant or piecewise, makes them from its own solves; the LP in
:mod:`lfexplorer.engine._cutting_plane`), or one of scipy's derivative-free optimizers on the
coordinates of :mod:`lfexplorer.engine._parameters`. The cut model's minimum over the whole class
is the proven lower bound on the best bound the class can certify.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.optimize import minimize

from .._validation import finite_matrix
from ._cutting_plane import Cut, RawCoordinates, TrustRegionCuttingPlane, feasibility_point
from ._parameters import Coordinates
from .gamma_search import Evaluation, GammaSearch
from .outcomes import Search, StartFailure

#: The multiplier optimizers of :func:`~lfexplorer.engine.analysis.worst_case_gain`.
OPTIMIZERS = ("cutting-plane", "cobyla", "cobyqa", "nelder-mead")


#: Trust-region factor after a level that the RDE did not reach (the model still improved).
NULL_STEP_SHRINK = 0.8


#: Trust-region radius (relative to each entry's size) of a warm-started cutting-plane run.
WARM_RADIUS = 0.1


#: Times the trust region is reset after it collapsed, before the optimizer gives up.
RESTARTS = 2


#: Level of the level method between the proven lower bound (0) and the best bound (1).
LEVEL_FRACTION = 0.3


#: Accuracy of the gamma* evaluations of the certification phase, relative to the gap asked.
CERTIFY_TOLERANCE = 0.25


#: Largest number of iterations of the certification phase (per start; each evaluates one
#: multiplier, or up to CERTIFY_BACKTRACKS when it must step back).
CERTIFY_EVALUATIONS = 40


#: Halvings of the step towards the best multiplier when an evaluation gave no cut.
CERTIFY_BACKTRACKS = 4


class MultiplierOptimizer:
    """Outer loop over multiplier parameters: a scan for a feasible start, then an optimizer.

    Every evaluation of a multiplier also yields a cut (see
    :mod:`lfexplorer.engine._cutting_plane`), whichever optimizer proposed it.
    """

    def __init__(
        self,
        search: GammaSearch,
        coordinates: Coordinates,
        tolerance: float,
        *,
        cut_substeps: int,
        optimality: float = 0.01,
        goal: float = math.inf,
    ):
        self.optimality = optimality
        # A proven class lower bound at which the certification may stop whatever the gap
        # (e.g. the one that proves another, larger bound's gap).
        self.goal = goal
        self.search = search
        self.cut_substeps = cut_substeps
        self.coordinates = coordinates
        self.raw = RawCoordinates(search.iqc)
        self.model = TrustRegionCuttingPlane(self.raw)
        self.tolerance = tolerance
        self.start_failure = None
        self.best_matrices = coordinates.matrices(np.zeros(coordinates.dimension))
        self.best = Evaluation(math.inf, math.nan, Search.UNSTABLE)
        self.evaluations = 0
        self.stalled = False
        self.class_lower = 0.0  # proven lower bound on the class optimum (gamma, not squared)

    # Evaluations -----------------------------------------------------------------------------
    def evaluate_matrices(self, matrices, *, lower: float = 0.0, tolerance=None) -> float:
        self.evaluations += 1
        M = self.search.iqc.multiplier(matrices)
        hint = self.best.upper if math.isfinite(self.best.upper) else None
        result = self.search.gamma_star(
            M, hint, tolerance=tolerance or self.tolerance, lower=lower, record=True
        )
        self.model.add(self._cut(M, result))
        if result.upper < self.best.upper or (
            not math.isfinite(self.best.upper)
            and self.best.search is Search.UNSTABLE
            and result.search is Search.R_INDEFINITE
        ):
            self.best = result
            self.best_matrices = [np.array(X) for X in matrices]
        return result.upper

    def objective(self, theta: np.ndarray) -> float:
        value = self.evaluate_matrices(self.coordinates.matrices(theta))
        if math.isfinite(value):
            return math.log(value)
        ref = self.best.upper if math.isfinite(self.best.upper) else 1.0
        return math.log(ref) + 10.0

    def _cut(self, M: np.ndarray, result: Evaluation) -> Cut | list[Cut] | None:
        if result.search is Search.R_INDEFINITE:
            return self.search.r_cuts(self.raw, M, None)
        if result.escape is None or result.search not in (Search.UNSTABLE, Search.BOUNDED):
            return None
        # UNSTABLE: a domain cut from the extremal of the problem with d = 0.
        level, data, solution = result.escape
        return self._escape_cut(
            M, level, data, solution, with_disturbance=result.search is Search.BOUNDED
        )

    def _escape_cut(
        self, M, level, data, solution, *, with_disturbance: bool, performance: bool = True
    ) -> Cut | None:
        """The cut of the extremal signal of an escaping solve (None if it has no trajectory)."""
        return self.search.escape_cut(
            self.raw,
            M,
            level,
            data,
            solution,
            with_disturbance=with_disturbance,
            performance=performance,
            substeps=self.cut_substeps,
        )

    # Phases ---------------------------------------------------------------------------------
    def run(self, optimizer: str, budget: int, *, start: list[np.ndarray], warm: bool) -> bool:
        """Optimize from ``start``; ``warm`` (a start from a similar problem's optimum) skips the
        coarse scaling phase and starts with a small trust region. True if converged."""
        if self.coordinates.dimension == 0:
            self.evaluate_matrices([])
            return True
        matrices = self._robust_start(start)
        if self.start_failure is not None:
            # Robust stability is scale-free: no common scale of these multipliers can work.
            return False
        self._common_scale(matrices)
        if not math.isfinite(self.best.upper) or budget == 0:
            return budget == 0 and math.isfinite(self.best.upper)
        if optimizer == "cutting-plane":
            if warm:
                self.model.radius = WARM_RADIUS
            else:
                budget -= self._scale_search(budget)
            used = self.evaluations
            converged = self._cutting_plane(budget)
            left = budget - (self.evaluations - used)
            if not self._certified(self.lower_bound(), self.optimality) and left > 0:
                converged = self._certify(min(left, CERTIFY_EVALUATIONS), self.optimality)
            return converged
        return self._scipy(optimizer, budget)

    def _robust_start(self, matrices: list[np.ndarray], attempts: int = 150):
        """Multipliers that certify robust stability (d and e dropped, scale-free).

        Starts from ``matrices``; while the RDE escapes, each escape's extremal signal w gives a
        homogeneous cut ``p . b(w) < 0`` and a linear program proposes the next multiplier with
        the largest margin. Returns the certifying matrices, or the start if none was found;
        ``self.start_failure`` (a :class:`StartFailure`) then says why.
        """
        iqc = self.search.iqc
        cuts = []
        only_r = True
        self.start_failure = StartFailure.BUDGET
        for attempt in range(attempts):
            M = iqc.multiplier(matrices)
            trial = self.search.solve(
                M, math.inf, disturbance=False, performance=False, record=True
            )
            data, solution = trial.data, trial.solution
            # A certificate that needed a balanced solve is badly scaled (measured: the
            # optimizer then starts thousands of times above the bound); the search goes on,
            # but the caller's start is accepted as it is.
            if trial.exists and (attempt == 0 or solution.balanced == 1.0):
                self.start_failure = None
                return matrices
            if trial.r_indefinite:
                cuts.extend(self.search.r_cuts(self.raw, M, None))
            else:
                only_r = False
                # An escape seen only after balancing is treated as "too stiff", as before
                # balancing existed: its R cut steers the search better than its escape cut.
                cut = (
                    None
                    if solution.balanced != 1.0
                    else self._escape_cut(
                        M, math.inf, data, solution, with_disturbance=False, performance=False
                    )
                )
                # Too stiff to resolve (R nearly singular): push away from singular R.
                cuts.extend(self.search.r_cuts(self.raw, M, None) if cut is None else [cut])
            # Affine scaling around the current point: scale-free, multiplicative steps.
            current = self.raw.from_matrices(matrices)
            p, slack = feasibility_point(self.raw, cuts, self.raw.scales(current))
            if p is None or slack <= 1e-12:
                p, slack = feasibility_point(self.raw, cuts)
                if p is None:
                    break
                if slack <= 1e-12:
                    self.start_failure = StartFailure.R_INDEFINITE if only_r else StartFailure.IQC
                    break
            matrices = self.raw.matrices(p)
        return self.coordinates.matrices(np.zeros(self.coordinates.dimension))

    def _common_scale(self, matrices: list[np.ndarray]) -> None:
        """Scale all multipliers together by decades: first until the bound is finite (a full
        gamma search each), then while a decade improves it by 5 % (one Riccati solve each)."""
        for step in (0, 1, -1, 2, -2, 3, -3, 4, -4, 5, -5, 6, -6, 7, -7, 8, -8):
            if math.isfinite(self.evaluate_matrices([X * 10.0**step for X in matrices])):
                break
        if not math.isfinite(self.best.upper):
            return
        for factor in (10.0, 0.1):
            while self.evaluate_level(
                [X * factor for X in self.best_matrices], 0.95 * self.best.upper
            ):
                pass

    def _scipy(self, optimizer: str, budget: int) -> bool:
        x0 = np.concatenate([_theta_of(X) for X in self.best_matrices])
        if optimizer == "nelder-mead":
            simplex = np.vstack([x0, x0 + 0.7 * np.eye(x0.size)])
            result = minimize(
                self.objective,
                x0,
                method="Nelder-Mead",
                options={
                    "maxfev": budget,
                    "initial_simplex": simplex,
                    "xatol": 0.05,
                    "fatol": 0.5 * self.tolerance,
                },
            )
        elif optimizer == "cobyqa":
            result = minimize(
                self.objective,
                x0,
                method="COBYQA",
                options={"maxfev": budget, "initial_tr_radius": 0.7, "final_tr_radius": 0.02},
            )
        else:
            result = minimize(
                self.objective,
                x0,
                method="COBYLA",
                options={"maxiter": budget, "rhobeg": 0.7, "tol": 0.02},
            )
        return bool(result.success)

    def _scale_search(self, budget: int, *, sweeps: int = 3, gain: float = 0.95) -> int:
        """Greedy scaling of one parameter matrix at a time by factors of 10 and 3.

        A move is kept when the RDE exists at ``gain`` times the best level, so each kept move
        improves the bound by at least 5 %; failed moves still leave cuts for the model. This
        quickly fixes scale imbalances between channels (signals in different units), which a
        trust-region method would need many small steps for. Returns the evaluations used.
        """
        used = 0
        for _ in range(sweeps):
            moved = False
            for j in range(len(self.best_matrices)):
                for factor in (10.0, 0.1, 3.0, 1 / 3):
                    while used < budget:
                        trial = [np.array(X) for X in self.best_matrices]
                        trial[j] = trial[j] * factor
                        used += 1
                        if not self.evaluate_level(trial, gain * self.best.upper):
                            break
                        moved = True
            if not moved or used >= budget:
                break
        return used

    def _cutting_plane(self, budget: int) -> bool:
        """Level method on the cut model: one Riccati solve per multiplier.

        The LP gives p and the model value m there (a lower bound on gamma*(p)^2). The RDE is
        solved once at the level ``m + (f_best - m) / 2``: if it exists, that level is a new
        verified bound; if not, its escape gives a cut that lifts the model at p.
        """
        model = self.model
        expansions = 0
        restarts = 0
        for _ in range(budget):
            p_best = self.raw.from_matrices(self.best_matrices)
            proposal = model.propose(p_best)
            if proposal is None:
                return False
            p, value, binding = proposal
            f_best = self.best.upper**2
            # No multiplier can beat the nominal gain: it is a lower bound too.
            if f_best <= (1.0 + self.tolerance) * self.search.nominal**2:
                return True
            if f_best - value <= self.tolerance * f_best:
                if not binding or expansions >= 2 or model.radius > 64:
                    return True
                model.radius *= 2.0
                expansions += 1
                continue
            value = max(value, 0.0)
            level = math.sqrt(value + 0.5 * (f_best - value))
            matrices = self.raw.matrices(p)
            if self.evaluate_level(matrices, level):
                model.radius = min(model.radius * 2.0, 8.0)
                expansions = 0
            else:
                model.radius *= NULL_STEP_SHRINK
                if model.radius < 1e-4:
                    if restarts < RESTARTS:
                        restarts += 1
                        model.radius = 1.0
                        continue
                    self.stalled = True  # no longer improving, but not proven optimal
                    return False
        return False

    def lower_bound(self) -> float:
        """Refresh and return the proven lower bound on the class optimum gamma (not squared)."""
        value = self.model.class_minimum(self.search.nominal**2)
        if math.isfinite(value) and value > self.class_lower**2:
            self.class_lower = math.sqrt(value)
        return self.class_lower

    def _certify(self, budget: int, optimality: float) -> bool:
        """Close the proven optimality gap: a level method with exact evaluations.

        Each iteration: the cut model's minimum over the whole class is a proven lower bound
        ``f_low`` of the class optimum (squared); the next multiplier is the one nearest the
        best so far where the model reaches ``f_low + LEVEL_FRACTION (f_best - f_low)``, and
        gamma* is computed there by bisection, so that its cut is tight (a subgradient). True
        when the gap ``1 - lower / gamma`` is at most ``optimality``.
        """
        model = self.model
        for _ in range(budget):
            gamma_low = self.lower_bound()
            if self._certified(gamma_low, optimality):
                return True
            f_best = self.best.upper**2
            f_low = gamma_low**2
            level = f_low + LEVEL_FRACTION * (f_best - f_low)
            center = self.raw.from_matrices(self.best_matrices)
            p = model.project_to_level(center, level)
            if p is None:
                return False
            # A point whose evaluation leaves no cut that removes it (e.g. a solve too stiff
            # to give a signal) would be proposed again: step back towards the best point.
            for _ in range(CERTIFY_BACKTRACKS):
                before = len(model.cuts)
                value = self.evaluate_matrices(
                    self.raw.matrices(p),
                    lower=math.sqrt(max(model.value(p), 0.0)),
                    tolerance=CERTIFY_TOLERANCE * optimality,
                )
                if value**2 <= level or model.separates(p, level, since=before):
                    break
                p = 0.5 * (p + center)
            else:
                self.stalled = True
                return False
        return self._certified(self.lower_bound(), optimality)

    def _certified(self, lower: float, optimality: float) -> bool:
        return lower >= min((1.0 - optimality) * self.best.upper, self.goal)

    def evaluate_level(self, matrices, level: float) -> bool:
        """Does the RDE exist at ``level`` for these multipliers? Adds a cut when it does not."""
        self.evaluations += 1
        M = self.search.iqc.multiplier(matrices)
        trial = self.search.solve(M, level, record=True)
        data, solution = trial.data, trial.solution
        if trial.r_indefinite:
            self.model.add(self.search.r_cuts(self.raw, M, level))
            return False
        if trial.exists:
            if level < self.best.upper:
                self.best = Evaluation(level, math.nan, Search.BOUNDED)
                self.best_matrices = [np.array(X) for X in matrices]
            return True
        self.model.add(self._escape_cut(M, level, data, solution, with_disturbance=True))
        return False


def initial_matrices(
    iqc, initial: dict | None, *, name: str = "initial_multipliers"
) -> list[np.ndarray] | None:
    """Start matrices in the IQC's order, validated (None without them)."""
    if initial is None:
        return None
    if not isinstance(initial, Mapping):
        raise TypeError(
            f"{name} must be a dict of label to matrix (e.g. result.multipliers); "
            f"got {type(initial).__name__}"
        )
    if set(initial) != set(iqc.labels):
        raise ValueError(f"{name} must have the labels {sorted(iqc.labels)}; got {sorted(initial)}")
    matrices = []
    for label, size in zip(iqc.labels, iqc.sizes, strict=True):
        X = finite_matrix(f"{name}[{label!r}]", initial[label], shape=(size, size))
        X = 0.5 * (X + X.T)
        values = np.linalg.eigvalsh(X)
        # Rank-deficient optima (common: multipliers on the PSD boundary) carry rounding noise.
        if values[0] < -1e-10 * max(float(np.abs(values).max()), 1e-300):
            raise ValueError(
                f"{name}[{label!r}] must be positive semidefinite; its smallest "
                f"eigenvalue is {values[0]:.3g}"
            )
        matrices.append(X)
    return matrices


def _theta_of(X: np.ndarray) -> np.ndarray:
    """Coordinates (log-scales, unit-row Cholesky entries) of a positive definite X."""
    m = X.shape[0]
    d = np.sqrt(np.maximum(np.diag(X), 1e-300))
    C = X / np.outer(d, d) + 1e-12 * np.eye(m)
    L = np.linalg.cholesky(C)
    L = L / np.diag(L)[:, None]
    return np.concatenate([np.log(d), L[np.tril_indices(m, -1)]])
