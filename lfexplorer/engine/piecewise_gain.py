r"""Guaranteed worst-case gains of piecewise-constant uncertain systems.

For fixed multipliers the bound is a bisection on "the piecewise RDE exists on [0, T]"
(:func:`piecewise_bound`). The multipliers themselves are optimized on a time-invariant
*surrogate*: the longest segment's system over the whole horizon, with the cutting-plane
optimizer of :func:`lfexplorer.worst_case_gain`. Any multiplier of the class gives a valid
bound, so the surrogate's choice is verified, never assumed, on the piecewise system; where a
segment differs from the surrogate only near the end of the horizon (vehicles that stop, the
time-shift analysis of :mod:`lfexplorer.formation`), the surrogate's multipliers are close to
the piecewise optimum (measured on the paper's formation: within 0.7 % of the worst member).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from .._validation import real_in_range
from ..extended import check_measure as check_extended_measure
from ..uncertainty import DEFAULT_BASIS_POLE
from .piecewise import (
    PiecewiseExtended,
    PiecewiseSystem,
    check_horizon,
    nominal_terminal_gain,
    nominal_worst_disturbance,
    solve_piecewise,
)

#: Largest bound / nominal gain ratio searched before declaring "not robustly stable".
GAMMA_RANGE = 1e6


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
    reason : {"ok", "R", "unstable"}
        ``"R"``: R is not negative definite on some segment for these multipliers;
        ``"unstable"``: the RDE escapes even without the disturbance (these multipliers do not
        certify robust stability).
    """

    upper: float
    lower: float
    solves: int
    reason: str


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
) -> PiecewiseBound:
    """Smallest level (to a relative ``tolerance``) at which the piecewise RDE exists for M.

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
        A first guess of the upper end.
    tolerance : float
        Relative accuracy in (0, 0.5].
    balance : bool
        Balanced Hamiltonians for Riccati equations too stiff as given (see
        :func:`lfexplorer.riccati.solve_rde`).
    reference : float, optional
        The problem's gain scale: levels up to ``GAMMA_RANGE * reference`` are searched.
    """
    solves = 0

    def exists(level):
        nonlocal solves
        solves += 1
        solution = solve_piecewise(extended, M, level, balance=balance)
        return solution is not None and solution.exists

    r_floor = extended.gamma_floor(M)
    if math.isnan(r_floor):
        return PiecewiseBound(math.inf, math.nan, solves, "R")
    lo = max(r_floor, floor)
    scale = max(lo, reference or 0.0) or 1.0  # the gain scale of the search's range
    hi = hint if hint is not None and hint > lo * (1 + tolerance) else 2.0 * scale
    if not exists(hi):
        solves += 1
        stable = solve_piecewise(extended, M, math.inf, disturbance=False, balance=balance)
        if stable is None or not stable.exists:
            return PiecewiseBound(math.inf, math.inf, solves, "unstable")
        growth = 1.25
        while True:
            lo = hi
            if hi >= GAMMA_RANGE * scale:
                return PiecewiseBound(math.inf, lo, solves, "unstable")
            hi = min(GAMMA_RANGE * scale, growth * hi)
            growth = min(growth**2, 16.0)
            if exists(hi):
                break
    while hi - lo > tolerance * hi:
        trial = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
        if exists(trial):
            hi = trial
        else:
            lo = trial
    return PiecewiseBound(hi, lo, solves, "ok")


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
    surrogate_options,
):
    """:func:`lfexplorer.worst_case_gain` for a :class:`PiecewiseSystem` (called from there).

    The multipliers come from ``initial_multipliers`` verbatim if given (no optimization),
    otherwise from the surrogate's optimization (see the module docstring).
    """
    from ..analysis import (  # the time-invariant engine (imported here: it imports this)
        Status,
        WorstCaseGainResult,
        _initial_matrices,
        worst_case_gain,
    )

    begin = time.perf_counter()
    horizon = check_horizon(system, horizon)
    measure = check_measure(system, measure)
    tolerance = real_in_range("tolerance", tolerance, low=0.0, high=0.5, low_open=True)
    # Automatic basis poles are fixed to the default: the surrogate and the piecewise
    # equation must use one IQC class.
    reduced = system.without_trivial_blocks().with_basis_pole(DEFAULT_BASIS_POLE)
    extended = PiecewiseExtended.build(reduced, measure)
    matrices = _initial_matrices(extended.iqc, initial_multipliers)
    nominal = piecewise_nominal_gain(reduced, measure)
    surrogate = None
    if matrices is None and reduced.blocks:
        index = reduced.longest_segment()
        surrogate = worst_case_gain(
            reduced.segments[index],
            horizon,
            measure=measure,
            tolerance=tolerance,
            disturbance=False,
            balance=balance,
            **surrogate_options,
        )
        if not surrogate.bounded:
            return dataclasses.replace(
                surrogate,
                message=(
                    f"{surrogate.message} (on the time-invariant surrogate, segment {index} "
                    "over the whole horizon, that chooses the multipliers)"
                ),
                elapsed=time.perf_counter() - begin,
                nominal_gamma=nominal,
            )
        matrices = [surrogate.multipliers[label] for label in extended.iqc.labels]
    elif matrices is None:
        matrices = []
    M = extended.iqc.multiplier(matrices)
    hint = None if surrogate is None else max(surrogate.gamma, nominal) * 1.05
    found = piecewise_bound(
        extended, M, floor=nominal, hint=hint, tolerance=tolerance, balance=balance
    )
    multipliers = {}
    for label, X in zip(extended.iqc.labels, matrices, strict=True):
        X = np.array(X, dtype=float)
        X.setflags(write=False)
        multipliers[label] = X
    how = (
        "the multipliers given"
        if surrogate is None
        else f"multipliers optimized on segment {reduced.longest_segment()} as a time-invariant "
        f"surrogate (its bound {surrogate.gamma:.6g})"
    )
    if math.isfinite(found.upper):
        status = Status.BOUNDED if surrogate is None else surrogate.status
        message = (
            f"worst-case gain <= {found.upper:.6g} over T = {horizon:g} s "
            f"({reduced.describe()}), with {how}"
        )
    elif found.reason == "R":
        status = Status.R_NOT_NEGATIVE_DEFINITE
        message = f"R is not negative definite on some segment with {how}"
    else:
        status = Status.NOT_ROBUSTLY_STABLE
        message = (
            f"not robustly stable with {how}: the piecewise Riccati equation escapes; pass "
            "initial_multipliers= that certify the piecewise system, or enrich the IQCs"
        )
    signal = None
    if disturbance and measure == "terminal" and math.isfinite(found.upper):
        signal = nominal_worst_disturbance(reduced)
    return WorstCaseGainResult(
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
        riccati_solves=found.solves + (0 if surrogate is None else surrogate.riccati_solves),
        evaluations=1 + (0 if surrogate is None else surrogate.evaluations),
        states=extended.states,
        start_gammas=() if surrogate is None else surrogate.start_gammas,
        system=system,
    )
