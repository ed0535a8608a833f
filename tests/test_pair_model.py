"""The formation model: trim, nonlinear simulator, linear model and its LFT, the paper scenario."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import lfexplorer as lf
from lfexplorer.formation.uav.dynamics import STATES
from lfexplorer.formation.uav.formation_law import transmitted
from lfexplorer.formation.uav.reference_members import random_delta
from lfexplorer.formation.uav.simulate import Gust, simulate

SCENARIO = lf.paper_scenario()


def test_trim_is_an_equilibrium():
    """Straight level flight at 10 m/s and 30 m in formation: both right-hand sides vanish."""
    trim = SCENARIO.trim()
    leader, _ = SCENARIO.leader_rhs(trim.leader, np.zeros(4), np.zeros(2))
    follower, _ = SCENARIO.follower_rhs(trim.follower, transmitted(trim.leader), np.zeros(4))
    assert np.abs(leader).max() < 1e-8
    assert np.abs(follower).max() < 1e-8
    assert math.degrees(trim.leader[7]) == pytest.approx(3.9, abs=0.3)  # a few degrees of pitch
    assert np.allclose(SCENARIO.deviation(trim.leader, trim.follower), 0.0, atol=1e-12)


def test_no_gust_stays_in_formation():
    run = simulate(SCENARIO, Gust(1.0, 1.0, 0.0, 0.0), delay=0.5)
    assert np.abs(run.deviation).max() < 1e-5


def test_follower_returns_from_an_offset():
    """A 1 m initial offset of the follower decays with the default gains (via a gust-free run
    started off the formation point, integrated directly)."""
    scenario = SCENARIO
    trim = scenario.trim()
    x2 = trim.follower.copy()
    x2[0] += 1.0
    link = transmitted(trim.leader)

    def rhs(_t, x):
        return scenario.follower_rhs(x, link, np.zeros(4))[0]

    solution = solve_ivp(rhs, (0.0, 20.0), x2, rtol=1e-8, atol=1e-10, t_eval=[0.0, 10.0, 20.0])
    error = [np.linalg.norm(scenario.deviation(trim.leader, x)) for x in solution.y.T]
    assert error[0] == pytest.approx(1.0)
    assert error[1] < 0.1 and error[2] < 0.01


@pytest.mark.parametrize("tau", [0.0, 0.1, 0.25, 0.4, 0.5])
def test_nominal_loop_is_stable_for_every_delay(tau):
    """Closed loop of the linear model with the delay as a Pade(8) model: Hurwitz, except the
    leader's drift modes (plan-frame X, Y and heading integrate: eigenvalue 0)."""
    import control

    model = SCENARIO.linearize()
    A, B, C = model.A, model.B, model.C
    wt, vt = slice(8, 13), slice(8, 13)
    assert np.all(model.D[vt, wt] == 0)  # the link is a feed-forward path
    closed = A
    if tau > 0:
        num, den = control.pade(tau, 8)
        pade = control.ss(control.tf(num, den))
        # Delay deviation per channel: Pade - 1; w_tau = Cd z + Dd v_tau, z' = Ad z + Bd v_tau.
        Ad, Bd = np.kron(np.eye(5), pade.A), np.kron(np.eye(5), pade.B)
        Cd, Dd = np.kron(np.eye(5), pade.C), np.kron(np.eye(5), pade.D - 1.0)
        closed = np.block(
            [
                [A + B[:, wt] @ Dd @ C[vt], B[:, wt] @ Cd],
                [Bd @ C[vt], Ad],
            ]
        )
    eig = np.linalg.eigvals(closed)
    drift = np.abs(eig) < 1e-6
    assert drift.sum() == 3
    assert eig[~drift].real.max() < -0.05


@pytest.mark.parametrize("tau", [0.0, 0.25, 0.5])
def test_delayed_simulation_returns_to_formation(tau):
    """The nonlinear loop recovers from a lateral gust for delays across [0, tau_max]."""
    run = simulate(SCENARIO, Gust.unit(1.0, 1.0, math.pi / 2), delay=tau, rtol=1e-7, atol=1e-9)
    peak = np.abs(run.deviation).max()
    assert peak > 0.05
    assert np.linalg.norm(run.deviation[-1]) < 0.05 * peak


def linear_response(scenario, gust, delay, leader_delta, follower_delta, t_eval):
    """delta_E(t) of the linear model, cascade-simulated with an exact delay like the
    nonlinear reference (independent of the IQC machinery)."""
    model = scenario.linearize()
    A, B, C, D = model.A, model.B, model.C, model.D
    S, F = slice(0, STATES), slice(STATES, 2 * STATES)
    w1, w2, wt, d = slice(0, 4), slice(4, 8), slice(8, 13), slice(13, 15)
    v1, v2, vt, e = w1, w2, wt, d

    def leader_rhs(t, z):
        x, xi = z[:STATES], z[STATES:]
        v = C[v1, S] @ x
        w = leader_delta.C @ xi + leader_delta.D @ v
        dx = A[S, S] @ x + B[S, w1] @ w + B[S, d] @ gust.force(t)
        return np.concatenate([dx, leader_delta.A @ xi + leader_delta.B @ v])

    edges = sorted({0.0, *gust.edges, scenario.horizon})
    pieces, z = [], np.zeros(STATES + leader_delta.states)
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sol = solve_ivp(
            leader_rhs, (a, b), z, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True
        )
        pieces.append((a, b, sol.sol))
        z = sol.y[:, -1]

    def leader(t):
        for a, b, sol in pieces:
            if t <= b:
                return sol(min(max(t, a), b))[:STATES]
        return pieces[-1][2](scenario.horizon)[:STATES]

    # Follower: x2' = A_FF x2 + A_FS-part via received signals; received = C_vt x1(t - tau).
    B_received = B[F, wt]

    def follower_rhs(t, z):
        x, xi = z[:STATES], z[STATES:]
        received = C[vt, S] @ leader(t - delay) if t >= delay else np.zeros(5)
        v = C[v2, F] @ x + D[v2, wt] @ received
        w = follower_delta.C @ xi + follower_delta.D @ v
        dx = A[F, F] @ x + B_received @ received + B[F, w2] @ w
        return np.concatenate([dx, follower_delta.A @ xi + follower_delta.B @ v])

    edges = sorted(
        {
            0.0,
            scenario.horizon,
            *(
                x
                for x in (delay, *gust.edges, *(g + delay for g in gust.edges))
                if 0 < x < scenario.horizon
            ),
        }
    )
    out, z = [], np.zeros(STATES + follower_delta.states)
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        inside = t_eval[(t_eval >= a) & (t_eval <= b)]
        sol = solve_ivp(
            follower_rhs, (a, b), z, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True
        )
        for t in inside:
            out.append((t, C[e, S] @ leader(t) + C[e, F] @ sol.sol(t)[:STATES]))
        z = sol.y[:, -1]
    values = {}
    for t, value in out:
        values[t] = value
    return np.array([values[t] for t in t_eval])


def test_linear_model_reproduces_the_nonlinear_response():
    """Small gust (||d||_2 = 0.01), fixed Delta_1, Delta_2 and tau = 0.3 s: delta_E(t) of the
    linear model and of the nonlinear simulator agree within 2 % of the peak, all horizon."""
    rng = np.random.default_rng(3)
    deltas = random_delta(rng, 0.2), random_delta(rng, 0.2)
    gust = Gust.unit(3.0, 2.0, 2.0).scaled(0.01)
    t_eval = np.linspace(0.0, SCENARIO.horizon, 201)
    nonlinear = simulate(
        SCENARIO,
        gust,
        delay=0.3,
        leader_delta=deltas[0],
        follower_delta=deltas[1],
        t_eval=t_eval,
        rtol=1e-10,
        atol=1e-12,
    )
    linear = linear_response(SCENARIO, gust, 0.3, deltas[0], deltas[1], t_eval)
    peak = np.abs(linear).max()
    assert peak > 1e-3
    assert np.abs(nonlinear.deviation - linear).max() <= 0.02 * peak


@pytest.mark.parametrize(
    "change,match",
    [
        (dict(bound=1.0), r"bound must be in \[0, 1\); got 1"),
        (dict(bound=-0.1), r"bound must be in \[0, 1\); got -0.1"),
        (dict(max_delay=-0.5), r"max_delay must be in \[0, inf\]; got -0.5"),
        (dict(horizon=0.0), r"horizon must be in \(0, inf\]; got 0"),
        (dict(separation=0.0), r"separation must be in \(0, inf\]; got 0"),
        (dict(bearing_deg=90.0), r"bearing_deg must be in \(-90, 90\); got 90"),
        (dict(bearing_deg=-95.0), r"bearing_deg must be in \(-90, 90\); got -95"),
        (dict(k_v=math.nan), r"k_v must be a number in \[0, inf\]; got nan"),
        (dict(speed=math.nan), r"speed must be a number"),
        (dict(delay_cover="cubic"), r"delay_cover must be one of 'first', 'second'; got 'cubic'"),
        (
            dict(max_delay=30.0, horizon=20.0),
            r"max_delay must be at most horizon \(20 s\): a link delay longer than the mission "
            r"is not analysed; got 30",
        ),
        (dict(horizon=0.3), r"max_delay must be at most horizon \(0.3 s\).*; got 0.5"),
    ],
)
def test_scenario_validation(change, match):
    with pytest.raises(ValueError, match=match):
        lf.Scenario(**change)


def test_a_delay_range_as_long_as_the_horizon_is_accepted():
    assert lf.Scenario(max_delay=20.0, horizon=20.0).max_delay == 20.0


def test_uncertain_system_shape():
    system = SCENARIO.uncertain_system()
    assert system.states == 2 * STATES
    assert [type(b).__name__ for b in system.blocks] == [
        "DynamicUncertainty",
        "DynamicUncertainty",
        "DelayUncertainty",
    ]
    assert system.n_d == 2 and system.n_e == 2
    assert system.blocks[2].channels == 5 and system.blocks[0].inputs == 4
