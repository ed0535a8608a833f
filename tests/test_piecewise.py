"""Piecewise-constant systems: validation, the nominal Gramian, the piecewise Riccati solve and
the bound, each against an independent reference (scipy's ODE paths, a single-segment system,
simulation of the worst input)."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from threadpoolctl import threadpool_limits

import lfexplorer as lf
from lfexplorer.engine import PiecewiseExtended, PiecewiseSystem, piecewise_bound, solve_piecewise
from lfexplorer.engine.extended import ExtendedSystem
from lfexplorer.engine.outcomes import Search
from lfexplorer.engine.piecewise import nominal_gramian, nominal_worst_disturbance


def random_segment(rng, n=3, bound=0.3, stable=True):
    A = rng.normal(size=(n, n))
    if stable:
        A -= (np.abs(np.linalg.eigvals(A).real).max() + 0.5) * np.eye(n)
    B = rng.normal(size=(n, 2))  # [w, d]
    C = rng.normal(size=(2, n))  # [v, e]
    D = np.zeros((2, 2))
    return lf.UncertainSystem(A, B, C, D, blocks=[lf.DynamicUncertainty(bound, 1, 1)])


def random_piecewise(seed, *, segments=3, horizon=3.0, bound=0.3):
    rng = np.random.default_rng(seed)
    parts = [random_segment(rng, bound=bound) for _ in range(segments)]
    cuts = np.sort(rng.uniform(0.2, 0.8, size=segments - 1)) * horizon
    durations = np.diff(np.concatenate([[0.0], cuts, [horizon]]))
    return PiecewiseSystem(parts, durations)


# ---------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------


def test_validation_names_the_argument():
    rng = np.random.default_rng(0)
    a, b = random_segment(rng), random_segment(rng)
    with pytest.raises(ValueError, match="segments must be a non-empty sequence"):
        PiecewiseSystem([], [])
    with pytest.raises(TypeError, match=r"segments\[1\] must be an lfexplorer.UncertainSystem"):
        PiecewiseSystem([a, "b"], [1.0, 1.0])
    with pytest.raises(ValueError, match="durations must have one entry per segment"):
        PiecewiseSystem([a, b], [1.0])
    with pytest.raises(ValueError, match=r"durations\[1\] must be in \(0, inf\]; got -1"):
        PiecewiseSystem([a, b], [1.0, -1.0])
    bigger = lf.UncertainSystem(
        np.eye(4) * -1, np.ones((4, 2)), np.ones((2, 4)), np.zeros((2, 2)), blocks=a.blocks
    )
    with pytest.raises(ValueError, match=r"segments\[1\] must have the states"):
        PiecewiseSystem([a, bigger], [1.0, 1.0])
    other = lf.UncertainSystem(b.A, b.B, b.C, b.D, blocks=[lf.DynamicUncertainty(0.1, 1, 1)])
    with pytest.raises(ValueError, match=r"segments\[1\] must have the blocks of segments\[0\]"):
        PiecewiseSystem([a, other], [1.0, 1.0])
    with pytest.raises(ValueError, match="active must have one entry per segment"):
        PiecewiseSystem([a, b], [1.0, 1.0], active=[(True,)])
    with pytest.raises(ValueError, match=r"active\[0\] must have one bool per block"):
        PiecewiseSystem([a, b], [1.0, 1.0], active=[(True, True), (True,)])
    with pytest.raises(TypeError, match=r"active\[1\]\[0\] must be a bool"):
        PiecewiseSystem([a, b], [1.0, 1.0], active=[(True,), (1,)])
    with pytest.raises(ValueError, match=r"active\[1\]\[0\] is False after block 0's IQC window"):
        PiecewiseSystem([a, b], [1.0, 1.0], active=[(True,), (False,)])
    system = PiecewiseSystem([a, b], [1.0, 2.0])
    with pytest.raises(ValueError, match=r"horizon must equal the sum of .* \(3 s\); got 2.5"):
        lf.worst_case_gain(system, 2.5)
    with pytest.raises(ValueError, match="horizon must equal the sum"):
        lf.nominal_gain(system, 4.0)
    feedthrough = lf.UncertainSystem(b.A, b.B, b.C, np.ones((2, 2)) * 0.1, blocks=b.blocks)
    with pytest.raises(ValueError, match="needs no feedthrough to e on the last segment"):
        lf.nominal_gain(PiecewiseSystem([a, feedthrough], [1.0, 1.0]), 2.0)


# ---------------------------------------------------------------------------------------------
# nominal gain: Gramian through the segments
# ---------------------------------------------------------------------------------------------


def ode_gramian(system):
    """W(T) from W' = A W + W A^T + B B^T by scipy's ODE solver, segment by segment."""
    n = system.segments[0].states
    W = np.zeros(n * n)
    for segment, duration in zip(system.segments, system.durations, strict=True):
        A, B = segment.A, segment.B_d

        def rhs(_t, w, A=A, B=B):
            X = w.reshape(n, n)
            return (A @ X + X @ A.T + B @ B.T).ravel()

        W = solve_ivp(rhs, (0.0, duration), W, rtol=1e-11, atol=1e-13).y[:, -1]
    return W.reshape(n, n)


@pytest.mark.parametrize("seed", range(4))
def test_nominal_gramian_matches_the_ode(seed):
    system = random_piecewise(seed)
    np.testing.assert_allclose(nominal_gramian(system), ode_gramian(system), rtol=1e-7, atol=1e-10)


def test_one_segment_split_in_two_is_the_time_invariant_system():
    rng = np.random.default_rng(5)
    segment = random_segment(rng)
    split = PiecewiseSystem([segment, segment], [0.7, 1.3])
    assert lf.nominal_gain(split, 2.0) == pytest.approx(lf.nominal_gain(segment, 2.0), rel=1e-10)
    energy = lf.nominal_gain(split, 2.0, measure="energy")
    assert energy == pytest.approx(lf.nominal_gain(segment, 2.0, measure="energy"), rel=1e-8)


def test_worst_disturbance_reaches_the_nominal_gain():
    """Simulate the piecewise nominal system with its worst input: ||e(T)|| is the gain."""
    system = random_piecewise(7)
    gain = lf.nominal_gain(system, system.horizon)
    signal = nominal_worst_disturbance(system, points=4001)
    assert signal.energy() == pytest.approx(1.0, rel=1e-12)
    x = np.zeros(system.segments[0].states)
    starts = np.concatenate([system.starts, [system.horizon]])
    for j, segment in enumerate(system.segments):
        inside = (signal.t >= starts[j]) & (signal.t <= starts[j + 1])
        t, d = signal.t[inside], signal.d[inside]

        def rhs(time, state, t=t, d=d, segment=segment):
            u = np.array([np.interp(time, t, d[:, i]) for i in range(d.shape[1])])
            return segment.A @ state + segment.B_d @ u

        x = solve_ivp(rhs, (starts[j], starts[j + 1]), x, rtol=1e-10, atol=1e-12).y[:, -1]
    reached = float(np.linalg.norm(system.segments[-1].C_e @ x))
    assert reached == pytest.approx(gain, rel=2e-3)


# ---------------------------------------------------------------------------------------------
# piecewise Riccati: the Hamiltonian path against scipy's ODE path
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_piecewise_riccati_matches_the_ode_path(seed):
    system = random_piecewise(seed)
    extended = PiecewiseExtended.build(system, "terminal")
    rng = np.random.default_rng(100 + seed)
    X = rng.uniform(0.5, 2.0) * np.eye(2) + 0.1 * np.ones((2, 2))
    M = extended.iqc.multiplier([X])
    nominal = lf.nominal_gain(system, system.horizon)
    for level in (0.7 * nominal, 1.5 * nominal, 4.0 * nominal):
        exact = solve_piecewise(extended, M, level)
        ode = solve_piecewise(extended, M, level, method="ode")
        if exact is None:
            assert ode is None
            continue
        assert exact.exists == ode.exists
        if exact.exists:
            np.testing.assert_allclose(exact.P0, ode.P0, rtol=1e-5, atol=1e-7)
        else:
            # The Hamiltonian reports the step in which it escaped, the ODE its blow-up time.
            assert exact.segment == ode.segment
            assert abs(exact.escape_time - ode.escape_time) < 0.35


def test_hidden_escape_inside_a_segment_is_caught():
    """Tiny gamma: the solution escapes (many times) inside each segment; existence is never
    claimed, below the exact nominal gain, on any segment layout."""
    system = random_piecewise(11, segments=2, horizon=6.0)
    extended = PiecewiseExtended.build(system, "terminal")
    M = extended.iqc.multiplier([np.eye(2)])
    nominal = lf.nominal_gain(system, system.horizon)
    floor = extended.gamma_floor(M)
    for level in np.geomspace(max(floor, 1e-8) * 1.0001, 0.999 * nominal, 9):
        solution = solve_piecewise(extended, M, float(level))
        assert solution is None or not solution.exists


# ---------------------------------------------------------------------------------------------
# the bound
# ---------------------------------------------------------------------------------------------


def test_bound_without_uncertainty_is_the_nominal_gain():
    system = random_piecewise(3, bound=0.0)
    bound = lf.worst_case_gain(system, system.horizon)
    assert bound.status == lf.Status.BOUNDED
    nominal = lf.nominal_gain(system, system.horizon)
    assert nominal <= bound.gamma <= nominal * (1 + 1e-3)


def test_bound_covers_sampled_members():
    """Every sampled static member w = delta v (|delta| <= b) has an exact gain below the bound."""
    system = random_piecewise(4, bound=0.3)
    result = lf.worst_case_gain(system, system.horizon, n_jobs=1)
    assert result.bounded
    assert result.gamma >= result.nominal_gamma
    for delta in np.linspace(-0.3, 0.3, 7):
        closed = []
        for segment in system.segments:
            A = segment.A + delta * np.outer(segment.B_w[:, 0], segment.C_v[0])
            closed.append(lf.UncertainSystem(A, segment.B_d, segment.C_e, np.zeros((1, 1))))
        member = PiecewiseSystem(closed, system.durations)
        assert lf.nominal_gain(member, system.horizon) <= result.gamma * (1 + 1e-9)


def test_fixed_multipliers_bisection_brackets_the_bound():
    system = random_piecewise(6)
    extended = PiecewiseExtended.build(system, "terminal")
    certificate = lf.worst_case_gain(system, system.horizon, n_jobs=1).multipliers
    M = extended.iqc.multiplier([certificate[label] for label in extended.iqc.labels])
    found = piecewise_bound(extended, M, tolerance=1e-4)
    assert found.search is Search.BOUNDED
    assert found.lower < found.upper <= found.lower * (1 + 1e-4) + 1e-15
    assert solve_piecewise(extended, M, found.upper).exists
    below = solve_piecewise(extended, M, found.lower)
    assert below is None or not below.exists


def test_inactive_block_freezes_its_filter_and_drops_its_input():
    rng = np.random.default_rng(9)
    a = random_segment(rng)
    B = a.B.copy()
    B[:, 0] = 0.0
    silent = lf.UncertainSystem(a.A, B, a.C, a.D, blocks=a.blocks)
    system = PiecewiseSystem([a, silent], [1.0, 0.5], active=[(True,), (False,)])
    extended = PiecewiseExtended.build(system, "terminal")
    last = extended.segments[1]
    reference = ExtendedSystem.build(silent, "terminal")
    assert last.n_w == 0 and last.B.shape[1] == reference.B.shape[1] - 1
    filters = slice(a.states, reference.states)
    assert not np.any(last.A[filters]) and not np.any(last.C1)
    bound = lf.worst_case_gain(system, 1.5, n_jobs=1)
    assert bound.bounded and math.isfinite(bound.gamma)


@pytest.mark.parametrize("seed", [1, 2, 6])
def test_model_search_brackets_the_bound_like_bisection(seed):
    """The model-guided search answers the bisection's question (a level where the RDE exists,
    one where it escapes, within the tolerance), and with a hint within a percent it needs
    fewer solves."""
    system = random_piecewise(seed).with_basis_pole(-1.0)
    extended = PiecewiseExtended.build(system, "terminal")
    # The time-invariant surrogate's multipliers (those the cells of a formation start from).
    surrogate = system.segments[system.longest_segment()]
    result = lf.worst_case_gain(surrogate, system.horizon, disturbance=False, n_jobs=1)
    M = extended.iqc.multiplier([result.multipliers[label] for label in extended.iqc.labels])
    floor = lf.nominal_gain(system, system.horizon)
    reference = piecewise_bound(extended, M, floor=floor, tolerance=1e-7, search="bisection")
    for hint in (None, 1.01 * reference.upper, 0.995 * reference.upper):
        found = {
            search: piecewise_bound(
                extended, M, floor=floor, hint=hint, tolerance=1e-4, search=search
            )
            for search in ("model", "bisection")
        }
        for search, bound in found.items():
            assert bound.search is Search.BOUNDED, search
            assert bound.lower < bound.upper <= bound.lower * (1 + 1e-4) + 1e-15
            assert solve_piecewise(extended, M, bound.upper).exists
            below = solve_piecewise(extended, M, bound.lower)
            assert bound.lower == floor or below is None or not below.exists
            assert reference.lower <= bound.upper
            assert bound.lower <= reference.upper
        if hint is not None and hint > reference.upper:
            assert found["model"].solves < found["bisection"].solves


def test_search_is_validated():
    system = random_piecewise(6)
    extended = PiecewiseExtended.build(system, "terminal")
    with pytest.raises(ValueError, match="search must be one of 'model', 'bisection'; got 'x'"):
        piecewise_bound(extended, np.zeros((2, 2)), search="x")


def test_short_segments_take_their_share_of_the_steps(monkeypatch):
    """A segment a fortieth of the horizon long is stepped only as its own rotation and growth
    ask (not 16 steps), and the answers are those of the ODE path on both sides of the bound."""
    from lfexplorer.engine import piecewise as module

    system = random_piecewise(6, segments=2)
    system = PiecewiseSystem(system.segments, [3.9, 0.1])
    extended = PiecewiseExtended.build(system, "terminal")
    certificate = lf.worst_case_gain(system, system.horizon, n_jobs=1).multipliers
    M = extended.iqc.multiplier([certificate[label] for label in extended.iqc.labels])
    bound = piecewise_bound(extended, M, tolerance=1e-3).upper
    steps = {}
    solve = module.solve_rde

    def spy(data, duration, **options):
        solution = solve(data, duration, **options)
        if options.get("method", "hamiltonian") == "hamiltonian":
            steps[round(duration, 6)] = solution.steps
        return solution

    monkeypatch.setattr(module, "solve_rde", spy)
    outcomes = set()
    for gamma in (0.9 * bound, 1.1 * bound, 3.0 * bound):
        fast = solve_piecewise(extended, M, gamma)
        ode = solve_piecewise(extended, M, gamma, method="ode")
        assert fast.exists == ode.exists
        outcomes.add(fast.exists)
        if fast.exists:
            np.testing.assert_allclose(fast.P0, ode.P0, rtol=1e-4, atol=1e-8)
    assert outcomes == {True, False}
    assert steps[0.1] < 16 <= steps[3.9]


# ---------------------------------------------------------------------------------------------
# IQC windows: one interval, zero input before it, no effect after it
# ---------------------------------------------------------------------------------------------


def late_window_segment(late: bool) -> lf.UncertainSystem:
    """x' = -x + [0; w] + [1; 1] d, e = x_2; v = x_1 on the first segment, v = 0 on the late
    one (so an IQC window opened late sees no input at all)."""
    B = np.array([[0.0, 1.0], [1.0 if late else 0.0, 1.0]])  # [w, d]
    C = np.array([[0.0 if late else 1.0, 0.0], [0.0, 1.0]])  # [v, e]
    block = lf.DynamicUncertainty(bound=0.5, inputs=1, outputs=1, basis_order=0)
    return lf.UncertainSystem(-np.eye(2), B, C, np.zeros((2, 2)), blocks=[block])


def member_system(system: PiecewiseSystem, members) -> PiecewiseSystem:
    """The nominal piecewise system closed with one LTI member per block, each running across
    every segment (its state continuous at the switches, whatever the IQC windows).

    ``members[k] = (a, b, c, d)``: the SISO realization ``x' = a x + b v, w = c x + d v``
    (a has shape (m, m)); the blocks are 1 x 1 and ``D_vw = 0``.
    """
    parts = []
    for segment in system.segments:
        n = segment.states
        m = sum(np.shape(a)[0] for a, *_ in members)
        A = np.zeros((n + m, n + m))
        A[:n, :n] = segment.A
        B = np.zeros((n + m, segment.n_d))
        B[:n] = segment.B_d
        C = np.hstack([segment.C_e, np.zeros((segment.n_e, m))])
        D = segment.D_ed.copy()
        at = n
        for k, (a, b, c, d) in enumerate(members):
            a, b, c = np.atleast_2d(a), np.ravel(b), np.ravel(c)
            states = slice(at, at + a.shape[0])
            C_v, B_w = segment.C_v[k], segment.B_w[:, k]
            # w = c x_delta + d v, v = C_v x + D_vd d
            A[:n, :n] += d * np.outer(B_w, C_v)
            A[:n, states] += np.outer(B_w, c)
            B[:n] += d * np.outer(B_w, segment.D_vd[k])
            C[:, :n] += d * np.outer(segment.D_ew[:, k], C_v)
            C[:, states] += np.outer(segment.D_ew[:, k], c)
            A[states, :n] += np.outer(b, C_v)
            A[states, states] = a
            B[states] += np.outer(b, segment.D_vd[k])
            at += a.shape[0]
        parts.append(lf.UncertainSystem(A, B, C, D))
    return PiecewiseSystem(parts, system.durations)


def test_late_window_on_a_block_that_already_had_an_input_is_refused(monkeypatch):
    """Regression: the block's input is live on the first segment and its output is used on
    the second. A window opened on the second segment alone is refused; that it must be is
    shown by the bound such a window gave (the check bypassed): below the exact gain of the
    admissible member 0.5 / (s + 1)."""
    early, late = late_window_segment(False), late_window_segment(True)
    with pytest.raises(
        ValueError,
        match=r"active\[0\]\[0\] is False before block 0's IQC window opens \(segment 1\), "
        r"but the block's input v is not identically zero on segments\[0\]",
    ):
        PiecewiseSystem([early, late], [1.0, 1.0], active=[[False], [True]])
    member = member_system(
        PiecewiseSystem([early, late], [1.0, 1.0]), [(-np.eye(1), [1.0], [0.5], 0.0)]
    )
    reached = lf.nominal_gain(member, 2.0)
    monkeypatch.setattr(
        PiecewiseSystem, "_checked_active", lambda self, _: tuple(map(tuple, self.active))
    )
    unsound = PiecewiseSystem([early, late], [1.0, 1.0], active=[[False], [True]])
    claimed = lf.worst_case_gain(
        unsound, 2.0, initial_multipliers={"block[0].X": [[100.0]]}, n_jobs=1
    )
    assert claimed.bounded and claimed.gamma < reached  # 0.7024 < 0.7167: a wrong bound
    monkeypatch.undo()
    sound = lf.worst_case_gain(PiecewiseSystem([early, late], [1.0, 1.0]), 2.0, n_jobs=1)
    assert sound.gamma >= reached


def test_window_rules_name_the_segment():
    rng = np.random.default_rng(3)
    a = random_segment(rng)
    with pytest.raises(ValueError, match=r"active\[1\]\[0\] is False between segments 0 and 2"):
        PiecewiseSystem([a, a, a], [1.0, 1.0, 1.0], active=[(True,), (False,), (True,)])
    # Input zero before the window: structurally (v reads no state, no feedthrough) ...
    C = a.C.copy()
    C[0] = 0.0
    quiet = lf.UncertainSystem(a.A, a.B, C, a.D, blocks=a.blocks)
    PiecewiseSystem([quiet, a], [1.0, 1.0], active=[(False,), (True,)])
    # ... or because v reads a state nothing reaches yet; feedthrough from d is refused.
    A = a.A.copy()
    A[2, :2] = 0.0
    B = a.B.copy()
    B[2] = 0.0
    C = a.C.copy()
    C[0] = [0.0, 0.0, 1.0]
    unreached = lf.UncertainSystem(A, B, C, a.D, blocks=a.blocks)
    PiecewiseSystem(
        [unreached, unreached, a], [1.0, 1.0, 1.0], active=[(False,), (False,), (True,)]
    )
    D = a.D.copy()
    D[0, 1] = 1e-3
    fed = lf.UncertainSystem(A, B, C, D, blocks=a.blocks)
    with pytest.raises(ValueError, match=r"active\[1\]\[0\] is False before .* segments\[1\]"):
        PiecewiseSystem([unreached, fed, a], [1.0, 1.0, 1.0], active=[(False,), (False,), (True,)])
    # The state v reads is reached on the second segment: refused there.
    with pytest.raises(ValueError, match=r"active\[1\]\[0\] is False before .* segments\[1\]"):
        PiecewiseSystem([unreached, a, a], [1.0, 1.0, 1.0], active=[(False,), (False,), (True,)])


MEMBERS = {
    "static +b": lambda b: (np.zeros((0, 0)), np.zeros(0), np.zeros(0), b),
    "static -b": lambda b: (np.zeros((0, 0)), np.zeros(0), np.zeros(0), -b),
    "slow lag": lambda b: (-0.5 * np.eye(1), [1.0], [0.5 * b], 0.0),
    "fast lag": lambda b: (-4.0 * np.eye(1), [1.0], [4.0 * b], 0.0),
    "all-pass": lambda b: (-2.0 * np.eye(1), [1.0], [-4.0 * b], b),
}


@st.composite
def windowed_systems(draw):
    """A random 3-state piecewise system with 1 or 2 SISO blocks and valid random windows: a
    block is silent before its window (v reads nothing, or reads the third state while
    nothing reaches it) and reaches nothing after it."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    count = draw(st.integers(2, 3))
    blocks = draw(st.integers(1, 2))
    bound = draw(st.sampled_from([0.1, 0.3]))
    order = draw(st.sampled_from([0, 1]))
    windows = []
    for _ in range(blocks):
        first = draw(st.integers(0, count - 1))
        windows.append((first, draw(st.integers(first + 1, count))))
    unreached = draw(st.booleans())
    n = 3
    segments = []
    for j in range(count):
        A = rng.normal(size=(n, n))
        A -= (np.abs(np.linalg.eigvals(A).real).max() + 1.0) * np.eye(n)
        B = rng.normal(size=(n, blocks + 1))
        C = rng.normal(size=(blocks + 1, n))
        B[:, :blocks] *= 0.5  # a loop gain that leaves most draws robustly stable
        silent_before = [k for k, (first, _) in enumerate(windows) if j < first]
        if silent_before and unreached:
            A[2, :2] = 0.0
            B[2] = 0.0
        for k, (first, end) in enumerate(windows):
            if j < first:
                C[k] = [0.0, 0.0, rng.normal()] if unreached else 0.0
            if j >= end:
                B[:, k] = 0.0
        blocks_ = [lf.DynamicUncertainty(bound, 1, 1, basis_order=order) for _ in range(blocks)]
        segments.append(lf.UncertainSystem(A, B, C, np.zeros((blocks + 1, blocks + 1)), blocks_))
    durations = rng.uniform(0.3, 1.2, size=count)
    active = [[first <= j < end for first, end in windows] for j in range(count)]
    return PiecewiseSystem(segments, durations, active=active), bound


@pytest.mark.slow
@settings(
    max_examples=10,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    case=windowed_systems(),
    measure=st.sampled_from(["terminal", "energy"]),
    kinds=st.lists(st.sampled_from(sorted(MEMBERS)), min_size=2, max_size=2),
)
def test_windowed_bound_covers_members_running_across_the_segments(case, measure, kinds):
    """Every valid window pattern gives a bound above the exact gain of LTI members that run
    on every segment (memory across the switches included), static and dynamic."""
    system, bound = case
    with threadpool_limits(limits=1, user_api="blas"):  # tiny matrices: threads only cost
        result = lf.worst_case_gain(
            system, system.horizon, measure=measure, n_jobs=1, max_evaluations=60
        )
        if not math.isfinite(result.gamma):
            return  # no claim, nothing to contradict
        for kind in kinds:
            member = member_system(system, [MEMBERS[kind](bound)] * len(system.blocks))
            gain = lf.nominal_gain(member, system.horizon, measure=measure)
            assert gain <= result.gamma * (1 + 1e-6), (kind, gain, result.gamma)


# ---------------------------------------------------------------------------------------------
# the optimizer on the piecewise system: cuts from its escapes, a proven class lower bound
# ---------------------------------------------------------------------------------------------


def static_piecewise():
    """Three segments, a static IQC (one parameter): the last two short, so that escapes
    happen in the first segment and the extremal runs through the two others."""
    rng = np.random.default_rng(11)
    parts = [random_segment(rng, bound=0.4) for _ in range(3)]
    static = [lf.DynamicUncertainty(0.4, 1, 1, basis_order=0)]
    parts = [lf.UncertainSystem(p.A, p.B, p.C, p.D, blocks=static) for p in parts]
    return PiecewiseSystem(parts, [2.0, 0.4, 0.3])


def test_piecewise_cuts_are_minorants_of_the_squared_gain_over_the_class():
    """The cuts made from piecewise escapes (extremal through the later segments) hold at
    every multiplier of the class, checked on a scan of the single parameter against the
    bound each multiplier certifies on the piecewise equation, and are tight where made."""
    from lfexplorer.engine._parameters import Coordinates  # noqa: PLC0415
    from lfexplorer.engine.optimizer import MultiplierOptimizer  # noqa: PLC0415
    from lfexplorer.engine.piecewise_search import PiecewiseSearch  # noqa: PLC0415

    system = static_piecewise()
    extended = PiecewiseExtended.build(system, "terminal")
    nominal = lf.nominal_gain(system, system.horizon)

    def gain_with(x):
        M = extended.iqc.multiplier([np.array([[x]])])
        with threadpool_limits(limits=1, user_api="blas"):  # tiny matrices: threads only cost
            return piecewise_bound(extended, M, floor=nominal, tolerance=1e-7).upper

    search = PiecewiseSearch(extended, system.horizon, nominal)
    outer = MultiplierOptimizer(search, Coordinates(extended.iqc.sizes), 1e-3, cut_substeps=4)
    made, segments = [], set()
    for scale in (0.5, 1.0, 5.0):
        gain = gain_with(scale)
        assert math.isfinite(gain)
        for level in (0.9 * gain, 0.995 * gain):
            M = extended.iqc.multiplier([np.array([[scale]])])
            segments.add(solve_piecewise(extended, M, level).segment)
            before = len(outer.model.cuts)
            assert not outer.evaluate_level([np.array([[scale]])], level)
            made += [(scale, level, cut) for cut in outer.model.cuts[before:] if cut.c > 0]
    assert 0 in segments  # extremals that cross the switches are among those checked
    assert len(made) >= 5
    raw = outer.raw
    for scale, level, cut in made:
        p = raw.from_matrices([np.array([[scale]])])
        assert (cut.a + p @ cut.b) / cut.c > 0.8 * level**2
    for x in np.geomspace(0.2, 1e2, 9):
        p = raw.from_matrices([np.array([[x]])])
        ceiling = gain_with(x) ** 2 * (1 + 1e-5)
        for _, _, cut in made:
            assert (cut.a + p @ cut.b) / cut.c <= ceiling, (x, cut)


def test_piecewise_optimizer_proves_a_class_lower_bound():
    """From a poor start the optimizer on the piecewise system lowers the bound and proves a
    gap: the class lower bound is at most what a scan of the single parameter certifies."""
    from lfexplorer.engine.piecewise_search import optimize_piecewise  # noqa: PLC0415

    system = static_piecewise()
    extended = PiecewiseExtended.build(system, "terminal")
    nominal = lf.nominal_gain(system, system.horizon)
    start = [np.array([[30.0]])]
    before = piecewise_bound(extended, extended.iqc.multiplier(start), floor=nominal).upper
    found = optimize_piecewise(extended, nominal, start, bound=before, optimality=0.005)
    with threadpool_limits(limits=1, user_api="blas"):  # tiny matrices: threads only cost
        scanned = min(
            piecewise_bound(
                extended, extended.iqc.multiplier([np.array([[x]])]), floor=nominal, tolerance=1e-5
            ).upper
            for x in np.geomspace(0.2, 1e2, 15)
        )
    assert found.gamma < before
    assert solve_piecewise(extended, extended.iqc.multiplier(found.matrices), found.gamma).exists
    assert nominal <= found.class_lower_bound <= scanned * (1 + 1e-6)
    assert found.optimality_gap <= 0.005
    assert found.gamma <= scanned * 1.006


def test_piecewise_gain_reports_its_proven_gap():
    """worst_case_gain on a piecewise system: the surrogate's multipliers, then the optimizer
    on the piecewise system; the status follows the proven gap (stopped early, with the
    interval, when it is larger than asked), and multipliers given are used as they are."""
    system = static_piecewise()
    with threadpool_limits(limits=1, user_api="blas"):
        result = lf.worst_case_gain(system, system.horizon, n_jobs=1)
        strict = lf.worst_case_gain(system, system.horizon, n_jobs=1, optimality=1e-7)
        given = lf.worst_case_gain(
            system, system.horizon, initial_multipliers={"block[0].X": [[3.0]]}
        )
    assert result.status is lf.Status.BOUNDED, result.message
    assert result.nominal_gamma <= result.class_lower_bound <= result.gamma
    assert result.optimality_gap <= result.optimality == 0.01
    assert "then on the piecewise system" in result.message
    assert strict.status is lf.Status.STOPPED_EARLY
    assert f"lies in [{strict.class_lower_bound:.6g}, {strict.gamma:.6g}]" in strict.message
    assert given.status is lf.Status.BOUNDED and math.isnan(given.class_lower_bound)
    assert "no optimality gap claimed" in given.message
