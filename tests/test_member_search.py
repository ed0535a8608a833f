"""The member search: real members of the set (norm exactly b, delays in range), reproducible,
improving on its random stage, and never above the guaranteed bound."""

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer.montecarlo.member_search import search_members

SMALL = dict(candidates=24, generations=2, children=12, elite=2, keep=3)


@pytest.fixture(scope="module")
def short():
    return lf.Scenario(horizon=4.0)


@pytest.fixture(scope="module")
def found(short):
    return search_members(short, seed=1, **SMALL)


def test_members_are_in_the_set(short, found):
    assert len(found.members) == 3
    for member in found.members:
        assert np.all((member.delays >= 0) & (member.delays <= short.max_delay))
        for delta in member.deltas:
            assert delta.norm() == pytest.approx(short.bound, rel=1e-12)
            U, V = delta.U, delta.V
            np.testing.assert_allclose(U.T @ U, np.eye(4), atol=1e-10)
            np.testing.assert_allclose(V.T @ V, np.eye(4), atol=1e-10)


def test_search_improves_and_orders_its_members(found):
    assert np.all(np.diff(found.history) >= 0)
    assert found.evaluations == 24 + 2 * 12
    assert np.all(np.isfinite(found.nonlinear)) and found.lower_bound > 0
    energy = np.sum(found.forces**2, axis=(1, 2)) * (4.0 / found.forces.shape[1])
    np.testing.assert_allclose(energy, 1.0, rtol=1e-9)


def test_search_is_reproducible(short, found):
    again = search_members(short, seed=1, simulate=False, **SMALL)
    np.testing.assert_array_equal(again.gains, found.gains)
    assert np.all(np.isnan(again.nonlinear))


def test_validation():
    with pytest.raises(ValueError, match=r"candidates must be an integer in \[1, inf\]; got 0"):
        search_members(lf.Scenario(), candidates=0)


@pytest.mark.xdist_group("formations")
def test_members_found_stay_below_the_bound(paper_analysis):
    found = search_members(paper_analysis.scenario, seed=0, simulate=False, **SMALL)
    assert found.linear_lower_bound > 0.43
    assert found.linear_lower_bound <= paper_analysis.gamma


# Where no bound is certified ----------------------------------------------------------------
def test_a_member_that_drifts_away_is_reported_as_not_robust():
    """b = 0.5, tau_max = 1.2 s, gains 1.5: the nominal loop is stable, but members of the set
    blow up on the linearized loop, and the explanation says so, with the sliders that shrink
    the set."""
    from lfexplorer.engine.analysis import UNSTABLE_RATE
    from lfexplorer.montecarlo.unbounded import DIVERGENCE_FACTOR, explain_unbounded

    scenario = lf.Scenario(bound=0.5, max_delay=1.2, horizon=30.0, k_v=1.5, k_omega=1.5)
    known = explain_unbounded(scenario, candidates=40, generations=1)
    assert known.growth_rate < UNSTABLE_RATE
    assert known.diverges and known.linear_worst > DIVERGENCE_FACTOR * known.nominal
    assert "the formation is not robust here" in known.message
    assert "b down (now 0.5)" in known.message and "tau_max down (now 1.2 s)" in known.message


def test_members_near_the_nominal_say_the_iqc_class_is_what_fails():
    from lfexplorer.montecarlo.unbounded import explain_unbounded

    scenario = lf.Scenario(horizon=4.0)
    known = explain_unbounded(scenario, candidates=24, generations=1)
    assert not known.diverges
    assert known.nominal <= known.linear_worst < 3 * known.nominal
    assert "may be robust" in known.message and "basis_order=2" in known.message
    assert np.isfinite(known.nonlinear_worst)


def test_an_unstable_nominal_loop_is_said_so_and_not_tried_further():
    """Gains within the sliders' ranges can make the nominal pair unstable (here an eigenvalue
    0.525 + 2.06j 1/s): no multiplier can certify it, the analysis tries no other start, and
    the explanation says the formation is unstable without any uncertainty, naming the gains
    and the geometry (not "may be robust")."""
    from lfexplorer.engine.analysis import nominal_growth_rate

    scenario = lf.Scenario(
        bound=0.247,
        max_delay=0.033,
        horizon=6.0,
        k_v=1.099,
        k_omega=0.693,
        separation=7.99,
        bearing_deg=-31.489,
    )
    rate, eigenvalue = nominal_growth_rate(scenario.uncertain_system())
    assert rate == pytest.approx(0.5248, abs=1e-3) and eigenvalue.imag != 0
    analysis = lf.analyze(scenario, n_jobs=1)
    assert not np.isfinite(analysis.gamma)
    assert "no other start or basis pole was tried" in analysis.message
    assert analysis.without_bound.diverges and analysis.without_bound.growth_rate == rate
    message = analysis.without_bound.message
    assert "unstable at these values even without uncertainty" in message
    assert "K_v (now 1.099)" in message and "may be robust" not in message
