"""The dashboard's state driven without a browser: results, superseding, cancellation, errors."""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

import lfexplorer as lf
import lfexplorer.montecarlo as montecarlo_module
from lfexplorer.cache import ResultCache
from lfexplorer.dashboard import ondemand, scheduler, summary
from lfexplorer.dashboard.jobs import shared_board
from lfexplorer.dashboard.state import DashboardState
from lfexplorer.dashboard.summary import dashboard_message
from lfexplorer.engine.remedies import Remedy, advice
from lfexplorer.formation.fields import quick_seconds
from lfexplorer.formation.scenario import paper_scenario
from lfexplorer.montecarlo.parallel import FIRST_CHUNK

FAST = {"horizon": 10.0, "runs": 100}


@pytest.fixture
def cache(tmp_path):
    return ResultCache(tmp_path / "cache")


@pytest.fixture
def state(cache):
    created = []

    def make(**options):
        options = {**FAST, **options}
        options.setdefault("cache", cache)
        options.setdefault("prefetch", False)
        s = DashboardState(**options)
        created.append(s)
        return s

    yield make
    for s in created:
        s.close()


def test_state_module_imports_no_panel():
    code = "import sys, lfexplorer.dashboard.state; print('panel' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_first_results_arrive_and_are_consistent(state):
    s = state()
    assert s.wait(240)
    summary = s.summary()
    assert re.fullmatch(r"\d+\.\d{3} m", summary["upper"])
    assert re.fullmatch(r"\d+\.\d{3} m", summary["lower"])
    # The proven lower bound on what the IQC class can certify, with its distance to the bound.
    assert re.fullmatch(r"\d+\.\d{3} m \(\d+\.\d{2} % below\)", summary["class_lower"])
    assert s.study.lower_bound <= s.analysis.gamma
    assert summary["consistent"]
    assert summary["runs"] == "100 of 100"
    assert s.analysis.scenario.horizon == 10.0
    assert s.mc_done == s.mc_total == 100


def test_a_newer_generation_is_never_overwritten_by_a_stale_one(state):
    s = state()
    seen = []
    s.param.watch(lambda event: seen.append((s.generation, event.new)), ["analysis"])
    s.bound = 0.15
    s.bound = 0.25  # supersedes the previous two generations at once
    assert s.wait(240)
    assert s.analysis.scenario.bound == 0.25
    assert s.study.scenario.bound == 0.25
    landed = [result for _, result in seen if result is not None]
    # Whatever landed before, the last analysis is the newest scenario's, and every analysis
    # that landed belonged to the generation current at that moment.
    assert landed[-1].scenario.bound == 0.25
    for generation, result in seen:
        if result is not None and generation == s.generation:
            assert result.scenario.bound == 0.25


def test_superseded_monte_carlo_is_cancelled(state, monkeypatch):
    finished = []
    original = montecarlo_module.monte_carlo

    def recording(*args, **kwargs):
        result = original(*args, **kwargs)
        finished.append(result)
        return result

    monkeypatch.setattr(montecarlo_module, "monte_carlo", recording)
    s = state(runs=2000)
    started = threading.Event()
    s.param.watch(lambda event: started.set(), ["mc_done"])
    assert started.wait(120)  # the first study is running
    messages = []
    s.param.watch(lambda event: messages.append(event.new), ["mc_message"])
    s.seed = 1  # supersede it
    assert s.wait(300)
    # The superseded study's cancellation is never shown as the new one's status.
    shown = [m for m in messages if "cancelled" in m]
    assert not shown, (shown, s.analysis_message)
    assert s.mc_state == "finished"
    assert finished[0].partial and finished[0].status == "cancelled"
    assert finished[0].runs < 2000
    assert not finished[-1].partial and s.study is finished[-1]
    assert s.study.seed == 1


def test_the_first_cloud_shown_holds_the_first_chunks_of_both_workers(state):
    # Each published study redraws every plot: the two first chunks (100 runs each) that come
    # in together are shown once, as 200 runs, not as 100 and then 200.
    s = state(runs=600, autostart=False)
    shown = []
    s.param.watch(
        lambda event: shown.append((time.perf_counter(), event.new)) if event.new else None,
        ["study"],
    )
    began = time.perf_counter()
    s.start()
    assert s.wait(240)
    first_time, first = next((when, study) for when, study in shown if study.partial)
    quick = first_time - began < scheduler.PARTIAL_STUDY_SECONDS
    assert s.first_cloud == 2 * FIRST_CHUNK  # two workers
    assert first.runs >= s.first_cloud or not quick
    assert shown[-1][1].runs == 600 and not shown[-1][1].partial


def test_a_value_sent_back_rounded_starts_nothing(state):
    s = state()
    generation = s.generation
    s.k_omega = 0.30000000000000004  # what a slider with step 0.05 may send for 0.3
    assert s.generation == generation
    s.k_omega = 0.35
    assert s.generation == generation + 1


def test_bad_values_cannot_be_entered(state):
    s = state()
    for name, value in (("bound", 0.7), ("max_delay", -0.1), ("horizon", 0.0), ("runs", 0)):
        with pytest.raises(ValueError):
            setattr(s, name, value)


def test_an_unstable_case_is_a_message_not_a_traceback(state):
    s = state(bound=0.59, horizon=40.0, runs=20)
    assert s.wait(300)
    assert s.analysis is not None
    assert s.summary()["upper"] == "none (inf)"
    assert "not robustly stable" in s.analysis_message
    assert "Traceback" not in s.analysis_message
    assert s.summary()["gap"] == "-"
    assert s.summary()["class_lower"] == "-"  # no lower bound is claimed without a bound


def test_a_formation_of_three_is_analysed_and_simulated(state):
    s = state(vehicles=3, topology="star", horizon=5.0)
    assert s.wait(400)
    assert s.analysis.scenario.vehicles == 3 and s.analysis.scenario.topology == "star"
    assert s.study.scenario.vehicles == 3
    assert s.study.lower_bound <= s.analysis.gamma
    generation = s.generation
    s.topology = "chain"
    assert s.generation == generation + 1  # a new formation is a new scenario
    s.topology = "chain"
    assert s.generation == generation + 1  # the same value again starts nothing


def test_a_bare_state_computes_nothing_until_started(cache):
    s = DashboardState(autostart=False, cache=cache, **FAST)
    try:
        time.sleep(0.5)
        assert s.generation == 0 and s.analysis_state == "idle" and s.mc_state == "idle"
        assert not any(cache.location.rglob("output.pkl"))
    finally:
        s.close()


def test_a_larger_sets_bound_is_shown_at_once_then_the_exact_one(state, cache):
    short = {"horizon": 4.0, "runs": 20}
    larger = cache.analysis(
        dataclasses.replace(paper_scenario(), horizon=4.0, bound=0.22, max_delay=0.5)
    )
    began = time.perf_counter()
    s = state(bound=0.2, **short)
    seen = threading.Event()
    s.param.watch(lambda event: event.new is not None and seen.set(), ["provisional"])
    assert seen.wait(30) or s.analysis is not None
    if s.analysis is None or s.provisional is not None:
        assert time.perf_counter() - began < 10.0  # generous: it is a file read
        assert s.provisional.gamma == larger.gamma
        assert "valid for bound = 0.2" in s.analysis_message
        assert "valid, from a larger set" in s.summary()["upper"]
    assert s.wait(240)
    assert s.provisional is None and s.analysis.scenario.bound == 0.2
    assert s.analysis_state == "finished" and "waited" in s.summary()["iqc_time"]
    # Stored now: a second session (tab) shows it without computing.
    other = state(bound=0.2, **short)
    assert other.wait(60)
    assert other.analysis.gamma == s.analysis.gamma
    assert "(stored result)" in other.analysis_message


def test_a_gain_step_shows_a_warm_started_bound_before_the_exact_one(state, cache):
    s = state(horizon=3.0, runs=20)
    assert s.wait(240)
    board = s._board
    acquire = board.acquire

    class HeldBack:
        """The exact analysis's job, answering only once a provisional bound is shown."""

        def __init__(self, job):
            self.job = job

        def result(self):
            deadline = time.monotonic() + 120
            while s.provisional is None and time.monotonic() < deadline:
                time.sleep(0.05)
            return self.job.result()

    board.acquire = lambda scenario, **options: HeldBack(acquire(scenario, **options))
    try:
        s.k_v = 0.55  # no stored and no larger set: the warm start from K_v = 0.5 runs
        deadline = time.monotonic() + 120
        while s.provisional is None and time.monotonic() < deadline:
            time.sleep(0.05)
        warm = s.provisional
        assert isinstance(warm, lf.FormationAnalysis) and warm.scenario.k_v == 0.55
        assert "valid, from a warm start" in s.summary()["upper"]
        assert "from the certificate of" in s.analysis_message
        assert "re-certified at a similar case's multipliers" in warm.message
        assert "K_v = 0.5 1/s" in s.analysis_message
        assert s.wait(240)
    finally:
        board.acquire = acquire
    exact = s.analysis
    assert exact.scenario.k_v == 0.55 and s.provisional is None
    # Both are bounds of the same IQC class for the same values: none below its proven floor.
    assert warm.gamma >= exact.class_lower_bound
    assert warm.gamma == pytest.approx(exact.gamma, rel=0.02)
    assert cache.cached_analysis(exact.scenario).gamma == exact.gamma  # the cold one is stored


def test_a_long_path_shows_a_quick_bound_before_the_exact_one(state, cache, monkeypatch):
    """From six vehicles on (here from two, so that the test is quick) a cold start first runs
    the quick pass (a small optimizer budget, no gap proof) and shows its valid bound, then
    the exact analysis, which alone is stored."""
    monkeypatch.setattr(scheduler, "QUICK_VEHICLES", 2)
    board = shared_board(cache)
    acquire = board.acquire
    holder = {}

    class HeldBack:
        """The exact analysis's job, answering only once a provisional bound is shown."""

        def __init__(self, job):
            self.job = job

        def result(self):
            deadline = time.monotonic() + 120
            while holder["state"].provisional is None and time.monotonic() < deadline:
                time.sleep(0.05)
            return self.job.result()

    monkeypatch.setattr(board, "acquire", lambda scenario, **o: HeldBack(acquire(scenario, **o)))
    s = holder["state"] = state(horizon=3.0, runs=20, autostart=False)
    s.start()
    deadline = time.monotonic() + 120
    while s.provisional is None and time.monotonic() < deadline:
        time.sleep(0.05)
    quick = s.provisional
    assert isinstance(quick, lf.FormationAnalysis) and quick.scenario == s.scenario()
    assert "valid, a quick first pass" in s.summary()["upper"]
    assert "a quick first pass: 10 multiplier evaluations" in s.analysis_message
    assert s.wait(240)
    exact = s.analysis
    assert s.provisional is None and exact.scenario == quick.scenario
    assert quick.gamma >= exact.class_lower_bound
    assert quick.gamma == pytest.approx(exact.gamma, rel=0.05)
    assert cache.cached_analysis(exact.scenario).gamma == exact.gamma  # the exact one is stored


def test_the_quick_pass_says_how_long_each_part_takes():
    chain = lf.Scenario(vehicles=8)
    message = summary.quick_message(chain)
    assert message.startswith("running: a quick first bound of these values (a path of 8")
    assert "expect about 88 s" in message and "then the exact one (about 2.8 min more)" in message
    # Beyond the measured entries, like the cube of N from the nearest one below.
    assert quick_seconds(9) == pytest.approx(quick_seconds(8) * (9 / 8) ** 3)
    assert quick_seconds(6) < quick_seconds(7) < quick_seconds(8) < quick_seconds(10)


def test_closing_a_session_stops_its_analysis(state, cache):
    s = state(horizon=4.0, runs=20)
    deadline = time.monotonic() + 30
    while not s._held and time.monotonic() < deadline:
        time.sleep(0.05)
    assert s._held, "the analysis job did not start"
    ((_, job),) = s._held
    s.close()
    assert job.done()
    assert not shared_board(cache).running(s.scenario())


def test_the_idle_state_analyses_the_neighbours(state, cache):
    s = state(horizon=3.0, runs=20, prefetch=True)
    assert s.wait(240)
    neighbours = s.neighbours()
    assert len(neighbours) == 14  # every field one step either way, within its range
    assert neighbours[0].bound == 0.21 and neighbours[1].bound == 0.19
    deadline = time.monotonic() + 240
    while not cache.has_analysis(neighbours[0]) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert cache.has_analysis(neighbours[0])
    s.bound = 0.21  # now one step up: stored, shown at once
    assert s.wait(30)
    assert "(stored result)" in s.analysis_message
    name, values, bounds, current = s.trend
    assert name == "bound" and 0.2 in values and 0.21 in values and current == 0.21


def test_advice_names_what_the_dashboard_offers():
    remedies = (Remedy.MORE_EVALUATIONS, Remedy.NEARBY_MULTIPLIERS, Remedy.LESS_UNCERTAINTY)
    loose = SimpleNamespace(
        message=f"worst-case gain <= 1.2, valid but maybe loose: {advice(*remedies)}",
        remedies=remedies,
    )
    shown = dashboard_message(loose)
    assert "max_evaluations=," not in shown and "initial_multipliers= of" not in shown
    assert "'lfexplorer analyze' with a larger --max-evaluations" in shown
    assert "the sliders b and tau_max" in shown and shown.startswith("worst-case gain <= 1.2")
    assert dashboard_message(SimpleNamespace(message="bounded", remedies=())) == "bounded"


def test_the_v_formation_and_the_observed_follower_are_chosen(cache):
    """N up to 10, the V formation and the observed follower reach the scenario; the running
    message says how long the analysis of that path is expected to take."""
    from lfexplorer.dashboard.summary import running_message

    def chosen(**values):
        s = DashboardState(autostart=False, cache=cache, **{**FAST, **values})
        try:
            return s.scenario()
        finally:
            s.close()

    scenario = chosen(vehicles=10, topology="V", observed=7)
    assert scenario.observed == 7 and scenario.formation.path(7) == (0, 1, 3, 5, 7)
    assert scenario.reduced().vehicles == 5
    assert "a path of 5 vehicles: expect about 60 s on 2 cores" in running_message(scenario)
    assert chosen(vehicles=10, observed=0).observed is None  # 0: the last follower
    with pytest.raises(ValueError, match=r"observed must be an integer in \[1, 3\]"):
        chosen(vehicles=4, observed=9)


def test_the_idle_state_bounds_the_other_followers_first(state, cache):
    """The followers table fills in: the prefetcher analyses every other follower before the
    sliders' neighbours, and each follower's bound is its own stored analysis."""
    from lfexplorer.dashboard.panels import followers_text
    from lfexplorer.dashboard.views import report_html

    s = state(vehicles=3, topology="star", horizon=3.0, runs=20, prefetch=True)
    assert s.wait(240)
    first, last = s.followers()
    assert first.observed == 1 and last.observed is None  # the dashboard's 0: the last
    assert s.follower_bounds[1] == s.analysis.gamma
    deadline = time.monotonic() + 240
    while math.isnan(s.follower_bounds[0]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert s.follower_bounds[0] == cache.cached_analysis(first).gamma
    assert not any(cache.has_analysis(n) for n in s.neighbours())  # the neighbours come later
    table = followers_text(s)
    assert "| 1 | 0 |" in table and "| 2 | 0 |" in table and "not analysed yet" not in table
    assert f"{s.follower_bounds[0]:.4f} m" in table
    assert f"{s.follower_bounds[0]:.4f} m" in report_html(s)  # the download shows them too
    s.vehicles = 2
    assert s.wait(240) and s.follower_bounds == () and followers_text(s) == ""


def test_an_advanced_field_is_a_scenario_change_like_the_sliders(state):
    s = state(runs=20)
    assert s.wait(240)
    base = s.analysis.gamma
    s.controller_velocity = 0.5  # the inner velocity loop (issue 25: -42 % on the paper's pair)
    assert s.wait(240)
    assert s.moved == "controller.velocity"
    assert s.analysis.scenario.controller.velocity == 0.5
    assert s.study.scenario.controller.velocity == 0.5
    assert s.analysis.gamma < base
    assert "velocity-loop gain = 0.5 rad/(m/s)" in summary.values_text(s.scenario())
    name, values, bounds, current = s.trend
    assert name == "controller.velocity" and current == 0.5
    assert 0.5 in values  # the stored bound of the current value, along the moved field


def _wait_for(predicate, timeout=240.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_sensitivities_on_demand_belong_to_the_values_shown(state, monkeypatch):
    real = ondemand.sensitivity
    started, finished = threading.Event(), threading.Event()

    def two_fields(scenario, **options):  # the real computation, on two fields only
        started.set()
        try:
            return real(scenario, fields=("controller.velocity", "k_v"), **options)
        finally:
            finished.set()

    monkeypatch.setattr(ondemand, "sensitivity", two_fields)
    s = state(runs=20)
    assert s.wait(240)
    s.compute_sensitivities()
    assert s.sensitivity_state == "running"
    assert _wait_for(lambda: s.sensitivity_state != "running")
    assert s.sensitivity_state == "finished", s.sensitivity_message
    result = s.sensitivities
    assert result.scenario == s.scenario() and result.base.gamma == s.analysis.gamma
    assert [f.name for f in result.ranked()] == ["controller.velocity", "k_v"]
    assert "2 fields, 4 certified neighbours" in s.sensitivity_message
    # New values: the old sensitivities are gone, and one still running never lands.
    started.clear()
    finished.clear()
    s.compute_sensitivities()
    assert started.wait(30)
    s.bound = 0.15
    assert s.sensitivities is None and s.sensitivity_state == "idle"
    assert finished.wait(120)  # the superseded computation has returned ...
    time.sleep(0.5)  # ... and had the time to publish
    assert s.sensitivities is None and s.sensitivity_state == "idle"


def _one_field_design(monkeypatch, max_iterations):
    real = ondemand.design

    def velocity_only(scenario, *, over, **options):  # the real design, on one field
        options.update(max_iterations=max_iterations, runs=0)
        return real(scenario, over=("controller.velocity",), **options)

    monkeypatch.setattr(ondemand, "design", velocity_only)


def test_the_design_moves_the_sliders_to_its_result(state, monkeypatch):
    _one_field_design(monkeypatch, 1)
    s = state(runs=20)
    assert s.wait(240)
    assert _wait_for(lambda: s.actuators is not None, 120)  # the peak follows the bound
    assert "of the 2.5 N margin" in s.summary()["actuators"]
    assert s.actuators.scenario == s.scenario()
    generation = s.generation
    s.compute_design()
    assert s.design_state == "running"
    assert _wait_for(lambda: s.design_state != "running")
    assert s.design_state == "finished", s.design_message
    assert [i for i, _ in s.design_history] == [0, 1]
    assert s.controller_velocity == pytest.approx(0.31) and s.generation == generation + 1
    assert s.design.drift < s.design.start_drift


def test_moving_a_slider_cancels_the_design(state, monkeypatch):
    _one_field_design(monkeypatch, 5)
    s = state(runs=20)
    assert s.wait(240)
    s.compute_design()
    assert _wait_for(lambda: len(s.design_history) >= 1)  # the start is certified
    s.k_v = 0.45
    assert _wait_for(lambda: s.design_state != "running")
    assert s.design_state == "cancelled", s.design_message
    assert s.k_v == 0.45 and s.controller_velocity == 0.25  # the user's values stay


def test_the_worst_case_view_follows_the_values_and_a_picked_run(state):
    """After the study the view replays its worst run, then the worst member found (from the
    cache for a second session); a picked run replaces it until the values change."""
    s = state()
    assert s.wait(240)
    assert _wait_for(lambda: s.worst_case is not None, 240)
    found = s.worst_case
    assert s.replay is found.replay and "worst member found" in s.replay_message
    assert found.scenario == s.scenario()
    assert found.linear <= s.analysis.gamma
    run = int(s.study.run_index[3])
    assert s.replay_run(run)
    assert _wait_for(lambda: s.replay is not found.replay, 30)
    at = int(np.flatnonzero(s.study.run_index == run)[0])
    assert s.replay.final == pytest.approx(np.linalg.norm(s.study.deviation[at]), rel=1e-10)
    assert f"Run {run} of the study" in s.replay_message
    assert not s.replay_run(10**6)  # no such run: nothing changes
    s.show_worst_case()
    assert s.replay is found.replay
    s.k_v = 0.55
    assert s.replay is None and s.worst_case is None  # nothing of the old values stays shown
    s.close()
    again = state()
    assert again.wait(240)
    assert _wait_for(lambda: again.worst_case is not None, 60)  # the stored one
    assert again.worst_case.nonlinear == found.nonlinear
