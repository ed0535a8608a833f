"""Shared fixtures: the paper scenario's analysis is computed once per test process."""

import pytest

import lfexplorer as lf


@pytest.fixture(scope="session")
def paper_analysis():
    return lf.analyze(lf.paper_scenario())
