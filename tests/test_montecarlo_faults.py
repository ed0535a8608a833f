"""Faults lose nothing: a Monte-Carlo worker process that dies (killed, out of memory) costs
only its chunk, which is run again with the same seeds; a chunk that kills its worker every
time leaves a result that holds the other runs and says how many are missing."""

from __future__ import annotations

import functools
import os
import signal

import numpy as np
import psutil
import pytest

import lfexplorer as lf
from lfexplorer.formation.uav.batch import grid_step
from lfexplorer.montecarlo import assembly, parallel
from lfexplorer.montecarlo import study as montecarlo

SCENARIO = lf.Scenario(horizon=2.0)
RUNS, CHUNK = 60, 10


@pytest.fixture(scope="module")
def calm():
    """The undisturbed study (in this process)."""
    return lf.monte_carlo(
        SCENARIO, runs=RUNS, seed=4, n_jobs=1, chunk_size=CHUNK, disturbance="random"
    )


def _loky_workers() -> list[psutil.Process]:
    return [
        child
        for child in psutil.Process().children(recursive=True)
        if any("popen_loky" in part for part in child.cmdline())
    ]


def test_a_killed_worker_costs_only_its_chunk(calm):
    killed = []

    def progress(done, total):
        if not killed:  # after the first chunk: SIGKILL a worker while others are pending
            victim = _loky_workers()[0]
            os.kill(victim.pid, signal.SIGKILL)
            killed.append(victim.pid)

    result = lf.monte_carlo(
        SCENARIO,
        runs=RUNS,
        seed=4,
        n_jobs=2,
        chunk_size=CHUNK,
        progress=progress,
        disturbance="random",
    )
    assert killed
    assert result.status == "complete" and not result.partial
    # The victim may have been between chunks (then nothing is lost and nothing is re-run):
    # the re-run and its message are pinned down deterministically by the next test.
    np.testing.assert_array_equal(result.run_index, np.arange(RUNS))
    np.testing.assert_array_equal(result.samples.delay, calm.samples.delay)
    np.testing.assert_allclose(result.deviation, calm.deviation, rtol=0, atol=1e-12)
    assert result.lower_bound == pytest.approx(calm.lower_bound, abs=1e-12)


def _deadly(chunk, start, stop):
    """A chunk that kills its worker process whenever it holds the last run."""
    if stop == RUNS:
        os.kill(os.getpid(), signal.SIGKILL)
    return chunk(start, stop)


def _killed_once(marker, chunk, start, stop):
    """A chunk that kills its worker the first time any chunk runs (a marker file)."""
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return chunk(start, stop)
    os.kill(os.getpid(), signal.SIGKILL)
    raise AssertionError("unreachable")


def _study_chunk(seed: int):
    step = grid_step(SCENARIO.horizon)
    return functools.partial(
        montecarlo._simulate_chunk,
        SCENARIO,
        seed,
        total=RUNS,
        disturbance="random",
        iqc_signal=None,
        step=step,
        stride=max(1, round(SCENARIO.horizon / step) // 200),
    )


def _run(chunk):
    bounds = montecarlo.chunk_bounds(RUNS, 2, CHUNK)
    parts, failure, rerun = montecarlo.run_phases(
        [(bounds, lambda: chunk)], 2, None, None, None, None, RUNS, lambda parts: None
    )
    result = assembly.assembled(
        SCENARIO, 4, RUNS, "random", parts, 1.0, CHUNK, 2, "loky", failure, rerun
    )
    return result, rerun


def test_a_chunk_that_kills_its_worker_once_is_run_again(calm, tmp_path):
    chunk = functools.partial(_killed_once, str(tmp_path / "killed"), _study_chunk(4))
    result, rerun = _run(chunk)
    assert (tmp_path / "killed").exists() and rerun >= 1
    assert result.status == "complete"
    assert f"{rerun} chunks run again after worker processes died" in result.message
    np.testing.assert_allclose(result.deviation, calm.deviation, rtol=0, atol=1e-12)


def test_a_chunk_that_always_kills_its_worker_leaves_the_others(calm):
    result, _ = _run(functools.partial(_deadly, _study_chunk(4)))
    assert result.status == "incomplete" and result.partial
    missing = RUNS - result.runs
    assert 0 < result.runs and missing >= CHUNK and RUNS - 1 not in result.run_index
    assert result.message.startswith(
        f"incomplete: {missing} of {RUNS} runs are missing: worker processes died in each of "
        f"{parallel.ATTEMPTS} attempts"
    )
    assert "TerminatedWorkerError" in result.message
    # What finished is what the undisturbed study computed for those runs.
    kept = np.isin(calm.run_index, result.run_index)
    np.testing.assert_allclose(result.deviation, calm.deviation[kept], rtol=0, atol=1e-12)
    norms = np.linalg.norm(result.deviation, axis=1)
    assert result.lower_bound == norms.max()
