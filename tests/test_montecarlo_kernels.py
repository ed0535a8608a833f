"""The fast Monte-Carlo engine computes what the reference functions compute: the compiled
right-hand side against lfexplorer.formation.uav.dynamics, the batched sampling against the per-run
one (to the bit), the worst-gust kernel's matrix powers against repeated products, and the chunk
schedule and time grid (properties over random sizes: small first chunks, every run once,
whole steps; results independent of the chunking)."""

from __future__ import annotations

import numpy as np
import psutil
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import ortho_group

import lfexplorer as lf
from lfexplorer.formation.uav.batch import STATES, WIDTH, _systems, grid_step
from lfexplorer.formation.uav.dynamics import rotor_commands, vehicle_rhs
from lfexplorer.formation.uav.formation_law import formation_reference, transmitted
from lfexplorer.formation.uav.kernel import derivative, model_arrays
from lfexplorer.montecarlo.linear_worst import _powers_applied
from lfexplorer.montecarlo.parallel import FIRST_CHUNK, MAX_CHUNK, chunk_bounds
from lfexplorer.montecarlo.results import Check
from lfexplorer.montecarlo.sampling import (
    DeltaSamples,
    _haar_orthogonal,
    draw_delta,
    draw_runs,
    realize_deltas,
    run_generator,
    sample_delta,
)


def _reference_rhs(scenario, deltas, z, push):
    """The batch derivative (WIDTH, N, runs) from the per-vehicle reference functions."""
    form, trim = scenario.formation, scenario.trim()
    out = np.empty_like(z)
    for i in range(scenario.vehicles):
        x, xi = z[:STATES, i].T, z[STATES:, i].T  # (runs, 18), (runs, 3)
        if i == 0:
            reference = np.broadcast_to(scenario.leader_reference(), (x.shape[0], 4))
            force = push.T
        else:
            separation, bearing = form.geometry(i)
            reference = formation_reference(
                transmitted(z[:STATES, form.parent(i)].T),
                x,
                separation=separation,
                bearing=bearing,
                k_v=scenario.k_v,
                k_omega=scenario.k_omega,
            )
            force = np.zeros((x.shape[0], 2))
        commands = rotor_commands(x, reference, scenario.vehicle, scenario.controller)
        v = commands - trim.commands
        delta = deltas[i]
        w = np.einsum("rij,rj->ri", delta.C, xi) + np.einsum("rij,rj->ri", delta.D, v)
        xdot, _ = vehicle_rhs(
            x,
            reference,
            w,
            force * scenario.vehicle.mass,
            scenario.vehicle,
            scenario.controller,
            scenario.speed,
            commands=commands,
        )
        out[:STATES, i] = xdot.T
        out[STATES:, i] = (
            np.einsum("rij,rj->ri", delta.A, xi) + np.einsum("rij,rj->ri", delta.B, v)
        ).T
    return out


@pytest.mark.parametrize(
    "scenario",
    [lf.paper_scenario(), lf.Scenario(vehicles=3), lf.Scenario(vehicles=4, topology="star")],
    ids=["pair", "chain of 3", "star of 4"],
)
def test_batched_right_hand_side_is_the_reference_dynamics(scenario):
    runs = 7
    rng = np.random.default_rng(1)
    _, deltas, _ = draw_runs(scenario, 2, 0, runs)
    N = scenario.vehicles
    z = np.zeros((WIDTH, N, runs))
    z[:STATES] = scenario.trim().vehicles.T[:, :, None]
    # Well away from trim: angles of ~0.3 rad, velocities of ~1 m/s, thrusts of ~0.5 N.
    z += rng.normal(size=z.shape) * np.r_[[1.0] * 6, [0.3] * 6, [0.5] * 6, [0.1] * 3][:, None, None]
    push = rng.normal(size=(2, runs))
    model, systems = model_arrays(scenario), _systems(deltas)
    scratch = (np.empty((N, 4)), np.empty((N, 6)), np.empty(7), np.empty((N, 4)))
    got = np.empty_like(z)
    for run in range(runs):  # the compiled right-hand side takes one run: (N, WIDTH)
        state = np.ascontiguousarray(z[:, :, run].T)
        out = np.empty_like(state)
        leader_push = np.ascontiguousarray(push[None, :, run])  # (1, 2): on the leader
        derivative(state, leader_push, systems[run], model, scratch, out)
        got[:, :, run] = out.T
    expected = _reference_rhs(scenario, deltas, z, push)
    scale = np.abs(expected).max(axis=(1, 2), keepdims=True) + 1.0
    np.testing.assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-13)


def test_batched_sampling_is_the_per_run_sampling_to_the_bit():
    rngs = [run_generator(6, r) for r in range(120)]
    one_by_one = DeltaSamples.from_draws([sample_delta(rng, 0.2) for rng in rngs])
    together = realize_deltas([draw_delta(run_generator(6, r), 0.2) for r in range(120)])
    for field in ("A", "B", "C", "D", "order", "poles"):
        np.testing.assert_array_equal(getattr(together, field), getattr(one_by_one, field))
    # The orthogonal factors are scipy's ortho_group for the same draws.
    a, b = np.random.default_rng(9), np.random.default_rng(9)
    np.testing.assert_array_equal(
        _haar_orthogonal(a.normal(size=(4, 4))), ortho_group.rvs(4, random_state=b)
    )


@pytest.mark.parametrize("count", [1, 5, 32, 33, 100])
def test_worst_gust_kernel_powers_are_repeated_products(count):
    rng = np.random.default_rng(count)
    runs, size = 3, 6
    E = rng.normal(size=(runs, size, size)) / 3.0
    start = rng.normal(size=(size, 2))
    outputs = rng.normal(size=(runs, 4, size))
    got = _powers_applied(outputs, E, start, count)
    state = np.broadcast_to(start, (runs, size, 2))
    for i in range(count):
        np.testing.assert_allclose(got[:, i], outputs @ state, rtol=1e-12, atol=1e-12)
        state = E @ state


@settings(max_examples=300, deadline=None)
@given(
    runs=st.integers(1, 20_000),
    workers=st.integers(1, 16),
    chunk_size=st.none() | st.integers(1, 5_000),
)
def test_chunks_start_small_and_cover_every_run_once(runs, workers, chunk_size):
    bounds = chunk_bounds(runs, workers, chunk_size)
    starts, stops = zip(*bounds, strict=True)
    assert starts[0] == 0 and stops[-1] == runs
    assert all(b == a for a, b in zip(stops[:-1], starts[1:], strict=True))
    sizes = [b - a for a, b in bounds]
    assert all(size >= 1 for size in sizes)
    assert all(size <= FIRST_CHUNK for size in sizes[:workers])
    assert max(sizes) <= (MAX_CHUNK if chunk_size is None else chunk_size)


def test_the_default_chunks_of_the_dashboards_study():
    assert [b - a for a, b in chunk_bounds(1000, 2)] == [100, 100, 200, 200, 200, 200]


@settings(max_examples=300, deadline=None)
@given(
    horizon=st.floats(0.05, 2_000.0),
    max_step=st.floats(1e-3, 1.0),
)
def test_the_grid_step_divides_the_horizon_into_whole_steps(horizon, max_step):
    step = grid_step(horizon, max_step=max_step)
    steps = round(horizon / step)
    assert steps >= 1
    assert abs(steps * step - horizon) <= 1e-9 * horizon
    assert step <= max_step * (1 + 1e-9)
    if steps > 1:  # the largest such step: one step fewer would be too long
        assert horizon / (steps - 1) > max_step * (1 - 1e-9)


def test_the_first_chunks_do_not_change_the_runs():
    scenario = lf.Scenario(horizon=1.0)
    small = lf.monte_carlo(scenario, runs=30, seed=2, n_jobs=1, chunk_size=7, disturbance="random")
    whole = lf.monte_carlo(scenario, runs=30, seed=2, n_jobs=1, chunk_size=30, disturbance="random")
    assert len(small.chunk_elapsed) == 5 and len(whole.chunk_elapsed) == 1
    np.testing.assert_array_equal(small.samples.delay, whole.samples.delay)
    np.testing.assert_allclose(small.deviation, whole.deviation, rtol=0, atol=1e-13)


def test_worst_case_runs_take_an_analysis_given_as_a_function():
    scenario = lf.Scenario(horizon=1.0)
    analysis = lf.analyze(scenario)
    asked = []

    def later():
        asked.append(True)
        return analysis

    given = lf.monte_carlo(
        scenario, runs=20, seed=1, n_jobs=1, disturbance="worst-case", analysis=analysis
    )
    called = lf.monte_carlo(
        scenario, runs=20, seed=1, n_jobs=1, disturbance="worst-case", analysis=later
    )
    assert asked == [True]
    # The same runs, in other chunks (given, the analysis drives runs in every chunk).
    assert len(given.chunk_elapsed) < len(called.chunk_elapsed)
    np.testing.assert_allclose(called.deviation, given.deviation, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(called.samples.gust_kind, given.samples.gust_kind)
    # Every member (those driven by the IQC gust too) has its own linearized worst case, a
    # lower bound on the loop the IQC bound is proven for.
    kinds = given.samples.gust_kind
    assert set(kinds) == {1, 2} and np.all(np.isfinite(given.linear_prediction))
    assert 0 < given.linear_lower_bound <= analysis.gamma
    assert given.against(analysis.gamma).status in ("consistent", "nonlinear excess")
    stopped = lf.monte_carlo(
        scenario, runs=20, seed=1, n_jobs=1, disturbance="worst-case", analysis=lambda: None
    )
    assert stopped.status == "cancelled" and 0 < stopped.runs < 20


def test_worker_niceness_lowers_the_workers_priority_only():
    scenario = lf.Scenario(horizon=1.0)
    result = lf.monte_carlo(
        scenario, runs=20, seed=1, n_jobs=2, worker_niceness=7, disturbance="random"
    )
    assert result.status == "complete"
    workers = [
        child
        for child in psutil.Process().children(recursive=True)
        if any("popen_loky" in part for part in child.cmdline())
    ]
    # The worker that ran the one chunk (loky keeps its workers for the next call).
    assert any(worker.nice() >= 7 for worker in workers)
    assert psutil.Process().nice() < 7
    with pytest.raises(ValueError, match="worker_niceness"):
        lf.monte_carlo(scenario, runs=20, seed=1, worker_niceness=20, disturbance="random")


@pytest.mark.parametrize(
    ("upper", "lower", "linear", "status"),
    [
        (0.45, 0.44, 0.43, "consistent"),
        (0.45, 0.45, 0.45, "consistent"),
        (0.45, 0.452, 0.44, "nonlinear excess"),
        (0.45, 0.452, float("nan"), "unexplained excess"),
        (0.45, 0.44, 0.4501, "contradiction"),
        (float("nan"), 0.44, 0.43, "unknown"),
        (0.45, float("nan"), float("nan"), "unknown"),
    ],
)
def test_a_bound_check_tells_a_nonlinear_excess_from_a_bug(upper, lower, linear, status):
    check = lf.BoundCheck.of(upper, lower, linear, run=7)
    assert check.status is Check(status)  # a typed outcome that reads as its text
    if status == "nonlinear excess":
        assert "(run 7), 0.44 % above the bound 0.4500 m" in check.message
        assert "at most 0.4400 m" in check.message
    if status == "contradiction":
        assert "bug" in check.message and "0.4501 m" in check.message
