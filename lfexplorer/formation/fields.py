"""The scenario fields an interface exposes: one registry for the dashboard, the CLI and sweeps.

Each :class:`Field` names a :class:`~lfexplorer.formation.scenario.Scenario` attribute with the
range the dashboard's slider allows, its step and unit. The core accepts wider values (see
``Scenario``'s docstring); the interfaces warn outside these ranges, where the analysis was
never measured to be quick.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Field:
    """One numeric scenario field.

    Attributes
    ----------
    name : str
        The ``Scenario`` attribute.
    low, high : float
        The range interfaces offer (``high`` excluded when ``open_high``).
    step : float
        The dashboard slider's step (and the sweep's neighbour spacing).
    unit : str
        Unit ('' if none).
    text : str
        Human label, e.g. "uncertainty bound b".
    nested : bool
        True when a larger value gives a larger uncertainty set (b, tau_max): a bound for a
        larger value is then a valid bound for a smaller one.
    open_high : bool
        The upper end is excluded (b < 0.6 keeps the loop well clear of 1).
    """

    name: str
    low: float
    high: float
    step: float
    unit: str
    text: str
    nested: bool = False
    open_high: bool = False

    @property
    def label(self) -> str:
        """``"text [unit]"`` (or the text alone without a unit)."""
        return f"{self.text} [{self.unit}]" if self.unit else self.text

    def allows(self, value: float) -> bool:
        """Whether ``value`` lies in the range interfaces offer."""
        above = value < self.high if self.open_high else value <= self.high
        return self.low <= value and above

    def range_text(self) -> str:
        """``"[low, high]"`` or ``"[low, high)"``."""
        close = ")" if self.open_high else "]"
        return f"[{self.low:g}, {self.high:g}{close}"


#: The numeric scenario fields, in the order the dashboard shows them.
FIELDS = {
    field.name: field
    for field in (
        Field("bound", 0.0, 0.6, 0.01, "", "uncertainty bound b", nested=True, open_high=True),
        Field("max_delay", 0.0, 1.5, 0.05, "s", "delay margin tau_max", nested=True),
        Field("horizon", 2.0, 40.0, 1.0, "s", "horizon T"),
        Field("k_v", 0.05, 2.0, 0.05, "1/s", "speed gain K_v"),
        Field("k_omega", 0.05, 2.0, 0.05, "rad/(s m)", "turn gain K_omega"),
        Field("separation", 0.5, 10.0, 0.1, "m", "separation d_ref"),
        Field("bearing_deg", -80.0, 80.0, 1.0, "deg", "bearing phi_ref"),
    )
}

#: Formation choices beside the numbers: vehicle count (low, high) and topologies. The count
#: stops at 6: the analysis of a larger formation takes minutes (a chain of 5: 93 s).
FORMATION_CHOICES = {"vehicles": (2, 6), "topology": ("chain", "star")}
FORMATION_FIELDS = tuple(FORMATION_CHOICES)

#: The fields that define a scenario for the interfaces (numbers, then formation choices).
SCENARIO_FIELDS = (*FIELDS, *FORMATION_FIELDS)


def out_of_range(values: dict) -> list[str]:
    """Messages for the ``values`` (field name -> value) outside the interfaces' ranges."""
    messages = []
    for name, value in values.items():
        if name in FIELDS and not FIELDS[name].allows(float(value)):
            field = FIELDS[name]
            messages.append(
                f"{name}={value:g} is outside the range {field.range_text()} the dashboard "
                f"offers for the {field.text}"
            )
        elif name == "vehicles":
            low, high = FORMATION_CHOICES["vehicles"]
            if not low <= int(value) <= high:
                messages.append(
                    f"vehicles={value} is outside the range [{low}, {high}] the dashboard offers"
                )
    return messages
