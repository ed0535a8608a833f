"""Shared fixtures: the paper scenario's analyses are computed once per test process; a local
Dask cluster for the tests of the Dask backend."""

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


@pytest.fixture
def dask_client():
    """A Client of a local Dask cluster of two one-thread worker processes (closed after)."""
    import distributed  # noqa: PLC0415 (in the test extras)

    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        yield client
