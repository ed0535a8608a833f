"""The lower bound from below: sampled members of the uncertainty set run on the nonlinear
simulator (:mod:`.study`, its result types in :mod:`.results` and their assembly from the
chunks in :mod:`.assembly`, the draws in :mod:`.sampling`,
the parallel execution shared with the services in :mod:`.parallel`), each driven by its own
worst-case gust on the linearized loop (:mod:`.linear_worst`), and the search for the worst members
(:mod:`.member_search`), started from members built from a bound's extremal signals
(:mod:`.extremal_member`); one run replayed with every vehicle's trajectory (:mod:`.replay`)
and the worst member found, replayed (:mod:`.worst_case`). Built on
:mod:`lfexplorer.formation`; the engine's analysis is an input (the IQC worst-case gust, an
analysis' multipliers), never run from here but through the scenario."""

from .extremal_member import extremal_members
from .member_search import Member, MemberSearch, search_members
from .parallel import BACKENDS, FIRST_CHUNK, backend_context, enter_dask_client
from .replay import Replay, replay
from .results import GUST_WORDS, BoundCheck, Check, MonteCarloResult, RunSamples, StudyStatus
from .study import DEFAULT_DISTURBANCE, DISTURBANCES, monte_carlo
from .unbounded import explain_unbounded
from .worst_case import WorstCase, WorstCaseStatus, worst_case

__all__ = [
    "BACKENDS",
    "DEFAULT_DISTURBANCE",
    "DISTURBANCES",
    "FIRST_CHUNK",
    "GUST_WORDS",
    "BoundCheck",
    "Check",
    "Member",
    "MemberSearch",
    "MonteCarloResult",
    "Replay",
    "RunSamples",
    "StudyStatus",
    "WorstCase",
    "WorstCaseStatus",
    "backend_context",
    "enter_dask_client",
    "explain_unbounded",
    "extremal_members",
    "monte_carlo",
    "replay",
    "search_members",
    "worst_case",
]
