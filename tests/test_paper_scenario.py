"""The paper's scenario: the guaranteed bound against members of the set simulated by the
reference simulator (solve_ivp with exact delays), independently of the batched Monte-Carlo."""

import math

import numpy as np
import pytest
from joblib import Parallel, delayed
from test_formation import random_delta

import lfexplorer as lf
from lfexplorer.uav.simulate import Gust, simulate

#: Reference runs (about 3 s each). The tight comparison with the bound is the worst-case
#: Monte-Carlo's (test_montecarlo), on the batched simulator checked against this one.
MEMBERS = 24


@pytest.fixture(scope="module")
def analysis(paper_analysis):
    return paper_analysis


def test_bound_is_finite(analysis):
    assert math.isfinite(analysis.gamma), analysis.message
    assert analysis.status in (lf.Status.BOUNDED, lf.Status.STOPPED_EARLY)
    assert analysis.gamma >= analysis.result.nominal_gamma


def member(seed: int) -> float:
    """||delta_E(T)|| [m] of one random member: Delta_1, Delta_2 of order 1-2 at the bound,
    tau ~ U[0, 0.5] s, and a unit-energy gust of random direction, 0.2-1.5 s long, within the
    last 4 s (earlier gusts have mostly died out by T; measured on a few seeds, 0.006-0.06 m
    for gusts anywhere against 0.02-0.13 m for late ones)."""
    scenario = lf.paper_scenario()
    rng = np.random.default_rng(seed)
    deltas = [random_delta(rng, scenario.bound, order=int(rng.integers(1, 3))) for _ in range(2)]
    duration = rng.uniform(0.2, 1.5)
    start = rng.uniform(scenario.horizon - 4.0, scenario.horizon - duration)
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
    """Every one of the nonlinear runs ends within the guaranteed ball (the runs are a plain
    loop over the reference simulator, on two processes)."""
    deviations = np.array(Parallel(n_jobs=2)(delayed(member)(s) for s in range(MEMBERS)))
    assert deviations.size == MEMBERS
    assert deviations.max() <= analysis.gamma, (deviations.max(), analysis.gamma)
    # The runs are not trivial: the largest deviation is a real fraction of the nominal gain.
    assert deviations.max() > 0.25 * analysis.result.nominal_gamma
