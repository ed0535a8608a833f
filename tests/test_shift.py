"""Link delays as exact time shifts: the shifted formation, the delay cells and the bound,
against independent references (two full-system Gramians for the delayed nominal gain, the
exact nominal gain on a fine delay grid for the cell inequality, sampled members)."""

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg as sla

import lfexplorer as lf
from lfexplorer.engine import PiecewiseSystem
from lfexplorer.engine.extended import ExtendedSystem
from lfexplorer.engine.gramian import finite_gramian
from lfexplorer.engine.piecewise import nominal_terminal_gain
from lfexplorer.formation import (
    ShiftNotExact,
    cover_delays,
    shift_preconditions,
    shifted_formation,
)
from lfexplorer.formation.cells import DelayPoint, cell_bound, evaluate_delay, nominal_curve
from lfexplorer.montecarlo.linear_worst import member_worst_gusts
from lfexplorer.montecarlo.sampling import run_generator, sample_deltas


@pytest.fixture(scope="module")
def nominal_pair():
    """The paper's pair without uncertainty (b = 0): every bound is a nominal gain."""
    return shifted_formation(lf.Scenario(bound=0.0))


def delayed_nominal_gain(shifted, tau):
    """Independent reference: ``e(T) = C_L x(T) + C_F x(T - tau)`` of the undelayed system,
    ``x(T) = e^{A tau} x(T - tau) + (input on [T - tau, T])``, so the Gramian of e(T) is
    ``(C_L e^{A tau} + C_F) W(T - tau) (...)^T + C_L W(tau) C_L^T``."""
    system, T = shifted.system, shifted.horizon
    C_F = shifted.follower_output
    C_L = system.C_e - C_F
    W1, _ = finite_gramian(system.A, system.B_d, T - tau)
    W2, E = finite_gramian(system.A, system.B_d, tau)
    K = C_L @ E + C_F
    G = K @ W1 @ K.T + C_L @ W2 @ C_L.T
    return math.sqrt(np.linalg.eigvalsh(G)[-1])


@pytest.mark.parametrize("tau", [0.0, 0.1, 0.5])
def test_fixed_delay_bound_without_uncertainty_is_the_shifted_nominal_gain(nominal_pair, tau):
    """b = 0, one cell of width 0: the bound is the exact delayed gain to the tolerance."""
    reference = delayed_nominal_gain(nominal_pair, tau) if tau else None
    system = nominal_pair.at_delay(tau)
    if reference is None:  # no shift: the undelayed gain itself
        reference = lf.nominal_gain(system, nominal_pair.horizon)
    assert lf.nominal_gain(system, nominal_pair.horizon) == pytest.approx(reference, rel=1e-9)
    point = evaluate_delay(nominal_pair, tau, np.zeros((0, 0)), ratio=1.0, tolerance=1e-4)
    assert reference <= point.bound <= reference * (1 + 1e-4)


def test_paper_delayed_gain_reference_value(nominal_pair):
    """The issue's exact delayed nominal gain at tau = 0.5 s (0.4427 m)."""
    assert delayed_nominal_gain(nominal_pair, 0.5) == pytest.approx(0.4427, abs=5e-5)


def test_at_delay_segments(nominal_pair):
    T = nominal_pair.horizon
    assert nominal_pair.at_delay(0.0) is nominal_pair.system
    two = nominal_pair.at_delay(0.3)
    assert isinstance(two, PiecewiseSystem)
    np.testing.assert_allclose(two.durations, [T - 0.3, 0.3])
    assert not np.any(two.segments[1].A[nominal_pair.follower_states])
    with pytest.raises(ValueError, match=r"delay must be in \[0, 20\]; got 25"):
        nominal_pair.at_delay(25.0)


def test_cell_inequality_holds_on_the_exact_nominal_gain(nominal_pair):
    """Between two delays the exact gain stays below max(ends) + h^2/8 kappa, kappa the exact
    acceleration gain: checked on a fine delay grid over cells of several widths."""
    T = nominal_pair.horizon
    kappa = lf.nominal_gain(nominal_pair.derivative_system(2).nominal(), T)
    taus = np.linspace(0.0, 0.6, 61)
    gains = np.array([delayed_nominal_gain(nominal_pair, t) for t in taus[1:]])
    gains = np.concatenate([[lf.nominal_gain(nominal_pair.system, T)], gains])
    for stride in (5, 15, 30, 60):
        for a in range(0, taus.size - stride, stride):
            b = a + stride
            bound = cell_bound(taus[a], taus[b], gains[a], gains[b], kappa)
            assert np.all(gains[a : b + 1] <= bound + 1e-12)


def test_chord_inequality_per_signal_and_its_curvature_term_is_needed(nominal_pair):
    """For fixed gusts, ``||e(tau)|| <= lambda ||e(a)|| + (1 - lambda) ||e(b)|| + h^2/8 kappa``
    on every cell of a grid (kappa the exact acceleration gain of unit-energy gusts), and the
    chord alone (no curvature term) fails for some of them: the term is needed."""
    system, T = nominal_pair.system, nominal_pair.horizon
    kappa = lf.nominal_gain(nominal_pair.derivative_system(2).nominal(), T)
    dt, window = 0.01, 300  # delays up to 3 s
    steps = round(T / dt)
    n = system.states
    block = np.zeros((n + 2, n + 2))
    block[:n, :n], block[:n, n:] = system.A * dt, system.B_d * dt
    E = sla.expm(block)
    Ad, Bd = E[:n, :n], E[:n, n:]
    C_F = nominal_pair.follower_output
    C_L = system.C_e - C_F
    rng = np.random.default_rng(0)
    needed = 0
    for _ in range(6):
        d = rng.normal(size=(steps, 2)) @ np.diag(rng.uniform(0.2, 1.0, 2))
        d = np.cumsum(d, axis=0)  # a smooth-ish gust
        d /= math.sqrt(float(np.sum(d**2) * dt))
        x = np.zeros(n)
        ys = np.empty((steps + 1, 2))
        ys[0] = 0.0
        for k in range(steps):
            x = Ad @ x + Bd @ d[k]
            ys[k + 1] = C_F @ x
        e = C_L @ x + ys[steps - np.arange(window + 1)]  # e(tau_j), tau_j = j dt
        norms = np.linalg.norm(e, axis=1)
        for width in (25, 50, 100, 300):
            for a in range(0, window - width + 1, width):
                lam = np.linspace(1.0, 0.0, width + 1)
                chord = lam * norms[a] + (1 - lam) * norms[a + width]
                term = (width * dt) ** 2 / 8.0 * kappa
                assert np.all(norms[a : a + width + 1] <= chord + term + 1e-12)
                needed += int(np.any(norms[a : a + width + 1] > chord + 1e-9))
    assert needed > 0


def test_cells_cover_the_range_and_refine_where_the_bound_is_largest(nominal_pair):
    T = nominal_pair.horizon
    kappa = lf.nominal_gain(nominal_pair.derivative_system(2).nominal(), T)
    first_gain = lf.nominal_gain(nominal_pair.system, T)
    cover = cover_delays(
        nominal_pair,
        0.5,
        [],
        kappa,
        first=DelayPoint(0.0, first_gain, first_gain),
        cell_tolerance=0.002,
        n_jobs=1,
    )
    lows = [c.low for c in cover.cells]
    highs = [c.high for c in cover.cells]
    assert lows[0] == 0.0 and highs[-1] == 0.5 and lows[1:] == highs[:-1]
    assert cover.bound <= (1 + 0.002) * cover.worst_point.bound + 1e-12
    assert cover.bound >= delayed_nominal_gain(nominal_pair, 0.5)
    widths = [c.width for c in cover.cells]
    assert widths[-1] < widths[0]  # the largest bound is at the longest delay
    for cell in cover.cells:
        inside = np.linspace(cell.low, cell.high, 5)[1:-1]
        assert all(delayed_nominal_gain(nominal_pair, t) <= cell.bound for t in inside)


def test_nominal_curve_is_each_delays_exact_gain(nominal_pair):
    """The stepped Gramians of the drawn nominal curve give each delay's two-segment gain."""
    delays = np.linspace(0.0, 0.5, 11)
    curve = nominal_curve(nominal_pair, 0.5, delays.size)
    exact = [nominal_terminal_gain(nominal_pair.piecewise_at(tau))[0] for tau in delays]
    np.testing.assert_allclose(curve, exact, rtol=1e-9)
    assert curve[-1] == pytest.approx(delayed_nominal_gain(nominal_pair, 0.5), rel=1e-9)


def test_preconditions_name_what_fails(nominal_pair):
    system = nominal_pair.system
    parents = (0,)
    assert shift_preconditions(system, parents, 1) is None
    B = system.B.copy()
    B[20, -1] = 1.0  # wind on the follower
    windy = lf.UncertainSystem(system.A, B, system.C, system.D, blocks=system.blocks)
    assert "disturbance enters follower 1" in shift_preconditions(windy, parents, 1)
    A = system.A.copy()
    A[0, 18] = 0.1  # the follower's state reaches the leader
    loop = lf.UncertainSystem(A, system.B, system.C, system.D, blocks=system.blocks)
    assert "feedback loop" in shift_preconditions(loop, parents, 1)
    C = system.C.copy()
    C[-1, 18 + 3] += 1.0  # a velocity state in e: its derivative has feedthrough
    fast = lf.UncertainSystem(system.A, system.B, C, system.D, blocks=system.blocks)
    reason = shift_preconditions(fast, parents, 1)
    assert reason is not None and "feedthrough" in reason


@pytest.mark.slow
def test_not_exact_falls_back_to_the_cover_with_a_note(monkeypatch):
    from lfexplorer.formation import scenario as module

    def refuse(_scenario):
        raise ShiftNotExact("the link delays are not exact time shifts here: test")

    monkeypatch.setattr(module, "shifted_formation", refuse)
    analysis = lf.analyze(lf.Scenario(max_delay=0.1, horizon=2.0), starts=1, n_jobs=1)
    assert analysis.delay_model == "cover"
    assert "analysed with the delay cover IQC instead" in analysis.message
    assert analysis.cells == ()


def test_delay_model_is_validated():
    with pytest.raises(ValueError, match="delay_model must be one of 'shift', 'cover'; got 'x'"):
        lf.Scenario(delay_model="x")


# ---------------------------------------------------------------------------------------------
# the paper's scenario (the session fixture: one analysis per test process)
# ---------------------------------------------------------------------------------------------


@pytest.mark.xdist_group("formations")
def test_paper_bound_is_tight_and_covers_the_delayed_nominal_gain(paper_analysis):
    analysis = paper_analysis
    assert analysis.delay_model == "shift"
    assert analysis.status == lf.Status.BOUNDED
    # Above the exact delayed nominal gain at 0.5 s, and at most 0.46 m (issue target).
    assert 0.4427 < analysis.gamma <= 0.46
    cells = analysis.cells
    assert cells[0].low == 0.0 and cells[-1].high == analysis.scenario.max_delay
    assert analysis.worst_cell.bound == analysis.gamma
    gust = analysis.result.worst_case_disturbance
    assert gust.energy() == pytest.approx(1.0, rel=1e-9)


@pytest.mark.xdist_group("formations")
def test_paper_bound_covers_sampled_members_exact_worst_gusts(paper_analysis):
    """Sampled members (Delta_0, Delta_1, tau) with their own exact worst gust on the
    linearized loop: every gain is below the bound."""
    scenario = paper_analysis.scenario
    model = scenario.linearize()
    runs = 120
    rngs = [run_generator(3, run) for run in range(runs)]
    deltas = [sample_deltas(rngs, scenario.bound) for _ in range(2)]
    delays = np.array([rng.uniform(0.0, scenario.max_delay) for rng in rngs])
    delays[:20] = scenario.max_delay
    _, gains = member_worst_gusts(
        model,
        deltas,
        delays,
        formation=scenario.formation,
        observed=1,
        horizon=scenario.horizon,
        step=0.0125,
    )
    assert gains.max() > 0.43  # the sample reaches close to the bound ...
    assert np.all(gains <= paper_analysis.gamma)  # ... and never above it


@pytest.mark.xdist_group("formations")
def test_bound_is_monotone_in_the_delay_range(paper_analysis):
    shorter = lf.analyze(dataclasses.replace(paper_analysis.scenario, max_delay=0.25))
    assert shorter.status == lf.Status.BOUNDED
    assert shorter.gamma <= paper_analysis.gamma
    # A smaller range's worst fixed delay is one the larger range evaluated below its bound.
    assert shorter.gamma >= delayed_nominal_gain(shifted_formation(shorter.analysed), 0.25)


@pytest.mark.xdist_group("formations")
def test_cover_counts_every_solve_and_warm_hints_save_solves(paper_analysis, monkeypatch):
    """``cover.solves`` counts every piecewise Riccati solve (the polish's and the re-evaluated
    delay's too); hints from a cover of the case (what a dashboard has from the scenario
    before) give the same bound to the tolerance with fewer solves, and each fixed-delay bound
    is a level where the Riccati equation exists with the cover's multipliers."""
    from lfexplorer.engine import piecewise_gain
    from lfexplorer.formation import cells

    shifted = shifted_formation(paper_analysis.analysed)
    undelayed = paper_analysis.undelayed
    labels = ExtendedSystem.build(shifted.system.without_trivial_blocks(), "terminal").iqc.labels
    multipliers = [undelayed.multipliers[label] for label in labels]
    first = DelayPoint(0.0, undelayed.gamma, undelayed.nominal_gamma, lower=undelayed.lower_gamma)
    counted = []
    for module in (piecewise_gain, cells):
        solve = module.solve_piecewise

        def counting(*args, _solve=solve, **kwargs):
            counted.append(1)
            return _solve(*args, **kwargs)

        monkeypatch.setattr(module, "solve_piecewise", counting)
    covers = []
    for hints in (None, paper_analysis.cover):
        counted.clear()
        cover = cover_delays(
            shifted,
            0.5,
            multipliers,
            paper_analysis.curvature.gamma,
            first=first,
            tolerance=1e-4,
            hints=hints,
        )
        assert cover.solves == len(counted)
        covers.append(cover)
    cold, warm = covers
    assert warm.solves < cold.solves
    assert warm.bound == pytest.approx(cold.bound, rel=2e-4)
    assert cold.bound == pytest.approx(paper_analysis.gamma, rel=2e-4)
    monkeypatch.undo()
    system = shifted.piecewise_at(0.5)
    extended = cells.PiecewiseExtended.build(system.without_trivial_blocks(), "terminal")
    M = extended.iqc.multiplier(list(warm.multipliers))
    point = next(p for p in warm.points if p.delay == 0.5)
    assert cells.solve_piecewise(extended, M, point.bound).exists
    assert not cells.solve_piecewise(extended, M, point.lower).exists


def test_the_bound_does_not_depend_on_n_jobs():
    """Without worker processes (n_jobs=1, as in a daemonic job) the undelayed and the
    curvature analysis run one after the other from the same starts as side by side: the same
    bound to the bit (the cache and the dashboard store one bound per scenario)."""
    scenario = lf.Scenario(max_delay=0.2, horizon=6.0)
    side_by_side = lf.analyze(scenario, n_jobs=2)
    one = lf.analyze(scenario, n_jobs=1)
    assert one.status == side_by_side.status == lf.Status.BOUNDED
    assert one.curvature.gamma == side_by_side.curvature.gamma
    assert one.gamma == side_by_side.gamma
