"""The certificate of a time-shift bound: every fixed delay's claim, the curvature, the cells.

See :mod:`lfexplorer.engine.certificate` for the file and its independent re-check.
"""

from __future__ import annotations

import math

from ..engine.certificate import claim_record, delay_cells_record
from .shift import shifted_formation


def shift_certificate_record(analysis) -> dict:
    """The "delay-cells" record of a :class:`lfexplorer.FormationAnalysis` with the shift.

    Delay 0 is the undelayed formation's time-invariant claim; every other fixed delay is a
    piecewise claim (the follower frozen for its last tau seconds) with the multipliers that
    certified it; the curvature bound is the analysis of the follower's acceleration part.

    Raises
    ------
    ValueError
        Without a finite bound or without delay cells.
    """
    cover, undelayed, curvature = analysis.cover, analysis.undelayed, analysis.curvature
    if cover is None or undelayed is None or curvature is None:
        raise ValueError("this analysis has no delay cells (no time shift, or no delay)")
    if not math.isfinite(analysis.gamma):
        raise ValueError(f"there is no bound to certify: {analysis.message}")
    shifted = shifted_formation(analysis.analysed)
    horizon = shifted.horizon
    later = undelayed.multipliers
    if cover.multipliers is not None:
        later = dict(zip(undelayed.multipliers, cover.multipliers, strict=True))
    points = []
    for point in cover.points:
        if point.delay == 0.0:
            claim = claim_record(
                undelayed.system, undelayed.multipliers, point.bound, horizon, "terminal"
            )
        else:
            system = shifted.piecewise_at(point.delay)
            claim = claim_record(system, later, point.bound, horizon, "terminal")
        points.append((point.delay, claim))
    kappa = claim_record(
        curvature.system, curvature.multipliers, curvature.gamma, horizon, "terminal"
    )
    return delay_cells_record(
        analysis.gamma,
        points,
        kappa,
        [(cell.low, cell.high) for cell in cover.cells],
        analysis.analysed.max_delay,
    )
