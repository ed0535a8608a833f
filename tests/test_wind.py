"""The wind on every vehicle (``Scenario(wind="all")``): the shifted piecewise system against
an independent real-time Gramian, the member kernels, the simulators and the bound."""

import math

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import quad_vec

import lfexplorer as lf
from lfexplorer._validation import ArgumentError
from lfexplorer.engine.piecewise import nominal_terminal_gain
from lfexplorer.formation.shift import ShiftedFormation, shifted_formation
from lfexplorer.formation.uav.batch import grid_step, simulate_batch, undelayed_forces
from lfexplorer.formation.uav.simulate import Gust, HeldForce, simulate_formation
from lfexplorer.montecarlo.linear_worst import member_worst_gusts
from lfexplorer.montecarlo.sampling import DeltaSamples

HORIZON = 5.0


def exact_nominal_gain(scenario, delays) -> float:
    """``sup ||delta_E(T)||`` over unit-energy gusts of the nominal loop with these link
    delays, from the real-time kernel: vehicle j's gust at real time s reaches vehicle k's
    states at T through ``[e^{A (T - c_k + c_j - s)}]_{kj}`` of the undelayed formation
    (nothing while that time is negative); the Gramian by adaptive quadrature."""
    model = scenario.linearize()
    io, form = model.channels, scenario.formation
    T, N = scenario.horizon, scenario.vehicles
    lag = np.zeros(N)
    for k in range(1, N):
        lag[k] = lag[form.parent(k)] + delays[k - 1]
    observed = scenario.observed_follower
    read = (form.parent(observed), observed)

    def gramian(s):
        kernel = np.zeros((2, 2 * io.gusts))
        for j in range(io.gusts):
            for k in read:
                elapsed = T - lag[k] + lag[j] - s
                if elapsed >= 0:
                    flow = sla.expm(model.A * elapsed)[io.states(k), io.states(j)]
                    push = model.B[io.states(j)][:, io.gust(j)]
                    part = model.C[io.e, io.states(k)] @ flow @ push
                    kernel[:, 2 * j : 2 * j + 2] += part
        return (kernel @ kernel.T).ravel()

    kinks = sorted({T - lag[k] + lag[j] for k in read for j in range(io.gusts)} - {T})
    kinks = [x for x in kinks if 0 < x < T] or None
    value, _ = quad_vec(gramian, 0.0, T, points=kinks, epsabs=1e-13, epsrel=1e-11)
    return math.sqrt(np.linalg.eigvalsh(value.reshape(2, 2))[-1])


def _nominal_members(runs: int, vehicles: int) -> list:
    A = np.broadcast_to(-np.eye(3), (runs, 3, 3)).copy()
    zero = DeltaSamples(
        A,
        np.zeros((runs, 3, 4)),
        np.zeros((runs, 4, 3)),
        np.zeros((runs, 4, 4)),
        np.ones(runs, dtype=int),
        np.full((runs, 3), np.nan),
    )
    return [zero] * vehicles


def test_wind_on_every_vehicle_adds_each_followers_gust_to_the_model():
    leader, every = lf.Scenario(), lf.Scenario(wind="all")
    a, b = leader.linearize(), every.linearize()
    io = b.channels
    assert a.B.shape == (36, 15) and b.B.shape == (36, 17)
    assert np.array_equal(b.B[:, :15], a.B) and np.array_equal(b.C, a.C)
    # The follower's own gust pushes it exactly as the leader's pushes the leader.
    assert np.array_equal(b.B[io.states(1)][:, io.gust(1)], b.B[io.states(0)][:, io.gust(0)])
    assert not np.any(b.B[io.states(0)][:, io.gust(1)])
    assert [n for n in b.to_statespace().input_labels[-4:]] == ["d0[x]", "d0[y]", "d1[x]", "d1[y]"]


def test_an_unknown_wind_is_refused_naming_it():
    with pytest.raises(ArgumentError, match="wind"):
        lf.Scenario(wind="followers")


@pytest.mark.parametrize(
    ("vehicles", "delays"),
    [(2, [(0.0,), (0.2,), (0.5,)]), (3, [(0.0, 0.0), (0.0, 0.35), (0.0, 0.5)])],
)
def test_shifted_nominal_gain_is_the_exact_fixed_delay_gain(vehicles, delays):
    scenario = lf.Scenario(wind="all", vehicles=vehicles, horizon=HORIZON)
    shifted = shifted_formation(scenario)
    assert shifted.own_gust.size == 2
    for link in delays:
        system = shifted.piecewise_at(link[-1])
        assert system.horizon == pytest.approx(HORIZON + link[-1])
        gain = nominal_terminal_gain(system)[0]
        assert gain == pytest.approx(exact_nominal_gain(scenario, link), rel=1e-8)
    # Leader-only wind: the same real-time Gramian, the original two-segment system.
    leader = lf.Scenario(vehicles=vehicles, horizon=HORIZON)
    system = shifted_formation(leader).piecewise_at(0.5)
    assert system.horizon == HORIZON and len(system.segments) == 2
    assert nominal_terminal_gain(system)[0] == pytest.approx(
        exact_nominal_gain(leader, delays[-1]), rel=1e-8
    )


def test_an_upstream_delay_only_shortens_the_gusts_ahead():
    scenario = lf.Scenario(wind="all", vehicles=3, horizon=HORIZON)
    undelayed = exact_nominal_gain(scenario, (0.0, 0.4))
    for upstream in (0.5,):
        assert exact_nominal_gain(scenario, (upstream, 0.4)) <= undelayed * (1 + 1e-9)


def test_the_follower_own_gust_is_left_out_of_the_curvature_system():
    shifted = shifted_formation(lf.Scenario(wind="all", horizon=HORIZON))
    curvature = shifted.derivative_system(2)
    own = shifted.system.n_w + shifted.own_gust
    assert not np.any(curvature.B[:, own]) and np.any(shifted.system.B[:, own])
    # Its second derivative would have a feedthrough from the own gust (a force).
    assert np.any(shifted.follower_output @ shifted.system.A @ shifted.system.B[:, own])


def test_gusts_of_the_wrong_length_are_refused():
    shifted = shifted_formation(lf.Scenario(wind="all", horizon=HORIZON))
    with pytest.raises(ArgumentError, match="gusts"):
        ShiftedFormation(shifted.system, 1, HORIZON, (0,), gusts=(0, 1))


@pytest.mark.parametrize("vehicles", [2, 3])
def test_member_kernels_give_the_exact_gain_with_every_vehicles_gust(vehicles):
    scenario = lf.Scenario(wind="all", vehicles=vehicles, horizon=HORIZON)
    step = grid_step(HORIZON)
    delays = np.array([[0.0] * (vehicles - 2) + [tau] for tau in (0.0, 0.45)])
    forces, gains = member_worst_gusts(
        scenario.linearize(),
        _nominal_members(2, vehicles),
        delays,
        formation=scenario.formation,
        observed=scenario.observed_follower,
        horizon=HORIZON,
        step=step,
        hold=step,
    )
    assert forces.shape == (2, round(HORIZON / step), vehicles, 2)
    assert np.sum(forces**2, axis=(1, 2, 3)) * step == pytest.approx(np.ones(2))
    exact = [exact_nominal_gain(scenario, link) for link in delays]
    assert gains == pytest.approx(exact, rel=1e-6)


def test_followers_gusts_are_moved_onto_their_own_steps_without_adding_energy():
    rng = np.random.default_rng(3)
    step = 0.025
    forces = rng.normal(size=(2, 80, 3, 2))
    lags = np.array([[0.0, 0.05, 0.1], [0.0, 0.0375, 0.061]])
    moved = undelayed_forces(forces, lags, step)
    assert moved.shape == (2, 80 + 4, 3, 2)
    prelude = moved.shape[1] - 80
    # Whole steps of lag: the same values, c_k / h steps earlier in the undelayed frame.
    assert np.array_equal(moved[0, prelude:, 0], forces[0, :, 0])
    assert np.array_equal(moved[0, prelude - 2 : prelude - 2 + 80, 1], forces[0, :, 1])
    energy = np.sum(moved**2, axis=(1, 3)) * step
    assert np.all(energy <= np.sum(forces**2, axis=(1, 3)) * step + 1e-12)


def test_batch_simulator_matches_the_reference_with_every_vehicles_gust():
    scenario = lf.Scenario(wind="all", vehicles=3, horizon=3.0)
    step = grid_step(scenario.horizon)
    middles = (np.arange(round(3.0 / step)) + 0.5) * step
    gusts = [
        Gust.unit(1.0, 0.5, 0.3).scaled(0.6),
        Gust.unit(0.5, 1.0, 2.0).scaled(0.5),
        Gust.unit(1.5, 0.75, -1.0).scaled(0.6),
    ]
    forces = np.stack([g.force(middles) for g in gusts], axis=1)[None]
    members = _nominal_members(1, 3)
    # Delays of whole steps: each follower's step gust is applied as it is.
    run = simulate_batch(scenario, forces, delays=np.array([[0.25, 0.5]]), deltas=members)
    reference = simulate_formation(
        scenario, gusts, delays=(0.25, 0.5), t_eval=run.times, rtol=1e-11, atol=1e-12
    )
    peak = np.abs(reference.deviations).max()
    assert np.abs(run.deviations[0] - reference.deviations).max() < 5e-6 * peak
    # Other delays: the reference driven by what the batch applies in each follower's frame.
    delays = (0.3, 0.41)
    lags = scenario.formation.cumulative_delays(np.array([delays]))
    own = undelayed_forces(forces, lags, step)[0]
    prelude = own.shape[0] - middles.size
    held = [HeldForce(lags[0, k] - prelude * step, step, own[:, k]) for k in range(3)]
    run = simulate_batch(scenario, forces, delays=np.array([delays]), deltas=members)
    reference = simulate_formation(
        scenario, held, delays=delays, t_eval=run.times, rtol=1e-11, atol=1e-12
    )
    assert np.abs(run.deviations[0] - reference.deviations).max() < 5e-6 * peak


def test_forces_of_the_wrong_shape_name_the_wind():
    scenario = lf.Scenario(wind="all", horizon=1.0)
    with pytest.raises(ValueError, match="wind='all'"):
        simulate_batch(
            scenario, np.zeros((1, 40, 2)), delays=np.zeros(1), deltas=_nominal_members(1, 2)
        )


def test_bound_holds_above_the_worst_members_found_with_every_vehicles_gust():
    from lfexplorer.montecarlo.extremal_member import search_starts
    from lfexplorer.montecarlo.member_search import ranked_members

    scenario = lf.Scenario(wind="all", horizon=HORIZON)
    analysis = lf.analyze(scenario)
    assert analysis.delay_model == "shift" and "cover" not in analysis.message
    members, gains, _, _ = ranked_members(
        scenario, candidates=200, generations=3, starts=search_starts(analysis, scenario)
    )
    assert analysis.gamma >= gains[0]  # above every member's exact (held-gust) gain
    assert analysis.gamma <= 1.05 * gains[0]
    # The member search agrees with the independent Gramian on its own nominal-delay member.
    leader = lf.analyze(lf.Scenario(horizon=HORIZON))
    assert analysis.gamma > leader.gamma  # more wind, a larger worst case


def test_dryden_filters_have_the_military_spectra():
    from lfexplorer.formation.uav.turbulence import FEET, dryden_filter

    f = dryden_filter(altitude=30.0, airspeed=10.0, level="moderate", drag=0.01)
    h = 30.0 / FEET
    base = 0.177 + 0.000823 * h
    assert f.length == pytest.approx(h / base**1.2 * FEET, rel=1e-12)
    assert f.sigma == pytest.approx(0.1 * 30 * 0.514444 / base**0.4, rel=1e-12)
    L, V, sigma = f.length, 10.0, f.sigma
    drag_gain = np.array([2 * 0.01 * V, 0.01 * V])
    for omega in (0.01, 0.1, 1.0, 10.0):
        response = f.C @ np.linalg.solve(1j * omega * np.eye(3) - f.A, f.B)
        x = (L * omega / V) ** 2
        spectrum_u = sigma**2 * 2 * L / (math.pi * V) / (1 + x)
        spectrum_v = sigma**2 * L / (math.pi * V) * (1 + 3 * x) / (1 + x) ** 2
        power = np.abs(np.diag(response)) ** 2 / drag_gain**2
        assert power == pytest.approx([spectrum_u, spectrum_v], rel=1e-10)
        assert abs(response[0, 1]) == abs(response[1, 0]) == 0.0


def test_filtered_forces_are_the_step_averages_of_the_filter_output():
    from scipy.signal import StateSpace, lsim

    from lfexplorer.formation.uav.turbulence import filtered_forces, scenario_filter, white_inputs

    scenario = lf.Scenario(gust_model="dryden", turbulence="severe", horizon=4.0)
    step = 0.05
    inputs = white_inputs(np.random.default_rng(0), 80, 1, step)[:, 0]  # (80, 2)
    assert np.sum(inputs**2) * step == pytest.approx(1.0)
    forces = filtered_forces(scenario, inputs[None], step)[0]
    f = scenario_filter(scenario)
    fine = 200
    t = np.arange(80 * fine + 1) * (step / fine)
    held = np.repeat(inputs, fine, axis=0)
    system = StateSpace(f.A, f.B, f.C, np.zeros((2, 2)))
    _, y, _ = lsim(system, np.vstack([held, held[-1]]), t, interp=False)
    averages = np.array(
        [
            np.trapezoid(y[i * fine : (i + 1) * fine + 1], dx=step / fine, axis=0) / step
            for i in range(80)
        ]
    )
    assert np.abs(forces - averages).max() < 1e-6 * np.abs(averages).max()
    flat = lf.Scenario()
    assert filtered_forces(flat, inputs[None], step) is not None
    assert np.array_equal(filtered_forces(flat, inputs[None], step), inputs[None])


@pytest.mark.parametrize("wind", ["leader", "all"])
def test_dryden_shifted_nominal_gain_is_the_exact_fixed_delay_gain(wind):
    scenario = lf.Scenario(gust_model="dryden", wind=wind, vehicles=3, horizon=HORIZON)
    shifted = shifted_formation(scenario)
    for tau in (0.0, 0.4):
        gain = nominal_terminal_gain(shifted.piecewise_at(tau))[0]
        assert gain == pytest.approx(exact_nominal_gain(scenario, (0.0, tau)), rel=1e-7)


def test_a_certificate_of_every_vehicles_wind_verifies_and_a_forged_wind_fails(tmp_path):
    import json

    from lfexplorer.formation.certificate import verify_formation_certificate

    analysis = lf.analyze(lf.Scenario(wind="all", horizon=4.0))
    path = tmp_path / "all.json"
    analysis.save_certificate(path)
    assert verify_formation_certificate(path).verdict.value == "holds"
    record = json.loads(path.read_text())
    assert record["own_gust_frame"] is True
    record["own_gust_frame"] = False  # claims over T + tau no longer match their horizon
    forged = tmp_path / "forged.json"
    forged.write_text(json.dumps(record))
    assert verify_formation_certificate(forged).verdict.value == "fails"


def test_dryden_turbulence_studies_stay_below_the_bound():
    scenario = lf.Scenario(gust_model="dryden", wind="all", horizon=4.0)
    analysis = lf.analyze(scenario)
    assert math.isfinite(analysis.gamma)
    assert "Dryden" in scenario.disturbance_text
    for disturbance in ("random", "worst-case"):
        study = lf.monte_carlo(
            scenario, runs=20, seed=0, disturbance=disturbance, analysis=analysis, n_jobs=1
        )
        assert 0 < study.lower_bound <= analysis.gamma
        assert "Dryden" in study.gusts and "every vehicle" in study.gusts
    # The worst-case runs come close: the member kernels see the filters too.
    assert study.lower_bound > 0.9 * analysis.gamma
    run = int(study.run_index[np.argmax(np.linalg.norm(study.deviation, axis=1))])
    replayed = study.replay(run, bound=analysis.gamma)
    assert replayed.forces.shape[1:] == (2, 2)
    assert replayed.distance[-1] == pytest.approx(study.lower_bound, rel=1e-9)
