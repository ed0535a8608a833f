"""The analysis engine: uncertain (and piecewise-constant) systems, IQCs, Riccati solvers and
worst-case gains, with numpy, scipy and HiGHS only; it knows nothing about vehicles.

:mod:`.system` and :mod:`.uncertainty` (the LFT and its blocks), :mod:`.iqc` (filters and
multipliers), :mod:`.extended` (the extended system and its Riccati data), :mod:`.riccati`
(Hamiltonian and ODE solvers), :mod:`.gramian` (exact nominal gains), :mod:`.worstcase`
(worst-case disturbances), :mod:`.analysis` (``worst_case_gain``: the multiplier optimizer and
the gamma search, with :mod:`._cutting_plane`), :mod:`.piecewise` and :mod:`.piecewise_gain`
(piecewise-constant systems), :mod:`.results` (the result and its status), :mod:`.remedies`
(what to try when a bound is missing or loose, in each interface's words),
:mod:`.certificate` (certificates written and read), :mod:`.verification` (their independent
re-check) and :mod:`.examples` (built-in systems). What the other layers use is exported here.
"""

from .analysis import ANALYSIS_DEFAULTS, MAX_STARTS, OPTIMIZERS
from .piecewise import PiecewiseExtended, PiecewiseSolution, PiecewiseSystem, solve_piecewise
from .piecewise_gain import PiecewiseBound, piecewise_bound
from .remedies import Interface, Remedy, advice, merged, rendered

__all__ = [
    "ANALYSIS_DEFAULTS",
    "MAX_STARTS",
    "OPTIMIZERS",
    "Interface",
    "PiecewiseBound",
    "PiecewiseExtended",
    "PiecewiseSolution",
    "PiecewiseSystem",
    "Remedy",
    "advice",
    "merged",
    "piecewise_bound",
    "rendered",
    "solve_piecewise",
]
