"""What is known where no bound is certified: the worst members found, and whether one drifts
away.

An analysis without a certificate says nothing about the formation by itself: the IQC class
may be too poor, or the formation may truly not be robust. The member search
(:func:`~lfexplorer.montecarlo.member_search.search_members`) tells the two apart from below:
every deviation it reports is that of a real member of the uncertainty set driven by a
unit-energy gust, so a member far above the nominal deviation shows that the set is too large
for the formation, and members close to it that the IQC class is what fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..engine import UNSTABLE_RATE, Remedy, advice, nominal_gain, nominal_growth_rate
from .member_search import MemberSearch, search_members

#: A member whose linearized worst-gust deviation exceeds this many times the nominal one is
#: reported as drifting away (the formation is not robust at these values).
DIVERGENCE_FACTOR = 10.0
#: The quick member search run where no bound is certified (random members, then generations).
CANDIDATES = 200
GENERATIONS = 3


@dataclass(frozen=True, eq=False)
class WithoutBound:
    """What the member search found for a scenario without a certified bound.

    Attributes
    ----------
    linear_worst : float
        The largest member deviation found on the linearized loop [m] (a lower bound of the
        worst case of the linearized loop).
    nonlinear_worst : float
        The same members' largest deviation on the nonlinear simulator [m] (nan if none was
        simulated).
    nominal : float
        The nominal loop's exact worst-gust deviation [m].
    diverges : bool
        A member found drifts more than :data:`DIVERGENCE_FACTOR` times the nominal deviation,
        or the nominal loop itself is unstable.
    growth_rate : float
        The nominal loop's largest eigenvalue real part [1/s] (above
        :data:`~lfexplorer.engine.analysis.UNSTABLE_RATE`: the formation is unstable without
        any uncertainty, and no bound exists in this class).
    message : str
        What this means and which slider to move.
    search : MemberSearch
    remedies : tuple of Remedy
        The ones ``message`` names.
    """

    linear_worst: float
    nonlinear_worst: float
    nominal: float
    diverges: bool
    message: str
    search: MemberSearch = field(repr=False)
    growth_rate: float = math.nan
    remedies: tuple[Remedy, ...] = ()


def explain_unbounded(
    scenario,
    *,
    seed: int = 0,
    candidates: int = CANDIDATES,
    generations: int = GENERATIONS,
) -> WithoutBound:
    """Search ``scenario``'s members and say what is known without a bound.

    Parameters
    ----------
    scenario : Scenario
        Best the analysed one (:meth:`~lfexplorer.Scenario.reduced`): the same worst case,
        fewer vehicles to simulate.
    seed : int
        Randomness of the member search (reproducible).
    candidates, generations : int
        The member search's budget (see :func:`search_members`).
    """
    search = search_members(
        scenario, candidates=candidates, generations=generations, keep=4, seed=seed
    )
    system = scenario.uncertain_system()
    nominal = nominal_gain(system, scenario.horizon)
    rate, fastest = nominal_growth_rate(system)
    unstable = rate > UNSTABLE_RATE
    linear, nonlinear = search.linear_lower_bound, search.lower_bound
    diverges = unstable or (math.isfinite(linear) and linear > DIVERGENCE_FACTOR * nominal)
    sliders = _sliders(scenario)
    found = (
        f"{linear:.3g} m on the linearized loop"
        + (f", {nonlinear:.3g} m on the nonlinear simulator" if math.isfinite(nonlinear) else "")
        + f"; nominal {nominal:.3g} m"
    )
    remedies: tuple[Remedy, ...] = ()  # moving the sliders back is said in the message
    if unstable:
        message = (
            f"the formation is unstable at these values even without uncertainty: the nominal "
            f"loop has the eigenvalue {fastest.real:.3g}{fastest.imag:+.3g}j 1/s, so its "
            f"deviation grows like e^({rate:.3g} t) and reaches {nominal:.3g} m by T (the worst "
            f"member found: {found}); no bound exists here: move the gains K_v (now "
            f"{scenario.k_v:g}) and K_omega (now {scenario.k_omega:g}), the separation (now "
            f"{scenario.separation:g} m) or the bearing (now {scenario.bearing_deg:g} deg) back "
            "to where the formation is stable"
        )
    elif diverges:
        message = (
            f"at these values a member of the uncertainty set drifts {linear:.3g} m by T "
            f"({found}, {search.evaluations} members searched): the formation is not robust "
            f"here; move {sliders}"
        )
    else:
        message = (
            f"the worst member found drifts {linear:.3g} m, {linear / nominal:.2g} times the "
            f"nominal deviation ({found}, {search.evaluations} members searched): no member "
            "found drifts away, so the formation may be robust and only this IQC class "
            f"certifies no bound; {advice(Remedy.SECOND_ORDER_BASIS)}, or move {sliders}"
        )
        remedies = (Remedy.SECOND_ORDER_BASIS,)
    return WithoutBound(linear, nonlinear, nominal, diverges, message, search, rate, remedies)


def _sliders(scenario) -> str:
    """Which sliders shrink the uncertainty set, with their values now."""
    parts = [f"the uncertainty bound b down (now {scenario.bound:g})"]
    if scenario.max_delay > 0:
        parts.append(f"the delay margin tau_max down (now {scenario.max_delay:g} s)")
    if scenario.vehicles > 2:
        links = scenario.vehicles - 1
        parts.append(f"the observed follower closer to the leader (now {links} links)")
    if len(parts) == 1:
        return parts[0]
    return f"{', '.join(parts[:-1])} or {parts[-1]}"
