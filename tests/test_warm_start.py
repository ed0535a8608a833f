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
