"""A start for a long chain: the shorter chains analysed rung by rung, each certificate the
start of the next.

A chain of N vehicles (or the path from the leader to the observed follower of any tree)
has one rotor uncertainty per vehicle. The generic start search of
:func:`lfexplorer.worst_case_gain` finds no robustly stabilizing multiplier for it from six
vehicles on (measured on the default scenario), and the cascade start of
:mod:`lfexplorer.formation.cascade` finds one only badly scaled (factors 0.03 per follower).
The optimized multipliers of a chain are, however, of one size along it (measured: chains of
2 to 8 at the default scenario, every block's matrix within a factor 10 of the others), and
those of the chain of k - 1 vehicles with the last vehicle's matrices copied to the new one
certify the chain of k. So the ladder analyses the undelayed chains of 2, 3, ..., N - 1
vehicles with a small budget each (:data:`RUNG_EVALUATIONS` multiplier evaluations), every
rung started from the one before, and gives the chain of N that start.

The new vehicle's matrices are those of the last one times the first ratio of
:data:`NEW_VEHICLE_RATIOS` that certifies robust stability: a small enough ratio always does
when the shorter chain is certified and the new vehicle alone is (its dissipation then
dominates the coupling from the vehicle it follows, as in the cascade start).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

from ..engine import WorstCaseGainResult, robustly_stable, worst_case_gain
from .shift import shifted_formation

#: Multiplier evaluations of each rung's optimizer (a rung only has to start the next).
RUNG_EVALUATIONS = 10
#: Scales of the new vehicle's multipliers (relative to the last vehicle's), tried in turn.
NEW_VEHICLE_RATIOS = (1.0, 0.3, 0.1, 0.03, 0.01)
#: Chains from this many vehicles on are started from the ladder; shorter ones (three or more)
#: only where the default start search certifies nothing (it does on the default chains of 3
#: to 5, and the ladder changed their bounds by less than 0.1 %, measured).
LADDER_VEHICLES = 6


@dataclass(frozen=True, eq=False)
class LadderStart:
    """Start multipliers for a chain from its shorter chains, or why there are none.

    Attributes
    ----------
    multipliers : dict of str to ndarray or None
        Labelled like the chain's undelayed :attr:`WorstCaseGainResult.multipliers`.
    rungs : tuple of WorstCaseGainResult
        The undelayed chains of 2 .. N - 1 vehicles, in order (each rung's bound is a valid
        bound of that chain without delays).
    ratio : float
        The new vehicle's ratio that certified the chain (nan without a start).
    riccati_solves : int
    elapsed : float
        Wall time [s].
    message : str
    remedies : tuple of Remedy
        The ones ``message`` names (from a rung's analysis).
    """

    multipliers: dict | None
    rungs: tuple
    ratio: float
    riccati_solves: int
    elapsed: float
    message: str
    remedies: tuple = ()


def rung(scenario, vehicles: int):
    """The chain of the first ``vehicles`` vehicles of ``scenario`` (a chain, e.g.
    :meth:`~lfexplorer.Scenario.reduced`), observed at its last follower."""
    geometry = None if scenario.geometry is None else scenario.geometry[: vehicles - 1]
    return dataclasses.replace(scenario, vehicles=vehicles, observed=None, geometry=geometry)


def extended_multipliers(multipliers: dict, vehicles: int, ratio: float) -> dict:
    """A chain's multipliers (blocks 0 .. vehicles - 1) with those of its last vehicle, times
    ``ratio``, added for a new vehicle ``vehicles``."""
    last, new = f"block[{vehicles - 1}].", f"block[{vehicles}]."
    out = dict(multipliers)
    for label, X in multipliers.items():
        if label.startswith(last):
            out[new + label[len(last) :]] = ratio * X
    return out


def ladder_start(scenario, *, evaluations: int = RUNG_EVALUATIONS, progress=None) -> LadderStart:
    """Start multipliers for the undelayed chain ``scenario`` from its shorter chains.

    Parameters
    ----------
    scenario : Scenario
        A chain observed at its last follower (``Scenario.reduced()`` of any formation), of
        three or more vehicles, with the time-shift delay model.
    evaluations : int
        Multiplier evaluations of each rung's optimizer.
    progress : callable, optional
        ``progress(vehicles, result)`` after each rung.
    """
    if scenario.vehicles < 3:
        raise ValueError(f"scenario must have three or more vehicles; got {scenario.vehicles}")
    begin = time.perf_counter()
    rungs, solves = [], 0

    def outcome(start, ratio, message, remedies=()) -> LadderStart:
        elapsed = time.perf_counter() - begin
        return LadderStart(start, tuple(rungs), ratio, solves, elapsed, message, remedies)

    multipliers = None
    for vehicles in range(2, scenario.vehicles):
        system = shifted_formation(rung(scenario, vehicles)).system
        options = dict(measure="terminal", max_evaluations=evaluations, starts=1)
        if multipliers is not None:
            start, _, spent = _certified_extension(system, scenario.horizon, multipliers)
            solves += spent
            if start is None:
                return outcome(None, math.nan, _no_ratio(vehicles))
            options["initial_multipliers"] = start
        result: WorstCaseGainResult = worst_case_gain(system, scenario.horizon, **options)
        solves += result.riccati_solves
        rungs.append(result)
        if progress is not None:
            progress(vehicles, result)
        if not math.isfinite(result.gamma):
            return outcome(
                None,
                math.nan,
                f"no ladder start: the chain of {vehicles} is not certified ({result.message})",
                result.remedies,
            )
        multipliers = result.multipliers
    system = shifted_formation(rung(scenario, scenario.vehicles)).system
    start, ratio, spent = _certified_extension(system, scenario.horizon, multipliers)
    solves += spent
    if start is None:
        return outcome(None, math.nan, _no_ratio(scenario.vehicles))
    return outcome(
        start,
        ratio,
        f"started from the chains of 2 to {scenario.vehicles - 1} vehicles analysed in turn "
        f"({solves} Riccati solves, {time.perf_counter() - begin:.1f} s; the new vehicle's "
        f"multipliers those of the last times {ratio:g})",
    )


def _no_ratio(vehicles: int) -> str:
    return (
        f"no ladder start: no ratio in {_ratios()} of the new vehicle's multipliers certifies "
        f"the chain of {vehicles} from that of {vehicles - 1}"
    )


def next_start(multipliers: dict, scenario) -> dict | None:
    """Start multipliers for the chain ``scenario`` from those of the chain one vehicle
    shorter (its undelayed analysis's), the new vehicle's scaled by the first ratio of
    :data:`NEW_VEHICLE_RATIOS` that certifies robust stability; None if none does."""
    system = shifted_formation(rung(scenario, scenario.vehicles)).system
    start, _, _ = _certified_extension(system, scenario.horizon, multipliers)
    return start


def _certified_extension(system, horizon, multipliers):
    vehicles = 1 + max(int(label[len("block[") :].split("]")[0]) for label in multipliers)
    for solves, ratio in enumerate(NEW_VEHICLE_RATIOS, start=1):
        start = extended_multipliers(multipliers, vehicles, ratio)
        if robustly_stable(system, horizon, start):
            return start, ratio, solves
    return None, math.nan, len(NEW_VEHICLE_RATIOS)


def _ratios() -> str:
    return ", ".join(f"{r:g}" for r in NEW_VEHICLE_RATIOS)
