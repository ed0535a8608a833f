r"""The worst case made visible: the member, the delays and the gust that come closest to the bound.

:func:`worst_case` starts the member search (:func:`lfexplorer.search_members`) from the
members built from the analysis's own extremal signal (:func:`lfexplorer.extremal_members`: the
worst delay cell's delay and the unitary fit of the worst-case uncertainty), takes the member
whose nonlinear run goes farthest — with its own worst gust, or with the analysis's
worst-case gust — and replays it
(:func:`lfexplorer.montecarlo.replay.replay`) with every vehicle's trajectory. Every number is a
lower bound: a real member of the set, driven by a unit-energy gust.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from .._validation import ArgumentError
from ..formation import Scenario, analyze, simulate_batch
from .extremal_member import search_starts
from .member_search import Member, MemberSearch, member_samples, search_members
from .replay import Replay, replay
from .results import GUST_KINDS, BoundCheck
from .study import iqc_forces, mirrored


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
        The member replayed: the one whose nonlinear deviation at T is the largest found
        (with its own worst gust or the analysis's, ``replay.gust_kind`` says which).
    replay : Replay
        Its nonlinear run with its own worst gust, every vehicle over time.
    linear : float
        The member's worst case on the linearized loop [m]: ``||delta_E(T)||`` for its own
        worst-case gust (the largest any unit gust gives it, whichever gust is replayed).
    starts : int
        How many members built from the bound's extremal signal started the search.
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
    starts: int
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
    if getattr(analysis, "scenario", None) != scenario:
        raise ArgumentError(
            "analysis",
            "analysis must be lfexplorer.analyze of this scenario (its bound and extremal "
            f"signal); got one of {getattr(analysis, 'scenario', analysis)!r}",
        )
    starts = search_starts(analysis, scenario, seed=seed)
    search = search_members(
        scenario,
        candidates=candidates,
        generations=generations,
        keep=keep,
        seed=seed,
        starts=starts,
    )
    kind, best, forces, deltas = _farthest(scenario, analysis, search)
    member = search.members[best]
    bound = float(analysis.gamma)
    # The member's own worst gust is the largest any unit gust (held over the step) gives on
    # the linearized loop: the linearized figure for both gusts.
    linear = float(search.gains[best])
    gust = GUST_KINDS[2] if kind else GUST_KINDS[1]
    shown = replay(
        scenario,
        forces,
        delays=member.delays,
        deltas=tuple(d.take(slice(best, best + 1)) for d in deltas),
        step=search.step,
        label=f"the worst member found ({gust} gust)",
        gust_kind=gust,
        bound=bound,
        linear=linear,
    )
    check = BoundCheck.of(bound, shown.final, linear)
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
        linear=linear,
        starts=len(starts),
        check=check,
        status=status,
        message=message,
        elapsed=elapsed,
    )


def _farthest(scenario, analysis, search):
    """``(kind, best, forces, deltas)``: the kept member ``best`` of ``search`` whose nonlinear
    run goes farthest, with its own worst gust (``kind`` 0) or with the analysis's worst-case
    gust (1), ``forces`` that gust [N] and ``deltas`` the kept members' uncertainties.

    Where the nonlinear vehicles drift another way than the linearized loop (a star's far-side
    follower), the analysis's gust may go farther than the member's own."""
    delays, deltas = member_samples(search.members, scenario)
    reaches, forces = [search.nonlinear], [search.forces]
    iqc = iqc_forces(analysis, scenario, search.step)
    if iqc is not None:
        if mirrored(scenario, analysis):
            iqc = iqc * np.array([1.0, -1.0])
        driven = np.broadcast_to(iqc, search.forces.shape).copy()
        run = simulate_batch(scenario, driven, delays=delays, deltas=deltas, step=search.step)
        reaches.append(np.linalg.norm(run.final, axis=1))
        forces.append(driven)
    reaches = np.where(np.isfinite(reaches), reaches, -np.inf)
    kind, best = np.unravel_index(int(np.argmax(reaches)), reaches.shape)
    return kind, best, forces[kind][best], deltas
