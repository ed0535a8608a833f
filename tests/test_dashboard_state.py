"""The dashboard's state driven without a browser: results, superseding, cancellation, errors."""

from __future__ import annotations

import re
import subprocess
import sys
import threading

import pytest

import lfexplorer.dashboard.state as state_module
from lfexplorer.dashboard.state import DashboardState

FAST = {"horizon": 10.0, "runs": 100}


@pytest.fixture
def state():
    created = []

    def make(**options):
        s = DashboardState(**{**FAST, **options})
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
    original = state_module.monte_carlo

    def recording(*args, **kwargs):
        result = original(*args, **kwargs)
        finished.append(result)
        return result

    monkeypatch.setattr(state_module, "monte_carlo", recording)
    s = state(runs=2000)
    started = threading.Event()
    s.param.watch(lambda event: started.set(), ["mc_done"])
    assert started.wait(120)  # the first study is running
    s.seed = 1  # supersede it
    assert s.wait(300)
    assert finished[0].partial and finished[0].status == "cancelled"
    assert finished[0].runs < 2000
    assert not finished[-1].partial and s.study is finished[-1]
    assert s.study.seed == 1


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
