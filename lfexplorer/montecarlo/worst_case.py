r"""The worst case made visible: the member, the delays and the gust that come closest to the bound.

:func:`worst_case` starts the member search (:func:`lfexplorer.search_members`) from the
members built from the analysis's own extremal signal (:func:`lfexplorer.extremal_members`: the
worst delay cell's delay and the unitary fit of the worst-case uncertainty), takes the member
whose nonlinear run with its own worst gust goes farthest, and replays it
(:func:`lfexplorer.montecarlo.replay.replay`) with every vehicle's trajectory. Every number is a
lower bound: a real member of the set, driven by a unit-energy gust.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from ..formation.scenario import Scenario, analyze
from .extremal_member import search_starts
from .member_search import Member, MemberSearch, member_samples, search_members
from .replay import Replay, replay
from .study import BoundCheck


class WorstCaseStatus(StrEnum):
    """How :func:`worst_case` ended (a ``str``)."""

    FOUND = "found"  #: a worst member replayed against a certified bound
    NO_BOUND = "no bound"  #: the analysis certified no bound: the member is shown without one


@dataclass(frozen=True, eq=False)
class WorstCase:
    """Outcome of :func:`worst_case`.

    Attributes
    ----------
    scenario : Scenario
    analysis : FormationAnalysis
        The guaranteed bound and the extremal signal the search started from.
    search : MemberSearch
        The member search (its kept members, their linearized and nonlinear deviations).
    member : Member
        The member replayed: the one whose nonlinear deviation at T is the largest found.
    replay : Replay
        Its nonlinear run with its own worst gust, every vehicle over time.
    linear : float
        ``||delta_E(T)||`` of the linearized loop for that member and gust [m].
    check : BoundCheck
        The replay against the bound (a nonlinear excess is named as such).
    status : WorstCaseStatus
    message : str
    elapsed : float
        Wall time [s], the analysis included when it was computed here.
    """

    scenario: Scenario = field(repr=False)
    analysis: object = field(repr=False)
    search: MemberSearch = field(repr=False)
    member: Member = field(repr=False)
    replay: Replay = field(repr=False)
    linear: float
    check: BoundCheck
    status: WorstCaseStatus
    message: str
    elapsed: float

    @property
    def bound(self) -> float:
        """The guaranteed bound [m] (inf if none)."""
        return float(self.analysis.gamma)

    @property
    def nonlinear(self) -> float:
        """``||delta_E(T)||`` of the replayed nonlinear run [m]."""
        return self.replay.final

    @property
    def of_bound(self) -> float:
        """``nonlinear / bound`` (nan without a bound)."""
        return self.nonlinear / self.bound if math.isfinite(self.bound) else math.nan

    def rows(self) -> dict:
        """The figures as plain numbers (for JSON)."""
        return {
            "status": str(self.status),
            "message": self.message,
            "bound_m": self.bound if math.isfinite(self.bound) else None,
            "nonlinear_m": self.nonlinear,
            "linear_m": self.linear,
            "of_bound": self.of_bound if math.isfinite(self.of_bound) else None,
            "check": str(self.check.status),
            "delays_s": self.member.delays.tolist(),
            "members_scored": self.search.evaluations,
            "elapsed_s": self.elapsed,
        }


def worst_case(
    scenario: Scenario,
    *,
    analysis=None,
    seed: int = 0,
    candidates: int = 500,
    generations: int = 6,
    keep: int = 8,
) -> WorstCase:
    """Find the worst member of ``scenario``'s set and replay it on the nonlinear vehicles.

    Parameters
    ----------
    scenario : Scenario
    analysis : FormationAnalysis, optional
        The scenario's analysis (default: :func:`lfexplorer.analyze` of it, computed here).
    seed : int
        The search's randomness (the result is reproducible).
    candidates, generations, keep : int
        The member search's budget (see :func:`lfexplorer.search_members`); the ``keep`` best
        members on the linearized loop are simulated and the farthest one replayed.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    begin = time.perf_counter()
    analysis = analyze(scenario) if analysis is None else analysis
    starts = search_starts(analysis, scenario, seed=seed)
    search = search_members(
        scenario,
        candidates=candidates,
        generations=generations,
        keep=keep,
        seed=seed,
        starts=starts,
    )
    best = int(np.nanargmax(search.nonlinear))
    member = search.members[best]
    bound = float(analysis.gamma)
    _, deltas = member_samples([member], scenario)
    shown = replay(
        scenario,
        search.forces[best],
        delays=member.delays,
        deltas=deltas,
        step=search.step,
        label="the worst member found",
        gust_kind="member worst case",
        bound=bound,
        linear=float(search.gains[best]),
    )
    check = BoundCheck.of(bound, shown.final, float(search.gains[best]))
    elapsed = time.perf_counter() - begin
    started = (
        f"started from {len(starts)} members built from the bound's extremal signal"
        if starts
        else "from random members only (no extremal signal to start from)"
    )
    if math.isfinite(bound):
        status = WorstCaseStatus.FOUND
        message = (
            f"{shown.summary()}; {check.message}; {search.evaluations} members scored, "
            f"{started}, in {elapsed:.1f} s"
        )
    else:
        status = WorstCaseStatus.NO_BOUND
        message = (
            f"{shown.summary()}; the analysis certified no bound ({analysis.message}); "
            f"{search.evaluations} members scored, {started}, in {elapsed:.1f} s"
        )
    return WorstCase(
        scenario=scenario,
        analysis=analysis,
        search=search,
        member=member,
        replay=shown,
        linear=float(search.gains[best]),
        check=check,
        status=status,
        message=message,
        elapsed=elapsed,
    )
