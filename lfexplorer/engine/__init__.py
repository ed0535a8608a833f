"""The analysis engine: uncertain (and piecewise-constant) systems, IQCs, Riccati solvers and
worst-case gains. numpy and scipy only; it knows nothing about vehicles.

The time-invariant engine modules (``lfexplorer.analysis``, ``riccati``, ``iqc``,
``extended``, ``gramian``, ``worstcase``) are still at the package's top level.
"""

from .piecewise import PiecewiseExtended, PiecewiseSolution, PiecewiseSystem, solve_piecewise
from .piecewise_gain import PiecewiseBound, piecewise_bound

__all__ = [
    "PiecewiseBound",
    "PiecewiseExtended",
    "PiecewiseSolution",
    "PiecewiseSystem",
    "piecewise_bound",
    "solve_piecewise",
]
