"""Warm starts of worst_case_gain: faster on a nearby problem, still verified, bad input named."""

from __future__ import annotations

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer.engine.examples import actuator_delay_loop

HORIZON = 10.0


@pytest.fixture(scope="module")
def cold():
    return lf.worst_case_gain(actuator_delay_loop(), HORIZON)


def test_warm_start_on_the_same_problem_is_as_good_and_cheaper(cold):
    warm = lf.worst_case_gain(actuator_delay_loop(), HORIZON, initial_multipliers=cold.multipliers)
    assert warm.bounded
    assert warm.gamma <= cold.gamma * (1 + 2e-3)
    assert warm.riccati_solves < cold.riccati_solves / 2


def test_warm_start_on_a_nearby_problem_is_sound_and_monotone(cold):
    # A larger uncertainty set: its bound must not fall below the smaller set's nominal gain,
    # and it is still verified from scratch (not copied from the start).
    system = actuator_delay_loop(bound=0.25)
    warm = lf.worst_case_gain(system, HORIZON, initial_multipliers=cold.multipliers)
    fresh = lf.worst_case_gain(system, HORIZON)
    assert warm.bounded and fresh.bounded
    assert warm.gamma >= cold.gamma * (1 - 2e-3)  # the set grew: gamma* cannot drop
    assert warm.gamma <= fresh.gamma * 1.02
    assert warm.gamma != cold.gamma


def test_wrong_labels_are_named(cold):
    bad = dict(cold.multipliers)
    label = next(iter(bad))
    bad["nonsense"] = bad.pop(label)
    with pytest.raises(ValueError, match="initial_multipliers must have the labels"):
        lf.worst_case_gain(actuator_delay_loop(), HORIZON, initial_multipliers=bad)


def test_wrong_shape_and_indefinite_matrices_are_named(cold):
    label = next(iter(cold.multipliers))
    wrong_shape = {**cold.multipliers, label: np.eye(7)}
    with pytest.raises(ValueError, match=r"initial_multipliers\["):
        lf.worst_case_gain(actuator_delay_loop(), HORIZON, initial_multipliers=wrong_shape)
    size = cold.multipliers[label].shape[0]
    indefinite = {**cold.multipliers, label: -np.eye(size)}
    with pytest.raises(ValueError, match="positive semidefinite"):
        lf.worst_case_gain(actuator_delay_loop(), HORIZON, initial_multipliers=indefinite)
    with pytest.raises(TypeError, match="initial_multipliers must be a dict"):
        lf.worst_case_gain(actuator_delay_loop(), HORIZON, initial_multipliers=[np.eye(2)])


#: A formation with delay cells small enough for the ODE re-check (see test_certificate).
CELLS = {"horizon": 2.0, "max_delay": 0.1, "basis_order": 0}


@pytest.fixture(scope="module")
def cells_analysis():
    return lf.analyze(lf.Scenario(**CELLS), n_jobs=1)


def test_a_recertified_neighbour_is_as_tight_as_its_own_analysis_and_its_certificate_holds(
    cells_analysis, tmp_path
):
    from lfexplorer.formation.analysis import recertify
    from lfexplorer.formation.certificate import verify_formation_certificate

    moved = cells_analysis.scenario.with_values({"controller.velocity": 0.2625, "max_delay": 0.105})
    again = recertify(cells_analysis, moved)
    cold = lf.analyze(moved, n_jobs=1)
    assert again.scenario == moved and again.delay_model == "shift"
    assert "re-certified at a similar case's multipliers" in again.message
    assert again.result.riccati_solves < cold.result.riccati_solves / 2
    assert cold.gamma * (1 - 2e-3) <= again.gamma <= cold.gamma * 1.01
    assert again.cover.cells[-1].high == pytest.approx(0.105)  # the new delay range is covered
    # The independent re-check (scipy's ODE solver, the scenario re-linearized) holds.
    verification = verify_formation_certificate(
        again.save_certificate(tmp_path / "r.json"), n_jobs=1
    )
    assert verification.verdict.value == "holds", verification.message


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"vehicles": 3}, "same formation with other numbers only"),
        ({"bound": 0.0}, "same side of 0"),
        ({"delay_model": "cover"}, "same formation"),
    ],
)
def test_a_previous_analysis_that_cannot_start_the_scenario_is_refused(
    cells_analysis, change, match
):
    import dataclasses

    from lfexplorer.formation.analysis import recertify

    with pytest.raises(ValueError, match=match) as caught:
        recertify(cells_analysis, dataclasses.replace(cells_analysis.scenario, **change))
    assert caught.value.argument == "previous"
