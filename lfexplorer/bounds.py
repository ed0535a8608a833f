"""The guaranteed bound of a scenario, and what is known where there is none.

:func:`analyze` is :func:`lfexplorer.formation.analysis.analyze` (the IQC analysis), followed,
where it certifies no bound, by a quick search of the uncertainty set's members
(:func:`lfexplorer.montecarlo.unbounded.explain_unbounded`): the message then says how far the
worst member found drifts, whether one drifts away, and which slider to move. It lives above
both layers: the formation's analysis does not depend on the Monte-Carlo.
"""

from __future__ import annotations

import dataclasses
import math
import time

from ._validation import ArgumentTypeError
from .engine import merged
from .formation import FormationAnalysis, Scenario
from .formation import analyze as analyze_bound
from .montecarlo import explain_unbounded


def analyze(scenario: Scenario, *, explain: bool = True, **options) -> FormationAnalysis:
    """Guaranteed upper bound on the observed follower's terminal deviation for ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    explain : bool
        Without a bound, search the uncertainty set's members (a few seconds) and say in the
        message what is known: the largest member deviation found (linearized and
        nonlinear), whether a member drifts away, and which slider to move
        (``without_bound`` holds the numbers).
    **options
        ``reduce``, ``fallback``, ``prove_gap`` and the options of
        :func:`lfexplorer.formation.analysis.analyze` (see there; they are checked before any
        work starts).
    """
    if not isinstance(explain, bool):
        raise ArgumentTypeError("explain", f"explain must be True or False; got {explain!r}")
    start = time.perf_counter()
    analysis = analyze_bound(scenario, **options)
    if not explain or math.isfinite(analysis.gamma):
        return analysis
    known = explain_unbounded(analysis.analysed or scenario)
    return dataclasses.replace(
        analysis,
        message=f"{analysis.message}. {known.message}",
        remedies=merged(analysis.remedies, known.remedies),
        elapsed=time.perf_counter() - start,
        without_bound=known,
    )
