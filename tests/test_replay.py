"""Replays of runs (every vehicle's trajectory), the member search as a study, and the worst
case found and replayed: each replay reproduces its study's run, its trajectories agree with
the reference simulator, and every replayed number stays a lower bound of the guarantee."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer.__main__ import main
from lfexplorer.animation import FRAMES, frame_data, frame_indices, replay_figure
from lfexplorer.engine.statespace import Realization
from lfexplorer.formation.uav.batch import grid_step, simulate_batch, stable_step
from lfexplorer.formation.uav.dynamics import mixer
from lfexplorer.formation.uav.formation_law import formation_point
from lfexplorer.formation.uav.simulate import Gust, simulate_formation
from lfexplorer.montecarlo.extremal_member import path_reflection, search_starts
from lfexplorer.montecarlo.member_search import member_samples
from lfexplorer.montecarlo.sampling import draw_delta_parameters, draw_runs
from lfexplorer.montecarlo.study import DEFAULT_DISTURBANCE

SHORT = lf.Scenario(horizon=6.0)


def _run_position(study, run):
    return int(np.flatnonzero(study.run_index == run)[0])


def _lti(deltas, run):
    order = int(deltas.order[run])
    A, B, C = deltas.A[run][:order, :order], deltas.B[run][:order], deltas.C[run][:, :order]
    return Realization(A, B, C, deltas.D[run])


# Replays of a study's runs ------------------------------------------------------------------
def test_a_replayed_random_run_is_the_studys_run_to_the_bit():
    study = lf.monte_carlo(SHORT, runs=12, seed=3, n_jobs=1, chunk_size=5, disturbance="random")
    for run in (0, 7, study.worst_run):
        shown = study.replay(run)
        at = _run_position(study, run)
        assert shown.final == np.linalg.norm(study.deviation[at])
        assert shown.gust_kind == "step" and math.isnan(shown.linear)
        np.testing.assert_array_equal(shown.delays, study.samples.delays[at])


def test_replays_of_worst_case_runs_reproduce_the_member_and_the_iqc_runs(paper_analysis):
    scenario = paper_analysis.scenario
    study = lf.monte_carlo(
        scenario, runs=20, seed=1, n_jobs=1, chunk_size=7, analysis=paper_analysis
    )
    assert study.disturbance == DEFAULT_DISTURBANCE == "worst-case"
    kinds = set()
    for run in (0, 1, 5, 13, study.worst_run):
        shown = study.replay(run, bound=paper_analysis.gamma)
        at = _run_position(study, run)
        kinds.add(shown.gust_kind)
        # The member's worst gust is computed again for this run alone: equal to rounding.
        np.testing.assert_allclose(shown.final, np.linalg.norm(study.deviation[at]), rtol=1e-10)
        if shown.gust_kind == "member worst case":
            np.testing.assert_allclose(shown.linear, study.linear_prediction[at], rtol=1e-10)
        assert shown.bound == paper_analysis.gamma
    assert kinds == {"IQC worst case", "member worst case"}


def test_a_replay_names_a_run_it_does_not_have():
    study = lf.monte_carlo(SHORT, runs=3, seed=0, n_jobs=1, disturbance="random")
    with pytest.raises(ValueError, match=r"run must be one of the study's finished runs .*got 3"):
        study.replay(3)
    with pytest.raises(ValueError, match="run must be one of"):
        study.replay("worst")


def test_replayed_trajectories_hold_together_and_match_the_reference_simulator():
    """A chain of three: every follower at trim until its cumulative delay, its formation point
    recomputed from the parent's state, the gust of unit energy, the commands within the
    rotor limits, and every vehicle's position against solve_ivp (exact delays)."""
    scenario = lf.Scenario(vehicles=3, horizon=6.0)
    study = lf.monte_carlo(scenario, runs=4, seed=2, n_jobs=1, disturbance="random")
    run = study.worst_run
    shown = study.replay(run)
    trim = scenario.trim()
    times, states = shown.times, shown.states
    assert states.shape == (3, times.size, 18) and shown.commands.shape == (3, times.size, 4)
    lags = scenario.formation.cumulative_delays(shown.delays[None])[0]
    for k in (1, 2):
        before = times <= lags[k]
        np.testing.assert_array_equal(
            states[k][before], np.broadcast_to(trim.vehicles[k], (before.sum(), 18))
        )
        separation, bearing = scenario.formation.geometry(k)
        parent = scenario.formation.parent(k)
        nominal = scenario.deviation(trim.vehicles[parent], trim.vehicles[k], follower=k)
        point = formation_point(states[parent][:, [0, 1, 8]], separation, bearing) + nominal
        np.testing.assert_allclose(shown.formation_points[k - 1], point, atol=1e-12)
    np.testing.assert_allclose(np.sum(shown.forces**2) * shown.step, 1.0, rtol=1e-12)
    vehicle = scenario.vehicle
    assert shown.commands.min() >= vehicle.min_rotor_thrust
    assert shown.commands.max() <= vehicle.max_rotor_thrust

    _, deltas, gusts = draw_runs(scenario, 2, run, run + 1)
    reference = simulate_formation(
        scenario,
        Gust.unit(*gusts[0]),
        delays=shown.delays,
        deltas=[_lti(d, 0) for d in deltas],
        t_eval=times,
        rtol=1e-12,
        atol=1e-12,
    )
    moved = np.abs(reference.states[..., :2] - trim.vehicles[:, None, :2]).max()
    assert moved > 1e-3
    error = np.abs(reference.states[..., :2] - shown.positions).max()
    assert error <= 1e-5 * moved, error / moved
    # The attitudes answer the gust's edges at once (RK4's largest errors, see batch.py).
    turned = np.abs(reference.states[..., 6:9] - trim.vehicles[:, None, 6:9]).max()
    angles = np.abs(reference.states[..., 6:9] - shown.attitudes).max()
    assert angles <= 1e-4 * turned, angles / turned


# The member search as a study ----------------------------------------------------------------
def test_the_search_study_stays_below_the_bound_on_the_linearized_loop(paper_analysis):
    scenario = paper_analysis.scenario
    study = lf.monte_carlo(
        scenario, runs=30, seed=0, n_jobs=1, disturbance="search", analysis=paper_analysis
    )
    assert study.runs == 30 and set(study.samples.gust_kind) == {1}
    # Sound: no searched member exceeds the guarantee on the loop it is proven for; and the
    # search, started from the bound's extremal members, comes within 1.5 % of it.
    assert study.linear_lower_bound <= paper_analysis.gamma
    assert study.linear_lower_bound >= 0.985 * paper_analysis.gamma
    worst = study.replay(study.worst_run, bound=paper_analysis.gamma)
    np.testing.assert_allclose(worst.final, study.lower_bound, rtol=1e-10)
    assert "searched worst members" in study.gusts


def test_search_starts_are_placed_on_the_observed_path(paper_analysis):
    chain = lf.Scenario(vehicles=3, observed=1)  # its path is the paper's pair
    placed = search_starts(paper_analysis, chain)
    pair = lf.extremal_members(paper_analysis)
    assert len(placed) == len(pair) > 0
    for member, start in zip(placed, pair, strict=True):
        assert len(member.deltas) == 3 and member.delays.shape == (2,)
        np.testing.assert_array_equal(member.deltas[1].U, start.deltas[1].U)
        np.testing.assert_array_equal(member.deltas[1].poles, start.deltas[1].poles)
        assert member.delays[0] == start.delays[0]
        assert member.deltas[2].norm() == 0.0 and member.delays[1] == 0.0
    # The star's follower at -phi is analysed as the pair at +phi: its members are reflected.
    mirrored = search_starts(paper_analysis, lf.Scenario(vehicles=3, topology="star", observed=2))
    assert len(mirrored) == len(pair)
    M = mixer(paper_analysis.scenario.vehicle)
    P = np.linalg.inv(M) @ np.diag([1.0, -1.0, 1.0, -1.0]) @ M  # y -> -y on the rotors
    for member, start in zip(mirrored, pair, strict=True):
        for reflected, original in (
            (member.deltas[0], start.deltas[0]),
            (member.deltas[2], start.deltas[1]),
        ):
            A, B, C, D, _, _ = original.realization()
            Ar, Br, Cr, Dr, _, _ = reflected.realization()
            # The same dynamics seen through the reflection: Delta' = P Delta P^T.
            np.testing.assert_allclose(Ar, A, atol=1e-12)
            np.testing.assert_allclose(Br, B @ P.T, atol=1e-12)
            np.testing.assert_allclose(Cr, P @ C, atol=1e-12)
            np.testing.assert_allclose(Dr, P @ D @ P.T, atol=1e-12)
        assert member.delays[1] == start.delays[0]


def test_far_side_paths_of_a_star_and_a_v_are_mirror_images():
    star = lf.Scenario(vehicles=3, topology="star")
    v = lf.Scenario(vehicles=5, topology="V")
    assert path_reflection(star, star.reduced()) == -1  # follower 2 at -phi
    assert path_reflection(dataclasses.replace(star, observed=1), lf.Scenario()) == 1
    sides = {
        k: path_reflection(
            dataclasses.replace(v, observed=k), dataclasses.replace(v, observed=k).reduced()
        )
        for k in range(1, 5)
    }
    assert sorted(sides.values()) == [-1, -1, 1, 1], sides
    assert path_reflection(v, lf.Scenario(vehicles=4)) == 0  # another path


# The worst case ------------------------------------------------------------------------------
def test_the_worst_case_reaches_the_bound_from_below(paper_analysis):
    scenario = paper_analysis.scenario
    found = lf.worst_case(scenario, analysis=paper_analysis, candidates=100, generations=3, keep=4)
    assert found.status == "found"
    assert found.linear <= found.bound  # the linearized loop, which the bound covers
    assert found.nonlinear >= 0.98 * found.bound
    assert found.nonlinear >= found.search.lower_bound  # at least the member search's best
    assert found.check.status in ("consistent", "nonlinear excess")
    assert "members scored" in found.message
    assert json.dumps(found.rows())


def test_cli_worst_case_writes_a_playable_animation(tmp_path, capsys):
    path = tmp_path / "worst.html"
    argv = ["worst-case", "--horizon", "5", "--starts", "1", "-o", str(path), "--json"]
    assert main(argv) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["output"] == str(path)
    worst = record["worst_case"]
    bound = record["analysis"]["upper_bound_m"]
    assert worst["bound_m"] == bound
    assert worst["linear_m"] <= bound and worst["nonlinear_m"] >= 0.95 * bound
    html = path.read_text(encoding="utf-8")
    assert "lf-replay-slider" in html and "lf-replay-frames" in html
    assert main(["worst-case", "--seed", "-1"]) == 2


# The animation's data --------------------------------------------------------------------------
def test_frames_cover_the_whole_run_and_the_gust_arrow_is_scaled():
    assert frame_indices(800).size == FRAMES and frame_indices(800)[[0, -1]].tolist() == [0, 800]
    assert frame_indices(50).tolist() == list(range(51))
    study = lf.monte_carlo(SHORT, runs=4, seed=0, n_jobs=1, disturbance="random")
    shown = study.replay(study.worst_run, bound=0.3)
    data = frame_data(shown)
    assert data["t"][0] == 0.0 and data["t"][-1] == SHORT.horizon
    np.testing.assert_allclose(data["distance"][-1], shown.final)
    arrow = np.hypot(data["ax"], data["ay"]).max()
    np.testing.assert_allclose(arrow, 0.5 * SHORT.separation)
    layout = replay_figure(shown)
    assert layout.select_one({"name": "lf-replay-slider"}).end == len(data["t"]) - 1


def test_a_fitted_members_fast_pole_gets_a_stable_step():
    """A member fitted to an extremal signal may have a pole far above the sampled ones (here
    337 rad/s): at the studies' 25 ms RK4 diverges; the stable step keeps it finite and equal to
    a finer integration."""
    scenario = lf.Scenario(horizon=4.0)
    rng = np.random.default_rng(0)
    fast = dataclasses.replace(
        draw_delta_parameters(rng, scenario.bound, order=1), poles=np.array([337.0])
    )
    slow = draw_delta_parameters(rng, scenario.bound)
    delays, deltas = member_samples([lf.Member((slow, fast), np.array([0.5]))], scenario)
    step = stable_step(scenario.horizon, deltas)
    assert step < 1.3 / 337 + 1e-12 and stable_step(scenario.horizon, deltas[:1]) == grid_step(4.0)
    for size, finite in ((grid_step(4.0), False), (step, True)):
        steps = round(scenario.horizon / size)
        forces = np.zeros((1, steps, 2))
        forces[0, : round(1.0 / size)] = [1.0, 0.5]
        run = simulate_batch(scenario, forces, delays=delays, deltas=deltas, step=size)
        assert bool(np.all(np.isfinite(run.final))) == finite
    fine = step / 2
    forces = np.zeros((1, round(scenario.horizon / fine), 2))
    forces[0, : round(1.0 / fine)] = [1.0, 0.5]
    finer = simulate_batch(scenario, forces, delays=delays, deltas=deltas, step=fine)
    np.testing.assert_allclose(run.final, finer.final, rtol=1e-6)


def test_a_far_side_follower_is_driven_by_the_reflected_members_and_gust():
    """A star's follower at -phi is analysed as the pair at +phi: the search starts from the
    reflected extremal members, and the analysis's (reflected) worst-case gust drives the
    nonlinear vehicles farther than the members' own (measured 0.4501 against 0.4405 m)."""
    star = lf.Scenario(vehicles=3, topology="star", horizon=10.0)
    analysis = lf.analyze(star)
    found = lf.worst_case(star, analysis=analysis, candidates=100, generations=2, keep=4)
    assert found.linear <= found.bound
    assert found.nonlinear >= 0.98 * found.bound
    assert found.replay.gust_kind == "IQC worst case"
    with pytest.raises(ValueError, match="analysis must be lfexplorer.analyze of this scenario"):
        lf.worst_case(lf.Scenario(horizon=10.0), analysis=analysis)
