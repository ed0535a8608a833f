"""lfexplorer: guaranteed worst-case bounds for uncertain leader-follower formations.

Layers, each importing only those before it (``tests/test_layers.py`` checks it):

1. :mod:`lfexplorer.engine` -- systems, IQCs, Riccati equations, worst-case gains;
2. :mod:`lfexplorer.formation` -- the vehicles, the scenario, its analysis, the simulators;
3. :mod:`lfexplorer.montecarlo` -- the sampled lower bound and the member search;
4. services: :mod:`.cache` (results on disk), :mod:`.sweep`, :mod:`.sensitivities`, :mod:`.design`,
   :mod:`.string_stability`, :mod:`.background` (killable child-process jobs);
5. interfaces: :mod:`.cli`, :mod:`.report`, :mod:`.plots`, :mod:`.animation`, :mod:`._records` and
   :mod:`.dashboard` -- the only modules that import Panel, HoloViews or Bokeh.

This package's namespace re-exports the public names of all of them but the interfaces.
"""

from ._version import __version__
from .bounds import analyze
from .cache import ResultCache  # noqa: I001 (after .scenario, which it uses)
from .design import DesignIterate, DesignResult, DesignStatus, design
from .engine import (
    IQC,
    DelayUncertainty,
    DynamicUncertainty,
    PiecewiseSystem,
    RiccatiData,
    RiccatiSolution,
    Status,
    UncertainSystem,
    WorstCaseDisturbance,
    WorstCaseGainResult,
    block_iqc,
    delay_cover,
    nominal_gain,
    solve_rde,
    worst_case_gain,
)
from .formation import ActuatorPeak, FormationAnalysis, Scenario, actuator_peak, paper_scenario
from .montecarlo import (
    BoundCheck,
    Member,
    MemberSearch,
    MonteCarloResult,
    Replay,
    RunSamples,
    WorstCase,
    WorstCaseStatus,
    extremal_members,
    monte_carlo,
    replay,
    search_members,
    worst_case,
)
from .sensitivities import (
    FieldSensitivity,
    FieldStatus,
    SensitivityResult,
    SensitivityStatus,
    sensitivity,
)
from .string_stability import StringStabilityReport, StringStabilityStatus, string_stability
from .sweep import SweepResult, SweepStatus, sweep

__all__ = [
    "IQC",
    "ActuatorPeak",
    "DesignIterate",
    "DesignResult",
    "DesignStatus",
    "design",
    "actuator_peak",
    "Member",
    "MemberSearch",
    "BoundCheck",
    "MonteCarloResult",
    "PiecewiseSystem",
    "ResultCache",
    "Replay",
    "RunSamples",
    "WorstCase",
    "WorstCaseStatus",
    "SweepResult",
    "SweepStatus",
    "FieldSensitivity",
    "FieldStatus",
    "SensitivityResult",
    "SensitivityStatus",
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
    "extremal_members",
    "monte_carlo",
    "replay",
    "nominal_gain",
    "solve_rde",
    "search_members",
    "sensitivity",
    "string_stability",
    "sweep",
    "StringStabilityReport",
    "StringStabilityStatus",
    "worst_case",
    "worst_case_gain",
]
