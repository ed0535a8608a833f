"""Certified sensitivities (lf.sensitivity): bounds either side of each field, elasticities."""

from __future__ import annotations

import json
import math

import pytest

import lfexplorer as lf
from lfexplorer import sensitivities as sensitivity_module
from lfexplorer.__main__ import main
from lfexplorer.cache import ResultCache

#: A short mission keeps each analysis to about a second.
SHORT = {"horizon": 5.0, "max_delay": 0.3}


@pytest.fixture
def cache(tmp_path):
    return ResultCache(tmp_path / "cache")


@pytest.fixture
def short():
    return lf.paper_scenario().with_values(SHORT)


def test_each_neighbour_is_certified_and_the_elasticity_is_the_optimal_bounds(short, cache):
    result = lf.sensitivity(
        short, fields=("controller.velocity", "k_v"), step=0.1, n_jobs=2, cache=cache
    )
    assert result.status == "complete", result.message
    velocity, k_v = result.fields
    assert velocity.below == pytest.approx(0.225) and velocity.above == pytest.approx(0.275)
    for entry in result.fields:
        assert entry.status == "bounded"
        assert math.isfinite(entry.bound_below) and math.isfinite(entry.bound_above)
    # A stiffer velocity loop holds the follower closer (issue 25: 0.25 -> 0.5 gives -42 %).
    assert velocity.bound_above < result.base.gamma < velocity.bound_below
    assert velocity.elasticity < -0.2
    # Independent: the cold analyses (own optimizer, own multipliers) of the two neighbours.
    # The warm bounds start from the base's multipliers: each is a valid bound, never below
    # what the cold optimizer can certify by more than its optimality, and their difference
    # quotient is the optimal bound's (envelope theorem) to within a few per cent.
    cold = [
        cache.analysis(short.with_values({"controller.velocity": v})).gamma
        for v in (
            velocity.below,
            velocity.above,
        )
    ]
    for warm, exact in zip((velocity.bound_below, velocity.bound_above), cold, strict=True):
        assert warm >= exact * (1 - 0.01)
        assert warm <= exact * 1.05
    exact_elasticity = (
        (cold[1] - cold[0])
        / (velocity.above - velocity.below)
        * (velocity.value / result.base.gamma)
    )
    assert velocity.elasticity == pytest.approx(exact_elasticity, rel=0.1)
    assert result.ranked()[0].name == "controller.velocity"  # the knob that matters
    rows = result.rows()
    json.dumps(rows, allow_nan=False)
    assert rows[0]["field"] == "controller.velocity" and rows[0]["elasticity"] < 0


def test_a_side_without_a_bound_is_named(short, cache, monkeypatch):
    original = sensitivity_module._neighbour_bound

    def fake(cache, scenario, base):
        if scenario.k_v > base.scenario.k_v:
            return math.inf, ""
        return original(cache, scenario, base)

    monkeypatch.setattr(sensitivity_module, "_neighbour_bound", fake)
    result = lf.sensitivity(short, fields=["k_v"], n_jobs=1, backend="threading", cache=cache)
    (entry,) = result.fields
    assert entry.status == "loses the bound above" and entry.loses_bound
    assert math.isnan(entry.elasticity) and math.isinf(entry.bound_above)
    assert "no bound certified at 0.525" in entry.message
    assert "no bound one step away for k_v" in result.message
    assert result.rows()[0]["bound_above_m"] is None


def test_a_side_the_model_refuses_is_left_out(cache):
    # b = 0.99: a 5 % step above leaves [0, 1).
    scenario = lf.paper_scenario().with_values(SHORT, bound=0.99)
    below, above = sensitivity_module._neighbours(scenario, "bound", 0.05)
    assert below == pytest.approx(0.9405) and above is None


@pytest.mark.parametrize(
    ("options", "error", "match"),
    [
        ({"step": 0.0}, ValueError, "step must be in"),
        ({"step": 0.9}, ValueError, "step must be in"),
        ({"fields": ("topology",)}, ValueError, "fields must name numeric scenario fields"),
        ({"fields": ("controller.speed",)}, ValueError, "'controller.speed'"),
        ({"fields": ("delay_basis_pole",)}, ValueError, "is 'auto' in this scenario"),
        ({"fields": 3}, TypeError, "fields must be a sequence"),
        ({"backend": "spark"}, ValueError, "backend must be one of"),
        ({"n_jobs": 0}, ValueError, "n_jobs must be"),
    ],
)
def test_bad_arguments_are_refused_before_any_work(options, error, match, cache):
    fields = options.pop("fields", ("k_v",))
    with pytest.raises(error, match=match):
        lf.sensitivity(lf.paper_scenario(), fields=fields, cache=cache, **options)
    assert not list(cache.location.rglob("output.pkl"))  # nothing was analysed


def test_the_command_line_prints_the_ranked_fields_as_json(tmp_path, capsys):
    argv = ["sensitivity", "--horizon", "5", "--max-delay", "0.3", "--cache", str(tmp_path)]
    code = main([*argv, "--fields", "k_v", "controller.velocity", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0, out
    assert out["command"] == "sensitivity" and out["status"] == "complete"
    assert [row["field"] for row in out["fields"]] == ["k_v", "controller.velocity"]
    assert out["fields"][1]["elasticity"] < 0
    code = main([*argv, "--fields", "k_v", "controller.velocity"])  # now from the cache
    text = capsys.readouterr().out
    assert code == 0
    ranked = [line.split()[0] for line in text.splitlines()[2:]]
    assert ranked == ["controller.velocity", "k_v"]
    assert main([*argv, "--fields", "topology"]) == 2
    assert "argument --fields: fields must name numeric" in capsys.readouterr().err


def test_a_dask_cluster_gives_the_local_sensitivities(short, tmp_path, dask_client):
    local = lf.sensitivity(short, fields=("k_v",), n_jobs=1, cache=ResultCache(tmp_path / "local"))
    base = local.base  # the same base certificate for both: the neighbours then agree exactly
    remote = lf.sensitivity(
        short,
        fields=("k_v",),
        backend="dask",
        scheduler=dask_client,
        cache=ResultCache(tmp_path / "remote"),
        base=base,
    )
    assert remote.status == "complete", remote.message
    (mine,), (theirs,) = local.fields, remote.fields
    assert theirs.bound_below == pytest.approx(mine.bound_below, rel=1e-9)
    assert theirs.bound_above == pytest.approx(mine.bound_above, rel=1e-9)
