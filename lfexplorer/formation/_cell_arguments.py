"""The checks of :func:`lfexplorer.formation.cells.cover_delays`'s arguments, before any
fixed delay is evaluated."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .._validation import (
    ArgumentError,
    ArgumentTypeError,
    choice,
    integer_in_range,
    real_in_range,
)
from ..engine import initial_matrices
from .cover import DelayPoint
from .shift import ShiftedFormation


def checked_cover_arguments(
    shifted, max_delay, curvature, first, cell_tolerance, tolerance, max_points, search
):
    """``(max_delay, curvature, cell_tolerance, tolerance, max_points)`` of
    :func:`~lfexplorer.formation.cells.cover_delays` after checking them (and ``shifted``,
    ``first``, ``search``)."""
    if not isinstance(shifted, ShiftedFormation):
        raise ArgumentTypeError(
            "shifted",
            f"shifted must be a ShiftedFormation (e.g. shifted_formation(scenario)); got "
            f"{type(shifted).__name__}",
        )
    max_delay = real_in_range("max_delay", max_delay, low=0.0, high=shifted.horizon, low_open=True)
    curvature = real_in_range("curvature", curvature, low=0.0)
    if not isinstance(first, DelayPoint):
        raise ArgumentTypeError(
            "first", f"first must be a DelayPoint (the undelayed bound); got {first!r}"
        )
    if first.delay != 0.0:
        raise ArgumentError(
            "first", f"first must be the bound at delay 0; its delay is {first.delay:g}"
        )
    cell_tolerance = real_in_range("cell_tolerance", cell_tolerance, low=0.0, low_open=True)
    tolerance = real_in_range("tolerance", tolerance, low=0.0, high=0.5, low_open=True)
    max_points = integer_in_range("max_points", max_points, low=2)
    choice("search", search, ("model", "bisection"))
    return max_delay, curvature, cell_tolerance, tolerance, max_points


def checked_multipliers(iqc, multipliers) -> list[np.ndarray]:
    """``multipliers`` (a sequence in the IQC's order) as float matrices after checking
    their number, shapes, finiteness and that they are positive semidefinite (an indefinite
    matrix is no IQC: the bound would be no bound)."""
    if isinstance(multipliers, Mapping) or not hasattr(multipliers, "__len__"):
        raise ArgumentTypeError(
            "multipliers",
            f"multipliers must be a sequence of matrices in the IQC's order {list(iqc.labels)}; "
            f"got {type(multipliers).__name__}",
        )
    if len(multipliers) != len(iqc.labels):
        raise ArgumentError(
            "multipliers",
            f"multipliers must hold {len(iqc.labels)} matrices (one per label "
            f"{list(iqc.labels)}); got {len(multipliers)}",
        )
    initial_matrices(iqc, dict(zip(iqc.labels, multipliers, strict=True)), name="multipliers")
    # As given (not symmetrized): the bounds must hold for the matrices a certificate stores.
    return [np.asarray(X, dtype=float) for X in multipliers]
