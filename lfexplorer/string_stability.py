r"""String stability of a formation: does the deviation grow from follower to follower?

A chain is *string stable* (in the sense used here) when a gust on the leader disturbs the
followers further down the chain no more than the first: the last follower's deviation from
its own formation point (relative to the vehicle it follows) is at most the first one's.
:func:`string_stability` measures this rather than assuming it, two ways:

* the guaranteed bound of every follower (one IQC analysis per follower, each of the
  sub-formation that reaches it, :meth:`lfexplorer.Scenario.reduced`), and
* the Monte-Carlo lower bound of every follower from one study of the whole formation (every
  run records every follower's deviation).

For a star the same numbers compare the followers by rank (their separations grow).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from .bounds import analyze
from .formation import (
    BUDGET_VEHICLES,
    CHAIN_EVALUATIONS,
    START_OPTIONS,
    FormationAnalysis,
    Scenario,
    next_start,
)
from .montecarlo import MonteCarloResult, monte_carlo


class StringStabilityStatus(StrEnum):
    """How a string-stability report ended (a ``str``: it compares and serializes as its value)."""

    COMPLETE = "complete"
    NOT_BOUNDED = "not bounded"


@dataclass(frozen=True, eq=False)
class StringStabilityReport:
    """Per-follower bounds of a formation and whether they grow along it.

    Attributes
    ----------
    followers : (N - 1,) ndarray of int
        Followers 1 .. N-1.
    upper : (N - 1,) ndarray
        Guaranteed bound [m] on each follower's ``||delta_k(T)||`` (inf where not bounded).
    lower : (N - 1,) ndarray
        Largest simulated ``||delta_k(T)||`` [m] over the Monte-Carlo runs.
    upper_grows, lower_grows : bool
        Whether the last follower's value is >= the first one's (None for ``upper_grows``
        if a bound is not finite).
    upper_ratio, lower_ratio : float
        Last follower's value over the first one's.
    amplification, simulated_amplification : (N - 1,) ndarray
        Each follower's guaranteed bound (simulated deviation) over that of the follower it
        follows: the amplification per link (nan for the leader's followers).
    status : StringStabilityStatus
        ``"complete"``, or ``"not bounded"`` if some follower's analysis gave no finite bound.
    message : str
    elapsed : float
        Wall time [s] (analyses passed in are not counted).
    analyses : tuple of FormationAnalysis
        One per follower.
    study : MonteCarloResult
    scenario : Scenario
    """

    followers: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    upper_grows: bool | None
    lower_grows: bool
    upper_ratio: float
    lower_ratio: float
    amplification: np.ndarray
    simulated_amplification: np.ndarray
    status: StringStabilityStatus
    message: str
    elapsed: float
    analyses: tuple = field(repr=False)
    study: MonteCarloResult = field(repr=False)
    scenario: Scenario = field(repr=False)

    def __post_init__(self):
        object.__setattr__(self, "status", StringStabilityStatus(self.status))


def string_stability(
    scenario: Scenario,
    *,
    runs: int = 200,
    seed: int = 0,
    n_jobs: int | None = None,
    analyses=None,
    study: MonteCarloResult | None = None,
    **options,
) -> StringStabilityReport:
    """Bound and simulate every follower of ``scenario`` and report how the deviation grows.

    Parameters
    ----------
    scenario : Scenario
    runs, seed, n_jobs : int
        The Monte-Carlo study of the whole formation (:func:`lfexplorer.monte_carlo`, random
        step gusts).
    analyses : sequence of FormationAnalysis, optional
        Analyses already computed for followers 1 .. N-1 (e.g. ``lf.analyze(replace(scenario,
        observed=k))``); each must be of the sub-formation that reaches that follower.
    study : MonteCarloResult, optional
        A Monte-Carlo study of ``scenario`` already computed (then ``runs``, ``seed`` and
        ``n_jobs`` are not used).
    **options
        Passed to :func:`lfexplorer.analyze` for the analyses computed here.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    start = time.perf_counter()
    followers = np.arange(1, scenario.vehicles)
    targets = [dataclasses.replace(scenario, observed=int(k)) for k in followers]
    if analyses is None:
        analyses = _chained_analyses(scenario, targets, options)
    else:
        analyses = list(analyses)
        if len(analyses) != len(targets):
            raise ValueError(
                f"analyses must hold one FormationAnalysis per follower ({len(targets)}); "
                f"got {len(analyses)}"
            )
        for k, analysis, target in zip(followers, analyses, targets, strict=True):
            if not isinstance(analysis, FormationAnalysis) or (
                analysis.scenario.reduced() != target.reduced()
            ):
                raise ValueError(
                    f"analyses[{k - 1}] must be an analysis of follower {k}'s sub-formation "
                    f"({target.reduced().vehicles} vehicles)"
                )
    if study is None:
        study = monte_carlo(scenario, runs=runs, seed=seed, n_jobs=n_jobs, disturbance="random")
    elif not isinstance(study, MonteCarloResult) or study.scenario != scenario:
        raise ValueError("study must be a MonteCarloResult of this scenario")
    upper = np.array([a.gamma for a in analyses])
    lower = study.follower_lower_bounds
    parents = scenario.formation.parents
    bounded = bool(np.all(np.isfinite(upper)))
    upper_grows = bool(upper[-1] >= upper[0]) if bounded else None
    lower_grows = bool(lower[-1] >= lower[0])
    upper_ratio = float(upper[-1] / upper[0]) if bounded else math.nan
    lower_ratio = float(lower[-1] / lower[0])
    status = "complete" if bounded else "not bounded"
    message = _message(scenario, upper, lower, upper_grows, lower_grows)
    return StringStabilityReport(
        followers=followers,
        upper=upper,
        lower=lower,
        upper_grows=upper_grows,
        lower_grows=lower_grows,
        upper_ratio=upper_ratio,
        lower_ratio=lower_ratio,
        amplification=_per_link(upper, parents),
        simulated_amplification=_per_link(lower, parents),
        status=status,
        message=message,
        elapsed=time.perf_counter() - start,
        analyses=tuple(analyses),
        study=study,
        scenario=scenario,
    )


def _chained_analyses(scenario, targets, options) -> list[FormationAnalysis]:
    """One analysis per follower; where a follower follows the previous one (a chain), its
    analysis starts from the previous one's undelayed certificate with the new vehicle's
    multipliers added (:func:`lfexplorer.formation.ladder.next_start`), else from its own
    ladder."""
    analyses: list[FormationAnalysis] = []
    parents = scenario.formation.parents
    user_start = any(options.get(name) is not None for name in START_OPTIONS)
    for k, target in enumerate(targets, start=1):
        extra = {}
        previous = analyses[-1] if analyses else None
        chained = (
            previous is not None
            and parents[k - 1] == k - 1
            and previous.delay_model == "shift"
            and previous.undelayed is not None
            and math.isfinite(previous.undelayed.gamma)
            and not user_start
        )
        if chained:
            start = next_start(previous.undelayed.multipliers, target.reduced())
            if start is not None:
                extra["initial_multipliers"] = start
                if target.reduced().vehicles >= BUDGET_VEHICLES:
                    extra["max_evaluations"] = CHAIN_EVALUATIONS
        analyses.append(analyze(target, **{**extra, **options}))
    return analyses


def _per_link(values: np.ndarray, parents: tuple) -> np.ndarray:
    """``values[k - 1] / values[parent(k) - 1]`` for every follower k (nan for the leader's)."""
    out = np.full(values.shape, math.nan)
    for k, parent in enumerate(parents, start=1):
        if parent > 0:
            with np.errstate(divide="ignore", invalid="ignore"):
                out[k - 1] = values[k - 1] / values[parent - 1]
    return out


def _message(scenario, upper, lower, upper_grows, lower_grows) -> str:
    along = "along the chain" if scenario.topology == "chain" else "from follower 1 to the last"

    def trend(grows):
        return "grows" if grows else "shrinks"

    values = ", ".join(f"{u:.3g}" for u in upper)
    simulated = ", ".join(f"{v:.3g}" for v in lower)
    text = f"bounds {values} m; simulated {simulated} m ({lower.size} followers). "
    if upper_grows is None:
        text += f"Some follower has no finite bound, so the guaranteed trend {along} is unknown; "
    else:
        text += f"The guaranteed bound {trend(upper_grows)} {along}; "
    return text + f"the simulated deviation {trend(lower_grows)}."
