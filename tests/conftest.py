"""Shared fixtures: the paper scenario's analyses are computed once per test process."""

import pytest

import lfexplorer as lf


@pytest.fixture(scope="session")
def paper_analysis():
    return lf.analyze(lf.paper_scenario())


@pytest.fixture(scope="session")
def paper_cover_analysis():
    """The paper scenario analysed with the delay cover IQC (the first release's analysis), over
    an 8 s horizon: the tests that use it need a cover certificate, not the 20 s figure, and
    it takes a third of the time."""
    return lf.analyze(lf.Scenario(delay_model="cover", horizon=8.0))
