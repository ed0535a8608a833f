"""The Monte-Carlo engine: sampling, the batched simulator against the reference simulator,
reproducibility across jobs and chunks, cancellation, the Dask backend and bad input."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer.engine.statespace import Realization
from lfexplorer.formation.uav.batch import grid_step, simulate_batch
from lfexplorer.formation.uav.simulate import Gust, simulate
from lfexplorer.montecarlo.linear_worst import member_worst_gusts
from lfexplorer.montecarlo.results import StudyStatus
from lfexplorer.montecarlo.sampling import (
    POLE_RANGE,
    draw_runs,
    run_generator,
    sample_deltas,
    step_forces,
)

SCENARIO = lf.paper_scenario()
STEP = grid_step(SCENARIO.horizon)


# Sampling --------------------------------------------------------------------------------------
def test_every_sampled_uncertainty_has_norm_exactly_b():
    deltas = sample_deltas([run_generator(3, r) for r in range(300)], 0.2)
    omega = np.concatenate([[0.0], np.logspace(-3, 4, 1500)])
    gains = np.linalg.norm(deltas.frequency_response(omega), ord=2, axis=(-2, -1))
    peak = gains.max(axis=1)
    assert np.all(peak <= 0.2 * (1 + 1e-12))
    assert np.all(peak >= 0.2 * (1 - 1e-12))
    assert set(np.unique(deltas.order)) == {1, 2, 3}
    for run in range(deltas.runs):
        order = deltas.order[run]
        assert np.all(np.linalg.eigvals(deltas.A[run]).real < 0)
        poles = deltas.poles[run]
        assert np.all((poles[:order] >= POLE_RANGE[0]) & (poles[:order] <= POLE_RANGE[1]))
        assert np.all(np.isnan(poles[order:]))
        # Unused padded states are decoupled.
        assert not np.any(deltas.B[run][order:]) and not np.any(deltas.C[run][:, order:])


def test_gusts_have_unit_energy_and_sit_on_the_grid():
    delays, _, gusts = draw_runs(SCENARIO, 0, 0, 200)
    assert delays.shape == (200, 1)
    assert np.all((delays >= 0) & (delays <= SCENARIO.max_delay))
    forces = step_forces(gusts, SCENARIO.horizon, STEP)
    energy = np.sum(forces**2, axis=(1, 2)) * STEP
    np.testing.assert_allclose(energy, 1.0, rtol=1e-12)
    for start, duration, _ in gusts:
        assert abs(start / STEP - round(start / STEP)) < 1e-9
        assert 0.2 - 1e-9 <= duration <= 5.0 + 1e-9
        assert start + duration <= SCENARIO.horizon + 1e-9


def test_samples_depend_only_on_seed_and_run_index():
    whole = draw_runs(SCENARIO, 7, 0, 30)
    piece = draw_runs(SCENARIO, 7, 10, 20)
    np.testing.assert_array_equal(whole[0][10:20], piece[0])
    np.testing.assert_array_equal(whole[1][0].D[10:20], piece[1][0].D)
    np.testing.assert_array_equal(whole[1][1].D[10:20], piece[1][1].D)
    np.testing.assert_array_equal(whole[2][10:20], piece[2])
    other = draw_runs(SCENARIO, 8, 0, 30)
    assert not np.array_equal(whole[0], other[0])


# Batched simulator against the reference -------------------------------------------------------
def _lti(deltas, run):
    order = int(deltas.order[run])
    return Realization(
        deltas.A[run][:order, :order],
        deltas.B[run][:order],
        deltas.C[run][:, :order],
        deltas.D[run],
    )


def _simulate_steps(gusts, delays, deltas):
    """The batched simulator on the members' step gusts."""
    forces = step_forces(gusts, SCENARIO.horizon, STEP)
    return simulate_batch(SCENARIO, forces, delays=delays, deltas=deltas)


def test_batched_simulator_matches_reference_with_delays():
    """Step gusts (the hardest input, on and off within 0.2 s) against solve_ivp with exact
    delays: within 5e-6 of the deviation's peak at the default step of 0.025 s (measured: up to
    1.7e-6, and 1e-7 at 0.0125 s; see the module docstring of lfexplorer.formation.uav.batch)."""
    delays, (leader, follower), gusts = draw_runs(SCENARIO, 1, 0, 5)
    delays[0] = 0.0  # include the undelayed case and the largest delay
    delays[1] = SCENARIO.max_delay
    batch = _simulate_steps(gusts, delays, (leader, follower))
    for run in range(5):
        start, duration, direction = gusts[run]
        reference = simulate(
            SCENARIO,
            Gust.unit(start, duration, direction),
            delay=delays[run, 0],
            leader_delta=_lti(leader, run),
            follower_delta=_lti(follower, run),
            t_eval=batch.times,
            rtol=1e-13,
            atol=1e-13,
        )
        peak = np.abs(reference.deviation).max()
        assert peak > 1e-3
        error = np.abs(reference.deviation - batch.deviation[run]).max()
        assert error <= 5e-6 * peak, (run, error / peak)


def test_member_worst_gust_is_unit_energy_and_predicts_the_nonlinear_run():
    delays, deltas, gusts = draw_runs(SCENARIO, 2, 0, 4)
    forces, gains = member_worst_gusts(
        SCENARIO.linearize(),
        deltas,
        delays,
        formation=SCENARIO.formation,
        observed=1,
        horizon=SCENARIO.horizon,
        step=STEP,
    )
    np.testing.assert_allclose(np.sum(forces**2, axis=(1, 2)) * STEP, 1.0, rtol=1e-12)
    run = simulate_batch(SCENARIO, forces, delays=delays, deltas=deltas)
    nonlinear = np.linalg.norm(run.final, axis=1)
    # Unit-energy gusts move the vehicles little: the linear prediction holds to a few %.
    np.testing.assert_allclose(nonlinear, gains, rtol=0.05)
    # A worst-case gust beats random step gusts on the same members.
    steps = _simulate_steps(gusts, delays, deltas)
    assert np.all(nonlinear >= np.linalg.norm(steps.final, axis=1))


# The study ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def study():
    return lf.monte_carlo(SCENARIO, runs=120, seed=5, n_jobs=2, chunk_size=40, disturbance="random")


def test_result_is_complete_and_consistent(study):
    assert study.status is StudyStatus.COMPLETE and not study.partial
    assert study.runs == 120 and study.requested_runs == 120
    np.testing.assert_array_equal(study.run_index, np.arange(120))
    norms = np.linalg.norm(study.deviation, axis=1)
    assert study.lower_bound == norms.max()
    assert study.worst_run == int(np.argmax(norms))
    assert study.history.shape == (120, study.times.size)
    np.testing.assert_allclose(study.history[:, -1], norms, rtol=1e-12)
    assert study.times[0] == 0.0 and math.isclose(study.times[-1], SCENARIO.horizon)
    assert np.all(study.history[:, 0] < 1e-12)  # everyone starts in formation
    assert study.samples.delay.shape == (120,) and study.samples.leader.runs == 120
    assert "120 of 120 runs" in study.message


def test_same_seed_same_result_whatever_jobs_and_chunks(study):
    again = lf.monte_carlo(
        SCENARIO, runs=120, seed=5, n_jobs=1, chunk_size=33, disturbance="random"
    )
    np.testing.assert_allclose(again.deviation, study.deviation, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(again.samples.delay, study.samples.delay)
    threads = lf.monte_carlo(
        SCENARIO, runs=120, seed=5, n_jobs=2, backend="threading", disturbance="random"
    )
    np.testing.assert_allclose(threads.deviation, study.deviation, rtol=0, atol=1e-12)


def test_progress_and_partial_results_are_reported_as_chunks_finish():
    calls, partial = [], []
    final = lf.monte_carlo(
        SCENARIO,
        runs=30,
        seed=1,
        n_jobs=1,
        chunk_size=10,
        progress=lambda d, t: calls.append((d, t)),
        on_partial=partial.append,
        disturbance="random",
    )
    assert calls == [(10, 30), (20, 30), (30, 30)]
    assert [p.runs for p in partial] == [10, 20, 30]
    assert partial[0].partial and not partial[-1].partial
    np.testing.assert_array_equal(partial[-1].deviation, final.deviation)


def test_cancel_returns_the_partial_result():
    cancel = threading.Event()

    def progress(done, total):
        cancel.set()

    result = lf.monte_carlo(
        SCENARIO,
        runs=60,
        seed=1,
        n_jobs=1,
        chunk_size=10,
        progress=progress,
        cancel=cancel,
        disturbance="random",
    )
    assert result.partial and result.status is StudyStatus.CANCELLED
    assert result.runs == 10 and result.requested_runs == 60
    assert result.message.startswith("cancelled")
    assert result.lower_bound == np.linalg.norm(result.deviation, axis=1).max()


def test_lower_bounds_never_exceed_the_upper_bound(paper_analysis):
    random = lf.monte_carlo(SCENARIO, runs=100, seed=0, n_jobs=2, disturbance="random")
    worst = lf.monte_carlo(
        SCENARIO, runs=100, seed=0, n_jobs=2, disturbance="worst-case", analysis=paper_analysis
    )
    assert random.lower_bound <= paper_analysis.gamma
    assert worst.lower_bound <= paper_analysis.gamma
    assert worst.lower_bound >= random.lower_bound
    assert set(worst.lower_bound_by_kind) == {"member worst case", "IQC worst case"}
    kinds = worst.samples.gust_kind
    assert np.count_nonzero(kinds == 2) == 10 and np.count_nonzero(kinds == 1) == 90
    assert np.all(np.isnan(worst.samples.gust_start))


def test_dask_local_cluster_gives_the_local_result(dask_client):
    local = lf.monte_carlo(SCENARIO, runs=40, seed=3, n_jobs=1, chunk_size=20, disturbance="random")
    remote = lf.monte_carlo(
        SCENARIO,
        runs=40,
        seed=3,
        chunk_size=20,
        backend="dask",
        scheduler=dask_client,
        disturbance="random",
    )
    by_address = lf.monte_carlo(
        SCENARIO,
        runs=40,
        seed=3,
        chunk_size=20,
        backend="dask",
        scheduler=dask_client.scheduler.address,
        disturbance="random",
    )
    np.testing.assert_allclose(remote.deviation, local.deviation, rtol=0, atol=1e-12)
    np.testing.assert_allclose(by_address.deviation, local.deviation, rtol=0, atol=1e-12)
    assert remote.backend == "dask"


# Bad input ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("options", "error", "match"),
    [
        ({"runs": 0}, ValueError, r"runs must be an integer in \[1, inf\]; got 0"),
        ({"runs": 2.5}, TypeError, "runs must be an integer"),
        ({"chunk_size": 0}, ValueError, r"chunk_size must be an integer in \[1, inf\]; got 0"),
        ({"backend": "spark"}, ValueError, "backend must be one of 'loky', 'threading', 'dask'"),
        ({"n_jobs": 0}, ValueError, "n_jobs must be a positive number of processes or negative"),
        ({"seed": -1}, ValueError, "seed must be an integer in"),
        ({"disturbance": "gusty"}, ValueError, "disturbance must be one of"),
        ({"max_step": 0.0}, ValueError, "max_step must be a positive number of seconds"),
    ],
)
def test_bad_input_is_named(options, error, match):
    with pytest.raises(error, match=match):
        lf.monte_carlo(SCENARIO, **{"runs": 10, **options})


def test_unreachable_scheduler_fails_fast_with_a_clear_error():
    began = time.perf_counter()
    with pytest.raises(ConnectionError, match="could not reach the Dask scheduler at"):
        lf.monte_carlo(
            SCENARIO, runs=10, backend="dask", scheduler="tcp://127.0.0.1:9", disturbance="random"
        )
    assert time.perf_counter() - began < 30


def test_dask_without_a_scheduler_says_what_is_missing():
    with pytest.raises(ValueError, match="backend='dask' needs scheduler="):
        lf.monte_carlo(SCENARIO, runs=10, backend="dask", disturbance="random")


def test_not_a_scenario_is_a_type_error():
    with pytest.raises(TypeError, match="scenario must be an lfexplorer.Scenario"):
        lf.monte_carlo("paper", runs=10, disturbance="random")
