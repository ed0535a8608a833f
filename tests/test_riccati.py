"""The RDE solver: dP/ds = F^T P + P F + P G P + Q, P(0) = P_T, G >= 0 (reversed time s).

Proved here: the Hamiltonian stepping matches the scalar closed form (values and escape times),
agrees with the independent ODE path on random data, satisfies the ODE along its recorded
trajectory, never claims existence for the tiny-gamma dissipation data of
lfexplorer.engine.extended (the hidden-escape trap), switches from escape to existence at the
exact nominal gain, and is monotone in gamma.
"""

import math

import numpy as np
import pytest
import scipy.linalg as sla

from lfexplorer.engine.gramian import terminal_gain
from lfexplorer.engine.riccati import (
    RiccatiData,
    RiccatiOutcome,
    RiccatiSolution,
    _SymmetricJacobian,
    hamiltonian,
    solve_rde,
)

# ---------------------------------------------------------------------------------------------
# 1. scalar closed form
# ---------------------------------------------------------------------------------------------


def scalar_closed_form(a, g, q, p0, s):
    r"""``P(s)`` and the escape time ``s*`` (inf if none) of ``P' = g P^2 + 2 a P + q``, g > 0.

    With the discriminant ``d = a^2 - g q``:

    * d > 0, roots r1 < r2 of g P^2 + 2 a P + q: ``(P - r2)/(P - r1) = C e^{2 sqrt(d) s}``,
      C = (p0 - r2)/(p0 - r1); escape iff p0 > r2 (0 < C < 1), at s* = -ln(C) / (2 sqrt(d)).
    * d = 0, double root r = -a/g: ``1/(P - r) = 1/(p0 - r) - g s``; escape iff p0 > r, at
      s* = 1/(g (p0 - r)).
    * d < 0: y = P + a/g obeys y' = g (y^2 + b^2), b = sqrt(-d)/g, so
      ``y = b tan(g b s + atan(y0/b))``; always escapes, at s* = (pi/2 - atan(y0/b)) / (g b).
    """
    d = a * a - g * q
    if d > 0:
        root = math.sqrt(d)
        r1, r2 = (-a - root) / g, (-a + root) / g
        if p0 == r2:
            return r2, math.inf
        C = (p0 - r2) / (p0 - r1)
        E = C * math.exp(2.0 * root * s)
        escape = -math.log(C) / (2.0 * root) if 0.0 < C < 1.0 else math.inf
        return (r2 - E * r1) / (1.0 - E), escape
    if d == 0:
        r = -a / g
        if p0 == r:
            return r, math.inf
        escape = 1.0 / (g * (p0 - r)) if p0 > r else math.inf
        return r + 1.0 / (1.0 / (p0 - r) - g * s), escape
    b = math.sqrt(-d) / g
    phase = math.atan((p0 + a / g) / b)
    escape = (math.pi / 2.0 - phase) / (g * b)
    return b * math.tan(g * b * s + phase) - a / g, escape


def scalar_data(a, g, q, p0):
    return RiccatiData(np.array([[a]]), np.array([[g]]), np.array([[q]]), np.array([[p0]]))


#: (a, g, q, p0, horizon): dP/ds = 2 a P + g P^2 + q. Both outcomes, all discriminant signs.
SCALAR_CASES = [
    (-1.0, 0.5, 1.0, 0.0, 3.0),  # d > 0, p0 < r1: converges to r1
    (-1.0, 0.5, 1.0, 2.0, 3.0),  # d > 0, r1 < p0 < r2: converges to r1
    (-1.0, 0.5, 1.0, 5.0, 0.5),  # d > 0, p0 > r2, horizon before the escape (s* = 0.723)
    (-1.0, 0.5, 1.0, 5.0, 2.0),  # ... horizon after the escape
    (0.5, 1.0, -1.0, 0.2, 4.0),  # unstable a, q < 0: p0 between the roots
    (0.5, 1.0, -1.0, 1.0, 4.0),  # ... p0 above r2: escapes
    (-2.0, 3.0, -0.5, -4.0, 1.7),  # p0 below both roots
    (1.0, 2.0, 0.5, -0.5, 3.0),  # d = 0, p0 = r: stays
    (1.0, 2.0, 0.5, 0.0, 5.0),  # d = 0, p0 > r: escapes at s* = 1
    (1.0, 2.0, 0.5, -2.0, 5.0),  # d = 0, p0 < r: converges
    (0.3, 1.0, 2.0, -3.0, 0.4),  # d < 0, short horizon: exists
    (0.3, 1.0, 2.0, -3.0, 5.0),  # d < 0: escapes
    (0.0, 4.0, 9.0, 0.0, 1.0),  # d < 0, P = 1.5 tan(6 s): escapes at pi/12
    (-0.2, 1e-3, 1e-3, 1.0, 10.0),  # weak quadratic term: exists
]


@pytest.mark.parametrize("method", ["hamiltonian", "ode"])
@pytest.mark.parametrize("case", SCALAR_CASES, ids=lambda c: "_".join(map(str, c)))
def test_scalar_closed_form(case, method):
    """P0 matches the analytic scalar solution; an escape is reported iff the analytic solution
    escapes within the horizon, and the reported escape time brackets the analytic one
    (Hamiltonian: the analytic t* = T - s* lies in [escape_time, escape_time + step])."""
    a, g, q, p0, T = case
    value, escape = scalar_closed_form(a, g, q, p0, T)
    sol = solve_rde(scalar_data(a, g, q, p0), T, method=method)
    assert sol.exists == (escape > T)
    if sol.exists:
        assert sol.escape_time is None
        rtol = 1e-10 if method == "hamiltonian" else 1e-6
        assert sol.P0.shape == (1, 1)
        assert sol.P0[0, 0] == pytest.approx(value, rel=rtol, abs=rtol)
    else:
        assert sol.P0 is None
        t_escape = T - escape
        if method == "hamiltonian":
            assert sol.escape_time <= t_escape <= sol.escape_time + sol.step * (1 + 1e-12)
        else:  # the ODE stops at the blow-up threshold, just before the escape
            assert sol.escape_time == pytest.approx(t_escape, abs=1e-6 * T)


@pytest.mark.parametrize("method", ["hamiltonian", "ode"])
def test_every_solve_says_how_it_ended(method):
    """The outcome is a type, not a count of steps: exists, escapes, too stiff."""
    for a, g, q, p0, T in SCALAR_CASES:
        solution = solve_rde(scalar_data(a, g, q, p0), T, method=method)
        expected = RiccatiOutcome.EXISTS if solution.exists else RiccatiOutcome.ESCAPES
        assert solution.outcome is expected
    # Fast modes with too few steps allowed: no digits left, so no existence is claimed.
    stiff = solve_rde(scalar_data(-400.0, 1.0, 1.0, 1.0), 1.0, min_steps=1, max_steps=1)
    assert stiff.outcome is RiccatiOutcome.TOO_STIFF and not stiff.exists
    with pytest.raises(ValueError, match="contradicts outcome"):
        RiccatiSolution(True, None, None, 1, outcome=RiccatiOutcome.ESCAPES)


def test_scalar_cases_cover_both_outcomes():
    """The scalar table exercises existence and escape for each sign of the discriminant."""
    kinds = set()
    for a, g, q, p0, T in SCALAR_CASES:
        d = a * a - g * q
        kinds.add((int(np.sign(d)), scalar_closed_form(a, g, q, p0, T)[1] > T))
    assert kinds == {(1, True), (1, False), (0, True), (0, False), (-1, True), (-1, False)}


def test_scalar_closed_form_solves_the_ode():
    """Self-check of the reference: the closed form satisfies P' = g P^2 + 2 a P + q."""
    for a, g, q, p0, T in SCALAR_CASES:
        _, escape = scalar_closed_form(a, g, q, p0, T)
        s_end = min(T, 0.9 * escape)
        for s in np.linspace(0.0, s_end, 7):
            h = 1e-5 * max(s_end, 1e-3)
            P = scalar_closed_form(a, g, q, p0, s)[0]
            dP = (
                scalar_closed_form(a, g, q, p0, s + h)[0]
                - scalar_closed_form(a, g, q, p0, s - h)[0]
            ) / (2 * h)
            assert dP == pytest.approx(g * P * P + 2 * a * P + q, rel=1e-5, abs=1e-6)
        assert scalar_closed_form(a, g, q, p0, 0.0)[0] == pytest.approx(p0, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# 2. Hamiltonian vs ODE on random data
# ---------------------------------------------------------------------------------------------


def random_data(rng, n):
    """F random (stable or not), G = B B^T of random scale, Q symmetric indefinite, P_T PSD."""
    F = rng.standard_normal((n, n)) / math.sqrt(n) + rng.uniform(-1.0, 0.3) * np.eye(n)
    B = rng.standard_normal((n, int(rng.integers(1, n + 1))))
    G = math.exp(rng.uniform(math.log(1e-3), math.log(3.0))) * (B @ B.T)
    S = rng.standard_normal((n, n))
    Q = 0.5 * (S + S.T) * rng.uniform(0.1, 2.0)
    L = rng.standard_normal((n, int(rng.integers(1, n + 1))))
    return RiccatiData(F, G, Q, L @ L.T)


RANDOM_SEEDS = list(range(30))


def compare(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 9))
    data = random_data(rng, n)
    T = rng.uniform(0.5, 3.0)
    return data, T, solve_rde(data, T), solve_rde(data, T, method="ode")


@pytest.mark.parametrize("seed", RANDOM_SEEDS)
def test_hamiltonian_matches_ode(seed):
    """Same existence verdict; P0 to 1e-6 relative (symmetric) when it exists; when it escapes
    the ODE's blow-up time lies in the Hamiltonian's escape step."""
    data, T, ham, ode = compare(seed)
    assert ham.exists == ode.exists
    if ham.exists:
        np.testing.assert_allclose(ham.P0, ode.P0, rtol=0, atol=1e-6 * np.abs(ode.P0).max())
        np.testing.assert_array_equal(ham.P0, ham.P0.T)
    else:
        assert ham.escape_time - 1e-9 <= ode.escape_time <= ham.escape_time + ham.step + 1e-6


def test_random_data_has_both_outcomes():
    """The random set of test_hamiltonian_matches_ode contains existing and escaping cases."""
    verdicts = [compare(seed)[2].exists for seed in RANDOM_SEEDS]
    assert sum(verdicts) >= 5
    assert len(verdicts) - sum(verdicts) >= 5


# ---------------------------------------------------------------------------------------------
# 3. residual along the recorded trajectory
# ---------------------------------------------------------------------------------------------


def rhs(data, P):
    return data.F.T @ P + P @ data.F + P @ data.G @ P + data.Q


def central_residual(data, horizon, steps):
    sol = solve_rde(data, horizon, min_steps=steps, record=True)
    assert sol.exists and sol.steps == steps
    traj = sol.trajectory + [sol.P0]
    assert len(traj) == steps + 1
    h = sol.step
    assert h == pytest.approx(horizon / steps)
    worst, size = 0.0, 0.0
    for k in range(1, steps):
        derivative = (traj[k + 1] - traj[k - 1]) / (2 * h)
        expected = rhs(data, traj[k])
        worst = max(worst, float(np.abs(derivative - expected).max()))
        size = max(size, float(np.abs(expected).max()))
    return sol, worst / size


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recorded_trajectory_solves_the_rde(seed):
    """With record=True, P_k at s = k step: (P_{k+1} - P_{k-1}) / (2 step) = RHS(P_k) up to the
    central-difference error, which shrinks 4x when the step halves (second order); the first
    point is P_T, the propagator is e^{H step}, every P_k is symmetric."""
    rng = np.random.default_rng(500 + seed)
    n = 3 + seed
    data = random_data(rng, n)
    data = RiccatiData(data.F, 0.3 * data.G, data.Q, data.P_T)
    horizon = 0.2
    sol, err = central_residual(data, horizon, 2000)
    _, err_fine = central_residual(data, horizon, 4000)
    assert err < 1e-6
    assert 3.0 < err / err_fine < 5.0
    np.testing.assert_array_equal(sol.trajectory[0], data.P_T)
    np.testing.assert_allclose(
        sol.propagator, sla.expm(hamiltonian(data) * sol.step), rtol=1e-12, atol=1e-14
    )
    for P in sol.trajectory:
        np.testing.assert_array_equal(P, P.T)


# ---------------------------------------------------------------------------------------------
# 4. the hidden-escape trap: nominal dissipation data with tiny gamma
# ---------------------------------------------------------------------------------------------


def oscillator(omega, zeta):
    return np.array([[0.0, 1.0], [-(omega**2), -2.0 * zeta * omega]])


def nominal_systems():
    """Small systems (A, B, C) scaled so that their terminal gain over HORIZON is 6."""
    rng = np.random.default_rng(42)
    out = {
        "oscillator": (oscillator(2.0, 0.01), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])),
        "three_oscillators": (
            sla.block_diag(oscillator(1.0, 0.02), oscillator(2.7, 0.01), oscillator(5.3, 0.005)),
            np.ones((6, 1)),
            np.eye(6),
        ),
        "undamped_close_pair": (
            sla.block_diag(oscillator(3.0, 0.0), oscillator(3.05, 0.0), oscillator(8.0, 0.001)),
            np.ones((6, 2)),
            np.ones((2, 6)),
        ),
        "double_integrator": (
            np.array([[0.0, 1.0], [0.0, 0.0]]),
            np.array([[0.0], [1.0]]),
            np.eye(2),
        ),
    }
    for name, n in (("random4", 4), ("random7", 7)):
        A = rng.standard_normal((n, n))
        A -= (np.linalg.eigvals(A).real.max() + 0.2) * np.eye(n)
        out[name] = (A, rng.standard_normal((n, 2)), rng.standard_normal((3, n)))
    scaled = {}
    for name, (A, B, C) in out.items():
        gain = terminal_gain(A, B, C, HORIZON)[0]
        scaled[name] = (A, B * (6.0 / gain), C)
    return scaled


HORIZON = 5.0
SYSTEMS = nominal_systems()


def dissipation_data(A, B, C, gamma):
    """Terminal-gain RDE of x' = A x + B d, e = C x: F = A, G = B B^T / gamma^2, Q = 0,
    P_T = C^T C (R = -gamma^2 I)."""
    return RiccatiData(A, B @ B.T / gamma**2, np.zeros_like(A), C.T @ C)


@pytest.mark.parametrize("min_steps", [1, 4, 16, 64])
@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_tiny_gamma_never_exists(name, min_steps):
    """For gain 6 systems (lightly damped, undamped pairs, multi-state), gamma = 3e-8, 1e-4,
    0.01, 0.1 gain and 0.99 gain all report an escape, whatever the step count."""
    A, B, C = SYSTEMS[name]
    gain = terminal_gain(A, B, C, HORIZON)[0]
    assert gain == pytest.approx(6.0, rel=1e-9)
    for gamma in (3e-8, 1e-4, 0.01, 0.1 * gain, 0.99 * gain):
        sol = solve_rde(dissipation_data(A, B, C, gamma), HORIZON, min_steps=min_steps)
        assert not sol.exists, f"gamma = {gamma:g} claimed feasible; true gain {gain:g}"
        assert sol.P0 is None and 0.0 <= sol.escape_time <= HORIZON


@pytest.mark.parametrize("min_steps", [1, 16])
@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_existence_switches_at_the_true_gain(name, min_steps):
    """gamma = 1.01 gain exists (P0 PSD, and P0 agrees with the ODE path), 0.99 gain escapes
    (also on the ODE path)."""
    A, B, C = SYSTEMS[name]
    gain = terminal_gain(A, B, C, HORIZON)[0]
    above = dissipation_data(A, B, C, 1.01 * gain)
    below = dissipation_data(A, B, C, 0.99 * gain)
    sol = solve_rde(above, HORIZON, min_steps=min_steps)
    assert sol.exists
    assert np.linalg.eigvalsh(sol.P0).min() >= -1e-9 * np.abs(sol.P0).max()
    assert not solve_rde(below, HORIZON, min_steps=min_steps).exists
    if min_steps == 16:
        # near the boundary P0 is sensitive (~1/(1 - gain^2/gamma^2)): a tight ODE tolerance
        ode = solve_rde(above, HORIZON, method="ode", rtol=1e-12)
        assert ode.exists
        np.testing.assert_allclose(sol.P0, ode.P0, rtol=0, atol=1e-6 * np.abs(ode.P0).max())
        assert not solve_rde(below, HORIZON, method="ode").exists


# ---------------------------------------------------------------------------------------------
# 5. monotonicity in gamma
# ---------------------------------------------------------------------------------------------


def random_nominal(rng):
    n = int(rng.integers(2, 7))
    A = rng.standard_normal((n, n)) / math.sqrt(n)
    A -= (np.linalg.eigvals(A).real.max() + rng.uniform(-0.3, 0.8)) * np.eye(n)
    return (
        A,
        rng.standard_normal((n, int(rng.integers(1, 3)))),
        rng.standard_normal((int(rng.integers(1, 4)), n)),
    )


@pytest.mark.parametrize("seed", range(8))
def test_existence_is_monotone_in_gamma(seed):
    """Existence at gamma implies existence at 2 gamma (gamma on a log grid from 1e-6 gain to
    1e3 gain), and the verdict is 'exists' exactly above the true gain (away from +-2%)."""
    rng = np.random.default_rng(700 + seed)
    A, B, C = random_nominal(rng)
    T = rng.uniform(1.0, 6.0)
    gain = terminal_gain(A, B, C, T)[0]
    gammas = gain * np.logspace(-6, 3, 46)
    verdict = {g: solve_rde(dissipation_data(A, B, C, g), T).exists for g in gammas}
    for g in gammas:
        if verdict[g]:
            assert solve_rde(dissipation_data(A, B, C, 2 * g), T).exists
    for g in gammas:
        if abs(g / gain - 1.0) > 0.02:
            assert verdict[g] == (g > gain)
    for factor in (0.98, 1.02):
        assert solve_rde(dissipation_data(A, B, C, factor * gain), T).exists == (factor > 1)


# ---------------------------------------------------------------------------------------------
# escapes hidden by a step spanning whole periods of the solution (the step is capped)
# ---------------------------------------------------------------------------------------------


def test_escape_hidden_by_whole_period_steps():
    """P' = P^2 + 1 from P_T = 1000 escapes at s = pi/2 - atan(1000) ~ 1e-3, long before the
    horizon, so no existence may be claimed (the ODE path gets it right). With the horizon
    16 (2 pi + 5e-5) and the default 16 steps, each step advances the phase by 2 pi + 5e-5."""
    data = scalar_data(0.0, 1.0, 1.0, 1000.0)
    T = 16 * (2 * math.pi + 5e-5)
    assert scalar_closed_form(0.0, 1.0, 1.0, 1000.0, 0.0)[1] < 2e-3
    assert not solve_rde(data, T, method="ode").exists
    assert not solve_rde(data, T).exists


@pytest.mark.parametrize("seed", RANDOM_SEEDS[:10])
def test_multiplier_scale_does_not_change_the_answer(seed):
    """Multipliers s times larger give the data (F, G / s, s Q, s P_T), solved by s P: the same
    verdict, escape step and s P0. With s = 1e13 the unbalanced Hamiltonian's step growth
    carries a factor s; with balance=True the solver balances it (P / sigma) instead of declaring
    it too stiff."""
    data, T, base, _ = compare(seed)
    s = 1e13
    big = RiccatiData(data.F, data.G / s, s * data.Q, s * data.P_T)
    scaled = solve_rde(big, T, balance=True)
    assert scaled.exists == base.exists
    # Without balancing the same data is either answered alike or declared too stiff (an
    # escape at once, never a claim of existence).
    plain = solve_rde(big, T)
    assert plain.exists == base.exists or plain.outcome is RiccatiOutcome.TOO_STIFF
    assert scaled.outcome is not RiccatiOutcome.TOO_STIFF
    if base.exists:
        np.testing.assert_allclose(
            scaled.P0 / s, base.P0, rtol=0, atol=1e-8 * np.abs(base.P0).max()
        )
    else:
        assert scaled.escape_time == pytest.approx(base.escape_time, abs=base.step + 1e-9)


def test_the_ode_paths_jacobian_is_the_right_hand_sides_derivative():
    """The independent ODE check integrates P's upper entries with an exact Jacobian: on random
    data it matches central differences of the right-hand side."""
    rng = np.random.default_rng(3)
    n = 5
    F = rng.normal(size=(n, n))
    B = rng.normal(size=(n, 2))
    G = B @ B.T
    Q = rng.normal(size=(n, n))
    Q = Q + Q.T
    upper = np.triu_indices(n)

    def full(p):
        P = np.zeros((n, n))
        P[upper] = p
        return P + np.triu(P, 1).T

    def rhs(p):
        P = full(p)
        return (F.T @ P + P @ F + P @ G @ P + Q)[upper]

    p = rng.normal(size=upper[0].size)
    exact = _SymmetricJacobian(n)(F + G @ full(p))
    step = 1e-6
    differences = np.column_stack(
        [(rhs(p + step * e) - rhs(p - step * e)) / (2 * step) for e in np.eye(p.size)]
    )
    np.testing.assert_allclose(exact, differences, atol=1e-7)
