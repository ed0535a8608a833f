"""The leader-follower formation on the engine: the vehicles and simulators (:mod:`.uav`), the
scenario and its analysis policy (:mod:`.scenario`, with :mod:`.cascade` for warm starts), the
scenario fields interfaces expose (:mod:`.fields`), link delays as exact time shifts
(:mod:`.shift`), delay cells (:mod:`.cells`) and the bound they give (:mod:`.shifted_bound`),
bounds of containing sets (:mod:`.nested`) and the formation's certificates
(:mod:`.certificate`).
"""

from .cells import cover_delays
from .cover import DelayCell, DelayCover, DelayPoint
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
