"""Several optimizer starts: the best verified bound wins, whatever the number of processes."""

import os
import time

import numpy as np
import psutil
import pytest

import lfexplorer as lf
from lfexplorer.engine import starts
from lfexplorer.engine.examples import actuator_delay_loop


@pytest.fixture(scope="module")
def loop():
    return actuator_delay_loop(bound=0.2, max_delay=0.3)


def test_result_does_not_depend_on_processes(loop):
    alone = lf.worst_case_gain(loop, 10.0, starts=2, n_jobs=1)
    pooled = lf.worst_case_gain(loop, 10.0, starts=2, n_jobs=2)
    assert alone.start_gammas == pooled.start_gammas
    assert alone.gamma == pooled.gamma
    for label, X in alone.multipliers.items():
        np.testing.assert_array_equal(X, pooled.multipliers[label])


def test_best_start_is_reported_with_totals(loop):
    single = lf.worst_case_gain(loop, 10.0, starts=1)
    double = lf.worst_case_gain(loop, 10.0, starts=2, n_jobs=2)
    assert single.start_gammas == (single.gamma,)
    assert double.start_gammas[0] == single.gamma  # the first start is the same run
    assert double.gamma == min(double.start_gammas)
    assert double.riccati_solves > single.riccati_solves
    assert "best of 2 optimizer starts" in double.message
    assert single.nominal_gamma <= double.gamma <= single.gamma


@pytest.mark.parametrize(
    ("option", "value", "text"),
    [
        ("starts", 0, r"starts must be an integer in \[1, 4\]; got 0"),
        ("starts", 5, r"starts must be an integer in \[1, 4\]; got 5"),
        ("n_jobs", 0, "n_jobs must be a positive number of processes or negative .* got 0"),
        ("n_jobs", 1.5, "n_jobs must be a positive number of processes or negative .* got 1.5"),
    ],
)
def test_bad_options(loop, option, value, text):
    with pytest.raises(ValueError, match=text):
        lf.worst_case_gain(loop, 10.0, **{option: value})


def test_the_pool_of_the_starts_does_not_outlive_its_use(monkeypatch):
    """Its idle workers exit after POOL_IDLE_SECONDS (no process kept for ever)."""
    monkeypatch.setattr(starts, "POOL_IDLE_SECONDS", 1)
    monkeypatch.setattr(starts, "_POOL", {})
    worker = starts.renew_pool(1).submit(os.getpid).result()
    assert psutil.pid_exists(worker)
    deadline = time.monotonic() + 30
    while psutil.pid_exists(worker) and time.monotonic() < deadline:
        try:
            if psutil.Process(worker).status() == psutil.STATUS_ZOMBIE:
                break
        except psutil.NoSuchProcess:
            break
        time.sleep(0.2)
    alive = psutil.pid_exists(worker) and psutil.Process(worker).status() != psutil.STATUS_ZOMBIE
    assert not alive
    starts._POOL["executor"].shutdown(wait=True)
