r"""Guaranteed finite-horizon worst-case gains of uncertain LTI systems.

:func:`worst_case_gain` bounds, over every uncertainty in the blocks and every disturbance
with ``||d||_2 <= 1`` on [0, T],

* ``measure="terminal"``: ``||e(T)||`` (the L2-to-Euclidean gain), or
* ``measure="energy"``: ``||e||_2`` on [0, T] (the finite-horizon induced L2 gain).

Inner loop: for fixed multipliers M, a bisection on gamma over "the RDE has no escape on
[0, T]" (:mod:`lfexplorer.engine.riccati`). Outer loop: the multiplier parameters. The default uses
that gamma*^2 is convex in the multiplier entries and that every escape yields a cut
(:mod:`lfexplorer.engine._cutting_plane`): a robustly stabilizing start from a largest-margin LP, a
scan of scales, then a trust-region level method with one Riccati solve per multiplier. The
cut model's minimum over the whole class is a proven lower bound on the best bound the class
can certify (``class_lower_bound``); while the gap to it exceeds ``optimality``, a level method
with exact evaluations goes on (``_Outer._certify``).
scipy's derivative-free optimizers run on the coordinates of :mod:`lfexplorer.engine._parameters`.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import multiprocessing
import sys
import threading
import time
from collections.abc import Mapping
from concurrent.futures import BrokenExecutor
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np
import scipy.linalg as sla
from joblib.externals.loky import ProcessPoolExecutor
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

from .._validation import choice, finite_matrix, integer_in_range, real_in_range, worker_count
from ._cutting_plane import Cut, RawCoordinates, TrustRegionCuttingPlane, feasibility_point
from ._parameters import Coordinates
from .extended import ExtendedSystem, check_measure
from .gramian import adjoint_worst_input, terminal_gain
from .outcomes import Search, StartFailure
from .piecewise import PiecewiseSystem, check_horizon
from .piecewise_gain import check_measure as check_piecewise_measure
from .piecewise_gain import piecewise_nominal_gain, piecewise_worst_case_gain
from .riccati import (
    RiccatiData,
    RiccatiOutcome,
    RiccatiSolution,
    feasibility_margin,
    hamiltonian,
    solve_rde,
)
from .system import UncertainSystem
from .uncertainty import DEFAULT_BASIS_POLE, DynamicUncertainty, automatic_pole
from .worstcase import WorstCaseDisturbance, escape_trajectory, from_escape, unit_energy

OPTIMIZERS = ("cutting-plane", "cobyla", "cobyqa", "nelder-mead")
#: Largest bound / nominal gain ratio searched before declaring "not robustly stable".
GAMMA_RANGE = 1e6
#: Trust-region factor after a level that the RDE did not reach (the model still improved).
NULL_STEP_SHRINK = 0.8
#: Grid points per Hamiltonian step of the signals behind cuts, one entry per optimizer start
#: (a cut stays valid at any resolution because its signal is re-simulated exactly). Starts
#: differ only in this; the runs then take different paths and the best verified bound wins.
CUT_SUBSTEPS = (4, 2, 3, 6)
#: Largest number of optimizer starts (one per cut resolution above).
MAX_STARTS = len(CUT_SUBSTEPS)
#: Trust-region radius (relative to each entry's size) of a warm-started cutting-plane run.
WARM_RADIUS = 0.1
#: Times the trust region is reset after it collapsed, before the optimizer gives up.
RESTARTS = 2
#: Level of the level method between the proven lower bound (0) and the best bound (1).
LEVEL_FRACTION = 0.3
#: Default largest proven optimality gap ``1 - class_lower_bound / gamma`` of status BOUNDED.
OPTIMALITY = 0.01
#: Accuracy of the gamma* evaluations of the certification phase, relative to the gap asked.
CERTIFY_TOLERANCE = 0.25
#: Largest number of iterations of the certification phase (per start; each evaluates one
#: multiplier, or up to CERTIFY_BACKTRACKS when it must step back).
CERTIFY_EVALUATIONS = 40
#: Halvings of the step towards the best multiplier when an evaluation gave no cut.
CERTIFY_BACKTRACKS = 4


class Status(StrEnum):
    """Outcome of a worst-case gain computation."""

    BOUNDED = "bounded"
    NOT_ROBUSTLY_STABLE = "not robustly stable"
    R_NOT_NEGATIVE_DEFINITE = "R not negative definite"
    STOPPED_EARLY = "optimizer stopped early"


@dataclass(frozen=True, eq=False)
class WorstCaseGainResult:
    """A guaranteed upper bound on the worst-case gain, with its certificate.

    Attributes
    ----------
    gamma : float
        The bound (``inf`` unless ``status`` is BOUNDED or STOPPED_EARLY). For
        ``||d||_2 = 1`` it bounds ``||e(T)||`` (terminal) or ``||e||_2`` (energy) in e's units.
    status : Status
    message : str
        What happened, and what to try if it is not BOUNDED.
    multipliers : dict of str to ndarray
        The certificate: every multiplier parameter matrix ``X_j`` (PSD) by label.
    elapsed : float
        Wall time [s].
    worst_case_disturbance : WorstCaseDisturbance or None
        A unit-energy d on which the bound is tight for the extended system (from the RDE
        escaping just below gamma).
    nominal_gamma : float
        The exact gain with all blocks removed (always <= gamma).
    lower_gamma : float
        A level just below gamma at which the RDE escapes for the reported multipliers
        (nan if none was found): with these multipliers gamma is accurate to
        ``gamma / lower_gamma - 1``.
    horizon : float
        T [s].
    measure : str
    riccati_solves : int
        Number of RDE solves in total.
    evaluations : int
        Number of multiplier evaluations of the outer optimizer.
    states : int
        States of the extended system (plant + IQC filters).
    start_gammas : tuple of float
        The bound of each optimizer start (``gamma`` is the smallest); ``riccati_solves``,
        ``evaluations`` and ``elapsed`` are totals over the starts.
    class_lower_bound : float
        A proven lower bound on the best bound that *any* multiplier of this IQC class can
        certify (the minimum of the optimizer's cut model over the whole class, at least the
        nominal gain; the largest over the starts). nan when none is proven (not bounded, or
        a piecewise system, whose multipliers come from a surrogate).
    optimality : float
        The gap asked for: status BOUNDED means ``optimality_gap <= optimality``.
    system : UncertainSystem or PiecewiseSystem
        The system the bound is for (automatic basis poles chosen).
    stiff_solves : int
        Riccati solves too stiff to resolve as given (counted as escapes); when the result
        is not bounded because of them, the analysis was repeated with ``balance=True``.
    """

    gamma: float
    status: Status
    message: str
    multipliers: dict = field(repr=False)
    elapsed: float
    worst_case_disturbance: WorstCaseDisturbance | None = field(repr=False)
    nominal_gamma: float
    lower_gamma: float
    horizon: float
    measure: str
    riccati_solves: int
    evaluations: int
    states: int
    start_gammas: tuple = ()
    class_lower_bound: float = math.nan
    optimality: float = math.nan
    system: object = field(default=None, repr=False)
    stiff_solves: int = 0

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.gamma)

    def save_certificate(self, path):
        """Write the certificate as JSON (see :mod:`lfexplorer.engine.certificate`); re-check
        it with ``lfexplorer verify PATH`` or :func:`lfexplorer.verify_certificate`.

        Returns the path. Raises ValueError for a result without a finite bound or of a
        piecewise system.
        """
        from .certificate import save_certificate

        return save_certificate(self, path)

    @property
    def optimality_gap(self) -> float:
        """``1 - class_lower_bound / gamma``: how much the class could still lower the bound
        at most (nan when no lower bound is proven)."""
        if not (math.isfinite(self.gamma) and math.isfinite(self.class_lower_bound)):
            return math.nan
        return max(0.0, 1.0 - self.class_lower_bound / self.gamma)


def _check_horizon(horizon) -> float:
    return real_in_range("horizon", horizon, low=0.0, low_open=True)


def _check_system(system) -> UncertainSystem:
    """``system``, or a python-control ``StateSpace`` as a system without uncertainty (its
    inputs d, its outputs e)."""
    if isinstance(system, UncertainSystem):
        return system
    control = sys.modules.get("control")  # a StateSpace means python-control is imported
    if control is not None and isinstance(system, control.StateSpace):
        return UncertainSystem.from_statespace(system)
    raise TypeError(
        "system must be an lfexplorer.UncertainSystem or a python-control StateSpace (inputs "
        "d, outputs e; UncertainSystem.from_statespace(G, blocks=...) adds uncertainty); got "
        f"{type(system).__name__}"
    )


def _check_measure(system: UncertainSystem, measure) -> str:
    return check_measure(system, measure)


def nominal_gain(system: UncertainSystem, horizon: float, *, measure: str = "terminal") -> float:
    """Exact finite-horizon gain from d to e with every block removed (w = 0).

    Terminal measure: ``sqrt(lambda_max(C_e W(T) C_e^T))`` from the Gramian of
    :mod:`lfexplorer.engine.gramian` (no Riccati equation). Energy measure: the largest level at
    which the RDE of the nominal system escapes, located to a relative 1e-10.

    Parameters
    ----------
    system : UncertainSystem or PiecewiseSystem
        A piecewise-constant system: Gramian forward through the segments (terminal).
    horizon : float
        T > 0 [s] (for a piecewise system, the sum of its durations).
    measure : {"terminal", "energy"}

    Returns
    -------
    float
        The gain, in e's units per unit ``||d||_2``.
    """
    if isinstance(system, PiecewiseSystem):
        check_horizon(system, horizon)
        return piecewise_nominal_gain(system, check_piecewise_measure(system, measure))
    system = _check_system(system)
    horizon = _check_horizon(horizon)
    measure = _check_measure(system, measure)
    if measure == "terminal":
        return terminal_gain(system.A, system.B_d, system.C_e, horizon)[0]
    # ||e||_2^2 <= T sup_t ||e(t)||^2 and the terminal gain grows with t: a safe upper end.
    terminal = terminal_gain(system.A, system.B_d, system.C_e, horizon)[0]
    upper = math.sqrt(horizon) * terminal + float(np.linalg.norm(system.D_ed, 2))
    search = _GammaSearch(
        ExtendedSystem.build(system.nominal(), measure), horizon, 0.0, reference=upper
    )
    return search.gamma_star(np.zeros((0, 0)), upper * (1 + 1e-9), tolerance=1e-10).upper


def robustly_stable(system: UncertainSystem, horizon: float, multipliers: dict) -> bool:
    """Do these multipliers certify robust stability on [0, T] (d and e dropped)?

    Parameters
    ----------
    system : UncertainSystem
    horizon : float
        T > 0 [s].
    multipliers : dict of str to (m, m) ndarray
        PSD matrices labelled as in :attr:`WorstCaseGainResult.multipliers` for ``system``.

    Returns
    -------
    bool
        True if ``R`` is negative definite and the RDE of the interconnection exists on [0, T].
    """
    system = _check_system(system)
    horizon = _check_horizon(horizon)
    extended = ExtendedSystem.build(system.without_trivial_blocks(), "terminal")
    matrices = _initial_matrices(extended.iqc, multipliers, name="multipliers")
    search = _GammaSearch(extended, horizon, 0.0, balance=True)
    M = extended.iqc.multiplier(matrices)
    with threadpool_limits(limits=1, user_api="blas"):
        return search.solve(M, math.inf, disturbance=False, performance=False).exists


class _Trial(NamedTuple):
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
class _Evaluation:
    upper: float  # a level at which the RDE exists (the bound); inf if none found
    lower: float  # a level below which the bound cannot be (escape seen, or a proven floor)
    search: Search
    escape: tuple | None = None  # (level, RiccatiData, recorded escaping RiccatiSolution)


class _GammaSearch:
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
            return _Trial(-math.inf, None, None)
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
        return _Trial(feasibility_margin(solution, self.horizon, data.scale), data, solution)

    def gamma_star(
        self,
        M: np.ndarray,
        hint: float | None,
        *,
        tolerance: float,
        lower: float = 0.0,
        record: bool = False,
    ) -> _Evaluation:
        """Smallest level (to a relative ``tolerance``) at which the RDE exists for M.

        ``hint`` is a first guess of the upper end, ``lower`` a level known to be infeasible or
        a proven lower bound; with ``record`` the highest escaping solve is kept for cuts.
        """
        floor = self.extended.gamma_floor(M)
        if math.isnan(floor):
            return _Evaluation(math.inf, math.nan, Search.R_INDEFINITE)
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
                return _Evaluation(math.inf, math.inf, Search.UNSTABLE, domain)
        growth = 1.25
        while not exists_hi:
            lo = hi
            if hi >= ceiling:
                return _Evaluation(math.inf, lo, Search.UNSTABLE, escape)
            hi = min(ceiling, growth * hi)
            growth = min(growth**2, 16.0)
            exists_hi = trial_at(hi)
        while hi - lo > tolerance * hi:
            level = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
            if trial_at(level):
                hi = level
            else:
                lo = level
        return _Evaluation(hi, lo, Search.BOUNDED, escape)


def worst_case_gain(
    system: UncertainSystem,
    horizon: float,
    *,
    measure: str = "terminal",
    tolerance: float = 1e-3,
    optimizer: str = "cutting-plane",
    max_evaluations: int = 600,
    riccati: str = "hamiltonian",
    disturbance: bool = True,
    initial_multipliers: dict | None = None,
    start_multipliers: dict | None = None,
    balance: bool = False,
    starts: int = 2,
    n_jobs: int | None = None,
    optimality: float = OPTIMALITY,
) -> WorstCaseGainResult:
    """Guaranteed upper bound on the finite-horizon worst-case gain of an uncertain system.

    Parameters
    ----------
    system : UncertainSystem or PiecewiseSystem
        Nominal system and uncertainty blocks (blocks with bound 0 or max_delay 0 are dropped).
        A :class:`~lfexplorer.engine.PiecewiseSystem` (matrices switching at known times) is
        bounded with multipliers optimized on its longest segment as a time-invariant
        surrogate, or with ``initial_multipliers`` as given, and verified on the piecewise
        Riccati equation (:mod:`lfexplorer.engine.piecewise_gain`); its worst-case disturbance
        is the nominal system's exact one.
    horizon : float
        T > 0 [s] (for a piecewise system, the sum of its durations).
    measure : {"terminal", "energy"}
        ``sup ||e(T)|| / ||d||_2`` (needs no feedthrough to e) or ``sup ||e||_2 / ||d||_2``.
    tolerance : float
        Relative accuracy of the inner gamma search, in (0, 0.5].
    optimizer : {"cutting-plane", "cobyla", "cobyqa", "nelder-mead"}
        Optimizer of the multiplier parameters. "cutting-plane" (default) uses that
        gamma*^2 is convex in the multiplier entries and that each RDE escape gives a cut;
        the others are scipy's derivative-free methods on well-conditioned coordinates.
    max_evaluations : int
        Budget of multiplier evaluations of the outer optimizer (per start).
    riccati : {"hamiltonian", "ode"}
        RDE solver: exact Hamiltonian stepping, or scipy's ODE path (slow cross-check).
    disturbance : bool
        Also compute the worst-case disturbance.
    initial_multipliers : dict of str to (m, m) ndarray, optional
        A warm start, e.g. ``previous_result.multipliers`` of a similar problem (same
        uncertainty structure). Labels that do not match this problem's IQC are an error.
        The optimizer then starts from them with a small trust region and skips the coarse
        scaling phase; the bound is verified for this problem as always.
    start_multipliers : dict of str to (m, m) ndarray, optional
        A starting point for the full (cold) optimizer instead of its default, e.g. one built
        from the structure of the problem: the search for a robustly stabilizing multiplier
        begins there, then the scaling phase and the trust region run as without it. Cannot
        be combined with ``initial_multipliers``.
    balance : bool
        Solve again with a balanced Hamiltonian any Riccati equation that is too stiff as
        given (see :func:`lfexplorer.engine.riccati.solve_rde`). Needed when the multipliers span
        many decades, as in the cascade start of a chain; off by default because the default
        start search then accepts badly scaled certificates and the optimizer does worse
        from them (measured on the paper's scenario).
    starts : int
        Independent runs of the multiplier optimizer, in [1, 4]. They differ in the resolution
        of the signals behind their cuts, so they take different paths; the smallest verified
        bound is returned (every start's bound is valid). The optimizer's result varies from
        case to case by several per cent, and by more in bad cases: two starts on two cores
        cost no extra wall time and make that rarer.
    n_jobs : int, optional
        Processes for the starts (None: one per start up to the number of CPUs; 1: all starts
        in this process, one after the other; -1: all CPUs). The result does not depend on it.
    optimality : float
        Largest proven optimality gap ``1 - class_lower_bound / gamma`` (in (0, 1)) for status
        BOUNDED; with a larger gap the status is STOPPED_EARLY and the message gives the gap.
        The cutting-plane optimizer keeps going (a level method with exact evaluations, at most
        ``CERTIFY_EVALUATIONS`` of them) while the gap is larger. The lower bound is the
        minimum of the optimizer's cut model over the whole class: every escape of the
        Riccati equation gives a signal whose dissipation is affine in the multiplier, a valid
        minorant of gamma*^2.

    Returns
    -------
    WorstCaseGainResult
        ``gamma`` is guaranteed: the RDE was verified to exist at that level for the reported
        multipliers. Numerical trouble is reported in ``status`` and ``message``, not raised.
    """
    starts = integer_in_range("starts", starts, low=1, high=MAX_STARTS)
    if isinstance(system, PiecewiseSystem):
        return piecewise_worst_case_gain(
            system,
            horizon,
            measure=measure,
            tolerance=tolerance,
            disturbance=disturbance,
            initial_multipliers=initial_multipliers,
            balance=balance,
            surrogate_options=dict(
                optimizer=optimizer,
                max_evaluations=max_evaluations,
                riccati=riccati,
                start_multipliers=start_multipliers,
                starts=starts,
                n_jobs=n_jobs,
                optimality=optimality,
            ),
        )
    if initial_multipliers is not None and start_multipliers is not None:
        raise ValueError(
            "initial_multipliers (a warm start) and start_multipliers (a cold start) cannot be "
            "combined; pass one of them"
        )
    options = dict(
        measure=measure,
        tolerance=tolerance,
        optimizer=optimizer,
        max_evaluations=max_evaluations,
        riccati=riccati,
        disturbance=disturbance,
        initial_multipliers=initial_multipliers,
        start_multipliers=start_multipliers,
        balance=balance,
        optimality=real_in_range("optimality", optimality, low=0.0, high=1.0, low_open=True),
    )
    system, horizon = _checked(system, horizon, **options)[:2]
    workers = _workers(starts, n_jobs)
    begin = time.perf_counter()
    if workers == 1:
        results = [_one_start(system, horizon, options, k) for k in range(starts)]
    else:
        others = [_submit(workers - 1, system, horizon, options, k) for k in range(1, starts)]
        try:
            first = _one_start(system, horizon, options, 0)
        except BaseException:
            for future in others:
                future.cancel()
            raise
        results = [first]
        for k, future in enumerate(others, start=1):
            try:
                results.append(future.result())
            except BrokenExecutor:  # a worker died (e.g. killed): redo its start here
                results.append(_one_start(system, horizon, options, k))
    found = _best_start(results, time.perf_counter() - begin, system)
    if found.status is Status.NOT_ROBUSTLY_STABLE and not balance and found.stiff_solves:
        # Stiff equations count as escapes: what looked unstable may be stiffness alone.
        retry = worst_case_gain(
            system, horizon, **{**options, "balance": True}, starts=starts, n_jobs=n_jobs
        )
        return dataclasses.replace(
            retry,
            message=f"{retry.message} (solved with balanced Hamiltonians: {found.stiff_solves} "
            "Riccati equations were too stiff as given)",
            elapsed=time.perf_counter() - begin,
            riccati_solves=retry.riccati_solves + found.riccati_solves,
        )
    return found


def worst_case_gains(problems, *, n_jobs: int | None = None) -> list[WorstCaseGainResult]:
    """Several :func:`worst_case_gain` problems at once, one optimizer start each.

    The first runs in this process, the others in the processes kept for optimizer starts
    (at most ``n_jobs`` at a time; None: one per CPU). Each result is what
    ``worst_case_gain(system, horizon, starts=1, **options)`` returns.

    Parameters
    ----------
    problems : sequence of (UncertainSystem, float, dict)
        ``(system, horizon, options)``; options are keywords of :func:`worst_case_gain`
        other than ``starts`` and ``n_jobs``.
    n_jobs : int, optional
    """
    problems = list(problems)
    defaults = {
        name: parameter.default
        for name, parameter in inspect.signature(worst_case_gain).parameters.items()
        if parameter.kind is inspect.Parameter.KEYWORD_ONLY and name not in ("starts", "n_jobs")
    }
    jobs = []
    for index, (system, horizon, options) in enumerate(problems):
        unknown = set(options) - set(defaults)
        if unknown:
            raise TypeError(f"problems[{index}] has unknown options {sorted(unknown)}")
        if isinstance(system, PiecewiseSystem):
            raise TypeError(f"problems[{index}] must be time invariant (an UncertainSystem)")
        options = {**defaults, **options}
        jobs.append((*_checked(system, horizon, **options)[:2], options))
    workers = _workers(len(jobs), n_jobs)
    begin = time.perf_counter()
    if workers == 1:
        results = [_one_start(system, horizon, options, 0) for system, horizon, options in jobs]
    else:
        others = [_submit(workers - 1, *job, 0) for job in jobs[1:]]
        try:
            results = [_one_start(*jobs[0], 0)]
        except BaseException:
            for future in others:
                future.cancel()
            raise
        for job, future in zip(jobs[1:], others, strict=True):
            try:
                results.append(future.result())
            except BrokenExecutor:
                results.append(_one_start(*job, 0))
    elapsed = time.perf_counter() - begin
    return [dataclasses.replace(result, elapsed=min(result.elapsed, elapsed)) for result in results]


#: Seconds an idle worker of the optimizer starts' pool lives on (the next call after that
#: starts a new one, about a second): no process outlives its use by more than this.
POOL_IDLE_SECONDS = 300
_POOL: dict = {}  # "executor" and its "workers", kept for later calls
_POOL_LOCK = threading.Lock()


def _submit(workers: int, *args):
    """Run ``_one_start(*args)`` in the processes kept for the extra optimizer starts.

    loky's executor: spawned processes (callers such as the dashboard run threads), no
    re-import of the caller's script, and not the pool that ``joblib.Parallel`` reuses (the
    Monte-Carlo may be using that one from another thread at the same time).
    """
    with _POOL_LOCK:
        if _POOL.get("workers", 0) < workers:
            _renew_pool(workers)
        try:
            return _POOL["executor"].submit(_one_start, *args)
        except BrokenExecutor:  # a worker died since the last call: start afresh
            return _renew_pool(workers).submit(_one_start, *args)


def _renew_pool(workers: int):
    if "executor" in _POOL:
        _POOL["executor"].shutdown(wait=False)
    executor = ProcessPoolExecutor(max_workers=workers, timeout=POOL_IDLE_SECONDS)
    _POOL.update(executor=executor, workers=workers)
    return _POOL["executor"]


def _workers(tasks: int, n_jobs) -> int:
    """Processes for ``tasks`` independent problems: ``n_jobs`` as joblib counts it
    (:func:`~lfexplorer._validation.worker_count`), at most one per task."""
    limit = worker_count(n_jobs)
    if multiprocessing.current_process().daemon:
        return 1  # a daemonic worker (e.g. of a multiprocessing pool) cannot have children
    return max(1, min(tasks, limit))


def _one_start(system, horizon, options, index: int) -> WorstCaseGainResult:
    resolved = _resolved_basis(system, index)
    # Starts in another IQC class need no other cut resolution to take another path.
    other_class = index > 0 and resolved.blocks != _resolved_basis(system, 0).blocks
    substeps = CUT_SUBSTEPS[0] if other_class else CUT_SUBSTEPS[index]
    # Small dense matrices: one BLAS thread is several times faster than two here.
    with threadpool_limits(limits=1, user_api="blas"):
        return _worst_case_gain(resolved, horizon, cut_substeps=substeps, **options)


def _resolved_basis(system, index: int):
    """The system with its automatic basis poles chosen for start ``index``: -1 for the first,
    the plant's time scale (:func:`lfexplorer.engine.uncertainty.automatic_pole`) for the others
    unless it is within a factor 1.5 of 1 rad/s."""
    if not isinstance(system, UncertainSystem) or not any(
        isinstance(b, DynamicUncertainty) and b.basis_pole is None for b in system.blocks
    ):
        return system
    pole = DEFAULT_BASIS_POLE
    if index > 0:
        candidate = automatic_pole(system.A)
        if abs(math.log(candidate / DEFAULT_BASIS_POLE)) > math.log(1.5):
            pole = candidate
    return system.with_basis_pole(pole)


def _same_class(one, other) -> bool:
    return getattr(one, "blocks", None) == getattr(other, "blocks", None)


def _best_start(
    results: list[WorstCaseGainResult], elapsed: float, system: UncertainSystem
) -> WorstCaseGainResult:
    """The start with the smallest bound (the first on ties), with the totals of all starts
    and the largest of their class lower bounds (each is valid for the same class)."""
    best = min(range(len(results)), key=lambda k: (results[k].gamma, k))
    chosen = results[best]
    gammas = tuple(r.gamma for r in results)
    # Starts with another automatic basis pole bound another IQC class: not combined.
    lowers = [
        r.class_lower_bound
        for r in results
        if math.isfinite(r.class_lower_bound) and _same_class(r.system, chosen.system)
    ]
    combined = dataclasses.replace(
        chosen,
        elapsed=elapsed,
        riccati_solves=sum(r.riccati_solves for r in results),
        evaluations=sum(r.evaluations for r in results),
        stiff_solves=sum(r.stiff_solves for r in results),
        start_gammas=gammas,
        class_lower_bound=min(chosen.gamma, max(lowers)) if lowers else chosen.class_lower_bound,
    )
    if len(results) > 1:
        combined = _judged(combined, system.without_trivial_blocks())
        listed = ", ".join(f"{g:.6g}" for g in gammas)
        combined = dataclasses.replace(
            combined,
            message=f"{combined.message} [best of {len(results)} optimizer starts: {listed}]",
        )
    return combined


def _checked(system, horizon, measure, tolerance, optimizer, max_evaluations, riccati, **_):
    """The arguments of :func:`_worst_case_gain` checked (before any process starts):
    ``(system, horizon, measure, tolerance, max_evaluations)``."""
    system = _check_system(system)
    horizon = _check_horizon(horizon)
    measure = _check_measure(system, measure)
    tolerance = real_in_range("tolerance", tolerance, low=0.0, high=0.5, low_open=True)
    choice("optimizer", optimizer, OPTIMIZERS)
    max_evaluations = integer_in_range("max_evaluations", max_evaluations, low=0)
    choice("riccati", riccati, ("hamiltonian", "ode"))
    return system, horizon, measure, tolerance, max_evaluations


def _worst_case_gain(
    system,
    horizon,
    *,
    measure,
    tolerance,
    optimizer,
    max_evaluations,
    riccati,
    disturbance,
    initial_multipliers,
    start_multipliers,
    balance,
    cut_substeps,
    optimality=OPTIMALITY,
) -> WorstCaseGainResult:
    start = time.perf_counter()
    system, horizon, measure, tolerance, max_evaluations = _checked(
        system, horizon, measure, tolerance, optimizer, max_evaluations, riccati
    )

    reduced = system.without_trivial_blocks()
    extended = ExtendedSystem.build(reduced, measure)
    if measure == "terminal":
        nominal = terminal_gain(system.A, system.B_d, system.C_e, horizon)[0]
    else:
        nominal = nominal_gain(system, horizon, measure=measure)
    search = _GammaSearch(extended, horizon, nominal, riccati=riccati, balance=bool(balance))
    coordinates = Coordinates(extended.iqc.sizes)
    outer = _Outer(search, coordinates, tolerance, cut_substeps=cut_substeps, optimality=optimality)
    start_matrices = _initial_matrices(extended.iqc, initial_multipliers)
    warm = start_matrices is not None
    if not warm:
        start_matrices = _initial_matrices(
            extended.iqc, start_multipliers, name="start_multipliers"
        ) or coordinates.matrices(np.zeros(coordinates.dimension))
    converged = outer.run(optimizer, max_evaluations, start=start_matrices, warm=warm)
    best = outer.best
    M = extended.iqc.multiplier(outer.best_matrices)
    labels = extended.iqc.labels
    multipliers = {}
    for label, X in zip(labels, outer.best_matrices, strict=True):
        X = X.copy()
        X.setflags(write=False)
        multipliers[label] = X
    gamma, lower, signal = best.upper, math.nan, None
    if math.isfinite(gamma):
        gamma, lower, signal = _tighten(search, M, gamma, tolerance, disturbance)
        best = _Evaluation(gamma, lower, best.search)
        if disturbance and not reduced.blocks and measure == "terminal":
            signal = _nominal_disturbance(reduced, horizon)
    status, message = _status(
        best,
        converged,
        reduced,
        horizon,
        max_evaluations,
        outer.start_failure,
        stalled=outer.stalled,
        evaluations=outer.evaluations,
    )
    class_lower = math.nan
    if math.isfinite(gamma):
        class_lower = min(gamma, nominal if not reduced.blocks else outer.lower_bound())
    result = WorstCaseGainResult(
        gamma=gamma,
        status=status,
        message=message,
        multipliers=multipliers,
        elapsed=time.perf_counter() - start,
        worst_case_disturbance=signal,
        nominal_gamma=nominal,
        lower_gamma=lower,
        horizon=horizon,
        measure=measure,
        riccati_solves=search.solves,
        evaluations=outer.evaluations,
        states=extended.states,
        class_lower_bound=class_lower,
        optimality=optimality,
        system=system,
        stiff_solves=search.stiff,
    )
    return _judged(result, reduced, stalled=outer.stalled)


def _judged(
    result: WorstCaseGainResult, system: UncertainSystem, *, stalled: bool = False
) -> WorstCaseGainResult:
    """Status and message of a finite bound from its proven optimality gap."""
    if not math.isfinite(result.gamma):
        return result
    blocks = "; ".join(b.describe() for b in system.blocks) or "no uncertainty"
    gamma, lower, gap = result.gamma, result.class_lower_bound, result.optimality_gap
    head = f"worst-case gain <= {gamma:.6g} over T = {result.horizon:g} s ({blocks})"
    if gap <= result.optimality:
        return dataclasses.replace(
            result,
            status=Status.BOUNDED,
            message=(
                f"{head}; proven within {100 * gap:.2f} % of the best bound of this IQC class "
                f"(no multiplier of it certifies less than {lower:.6g})"
            ),
        )
    why = "stalled" if stalled else f"stopped after {result.evaluations} evaluations"
    return dataclasses.replace(
        result,
        status=Status.STOPPED_EARLY,
        message=(
            f"{head}, valid but maybe loose: the multiplier optimizer {why} with a proven gap "
            f"of {100 * gap:.2f} % (asked: {100 * result.optimality:.2f} %); the best bound "
            f"of this IQC class lies in [{lower:.6g}, {gamma:.6g}]: raise max_evaluations=, "
            "start from initial_multipliers= of a nearby case, accept a larger gap with "
            "optimality=, or try another IQC basis"
        ),
    )


class _Outer:
    """Outer loop over multiplier parameters: a scan for a feasible start, then an optimizer.

    Every evaluation of a multiplier also yields a cut (see
    :mod:`lfexplorer.engine._cutting_plane`), whichever optimizer proposed it.
    """

    def __init__(
        self,
        search: _GammaSearch,
        coordinates: Coordinates,
        tolerance: float,
        *,
        cut_substeps: int,
        optimality: float = 0.01,
    ):
        self.optimality = optimality
        self.search = search
        self.cut_substeps = cut_substeps
        self.coordinates = coordinates
        self.raw = RawCoordinates(search.extended.iqc)
        self.model = TrustRegionCuttingPlane(self.raw)
        self.tolerance = tolerance
        self.start_failure = None
        self.best_matrices = coordinates.matrices(np.zeros(coordinates.dimension))
        self.best = _Evaluation(math.inf, math.nan, Search.UNSTABLE)
        self.evaluations = 0
        self.stalled = False
        self.class_lower = 0.0  # proven lower bound on the class optimum (gamma, not squared)

    # Evaluations -----------------------------------------------------------------------------
    def evaluate_matrices(self, matrices, *, lower: float = 0.0, tolerance=None) -> float:
        self.evaluations += 1
        M = self.search.extended.iqc.multiplier(matrices)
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

    def _cut(self, M: np.ndarray, result: _Evaluation) -> Cut | None:
        extended = self.search.extended
        if result.search is Search.R_INDEFINITE:
            return self._r_cut(M, None)
        if result.search is Search.UNSTABLE and result.escape is not None:
            # Domain cut from the extremal of the problem with d = 0.
            _, data, solution = result.escape
            gains = extended.feedback(M, math.inf, disturbance=False)
            with_disturbance = False
        elif result.search is Search.BOUNDED and result.escape is not None:
            level, data, solution = result.escape
            gains = extended.feedback(M, level)
            with_disturbance = True
        else:
            return None
        return self._escape_cut(data, solution, gains, with_disturbance=with_disturbance)

    def _escape_cut(
        self, data, solution, gains, *, with_disturbance: bool, performance: bool = True
    ) -> Cut | None:
        """The cut of the extremal signal of an escaping solve (None if it has no trajectory)."""
        trajectory = escape_trajectory(
            solution, hamiltonian(data), gains, self.search.horizon, substeps=self.cut_substeps
        )
        if trajectory is None:
            return None
        t, _, u = trajectory
        return _signal_cut(
            self.search.extended,
            self.raw,
            t,
            u,
            with_disturbance=with_disturbance,
            performance=performance,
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
            if self.lower_bound() < (1.0 - self.optimality) * self.best.upper and left > 0:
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
        extended = self.search.extended
        cuts = []
        only_r = True
        self.start_failure = StartFailure.BUDGET
        for attempt in range(attempts):
            M = extended.iqc.multiplier(matrices)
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
                cuts.extend(self._r_cut(M, None))
            else:
                only_r = False
                gains = extended.feedback(M, math.inf, disturbance=False, performance=False)
                # An escape seen only after balancing is treated as "too stiff", as before
                # balancing existed: its R cut steers the search better than its escape cut.
                cut = (
                    None
                    if solution.balanced != 1.0
                    else self._escape_cut(
                        data, solution, gains, with_disturbance=False, performance=False
                    )
                )
                # Too stiff to resolve (R nearly singular): push away from singular R.
                cuts.extend(self._r_cut(M, None) if cut is None else [cut])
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
            if gamma_low >= (1.0 - optimality) * self.best.upper:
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
        return self.lower_bound() >= (1.0 - optimality) * self.best.upper

    def evaluate_level(self, matrices, level: float) -> bool:
        """Does the RDE exist at ``level`` for these multipliers? Adds a cut when it does not."""
        self.evaluations += 1
        extended = self.search.extended
        M = extended.iqc.multiplier(matrices)
        trial = self.search.solve(M, level, record=True)
        data, solution = trial.data, trial.solution
        if trial.r_indefinite:
            self.model.add(self._r_cut(M, level))
            return False
        if trial.exists:
            if level < self.best.upper:
                self.best = _Evaluation(level, math.nan, Search.BOUNDED)
                self.best_matrices = [np.array(X) for X in matrices]
            return True
        self.model.add(
            self._escape_cut(data, solution, extended.feedback(M, level), with_disturbance=True)
        )
        return False

    def _r_cut(self, M: np.ndarray, level: float | None) -> list[Cut]:
        """R(p, gamma) < 0 is necessary: a cut along every eigenvector v of R that is not
        clearly negative (one LP step then fixes all offending directions at once).

        ``level=None`` uses the w-part of R alone (it does not depend on gamma).
        """
        extended = self.search.extended
        nw = extended.n_w
        if level is None:
            R = extended.cost(M, 0.0, disturbance=False)[2]
            D1, D2 = extended.D1[:, :nw], extended.D2[:, :nw]
        else:
            R = extended.cost(M, level)[2]
            D1, D2 = extended.D1, extended.D2
        values, vectors = np.linalg.eigh(R)
        threshold = -1e-6 * float(np.abs(values).max(initial=0.0))
        cuts = []
        for value, v in zip(values, vectors.T, strict=True):
            if value < threshold and cuts:
                continue
            z = D1 @ v
            a = float(np.sum((D2 @ v) ** 2)) if extended.measure == "energy" else 0.0
            c = float(np.sum(v[nw:] ** 2)) if level is not None else 0.0
            cuts.append(Cut(a, self.raw.coefficients(np.outer(z, z)), c if c > 1e-9 else 0.0))
        return cuts


def _initial_matrices(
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


def _signal_cut(
    extended: ExtendedSystem,
    raw: RawCoordinates,
    t,
    u,
    *,
    with_disturbance: bool,
    performance: bool = True,
) -> Cut:
    """The affine minorant ``(a + p . b) / c`` of gamma*(p)^2 given by one input signal.

    The input is zero before ``t[0]`` and linear between the grid points. The extended system
    is simulated exactly from zero state at ``t[0]``, and the integrals ``Z = int z z^T``,
    ``int |d|^2`` and ``int |e|^2`` are exact too (Van Loan): the cut is valid whatever the
    accuracy of the signal as an extremal.
    """
    nw = extended.n_w
    if with_disturbance:
        B, D1, D2 = extended.B, extended.D1, extended.D2
    else:
        B, D1, D2 = extended.B[:, :nw], extended.D1[:, :nw], extended.D2[:, :nw]
    n, m = B.shape
    # Augmented state zeta = [x; u; r] with u' = r on each interval (first-order hold).
    augmented = np.zeros((n + 2 * m, n + 2 * m))
    augmented[:n, :n] = extended.A
    augmented[:n, n : n + m] = B
    augmented[n : n + m, n + m :] = np.eye(m)
    dt = np.diff(t)
    x = np.zeros(n)
    W = np.zeros((n + 2 * m, n + 2 * m))
    groups = {}
    for k, step in enumerate(dt):
        if step > 0:
            groups.setdefault(round(float(step), 12), []).append(k)
    propagators = {key: sla.expm(augmented * key) for key in groups}
    starts = np.zeros((dt.size, n + 2 * m))
    for k, step in enumerate(dt):
        if step <= 0:
            continue
        rate = (u[k + 1] - u[k]) / step
        zeta = np.concatenate([x, u[k], rate])
        starts[k] = zeta
        x = (propagators[round(float(step), 12)] @ zeta)[:n]
    for key, members in groups.items():
        Y = starts[members].T @ starts[members]
        # Van Loan: expm([[-A, Y], [0, A^T]] h) = [[., F12], [0, F22]], int = F22^T F12.
        size = n + 2 * m
        block = np.zeros((2 * size, 2 * size))
        block[:size, :size] = -augmented
        block[:size, size:] = Y
        block[size:, size:] = augmented.T
        E = sla.expm(block * key)
        W += E[size:, size:].T @ E[:size, size:]
    W = 0.5 * (W + W.T)
    C_z = np.hstack([extended.C1, D1, np.zeros((D1.shape[0], m))])
    Z = C_z @ W @ C_z.T
    if with_disturbance:
        C_d = np.zeros((extended.n_d, n + 2 * m))
        C_d[:, n + nw : n + m] = np.eye(extended.n_d)
        c = float(np.trace(C_d @ W @ C_d.T))
    else:
        c = 0.0
    if not performance:
        a = 0.0
    elif extended.measure == "terminal":
        e = extended.C2 @ x
        a = float(e @ e)
    else:
        C_e = np.hstack([extended.C2, D2, np.zeros((D2.shape[0], m))])
        a = float(np.trace(C_e @ W @ C_e.T))
    scale = max(abs(a), c, float(np.abs(Z).max(initial=0.0)), 1e-300)
    return Cut(a / scale, raw.coefficients(0.5 * (Z + Z.T)) / scale, c / scale)


def _tighten(
    search: _GammaSearch, M: np.ndarray, gamma: float, tolerance: float, want_signal: bool
):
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


def _nominal_disturbance(system: UncertainSystem, horizon: float) -> WorstCaseDisturbance:
    """The exact worst input of the nominal system, d = B^T e^{A^T (T - t)} C^T u / gain."""
    gain, direction, _ = terminal_gain(system.A, system.B_d, system.C_e, horizon)
    t, d = adjoint_worst_input(
        system.A, system.B_d, system.C_e, horizon, direction, gain, points=801
    )
    return unit_energy(t, d, gain)


def _status(
    best: _Evaluation,
    converged: bool,
    system: UncertainSystem,
    horizon: float,
    budget: int,
    start_failure: StartFailure | None = None,
    *,
    stalled: bool = False,
    evaluations: int = 0,
):
    blocks = "; ".join(b.describe() for b in system.blocks) or "no uncertainty"
    if math.isfinite(best.upper):
        if converged:
            return Status.BOUNDED, (
                f"worst-case gain <= {best.upper:.6g} over T = {horizon:g} s ({blocks})"
            )
        if stalled:
            return Status.STOPPED_EARLY, (
                f"the multiplier optimizer stalled after {evaluations} evaluations (no more "
                f"progress, convergence test not met); {best.upper:.6g} is a valid bound but may "
                "be loose: start from initial_multipliers= of a nearby case or try another "
                "optimizer="
            )
        return Status.STOPPED_EARLY, (
            f"the multiplier optimizer stopped before its convergence test was met (budget "
            f"{budget} evaluations); {best.upper:.6g} is a valid bound but may be loose: raise "
            "max_evaluations= or try another optimizer="
        )
    if start_failure is StartFailure.R_INDEFINITE or (
        start_failure is None and best.search is Search.R_INDEFINITE
    ):
        return Status.R_NOT_NEGATIVE_DEFINITE, (
            "R cannot be negative definite for any multiplier of these IQCs: the feedthrough "
            "from the uncertainty outputs w back to their inputs v is too large for the "
            f"uncertainty bounds ({blocks}); reduce the bound or the feedthrough D_vw"
        )
    if start_failure is StartFailure.IQC:
        return Status.NOT_ROBUSTLY_STABLE, (
            f"not robustly stable with these IQCs ({blocks}): no multiplier of the class "
            "certifies stability on the horizon (proven by the start search's cuts); reduce "
            "the uncertainty, shorten the horizon, or enrich the IQCs (higher basis_order, "
            "second-order delay cover)"
        )
    if start_failure is StartFailure.BUDGET:
        return Status.NOT_ROBUSTLY_STABLE, (
            f"not robustly stable with the multipliers tried ({blocks}): the start search found "
            "no multiplier that certifies stability (none was ruled out either); enrich the "
            "IQCs (higher basis_order, second-order delay cover) or reduce the uncertainty"
        )
    return Status.NOT_ROBUSTLY_STABLE, (
        f"not robustly stable with these multipliers ({blocks}): no multiplier found for which "
        "the Riccati equation exists on the horizon; reduce the uncertainty, shorten the "
        "horizon, or enrich the IQCs (higher basis_order, second-order delay cover)"
    )
