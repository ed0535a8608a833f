"""Remedies as data: one table of words per interface, declared by the outcomes that name them."""

from __future__ import annotations

import re
from pathlib import Path

import lfexplorer as lf
from lfexplorer.engine.analysis import ANALYSIS_DEFAULTS
from lfexplorer.engine.examples import actuator_delay_loop
from lfexplorer.engine.remedies import WORDS, Interface, Remedy, advice, merged, rendered

PACKAGE = Path(lf.__file__).parent


def test_every_remedy_has_words_in_every_interface():
    assert set(WORDS) == set(Remedy)
    for remedy, words in WORDS.items():
        assert set(words) == set(Interface), remedy
        for interface in (Interface.CLI, Interface.DASHBOARD):
            # The interfaces' words name options or controls, not Python keywords (but where
            # they say that only the Python API offers it).
            said = re.sub(r"\(Python API only: .*\)$", "", words[interface])
            assert not re.search(r"\b[a-z]+(_[a-z]+)+=", said), (remedy, interface)


def test_advice_joins_the_remedies():
    one, two, three = Remedy.MORE_EVALUATIONS, Remedy.OTHER_OPTIMIZER, Remedy.SHORTER_HORIZON
    assert advice(one) == "raise max_evaluations="
    assert advice(one, two) == "raise max_evaluations= or try another optimizer="
    assert advice(one, two, three) == (
        "raise max_evaluations=, try another optimizer=, or shorten the horizon"
    )
    assert merged((one, two), (two, three)) == (one, two, three)


def test_rendered_rewords_the_declared_remedies_only():
    message = f"loose: {advice(Remedy.MORE_EVALUATIONS, Remedy.LESS_UNCERTAINTY)}"
    cli = rendered(message, (Remedy.MORE_EVALUATIONS,), Interface.CLI, max_evaluations=7)
    assert cli == "loose: raise --max-evaluations (default 7) or reduce the uncertainty"
    assert rendered(message, (), Interface.DASHBOARD) == message


def test_messages_are_written_with_the_table():
    """No module but the table spells a remedy's Python words: a message names a remedy
    through :func:`advice`, so rewording one rewords it everywhere."""
    table = PACKAGE / "engine" / "remedies.py"
    for path in PACKAGE.rglob("*.py"):
        if path == table:
            continue
        text = path.read_text()
        for remedy in Remedy:
            assert remedy.words() not in text, (path.name, remedy)


def test_a_loose_bound_declares_the_remedies_its_message_names():
    result = lf.worst_case_gain(actuator_delay_loop(), 5.0, max_evaluations=1, starts=1)
    assert result.status == lf.Status.STOPPED_EARLY, result.message
    assert result.remedies
    for remedy in result.remedies:
        assert remedy.words() in result.message
    cli = rendered(result.message, result.remedies, Interface.CLI, **ANALYSIS_DEFAULTS)
    assert "max_evaluations=" not in cli and "--max-evaluations" in cli
