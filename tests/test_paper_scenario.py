"""The paper's scenario: the guaranteed bound against members of the set simulated by the
reference simulator (solve_ivp with exact delays), independently of the batched Monte-Carlo."""

import math

import numpy as np
import pytest
from joblib import Parallel, delayed

import lfexplorer as lf
from lfexplorer.formation.uav.reference_members import late_gust_member

#: Reference runs (about 3 s each). The tight comparison with the bound is the worst-case
#: Monte-Carlo's (test_montecarlo_study), on the batched simulator checked against this one.
MEMBERS = 24


@pytest.fixture(scope="module")
def analysis(paper_analysis):
    return paper_analysis


def test_bound_is_finite(analysis):
    assert math.isfinite(analysis.gamma), analysis.message
    assert analysis.status in (lf.Status.BOUNDED, lf.Status.STOPPED_EARLY)
    assert analysis.gamma >= analysis.result.nominal_gamma


def member(seed: int) -> float:
    return late_gust_member(lf.paper_scenario(), seed)


@pytest.mark.slow
def test_bound_covers_simulated_members(analysis):
    """Every one of the nonlinear runs ends within the guaranteed ball (the runs are a plain
    loop over the reference simulator, on two processes)."""
    deviations = np.array(Parallel(n_jobs=2)(delayed(member)(s) for s in range(MEMBERS)))
    assert deviations.size == MEMBERS
    assert deviations.max() <= analysis.gamma, (deviations.max(), analysis.gamma)
    # The runs are not trivial: the largest deviation is a real fraction of the nominal gain.
    assert deviations.max() > 0.25 * analysis.result.nominal_gamma
