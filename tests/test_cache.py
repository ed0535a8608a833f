"""The persistent cache, nested-set bounds, sweeps and killable background jobs."""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import time

import pytest

import lfexplorer as lf
from lfexplorer import background
from lfexplorer.cache import ResultCache, canonical, code_version
from lfexplorer.formation.nested import contains, nested_bound
from lfexplorer.sweep import parse_range, scenarios_along

#: A short horizon keeps every analysis to seconds; the delay keeps the cells.
BASE = dataclasses.replace(lf.paper_scenario(), horizon=4.0, max_delay=0.4)

pytestmark = pytest.mark.xdist_group("cache")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return ResultCache(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def larger(cache):
    """The analysis of a larger set: b = 0.22, tau_max = 0.4 s (stored)."""
    return cache.analysis(dataclasses.replace(BASE, bound=0.22))


def test_a_stored_analysis_is_read_back_for_the_same_rounded_values(cache, larger):
    again = dataclasses.replace(BASE, bound=0.22000000000000003)
    assert cache.has_analysis(again)
    began = time.perf_counter()
    read = cache.cached_analysis(again)
    assert time.perf_counter() - began < 2.0  # read, not recomputed (minutes of margin)
    assert read.gamma == larger.gamma and read.status == larger.status
    assert cache.cached_analysis(dataclasses.replace(BASE, bound=0.23)) is None
    assert code_version().startswith(lf.__version__ + "+")


def test_a_larger_set_bounds_a_smaller_one_at_once_and_validly(cache, larger):
    smaller = dataclasses.replace(BASE, bound=0.2, max_delay=0.2)
    found = cache.nested(smaller)
    assert found is not None and found.source.scenario.bound == 0.22
    assert "bound = 0.22" in found.message and "max_delay = 0.2" in found.message
    # Only the cells that meet [0, 0.2] are needed: at most the larger set's bound ...
    assert found.gamma <= larger.gamma
    assert found.gamma == max(c.bound for c in larger.cells if c.low < 0.2)
    # ... and at least the exact analysis of the smaller set (a valid bound cannot be below
    # the best this method certifies by more than that analysis's optimality gap).
    exact = lf.analyze(smaller)
    assert found.gamma >= exact.gamma * (1 - exact.optimality_gap) - 1e-9
    # No delay: the point at delay 0, the undelayed analysis.
    undelayed = nested_bound(larger, dataclasses.replace(BASE, bound=0.21, max_delay=0.0))
    assert undelayed.gamma == larger.undelayed.gamma


def test_a_set_that_is_not_larger_gives_no_bound(cache, larger):
    assert cache.nested(dataclasses.replace(BASE, bound=0.23)) is None
    assert not contains(larger.scenario, dataclasses.replace(BASE, bound=0.22, k_v=0.55))
    with pytest.raises(ValueError, match="contains"):
        nested_bound(larger, dataclasses.replace(BASE, bound=0.22, horizon=5.0))


def test_a_sweep_reads_what_is_stored_and_computes_the_rest(cache, larger):
    scenarios = scenarios_along(BASE, "bound", [0.22, 0.1])
    seen = []
    result = lf.sweep(scenarios, n_jobs=2, cache=cache, progress=lambda d, t: seen.append(d))
    assert result.status == "complete", result.message
    assert result.from_cache == (True, False)
    assert result.gammas[0] == larger.gamma
    assert result.gammas[1] < larger.gamma  # a smaller set (nested): a smaller bound
    assert cache.has_analysis(scenarios[1])
    assert seen[-1] == 2
    rows = result.rows()
    assert rows[1]["bound"] == 0.1 and rows[1]["bound_m"] == result.gammas[1]
    assert "1 from the cache, 1 computed" in result.message


def test_sweep_arguments_are_checked():
    with pytest.raises(TypeError, match=r"scenarios\[0\]"):
        lf.sweep([0.2])
    with pytest.raises(ValueError, match="backend"):
        lf.sweep([BASE], backend="mpi")
    assert parse_range("0.1:0.3:3") == pytest.approx([0.1, 0.2, 0.3])
    assert parse_range("0.1,0.25") == [0.1, 0.25]
    with pytest.raises(ValueError, match="start:stop:count"):
        parse_range("0.1:0.3")


def test_keys_are_rounded_scenarios():
    assert canonical(dataclasses.replace(BASE, k_v=0.30000000000000004)).k_v == 0.3
    with pytest.raises(TypeError, match="Scenario"):
        canonical({"bound": 0.2})


def _sleep_then(value, seconds):
    time.sleep(seconds)
    return value


def _fail():
    raise ValueError("b must be below 1")


def _children_pids(seconds):
    """Start two grandchildren (as an analysis's workers would) and wait."""
    import subprocess  # noqa: PLC0415

    kids = [subprocess.Popen(["sleep", str(seconds)]) for _ in range(2)]
    time.sleep(seconds)
    return [k.pid for k in kids]


def test_a_background_job_returns_fails_and_is_cancelled_with_its_workers():
    assert background.start(_sleep_then, 7, 0.0).result(timeout=60) == 7
    with pytest.raises(background.JobFailed, match="ValueError: b must be below 1"):
        background.start(_fail).result(timeout=60)
    job = background.start(_children_pids, 60)
    time.sleep(2.0)
    import psutil  # noqa: PLC0415

    grandchildren = psutil.Process(job.pid).children(recursive=True)
    assert len(grandchildren) == 2
    job.cancel()
    with pytest.raises(background.JobCancelled):
        job.result(timeout=10)
    gone, alive = psutil.wait_procs(grandchildren, timeout=10)
    assert not alive, "the job's own workers must stop with it"
    assert not psutil.pid_exists(job.pid) or psutil.Process(job.pid).status() == "zombie"
    assert os.getpid() != job.pid


def test_every_thread_waiting_on_a_job_gets_its_result():
    # Sessions share a job: one thread receives the outcome while the others see the pipe
    # closed; none of them may take that for a dead process.
    for value in range(6):
        job = background.start(_sleep_then, value, 0.3)
        outcomes = []

        def wait(job=job, outcomes=outcomes):
            try:
                outcomes.append(job.result(timeout=60))
            except background.JobFailed as error:
                outcomes.append(str(error))

        threads = [threading.Thread(target=wait) for _ in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert outcomes == [value] * 4


def _niceness():
    return os.getpriority(os.PRIO_PROCESS, 0)


def test_a_background_job_runs_at_the_niceness_asked_for():
    here = _niceness()
    assert background.start(_niceness, niceness=5).result(timeout=60) == min(19, here + 5)
    assert _niceness() == here
    with pytest.raises(ValueError, match="niceness"):
        background.start(_niceness, niceness=20)


def test_nested_bound_of_an_unbounded_source_is_not_a_bound(larger):
    unbounded = dataclasses.replace(larger, gamma=math.inf)
    assert not nested_bound(unbounded, dataclasses.replace(BASE, bound=0.2)).bounded
