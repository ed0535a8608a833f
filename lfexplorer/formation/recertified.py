"""The time-shift bound re-certified at a similar case's multipliers: the undelayed formation's
and the curvature's optimizers warm-started from them, then the delay cells re-checked with
the previous cells as hints (:func:`recertified_bound`), in about a second on the paper's
pair where the full bound takes seconds.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from .._validation import (
    ArgumentError,
    integer_in_range,
)
from ..engine import ExtendedSystem, worst_case_gains
from .cells import CELL_TOLERANCE, cover_delays
from .cover import DelayPoint
from .shift import ShiftedFormation
from .shifted_bound import (
    CURVATURE_OPTIMALITY,
    CURVATURE_TOLERANCE,
    ShiftedBound,
    _combined,
    _with_message,
)

#: Multiplier evaluations of the undelayed optimizer when a bound is re-certified from a similar
#: case's multipliers (:func:`recertified_bound`). Measured, the undelayed bound after a 5 %
#: step of the velocity gain at T = 2 s (its own analysis: 0.3471 m): 0.3786 m with none,
#: 0.3500 m with 3, 0.3492 m with 5, 0.3471 m with 10; on the paper's pair none were needed
#: (within 2e-4), and 5 cost 1.25 s against 1.0 s per re-certification.
RECERTIFY_EVALUATIONS = 5


def recertified_bound(
    shifted: ShiftedFormation,
    max_delay: float,
    previous,
    *,
    tolerance: float = 1e-3,
    cell_tolerance: float = CELL_TOLERANCE,
    evaluations: int = RECERTIFY_EVALUATIONS,
) -> ShiftedBound:
    """The bound of ``shifted`` at the multipliers of a similar case's certificate.

    The undelayed formation's multipliers are ``previous``'s, moved by ``evaluations``
    multiplier evaluations of the optimizer (0: only its common rescaling); the curvature is
    one gamma search at ``previous``'s curvature multipliers, and the cells are evaluated at
    the multipliers that certified ``previous``'s cells (``previous.cover``'s fixed-delay
    bounds place the searches). Every bound is certified for ``shifted``'s own
    values, as in :func:`shifted_bound`; it is close to the optimum where ``shifted`` is
    close to the case ``previous`` was computed for (to first order equal to it in a small
    change of the values), and may be loose or absent further away.

    Parameters
    ----------
    shifted : ShiftedFormation
    max_delay : float
        tau_max [s], in [0, T].
    previous : FormationAnalysis or ShiftedBound
        A time-shift analysis of the same formation (``undelayed``, ``curvature`` and
        ``cover`` as :func:`shifted_bound` gives them; the last two may be None when it had
        no delay).
    tolerance, cell_tolerance : float
        As for :func:`shifted_bound`.
    evaluations : int
        Multiplier evaluations of the undelayed formation's optimizer, >= 0.
    """
    begin = time.perf_counter()
    horizon = shifted.horizon
    evaluations = integer_in_range("evaluations", evaluations, low=0)
    undelayed_options = dict(
        measure="terminal",
        tolerance=tolerance,
        max_evaluations=evaluations,
        initial_multipliers=previous.undelayed.multipliers,
    )
    if max_delay > 0 and (previous.curvature is None or previous.cover is None):
        raise ArgumentError("previous", "previous has no delay cells to re-certify the delays from")
    if max_delay == 0:
        (undelayed,) = worst_case_gains([(shifted.system, horizon, undelayed_options)], n_jobs=1)
        return ShiftedBound(undelayed, undelayed, None, None)
    curvature_options = dict(
        measure="terminal",
        tolerance=CURVATURE_TOLERANCE,
        max_evaluations=0,
        disturbance=False,
        optimality=CURVATURE_OPTIMALITY,
        initial_multipliers=previous.curvature.multipliers,
    )
    undelayed, curvature = worst_case_gains(
        [
            (shifted.system, horizon, undelayed_options),
            (shifted.derivative_system(2), horizon, curvature_options),
        ],
        n_jobs=1,
    )
    if not (undelayed.bounded and curvature.bounded):
        failed = undelayed if not undelayed.bounded else curvature
        what = "undelayed formation" if failed is undelayed else "follower's acceleration"
        result = dataclasses.replace(
            undelayed,
            gamma=math.inf,
            status=failed.status,
            message=f"the previous multipliers certify no bound on the {what} at these "
            f"values ({failed.message})",
            remedies=failed.remedies,
        )
        return ShiftedBound(result, undelayed, curvature, None)
    iqc = ExtendedSystem.build(shifted.system.without_trivial_blocks(), "terminal").iqc
    matrices = previous.cover.multipliers or [previous.undelayed.multipliers[k] for k in iqc.labels]
    moved = [undelayed.multipliers[k] for k in iqc.labels]

    cover = cover_delays(
        shifted,
        max_delay,
        matrices,
        curvature.gamma,
        first=DelayPoint(
            0.0, undelayed.gamma, undelayed.nominal_gamma, lower=undelayed.lower_gamma
        ),
        cell_tolerance=cell_tolerance,
        tolerance=0.1 * tolerance,
        polish=False,
        hints=previous.cover,
        # The undelayed optimizer's new multipliers may suit the delays better than the
        # previous cells' (they do where the optimum moves fast with the values: measured at
        # T = 2 s, 5 % of the velocity gain, 0.3566 m with them against 0.3622 m); without
        # evaluations they are the previous ones rescaled, not worth a second try.
        alternative=moved if evaluations > 0 else None,
    )
    if cover.multipliers is None:  # the matrices given certify the cells: say which they are
        cover = dataclasses.replace(cover, multipliers=tuple(np.asarray(X) for X in matrices))
    result = _combined(shifted, undelayed, curvature, cover, None, time.perf_counter() - begin)
    note = (
        f"{result.message} (re-certified at a similar case's multipliers, no optimizer: "
        "valid, possibly looser than the analysis of these values)"
    )
    return ShiftedBound(_with_message(result, note), undelayed, curvature, cover)
