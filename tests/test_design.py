"""The design loop: certified iterates, the actuator constraint that binds, progress and
cancel, the command line, and arguments refused before any work."""

from __future__ import annotations

import json
import math
import threading

import pytest

import lfexplorer as lf
from lfexplorer.cli import main

PAIR = lf.paper_scenario()


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return lf.ResultCache(tmp_path_factory.mktemp("design-cache"))


def test_a_design_step_lowers_the_certified_drift_and_stops_when_cancelled(cache):
    """The paper's pair, the velocity gain alone: poll 1 raises it 0.25 -> 0.31 (measured
    0.4509 -> 0.3782 m); the progress callback then cancels."""
    cancel = threading.Event()
    seen = []

    def progress(iteration, drift, message):
        seen.append((iteration, drift))
        if iteration == 1:
            cancel.set()

    result = lf.design(
        PAIR,
        over=("controller.velocity",),
        max_iterations=5,
        runs=20,
        time_budget=3600.0,  # the cancel, not the clock, ends it (on a loaded machine too)
        cache=cache,
        progress=progress,
        cancel=cancel,
    )
    assert result.status == "cancelled" and result.message.startswith("cancelled")
    assert [i for i, _ in seen] == [0, 1]
    assert result.values == {"controller.velocity": 0.31}
    assert result.drift < result.start_drift == pytest.approx(0.4509, abs=1e-3)
    assert seen[1][1] == result.drift
    assert result.history() == sorted(result.history(), reverse=True)
    assert result.feasible and result.peak.peak <= result.peak.margin
    assert math.isfinite(result.robust.gamma)
    assert result.robust.scenario.bound == pytest.approx(1.25 * PAIR.bound)
    accepted = [it for it in result.iterates if it.accepted]
    assert [it.values["controller.velocity"] for it in accepted] == [0.25, 0.31]
    assert result.monte_carlo is None  # cancelled: no study of a design left behind


def test_the_actuator_constraint_refuses_a_gain_the_rotors_cannot_follow(cache):
    """With a thrust-to-weight ratio of 1.17 the margin is 0.42 N: the start's guaranteed peak
    (0.367 N) fits, the velocity gain 0.31's (0.484 N) does not, although its drift is lower."""
    weak = PAIR.with_values({"vehicle.thrust_to_weight": 1.17})
    result = lf.design(weak, over=("controller.velocity",), max_iterations=1, runs=20, cache=cache)
    assert result.status == "budget"
    assert result.scenario == weak and result.values == {"controller.velocity": 0.25}
    (up,) = [it for it in result.iterates if it.values["controller.velocity"] == 0.31]
    assert up.drift < result.start_drift and not up.accepted
    assert up.peak > result.peak.margin and "rotor-command peak" in up.reason
    assert result.feasible
    study = result.monte_carlo  # the design on the nonlinear simulator, rotors limited
    assert study.runs == 20 and study.lower_bound <= result.drift
    assert study.saturated_runs == 0 and study.command_peak < result.peak.peak


def test_the_command_line_prints_the_design_as_json(cache, capsys):
    code = main(
        [
            "design",
            "--over",
            "controller.velocity",
            "--time-budget",
            "0",
            "--runs",
            "0",
            "--cache",
            str(cache.location),
            "--json",
        ]
    )
    record = json.loads(capsys.readouterr().out)
    assert code == 0 and record["command"] == "design" and record["status"] == "budget"
    assert record["values"] == {"controller.velocity": 0.25}
    assert record["actuators"]["within_margin"] is True
    assert record["iterates"][0]["reason"] == "the starting design"


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"over": ("bound",)}, "over"),
        ({"over": ("controller.velocity", "controller.velocity")}, "over"),
        ({"over": ()}, "over"),
        ({"limits": {"controller.velocity": (0.3, 0.5)}}, "limits"),
        ({"limits": {"k_v": (0.1, 1.0)}, "over": ("controller.velocity",)}, "limits"),
        ({"limits": {"controller.velocity": 0.3}, "over": ("controller.velocity",)}, "limits"),
        ({"limits": {"k_v": (0.6, 0.4)}, "over": ("k_v",)}, "limits"),
        ({"margin_share": 0.0}, "margin_share"),
        ({"robustness": 2.5}, "robustness"),
        ({"time_budget": -1.0}, "time_budget"),
        ({"backend": "mpi"}, "backend"),
    ],
)
def test_bad_arguments_are_refused_before_any_work(kwargs, name, tmp_path):
    cache = lf.ResultCache(tmp_path)
    with pytest.raises(ValueError, match=name) as error:
        lf.design(PAIR, cache=cache, **kwargs)
    assert getattr(error.value, "argument", name) == name
    assert not any(tmp_path.rglob("*.pkl"))  # nothing was analysed


def test_a_robustness_that_takes_b_to_one_is_refused():
    with pytest.raises(ValueError, match="robustness"):
        lf.design(PAIR.with_values(bound=0.9), robustness=1.2)


def test_the_cover_model_is_refused():
    with pytest.raises(ValueError, match="delay_model='shift'") as error:
        lf.design(PAIR.with_values(delay_model="cover"))
    assert error.value.argument == "scenario"


@pytest.mark.parametrize(
    ("name", "value", "expected"),
    [
        ("bearing_deg", -45.0, {-36.0, -56.0}),  # relative either way, the sign kept
        ("controller.velocity_integral", 0.0, {0.01}),  # at 0: one grid step (not below 0)
        ("k_v", 0.1, {0.15, 0.05}),  # 25 % is below the grid here: one grid step
    ],
)
def test_a_poll_moves_every_field_at_least_one_grid_step(name, value, expected):
    from lfexplorer.design.search import FIRST_STEP, _poll  # noqa: PLC0415 (the search's step rule)

    start = PAIR.with_values({name: value})
    field = lf.formation.fields.ALL_FIELDS[name]
    polled = _poll(start, (name,), {name: math.log1p(FIRST_STEP)}, {name: (field.low, field.high)})
    assert {round(point.value(name), 9) for _, _, point in polled} == expected
    assert _poll(start, (name,), {name: 0.01}, {name: (field.low, field.high)}) == []  # < 2 %
