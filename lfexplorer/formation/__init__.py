"""The leader-follower formation on the engine: the vehicles and simulators (:mod:`.uav`), the
scenario and its analysis policy (:mod:`.scenario`, with :mod:`.cascade` for warm starts), the
scenario fields interfaces expose (:mod:`.fields`), link delays as exact time shifts
(:mod:`.shift`), delay cells (:mod:`.cells`) and the bound they give (:mod:`.shifted_bound`),
bounds of containing sets (:mod:`.nested`) and the formation's certificates
(:mod:`.certificate`). What the other layers use is exported here: they import from
``lfexplorer.formation``, never from its modules (``tests/test_layers.py`` checks it).
"""

from .actuators import ActuatorPeak, actuator_peak
from .analysis import (
    BUDGET_VEHICLES,
    CHAIN_EVALUATIONS,
    START_OPTIONS,
    FormationAnalysis,
    analyze,
    recertify,
)
from .cells import cover_delays
from .certificate import verify_formation_certificate
from .cover import DelayCell, DelayCover, DelayPoint
from .fields import (
    ADVANCED_FIELDS,
    ALL_FIELDS,
    FIELDS,
    FORMATION_CHOICES,
    FORMATION_FIELDS,
    LIMIT_FIELDS,
    MEANINGS,
    PARAMETER_MEANINGS,
    Meaning,
    differs_in_numbers_only,
    expected_seconds,
    field_value,
    out_of_range,
    quick_seconds,
    replace_fields,
)
from .ladder import next_start
from .nested import NESTED_FIELDS, NestedBound, best_nested
from .scenario import Scenario, paper_scenario
from .shift import ShiftedFormation, ShiftNotExact, shift_preconditions, shifted_formation
from .shifted_bound import ShiftedBound, shifted_bound
from .uav.batch import (
    MAX_STEP,
    grid_step,
    saturated,
    saturation_margin,
    simulate_batch,
    stable_step,
)
from .uav.dynamics import ANGLES, MAX_ORDER, STATES, mixer
from .uav.turbulence import filtered_forces, white_inputs

__all__ = [
    "ADVANCED_FIELDS",
    "ALL_FIELDS",
    "ANGLES",
    "BUDGET_VEHICLES",
    "CHAIN_EVALUATIONS",
    "FIELDS",
    "FORMATION_CHOICES",
    "FORMATION_FIELDS",
    "LIMIT_FIELDS",
    "MAX_ORDER",
    "MAX_STEP",
    "MEANINGS",
    "NESTED_FIELDS",
    "PARAMETER_MEANINGS",
    "START_OPTIONS",
    "STATES",
    "ActuatorPeak",
    "DelayCell",
    "DelayCover",
    "DelayPoint",
    "FormationAnalysis",
    "Meaning",
    "NestedBound",
    "Scenario",
    "ShiftedBound",
    "ShiftedFormation",
    "ShiftNotExact",
    "actuator_peak",
    "analyze",
    "best_nested",
    "cover_delays",
    "differs_in_numbers_only",
    "expected_seconds",
    "field_value",
    "filtered_forces",
    "grid_step",
    "mixer",
    "next_start",
    "out_of_range",
    "paper_scenario",
    "quick_seconds",
    "recertify",
    "replace_fields",
    "saturated",
    "saturation_margin",
    "shift_preconditions",
    "shifted_bound",
    "shifted_formation",
    "simulate_batch",
    "stable_step",
    "verify_formation_certificate",
    "white_inputs",
]
