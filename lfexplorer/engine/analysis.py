r"""Guaranteed finite-horizon worst-case gains of uncertain LTI systems.

:func:`worst_case_gain` bounds, over every uncertainty in the blocks and every disturbance
with ``||d||_2 <= 1`` on [0, T],

* ``measure="terminal"``: ``||e(T)||`` (the L2-to-Euclidean gain), or
* ``measure="energy"``: ``||e||_2`` on [0, T] (the finite-horizon induced L2 gain).

Inner loop (:mod:`.gamma_search`): for fixed multipliers M, a bisection on gamma over "the
RDE has no escape on [0, T]" (:mod:`.riccati`). Outer loop (:mod:`.optimizer`): the multiplier
parameters, by cuts from every escape; its proven lower bound gives the optimality gap. The
starts run on worker processes (:mod:`.starts`); the result type is in :mod:`.results`. This
module checks the arguments before any process starts, runs the starts and says what the
result means (:func:`_status`).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import sys
import time
from concurrent.futures import BrokenExecutor

import numpy as np
from threadpoolctl import threadpool_limits

from .._validation import choice, integer_in_range, real_in_range
from ._parameters import Coordinates
from .extended import ExtendedSystem, check_measure
from .gamma_search import Evaluation, GammaSearch, tighten
from .gramian import adjoint_worst_input, terminal_gain
from .optimizer import OPTIMIZERS, MultiplierOptimizer, initial_matrices
from .outcomes import Search, StartFailure
from .piecewise import PiecewiseSystem, check_horizon
from .piecewise_gain import check_measure as check_piecewise_measure
from .piecewise_gain import piecewise_nominal_gain, piecewise_worst_case_gain
from .remedies import Remedy, advice
from .results import Status, WorstCaseGainResult, judged
from .starts import (
    best_start,
    resolved_basis,
    submit,
    worker_processes,
)
from .system import UncertainSystem
from .worstcase import WorstCaseDisturbance, unit_energy

#: Grid points per Hamiltonian step of the signals behind cuts, one entry per optimizer start
#: (a cut stays valid at any resolution because its signal is re-simulated exactly). Starts
#: differ only in this; the runs then take different paths and the best verified bound wins.
CUT_SUBSTEPS = (4, 2, 3, 6)


#: Largest number of optimizer starts (one per cut resolution above).
MAX_STARTS = len(CUT_SUBSTEPS)


#: Default largest proven optimality gap ``1 - class_lower_bound / gamma`` of status BOUNDED.
OPTIMALITY = 0.01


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
    search = GammaSearch(
        ExtendedSystem.build(system.nominal(), measure), horizon, 0.0, reference=upper
    )
    return search.gamma_star(np.zeros((0, 0)), upper * (1 + 1e-9), tolerance=1e-10).upper


#: The nominal loop counts as unstable where an eigenvalue's real part exceeds this [1/s]:
#: far above the round-off of the formation's integrators (measured up to 6e-8: a Jordan
#: block at 0 spreads its computed eigenvalues like a root of the machine precision), far
#: below the unstable gains within the sliders' ranges (0.046 1/s and up, measured).
UNSTABLE_RATE = 1e-4


def nominal_growth_rate(system: UncertainSystem) -> tuple[float, complex]:
    """The nominal loop's (every block removed) largest eigenvalue real part [1/s] and that
    eigenvalue. Above :data:`UNSTABLE_RATE` the nominal loop is unstable: the nominal system is
    a member of every uncertainty set, so no multiplier certifies robust stability."""
    system = _check_system(system)
    if system.A.size == 0:
        return -math.inf, complex(-math.inf)
    eigenvalues = np.linalg.eigvals(system.A)
    fastest = complex(eigenvalues[np.argmax(eigenvalues.real)])
    return fastest.real, fastest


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
    matrices = initial_matrices(extended.iqc, multipliers, name="multipliers")
    search = GammaSearch(extended, horizon, 0.0, balance=True)
    M = extended.iqc.multiplier(matrices)
    with threadpool_limits(limits=1, user_api="blas"):
        return search.solve(M, math.inf, disturbance=False, performance=False).exists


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
        surrogate and then on the piecewise Riccati equation itself (which proves the gap), or
        with ``initial_multipliers`` as given (no gap claimed)
        (:mod:`lfexplorer.engine.piecewise_gain`); its worst-case disturbance is the nominal
        system's exact one.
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
            surrogate_gain=worst_case_gain,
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
    system, horizon, options = _checked(system, horizon, options)
    workers = worker_processes(starts, n_jobs)
    begin = time.perf_counter()
    if workers == 1:
        results = [_one_start(system, horizon, options, k) for k in range(starts)]
    else:
        others = [
            submit(workers - 1, _one_start, system, horizon, options, k) for k in range(1, starts)
        ]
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
    found = best_start(results, time.perf_counter() - begin, system)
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


#: Defaults of the options of :func:`worst_case_gain` the interfaces pass on and quote.
ANALYSIS_DEFAULTS = {
    name: inspect.signature(worst_case_gain).parameters[name].default
    for name in ("max_evaluations", "optimality", "optimizer")
}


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
        jobs.append(_checked(system, horizon, {**defaults, **options}))
    workers = worker_processes(len(jobs), n_jobs)
    begin = time.perf_counter()
    if workers == 1:
        results = [_one_start(system, horizon, options, 0) for system, horizon, options in jobs]
    else:
        others = [submit(workers - 1, _one_start, *job, 0) for job in jobs[1:]]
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


def _one_start(system, horizon, options, index: int) -> WorstCaseGainResult:
    resolved = resolved_basis(system, index)
    # Starts in another IQC class need no other cut resolution to take another path.
    other_class = index > 0 and resolved.blocks != resolved_basis(system, 0).blocks
    substeps = CUT_SUBSTEPS[0] if other_class else CUT_SUBSTEPS[index]
    # Small dense matrices: one BLAS thread is several times faster than two here.
    with threadpool_limits(limits=1, user_api="blas"):
        return _worst_case_gain(resolved, horizon, cut_substeps=substeps, **options)


def _checked(system, horizon, options: dict) -> tuple:
    """``(system, horizon, options)`` of :func:`_worst_case_gain`, checked once, before any
    process starts (a StateSpace becomes an UncertainSystem, the numbers plain numbers)."""
    system = _check_system(system)
    choice("optimizer", options["optimizer"], OPTIMIZERS)
    choice("riccati", options["riccati"], ("hamiltonian", "ode"))
    checked = {
        "measure": _check_measure(system, options["measure"]),
        "tolerance": real_in_range(
            "tolerance", options["tolerance"], low=0.0, high=0.5, low_open=True
        ),
        "max_evaluations": integer_in_range("max_evaluations", options["max_evaluations"], low=0),
    }
    return system, _check_horizon(horizon), {**options, **checked}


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
    """One optimizer start; the arguments were checked by :func:`_checked`."""
    start = time.perf_counter()

    reduced = system.without_trivial_blocks()
    extended = ExtendedSystem.build(reduced, measure)
    if measure == "terminal":
        nominal = terminal_gain(system.A, system.B_d, system.C_e, horizon)[0]
    else:
        nominal = nominal_gain(system, horizon, measure=measure)
    search = GammaSearch(extended, horizon, nominal, riccati=riccati, balance=bool(balance))
    coordinates = Coordinates(extended.iqc.sizes)
    outer = MultiplierOptimizer(
        search, coordinates, tolerance, cut_substeps=cut_substeps, optimality=optimality
    )
    start_matrices = initial_matrices(extended.iqc, initial_multipliers)
    warm = start_matrices is not None
    if not warm:
        start_matrices = initial_matrices(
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
        gamma, lower, signal = tighten(search, M, gamma, tolerance, disturbance)
        best = Evaluation(gamma, lower, best.search)
        if disturbance and not reduced.blocks and measure == "terminal":
            signal = _nominal_disturbance(reduced, horizon)
    status, message, remedies = _status(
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
        remedies=remedies,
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
    return judged(result, reduced, stalled=outer.stalled)


def _nominal_disturbance(system: UncertainSystem, horizon: float) -> WorstCaseDisturbance:
    """The exact worst input of the nominal system, d = B^T e^{A^T (T - t)} C^T u / gain."""
    gain, direction, _ = terminal_gain(system.A, system.B_d, system.C_e, horizon)
    t, d = adjoint_worst_input(
        system.A, system.B_d, system.C_e, horizon, direction, gain, points=801
    )
    return unit_energy(t, d, gain)


def _status(
    best: Evaluation,
    converged: bool,
    system: UncertainSystem,
    horizon: float,
    budget: int,
    start_failure: StartFailure | None = None,
    *,
    stalled: bool = False,
    evaluations: int = 0,
):
    """The status, its message and the remedies the message names."""
    blocks = "; ".join(b.describe() for b in system.blocks) or "no uncertainty"
    if math.isfinite(best.upper):
        if converged:
            return (
                Status.BOUNDED,
                f"worst-case gain <= {best.upper:.6g} over T = {horizon:g} s ({blocks})",
                (),
            )
        if stalled:
            remedies = (Remedy.NEARBY_MULTIPLIERS, Remedy.OTHER_OPTIMIZER)
            return (
                Status.STOPPED_EARLY,
                f"the multiplier optimizer stalled after {evaluations} evaluations (no more "
                f"progress, convergence test not met); {best.upper:.6g} is a valid bound but may "
                f"be loose: {advice(*remedies)}",
                remedies,
            )
        remedies = (Remedy.MORE_EVALUATIONS, Remedy.OTHER_OPTIMIZER)
        return (
            Status.STOPPED_EARLY,
            f"the multiplier optimizer stopped before its convergence test was met (budget "
            f"{budget} evaluations); {best.upper:.6g} is a valid bound but may be loose: "
            f"{advice(*remedies)}",
            remedies,
        )
    if start_failure is StartFailure.R_INDEFINITE or (
        start_failure is None and best.search is Search.R_INDEFINITE
    ):
        return (
            Status.R_NOT_NEGATIVE_DEFINITE,
            "R cannot be negative definite for any multiplier of these IQCs: the feedthrough "
            "from the uncertainty outputs w back to their inputs v is too large for the "
            f"uncertainty bounds ({blocks}); reduce the bound or the feedthrough D_vw",
            (),
        )
    if start_failure is StartFailure.IQC:
        remedies = (Remedy.LESS_UNCERTAINTY, Remedy.SHORTER_HORIZON, Remedy.RICHER_IQCS)
        return (
            Status.NOT_ROBUSTLY_STABLE,
            f"not robustly stable with these IQCs ({blocks}): no multiplier of the class "
            f"certifies stability on the horizon (proven by the start search's cuts); "
            f"{advice(*remedies)}",
            remedies,
        )
    if start_failure is StartFailure.BUDGET:
        remedies = (Remedy.RICHER_IQCS, Remedy.LESS_UNCERTAINTY)
        return (
            Status.NOT_ROBUSTLY_STABLE,
            f"not robustly stable with the multipliers tried ({blocks}): the start search found "
            f"no multiplier that certifies stability (none was ruled out either); "
            f"{advice(*remedies)}",
            remedies,
        )
    remedies = (Remedy.LESS_UNCERTAINTY, Remedy.SHORTER_HORIZON, Remedy.RICHER_IQCS)
    return (
        Status.NOT_ROBUSTLY_STABLE,
        f"not robustly stable with these multipliers ({blocks}): no multiplier found for which "
        f"the Riccati equation exists on the horizon; {advice(*remedies)}",
        remedies,
    )
