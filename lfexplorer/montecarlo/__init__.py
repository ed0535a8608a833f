"""The lower bound from below: sampled members of the uncertainty set run on the nonlinear
simulator (:mod:`.study`, the draws in :mod:`.sampling`), each driven by its own worst-case
gust on the linearized loop (:mod:`.linear_worst`), and the search for the worst members
(:mod:`.member_search`). Built on :mod:`lfexplorer.formation`; the engine's analysis is an
input (the IQC worst-case gust), never called from here but through the scenario."""

from .member_search import MemberSearch, search_members
from .study import BoundCheck, Check, MonteCarloResult, RunSamples, StudyStatus, monte_carlo

__all__ = [
    "BoundCheck",
    "Check",
    "MemberSearch",
    "MonteCarloResult",
    "RunSamples",
    "StudyStatus",
    "monte_carlo",
    "search_members",
]
