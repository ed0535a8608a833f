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


# Members from the bound's extremal signals ------------------------------------------------


def test_the_phase_fit_answers_the_extremal_direction():
    """``Delta(j omega)`` of the fitted member maps the input direction onto ``b`` times the
    output direction, and the member is in the set (norm exactly b on a frequency grid)."""
    from lfexplorer.montecarlo.extremal_member import phase_matched_delta
    from lfexplorer.montecarlo.sampling import DeltaSamples

    rng = np.random.default_rng(5)
    for _ in range(3):
        v = rng.normal(size=4) + 1j * rng.normal(size=4)
        w = rng.normal(size=4) + 1j * rng.normal(size=4)
        delta = phase_matched_delta(v, w, 1.3, 0.2, rng)
        assert delta.norm() == pytest.approx(0.2, rel=1e-12)
        samples = DeltaSamples.from_draws([delta.realization()])
        at = samples.frequency_response(np.array([1.3]))[0, 0]
        answer = at @ (v / np.linalg.norm(v))
        np.testing.assert_allclose(answer, 0.2 * w / np.linalg.norm(w), atol=1e-6)
        grid = samples.frequency_response(np.geomspace(1e-3, 1e3, 400))[0]
        assert np.linalg.norm(grid, ord=2, axis=(1, 2)).max() <= 0.2 * (1 + 1e-9)


@pytest.mark.xdist_group("formations")
def test_extremal_members_start_the_search_close_to_the_bound(paper_analysis):
    """On the paper's pair the members built from the bound's extremal signal reach within
    1 % of the bound on the linearized loop (the random search alone: 1.1 %), are members
    of the set with the observed link at the worst fixed delay, and never exceed the bound."""
    scenario = paper_analysis.analysed
    starts = lf.extremal_members(paper_analysis)
    assert starts
    for member in starts:
        assert member.delays[-1] == paper_analysis.cover.worst_point.delay
        assert all(d.norm() == pytest.approx(scenario.bound, rel=1e-12) for d in member.deltas)
    found = search_members(scenario, seed=0, simulate=False, starts=starts, **SMALL)
    alone = search_members(scenario, seed=0, simulate=False, **SMALL)
    assert found.linear_lower_bound >= alone.linear_lower_bound
    assert 0.99 * paper_analysis.gamma <= found.linear_lower_bound <= paper_analysis.gamma


def test_starts_must_be_members_of_the_set():
    scenario = lf.Scenario(horizon=4.0)
    member = search_members(scenario, seed=1, simulate=False, **SMALL).members[0]
    with pytest.raises(TypeError, match=r"starts\[0\] must be a Member; got int"):
        search_members(scenario, starts=[3])
    far = lf.Member(member.deltas, np.array([2.0]))
    with pytest.raises(ValueError, match=r"starts\[0\]'s delays must lie in \[0, 0.5\] s"):
        search_members(scenario, starts=[far])
    short = lf.Member(member.deltas[:1], member.delays)
    with pytest.raises(ValueError, match="must have 2 uncertainties and 1 delays"):
        search_members(scenario, starts=[short])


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
    assert analysis.message.startswith("no bound: the nominal loop is unstable")
    assert "enrich the IQCs" not in analysis.message  # advice that cannot help here
    assert analysis.without_bound.diverges and analysis.without_bound.growth_rate == rate
    message = analysis.without_bound.message
    assert "unstable at these values even without uncertainty" in message
    assert "K_v (now 1.099)" in message and "may be robust" not in message
