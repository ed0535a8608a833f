"""A start for the multiplier search of a chain: the pair's multipliers, scaled down the chain.

A chain is a cascade: follower k sees only the vehicle ahead of it. If the pair (leader and
one follower) is certified robustly stable by multipliers ``M_0`` (leader) and ``M_1``
(follower and its link), the chain is too by ``M_0, M_1, r M_1, r^2 M_1, ...`` for a small
enough ratio r: each group's own strict dissipation then dominates the cross terms from the
group ahead of it. The generic start search of :func:`lfexplorer.worst_case_gain` does not find
such badly scaled multipliers for chains of three or more vehicles; this gives it one.
"""

from __future__ import annotations

import dataclasses
import math

from ..engine import robustly_stable, worst_case_gain

#: Ratios r tried in turn; the first that certifies the chain's robust stability is used
#: (measured on the default chains of 3-5 vehicles: 0.1 fails, 0.03 to 0.001 work).
RATIOS = (0.03, 0.01, 0.003, 0.001)


@dataclasses.dataclass(frozen=True)
class CascadeStart:
    """Start multipliers for a chain, or the reason there are none.

    Attributes
    ----------
    multipliers : dict of str to ndarray or None
        Labelled like the chain's :attr:`WorstCaseGainResult.multipliers`.
    ratio : float
        The ratio r between consecutive followers' multipliers (nan without a start).
    riccati_solves : int
        Solves spent building it (the pair's start search and the checks on the chain).
    message : str
    remedies : tuple of Remedy
        The ones ``message`` names (from the pair's analysis).
    """

    multipliers: dict | None
    ratio: float
    riccati_solves: int
    message: str
    remedies: tuple = ()


def _roles(vehicles: int, system) -> list[tuple[str, int]]:
    """(kind, depth) of every non-trivial block of ``system``, a formation's
    :meth:`Scenario.uncertain_system`: the rotors of vehicles 0 .. N-1, then the links
    1 .. N-1 (link k feeds vehicle k)."""
    roles = [("rotor", k) for k in range(vehicles)] + [("link", k) for k in range(1, vehicles)]
    return [role for role, block in zip(roles, system.blocks, strict=True) if not block.is_trivial]


def _label_parts(label: str) -> tuple[int, str]:
    index, rest = label[len("block[") :].split("]", 1)
    return int(index), rest


def chain_multipliers(pair_multipliers: dict, pair_roles, chain_roles, ratio: float) -> dict:
    """The pair's multipliers laid out on a chain: the leader's as they are, the follower's and
    its link's times ``ratio ** (depth - 1)`` at every depth."""
    by_role: dict = {}
    for label, X in pair_multipliers.items():
        index, rest = _label_parts(label)
        by_role.setdefault(pair_roles[index], []).append((rest, X))
    out = {}
    for index, (kind, depth) in enumerate(chain_roles):
        factor = ratio ** max(depth - 1, 0)
        for rest, X in by_role[(kind, min(depth, 1))]:
            out[f"block[{index}]{rest}"] = X * factor
    return out


def cascade_start(scenario) -> CascadeStart:
    """Start multipliers for ``scenario`` (a chain of three or more vehicles, all analysed).

    Parameters
    ----------
    scenario : Scenario
        A chain whose last vehicle is the observed follower (``scenario.reduced()``).

    Returns
    -------
    CascadeStart
        ``multipliers`` is None when the pair itself is not certified robustly stable or no
        ratio in :data:`RATIOS` certifies the chain; the message says which.
    """
    pair = dataclasses.replace(scenario, vehicles=2, observed=None)
    pair_system, system = pair.uncertain_system(), scenario.uncertain_system()
    pair_result = worst_case_gain(
        pair_system, pair.horizon, max_evaluations=0, starts=1, disturbance=False
    )
    solves = pair_result.riccati_solves
    if not math.isfinite(pair_result.gamma):
        return CascadeStart(
            None,
            math.nan,
            solves,
            f"no cascade start: the pair is not certified ({pair_result.message})",
            pair_result.remedies,
        )
    pair_roles, chain_roles = _roles(2, pair_system), _roles(scenario.vehicles, system)
    for ratio in RATIOS:
        multipliers = chain_multipliers(pair_result.multipliers, pair_roles, chain_roles, ratio)
        solves += 1
        if robustly_stable(system, scenario.horizon, multipliers):
            return CascadeStart(
                multipliers,
                ratio,
                solves,
                f"started from the pair's multipliers scaled by {ratio:g} per follower",
            )
    return CascadeStart(
        None,
        math.nan,
        solves,
        "no cascade start: no ratio in "
        f"{', '.join(f'{r:g}' for r in RATIOS)} certifies the chain's robust stability",
    )
