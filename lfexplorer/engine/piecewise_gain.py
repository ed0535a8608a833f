r"""Guaranteed worst-case gains of piecewise-constant uncertain systems.

For fixed multipliers the bound is a bracket search on "the piecewise RDE exists on [0, T]"
(:func:`piecewise_bound`: bisection, or by default levels placed by the pole that ``P(0)``
has at the bound; either way the bound is a level at which the RDE was solved and exists).
The multipliers are first optimized on a time-invariant *surrogate*: the longest segment's
system over the whole horizon, with the cutting-plane optimizer of
:func:`lfexplorer.worst_case_gain`. Any multiplier of the class gives a valid bound, so the
surrogate's choice is verified, never assumed, on the piecewise system; then the optimizer
runs on the piecewise system itself from there (:mod:`lfexplorer.engine.piecewise_search`: its
cuts come from the piecewise Riccati escapes), which lowers the bound where the surrogate's
choice is not the piecewise optimum and proves the gap that the status reports.
``initial_multipliers`` are used as they are (no optimization, no gap claimed).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from .._validation import real_in_range
from .extended import check_measure as check_extended_measure
from .optimizer import initial_matrices
from .outcomes import Search
from .piecewise import (
    PiecewiseExtended,
    PiecewiseSystem,
    check_horizon,
    nominal_terminal_gain,
    nominal_worst_disturbance,
    solve_piecewise,
)
from .piecewise_search import optimize_piecewise
from .results import Status, WorstCaseGainResult, judged
from .uncertainty import DEFAULT_BASIS_POLE

#: Largest bound / nominal gain ratio searched before declaring "not robustly stable".
GAMMA_RANGE = 1e6
#: Least budget of multiplier evaluations of the optimizer on the piecewise system (1/15 of
#: ``max_evaluations`` when that is larger).
PIECEWISE_EVALUATIONS = 40


@dataclass(frozen=True)
class PiecewiseBound:
    """The bisection's outcome for fixed multipliers.

    Attributes
    ----------
    upper : float
        A level at which the RDE exists on [0, T] (the bound; inf if none was found).
    lower : float
        A level at which it escapes, or a proven floor (``upper / lower - 1`` is the accuracy).
    solves : int
        Piecewise RDE solves used.
    search : Search
        ``R_INDEFINITE``: R is not negative definite on some segment for these multipliers;
        ``UNSTABLE``: the RDE escapes even without the disturbance (these multipliers do not
        certify robust stability).
    """

    upper: float
    lower: float
    solves: int
    search: Search


def check_measure(system: PiecewiseSystem, measure) -> str:
    """``measure`` after checking that the last segment (where e(T) is read) allows it."""
    return check_extended_measure(system.segments[-1], measure, where=" on the last segment")


def piecewise_bound(
    extended: PiecewiseExtended,
    M: np.ndarray,
    *,
    floor: float = 0.0,
    hint: float | None = None,
    tolerance: float = 1e-3,
    balance: bool = False,
    reference: float | None = None,
    search: str = "model",
    spread: float = 0.02,
) -> PiecewiseBound:
    """Smallest level (to a relative ``tolerance``) at which the piecewise RDE exists for M.

    The answer is always a bracket: ``upper`` a level at which the RDE exists, ``lower`` one at
    which it escapes (or a proven floor), ``upper - lower <= tolerance * upper``.

    Parameters
    ----------
    extended : PiecewiseExtended
    M : (n_z, n_z) ndarray
        The multiplier.
    floor : float
        A proven lower bound (e.g. the exact nominal gain): the search starts there, and
        levels up to ``GAMMA_RANGE`` times it are searched (1 if it is 0 and no
        ``reference`` is given).
    hint : float, optional
        The first level tried: best a little above the bound (then no stability check is
        needed and every level tried from above sharpens the model of ``search="model"``).
    tolerance : float
        Relative accuracy in (0, 0.5].
    balance : bool
        Balanced Hamiltonians for Riccati equations too stiff as given (see
        :func:`lfexplorer.engine.riccati.solve_rde`).
    reference : float, optional
        The problem's gain scale: levels up to ``GAMMA_RANGE * reference`` are searched.
    search : {"model", "bisection"}
        How the bracket is narrowed. ``"bisection"``: geometric midpoints. ``"model"``
        (default): the next level comes from the pole that the trace of ``P(0)`` has at the
        bound, fitted to the levels where the RDE exists (see :func:`_pole` and
        :func:`_model_level`): with a hint within a few percent, 4 or 5 solves instead of 12
        to 15 at ``tolerance = 1e-4`` on the paper's formation. Either way every level is
        decided by a Riccati solve, so the answer is the same kind of bracket; the model only
        chooses where to look (at most ``MODEL_STEPS`` of its levels, then bisection).
    spread : float
        The hint's expected relative accuracy (model search): levels sampled above the hint
        are ``spread / 4`` apart, and after an escape at the hint the level
        ``hint * (1 + spread)`` is tried before the stability check. Where the RDE exists at
        the hint, a fitted level below ``hint / (1 + 2 spread)`` is first replaced by that
        level; an escape there shows the fit off, and bisection finishes (measured on the
        chain of eight at its longest delay, where the trace of P(0) has a large slowly
        varying part: 10 solves instead of 15 from a hint 0.2 % above the bound).
    """
    if search not in SEARCHES:
        raise ValueError(f"search must be one of {', '.join(map(repr, SEARCHES))}; got {search!r}")
    solves = 0
    modeled = search == "model"
    samples: list = []  # (level, trace of P(0)) where the RDE exists

    def exists(level):
        nonlocal solves
        solves += 1
        solution = solve_piecewise(extended, M, level, balance=balance)
        if solution is None or not solution.exists:
            return False
        if modeled:
            trace = float(np.trace(solution.P0))
            if math.isfinite(trace):
                samples.append((level, trace))
        return True

    r_floor = extended.gamma_floor(M)
    if math.isnan(r_floor):
        return PiecewiseBound(math.inf, math.nan, solves, Search.R_INDEFINITE)
    lo = max(r_floor, floor)
    scale = max(lo, reference or 0.0) or 1.0  # the gain scale of the search's range
    hi = hint if hint is not None and hint > lo * (1 + tolerance) else 2.0 * scale
    # Where the hint holds, the bound is expected within its spread below it: a fitted level
    # further down is tried no lower than that first (a fit can be far off where the trace of
    # P(0) has a large slowly varying part, e.g. on long chains).
    trusted = hi / (1.0 + 2.0 * spread) if modeled and hi == hint else None
    if not exists(hi):
        trusted = None
        # A hint just below the bound: one level a little higher before the stability check.
        near = modeled and hi * (1 + spread) < GAMMA_RANGE * scale
        if near:
            lo, hi = hi, hi * (1 + spread)
        if not (near and exists(hi)):
            solves += 1
            stable = solve_piecewise(extended, M, math.inf, disturbance=False, balance=balance)
            if stable is None or not stable.exists:
                return PiecewiseBound(math.inf, math.inf, solves, Search.UNSTABLE)
            growth = 1.25
            while True:
                lo = hi
                if hi >= GAMMA_RANGE * scale:
                    return PiecewiseBound(math.inf, lo, solves, Search.UNSTABLE)
                hi = min(GAMMA_RANGE * scale, growth * hi)
                growth = min(growth**2, 16.0)
                if exists(hi):
                    break
    model_steps = 0
    while hi - lo > tolerance * hi:
        trial = None
        if modeled and model_steps < MODEL_STEPS:
            model_steps += 1
            trial = _model_level(lo, hi, samples, tolerance, None if hint is None else spread)
            if trial is not None and trusted is not None and lo < trusted and trial < trusted:
                trial, trusted = trusted, None
                if not exists(trial):
                    # The fit lies below the hint's spread and the bound above it: the fit is
                    # off, bisect from here.
                    lo, model_steps = trial, MODEL_STEPS
                    continue
        if trial is None:
            trial = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
        if exists(trial):
            hi = min(hi, trial)  # levels above hi sample the model only
        elif trial < hi:
            lo = max(lo, trial)
        else:  # an escape above a level where the RDE exists (round-off): bisect from here
            model_steps = MODEL_STEPS
    return PiecewiseBound(hi, lo, solves, Search.BOUNDED)


#: Searches of :func:`piecewise_bound`.
SEARCHES = ("model", "bisection")
#: Levels chosen by the model in one search before bisection takes over (a safeguard: it
#: bounds the cost of a model that does not fit).
MODEL_STEPS = 12
#: The level tried after a fit lies this fraction of the tolerance above the fitted bound.
AIM = 0.25
#: A closing level sits this fraction of the tolerance inside the bracket.
CLOSING = 0.95


def _pole(samples, tolerance: float) -> float | None:
    """The bound c estimated from the lowest levels at which the RDE exists (None if the
    samples do not determine it).

    As the level falls to the bound, P(0) blows up like ``a v v^T / (level - c)`` plus a part
    that varies slowly: its trace t is fitted by ``a / (level - c) + b`` through the three
    lowest samples, or by ``a / (level - c)`` through the two lowest when both lie within
    ``sqrt(tolerance / 20)`` of the c they give (the error of that fit grows like the
    square of the distance; measured on the paper's formation: at most 4e-5, relative, from
    samples 0.1 % and 0.2 % above the bound; the three-sample fit from samples 1-2 % above
    the bound within 4e-5 of it, and within 1e-6 from samples within 0.5 %). The trace, not
    the largest eigenvalue: far from the bound the largest eigenvalue belongs to another
    direction than the one that blows up, which spoils the fit.
    """
    lowest = sorted(samples)[:3]
    if len(lowest) < 2:
        return None
    with np.errstate(all="ignore"):
        if len(lowest) == 3:
            # t (level - c) = a + b (level - c)  <=>  t level = (a - b c) + b level + c t.
            rows = np.array([[1.0, level, trace] for level, trace in lowest])
            values = np.array([trace * level for level, trace in lowest])
            try:
                k, b, c = np.linalg.solve(rows, values)
            except np.linalg.LinAlgError:
                return None
            valid = math.isfinite(c) and c < lowest[0][0] and k + b * c > 0
            return float(c) if valid else None
        (g1, t1), (g2, t2) = lowest
        if not t1 > t2 > 0:
            return None
        c = (t1 * g1 - t2 * g2) / (t1 - t2)
    near = math.isfinite(c) and 0 < c < g1 and g2 - c <= math.sqrt(tolerance / 20.0) * c
    return c if near else None


def _model_level(lo: float, hi: float, samples, tolerance: float, spread: float):
    """The next level of the model search in the bracket ``(lo, hi)`` (None: bisect).

    ``hi`` is the lowest level at which the RDE exists. Until the samples give a fit (see
    :func:`_pole`), the next one is taken *above* the highest, ``spread / 4`` higher (it
    exists for sure: the RDE exists at every level above one where it does), or, without a
    hint (``spread`` None), by bisection; then the level ``AIM * tolerance`` above
    the fitted bound, and a closing level ``CLOSING * tolerance`` inside the bracket: below
    ``hi`` after an existence (an escape there narrows the bracket to the tolerance), above
    ``lo`` after an escape (existence there does).
    """
    closing_high = hi * (1.0 - CLOSING * tolerance)
    closing_low = lo / (1.0 - CLOSING * tolerance)
    if closing_low >= closing_high:
        return None  # a bracket within twice the tolerance: its midpoint closes it
    c = _pole(samples, tolerance)
    if c is None:
        if len(samples) >= 3 or spread is None:
            return None  # no pole fits (or no hint to sample near): bisect
        return max(level for level, _ in samples) * (1.0 + max(0.25 * spread, tolerance))
    target = c * (1.0 + AIM * tolerance)
    if target >= closing_high:
        return closing_high
    if target <= lo:
        # An escape at or above the aim. Right after the aim itself escaped, the bound lies
        # just above it if the fit is nearly right; otherwise the fit's samples were too far
        # above for it: bisect (a level that exists is a nearer sample).
        just_missed = lo < c * (1.0 + (AIM + 0.5 * CLOSING) * tolerance)
        return closing_low if just_missed else None
    return max(target, closing_low)


def piecewise_nominal_gain(system: PiecewiseSystem, measure: str) -> float:
    """Exact gain with every block removed (terminal: Gramian; energy: RDE bisection to a
    relative 1e-10, searched up to 1e12)."""
    if measure == "terminal":
        return nominal_terminal_gain(system)[0]
    nominal = PiecewiseSystem([segment.nominal() for segment in system.segments], system.durations)
    extended = PiecewiseExtended.build(nominal, "energy")
    found = piecewise_bound(extended, np.zeros((0, 0)), hint=1.0, reference=1e6, tolerance=1e-10)
    return found.upper


def piecewise_worst_case_gain(
    system: PiecewiseSystem,
    horizon: float,
    *,
    measure,
    tolerance,
    disturbance,
    initial_multipliers,
    balance,
    surrogate_gain,
    surrogate_options,
):
    """:func:`lfexplorer.worst_case_gain` for a :class:`PiecewiseSystem` (called from there).

    The multipliers come from ``initial_multipliers`` verbatim if given (no optimization),
    otherwise from the surrogate's optimization (see the module docstring) by
    ``surrogate_gain`` (:func:`~lfexplorer.engine.analysis.worst_case_gain`, passed in by
    its caller so that this module does not import the analysis) with ``surrogate_options``.
    """

    begin = time.perf_counter()
    horizon = check_horizon(system, horizon)
    measure = check_measure(system, measure)
    tolerance = real_in_range("tolerance", tolerance, low=0.0, high=0.5, low_open=True)
    # Automatic basis poles are fixed to the default: the surrogate and the piecewise
    # equation must use one IQC class.
    reduced = system.without_trivial_blocks().with_basis_pole(DEFAULT_BASIS_POLE)
    extended = PiecewiseExtended.build(reduced, measure)
    matrices = initial_matrices(extended.iqc, initial_multipliers)
    nominal = piecewise_nominal_gain(reduced, measure)
    surrogate = None
    if matrices is None and reduced.blocks:
        index = reduced.longest_segment()
        surrogate = surrogate_gain(
            reduced.segments[index],
            horizon,
            measure=measure,
            tolerance=tolerance,
            disturbance=False,
            balance=balance,
            **surrogate_options,
        )
        if not surrogate.bounded:
            return _unbounded_surrogate(surrogate, index, begin, nominal)
        matrices = [surrogate.multipliers[label] for label in extended.iqc.labels]
    elif matrices is None:
        matrices = []
    M = extended.iqc.multiplier(matrices)
    hint = None if surrogate is None else max(surrogate.gamma, nominal) * 1.05
    found = piecewise_bound(
        extended, M, floor=nominal, hint=hint, tolerance=tolerance, balance=balance
    )
    optimum = None
    if surrogate is not None and math.isfinite(found.upper):
        matrices, found, optimum = _optimized(
            extended, nominal, matrices, found, tolerance, balance, surrogate_options
        )
    multipliers = _frozen(extended.iqc.labels, matrices)
    how = _how(reduced, surrogate)
    status, message = _status(found, horizon, reduced, how)
    signal = None
    if disturbance and measure == "terminal" and math.isfinite(found.upper):
        signal = nominal_worst_disturbance(reduced)
    result = WorstCaseGainResult(
        gamma=found.upper,
        status=status,
        message=message,
        multipliers=multipliers,
        elapsed=time.perf_counter() - begin,
        worst_case_disturbance=signal,
        nominal_gamma=nominal,
        lower_gamma=found.lower if math.isfinite(found.upper) else math.nan,
        horizon=horizon,
        measure=measure,
        riccati_solves=found.solves
        + (0 if surrogate is None else surrogate.riccati_solves)
        + (0 if optimum is None else optimum.solves),
        evaluations=1
        + (0 if surrogate is None else surrogate.evaluations)
        + (0 if optimum is None else optimum.evaluations),
        states=extended.states,
        start_gammas=() if surrogate is None else surrogate.start_gammas,
        class_lower_bound=math.nan if optimum is None else optimum.class_lower_bound,
        optimality=surrogate_options["optimality"],
        system=system,
    )
    if optimum is None or not math.isfinite(found.upper):
        return result
    judgement = judged(result, reduced)
    return dataclasses.replace(judgement, message=f"{judgement.message}, with {how}")


def _unbounded_surrogate(surrogate, index: int, begin: float, nominal: float):
    """The result where the surrogate (segment ``index`` over the whole horizon) has no bound:
    the surrogate's, its message saying so, timed from ``begin`` (``time.perf_counter``), with
    the piecewise system's ``nominal`` gain."""
    return dataclasses.replace(
        surrogate,
        message=(
            f"{surrogate.message} (on the time-invariant surrogate, segment {index} "
            "over the whole horizon, that chooses the multipliers)"
        ),
        elapsed=time.perf_counter() - begin,
        nominal_gamma=nominal,
    )


def _optimized(extended, nominal, matrices, found, tolerance, balance, surrogate_options):
    """``(matrices, found, optimum)`` after the optimizer on the piecewise system itself,
    started from the surrogate's ``matrices`` whose bound ``found`` (a :class:`PiecewiseBound`)
    the piecewise equation verified: it lowers the bound where it can and proves its gap.
    ``matrices`` and ``found`` are the optimum's where its bound is lower, else as given."""
    optimum = optimize_piecewise(
        extended,
        nominal,
        matrices,
        bound=found.upper,
        tolerance=tolerance,
        optimality=surrogate_options["optimality"],
        max_evaluations=max(PIECEWISE_EVALUATIONS, surrogate_options["max_evaluations"] // 15),
        balance=balance,
    )
    if optimum.gamma < found.upper:
        matrices = optimum.matrices
        M = extended.iqc.multiplier(matrices)
        found = piecewise_bound(extended, M, floor=nominal, hint=optimum.gamma, tolerance=tolerance)
        found = dataclasses.replace(found, upper=min(found.upper, optimum.gamma))
    return matrices, found, optimum


def _frozen(labels, matrices) -> dict:
    """Each IQC's multiplier matrix by label, as a read-only float array."""
    multipliers = {}
    for label, X in zip(labels, matrices, strict=True):
        X = np.array(X, dtype=float)
        X.setflags(write=False)
        multipliers[label] = X
    return multipliers


def _how(reduced: PiecewiseSystem, surrogate) -> str:
    """Where the multipliers come from, in words (``surrogate`` None: they were given)."""
    return (
        "the multipliers given (used as they are: no optimization, no optimality gap claimed)"
        if surrogate is None
        else f"multipliers optimized on segment {reduced.longest_segment()} as a time-invariant "
        f"surrogate (its bound {surrogate.gamma:.6g}), then on the piecewise system"
    )


def _status(found: PiecewiseBound, horizon: float, reduced: PiecewiseSystem, how: str):
    """``(status, message)`` of the bound ``found`` over ``horizon`` [s], the multipliers'
    origin ``how`` (:func:`_how`) in the message."""
    if math.isfinite(found.upper):
        status = Status.BOUNDED
        message = (
            f"worst-case gain <= {found.upper:.6g} over T = {horizon:g} s "
            f"({reduced.describe()}), with {how}"
        )
    elif found.search is Search.R_INDEFINITE:
        status = Status.R_NOT_NEGATIVE_DEFINITE
        message = f"R is not negative definite on some segment with {how}"
    else:
        status = Status.NOT_ROBUSTLY_STABLE
        message = (
            f"not robustly stable with {how}: the piecewise Riccati equation escapes; pass "
            "initial_multipliers= that certify the piecewise system, or enrich the IQCs"
        )
    return status, message
