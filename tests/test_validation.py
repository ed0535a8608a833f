"""Every validation branch: bad input raises a clear error naming the argument and its value."""

import dataclasses
import math

import control
import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer._validation import worker_count
from lfexplorer.formation.fields import (
    ADVANCED_FIELDS,
    ALL_FIELDS,
    FIELDS,
    MEANINGS,
    PARAMETER_GROUPS,
)


def good():
    return dict(
        A=[[-1.0]],
        B=[[1.0, 1.0]],
        C=[[1.0], [1.0]],
        D=[[0.0, 0.0], [0.0, 0.0]],
        blocks=[lf.DynamicUncertainty(0.1)],
    )


@pytest.mark.parametrize(
    "change,error,match",
    [
        (dict(A=[[-1.0, 0.0]]), ValueError, r"A must be square; its shape is \(1, 2\)"),
        (dict(A=[1.0]), ValueError, r"A must be a 2-D matrix; its shape is \(1,\)"),
        (dict(B=[[1.0], [1.0]]), ValueError, r"B must have 1 rows; its shape is \(2, 1\)"),
        (dict(C=[[1.0, 2.0], [1.0, 2.0]]), ValueError, r"C must have 1 columns"),
        (dict(D=[[0.0], [0.0]]), ValueError, r"D must have 2 columns; its shape is \(2, 1\)"),
        (
            dict(A=[[math.nan]]),
            ValueError,
            r"A must contain only finite numbers; entry \(0, 0\) is nan",
        ),
        (
            dict(B=[[1.0, math.inf]]),
            ValueError,
            r"B must contain only finite numbers; entry \(0, 1\) is inf",
        ),
        (
            dict(B=[[1.0]], D=[[0.0], [0.0]]),
            ValueError,
            r"B must have more columns than the blocks' outputs \(1\)",
        ),
        (
            dict(C=[[1.0]], D=[[0.0, 0.0]]),
            ValueError,
            r"C must have more rows than the blocks' inputs \(1\)",
        ),
        (dict(A="abc"), (TypeError, ValueError), r"A must be"),
        (
            dict(blocks=["delay"]),
            TypeError,
            r"blocks\[0\] must be a DynamicUncertainty or DelayUncertainty",
        ),
    ],
)
def test_bad_system(change, error, match):
    arguments = good() | change
    with pytest.raises(error, match=match):
        lf.UncertainSystem(**arguments)


@pytest.mark.parametrize(
    "factory,match",
    [
        (lambda: lf.DynamicUncertainty(-0.2), r"bound must be in \[0, inf\]; got -0.2"),
        (lambda: lf.DynamicUncertainty(math.nan), r"bound must be a number in \[0, inf\]; got nan"),
        (lambda: lf.DynamicUncertainty(math.inf), r"bound must be in \[0, inf\]; got inf"),
        (
            lambda: lf.DynamicUncertainty(0.1, inputs=0),
            r"inputs must be an integer in \[1, inf\]; got 0",
        ),
        (
            lambda: lf.DynamicUncertainty(0.1, basis_pole=1.0),
            r"basis_pole must be in \[-inf, 0\); got 1",
        ),
        (
            lambda: lf.DynamicUncertainty(0.1, basis_order=9),
            r"basis_order must be an integer in \[0, 6\]; got 9",
        ),
        (lambda: lf.DelayUncertainty(-0.5), r"max_delay must be in \[0, inf\]; got -0.5"),
        (lambda: lf.DelayUncertainty(math.nan), r"max_delay must be a number"),
        (
            lambda: lf.DelayUncertainty(0.5, channels=0),
            r"channels must be an integer in \[1, inf\]; got 0",
        ),
        (
            lambda: lf.DelayUncertainty(0.5, cover="third"),
            r"cover must be one of 'first', 'second'; got 'third'",
        ),
    ],
)
def test_bad_block(factory, match):
    with pytest.raises(ValueError, match=match):
        factory()


def test_bad_types_for_numbers():
    with pytest.raises(TypeError, match="bound must be a real number; got '0.2'"):
        lf.DynamicUncertainty("0.2")
    with pytest.raises(TypeError, match="channels must be an integer; got 1.5"):
        lf.DelayUncertainty(0.1, channels=1.5)


@pytest.mark.parametrize(
    "horizon,match",
    [
        (0.0, r"horizon must be in \(0, inf\]; got 0"),
        (-1.0, r"horizon must be in \(0, inf\]; got -1"),
        (math.nan, r"horizon must be a number in \(0, inf\]; got nan"),
        (math.inf, r"horizon must be in \(0, inf\]; got inf"),
    ],
)
def test_bad_horizon(horizon, match):
    system = lf.UncertainSystem(**good())
    with pytest.raises(ValueError, match=match):
        lf.worst_case_gain(system, horizon)
    with pytest.raises(ValueError, match=match):
        lf.nominal_gain(system, horizon)


def test_feedthrough_to_e_rejected_for_terminal_measure():
    arguments = good() | dict(D=[[0.0, 0.0], [0.0, 0.5]])
    system = lf.UncertainSystem(**arguments)
    with pytest.raises(ValueError, match=r"measure='terminal' needs no feedthrough to e .* 0.5"):
        lf.worst_case_gain(system, 1.0)
    with pytest.raises(ValueError, match="measure='terminal' needs no feedthrough"):
        lf.nominal_gain(system, 1.0)
    assert lf.worst_case_gain(system, 1.0, measure="energy").bounded


@pytest.mark.parametrize(
    "option,value,match",
    [
        ("measure", "peak", r"measure must be one of 'terminal', 'energy'; got 'peak'"),
        ("tolerance", 0.0, r"tolerance must be in \(0, 0.5\]; got 0"),
        ("tolerance", 0.9, r"tolerance must be in \(0, 0.5\]; got 0.9"),
        ("optimizer", "bfgs", r"optimizer must be one of 'cutting-plane', 'cobyla'"),
        ("max_evaluations", -1, r"max_evaluations must be an integer in \[0, inf\]; got -1"),
        ("riccati", "euler", r"riccati must be one of 'hamiltonian', 'ode'; got 'euler'"),
    ],
)
def test_bad_options(option, value, match):
    system = lf.UncertainSystem(**good())
    with pytest.raises(ValueError, match=match):
        lf.worst_case_gain(system, 1.0, **{option: value})


def test_not_a_system():
    with pytest.raises(
        TypeError,
        match="system must be an lfexplorer.UncertainSystem or a python-control .* got list",
    ):
        lf.worst_case_gain([[1.0]], 1.0)


def test_a_statespace_is_a_system_without_uncertainty():
    G = control.ss([[-1.0, 0.5], [0.0, -2.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    as_system = lf.UncertainSystem(G.A, G.B, G.C, G.D)
    assert lf.nominal_gain(G, 2.0) == lf.nominal_gain(as_system, 2.0)
    assert lf.worst_case_gain(G, 2.0).gamma == pytest.approx(lf.nominal_gain(G, 2.0), rel=1e-3)


def test_the_formation_model_as_a_statespace_with_named_signals():
    scenario = lf.paper_scenario()
    model = scenario.linearize()
    G = model.to_statespace()
    assert (G.ninputs, G.noutputs, G.nstates) == (15, 15, 36)
    assert G.input_labels[:4] == ["w0[f1]", "w0[f2]", "w0[f3]", "w0[f4]"]
    assert G.input_labels[8:13] == [
        f"wtau1[{s}]" for s in ("X", "Y", "heading", "speed", "altitude")
    ]
    assert G.output_labels[-2:] == ["e[x]", "e[y]"] and G.state_labels[18] == "x1[X]"
    np.testing.assert_array_equal(G.A, model.A)
    # Named channels pick the same columns and rows as the model's slices: the undelayed,
    # uncertainty-free gain from the wind d to the deviation e.
    d, e = model.channels.d, model.channels.e
    wind = G[["e[x]", "e[y]"], ["d[x]", "d[y]"]]
    by_slices = lf.UncertainSystem(model.A, model.B[:, d], model.C[e], model.D[e, d])
    assert lf.nominal_gain(wind, scenario.horizon) == pytest.approx(
        lf.nominal_gain(by_slices, scenario.horizon), rel=1e-12
    )


@pytest.mark.parametrize(
    ("n_jobs", "expected"), [(None, 8), (-1, 8), (-2, 7), (-8, 1), (-20, 1), (1, 1), (3, 3)]
)
def test_n_jobs_counts_workers_as_joblib_does(n_jobs, expected):
    assert worker_count(n_jobs, cores=8) == expected


@pytest.mark.parametrize("n_jobs", [0, 1.5, "2", True])
def test_n_jobs_refused_with_its_name(n_jobs):
    with pytest.raises(ValueError, match=r"n_jobs must be a positive number .* got"):
        worker_count(n_jobs)
    # The same rule, and the same refusal before any work, in the analysis, the study and
    # the sweep.
    with pytest.raises(ValueError, match="n_jobs must be a positive number"):
        lf.worst_case_gain(lf.UncertainSystem(**good()), 1.0, n_jobs=n_jobs)
    with pytest.raises(ValueError, match="n_jobs must be a positive number"):
        lf.monte_carlo(lf.paper_scenario(), runs=2, n_jobs=n_jobs, disturbance="random")
    with pytest.raises(ValueError, match="n_jobs must be a positive number"):
        lf.sweep([lf.paper_scenario()], n_jobs=n_jobs)


def test_from_statespace():
    G = control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [1.0]], [[0.0, 0.0], [0.0, 0.0]])
    system = lf.UncertainSystem.from_statespace(G, blocks=[lf.DelayUncertainty(0.1)])
    assert system.n_d == 1 and system.n_e == 1 and system.states == 1
    with pytest.raises(TypeError, match="G must be a control.StateSpace; got ndarray"):
        lf.UncertainSystem.from_statespace(np.eye(2))
    Gd = control.ss([[0.5]], [[1.0, 1.0]], [[1.0], [1.0]], [[0.0, 0.0], [0.0, 0.0]], 0.1)
    with pytest.raises(ValueError, match=r"G must be continuous-time \(dt = 0\); got dt = 0.1"):
        lf.UncertainSystem.from_statespace(Gd, blocks=[lf.DelayUncertainty(0.1)])


def test_results_are_frozen_and_read_only():
    result = lf.worst_case_gain(lf.UncertainSystem(**good()), 1.0)
    with pytest.raises(AttributeError):
        result.gamma = 0.0
    for X in result.multipliers.values():
        assert not X.flags.writeable
    system = lf.UncertainSystem(**good())
    assert not system.A.flags.writeable


def test_numerical_trouble_is_a_status_not_an_exception():
    """A loop gain above one: reported as not robustly stable, with a message, never raised."""
    # v = x, w back into x' with gain 10: Delta with bound 0.5 can destabilize (loop gain 5).
    system = lf.UncertainSystem(
        [[-1.0]],
        [[10.0, 1.0]],
        [[1.0], [1.0]],
        np.zeros((2, 2)),
        blocks=[lf.DynamicUncertainty(0.5)],
    )
    result = lf.worst_case_gain(system, 5.0)
    assert result.status is lf.Status.NOT_ROBUSTLY_STABLE
    assert math.isinf(result.gamma)
    assert "not robustly stable" in result.message
    assert result.worst_case_disturbance is None


def test_feedthrough_too_large_for_the_bound():
    """D_vw = 3 with bound 0.5: b |D_vw| > 1, so R cannot be negative definite."""
    system = lf.UncertainSystem(
        [[-1.0]],
        [[1.0, 1.0]],
        [[1.0], [1.0]],
        [[3.0, 0.0], [0.0, 0.0]],
        blocks=[lf.DynamicUncertainty(0.5, basis_order=0)],
    )
    result = lf.worst_case_gain(system, 5.0)
    assert result.status is lf.Status.R_NOT_NEGATIVE_DEFINITE
    assert "feedthrough" in result.message


def test_optimizer_budget_exhausted_is_stopped_early_with_a_valid_bound():
    from lfexplorer.engine.examples import actuator_delay_loop

    system = actuator_delay_loop()
    early = lf.worst_case_gain(system, 10.0, max_evaluations=1)
    full = lf.worst_case_gain(system, 10.0)
    assert early.status is lf.Status.STOPPED_EARLY
    assert "raise max_evaluations" in early.message
    assert early.gamma >= full.gamma * (1 - 2e-3)


def test_every_scenario_field_is_in_the_registry_and_offered_within_what_is_accepted():
    plain = {f.name for f in dataclasses.fields(lf.Scenario)} - {"vehicle", "controller"}
    dotted = {
        f"{group}.{f.name}"
        for group, kind in PARAMETER_GROUPS.items()
        for f in dataclasses.fields(kind)
    }
    assert plain | dotted == set(MEANINGS)
    for name, field in ALL_FIELDS.items():
        meaning = MEANINGS[name]
        assert field.unit == meaning.unit
        for value in (field.low, field.high - 1e-9 if field.open_high else field.high):
            meaning.check(name, value)  # the slider never offers a refused value
    defaults = lf.paper_scenario()
    for name, field in ADVANCED_FIELDS.items():  # the paper's values are on offer, on the grid
        value = defaults.value(name)
        assert field.allows(value), name
        steps = (value - field.low) / field.step
        assert abs(steps - round(steps)) < 1e-6, name  # a slider would snap it to another value
        assert abs(round(value, field.decimals) - value) < 1e-12, name  # and shows it as it is


def test_dotted_fields_read_and_set_the_vehicle_and_the_controller():
    base = lf.paper_scenario()
    moved = base.with_values({"controller.velocity": 0.5, "vehicle.mass": 1.5}, bound=0.3)
    assert moved.controller.velocity == 0.5 and moved.vehicle.mass == 1.5 and moved.bound == 0.3
    assert moved.value("controller.velocity") == 0.5
    assert moved.controller.yaw_rate == base.controller.yaw_rate  # the others are kept
    assert base.controller.velocity == 0.25  # frozen: the base is unchanged
    assert moved.with_values({"controller.velocity": 0.25, "vehicle.mass": 1.023}, bound=0.2) == (
        base
    )


@pytest.mark.parametrize(
    ("values", "error", "argument", "match"),
    [
        ({"controller.velocity": -0.1}, ValueError, "controller.velocity", r"\(0, inf\]"),
        ({"vehicle.drag": "light"}, TypeError, "vehicle.drag", "real number"),
        ({"controller.speed": 1.0}, ValueError, "name", "PARAMETER_MEANINGS"),
        ({"wing.span": 1.0}, ValueError, "name", "not a parameter"),
    ],
)
def test_a_refused_dotted_value_names_its_field(values, error, argument, match):
    with pytest.raises(error, match=match) as caught:
        lf.paper_scenario().with_values(values)
    assert caught.value.argument == argument
    if argument != "name":
        assert str(caught.value).startswith(argument)


@pytest.mark.parametrize(
    ("change", "argument"),
    [
        ({"bound": 1.0}, "bound"),
        ({"topology": "ring"}, "topology"),
        ({"vehicles": 2.5}, "vehicles"),
        ({"max_delay": 30.0, "horizon": 20.0}, "max_delay"),
    ],
)
def test_a_refused_scenario_value_names_its_field_as_data(change, argument):
    with pytest.raises((ValueError, TypeError)) as caught:
        dataclasses.replace(lf.paper_scenario(), **change)
    assert caught.value.argument == argument
    assert str(caught.value).startswith(argument)


def test_the_sliders_cannot_offer_a_delay_range_longer_than_the_horizon():
    """Scenario refuses max_delay > horizon: the dashboard's ranges must not reach it."""
    assert FIELDS["max_delay"].high <= FIELDS["horizon"].low


def test_cli_names_the_option_of_a_delay_range_longer_than_the_horizon(capsys):
    from lfexplorer.cli import EXIT_BAD_INPUT, main

    code = main(["analyze", "--max-delay", "30", "--horizon", "20"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT
    assert err == (
        "lfexplorer analyze: error: argument --max-delay: max_delay must be at most horizon "
        "(20 s): a link delay longer than the mission is not analysed; got 30\n"
    )
