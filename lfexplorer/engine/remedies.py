"""What to try when an analysis gives no bound or a loose one, as data.

An outcome (a :class:`~lfexplorer.engine.results.WorstCaseGainResult`, and the formation's
results built on it) lists its :class:`Remedy` members in ``remedies``. Its ``message`` names
each remedy in the Python API's words (:meth:`Remedy.words`); every interface says the same
remedy in its own words from the one table :data:`WORDS` (a command-line option, a slider),
with :func:`rendered`. No interface reads the advice out of the prose: rewording a remedy
here rewords it in the message and in every interface at once.
"""

from __future__ import annotations

from enum import Enum, StrEnum


class Interface(StrEnum):
    """Who shows a message: the Python API, the command line or the dashboard."""

    PYTHON = "python"
    CLI = "cli"
    DASHBOARD = "dashboard"


class Remedy(Enum):
    """One thing a user can change to get a bound, or a tighter one."""

    MORE_EVALUATIONS = "more evaluations"
    NEARBY_MULTIPLIERS = "multipliers of a nearby case"
    LARGER_GAP = "a larger optimality gap"
    OTHER_OPTIMIZER = "another optimizer"
    OTHER_BASIS = "another IQC basis"
    RICHER_IQCS = "richer IQCs"
    LESS_UNCERTAINTY = "less uncertainty"
    SHORTER_HORIZON = "a shorter horizon"
    COVER_DELAYS = "the delay cover IQC"
    SECOND_ORDER_BASIS = "a second-order IQC basis"

    def words(self, *, interface: Interface = Interface.PYTHON) -> str:
        """This remedy as ``interface`` says it (an imperative phrase)."""
        return WORDS[self][interface]


#: A warm start is offered by the Python API only: the CLI and the dashboard say so alike.
_PYTHON_ONLY_MULTIPLIERS = (
    "start from the multipliers of a nearby case (Python API only: "
    "lfexplorer.analyze(..., initial_multipliers=...))"
)

#: Each remedy in the words of each interface. The Python words are the ones the library's
#: messages contain; the others replace them where the message is shown.
WORDS: dict[Remedy, dict[Interface, str]] = {
    Remedy.MORE_EVALUATIONS: {
        Interface.PYTHON: "raise max_evaluations=",
        Interface.CLI: "raise --max-evaluations (default {max_evaluations})",
        Interface.DASHBOARD: (
            "run 'lfexplorer analyze' with a larger --max-evaluations (the dashboard runs the "
            "default analysis)"
        ),
    },
    Remedy.NEARBY_MULTIPLIERS: {
        Interface.PYTHON: "start from initial_multipliers= of a nearby case",
        Interface.CLI: _PYTHON_ONLY_MULTIPLIERS,
        Interface.DASHBOARD: _PYTHON_ONLY_MULTIPLIERS,
    },
    Remedy.LARGER_GAP: {
        Interface.PYTHON: "accept a larger gap with optimality=",
        Interface.CLI: "accept a larger gap with --optimality (default {optimality:g})",
        Interface.DASHBOARD: "accept a larger gap ('lfexplorer analyze --optimality')",
    },
    Remedy.OTHER_OPTIMIZER: {
        Interface.PYTHON: "try another optimizer=",
        Interface.CLI: "try another --optimizer",
        Interface.DASHBOARD: "try another optimizer ('lfexplorer analyze --optimizer')",
    },
    Remedy.OTHER_BASIS: {
        Interface.PYTHON: "try another IQC basis",
        Interface.CLI: "try another IQC basis (--basis-order, --basis-pole)",
        Interface.DASHBOARD: (
            "try another IQC basis ('lfexplorer analyze --basis-order / --basis-pole')"
        ),
    },
    Remedy.RICHER_IQCS: {
        Interface.PYTHON: "enrich the IQCs (higher basis_order, second-order delay cover)",
        Interface.CLI: "enrich the IQCs (a higher --basis-order, or --delay-cover second)",
        Interface.DASHBOARD: (
            "enrich the IQCs ('lfexplorer analyze' with a higher --basis-order, or "
            "--delay-cover second)"
        ),
    },
    Remedy.LESS_UNCERTAINTY: {
        Interface.PYTHON: "reduce the uncertainty",
        Interface.CLI: "reduce the uncertainty (--bound, --max-delay)",
        Interface.DASHBOARD: "reduce the uncertainty (the sliders b and tau_max)",
    },
    Remedy.SHORTER_HORIZON: {
        Interface.PYTHON: "shorten the horizon",
        Interface.CLI: "shorten the horizon (--horizon)",
        Interface.DASHBOARD: "shorten the horizon (the slider T)",
    },
    Remedy.COVER_DELAYS: {
        Interface.PYTHON: "try delay_model='cover'",
        Interface.CLI: "try --delay-model cover",
        Interface.DASHBOARD: "try the delay cover IQC ('lfexplorer analyze --delay-model cover')",
    },
    Remedy.SECOND_ORDER_BASIS: {
        Interface.PYTHON: "try basis_order=2 or another basis_pole",
        Interface.CLI: "try --basis-order 2 or another --basis-pole",
        Interface.DASHBOARD: ("try 'lfexplorer analyze --basis-order 2' or another --basis-pole"),
    },
}


def advice(*remedies: Remedy) -> str:
    """The remedies as one phrase in the Python API's words: "a", "a or b", "a, b, or c"."""
    words = [remedy.words() for remedy in remedies]
    if len(words) <= 2:
        return " or ".join(words)
    return ", ".join(words[:-1]) + ", or " + words[-1]


def merged(*groups: tuple[Remedy, ...]) -> tuple[Remedy, ...]:
    """The remedies of several outcomes in order, each once."""
    return tuple(dict.fromkeys(remedy for group in groups for remedy in group))


def rendered(
    message: str,
    remedies: tuple[Remedy, ...],
    interface: Interface,
    **defaults,
) -> str:
    """``message`` with each of its declared ``remedies`` in the words of ``interface``.

    Parameters
    ----------
    message : str
        An outcome's message (the Python API's words).
    remedies : tuple of Remedy
        The outcome's ``remedies``: the ones its message names.
    interface : Interface
    **defaults
        Values the interface's words quote (the CLI's ``max_evaluations`` and ``optimality``
        defaults).
    """
    for remedy in remedies:
        message = message.replace(
            remedy.words(), remedy.words(interface=interface).format(**defaults)
        )
    return message
