"""What a design returns: every candidate evaluated (:class:`DesignIterate`), and the design with
its certified drift, its constraints' certificates and how the search ended
(:class:`DesignResult`, :class:`DesignStatus`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

from ..formation import ActuatorPeak, FormationAnalysis, Scenario, field_value


@dataclass(frozen=True)
class DesignIterate:
    """One evaluated candidate of :func:`design`.

    Attributes
    ----------
    iteration : int
        The poll it belongs to (0: the starting design).
    values : dict of str to float
        The candidate's values of the designed fields.
    drift : float
        Its certified drift bound [m] (inf: none certified).
    peak : float
        Its guaranteed rotor-command peak [N] (nan: not evaluated, the drift did not improve).
    robust_drift : float
        Its certified drift at ``robustness`` times b and tau_max [m] (nan: not evaluated).
    accepted : bool
        It became the design.
    reason : str
        Why it was or was not accepted.
    """

    iteration: int
    values: dict
    drift: float
    peak: float
    robust_drift: float
    accepted: bool
    reason: str


class DesignStatus(StrEnum):
    """How a design ended (a ``str``: it compares and serializes as its value)."""

    COMPLETE = "complete"
    CANCELLED = "cancelled"
    BUDGET = "budget"
    NO_BOUND = "no bound"
    INFEASIBLE_START = "infeasible start"


@dataclass(frozen=True, eq=False)
class DesignResult:
    """Outcome of :func:`design`.

    Attributes
    ----------
    start, scenario : Scenario
        The scenario designed from and the design found (``start`` itself if nothing better
        was feasible).
    over : tuple of str
        The fields designed.
    analysis : FormationAnalysis
        The design's certified drift and its certificate: re-certified at the search's
        multipliers (its gap unproven, status usually "optimizer stopped early"), or with
        ``polish`` the tighter of that and a cold analysis.
    start_drift : float
        The starting scenario's certified drift [m].
    peak : ActuatorPeak
        The design's guaranteed rotor-command peak (certified when the design was accepted).
    robust : FormationAnalysis
        The design's certified bound at ``robustness`` times b and tau_max (likewise).
    iterates : tuple of DesignIterate
        Every candidate evaluated, in order.
    monte_carlo : MonteCarloResult or None
        Worst-case study of the design on the nonlinear simulator with saturation (None with
        ``runs=0``, without a bound, or cancelled).
    status : DesignStatus
        "complete", "cancelled", "budget", "no bound" or "infeasible start";
        "budget": stopped by ``time_budget`` or ``max_iterations`` before the steps reached
        the grids (the design is the best found so far, still certified).
    message : str
    elapsed : float
        Wall time [s].
    margin_share, robustness : float
        The constraints' parameters.
    """

    start: Scenario = field(repr=False)
    scenario: Scenario = field(repr=False)
    over: tuple
    analysis: FormationAnalysis = field(repr=False)
    start_drift: float
    peak: ActuatorPeak | None = field(repr=False)
    robust: FormationAnalysis | None = field(repr=False)
    iterates: tuple = field(repr=False)
    monte_carlo: object = field(repr=False)
    status: DesignStatus
    message: str
    elapsed: float
    margin_share: float
    robustness: float

    def __post_init__(self):
        object.__setattr__(self, "status", DesignStatus(self.status))

    @property
    def drift(self) -> float:
        """The design's certified drift [m]."""
        return self.analysis.gamma

    @property
    def improvement(self) -> float:
        """``1 - drift / start_drift``: how much lower the design's guarantee is."""
        if not (math.isfinite(self.drift) and math.isfinite(self.start_drift)):
            return math.nan
        return 1.0 - self.drift / self.start_drift

    @property
    def values(self) -> dict:
        """The design's values of the designed fields."""
        return {name: field_value(self.scenario, name) for name in self.over}

    @property
    def feasible(self) -> bool:
        """The design meets both constraints (by the certified bounds it was accepted with)."""
        return bool(
            self.peak is not None
            and self.peak.peak < self.margin_share * self.peak.margin
            and self.robust is not None
            and math.isfinite(self.robust.gamma)
        )

    def history(self) -> list[float]:
        """The design's certified drift after each iteration (the accepted iterates)."""
        return [it.drift for it in self.iterates if it.accepted]

    def rows(self) -> list[dict]:
        """The iterates as table rows (values, drift [m], peak [N], robust drift [m])."""
        return [
            {
                "iteration": it.iteration,
                **it.values,
                "drift_m": it.drift,
                "peak_N": it.peak,
                "robust_drift_m": it.robust_drift,
                "accepted": it.accepted,
                "reason": it.reason,
            }
            for it in self.iterates
        ]
