"""Formations of N vehicles: geometry, the pair reproduced, the batched simulator against the
reference simulator, bounds against Monte-Carlo, and the string-stability report."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg as sla

import lfexplorer as lf
from lfexplorer.engine.statespace import Realization
from lfexplorer.engine.verification import Verdict
from lfexplorer.formation.certificate import verify_formation_certificate
from lfexplorer.formation.uav.batch import grid_step, simulate_batch
from lfexplorer.formation.uav.dynamics import STATES, mixer
from lfexplorer.formation.uav.formation_law import transmitted
from lfexplorer.formation.uav.simulate import Gust, simulate, simulate_formation
from lfexplorer.formation.uav.topology import build_formation
from lfexplorer.montecarlo.linear_worst import member_worst_gusts
from lfexplorer.montecarlo.sampling import draw_runs, step_forces

PAIR = lf.paper_scenario()
RUNS = 200
#: Horizon [s] of the N = 3, 4 analyses (the paper's).
HORIZON = 20.0


# Geometry and validation ---------------------------------------------------------------------
def test_star_formation_points_are_distinct_and_chain_is_an_echelon():
    for topology in ("chain", "star"):
        trim = lf.Scenario(vehicles=8, topology=topology).trim()
        points = trim.vehicles[:, :2]
        gaps = np.linalg.norm(points[:, None] - points[None, :], axis=2)
        assert gaps[~np.eye(8, dtype=bool)].min() >= 2.0 - 1e-12  # d_ref apart at least
    star = build_formation("star", 5, 2.0, math.radians(45.0))
    assert star.parents == (0, 0, 0, 0)
    assert star.separations == (2.0, 2.0, 4.0, 4.0)
    assert np.allclose(np.degrees(star.bearings), [45.0, -45.0, 45.0, -45.0])
    chain = build_formation("chain", 4, 2.0, 0.5)
    assert chain.parents == (0, 1, 2) and chain.path(3) == (0, 1, 2, 3)


def test_named_trees_and_the_sibling_rule():
    """The V formation is two echelon wings; a tree's j-th follower of one vehicle keeps
    (ceil(j/2) d_ref, +-phi_ref) on its parent's side first; chain and star are that rule."""
    vee = build_formation("V", 7, 2.0, math.radians(30.0))
    assert vee.parents == (0, 0, 1, 2, 3, 4)
    assert vee.separations == (2.0,) * 6
    assert np.allclose(np.degrees(vee.bearings), [30.0, -30.0] * 3)
    assert vee.path(6) == (0, 2, 4, 6) and vee.path(5) == (0, 1, 3, 5)
    tree = lf.Scenario(vehicles=6, parents=(0, 0, 1, 1, 1)).formation
    assert tree.separations == (2.0, 2.0, 2.0, 2.0, 4.0)
    assert np.allclose(np.degrees(tree.bearings), [45.0, -45.0, 45.0, -45.0, 45.0])
    for topology in ("chain", "star", "V"):
        named = lf.Scenario(vehicles=6, topology=topology)
        assert lf.Scenario(vehicles=6, parents=named.formation.parents) == named
    for parents in ((0, 0, 1, 1, 1), (0, 1, 1, 2, 0)):  # formation points stay apart
        points = lf.Scenario(vehicles=6, parents=parents).trim().vehicles[:, :2]
        gaps = np.linalg.norm(points[:, None] - points[None, :], axis=2)
        assert gaps[~np.eye(6, dtype=bool)].min() >= 1.0


@pytest.mark.parametrize(
    ("parents", "match"),
    [
        ((0, 2, 1), r"parents\[1\] = 2: follower 2 follows itself"),
        ((0, 3, 1), r"parents\[1\] = 3: follower 2 follows follower 3, which comes after it"),
        ((0, 0, 7), r"parents\[2\] = 7: follower 3 follows a vehicle that does not exist"),
        ((0, -1, 0), r"parents\[1\] = -1: follower 2 follows a vehicle that does not exist"),
        ((0, 0), r"parents must hold vehicles - 1 = 3 entries"),
    ],
)
def test_bad_trees_are_refused_naming_parents(parents, match):
    with pytest.raises(ValueError, match=match) as raised:
        lf.Scenario(vehicles=4, parents=parents)
    assert raised.value.argument == "parents"


def test_tree_arguments_that_contradict_are_refused():
    with pytest.raises(ValueError, match="needs parents"):
        lf.Scenario(vehicles=4, topology="tree")
    with pytest.raises(ValueError, match="not those of the topology 'star'"):
        lf.Scenario(vehicles=4, topology="star", parents=(0, 1, 1))
    with pytest.raises(TypeError, match="parents\\[0\\] must be an integer"):
        lf.Scenario(vehicles=3, parents=(0.0, 1))
    with pytest.raises(ValueError, match=r"geometry\[1\]\[0\] must be"):
        lf.Scenario(vehicles=3, geometry=((2.0, 45.0), (-1.0, 45.0)))


def test_a_path_of_a_tree_is_reduced_to_the_chain_with_its_links():
    """A V wing is an echelon: its path is the chain (mirrored on the minus side); a path
    whose links differ keeps them, and its linear model is the tree's restricted to it."""
    vee = lf.Scenario(vehicles=7, topology="V", observed=6)
    assert vee.reduced() == lf.Scenario(vehicles=4)
    tree = lf.Scenario(vehicles=6, parents=(0, 0, 1, 1, 1), observed=5)
    path = tree.reduced()
    assert path.vehicles == 3 and path.topology == "chain"
    assert path.geometry == ((2.0, 45.0), (4.0, 45.0))
    full, small = tree.linearize(), path.linearize()
    keep = np.r_[0:18, 18:36, 5 * 18 : 6 * 18]  # the leader, follower 1, follower 5
    out, e = full.channels, small.channels
    np.testing.assert_allclose(small.A, full.A[np.ix_(keep, keep)], atol=1e-12)
    np.testing.assert_allclose(small.C[e.e][:, :], full.C[out.e][:, keep], atol=1e-12)
    assert np.abs(full.C[out.e]).sum() == pytest.approx(np.abs(full.C[out.e][:, keep]).sum())


def test_monte_carlo_simulates_the_whole_tree():
    scenario = lf.Scenario(vehicles=5, topology="V", horizon=4.0)
    study = lf.monte_carlo(scenario, runs=6, seed=1, n_jobs=1, disturbance="random")
    assert study.follower_deviation.shape[:2] == (6, 4)  # every run, every follower
    assert np.all(np.isfinite(study.follower_deviation)) and study.lower_bound > 0


@pytest.mark.parametrize("topology", ["chain", "star"])
def test_every_vehicle_is_at_trim_in_formation(topology):
    scenario = lf.Scenario(vehicles=5, topology=topology)
    trim = scenario.trim()
    form = scenario.formation
    leader, _ = scenario.leader_rhs(trim.vehicles[0], np.zeros(4), np.zeros(2))
    assert np.abs(leader).max() < 1e-8
    for k in range(1, 5):
        parent = trim.vehicles[form.parent(k)]
        xdot, _ = scenario.follower_rhs(
            trim.vehicles[k], transmitted(parent), np.zeros(4), follower=k
        )
        assert np.abs(xdot).max() < 1e-8
        assert np.abs(scenario.deviation(parent, trim.vehicles[k], follower=k)).max() < 1e-12


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        ({"vehicles": 1}, ValueError, r"vehicles must be an integer in \[2, 10\]; got 1"),
        ({"vehicles": 11}, ValueError, r"vehicles must be an integer in \[2, 10\]; got 11"),
        ({"vehicles": 3.0}, TypeError, "vehicles must be an integer; got 3.0"),
        (
            {"topology": "ring"},
            ValueError,
            "topology must be one of 'chain', 'star', 'V', 'tree'; got 'ring'",
        ),
        ({"vehicles": 4, "observed": 4}, ValueError, r"observed must be an integer in \[1, 3\]"),
        ({"vehicles": 4, "observed": 0}, ValueError, r"observed must be an integer in \[1, 3\]"),
    ],
)
def test_formation_validation(change, error, match):
    with pytest.raises(error, match=match):
        lf.Scenario(**change)


def test_follower_index_is_validated():
    with pytest.raises(ValueError, match=r"follower must be an integer in \[1, 2\]; got 3"):
        lf.Scenario(vehicles=3).deviation(np.zeros(STATES), np.zeros(STATES), follower=3)


def test_reference_simulator_for_a_pair_only():
    with pytest.raises(ValueError, match="simulate is for a pair of vehicles; .* vehicles=3"):
        simulate(lf.Scenario(vehicles=3), Gust.unit(1.0, 1.0, 0.0))


# The pair reproduced ------------------------------------------------------------------------
def test_a_star_of_two_is_the_pair():
    star = lf.Scenario(vehicles=2, topology="star")
    model, pair = star.linearize(), PAIR.linearize()
    for name in "ABCD":
        np.testing.assert_array_equal(getattr(model, name), getattr(pair, name))
    a = lf.monte_carlo(PAIR, runs=20, seed=11, n_jobs=1, disturbance="random")
    b = lf.monte_carlo(star, runs=20, seed=11, n_jobs=1, disturbance="random")
    np.testing.assert_array_equal(a.deviation, b.deviation)
    assert star.reduced() is star and PAIR.reduced() is PAIR


@pytest.mark.parametrize("topology", ["chain", "star"])
def test_the_first_follower_of_three_is_the_pair(topology):
    """Vehicles 0 and 1 of a three-vehicle formation are the pair: the same linear model (the
    third vehicle is appended and reaches neither of them nor e), the same nominal gain from
    the bigger system, and the same Monte-Carlo runs for the same seed."""
    three = lf.Scenario(vehicles=3, topology=topology, observed=1)
    big, pair = three.linearize(), PAIR.linearize()
    io, io2 = big.channels, pair.channels
    assert three.reduced() == PAIR
    first = slice(0, 2 * STATES)
    cols = np.r_[io.w[0], io.w[1], io.tau[0], io.d]
    rows = np.r_[io.v[0], io.v[1], io.tau[0], io.e]
    np.testing.assert_array_equal(big.A[first, first], pair.A)
    np.testing.assert_array_equal(big.B[first][:, cols], pair.B)
    np.testing.assert_array_equal(big.C[rows][:, first], pair.C)
    np.testing.assert_array_equal(big.D[np.ix_(rows, cols)], pair.D)
    assert not np.any(big.A[first, 2 * STATES :]) and not np.any(big.C[io.e, 2 * STATES :])
    assert io2.size == 15 and io.size == 24  # 4 N + 5 (N - 1) + 2
    gain = lf.nominal_gain(three.uncertain_system(), three.horizon)
    assert gain == pytest.approx(lf.nominal_gain(PAIR.uncertain_system(), PAIR.horizon), rel=1e-9)
    a = lf.monte_carlo(PAIR, runs=30, seed=4, n_jobs=1, disturbance="random")
    b = lf.monte_carlo(three, runs=30, seed=4, n_jobs=1, disturbance="random")
    np.testing.assert_array_equal(a.deviation, b.deviation)
    np.testing.assert_array_equal(a.history, b.history)
    np.testing.assert_array_equal(a.samples.delay, b.samples.delays[:, 0])
    np.testing.assert_array_equal(b.follower_deviation[:, 0], a.deviation)


def test_the_mirrored_pair_is_the_same_linear_problem():
    """Why a star follower at -phi is analysed as the pair at +phi: with the reflection
    y -> -y on the states, the orthogonal rotor map P = M^-1 diag(1, -1, 1, -1) M on each
    Delta's channels, and sign flips of Y, heading (link) and gust y, the -phi pair's linear
    model is an orthogonal change of coordinates of the +phi pair's."""
    plus = lf.Scenario(bearing_deg=45.0).linearize()
    minus = lf.Scenario(bearing_deg=-45.0).linearize()
    M = mixer(PAIR.vehicle)
    P = np.linalg.solve(M, np.diag([1.0, -1.0, 1.0, -1.0]) @ M)
    np.testing.assert_allclose(P @ P.T, np.eye(4), atol=1e-15)
    flips = np.diag([1.0, -1, 1, 1, -1, 1, -1, 1, -1, -1, 1, -1])
    vehicle = sla.block_diag(flips, P, np.diag([1.0, -1.0]))
    T = sla.block_diag(vehicle, vehicle)
    U = sla.block_diag(P, P, np.diag([1.0, -1, -1, 1, 1]), np.diag([1.0, -1.0]))
    for X, Y in ((plus.A, T @ minus.A @ T.T), (plus.B, T @ minus.B @ U.T)):
        np.testing.assert_allclose(Y, X, rtol=0, atol=1e-9 * np.abs(X).max())
    for X, Y in ((plus.C, U @ minus.C @ T.T), (plus.D, U @ minus.D @ U.T)):
        np.testing.assert_allclose(Y, X, rtol=0, atol=1e-9 * np.abs(X).max())
    star = lf.Scenario(vehicles=5, topology="star")
    assert dataclasses.replace(star, observed=2).reduced() == PAIR
    assert star.reduced() == dataclasses.replace(PAIR, separation=4.0)


def test_reference_simulator_of_three_keeps_the_pair():
    gust = Gust.unit(2.0, 1.5, 0.7)
    t = np.linspace(0.0, PAIR.horizon, 41)
    pair = simulate(PAIR, gust, delay=0.3, t_eval=t)
    three = simulate_formation(lf.Scenario(vehicles=3), gust, delays=(0.3, 0.2), t_eval=t)
    np.testing.assert_array_equal(three.deviations[0], pair.deviation)


# Batched simulator against the reference ----------------------------------------------------
def _lti(deltas, run):
    order = int(deltas.order[run])
    A, B, C = deltas.A[run][:order, :order], deltas.B[run][:order], deltas.C[run][:, :order]
    return Realization(A, B, C, deltas.D[run])


@pytest.mark.slow
@pytest.mark.parametrize("topology", ["chain", "star"])
def test_batched_simulator_matches_reference_for_three_vehicles(topology):
    """Every follower's deviation, with the delays as exact time shifts (cumulative along the
    chain), against solve_ivp with exact delays: within 1e-6 of its peak."""
    scenario = lf.Scenario(vehicles=3, topology=topology)
    step = grid_step(scenario.horizon)
    delays, deltas, gusts = draw_runs(scenario, 1, 0, 2)
    delays[0] = [0.0, scenario.max_delay]
    delays[1] = [scenario.max_delay, 0.3]
    forces = step_forces(gusts, scenario.horizon, step)
    batch = simulate_batch(scenario, forces, delays=delays, deltas=deltas)
    assert batch.deviations.shape == (2, 2, batch.times.size, 2)
    for run in range(2):
        reference = simulate_formation(
            scenario,
            Gust.unit(*gusts[run]),
            delays=delays[run],
            deltas=[_lti(d, run) for d in deltas],
            t_eval=batch.times,
            rtol=1e-13,
            atol=1e-13,
        )
        for k in range(2):
            peak = np.abs(reference.deviations[k]).max()
            assert peak > 1e-3
            error = np.abs(reference.deviations[k] - batch.deviations[run, k]).max()
            assert error <= 1e-6 * peak, (run, k, error / peak)


def test_member_worst_gust_predicts_the_last_follower_of_a_chain():
    scenario = lf.Scenario(vehicles=3)
    step = grid_step(scenario.horizon)
    delays, deltas, gusts = draw_runs(scenario, 2, 0, 3)
    forces, gains = member_worst_gusts(
        scenario.linearize(),
        deltas,
        delays,
        formation=scenario.formation,
        observed=2,
        horizon=scenario.horizon,
        step=step,
    )
    np.testing.assert_allclose(np.sum(forces**2, axis=(1, 2)) * step, 1.0, rtol=1e-12)
    run = simulate_batch(scenario, forces, delays=delays, deltas=deltas)
    nonlinear = np.linalg.norm(run.final, axis=1)
    np.testing.assert_allclose(nonlinear, gains, rtol=0.05)
    steps = simulate_batch(
        scenario, step_forces(gusts, scenario.horizon, step), delays=delays, deltas=deltas
    )
    assert np.all(nonlinear >= np.linalg.norm(steps.final, axis=1))


# Bounds against Monte-Carlo ------------------------------------------------------------------
SCENARIOS = {
    (3, "chain"): lf.Scenario(vehicles=3, horizon=HORIZON),
    (4, "chain"): lf.Scenario(vehicles=4, horizon=HORIZON),
    (3, "star"): lf.Scenario(vehicles=3, topology="star", horizon=HORIZON),
    (4, "star"): lf.Scenario(vehicles=4, topology="star", horizon=HORIZON),
}


@pytest.fixture(scope="session")
def formation_analyses(paper_analysis):
    """Each analysis once per test process; the pair's is the shared paper analysis."""
    cache = {}

    def get(scenario):
        reduced = scenario.reduced()
        if reduced == PAIR:
            return paper_analysis
        if reduced not in cache:
            cache[reduced] = lf.analyze(scenario)
        return cache[reduced]

    return get


@pytest.fixture(scope="session")
def formation_studies():
    return {
        key: lf.monte_carlo(s, runs=RUNS, seed=0, n_jobs=1, disturbance="random")
        for key, s in SCENARIOS.items()
    }


#: Formations whose analysis certifies a finite bound with the default settings: all four.
#: The chain of three through the fallback without the delays' non-expansiveness IQC, the
#: chain of four only from the cascade start (the default start search finds no multiplier
#: certifying robust stability for it, with or without that IQC).
CERTIFIED = [(3, "chain"), (4, "chain"), (3, "star"), (4, "star")]


#: One worker runs every test that needs the N = 3, 4 analyses (they take minutes): each
#: worker would otherwise compute its own session fixtures.
ANALYSES = pytest.mark.xdist_group("formation-analyses")


@pytest.mark.slow
@ANALYSES
@pytest.mark.parametrize("key", list(SCENARIOS))
def test_bound_covers_the_monte_carlo_lower_bound(key, formation_analyses, formation_studies):
    scenario = SCENARIOS[key]
    analysis = formation_analyses(scenario)
    study = formation_studies[key]
    assert study.runs == RUNS and study.follower_deviation.shape == (RUNS, key[0] - 1, 2)
    assert study.lower_bound > 0.1
    # A star's follower is analysed as a pair; a chain keeps every vehicle up to it.
    expected = 2 if key[1] == "star" else key[0]
    assert analysis.analysed.vehicles == expected
    assert study.lower_bound <= analysis.gamma, (study.lower_bound, analysis.gamma)
    if key in CERTIFIED:
        assert math.isfinite(analysis.gamma), analysis.message
        assert study.lower_bound > 0.25 * analysis.result.nominal_gamma
    if key == (4, "chain"):
        # Exact time shifts: one delay range (the observed link's) covered by cells.
        assert analysis.delay_model == "shift" and "exact time shifts" in analysis.message
        assert analysis.cells[-1].high == scenario.max_delay
    if not math.isfinite(analysis.gamma):
        # Not certified is reported as such, after both attempts, never as a number.
        assert analysis.status == lf.Status.NOT_ROBUSTLY_STABLE
        assert "non-expansiveness IQC" in analysis.message
        assert not analysis.analysed.nonexpansive


@pytest.mark.slow
@ANALYSES
def test_the_chains_certificate_is_rechecked_independently(formation_analyses, tmp_path):
    """The chain's bound is not only above its Monte-Carlo runs: its certificate (every fixed
    delay's multipliers and level, the curvature claim, the cells) holds when re-checked by
    scipy's ODE solver, which none of the analysis used (44 s on one core)."""
    analysis = formation_analyses(SCENARIOS[(3, "chain")])
    path = analysis.save_certificate(tmp_path / "chain.json")
    verification = verify_formation_certificate(path, n_jobs=2)
    assert verification.verdict is Verdict.HOLDS, verification.message
    assert verification.gamma == analysis.gamma
    assert f"cover [0, {SCENARIOS[(3, 'chain')].max_delay:g}] s" in verification.message


@ANALYSES
@pytest.mark.parametrize("vehicles", [3, 4])
def test_string_stability_of_the_chain_is_reported(vehicles, formation_analyses, formation_studies):
    scenario = SCENARIOS[(vehicles, "chain")]
    targets = [dataclasses.replace(scenario, observed=k) for k in range(1, vehicles)]
    analyses = [formation_analyses(t) for t in targets]
    report = lf.string_stability(
        scenario, analyses=analyses, study=formation_studies[(vehicles, "chain")]
    )
    np.testing.assert_array_equal(report.followers, np.arange(1, vehicles))
    np.testing.assert_array_equal(report.upper, [a.gamma for a in analyses])
    assert np.all(report.upper >= report.lower)
    norms = np.linalg.norm(report.study.follower_deviation, axis=2)
    np.testing.assert_array_equal(report.lower, norms.max(axis=0))
    assert report.lower_grows == (report.lower[-1] >= report.lower[0])
    assert "along the chain" in report.message
    bounded = bool(np.all(np.isfinite(report.upper)))
    assert report.status == ("complete" if bounded else "not bounded")
    if bounded:
        assert report.upper_grows == (report.upper[-1] >= report.upper[0])
    else:
        assert report.upper_grows is None
    if vehicles == 3:
        # What the numbers show with the default gains (200 runs, seed 0): the guaranteed
        # bound grows along the chain (the pair's 0.45 m to 0.50 m: the first follower's
        # uncertainty adds to the second's), while the simulated deviation of the second
        # follower from the first is smaller than the first's from the leader (0.22 vs 0.28 m).
        assert report.upper_grows and 1.0 < report.upper_ratio < 1.3
        assert not report.lower_grows and report.lower_ratio < 0.9


def test_string_stability_rejects_mismatched_analyses(paper_analysis):
    with pytest.raises(ValueError, match=r"analyses\[1\] must be an analysis of follower 2"):
        lf.string_stability(
            lf.Scenario(vehicles=3), analyses=[paper_analysis, paper_analysis], runs=2
        )
    with pytest.raises(ValueError, match="analyses must hold one FormationAnalysis per follower"):
        lf.string_stability(lf.Scenario(vehicles=3), analyses=[paper_analysis], runs=2)


def test_worst_case_mode_mirrors_the_iqc_gust_for_a_star_follower_at_minus_phi(paper_analysis):
    """Follower 2 of a star (-phi) is analysed as the +phi pair: the analysis's worst-case
    gust must be reflected (y -> -y) to drive it. Measured: reflected, the IQC-driven run
    moves follower 2 about as far as the pair's follower (0.33 m both); unreflected, 0.18 m."""
    star = lf.Scenario(vehicles=3, topology="star")
    options = dict(runs=10, seed=0, n_jobs=1, disturbance="worst-case", analysis=paper_analysis)
    follower = lf.monte_carlo(star, **options)
    pair = lf.monte_carlo(PAIR, **options)
    assert follower.samples.gust_kind[0] == 2 and pair.samples.gust_kind[0] == 2
    reached = np.linalg.norm(follower.deviation[0])
    assert reached >= 0.8 * np.linalg.norm(pair.deviation[0])
    assert follower.lower_bound <= paper_analysis.gamma


def test_the_ladder_starts_a_chain_from_the_shorter_chain():
    """The pair's certificate with its follower's multipliers copied certifies the chain of
    three (the new vehicle's ratio 1), and the start is labelled like the chain's own."""
    from lfexplorer.engine.analysis import robustly_stable
    from lfexplorer.formation.ladder import ladder_start
    from lfexplorer.formation.shift import shifted_formation

    chain = lf.Scenario(vehicles=3, horizon=5.0)
    ladder = ladder_start(chain, evaluations=4)
    assert ladder.multipliers is not None and len(ladder.rungs) == 1
    assert math.isfinite(ladder.rungs[0].gamma) and ladder.ratio in (1.0, 0.3, 0.1, 0.03, 0.01)
    assert set(ladder.multipliers) == {f"block[{i}].X" for i in range(3)}
    np.testing.assert_array_equal(
        ladder.multipliers["block[2].X"], ladder.ratio * ladder.rungs[0].multipliers["block[1].X"]
    )
    assert robustly_stable(shifted_formation(chain).system, chain.horizon, ladder.multipliers)


def test_no_bound_is_said_with_what_the_members_show():
    """Without a certificate the message says what the member search found, never a bare
    "not robustly stable" (fallback=False: one attempt, the member search after it)."""
    scenario = lf.Scenario(bound=0.5, max_delay=1.2, horizon=30.0, k_v=1.5, k_omega=1.5)
    analysis = lf.analyze(scenario, fallback=False)
    assert analysis.status == lf.Status.NOT_ROBUSTLY_STABLE and math.isinf(analysis.gamma)
    known = analysis.without_bound
    assert known is not None and known.diverges
    assert analysis.message.endswith(known.message)
    assert "a member of the uncertainty set drifts" in analysis.message
    with pytest.raises(TypeError, match="explain must be True or False"):
        lf.analyze(scenario, explain="no")


def test_a_trees_fields_survive_the_certificates_json():
    """parents and geometry are stored as JSON lists and read back as the same scenario."""
    import json

    from lfexplorer.formation.certificate import scenario_from_record, scenario_record

    for scenario in (
        lf.Scenario(vehicles=6, parents=(0, 0, 1, 1, 1), observed=5),
        lf.Scenario(vehicles=6, parents=(0, 0, 1, 1, 1), observed=5).reduced(),
    ):
        record = json.loads(json.dumps(scenario_record(scenario)))
        assert scenario_from_record(record) == scenario


def test_string_stability_chains_the_followers_certificates(monkeypatch):
    """Follower 2 of a chain starts from follower 1's undelayed certificate (the new vehicle
    added): both bounded, above their simulated runs, and the ratios per link reported."""
    import sys

    module = sys.modules["lfexplorer.string_stability"]  # the attribute is the function
    starts = []

    def recorded(multipliers, scenario):
        starts.append((sorted(multipliers), scenario.vehicles))
        return module_next_start(multipliers, scenario)

    module_next_start = module.next_start
    monkeypatch.setattr(module, "next_start", recorded)
    report = lf.string_stability(lf.Scenario(vehicles=3, horizon=4.0), runs=20)
    assert starts == [(["block[0].X", "block[1].X"], 3)]  # follower 1's certificate, once
    assert np.all(np.isfinite(report.upper)) and np.all(report.lower <= report.upper)
    assert np.isnan(report.amplification[0]) and np.isnan(report.simulated_amplification[0])
    assert report.amplification[1] == pytest.approx(report.upper[1] / report.upper[0])
    assert report.simulated_amplification[1] == pytest.approx(report.lower[1] / report.lower[0])
