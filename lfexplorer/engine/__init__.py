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
re-check) and :mod:`.examples` (built-in systems). What the other layers use is exported here:
they import from ``lfexplorer.engine``, never from its modules (``tests/test_layers.py``).
"""

from .analysis import (
    ANALYSIS_DEFAULTS,
    MAX_STARTS,
    OPTIMIZERS,
    UNSTABLE_RATE,
    Status,
    WorstCaseGainResult,
    nominal_gain,
    nominal_growth_rate,
    robustly_stable,
    worst_case_gain,
    worst_case_gains,
)
from .certificate import (
    Certificate,
    CertificateError,
    certificate_record,
    claim_record,
    delay_cells_record,
    load_certificate,
    load_system,
    save_record,
    system_hash,
    system_record,
)
from .examples import actuator_delay_loop
from .extended import ExtendedSystem
from .gramian import finite_gramian
from .iqc import IQC, block_iqc, delay_cover
from .optimizer import initial_matrices
from .piecewise import (
    PiecewiseExtended,
    PiecewiseSolution,
    PiecewiseSystem,
    nominal_terminal_gain,
    nominal_worst_disturbance,
    solve_piecewise,
)
from .piecewise_gain import PiecewiseBound, piecewise_bound
from .piecewise_search import PiecewiseOptimum, PiecewiseSearch, optimize_piecewise
from .remedies import Interface, Remedy, advice, merged, rendered
from .riccati import RiccatiData, RiccatiSolution, solve_rde
from .statespace import Realization, static
from .system import UncertainSystem
from .uncertainty import DELAY_COVERS, DelayUncertainty, DynamicUncertainty
from .verification import Verification, uncertainty_set, verify_certificate
from .worstcase import WorstCaseDisturbance

__all__ = [
    "ANALYSIS_DEFAULTS",
    "DELAY_COVERS",
    "IQC",
    "MAX_STARTS",
    "OPTIMIZERS",
    "UNSTABLE_RATE",
    "Certificate",
    "CertificateError",
    "DelayUncertainty",
    "DynamicUncertainty",
    "ExtendedSystem",
    "Interface",
    "PiecewiseBound",
    "PiecewiseExtended",
    "PiecewiseOptimum",
    "PiecewiseSearch",
    "PiecewiseSolution",
    "PiecewiseSystem",
    "Realization",
    "Remedy",
    "RiccatiData",
    "RiccatiSolution",
    "Status",
    "UncertainSystem",
    "Verification",
    "WorstCaseDisturbance",
    "WorstCaseGainResult",
    "actuator_delay_loop",
    "advice",
    "block_iqc",
    "certificate_record",
    "claim_record",
    "delay_cells_record",
    "delay_cover",
    "finite_gramian",
    "initial_matrices",
    "load_certificate",
    "load_system",
    "merged",
    "nominal_gain",
    "nominal_growth_rate",
    "nominal_terminal_gain",
    "nominal_worst_disturbance",
    "optimize_piecewise",
    "piecewise_bound",
    "rendered",
    "robustly_stable",
    "save_record",
    "solve_piecewise",
    "solve_rde",
    "static",
    "system_hash",
    "system_record",
    "uncertainty_set",
    "verify_certificate",
    "worst_case_gain",
    "worst_case_gains",
]
