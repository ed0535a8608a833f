"""The dashboard parameters' names: which parameter is which scenario field, and the ones that
key a restart.
"""

from __future__ import annotations

import logging

import param

from ..formation import (
    ADVANCED_FIELDS,
    FIELDS,
    FORMATION_FIELDS,
    Scenario,
    field_value,
    paper_scenario,
)

#: The fields the dashboard's design moves (its sliders and advanced sliders).
DESIGN_FIELDS = ("k_v", "k_omega", "controller.velocity", "controller.velocity_integral")


def _offered(name: str) -> tuple[float, float]:
    """The range the dashboard offers for a numeric field (the registry's)."""
    return FIELDS[name].low, FIELDS[name].high


def _defaults() -> Scenario:
    return paper_scenario()


#: The dashboard's parameter of each advanced field (``controller_velocity`` for
#: ``controller.velocity``).
ADVANCED_PARAMETERS = {field.parameter: name for name, field in ADVANCED_FIELDS.items()}


def _advanced(name: str) -> param.Number:
    """The dashboard parameter of advanced field ``name``: the paper's value, the offered
    range."""
    field = ADVANCED_FIELDS[name]
    return param.Number(
        field_value(_defaults(), name), bounds=(field.low, field.high), doc=field.label
    )


#: The numeric parameters of the restart key (the sliders', then the advanced ones), in the
#: order of :data:`~lfexplorer.formation.fields.ALL_FIELDS`.
NUMBER_PARAMETERS = (*FIELDS, *ADVANCED_PARAMETERS)
#: The formation choices of the restart key, after the numeric fields.
CHOICE_NAMES = (*FORMATION_FIELDS, "observed")

#: The dashboard's log (values changed, results shown, jobs that failed).
LOG = logging.getLogger("lfexplorer.dashboard")
