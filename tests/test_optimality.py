"""The proven optimality gap: the class lower bound is honest, and BOUNDED means a small gap."""

import math

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import lfexplorer as lf
from lfexplorer.engine.analysis import OPTIMIZERS
from lfexplorer.engine.examples import actuator_delay_loop

HORIZON = 5.0


@pytest.fixture(scope="module")
def static_loop():
    """The actuator loop with one static scaling: the IQC class has a single parameter."""
    loop = actuator_delay_loop(bound=0.3, max_delay=0.0)
    return lf.UncertainSystem(
        loop.A,
        loop.B[:, [0, 2]],
        loop.C[[0, 2]],
        loop.D[np.ix_([0, 2], [0, 2])],
        blocks=[lf.DynamicUncertainty(0.3, basis_order=0)],
    )


def _gain_with(system, scale: float) -> float:
    """The bound certified by the single multiplier ``X = [[scale]]`` (no optimization)."""
    piecewise = lf.PiecewiseSystem([system], [HORIZON])
    label = "block[0].X"
    result = lf.worst_case_gain(
        piecewise, HORIZON, initial_multipliers={label: np.array([[scale]])}, tolerance=1e-5
    )
    return result.gamma


@pytest.fixture(scope="module")
def scanned_optimum(static_loop):
    """The class optimum located by a fine scan of the one parameter (two rounds)."""
    grid = np.geomspace(1e-3, 1e3, 25)
    values = [_gain_with(static_loop, x) for x in grid]
    k = int(np.argmin(values))
    fine = np.geomspace(grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)], 25)
    return min(values + [_gain_with(static_loop, x) for x in fine])


@pytest.mark.parametrize("optimizer", OPTIMIZERS)
def test_class_lower_bound_is_below_every_optimizer_and_the_scanned_optimum(
    static_loop, scanned_optimum, optimizer
):
    """Every optimizer offered reaches a verified bound within 10 % of the class optimum."""
    result = lf.worst_case_gain(static_loop, HORIZON, optimizer=optimizer, n_jobs=1)
    assert result.bounded
    assert result.gamma <= 1.1 * scanned_optimum
    lower = result.class_lower_bound
    assert math.isfinite(lower)
    assert result.nominal_gamma <= lower <= result.gamma
    # The class optimum (scanned) can be no lower than the proven lower bound.
    assert lower <= scanned_optimum * (1 + 1e-6)
    if optimizer == "cutting-plane":
        assert result.status is lf.Status.BOUNDED
        assert result.optimality_gap <= 0.01
        # ... and the optimizer's bound is within its gap of the scanned optimum.
        assert result.gamma <= scanned_optimum * (1 + 2e-3)


def test_the_lower_bound_is_a_bound_of_every_start_and_tight_to_the_gap(static_loop):
    result = lf.worst_case_gain(static_loop, HORIZON, starts=2, n_jobs=1)
    assert all(g >= result.class_lower_bound for g in result.start_gammas)
    assert result.optimality_gap == pytest.approx(1 - result.class_lower_bound / result.gamma)
    assert "proven within" in result.message


def test_a_gap_larger_than_asked_is_stopped_early_with_the_gap_in_the_message(static_loop):
    result = lf.worst_case_gain(static_loop, HORIZON, optimality=1e-7, n_jobs=1, starts=1)
    assert result.bounded  # still a valid bound
    assert result.status is lf.Status.STOPPED_EARLY
    assert "proven gap" in result.message
    assert f"{result.class_lower_bound:.6g}" in result.message


def test_optimality_is_validated(static_loop):
    with pytest.raises(ValueError, match="optimality"):
        lf.worst_case_gain(static_loop, HORIZON, optimality=0.0)


def test_no_lower_bound_is_claimed_without_a_bound():
    loop = actuator_delay_loop(bound=5.0, max_delay=0.0)
    result = lf.worst_case_gain(loop, HORIZON, n_jobs=1, starts=1, max_evaluations=30)
    assert not result.bounded
    assert math.isnan(result.class_lower_bound)
    assert math.isnan(result.optimality_gap)


def test_formation_forwards_the_gap(paper_analysis):
    assert 0 < paper_analysis.class_lower_bound <= paper_analysis.gamma
    # Shift model: at least the exact nominal deviation at the worst delay evaluated.
    assert paper_analysis.class_lower_bound >= paper_analysis.result.nominal_gamma
    assert paper_analysis.optimality_gap == pytest.approx(
        1 - paper_analysis.class_lower_bound / paper_analysis.gamma
    )


def test_the_paper_formation_proves_its_own_gap(paper_analysis):
    """The optimizer on the worst fixed delay's piecewise system proves the formation's gap
    (the nominal deviation alone leaves 1.8 %): status BOUNDED with a proven gap <= 1 %, and
    the class lower bound is below what sampled multipliers certify at that delay."""
    from lfexplorer.engine.piecewise import PiecewiseExtended  # noqa: PLC0415
    from lfexplorer.engine.piecewise_gain import piecewise_bound  # noqa: PLC0415
    from lfexplorer.formation.shift import shifted_formation  # noqa: PLC0415

    analysis = paper_analysis
    optimum = analysis.worst_delay_optimum
    assert analysis.status is lf.Status.BOUNDED, analysis.message
    assert analysis.optimality_gap <= 0.01
    assert analysis.class_lower_bound == optimum.class_lower_bound
    assert optimum.class_lower_bound > analysis.result.nominal_gamma * 1.005
    assert f"{analysis.class_lower_bound:.6g}" in analysis.message
    delay = analysis.cover.worst_point.delay
    system = shifted_formation(analysis.analysed).piecewise_at(delay).without_trivial_blocks()
    extended = PiecewiseExtended.build(system, "terminal")
    rng = np.random.default_rng(5)
    for _ in range(3):
        matrices = []
        for X in optimum.matrices:
            noise = rng.normal(size=X.shape) * 0.1 * np.sqrt(np.outer(np.diag(X), np.diag(X)))
            matrices.append(X * rng.uniform(0.5, 2.0) + noise @ noise.T)
        with threadpool_limits(limits=1, user_api="blas"):  # small matrices: threads cost
            found = piecewise_bound(
                extended, extended.iqc.multiplier(matrices), floor=analysis.result.nominal_gamma
            )
        assert found.upper >= optimum.class_lower_bound


def test_nested_uncertainty_sets_give_monotone_bounds_on_the_paper_scenario(paper_analysis):
    """Fewer vehicle uncertainty or a shorter delay range: never a larger bound."""
    smaller_b = lf.analyze(lf.Scenario(bound=0.18))
    shorter_delay = lf.analyze(lf.Scenario(max_delay=0.25))
    for smaller in (smaller_b, shorter_delay):
        assert smaller.status is lf.Status.BOUNDED, smaller.message
        assert smaller.gamma <= paper_analysis.gamma
        assert smaller.undelayed.optimality_gap <= 0.01
    assert paper_analysis.undelayed.optimality_gap <= 0.01


def test_the_default_basis_reaches_the_published_bound_of_the_fast_plant():
    """LTVTools' LTI-uncertainty demo: published 1.2168 (pole -10); pole -1 alone gives 1.66."""
    from lfexplorer.engine.examples import FAST_PLANT_PUBLISHED_BOUND, fast_plant_benchmark

    result = lf.worst_case_gain(fast_plant_benchmark(), 20.0, measure="energy")
    assert result.status is lf.Status.BOUNDED, result.message
    assert result.gamma <= 1.22
    assert result.gamma <= 1.01 * FAST_PLANT_PUBLISHED_BOUND
    assert any(b.basis_pole not in (None, -1.0) for b in result.system.blocks)


def test_every_cut_is_a_minorant_of_the_squared_gain_over_the_class(static_loop):
    """The cuts the optimizer learns from escapes, ``(a + p . b) / c <= gamma*(p)^2``, hold at
    every multiplier of the class, not only where they were made (checked on a scan of the
    single parameter against the gain that each multiplier certifies), and are not vacuous:
    each is close to the squared level it escaped at, where it was made."""
    from lfexplorer.engine import analysis  # noqa: PLC0415 (the optimizer's inner parts)
    from lfexplorer.engine._parameters import Coordinates  # noqa: PLC0415
    from lfexplorer.engine.extended import ExtendedSystem  # noqa: PLC0415
    from lfexplorer.engine.gamma_search import GammaSearch  # noqa: PLC0415
    from lfexplorer.engine.optimizer import MultiplierOptimizer  # noqa: PLC0415

    system = static_loop.without_trivial_blocks()
    extended = ExtendedSystem.build(system, "terminal")
    nominal = lf.nominal_gain(static_loop, HORIZON)
    search = GammaSearch(extended, HORIZON, nominal)
    outer = MultiplierOptimizer(
        search, Coordinates(extended.iqc.sizes), 1e-3, cut_substeps=analysis.CUT_SUBSTEPS[0]
    )
    made = []
    for scale in (0.03, 1.0, 30.0):
        gain = _gain_with(static_loop, scale)
        for level in (0.9 * gain, 0.99 * gain):
            before = len(outer.model.cuts)
            assert not outer.evaluate_level([np.array([[scale]])], level)  # an escape: a cut
            made += [(scale, level, cut) for cut in outer.model.cuts[before:] if cut.c > 0]
    assert len(made) >= 4
    raw = outer.raw
    for scale, level, cut in made:
        p = raw.from_matrices([np.array([[scale]])])
        assert (cut.a + p @ cut.b) / cut.c > 0.5 * level**2
    for x in np.geomspace(1e-3, 1e3, 13):
        p = raw.from_matrices([np.array([[x]])])
        ceiling = _gain_with(static_loop, x) ** 2 * (1 + 1e-4)
        for _, _, cut in made:
            assert (cut.a + p @ cut.b) / cut.c <= ceiling, (x, cut)
