"""Soundness of worst_case_gain: sampled members of the uncertainty set never beat the bound.

Every member (a random stable LTI Delta per dynamic block with ||Delta||_inf <= bound, and a
delay tau in [0, max_delay] realized by a 10th-order Pade approximation) is closed around the
nominal system by hand (upper LFT, uncertainty channels first), and its *exact* finite-horizon
terminal gain is computed from a Gramian (no Riccati equation). Also: small-uncertainty limits,
monotonicity, and the worst-case disturbance signals.
"""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import pytest
import scipy.linalg as sla

import lfexplorer as lf
from lfexplorer.engine.examples import actuator_delay_loop, random_uncertain_system
from lfexplorer.engine.gramian import terminal_gain

# One worker for the whole module: its module-scoped analyses (minutes) are computed once,
# not on both test workers.
pytestmark = [pytest.mark.xdist_group("soundness"), pytest.mark.slow]

TOLERANCE = 1e-3  # the default relative tolerance of worst_case_gain's gamma search
SLACK = 1e-9  # relative slack of the soundness comparison (round-off only)
PADE_ORDER = 10
SAMPLES = 240

# --------------------------------------------------------------------------------------------
# Loops
# --------------------------------------------------------------------------------------------


def output_multiplicative_loop(bound: float = 0.3, k: float = 1.5) -> lf.UncertainSystem:
    """Plant p'' + 0.5 p' + p = u + d, sensor y = (1 + Delta) p, control u = -k y, e = p.

    w = Delta v with v = p; u = -k (p + w).
    """
    A = np.array([[0.0, 1.0], [-1.0 - k, -0.5]])
    B = np.array([[0.0, 0.0], [-k, 1.0]])  # inputs [w, d]
    C = np.array([[1.0, 0.0], [1.0, 0.0]])  # outputs [v, e]
    D = np.zeros((2, 2))
    return lf.UncertainSystem(A, B, C, D, blocks=[lf.DynamicUncertainty(bound)])


def control_path_delay_loop(
    b1: float = 0.15,
    b2: float = 0.1,
    max_delay: float = 0.2,
    k0: float = 1.0,
    c: float = 0.3,
    kp: float = 1.0,
    kd: float = 1.0,
) -> lf.UncertainSystem:
    """Plant p'' + c p' + k0 p = u_a + d with PD control on a sensor-uncertain position, a
    delayed control signal and an uncertain actuator (two dynamic blocks, one delay).

    u_c = -kp y - kd p', y = p + w2 (w2 = Delta2 p), u_d = u_c(t - tau) = u_c + w3 (v3 = u_c),
    u_a = u_d + w1 (w1 = Delta1 u_d, v1 = u_d). Feedthrough D_vw is nonzero. e = p.
    """
    A = np.array([[0.0, 1.0], [-k0 - kp, -c - kd]])
    B = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, -kp, 1.0, 1.0]])  # inputs [w1, w2, w3, d]
    C = np.array([[-kp, -kd], [1.0, 0.0], [-kp, -kd], [1.0, 0.0]])  # outputs [v1, v2, v3, e]
    D = np.array(
        [[0.0, -kp, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, -kp, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    )
    return lf.UncertainSystem(
        A,
        B,
        C,
        D,
        blocks=[
            lf.DynamicUncertainty(b1),
            lf.DynamicUncertainty(b2),
            lf.DelayUncertainty(max_delay),
        ],
    )


LOOPS = {
    "actuator_delay": (actuator_delay_loop, 10.0),
    "output_multiplicative": (output_multiplicative_loop, 8.0),
    "control_path_delay": (control_path_delay_loop, 8.0),
}


def scaled(system: lf.UncertainSystem, *, bound=None, max_delay=None) -> lf.UncertainSystem:
    """The same nominal system with every dynamic bound / every max_delay replaced."""
    blocks = []
    for block in system.blocks:
        if isinstance(block, lf.DynamicUncertainty) and bound is not None:
            block = dataclasses.replace(block, bound=bound)
        if isinstance(block, lf.DelayUncertainty) and max_delay is not None:
            block = dataclasses.replace(block, max_delay=max_delay)
        blocks.append(block)
    return lf.UncertainSystem(system.A, system.B, system.C, system.D, blocks=blocks)


# --------------------------------------------------------------------------------------------
# Members of the uncertainty set, and the closed loop
# --------------------------------------------------------------------------------------------

_PADE_POLES = np.roots(control.pade(1.0, PADE_ORDER)[1])  # poles of the unit-delay Pade


def pade_deviation(tau: float):
    """(A, B, C, D) of pade_tau(s) - 1, pade_tau the [10/10] Pade approximation of e^{-s tau}.

    Realized as a cascade of all-pass biquads (s^2 - a s + b)/(s^2 + a s + b) of the unit delay
    (one per conjugate pole pair; the order is even so every pole is complex), time-scaled
    by tau. This avoids the badly conditioned companion form of the 10th-order polynomial.
    """
    if tau <= 0.0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.zeros((1, 1))
    poles = _PADE_POLES[_PADE_POLES.imag > 0]
    assert poles.size == PADE_ORDER // 2
    A = np.zeros((0, 0))
    B = np.zeros((0, 1))
    C = np.zeros((1, 0))
    D = np.ones((1, 1))
    for p in poles:
        a, b = -2.0 * p.real, abs(p) ** 2
        A2 = np.array([[0.0, 1.0], [-b, -a]])
        B2 = np.array([[0.0], [1.0]])
        C2 = np.array([[0.0, -2.0 * a]])
        D2 = np.ones((1, 1))
        # series: first (A, B, C, D), then (A2, B2, C2, D2)
        n = A.shape[0]
        A = np.block([[A, np.zeros((n, 2))], [B2 @ C, A2]])
        B = np.vstack([B, B2 @ D])
        C = np.hstack([D2 @ C, C2])
        D = D2 @ D
    return A / tau, B / tau, C, D - 1.0


def first_order(d0: float, dinf: float, a: float):
    """(A, B, C, D) of (dinf s + a d0)/(s + a): H-inf norm exactly max(|d0|, |dinf|)."""
    return (np.array([[-a]]), np.array([[a]]), np.array([[d0 - dinf]]), np.array([[dinf]]))


def hinf_norm(A, B, C, D) -> float:
    """H-inf norm of a stable SISO system: python-control's Hamiltonian bisection, never below
    the peak over a dense frequency grid."""
    omega = np.logspace(-4, 4, 4000)
    # C (j w I - A)^-1 B + D at every grid frequency in one batched solve
    resolvent = 1j * omega[:, None, None] * np.eye(A.shape[0]) - A
    inputs = np.broadcast_to(B, (omega.size, *B.shape))
    grid = float(np.max(np.abs(C @ np.linalg.solve(resolvent, inputs) + D)))
    return max(float(control.norm(control.ss(A, B, C, D), "inf", tol=1e-10)), grid)


def random_dynamic(rng, bound: float):
    """A random stable LTI Delta with ||Delta||_inf <= bound; a share exactly at the bound."""
    kind = rng.uniform()
    if kind < 0.35:  # first order, inside the ball
        a = 10 ** rng.uniform(-1, 1)
        return first_order(rng.uniform(-bound, bound), rng.uniform(-bound, bound), a), "1st"
    if kind < 0.7:  # first order on the sphere (includes +-bound and all-pass bound (s-a)/(s+a))
        a = 10 ** rng.uniform(-1, 1)
        edge, other = (
            bound * rng.choice([-1.0, 1.0]),
            rng.choice([rng.uniform(-bound, bound), bound, -bound]),
        )
        d0, dinf = (edge, other) if rng.uniform() < 0.5 else (other, edge)
        return first_order(d0, dinf, a), "1st-edge"
    # second order, possibly lightly damped, scaled to exactly the bound
    wn = 10 ** rng.uniform(-1, 1)
    zeta = rng.uniform(0.05, 1.0)
    num = rng.standard_normal(3)
    sys = control.ss(control.tf(num, [1.0, 2 * zeta * wn, wn**2]))
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    scale = bound / hinf_norm(A, B, C, D)
    return (A, B, C * scale, D * scale), "2nd"


def sample_member(rng, system: lf.UncertainSystem):
    """One member: a list of per-block (A, B, C, D) realizations (SISO blocks), and its taus."""
    parts, taus = [], []
    for block in system.blocks:
        assert block.inputs == block.outputs == 1
        if isinstance(block, lf.DynamicUncertainty):
            parts.append(random_dynamic(rng, block.bound)[0])
        else:
            tau = block.max_delay if rng.uniform() < 0.2 else rng.uniform(0.0, block.max_delay)
            taus.append(tau)
            parts.append(pade_deviation(tau))
    return parts, taus


def block_diagonal(parts):
    """Stack per-block (A, B, C, D) block-diagonally (inputs v, outputs w)."""
    A = sla.block_diag(*[p[0] for p in parts]) if parts else np.zeros((0, 0))
    nx = [p[0].shape[0] for p in parts]
    B = np.zeros((sum(nx), sum(p[1].shape[1] for p in parts)))
    C = np.zeros((sum(p[2].shape[0] for p in parts), sum(nx)))
    D = sla.block_diag(*[p[3] for p in parts])
    x0 = i0 = o0 = 0
    for (_, Bk, Ck, _), n in zip(parts, nx, strict=True):
        B[x0 : x0 + n, i0 : i0 + Bk.shape[1]] = Bk
        C[o0 : o0 + Ck.shape[0], x0 : x0 + n] = Ck
        x0, i0, o0 = x0 + n, i0 + Bk.shape[1], o0 + Ck.shape[0]
    return A, B, C, D


def close_loop(system: lf.UncertainSystem, parts):
    """Upper LFT w = Delta v: (A_cl, B_d,cl, C_e,cl) from d to e, states [x; x_Delta]."""
    AD, BD, CD, DD = block_diagonal(parts)
    Bw, Bd, Cv, Ce = system.B_w, system.B_d, system.C_v, system.C_e
    Dvw, Dvd = system.D_vw, system.D_vd
    assert not np.any(system.D_ew) and not np.any(system.D_ed)
    F = np.eye(system.n_w) - DD @ Dvw
    assert np.linalg.cond(F) < 1e8, "ill-posed loop"
    L = np.linalg.inv(F)
    Wx, WD, Wd = L @ DD @ Cv, L @ CD, L @ DD @ Dvd  # w = Wx x + WD xD + Wd d
    Vx, VD, Vd = Cv + Dvw @ Wx, Dvw @ WD, Dvd + Dvw @ Wd  # v = Vx x + VD xD + Vd d
    A = np.block([[system.A + Bw @ Wx, Bw @ WD], [BD @ Vx, AD + BD @ VD]])
    B = np.vstack([Bd + Bw @ Wd, BD @ Vd])
    C = np.hstack([Ce, np.zeros((Ce.shape[0], AD.shape[0]))])
    return A, B, C


def simulate_foh(A, B, C, t, u):
    """Exact response at the grid times of x' = A x + B u, x(0) = 0, u linear between samples."""
    n, m = B.shape
    x = np.zeros(n)
    out = [C @ x]
    for k in range(t.size - 1):
        h = float(t[k + 1] - t[k])
        if h > 0:
            block = np.zeros((n + 2 * m, n + 2 * m))
            block[:n, :n] = A * h
            block[:n, n : n + m] = B * h
            block[n : n + m, n + m :] = np.eye(m)
            E = sla.expm(block)
            x = (
                E[:n, :n] @ x
                + (E[:n, n : n + m] - E[:n, n + m :]) @ u[k]
                + E[:n, n + m :] @ u[k + 1]
            )
        out.append(C @ x)
    return np.array(out)


def foh_energy(t, u) -> float:
    """Exact integral of |u|^2 for u linear between samples."""
    h = np.diff(t)
    a, b = u[:-1], u[1:]
    return float(np.sum(h * np.sum(a * a + a * b + b * b, axis=1)) / 3.0)


# --------------------------------------------------------------------------------------------
# Module-level analysis results
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def soundness_runs():
    """Per loop: the system, horizon, analysis result and 240 sampled members' exact gains."""
    runs = {}
    for seed, (name, (factory, horizon)) in enumerate(LOOPS.items()):
        system = factory()
        result = lf.worst_case_gain(system, horizon=horizon, measure="terminal")
        rng = np.random.default_rng(1000 + seed)
        gains, stable, worst = [], [], None
        for _ in range(SAMPLES):
            parts, taus = sample_member(rng, system)
            A, B, C = close_loop(system, parts)
            gain = terminal_gain(A, B, C, horizon)[0]
            gains.append(gain)
            stable.append(bool(np.linalg.eigvals(A).real.max() < 0))
            if worst is None or gain > worst[0]:
                worst = (gain, parts, taus)
        runs[name] = dict(
            system=system,
            horizon=horizon,
            result=result,
            gains=np.array(gains),
            stable=np.array(stable),
            worst=worst,
        )
    return runs


def _small_variants(system, *, tiny_delays: bool = True):
    """The variants of ``system`` with tiny or zero uncertainty. A delay margin of 1e-3 s makes
    the analysis stiff (about 30 s each, measured; 1e-2 s is too large to equal the nominal
    gain within the tolerance): ``tiny_delays=False`` leaves those variants out."""
    has_dyn = any(isinstance(b, lf.DynamicUncertainty) for b in system.blocks)
    has_delay = any(isinstance(b, lf.DelayUncertainty) for b in system.blocks)
    variants = {}
    if tiny_delays or not has_delay:
        variants["both small"] = dict(bound=1e-4, max_delay=1e-3)
    if has_dyn and has_delay:
        variants["bound small, no delay"] = dict(bound=1e-4, max_delay=0.0)
        if tiny_delays:
            variants["delay small, no bound"] = dict(bound=0.0, max_delay=1e-3)
    variants["zero"] = dict(bound=0.0, max_delay=0.0)
    return variants


SMALL_SYSTEMS = dict(LOOPS) | {
    f"random n={n} seed={seed}": ((lambda n=n, seed=seed: random_uncertain_system(n, seed)), 5.0)
    for n, seed in [(4, 11), (6, 12), (8, 13)]
}
#: The systems whose tiny-delay variants are analysed too (one loop, one random system).
TINY_DELAYS = ("actuator_delay", "random n=4 seed=11")


def _small_cases():
    cases = []
    for name, (factory, _) in SMALL_SYSTEMS.items():
        for variant in _small_variants(factory(), tiny_delays=name in TINY_DELAYS):
            cases.append(pytest.param(name, variant, id=f"{name}/{variant}"))
    return cases


SMALL_CASES = _small_cases()


@pytest.fixture(scope="module")
def small_runs():
    """{(system label, variant): (system, horizon, result)} for tiny and zero uncertainty."""
    runs = {}
    for name, (factory, horizon) in SMALL_SYSTEMS.items():
        base = factory()
        for variant, sizes in _small_variants(base, tiny_delays=name in TINY_DELAYS).items():
            system = scaled(base, **sizes)
            runs[name, variant] = (
                system,
                horizon,
                lf.worst_case_gain(system, horizon=horizon, disturbance=False),
            )
    return runs


MONOTONE = {
    "bound": ([0.05, 0.1, 0.2, 0.3], lambda v: (actuator_delay_loop(bound=v), 10.0)),
    "max_delay": ([0.05, 0.15, 0.3, 0.45], lambda v: (actuator_delay_loop(max_delay=v), 10.0)),
    "max_delay small, no bound": (
        [0.003, 0.01, 0.03, 0.1],
        lambda v: (actuator_delay_loop(bound=0.0, max_delay=v), 10.0),
    ),
    "horizon": ([2.0, 5.0, 10.0, 15.0], lambda v: (actuator_delay_loop(), v)),
}
MONOTONE_CASES = list(MONOTONE)


@pytest.fixture(scope="module")
def monotone_runs():
    """For each swept parameter: the list of (value, result) on actuator_delay_loop."""
    runs = {}
    for parameter, (values, make) in MONOTONE.items():
        runs[parameter] = []
        for value in values:
            system, horizon = make(value)
            runs[parameter].append(
                (value, lf.worst_case_gain(system, horizon=horizon, disturbance=False))
            )
    return runs


@pytest.fixture(scope="module")
def nominal_disturbance_run():
    """actuator_delay_loop with every block removed, analysed with its worst disturbance."""
    system = actuator_delay_loop().nominal()
    return system, lf.worst_case_gain(system, horizon=10.0)


# --------------------------------------------------------------------------------------------
# Sanity of the test machinery
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("tau", [0.01, 0.05, 0.3, 0.5])
def test_pade_reproduces_delay(tau):
    """The biquad-cascade Pade model equals control.pade's transfer function, is all-pass, and
    matches e^{-j w tau} to 1e-7 for w tau <= 6 (w up to 12 rad/s at tau = 0.5, above every
    loop's bandwidth) and to 1e-3 for w tau <= 10."""
    A, B, C, D = pade_deviation(tau)
    model = control.ss(A, B, C, D + 1.0)
    num, den = control.pade(tau, PADE_ORDER)
    reference = control.tf(num, den)
    for limit, accuracy in [(6.0, 1e-7), (10.0, 1e-3)]:
        omega = np.logspace(-3, math.log10(limit / tau), 400)
        response = np.ravel(model(1j * omega))
        assert np.max(np.abs(response - np.exp(-1j * omega * tau))) < accuracy
        assert np.max(np.abs(response - np.ravel(reference(1j * omega)))) < 1e-8
    omega = np.logspace(-3, 4, 400) / tau
    assert np.allclose(np.abs(np.ravel(model(1j * omega))), 1.0, atol=1e-10)
    assert np.linalg.eigvals(A).real.max() < 0


def test_sampled_deltas_lie_in_the_ball():
    """200 sampled dynamic Deltas (bound 0.2) are stable, have H-inf norm <= 0.2 (checked on a
    dense grid), and many sit at the bound, so the samples probe the boundary of the set."""
    rng = np.random.default_rng(5)
    peaks = []
    for _ in range(200):
        (A, B, C, D), _ = random_dynamic(rng, 0.2)
        assert A.size == 0 or np.linalg.eigvals(A).real.max() < 0
        omega = np.concatenate([[0.0], np.logspace(-4, 4, 3000)])
        peaks.append(np.max(np.abs(np.ravel(control.ss(A, B, C, D)(1j * omega)))))
    peaks = np.array(peaks)
    assert peaks.max() <= 0.2 * (1 + 1e-7)
    assert np.mean(peaks > 0.2 * (1 - 1e-3)) > 0.4


def test_closed_loop_matches_python_control_lft():
    """The hand-assembled upper LFT (uncertainty channels first) has the same frequency response
    as python-control's lower LFT of the channel-permuted plant, on a random member of the
    three-block loop (nonzero D_vw)."""
    system = control_path_delay_loop()
    rng = np.random.default_rng(3)
    parts, _ = sample_member(rng, system)
    A, B, C = close_loop(system, parts)
    mine = control.ss(A, B, C, np.zeros((C.shape[0], B.shape[1])))
    nw, nv = system.n_w, system.n_v
    G = control.ss(
        system.A,
        np.hstack([system.B_d, system.B_w]),
        np.vstack([system.C_e, system.C_v]),
        np.block([[system.D_ed, system.D_ew], [system.D_vd, system.D_vw]]),
    )
    Delta = control.ss(*block_diagonal(parts))
    theirs = G.lft(Delta, nu=nw, ny=nv)
    omega = np.logspace(-2, 2, 50)
    assert np.allclose(
        np.ravel(mine(1j * omega)), np.ravel(theirs(1j * omega)), rtol=1e-8, atol=1e-10
    )


# --------------------------------------------------------------------------------------------
# 1. Soundness
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(LOOPS))
def test_bounded(soundness_runs, name):
    """The three soundness loops are proved robust (status BOUNDED, finite gamma)."""
    result = soundness_runs[name]["result"]
    assert result.status == lf.Status.BOUNDED, result.message
    assert math.isfinite(result.gamma)


@pytest.mark.parametrize("name", list(LOOPS))
def test_sampled_members_never_exceed_bound(soundness_runs, name):
    """240 sampled members per loop (random Deltas in the ball, many at the bound; taus in
    [0, max_delay], 20 % at max_delay): every exact terminal gain is finite and <= gamma
    (1e-9 relative slack), every member is stable, and the largest sampled gain exceeds the
    nominal gain and covers more than half of the gap from nominal to the bound, so the samples
    are not trivial (and the bound is not grossly loose)."""
    run = soundness_runs[name]
    result, gains = run["result"], run["gains"]
    assert result.status == lf.Status.BOUNDED, result.message
    assert np.all(np.isfinite(gains))
    assert run["stable"].all(), f"{np.sum(~run['stable'])} unstable members"
    worst = float(gains.max())
    assert worst <= result.gamma * (1 + SLACK), (
        f"{name}: a member has gain {worst:.6g} > bound {result.gamma:.6g}"
    )
    gap = (worst - result.nominal_gamma) / (result.gamma - result.nominal_gamma)
    assert worst > result.nominal_gamma * (1 + 1e-3) and gap > 0.5, (
        f"{name}: largest sampled gain {worst:.6g}, nominal {result.nominal_gamma:.6g}, "
        f"bound {result.gamma:.6g}"
    )


@pytest.mark.parametrize("name", list(LOOPS))
def test_zero_delta_member_is_nominal(soundness_runs, name):
    """The member Delta = 0, tau = 0 closed by hand has exactly the reported nominal gain."""
    run = soundness_runs[name]
    system = run["system"]
    parts = [
        (
            np.zeros((0, 0)),
            np.zeros((0, b.inputs)),
            np.zeros((b.outputs, 0)),
            np.zeros((b.outputs, b.inputs)),
        )
        for b in system.blocks
    ]
    A, B, C = close_loop(system, parts)
    gain = terminal_gain(A, B, C, run["horizon"])[0]
    assert gain == pytest.approx(run["result"].nominal_gamma, rel=1e-12)
    assert gain == pytest.approx(lf.nominal_gain(system, run["horizon"]), rel=1e-12)


# --------------------------------------------------------------------------------------------
# 2. Small uncertainty
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,variant", SMALL_CASES)
def test_small_uncertainty_equals_nominal(small_runs, name, variant):
    """bound 1e-4 and/or max_delay 1e-3 (both, and each alone with the other block set to 0), and
    exactly zero uncertainty (blocks dropped): on the three loops and three random systems
    (4, 6, 8 states; the stiff tiny delays on TINY_DELAYS only) the analysis is BOUNDED and
    equals nominal_gain within twice the search tolerance (relative 2e-3)."""
    system, horizon, result = small_runs[name, variant]
    nominal = lf.nominal_gain(system, horizon)
    assert result.nominal_gamma == pytest.approx(nominal, rel=1e-12)
    assert result.status == lf.Status.BOUNDED, result.message
    assert result.gamma == pytest.approx(nominal, rel=2 * TOLERANCE)


@pytest.mark.parametrize("name", list(SMALL_SYSTEMS))
def test_zero_uncertainty_drops_blocks(small_runs, name):
    """With bound 0 and max_delay 0 the analysed system has no blocks: its extended system has
    exactly the nominal states (no IQC filters) and no multipliers."""
    system, _, result = small_runs[name, "zero"]
    assert result.states == system.states
    assert result.multipliers == {}


# --------------------------------------------------------------------------------------------
# 3. Monotonicity
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("parameter", MONOTONE_CASES)
def test_bound_is_monotone(monotone_runs, parameter):
    """On actuator_delay_loop, the bound does not decrease as the dynamic bound, the max delay
    (0.05 to 0.45, and 0.003 to 0.1 with no dynamic block), or the horizon grows (4 values
    each). The bound is computed to a relative 1e-3, so a
    relative decrease of up to 2e-3 (twice the search tolerance) is allowed."""
    runs = monotone_runs[parameter]
    for value, result in runs:
        assert result.status == lf.Status.BOUNDED, f"{parameter}={value}: {result.message}"
    for (v0, r0), (v1, r1) in zip(runs, runs[1:], strict=False):
        assert r1.gamma >= r0.gamma * (1 - 2 * TOLERANCE), (
            f"{parameter}: gamma({v1}) = {r1.gamma:.6g} < gamma({v0}) = {r0.gamma:.6g}"
        )
    # the sweep is informative: the bound grows noticeably over the range
    assert runs[-1][1].gamma > runs[0][1].gamma * 1.01


# --------------------------------------------------------------------------------------------
# 4. Worst-case disturbances
# --------------------------------------------------------------------------------------------


def test_nominal_worst_disturbance_attains_gain(nominal_disturbance_run):
    """Nominal actuator_delay_loop (no blocks): the returned disturbance has unit energy and,
    simulated exactly (first-order hold), gives ||e(T)|| equal to the nominal gain within 1e-3
    relative; per unit exact energy of the held signal it never exceeds the gain."""
    system, result = nominal_disturbance_run
    signal = result.worst_case_disturbance
    assert signal is not None
    t, d = signal.t, signal.d
    assert t[0] == 0.0 and t[-1] == pytest.approx(10.0) and np.all(np.diff(t) > 0)
    assert signal.energy() == pytest.approx(1.0, rel=1e-9)
    assert foh_energy(t, d) == pytest.approx(1.0, rel=1e-3)
    e = simulate_foh(system.A, system.B_d, system.C_e, t, d)
    terminal = float(np.linalg.norm(e[-1]))
    assert terminal == pytest.approx(result.nominal_gamma, rel=1e-3)
    assert terminal / math.sqrt(foh_energy(t, d)) <= result.nominal_gamma * (1 + 1e-9)
    assert result.gamma == pytest.approx(result.nominal_gamma, rel=2 * TOLERANCE)


def test_robust_worst_disturbance_is_consistent(soundness_runs):
    """actuator_delay_loop: the worst-case disturbance has unit energy; applied to the nominal
    closed loop (Delta = 0, tau = 0) it gives ||e(T)|| <= nominal gain, and applied to the
    worst sampled member it gives ||e(T)|| <= the bound (per unit exact energy), yet more than
    the nominal gain (the signal is a genuinely bad one for the uncertain loop)."""
    run = soundness_runs["actuator_delay"]
    system, result, horizon = run["system"], run["result"], run["horizon"]
    signal = result.worst_case_disturbance
    assert signal is not None
    t, d = signal.t, signal.d
    assert t[0] >= 0.0 and t[-1] <= horizon * (1 + 1e-12) and np.all(np.diff(t) >= 0)
    assert signal.energy() == pytest.approx(1.0, rel=1e-9)
    energy = foh_energy(t, d)
    assert energy == pytest.approx(1.0, rel=1e-2)
    e_nominal = simulate_foh(system.A, system.B_d, system.C_e, t, d)
    assert np.linalg.norm(e_nominal[-1]) / math.sqrt(energy) <= result.nominal_gamma * (1 + 1e-9)
    _, parts, _ = run["worst"]
    A, B, C = close_loop(system, parts)
    e_member = simulate_foh(A, B, C, t, d)
    on_member = np.linalg.norm(e_member[-1]) / math.sqrt(energy)
    assert result.nominal_gamma < on_member <= result.gamma * (1 + 1e-9)


# --------------------------------------------------------------------------------------------
# 5. bound >= nominal, everywhere
# --------------------------------------------------------------------------------------------


def test_bound_at_least_nominal_everywhere(
    soundness_runs, small_runs, monotone_runs, nominal_disturbance_run
):
    """Every result computed in this file has gamma >= nominal_gamma, and nominal_gamma is the
    exact nominal gain of its system."""
    results = [(run["system"], run["horizon"], run["result"]) for run in soundness_runs.values()]
    results += list(small_runs.values())
    for parameter, (_, make) in MONOTONE.items():
        for value, result in monotone_runs[parameter]:
            results.append((*make(value), result))
    results.append((nominal_disturbance_run[0], 10.0, nominal_disturbance_run[1]))
    assert len(results) == 3 + len(SMALL_CASES) + 16 + 1
    for system, horizon, result in results:
        assert result.gamma >= result.nominal_gamma, result.message  # inf when not bounded
        assert result.nominal_gamma == pytest.approx(lf.nominal_gain(system, horizon), rel=1e-12)
