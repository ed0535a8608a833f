"""The cascade start of a chain, robustly_stable and start_multipliers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import lfexplorer as lf
from lfexplorer.engine.analysis import robustly_stable
from lfexplorer.engine.extended import ExtendedSystem
from lfexplorer.engine.riccati import solve_rde
from lfexplorer.formation.cascade import (
    RATIOS,
    _label_parts,
    _roles,
    cascade_start,
    chain_multipliers,
)

CHAIN = lf.Scenario(vehicles=4, horizon=20.0)


def roles(scenario):
    return _roles(scenario.vehicles, scenario.uncertain_system())


def chain_labels(scenario):
    system = scenario.uncertain_system().without_trivial_blocks()
    return ExtendedSystem.build(system, "terminal").iqc.labels


def test_roles_follow_the_block_order_and_drop_trivial_blocks():
    assert roles(CHAIN) == [("rotor", k) for k in range(4)] + [("link", k) for k in (1, 2, 3)]
    assert roles(dataclasses.replace(CHAIN, bound=0.0)) == [("link", k) for k in (1, 2, 3)]
    assert roles(dataclasses.replace(CHAIN, max_delay=0.0)) == [("rotor", k) for k in range(4)]


def test_chain_multipliers_scale_each_follower_by_the_ratio():
    rng = np.random.default_rng(0)
    pair = dataclasses.replace(CHAIN, vehicles=2)
    pair_matrices = {}
    for label in chain_labels(pair):
        L = rng.standard_normal((2, 2)) if ".X" in label else rng.standard_normal((1, 1))
        pair_matrices[label] = L @ L.T
    out = chain_multipliers(pair_matrices, roles(pair), roles(CHAIN), 0.1)
    assert set(out) == set(chain_labels(CHAIN))
    np.testing.assert_array_equal(out["block[0].X"], pair_matrices["block[0].X"])
    for vehicle in (1, 2, 3):
        factor = 0.1 ** (vehicle - 1)
        np.testing.assert_allclose(out[f"block[{vehicle}].X"], factor * pair_matrices["block[1].X"])
        link = 3 + vehicle  # links follow the four rotor blocks
        for part in ("X[0]", "X[4]", "lambda[2]"):
            np.testing.assert_allclose(
                out[f"block[{link}].{part}"], factor * pair_matrices[f"block[2].{part}"]
            )


@pytest.fixture(scope="module")
def start():
    return cascade_start(CHAIN)


@pytest.mark.slow
def test_cascade_start_certifies_the_chain(start):
    """The start certifies robust stability, checked independently by scipy's ODE solver on
    the same Riccati data (the start itself used the Hamiltonian solver), and the same pair
    multipliers without the per-follower scaling do not certify it (the ratio matters)."""
    assert start.multipliers is not None, start.message
    assert start.ratio in RATIOS and f"{start.ratio:g} per follower" in start.message
    system = CHAIN.uncertain_system()
    assert robustly_stable(system, CHAIN.horizon, start.multipliers)
    extended = ExtendedSystem.build(system.without_trivial_blocks(), "terminal")
    M = extended.iqc.multiplier([start.multipliers[label] for label in extended.iqc.labels])
    data = extended.riccati_data(M, math.inf, disturbance=False, performance=False)
    n = data.F.shape[0]

    def rhs(_s, p):
        P = p.reshape(n, n)
        return (data.F.T @ P + P @ data.F + P @ data.G @ P + data.Q).ravel()

    # An explicit method: LSODA's dense Jacobian of the n^2 = 26896 entries would not fit.
    ode = solve_ivp(rhs, (0.0, CHAIN.horizon), data.P_T.ravel(), method="DOP853", rtol=1e-8)
    assert ode.status == 0
    P0 = ode.y[:, -1].reshape(n, n)
    hamiltonian = solve_rde(data, CHAIN.horizon)
    assert hamiltonian.exists
    np.testing.assert_allclose(hamiltonian.P0, P0, rtol=0, atol=1e-5 * np.abs(P0).max())
    chain_roles = roles(CHAIN)
    unscaled = {}
    for label, X in start.multipliers.items():
        depth = chain_roles[_label_parts(label)[0]][1]
        unscaled[label] = X / start.ratio ** max(0, depth - 1)
    assert not robustly_stable(system, CHAIN.horizon, unscaled)


def test_robustly_stable_rejects_wrong_multipliers():
    system = lf.paper_scenario().uncertain_system()
    labels = chain_labels(lf.paper_scenario())
    zeros = {label: np.zeros((2, 2)) if ".X" in label else np.zeros((1, 1)) for label in labels}
    assert not robustly_stable(system, 20.0, zeros)  # R = 0 is not negative definite
    with pytest.raises(ValueError, match="multipliers must have the labels"):
        robustly_stable(system, 20.0, {"block[0].X": np.eye(2)})
    bad = dict(zeros, **{"block[0].X": -np.eye(2)})
    with pytest.raises(ValueError, match=r"multipliers\['block\[0\].X'\] must be positive"):
        robustly_stable(system, 20.0, bad)


def test_start_multipliers_are_validated_and_exclusive(paper_analysis):
    system = lf.paper_scenario().uncertain_system()
    certificate = paper_analysis.result.multipliers
    with pytest.raises(ValueError, match="cannot be combined"):
        lf.worst_case_gain(
            system, 20.0, initial_multipliers=certificate, start_multipliers=certificate
        )
    with pytest.raises(ValueError, match="start_multipliers must have the labels"):
        lf.worst_case_gain(system, 20.0, start_multipliers={"block[0].X": np.eye(2)})


@pytest.mark.slow
@pytest.mark.xdist_group("cover-analysis")  # one worker computes paper_cover_analysis
def test_a_cold_start_from_the_certificate_keeps_its_bound(paper_cover_analysis):
    """Started (cold, no optimizer budget) from the paper analysis' certificate, the bound is
    that certificate's to the search tolerance: the start is used, and rescaled only if that
    helps."""
    scenario = paper_cover_analysis.scenario
    result = lf.worst_case_gain(
        scenario.uncertain_system(),
        scenario.horizon,
        start_multipliers=paper_cover_analysis.result.multipliers,
        max_evaluations=0,
        starts=1,
        disturbance=False,
    )
    assert result.gamma <= paper_cover_analysis.gamma * (1 + 2e-3)
    assert result.gamma >= result.nominal_gamma
