"""Shared fixtures: the paper scenario's analyses are computed once per test process."""

import pytest

import lfexplorer as lf


@pytest.fixture(scope="session")
def paper_analysis():
    return lf.analyze(lf.paper_scenario())


@pytest.fixture(scope="session")
def paper_cover_analysis():
    """The paper scenario analysed with the delay cover IQC (the first release's analysis)."""
    return lf.analyze(lf.Scenario(delay_model="cover"))
