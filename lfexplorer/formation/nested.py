"""Bounds that hold at once for a smaller uncertainty set: the certificate of a nested set.

Raising the uncertainty bound b or the delay margin tau_max only enlarges the set of loops a
bound must hold for. So an analysis of a scenario with ``b' >= b`` and ``tau_max' >= tau_max``
(every other field equal) bounds the scenario ``(b, tau_max)`` too, without any computation.
With the time-shift model it is tightened for free: only the delay cells that meet
``[0, tau_max]`` are needed (each cell's bound holds on the whole cell), and delay 0 alone is
the undelayed analysis.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ..engine import Status
from .fields import FIELDS

#: The fields whose larger values contain the smaller ones' uncertainty sets.
NESTED_FIELDS = tuple(name for name, field in FIELDS.items() if field.nested)
#: Relative tolerance when comparing scenario numbers.
_SAME = 1e-9


@dataclass(frozen=True, eq=False)
class NestedBound:
    """A guaranteed bound for ``scenario`` taken from the analysis of a larger set.

    Attributes
    ----------
    gamma : float
        Upper bound [m] on the observed follower's ``||delta_E(T)||`` for ``scenario``
        (inf if the larger set's analysis has none).
    scenario : Scenario
        The scenario the bound is for.
    source : FormationAnalysis
        The analysis of the larger set.
    message : str
        Which set it comes from, e.g. "valid for b = 0.2: certificate of b = 0.22 (a larger
        set)".
    """

    gamma: float
    scenario: object
    source: object
    message: str

    @property
    def status(self) -> Status:
        """The source's status (a bound carries over; so does the lack of one)."""
        return self.source.status

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.gamma)


def contains(source, scenario) -> bool:
    """Whether ``source``'s uncertainty set contains ``scenario``'s (Scenario objects)."""
    if type(source) is not type(scenario):
        return False
    for item in dataclasses.fields(scenario):
        mine, theirs = getattr(source, item.name), getattr(scenario, item.name)
        if item.name in NESTED_FIELDS:
            if float(mine) < float(theirs) - _SAME * max(1.0, abs(float(theirs))):
                return False
        elif item.name in FIELDS:
            if abs(float(mine) - float(theirs)) > _SAME * max(1.0, abs(float(theirs))):
                return False
        elif mine != theirs:
            return False
    return True


def nested_bound(analysis, scenario) -> NestedBound:
    """The bound ``analysis`` (of a larger set) gives for ``scenario``.

    Raises ValueError if ``analysis.scenario`` does not contain ``scenario``.
    """
    source = analysis.scenario
    if not contains(source, scenario):
        raise ValueError(
            "analysis must be of a scenario that contains scenario's uncertainty set (equal "
            f"in every field but {', '.join(NESTED_FIELDS)}, and not smaller in those)"
        )
    gamma = analysis.gamma
    if math.isfinite(gamma) and analysis.cover is not None:
        gamma = _restricted(analysis, scenario.max_delay)
    changed = [
        f"{name} = {getattr(source, name):g}"
        for name in NESTED_FIELDS
        if getattr(source, name) != getattr(scenario, name)
    ]
    asked = ", ".join(f"{name} = {getattr(scenario, name):g}" for name in NESTED_FIELDS)
    message = (
        f"valid for {asked}: from the certificate of {', '.join(changed) or 'the same set'} "
        f"(a set that contains this one)"
    )
    return NestedBound(gamma, scenario, analysis, message)


def _restricted(analysis, max_delay: float) -> float:
    """The largest bound of the cells that meet ``[0, max_delay]`` (delay 0: its point)."""
    cover = analysis.cover
    needed = [cell.bound for cell in cover.cells if cell.low < max_delay]
    if not needed:
        return next(point.bound for point in cover.points if point.delay == 0.0)
    return min(analysis.gamma, max(needed))


def best_nested(analyses, scenario) -> NestedBound | None:
    """The smallest bound for ``scenario`` among ``analyses`` of containing sets (or None)."""
    found = [nested_bound(a, scenario) for a in analyses if contains(a.scenario, scenario)]
    found = [bound for bound in found if not math.isnan(bound.gamma)]
    return min(found, key=lambda bound: bound.gamma, default=None)
