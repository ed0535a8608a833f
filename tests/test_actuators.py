"""Rotor limits: the parameter, the saturation in both simulators, the guaranteed command peak
against what the members demand, and the study's saturated runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer.engine.statespace import Realization
from lfexplorer.formation.uav.batch import grid_step, saturation_margin, simulate_batch
from lfexplorer.formation.uav.dynamics import rotor_commands, trim_state
from lfexplorer.formation.uav.params import QuadcopterParameters
from lfexplorer.formation.uav.simulate import Gust, simulate
from lfexplorer.montecarlo.sampling import draw_runs, step_forces

PAIR = lf.paper_scenario()


def test_the_rotor_limit_follows_the_weight_and_is_checked():
    vehicle = QuadcopterParameters()
    assert vehicle.max_rotor_thrust == pytest.approx(2.0 * 1.023 * 9.81 / 4)
    assert vehicle.min_rotor_thrust == 0.0
    with pytest.raises(ValueError, match="thrust_to_weight"):
        QuadcopterParameters(thrust_to_weight=1.0)
    # 1.001 cannot hold straight flight at 10 m/s (the drag needs 0.24 % more thrust).
    with pytest.raises(ValueError, match=r"vehicle\.thrust_to_weight.*cannot hold"):
        PAIR.with_values({"vehicle.thrust_to_weight": 1.001})
    assert PAIR.with_values({"vehicle.thrust_to_weight": 1.01}).vehicle.thrust_to_weight == 1.01


def test_the_cascade_saturates_its_commands_at_the_rotor_limits():
    vehicle = QuadcopterParameters(thrust_to_weight=1.2)
    x = trim_state(10.0, 30.0, vehicle)
    reference = np.array([10.0, 0.0, 0.0, 30.0])
    trim = rotor_commands(x, reference, vehicle, lf.Scenario().controller)
    assert np.all(trim < vehicle.max_rotor_thrust)  # the trim is inside the limits
    climbing = rotor_commands(x, reference + [0, 0, 0, 20.0], vehicle, lf.Scenario().controller)
    np.testing.assert_allclose(climbing, vehicle.max_rotor_thrust)  # asks for 80 m/s^2 up
    falling = rotor_commands(x, reference - [0, 0, 0, 20.0], vehicle, lf.Scenario().controller)
    np.testing.assert_allclose(falling, 0.0)


def _lti(deltas, run):
    order = int(deltas.order[run])
    return Realization(
        deltas.A[run][:order, :order],
        deltas.B[run][:order],
        deltas.C[run][:, :order],
        deltas.D[run],
    )


def test_both_simulators_saturate_alike():
    """A 3.6 N gust for 1 s on a vehicle with a thrust-to-weight ratio of 1.1 (margin 0.245
    N) drives the commands past the limits: the batched simulator's run then differs from the
    unlimited one by 1.8 % of the peak, and agrees with the reference simulator to 3e-5 of it
    (measured)."""
    scenario = PAIR.with_values({"vehicle.thrust_to_weight": 1.1, "horizon": 5.0, "max_delay": 0.3})
    delays, deltas, gusts = draw_runs(scenario, 1, 0, 1)
    gusts[0] = (0.5, 1.0, 0.3)
    forces = 3.6 * step_forces(gusts, scenario.horizon, grid_step(scenario.horizon))
    limited = simulate_batch(scenario, forces, delays=delays, deltas=deltas)
    assert limited.margin == pytest.approx(saturation_margin(scenario))
    assert limited.saturated[0] and limited.command_peaks.max() > limited.margin
    free = scenario.with_values({"vehicle.thrust_to_weight": 3.0})
    unlimited = simulate_batch(free, forces, delays=delays, deltas=deltas)
    assert not unlimited.saturated[0]
    reference = simulate(
        scenario,
        Gust(0.5, 1.0, 0.3, 3.6),
        delay=delays[0, 0],
        leader_delta=_lti(deltas[0], 0),
        follower_delta=_lti(deltas[1], 0),
        t_eval=limited.times,
        rtol=1e-10,
        atol=1e-10,
    )
    peak = np.abs(reference.deviation).max()
    error = np.abs(reference.deviation - limited.deviation[0]).max()
    effect = np.abs(unlimited.deviation[0] - limited.deviation[0]).max()
    assert error <= 2e-4 * peak
    assert effect >= 0.01 * peak


@pytest.fixture(scope="module")
def peak():
    return lf.actuator_peak(PAIR, n_jobs=1)


def test_the_guaranteed_command_peak_is_above_every_member_and_within_the_margin(peak):
    """Measured: 0.367 N against the nominal's exact 0.297 N; the margin is 2.50 N."""
    assert peak.status == lf.Status.BOUNDED
    assert peak.nominal <= peak.peak <= 1.3 * peak.nominal
    assert peak.within_margin and peak.margin == pytest.approx(2.503, abs=1e-3)
    assert peak.largest_gust == pytest.approx(peak.margin / peak.peak)
    assert "within the margin" in peak.message
    # Real members under their drift-worst gusts, every time step: never above the bound.
    study = lf.monte_carlo(PAIR, runs=40, seed=3, disturbance="worst-case", n_jobs=1)
    assert study.saturated_runs == 0
    assert 0 < study.command_peak <= peak.peak


def test_a_weak_vehicle_is_told_it_saturates(peak):
    weak = PAIR.with_values({"vehicle.thrust_to_weight": 1.1})
    found = lf.actuator_peak(
        weak, initial_multipliers=peak.result.multipliers, max_evaluations=0, n_jobs=1
    )
    assert found.peak == pytest.approx(peak.peak, rel=1e-3)  # the limits leave the loop alone
    assert found.margin == pytest.approx(saturation_margin(weak)) and found.margin < found.peak
    assert not found.within_margin
    assert "beyond the margin" in found.message and "does not describe" in found.message


def test_a_study_counts_its_saturated_runs():
    weak = PAIR.with_values({"vehicle.thrust_to_weight": 1.012, "horizon": 5.0})
    study = lf.monte_carlo(weak, runs=30, seed=1, disturbance="worst-case", n_jobs=1)
    assert study.saturated_runs > 0
    assert study.command_peaks.shape == (30, 2)
    assert f"{study.saturated_runs} runs drove a rotor command to its limit" in study.message
    assert math.isclose(study.saturation_margin, saturation_margin(weak))


def test_bad_arguments_name_themselves():
    with pytest.raises(TypeError, match="scenario"):
        lf.actuator_peak("paper")
    with pytest.raises(TypeError, match="analysis"):
        lf.actuator_peak(PAIR, analysis=1.0)


def test_the_peak_reads_every_vehicle_of_the_formation():
    """A star's followers are each other's mirror images off the observed path: the command
    output stacks all three vehicles' rotors (12 rows), not the reduced pair's 8."""
    from lfexplorer.formation.actuators import command_system  # noqa: PLC0415
    from lfexplorer.formation.shift import shifted_formation  # noqa: PLC0415

    star = lf.Scenario(vehicles=3, topology="star")
    assert star.reduced().vehicles == 2
    system = command_system(shifted_formation(star))
    assert system.C_e.shape[0] == 12
    np.testing.assert_array_equal(system.C_e, system.C_v)
    assert not np.any(system.D[-12:])  # no feedthrough: the terminal measure applies
