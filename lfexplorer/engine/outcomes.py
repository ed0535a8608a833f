"""The outcomes of the engine's searches, as types rather than strings: the gamma search for
one multiplier (:class:`Search`) and the search for multipliers that show robust stability
(:class:`StartFailure`). The branch taken decides what is guaranteed, and the status message."""

from __future__ import annotations

from enum import StrEnum


class Search(StrEnum):
    """How the gamma search ended for one multiplier."""

    BOUNDED = "bounded"  #: a level at which the Riccati equation exists
    R_INDEFINITE = "R not negative definite"  #: no Riccati equation at any level
    UNSTABLE = "unstable"  #: escapes at every level: robust stability not shown


class StartFailure(StrEnum):
    """Why the search for multipliers that show robust stability gave up."""

    BUDGET = "budget"  #: the attempts ran out
    R_INDEFINITE = "R"  #: the cuts prove no multiplier of the class has R < 0
    IQC = "IQC"  #: the cuts prove no multiplier of the class shows robust stability
