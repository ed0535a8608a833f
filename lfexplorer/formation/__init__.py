"""The formation's analysis policy built on the engine: link delays as exact time shifts
(:mod:`.shift`), delay cells (:mod:`.cells`) and the bound they give (:mod:`.shifted_bound`).

The vehicle model, the scenario and the simulators are still in ``lfexplorer.uav`` and
``lfexplorer.scenario``.
"""

from .cells import DelayCell, DelayCover, DelayPoint, cover_delays
from .shift import ShiftedFormation, ShiftNotExact, shift_preconditions, shifted_formation
from .shifted_bound import ShiftedBound, shifted_bound

__all__ = [
    "DelayCell",
    "DelayCover",
    "DelayPoint",
    "ShiftNotExact",
    "ShiftedBound",
    "ShiftedFormation",
    "cover_delays",
    "shift_preconditions",
    "shifted_bound",
    "shifted_formation",
]
