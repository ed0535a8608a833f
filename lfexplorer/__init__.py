"""lfexplorer: guaranteed worst-case bounds for uncertain leader-follower formations.

The core (this package minus ``lfexplorer.dashboard`` and the plotting/report modules)
imports numpy, scipy and joblib (dask.distributed only when asked for); no Panel and no
plotting.
"""

from .analysis import Status, WorstCaseGainResult, nominal_gain, worst_case_gain
from .cache import ResultCache  # noqa: I001 (after .scenario, which it uses)
from .engine import PiecewiseSystem
from .formations import StringStabilityReport, string_stability
from .iqc import IQC, block_iqc, delay_cover
from .montecarlo import BoundCheck, MonteCarloResult, RunSamples, monte_carlo
from .riccati import RiccatiData, RiccatiSolution, solve_rde
from .scenario import FormationAnalysis, Scenario, analyze, paper_scenario
from .sweep import SweepResult, sweep
from .system import UncertainSystem
from .uav.member_search import MemberSearch, search_members
from .uncertainty import DelayUncertainty, DynamicUncertainty
from .worstcase import WorstCaseDisturbance

__version__ = "0.1.0"

__all__ = [
    "IQC",
    "MemberSearch",
    "BoundCheck",
    "MonteCarloResult",
    "PiecewiseSystem",
    "ResultCache",
    "RunSamples",
    "SweepResult",
    "FormationAnalysis",
    "Scenario",
    "analyze",
    "paper_scenario",
    "DelayUncertainty",
    "DynamicUncertainty",
    "RiccatiData",
    "RiccatiSolution",
    "Status",
    "UncertainSystem",
    "WorstCaseDisturbance",
    "WorstCaseGainResult",
    "__version__",
    "block_iqc",
    "delay_cover",
    "monte_carlo",
    "nominal_gain",
    "solve_rde",
    "search_members",
    "string_stability",
    "sweep",
    "StringStabilityReport",
    "worst_case_gain",
]
