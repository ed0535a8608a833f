"""Link delays as exact time shifts: the shifted formation, the delay cells and the bound,
against independent references (two full-system Gramians for the delayed nominal gain, the
exact nominal gain on a fine delay grid for the cell inequality, sampled members)."""

import dataclasses
import importlib
import math
import re

import numpy as np
import pytest
import scipy.linalg as sla

import lfexplorer as lf
from lfexplorer.engine import PiecewiseSystem
from lfexplorer.engine.extended import ExtendedSystem
from lfexplorer.engine.gramian import finite_gramian
from lfexplorer.engine.piecewise import nominal_terminal_gain
from lfexplorer.formation import (
    ShiftedFormation,
    ShiftNotExact,
    cover_delays,
    shift_preconditions,
    shifted_bound,
    shifted_formation,
)
from lfexplorer.formation import analysis as analysis_module
from lfexplorer.formation.cells import evaluate_delay, first_grid
from lfexplorer.formation.cover import DelayPoint, cell_bound, nominal_curve
from lfexplorer.formation.uav.dynamics import STATES
from lfexplorer.montecarlo.linear_worst import member_worst_gusts
from lfexplorer.montecarlo.sampling import run_generator, sample_deltas

# The module (the package's attribute of that name is the function).
shifted_bound_module = importlib.import_module("lfexplorer.formation.shifted_bound")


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


# ---------------------------------------------------------------------------------------------
# preconditions and entry checks (each a small violation of the real pair's matrices)
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper_pair():
    """The paper's pair (b = 0.2): its multipliers have a shape."""
    return shifted_formation(lf.Scenario())


def _changed(system, **entries):
    """``system`` with entries of copies of its matrices changed: ``A=((i, j), value)``."""
    matrices = {name: getattr(system, name).copy() for name in "ABCD"}
    for name, (index, value) in entries.items():
        matrices[name][index] = value
    return lf.UncertainSystem(**matrices, blocks=system.blocks)


X, V, W = STATES, 4, 4  # states, Delta inputs and outputs per vehicle
LEADER_W, FOLLOWER_W = 0, W  # first w column of each vehicle
D_COLUMN = 2 * W  # first d column
E_ROW = 2 * V  # first e row


@pytest.mark.parametrize(
    ("entries", "message"),
    [
        # the gust reaches the follower's Delta input (through D_vd)
        (
            {"D": ((V + 1, D_COLUMN), 0.5)},
            r"the disturbance reaches follower 1's uncertainty input v_1 \(D_vd\), downstream",
        ),
        # the follower's state reaches the leader's Delta input (C_v)
        (
            {"C": ((0, X + 3), 0.2)},
            r"vehicle 1's state reaches vehicle 0's uncertainty input v_0 \(C_v\), and vehicle "
            r"0 does not follow vehicle 1: a delay would sit in a feedback loop",
        ),
        # the follower's Delta output enters the leader's states (B_w)
        (
            {"B": ((4, FOLLOWER_W + 2), 0.1)},
            r"vehicle 1's uncertainty output w_1 enters vehicle 0's states \(B_w\): each "
            r"vehicle's Delta must act on that vehicle alone",
        ),
        # the leader's Delta output enters the follower's states (B_w): downstream, but the
        # follower's frozen segment would not silence the leader's Delta there
        (
            {"B": ((X + 4, LEADER_W), 0.1)},
            r"vehicle 0's uncertainty output w_0 enters vehicle 1's states \(B_w\)",
        ),
        # the leader's Delta output reaches the follower's Delta input (D_vw)
        (
            {"D": ((V, LEADER_W + 1), 0.3)},
            r"vehicle 0's uncertainty output w_0 reaches vehicle 1's uncertainty input "
            r"\(D_vw\): each vehicle's Delta must act on that vehicle alone",
        ),
        # e has feedthrough from the disturbance or from w
        ({"D": ((E_ROW, D_COLUMN), 1e-3)}, r"e has feedthrough \(D_ew or D_ed nonzero\)"),
        ({"D": ((E_ROW + 1, FOLLOWER_W), 1e-3)}, r"e has feedthrough \(D_ew or D_ed nonzero\)"),
    ],
)
def test_preconditions_on_the_uncertainty_channels_and_e(paper_pair, entries, message):
    parents = paper_pair.parents
    assert shift_preconditions(paper_pair.system, parents, 1) is None
    broken = _changed(paper_pair.system, **entries)
    reason = shift_preconditions(broken, parents, 1)
    assert reason is not None and re.search(message, reason), reason
    with pytest.raises(ShiftNotExact, match="the link delays are not exact time shifts here: "):
        ShiftedFormation(broken, 1, 20.0, parents)


def test_e_may_read_only_the_observed_follower_and_its_parent():
    """A chain of three observed at follower 1: e reading follower 2 is refused; the real
    model reads vehicles 0 and 1 only, and observed at 2 it reads vehicles 1 and 2."""
    shifted = shifted_formation(lf.Scenario(vehicles=3, observed=1))
    assert shifted.parents == (0, 1) and shifted.parent == 0
    assert shifted_formation(lf.Scenario(vehicles=3)).parent == 1
    system = shifted.system
    row = system.n_v  # the first row of e
    broken = _changed(system, C=((row, 2 * X), 0.5))  # follower 2's X position
    reason = shift_preconditions(broken, shifted.parents, 1)
    assert reason == (
        "e reads vehicle 2's states (C_e), but only the observed follower 1 and the vehicle it "
        "follows (0) can be read out by the shift"
    )
    with pytest.raises(ShiftNotExact, match=r"e reads vehicle 2's states \(C_e\)"):
        ShiftedFormation(broken, 1, 20.0, shifted.parents)
    # The same system read at follower 2 (parent 1) refuses the leader's columns instead.
    assert "e reads vehicle 0's states" in shift_preconditions(system, shifted.parents, 2)


def test_a_sibling_is_not_a_parent():
    """A star of three: follower 2 reading follower 1 (its sibling) is refused, in its
    states and in its uncertainty's input."""
    shifted = shifted_formation(lf.Scenario(vehicles=3, topology="star"))
    assert shifted.parents == (0, 0)
    assert shift_preconditions(shifted.system, (0, 0), 2) is None
    broken = _changed(shifted.system, A=((2 * X + 3, X), 0.1))
    reason = shift_preconditions(broken, shifted.parents, 2)
    assert reason.startswith("vehicle 1's state reaches vehicle 2, which does not follow it")
    broken = _changed(shifted.system, C=((2 * V, X + 1), 0.1))
    reason = shift_preconditions(broken, shifted.parents, 2)
    assert reason.startswith("vehicle 1's state reaches vehicle 2's uncertainty input v_2 (C_v)")


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        ({"system": "A"}, TypeError, r"system must be an lfexplorer.UncertainSystem; got str"),
        ({"observed": 0}, ValueError, r"observed must be an integer in \[1, 1\]; got 0"),
        ({"observed": 2}, ValueError, r"observed must be an integer in \[1, 1\]; got 2"),
        ({"observed": 1.0}, TypeError, r"observed must be an integer; got 1.0"),
        ({"horizon": 0.0}, ValueError, r"horizon must be in \(0, inf\]; got 0"),
        ({"horizon": math.inf}, ValueError, r"horizon must be in \(0, inf\]; got inf"),
        ({"horizon": math.nan}, ValueError, r"horizon must be a number in \(0, inf\]; got nan"),
        ({"parents": 0}, TypeError, r"parents must be a sequence of vehicle indices"),
        ({"parents": ()}, ValueError, r"parents must name at least one follower's parent"),
        ({"parents": (0.0,)}, TypeError, r"parents\[0\] must be an integer \(a vehicle index\)"),
        (
            {"parents": (1,)},
            ValueError,
            r"parents\[0\] \(the vehicle follower 1 follows\) must be in \[0, 1\] and not 1; "
            r"got 1",
        ),
        (
            {"parents": (0, 3)},
            ValueError,
            r"parents\[1\] \(the vehicle follower 2 follows\) must be in \[0, 2\]",
        ),
    ],
)
def test_shifted_formation_checks_its_fields(paper_pair, change, error, match):
    fields = dict(system=paper_pair.system, observed=1, horizon=20.0, parents=paper_pair.parents)
    with pytest.raises(error, match=match) as caught:
        ShiftedFormation(**{**fields, **change})
    assert caught.value.argument == next(iter(change))


def test_parents_must_form_a_tree_rooted_at_the_leader():
    shifted = shifted_formation(lf.Scenario(vehicles=3))
    with pytest.raises(ValueError, match=r"following them from follower 1 loops back to "):
        ShiftedFormation(shifted.system, 2, 20.0, (2, 1))


@pytest.mark.parametrize(
    ("system", "match"),
    [
        # three vehicles' states for the two of parents
        (
            lambda pair: shifted_formation(lf.Scenario(vehicles=3)).system,
            rf"system must have {STATES} states per vehicle \({STATES + 3} with gust filters\): "
            rf"{2 * STATES} or {2 * STATES + 6} for the 2 vehicles of parents; it has {3 * STATES}",
        ),
        # one block for two vehicles
        (
            lambda pair: lf.UncertainSystem(
                pair.system.A,
                pair.system.B[:, W:],
                pair.system.C[V:],
                pair.system.D[V:, W:],
                blocks=pair.system.blocks[1:],
            ),
            r"system must have one uncertainty block per vehicle \(2 for the 2 vehicles of "
            r"parents\); it has 1",
        ),
        # a delay block in a vehicle's place
        (
            lambda pair: lf.UncertainSystem(
                pair.system.A,
                pair.system.B,
                pair.system.C,
                pair.system.D,
                blocks=[pair.system.blocks[0], lf.DelayUncertainty(0.5, 4)],
            ),
            r"system.blocks\[1\] must be a 4 x 4 DynamicUncertainty \(vehicle 1's rotor "
            r"channels\); got DelayUncertainty",
        ),
    ],
)
def test_shifted_formation_checks_the_layout(paper_pair, system, match):
    with pytest.raises(ValueError, match=match) as caught:
        ShiftedFormation(system(paper_pair), 1, 20.0, (0,))
    assert caught.value.argument == "system"
    with pytest.raises(ValueError, match=match):
        shift_preconditions(system(paper_pair), (0,), 1)


def test_the_factory_passes_the_parents_and_the_result_is_read_only(paper_pair):
    assert paper_pair.parents == (0,) and paper_pair.vehicles == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper_pair.parents = (0, 0)
    with pytest.raises(ValueError, match=r"order must be an integer in \[1, 2\]; got 3"):
        paper_pair.derivative_system(3)


def _refuse_work(monkeypatch):
    """Any analysis started fails the test: the entry checks must come first."""

    def work(*_args, **_kwargs):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(shifted_bound_module, "worst_case_gains", work)
    monkeypatch.setattr(analysis_module, "shifted_formation", work)
    monkeypatch.setattr(analysis_module, "worst_case_gain", work)


@pytest.mark.parametrize(
    ("arguments", "error", "match"),
    [
        ({"shifted": "pair"}, TypeError, r"shifted must be a ShiftedFormation .*; got str"),
        ({"max_delay": -0.1}, ValueError, r"max_delay must be in \[0, 20\]; got -0.1"),
        ({"max_delay": 25.0}, ValueError, r"max_delay must be in \[0, 20\]; got 25"),
        ({"options": [("tolerance", 1e-3)]}, TypeError, r"options must be a dict .*; got list"),
        (
            {"options": {"tolerence": 1e-3}},
            TypeError,
            r"options has unknown keywords \['tolerence'\]; the keywords of worst_case_gain",
        ),
        (
            {"options": {"measure": "energy"}},
            ValueError,
            r"measure must be 'terminal' here \(a formation's performance is the observed "
            r"follower's terminal deviation delta_E\(T\), and the delay cells bound only "
            r"that\); got 'energy'",
        ),
        (
            {"options": {"riccati": "ode"}},
            ValueError,
            r"riccati must be 'hamiltonian' here \(the fixed delays and the curvature are solved "
            r"with the Hamiltonian flow only; .*delay_model='cover'\); got 'ode'",
        ),
        (
            {"options": {"initial_multipliers": {}, "start_multipliers": {}}},
            ValueError,
            r"initial_multipliers \(a warm start\) and start_multipliers \(a cold start\) "
            r"cannot be combined",
        ),
        ({"options": {"starts": 5}}, ValueError, r"starts must be an integer in \[1, 4\]; got 5"),
        ({"options": {"n_jobs": 0}}, ValueError, r"n_jobs must be a positive number"),
        ({"n_jobs": 1.5}, ValueError, r"n_jobs must be a positive number"),
        ({"cell_tolerance": 0.0}, ValueError, r"cell_tolerance must be in \(0, inf\]; got 0"),
    ],
)
def test_shifted_bound_checks_before_any_work(nominal_pair, monkeypatch, arguments, error, match):
    _refuse_work(monkeypatch)
    given = {"shifted": nominal_pair, "max_delay": 0.5, "options": {}, **arguments}
    keywords = {k: given.pop(k) for k in ("n_jobs", "cell_tolerance") if k in given}
    with pytest.raises(error, match=match):
        shifted_bound(given["shifted"], given["max_delay"], given["options"], **keywords)


def test_shifted_bound_accepts_the_options_it_honours(nominal_pair, monkeypatch):
    """measure='terminal' and riccati='hamiltonian' reach the undelayed analysis; starts and
    n_jobs are dropped."""
    seen = []

    def record(problems, *, n_jobs=None):
        seen.append(problems[0][2])
        raise AssertionError("recorded")

    monkeypatch.setattr(shifted_bound_module, "worst_case_gains", record)
    options = {"measure": "terminal", "riccati": "hamiltonian", "starts": 2, "n_jobs": 1}
    with pytest.raises(AssertionError, match="recorded"):
        shifted_bound(nominal_pair, 0.0, options)
    assert seen == [{"measure": "terminal", "riccati": "hamiltonian"}]


@pytest.mark.parametrize("delay_model", ["shift", "cover"])
def test_analyze_refuses_the_energy_measure_on_both_paths(monkeypatch, delay_model):
    _refuse_work(monkeypatch)
    with pytest.raises(
        ValueError,
        match=r"measure must be 'terminal' for a formation: its performance is the observed "
        r"follower's terminal deviation delta_E\(T\), \|\|d\|\|_2 <= 1; got 'energy'",
    ) as caught:
        lf.analyze(lf.Scenario(delay_model=delay_model), measure="energy")
    assert caught.value.argument == "measure"


def test_analyze_shift_refuses_the_ode_solver_and_unknown_options(monkeypatch):
    _refuse_work(monkeypatch)
    with pytest.raises(ValueError, match=r"riccati must be 'hamiltonian' here"):
        lf.analyze(lf.Scenario(), riccati="ode")
    with pytest.raises(TypeError, match=r"options has unknown keywords \['tolerence'\]"):
        lf.analyze(lf.Scenario(), tolerence=1e-3)


def test_analyze_cover_takes_measure_terminal_once(monkeypatch):
    """The cover path passes measure='terminal' itself: given too, it is not a duplicate
    keyword (it was a TypeError), and the ODE solver is allowed there."""
    seen = []

    def record(system, horizon, **options):
        seen.append(options)
        raise AssertionError("recorded")

    monkeypatch.setattr(analysis_module, "worst_case_gain", record)
    with pytest.raises(AssertionError, match="recorded"):
        lf.analyze(lf.Scenario(delay_model="cover"), measure="terminal", riccati="ode")
    assert seen == [{"measure": "terminal", "riccati": "ode"}]


@pytest.mark.parametrize(
    ("arguments", "error", "match"),
    [
        ({"shifted": "pair"}, TypeError, r"shifted must be a ShiftedFormation"),
        ({"max_delay": 0.0}, ValueError, r"max_delay must be in \(0, 20\]; got 0"),
        ({"max_delay": 20.5}, ValueError, r"max_delay must be in \(0, 20\]; got 20.5"),
        ({"curvature": -1.0}, ValueError, r"curvature must be in \[0, inf\]; got -1"),
        ({"curvature": math.inf}, ValueError, r"curvature must be in \[0, inf\]; got inf"),
        ({"first": 0.3}, TypeError, r"first must be a DelayPoint \(the undelayed bound\)"),
        (
            {"first": DelayPoint(0.1, 0.5, 0.4)},
            ValueError,
            r"first must be the bound at delay 0; its delay is 0.1",
        ),
        ({"cell_tolerance": -0.1}, ValueError, r"cell_tolerance must be in \(0, inf\]"),
        ({"tolerance": 0.6}, ValueError, r"tolerance must be in \(0, 0.5\]; got 0.6"),
        ({"max_points": 1}, ValueError, r"max_points must be an integer in \[2, inf\]; got 1"),
        ({"search": "golden"}, ValueError, r"search must be one of 'model', 'bisection'"),
        (
            {"multipliers": {"block[0].X": np.eye(2)}},
            TypeError,
            r"multipliers must be a sequence of matrices in the IQC's order",
        ),
        (
            {"multipliers": [np.eye(2)]},
            ValueError,
            r"multipliers must hold 2 matrices \(one per label \['block\[0\].X', "
            r"'block\[1\].X'\]\); got 1",
        ),
        (
            {"multipliers": [np.eye(2), np.eye(3)]},
            ValueError,
            r"multipliers\['block\[1\].X'\] must have 2 rows; its shape is \(3, 3\)",
        ),
        (
            {"multipliers": [np.eye(2), np.diag([1.0, -1.0])]},
            ValueError,
            r"multipliers\['block\[1\].X'\] must be positive semidefinite; its smallest "
            r"eigenvalue is -1",
        ),
        (
            {"multipliers": [np.eye(2), [[1.0, math.nan], [math.nan, 1.0]]]},
            ValueError,
            r"multipliers\['block\[1\].X'\] must contain only finite numbers",
        ),
    ],
)
def test_cover_delays_checks_its_arguments(paper_pair, monkeypatch, arguments, error, match):
    from lfexplorer.formation import cells

    def work(*_args, **_kwargs):
        raise AssertionError("a fixed delay was evaluated before the arguments were checked")

    monkeypatch.setattr(cells, "evaluate_delay", work)
    given = dict(
        shifted=paper_pair,
        max_delay=0.5,
        multipliers=[np.eye(2), np.eye(2)],
        curvature=1.0,
        first=DelayPoint(0.0, 0.5, 0.4),
    )
    given.update(arguments)
    with pytest.raises(error, match=match):
        cover_delays(
            given.pop("shifted"),
            given.pop("max_delay"),
            given.pop("multipliers"),
            given.pop("curvature"),
            **given,
        )


@pytest.mark.parametrize("count", [3, 6, 12, 24])
def test_the_first_grid_ends_exactly_at_the_longest_delay(count):
    assert 0.7 * count / count != 0.7  # the case: the plain formula falls one ulp short
    grid = first_grid(0.7, count)
    assert len(grid) == count and grid[-1] == 0.7
    assert all(a < b for a, b in zip(grid[:-1], grid[1:], strict=True))
    np.testing.assert_allclose(grid, 0.7 * np.arange(1, count + 1) / count, rtol=1e-15)


@pytest.mark.slow
def test_not_exact_falls_back_to_the_cover_with_a_note(monkeypatch):
    from lfexplorer.formation import analysis as module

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


def _paper_cover(paper_analysis, **choices):
    """The paper pair's cells over [0, 0.5] s from its undelayed analysis's multipliers, at the
    tolerance 1e-4 (``choices``: further keywords of ``cover_delays``)."""
    shifted = shifted_formation(paper_analysis.analysed)
    undelayed = paper_analysis.undelayed
    labels = ExtendedSystem.build(shifted.system.without_trivial_blocks(), "terminal").iqc.labels
    multipliers = [undelayed.multipliers[label] for label in labels]
    first = DelayPoint(0.0, undelayed.gamma, undelayed.nominal_gamma, lower=undelayed.lower_gamma)
    return cover_delays(
        shifted,
        0.5,
        multipliers,
        paper_analysis.curvature.gamma,
        first=first,
        tolerance=1e-4,
        **choices,
    )


@pytest.mark.xdist_group("formations")
def test_cover_counts_every_solve_and_warm_hints_save_solves(paper_analysis, monkeypatch):
    """``cover.solves`` counts every piecewise Riccati solve (the polish's and the re-evaluated
    delay's too); hints from a cover of the case (what a dashboard has from the scenario
    before) give the same bound to the tolerance with fewer solves, and each fixed-delay bound
    is a level where the Riccati equation exists with the cover's multipliers."""
    from lfexplorer.engine import piecewise_gain
    from lfexplorer.formation import cells

    shifted = shifted_formation(paper_analysis.analysed)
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
        cover = _paper_cover(paper_analysis, hints=hints)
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


def test_coarse_accuracy_only_where_a_delay_cannot_decide_a_cell():
    from lfexplorer.formation.cells import COARSE_TOLERANCE, coarse_accuracy

    assert coarse_accuracy(1.0, 2.0, 1e-4) == COARSE_TOLERANCE  # far below: capped
    assert coarse_accuracy(1.99, 2.0, 1e-4) == pytest.approx(0.25 * 0.005)  # a quarter of it
    assert coarse_accuracy(2.1, 2.0, 1e-4) == 1e-4  # above the largest: the full accuracy
    assert coarse_accuracy(1.0, 0.0, 1e-4) == 1e-4  # nothing to compare with


@pytest.mark.xdist_group("formations")
def test_every_fixed_delay_is_a_bracket_and_coarse_only_below_the_largest(paper_analysis):
    """With ``coarse=True`` (the default from six vehicles on) each delay's ``[lower, bound]``
    is a true bracket for the cover's multipliers (escape at ``lower``, existence at
    ``bound``), at most the coarse accuracy wide; the delays found only to it lie well below
    the largest bound, and the cover's bound is the fine one's to the tolerance."""
    from lfexplorer.formation import cells

    shifted = shifted_formation(paper_analysis.analysed)
    covers = [_paper_cover(paper_analysis, coarse=coarse) for coarse in (None, True)]
    fine, cover = covers
    assert cover.bound == pytest.approx(fine.bound, rel=2e-4)
    assert cover.solves < fine.solves
    largest = cover.worst_point
    assert largest.delay == 0.5
    for point in cover.points:
        if point.delay == 0.0:
            continue
        system = shifted.piecewise_at(point.delay).without_trivial_blocks()
        extended = cells.PiecewiseExtended.build(system, "terminal")
        M = extended.iqc.multiplier(list(cover.multipliers))
        assert cells.solve_piecewise(extended, M, point.bound).exists
        assert not cells.solve_piecewise(extended, M, point.lower).exists
        assert point.bound / point.lower - 1.0 <= cells.COARSE_TOLERANCE * 1.001
    coarse = [p for p in cover.points if p.delay > 0 and p.bound / p.lower - 1.0 > 2e-4]
    assert coarse, "no delay was found to the coarse accuracy"
    assert all(p.bound * 1.01 < largest.bound for p in coarse)
    # The pair (two vehicles) keeps the fine accuracy by default.
    assert all(p.bound / p.lower - 1.0 <= 2e-4 for p in fine.points if p.delay > 0)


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


def test_a_provisional_analysis_skips_the_formation_gap_only():
    """prove_gap=False (a dashboard's warm start): the same bound and cells, no optimizer at
    the worst delay, and the message says the gap was not proven that way."""
    scenario = lf.Scenario(max_delay=0.2, horizon=6.0)
    proven = lf.analyze(scenario, n_jobs=1)
    provisional = lf.analyze(scenario, n_jobs=1, prove_gap=False)
    assert provisional.gamma == proven.gamma
    assert proven.worst_delay_optimum is not None and provisional.worst_delay_optimum is None
    assert provisional.class_lower_bound <= proven.class_lower_bound
    assert "a provisional bound: the optimizer at the worst fixed delay" in provisional.message
    with pytest.raises(TypeError, match="prove_gap must be True or False; got 'yes'"):
        lf.analyze(scenario, prove_gap="yes")
