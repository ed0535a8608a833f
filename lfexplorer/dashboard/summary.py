"""The dashboard's texts: what the bound and the study cover, what is running and how long it
should take, the values shown, and outcome messages with their remedies in the dashboard's
words.
"""

from __future__ import annotations

import math

from ..engine import Interface, rendered
from ..formation import ADVANCED_FIELDS, FIELDS, expected_seconds, field_value, quick_seconds
from ..montecarlo import BoundCheck
from .names import _defaults


def dashboard_message(outcome) -> str:
    """An outcome's message with its remedies in the words of the dashboard (what it offers:
    the sliders, or the command line for what it does not), from the one table
    :data:`lfexplorer.engine.remedies.WORDS`."""
    return rendered(outcome.message, outcome.remedies, Interface.DASHBOARD)


def _finite_gamma(analysis) -> float:
    gamma = getattr(analysis, "gamma", math.nan)
    return gamma if math.isfinite(gamma) else math.nan


def _worst_text(found, upper: float) -> str:
    """What the worst-case view says of :func:`lfexplorer.worst_case`'s member, against the
    bound ``upper`` [m] shown (the stored worst case may have been found beside another
    analysis of the same values)."""
    replay = found.replay
    started = "started from the bound's extremal signal" if found.starts else "from random members"
    gust = (
        "its own worst-case gust"
        if replay.gust_kind == "member worst case"
        else ("the analysis's worst-case gust")
    )
    text = (
        f"The worst member found by the member search ({found.search.evaluations} members "
        f"scored, {started}), driven by {gust}: ||δE(T)|| = {replay.final:.4f} m on the "
        f"nonlinear vehicles; its worst case on the linearized loop {found.linear:.4f} m"
    )
    if math.isfinite(upper):
        text += f", {100 * replay.final / upper:.1f} % of the bound"
    check = BoundCheck.of(upper, replay.final, found.linear)
    return f"{text}. {check.message[0].upper()}{check.message[1:]}."


def _actuators_text(peak, analysis) -> str:
    """The guaranteed rotor-command peak against the margin, for the summary's table."""
    if peak is None:
        return "computing ..." if analysis is not None and math.isfinite(analysis.gamma) else "-"
    return peak.summary() if math.isfinite(peak.peak) else "no bound certified"


def running_message(scenario) -> str:
    """ "running: the exact bound ... (... expect about 3 min on 2 cores)": what is computed and
    how long it is expected to take (:func:`~lfexplorer.formation.fields.expected_seconds`)."""
    vehicles = scenario.reduced().vehicles
    return (
        f"running: the exact bound of these values (a path of {vehicles} vehicles: expect "
        f"about {_duration(expected_seconds(vehicles))} on 2 cores)"
    )


def quick_message(scenario) -> str:
    """ "running: a quick first bound ... then the exact one (...)": the quick pass of a long
    path and how long each part is expected to take."""
    vehicles = scenario.reduced().vehicles
    return (
        f"running: a quick first bound of these values (a path of {vehicles} vehicles: expect "
        f"about {_duration(quick_seconds(vehicles))}), then the exact one (about "
        f"{_duration(expected_seconds(vehicles))} more) on 2 cores"
    )


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.1f} min"


def values_text(scenario) -> str:
    """The interface fields of ``scenario`` as "b = 0.2, tau_max = 0.5 s, ..."."""
    parts = []
    for name, field in FIELDS.items():
        symbol = field.text.split()[-1]
        unit = f" {field.unit}" if field.unit else ""
        parts.append(f"{symbol} = {getattr(scenario, name):g}{unit}")
    defaults = _defaults()
    for name, field in ADVANCED_FIELDS.items():  # only those moved from the paper's values
        value = field_value(scenario, name)
        if value != field_value(defaults, name):
            unit = f" {field.unit}" if field.unit else ""
            parts.append(f"{field.text} = {value:g}{unit}")
    parts.append(f"N = {scenario.vehicles} ({scenario.topology})")
    if scenario.wind != "leader":
        parts.append(f"wind on {scenario.wind} vehicles")
    if scenario.gust_model != "flat":
        parts.append(f"{scenario.turbulence} Dryden turbulence")
    if scenario.observed is not None:
        parts.append(f"observed follower {scenario.observed}")
    return ", ".join(parts)


def _metres(value: float) -> str:
    if math.isinf(value):
        return "none (inf)"
    return f"{value:.3f} m"
