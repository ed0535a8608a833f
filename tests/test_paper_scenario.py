"""The paper's scenario: the guaranteed bound against 200 simulated members of the set."""

import math

import numpy as np
import pytest
from joblib import Parallel, delayed
from test_formation import random_delta

import lfexplorer as lf
from lfexplorer.uav.simulate import Gust, simulate

MEMBERS = 200


@pytest.fixture(scope="module")
def analysis(paper_analysis):
    return paper_analysis


def test_bound_is_finite(analysis):
    assert math.isfinite(analysis.gamma), analysis.message
    assert analysis.status in (lf.Status.BOUNDED, lf.Status.STOPPED_EARLY)
    assert analysis.gamma >= analysis.result.nominal_gamma


def member(seed: int) -> float:
    """||delta_E(T)|| [m] of one random member: Delta_1, Delta_2 of order 1-2 at the bound,
    tau ~ U[0, 0.5] s, and a unit-energy gust of random start, duration and direction."""
    scenario = lf.paper_scenario()
    rng = np.random.default_rng(seed)
    deltas = [random_delta(rng, scenario.bound, order=int(rng.integers(1, 3))) for _ in range(2)]
    duration = rng.uniform(0.2, 5.0)
    start = rng.uniform(0.0, scenario.horizon - duration)
    gust = Gust.unit(start, duration, rng.uniform(0.0, 2 * math.pi))
    run = simulate(
        scenario,
        gust,
        delay=rng.uniform(0.0, scenario.max_delay),
        leader_delta=deltas[0],
        follower_delta=deltas[1],
        t_eval=[0.0, scenario.horizon],
        rtol=1e-7,
        atol=1e-9,
    )
    return float(np.linalg.norm(run.deviation[-1]))


def test_bound_covers_simulated_members(analysis):
    """Every one of 200 nonlinear runs ends within the guaranteed ball (the runs are a plain
    loop over the reference simulator, on two processes)."""
    deviations = np.array(Parallel(n_jobs=2)(delayed(member)(s) for s in range(MEMBERS)))
    assert deviations.size == MEMBERS
    assert deviations.max() <= analysis.gamma, (deviations.max(), analysis.gamma)
    # The runs are not trivial: the largest deviation is a real fraction of the nominal gain.
    assert deviations.max() > 0.25 * analysis.result.nominal_gamma
