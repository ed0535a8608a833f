"""Every IQC that lfexplorer ships is valid (the library of lfexplorer.engine.iqc).

Three layers of proof:

1. the delay covers phi really cover ``max_tau |e^{-jw tau} - 1|`` (and a slightly smaller
   first-order gain does not, so the check can fail);
2. the frequency-domain inequality ``[I; Delta]^* Pi(jw) [I; Delta] >= 0`` on dense grids of
   frequencies and sampled uncertainties, and ``Pi`` equals the documented multiplier;
3. the *hard* time-domain inequality ``int_0^T' z^T M z dt >= 0`` for every prefix T' of
   simulated random signals through sampled uncertainties, with negative controls that show
   each check detects a broken IQC (too large an uncertainty, too long a delay, a too small
   cover, a frequency-domain-only ("soft") multiplier).

Simulations use piecewise-linear signals (the interpolants of their samples): python-control's
forced_response is exact for those (first-order hold), and ``int z^T M z`` over each sample
interval is computed exactly too (Van Loan integral on the state augmented with the input and its
slope), so the time-domain checks carry only round-off and use a tolerance of 1e-9.
"""

import math

import control
import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import minimize_scalar

import lfexplorer as lf
from lfexplorer.engine.iqc import FIRST_ORDER_COVER_GAIN, IQC, block_iqc, combine, delay_cover
from lfexplorer.engine.statespace import Realization, append, static

# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def random_psd(rng, m, *, rank=None, jitter=1e-3):
    """A random PSD (m, m) matrix ``L L^T + jitter I`` (rank-deficient part when rank < m)."""
    r = m if rank is None else rank
    L = rng.standard_normal((m, r))
    return L @ L.T + jitter * np.eye(m)


def random_parameters(rng, iqc, *, jitter=1e-3):
    """One PSD matrix per parameter of ``iqc``, random rank, random overall scale."""
    out = []
    for m in iqc.sizes:
        rank = int(rng.integers(1, m + 1))
        out.append(math.exp(rng.uniform(-1.0, 1.0)) * random_psd(rng, m, rank=rank, jitter=jitter))
    return out


def pi_of(iqc, M, omega):
    """``Pi(w) = Psi(jw)^* M Psi(jw)``, shape (len(omega), nv + nw, nv + nw)."""
    psi = iqc.filter.frequency_response(omega)
    return np.einsum("fzi,zy,fyj->fij", psi.conj(), M, psi)


def basis_response(order, pole, omega):
    """Independent evaluation of ``D(jw) = [1, 1/(jw-p), ..., 1/(jw-p)^order]``, (F, order+1)."""
    s = 1j * np.asarray(omega)
    return np.stack([(s - pole) ** (-k) for k in range(order + 1)], axis=1)


def cover_formula(kind, max_delay, omega):
    """The documented covers, evaluated from their transfer-function formulas."""
    x = 1j * np.asarray(omega) * max_delay
    if kind == "first":
        return FIRST_ORDER_COVER_GAIN * x / (x + 1.0)
    b = math.sqrt(50.0)
    a = math.sqrt(2.0 * b + 6.5)
    return 2.0 * x * (x + math.sqrt(12.5)) / (x**2 + a * x + b)


def simulate(realization, t, u, *, states=False):
    """Zero-state response of a Realization to samples u (N, m) on the grid t; returns (N, p)
    (and the states (N, n) with ``states=True``)."""
    if realization.states == 0:
        y, x = u @ realization.D.T, np.zeros((t.size, 0))
    else:
        sys = control.ss(realization.A, realization.B, realization.C, realization.D)
        r = control.forced_response(sys, t, u.T, squeeze=False, return_x=True)
        y = np.asarray(r.outputs).reshape(realization.outputs, t.size).T
        x = np.asarray(r.states).reshape(realization.states, t.size).T
    return (y, x) if states else y


def cascade(first, second):
    """``u -> first -> second``, written out here (independent of the package's own algebra)."""
    n1, n2 = first.states, second.states
    A = np.block([[first.A, np.zeros((n1, n2))], [second.B @ first.C, second.A]])
    B = np.vstack([first.B, second.B @ first.D])
    C = np.hstack([second.D @ first.C, second.C])
    return Realization(A, B, C, second.D @ first.D)


def exact_prefix_integrals(realization, t, u, weights):
    """Exact ``int_0^{t_k} y^T W y dt`` for each W, y = realization(u), u piecewise linear.

    On each interval ``xi = [x; u; u']`` obeys ``xi' = F xi`` (u' constant) and ``y = H xi``, so
    the interval's integral is ``xi_k^T (int_0^dt e^{F^T r} H^T W H e^{F r} dr) xi_k`` (Van
    Loan). States come from python-control's (exact, first-order-hold) forced_response.
    """
    dt = t[1] - t[0]
    assert np.allclose(np.diff(t), dt, rtol=1e-9, atol=0)
    _, x = simulate(realization, t, u, states=True)
    n, m = realization.states, realization.inputs
    k = n + 2 * m
    F = np.zeros((k, k))
    F[:n, :n], F[:n, n : n + m] = realization.A, realization.B
    F[n : n + m, n + m :] = np.eye(m)
    H = np.hstack([realization.C, realization.D, np.zeros((realization.outputs, m))])
    xi = np.hstack([x[:-1], u[:-1], np.diff(u, axis=0) / dt])
    out = []
    for W in weights:
        vl = sla.expm(np.block([[-F.T, H.T @ W @ H], [np.zeros((k, k)), F]]) * dt)
        gram = vl[k:, k:].T @ vl[:k, k:]
        gram = 0.5 * (gram + gram.T)
        pieces = np.einsum("ti,ij,tj->t", xi, gram, xi)
        out.append(np.concatenate([[0.0], np.cumsum(pieces)]))
    return out


def prefix_margin(realization, t, u, M):
    """Worst relative value over all prefixes [0, T'] of ``int z^T M z / (||M|| int |z|^2)``,
    z = realization(u) from zero state (T' running over the grid); scale-free in M and z.

    Prefixes whose ``int |z|^2`` is below 1e-9 of the total (the first samples of a signal that
    starts at zero) are skipped: there both integrals are round-off.
    """
    Q, E = exact_prefix_integrals(realization, t, u, [M, np.eye(M.shape[0])])
    keep = E > 1e-9 * E[-1]
    return float((Q[keep] / E[keep]).min()) / float(np.linalg.norm(M, 2))


def random_signal(rng, t, channels, freq_scale, *, burst=None):
    """Random smooth sum of sinusoids plus steps (per channel), zero at t = 0.

    ``freq_scale`` sets the band (frequencies in [0.1, 10] * freq_scale). Half of the signals
    are switched off abruptly at a random time (what a hard IQC must survive). ``burst``
    (frequency) adds a sinusoid at that frequency switched on and off at random times.
    The signal is represented by its samples, i.e. it is the piecewise-linear interpolant.
    """
    T = t[-1]
    v = np.zeros((t.size, channels))
    for ch in range(channels):
        k = int(rng.integers(2, 6))
        freqs = freq_scale * np.exp(rng.uniform(math.log(0.1), math.log(10.0), k))
        amps = rng.standard_normal(k)
        phases = rng.uniform(0.0, 2.0 * np.pi, k)
        v[:, ch] = np.sin(np.outer(t, freqs) + phases) @ amps
        for _ in range(int(rng.integers(0, 4))):
            v[:, ch] += rng.standard_normal() * (t >= rng.uniform(0.0, T))
        if burst is not None:
            on, off = np.sort(rng.uniform(0.0, T, 2))
            v[:, ch] += 3.0 * np.sin(burst * t) * ((t >= on) & (t <= off))
    if rng.uniform() < 0.5:
        v[t > rng.uniform(0.4 * T, 0.95 * T)] = 0.0
    v[0] = 0.0
    return v


def delayed_deviation(v, steps):
    """``w(t) = v(t - tau) - v(t)`` with tau = steps * dt and v = 0 before 0 (exact on the grid)."""
    shifted = np.zeros_like(v)
    if steps < v.shape[0]:
        shifted[steps:] = v[: v.shape[0] - steps]
    return shifted - v


# ---------------------------------------------------------------------------------------------
# the blocks under test
# ---------------------------------------------------------------------------------------------

#: (bound, inputs, outputs, basis_order, basis_pole)
DYNAMIC_CASES = [
    (0.3, 1, 1, 0, -1.0),
    (0.3, 1, 1, 1, -1.0),
    (0.3, 1, 1, 2, -2.5),
    (1.7, 2, 1, 0, -1.0),
    (1.7, 2, 1, 1, -0.5),
    (1.7, 2, 1, 2, -1.0),
    (0.8, 1, 2, 0, -1.0),
    (0.8, 1, 2, 1, -3.0),
    (0.8, 1, 2, 2, -0.7),
]


def dynamic_block(case):
    bound, nv, nw, order, pole = case
    return lf.DynamicUncertainty(bound, nv, nw, basis_order=order, basis_pole=pole)


def _delay_cases(max_delays):
    cases = []
    i = 0
    for cover in ("first", "second"):
        for order in (0, 1):
            for channels in (1, 2):
                for nonexpansive in (True, False):
                    pole = None if i % 3 else -2.0
                    cases.append(
                        (
                            max_delays[i % len(max_delays)],
                            channels,
                            cover,
                            order,
                            pole,
                            nonexpansive,
                        )
                    )
                    i += 1
    return cases


#: (max_delay, channels, cover, basis_order, basis_pole, nonexpansive)
DELAY_CASES_FREQ = _delay_cases([0.05, 0.5, 3.0])
DELAY_CASES_TIME = _delay_cases([0.1, 0.6, 2.0])


def delay_block(case):
    max_delay, channels, cover, order, pole, nonexpansive = case
    return lf.DelayUncertainty(
        max_delay,
        channels,
        cover=cover,
        basis_order=order,
        basis_pole=pole,
        nonexpansive=nonexpansive,
    )


def case_id(case):
    return "-".join(str(c) for c in case)


# ---------------------------------------------------------------------------------------------
# 1. delay covers
# ---------------------------------------------------------------------------------------------


def cover_deficit(phi, max_delay, *, points=4000, taus=1001):
    """``min_w |phi(jw)| / max_tau |e^{-jw tau} - 1| - 1`` on dense grids (w, tau).

    Frequencies: logspace over [1e-3.5, 1e3.5] / max_delay; delays: linspace(0, max_delay)
    including max_delay. Also compared against the exact maximum 2 sin(min(w tau_max, pi) / 2).
    """
    omega = np.logspace(-3.5, 3.5, points) / max_delay
    tau = np.linspace(0.0, max_delay, taus)
    mag = np.abs(phi.frequency_response(omega)[:, 0, 0])
    grid_max = np.abs(np.exp(-1j * np.outer(omega, tau)) - 1.0).max(axis=1)
    exact_max = 2.0 * np.sin(np.minimum(omega * max_delay, np.pi) / 2.0)
    assert np.all(grid_max <= exact_max * (1 + 1e-12) + 1e-15)
    return float(min((mag / grid_max).min(), (mag / exact_max).min()) - 1.0)


@pytest.mark.parametrize("max_delay", [0.05, 0.5, 3.0])
@pytest.mark.parametrize("kind", ["first", "second"])
def test_delay_cover_dominates_delay_deviation(kind, max_delay):
    """|phi(jw)| >= |e^{-jw tau} - 1| for all w on a dense grid and all tau in [0, tau_max]."""
    assert cover_deficit(delay_cover(max_delay, kind), max_delay) >= -1e-9


@pytest.mark.parametrize("max_delay", [0.05, 0.5, 3.0])
@pytest.mark.parametrize("kind", ["first", "second"])
def test_delay_cover_is_stable_and_matches_its_formula(kind, max_delay):
    """phi is stable, minimum phase up to its zero at s = 0 (what makes the IQC hard) and equals
    the documented transfer function."""
    phi = delay_cover(max_delay, kind)
    assert np.all(np.linalg.eigvals(phi.A).real < 0)
    omega = np.logspace(-3, 3, 200) / max_delay
    np.testing.assert_allclose(
        phi.frequency_response(omega)[:, 0, 0], cover_formula(kind, max_delay, omega), rtol=1e-12
    )
    zeros = control.zeros(control.ss(phi.A, phi.B, phi.C, phi.D))
    assert np.all(zeros.real <= 1e-9 / max_delay)
    assert np.sum(np.abs(zeros) < 1e-9 / max_delay) == 1


def test_first_order_cover_gain_2_1_is_not_enough():
    """The cover check can fail: k = 2.1 violates the inequality near w tau ~ 3; 2.1030 does not,
    and the smallest covering gain lies in between."""
    for max_delay in (0.05, 0.5, 3.0):
        tau = max_delay
        small = Realization([[-1.0 / tau]], [[1.0]], [[-2.1 / tau]], [[2.1]])
        assert cover_deficit(small, max_delay) < -1e-4
    x = np.linspace(1e-4, np.pi, 400001)
    k_min = float(np.max(2.0 * np.sin(x / 2.0) * np.sqrt(1.0 + x**2) / x))
    assert 2.1 < k_min <= FIRST_ORDER_COVER_GAIN
    assert FIRST_ORDER_COVER_GAIN - k_min < 1e-3


# ---------------------------------------------------------------------------------------------
# 2. structure and frequency-domain inequality
# ---------------------------------------------------------------------------------------------

ALL_BLOCKS = [dynamic_block(c) for c in DYNAMIC_CASES] + [delay_block(c) for c in DELAY_CASES_FREQ]


@pytest.mark.parametrize("block", ALL_BLOCKS, ids=[b.describe() for b in ALL_BLOCKS])
def test_iqc_structure(block):
    """Filter is stable with input [v; w]; M is symmetric, linear in the parameters, zero for
    zero parameters and nonzero otherwise; parameter tensors have shape (m, m, nz, nz)."""
    iqc = block_iqc(block)
    assert iqc.filter.inputs == block.inputs + block.outputs
    if iqc.filter.states:
        assert np.all(np.linalg.eigvals(iqc.filter.A).real < 0)
    rng = np.random.default_rng(11)
    X1, X2 = random_parameters(rng, iqc), random_parameters(rng, iqc)
    M1, M2 = iqc.multiplier(X1), iqc.multiplier(X2)
    np.testing.assert_array_equal(M1, M1.T)
    combo = iqc.multiplier([0.3 * a + 1.7 * b for a, b in zip(X1, X2, strict=True)])
    np.testing.assert_allclose(combo, 0.3 * M1 + 1.7 * M2, atol=1e-12)
    assert not np.allclose(M1, 0)
    np.testing.assert_array_equal(iqc.multiplier([0 * X for X in X1]), 0)
    for E in iqc.parameters:
        assert E.shape[0] == E.shape[1] and E.shape[2:] == (iqc.filter.outputs,) * 2


@pytest.mark.parametrize("case", DYNAMIC_CASES, ids=case_id)
def test_dynamic_iqc_matches_documented_multiplier(case):
    """Pi(w) = diag(b^2 D^*XD ⊗ I_nv, -D^*XD ⊗ I_nw) with D = [1, 1/(s-p), ...]."""
    block = dynamic_block(case)
    bound, nv, nw, order, pole = case
    iqc = block_iqc(block)
    rng = np.random.default_rng(1)
    Xs = random_parameters(rng, iqc)
    omega = np.concatenate([[0.0], np.logspace(-2, 2, 50)])
    d = basis_response(order, pole, omega)
    scalar = np.einsum("fa,ab,fb->f", d.conj(), Xs[0], d)
    expected = np.zeros((omega.size, nv + nw, nv + nw), dtype=complex)
    expected[:, :nv, :nv] = bound**2 * scalar[:, None, None] * np.eye(nv)
    expected[:, nv:, nv:] = -scalar[:, None, None] * np.eye(nw)
    np.testing.assert_allclose(
        pi_of(iqc, iqc.multiplier(Xs), omega), expected, atol=1e-12 * np.abs(expected).max()
    )


@pytest.mark.parametrize("case", DELAY_CASES_FREQ, ids=case_id)
def test_delay_iqc_matches_documented_multiplier(case):
    """Per channel j: Pi = [[|phi|^2 D^*X_j D, -l_j], [-l_j, -D^*X_j D - l_j]], channels
    uncoupled (l_j the non-expansiveness weight, 0 when that IQC is off)."""
    block = delay_block(case)
    max_delay, c, kind, order, _, nonexpansive = case
    iqc = block_iqc(block)
    assert len(iqc.sizes) == c * (2 if nonexpansive else 1)
    rng = np.random.default_rng(2)
    Xs = random_parameters(rng, iqc)
    omega = np.concatenate([[0.0], np.logspace(-2, 2, 50) / max_delay])
    d = basis_response(order, block.pole, omega)
    phi2 = np.abs(cover_formula(kind, max_delay, omega)) ** 2
    expected = np.zeros((omega.size, 2 * c, 2 * c), dtype=complex)
    for j in range(c):
        s = np.einsum("fa,ab,fb->f", d.conj(), Xs[j], d)
        lam = Xs[c + j][0, 0] if nonexpansive else 0.0
        expected[:, j, j] = phi2 * s
        expected[:, j, c + j] = expected[:, c + j, j] = -lam
        expected[:, c + j, c + j] = -s - lam
    np.testing.assert_allclose(
        pi_of(iqc, iqc.multiplier(Xs), omega), expected, atol=1e-10 * np.abs(expected).max()
    )


def random_complex_contractions(rng, shape, nw, nv, bound):
    """Random complex (nw, nv) matrices with spectral norm in [0, bound], half exactly bound."""
    Z = rng.standard_normal(shape + (nw, nv)) + 1j * rng.standard_normal(shape + (nw, nv))
    norms = np.linalg.norm(Z, ord=2, axis=(-2, -1))
    radius = np.where(rng.uniform(size=shape) < 0.5, 1.0, rng.uniform(size=shape))
    return Z * (bound * radius / norms)[..., None, None]


def frequency_form(Pi, Delta):
    """``[I; Delta]^* Pi [I; Delta]`` for Pi (F, n, n) and Delta (F, K, nw, nv): (F, K, nv, nv)."""
    nv = Delta.shape[-1]
    eye = np.broadcast_to(np.eye(nv), Delta.shape[:-2] + (nv, nv))
    T = np.concatenate([eye, Delta], axis=-2)
    return np.einsum("fkai,fab,fkbj->fkij", T.conj(), Pi, T)


def worst_eigenvalue(form, Pi):
    """Smallest eigenvalue of the Hermitian part, relative to the size of Pi at that frequency."""
    herm = 0.5 * (form + np.conj(np.swapaxes(form, -1, -2)))
    lam = np.linalg.eigvalsh(herm).min(axis=-1)
    scale = np.abs(Pi).max(axis=(-2, -1))[:, None] + 1e-300
    return float((lam / scale).min())


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("case", DYNAMIC_CASES, ids=case_id)
def test_dynamic_iqc_frequency_domain(case, seed):
    """[I; Delta]^* Pi(jw) [I; Delta] >= 0 for random complex ||Delta(jw)|| <= b on a dense grid,
    and the bound is tight (some Delta with norm b nearly reaches 0)."""
    block = dynamic_block(case)
    iqc = block_iqc(block)
    rng = np.random.default_rng(100 + seed)
    omega = np.concatenate([[0.0], np.logspace(-3, 3, 1500)])
    for _ in range(3):
        M = iqc.multiplier(random_parameters(rng, iqc))
        Pi = pi_of(iqc, M, omega)
        np.testing.assert_allclose(Pi, np.conj(np.swapaxes(Pi, 1, 2)), atol=1e-12 * abs(Pi).max())
        Delta = random_complex_contractions(
            rng, (omega.size, 8), block.outputs, block.inputs, block.bound
        )
        margin = worst_eigenvalue(frequency_form(Pi, Delta), Pi)
        assert margin >= -1e-10
        assert margin <= 1e-8  # ||Delta|| = b makes the form singular: the IQC is tight


@pytest.mark.parametrize("case", DYNAMIC_CASES, ids=case_id)
def test_dynamic_iqc_frequency_domain_rejects_too_large_delta(case):
    """Negative control: Delta with norm 1.5 b violates the frequency-domain inequality."""
    block = dynamic_block(case)
    iqc = block_iqc(block)
    rng = np.random.default_rng(7)
    omega = np.logspace(-3, 3, 300)
    Pi = pi_of(iqc, iqc.multiplier(random_parameters(rng, iqc)), omega)
    Delta = random_complex_contractions(
        rng, (omega.size, 4), block.outputs, block.inputs, 1.5 * block.bound
    )
    assert worst_eigenvalue(frequency_form(Pi, Delta), Pi) < -1e-3


def delay_form(iqc, M, omega, taus, channels):
    """Frequency-domain form for Delta = (e^{-jw tau} - 1) I_c on the (omega, tau) grid:
    Pi_vv + delta Pi_vw + conj(delta) Pi_wv + |delta|^2 Pi_ww, shape (F, K, c, c)."""
    Pi = pi_of(iqc, M, omega)
    c = channels
    delta = (np.exp(-1j * np.outer(omega, taus)) - 1.0)[:, :, None, None]
    vv, vw = Pi[:, None, :c, :c], Pi[:, None, :c, c:]
    wv, ww = Pi[:, None, c:, :c], Pi[:, None, c:, c:]
    form = vv + delta * vw + np.conj(delta) * wv + np.abs(delta) ** 2 * ww
    return form, Pi


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("case", DELAY_CASES_FREQ, ids=case_id)
def test_delay_iqc_frequency_domain(case, seed):
    """[I; delta I]^* Pi [I; delta I] >= 0, delta = e^{-jw tau} - 1, on a dense (w, tau) grid
    (tau in [0, tau_max] including tau_max), for random PSD X_j and lambda_j >= 0."""
    block = delay_block(case)
    iqc = block_iqc(block)
    rng = np.random.default_rng(200 + seed)
    omega = np.concatenate([[0.0], np.logspace(-3, 3, 1500) / block.max_delay])
    taus = np.linspace(0.0, block.max_delay, 201)
    for _ in range(2):
        M = iqc.multiplier(random_parameters(rng, iqc))
        form, Pi = delay_form(iqc, M, omega, taus, block.channels)
        assert worst_eigenvalue(form, Pi) >= -1e-10


@pytest.mark.parametrize("case", DELAY_CASES_FREQ[::3], ids=case_id)
def test_delay_iqc_frequency_domain_rejects_longer_delay(case):
    """Negative control: delays up to 3 tau_max violate the frequency-domain inequality."""
    block = delay_block(case)
    iqc = block_iqc(block)
    rng = np.random.default_rng(8)
    omega = np.logspace(-3, 3, 600) / block.max_delay
    taus = np.linspace(0.0, 3.0 * block.max_delay, 61)
    form, Pi = delay_form(
        iqc, iqc.multiplier(random_parameters(rng, iqc, jitter=0.1)), omega, taus, block.channels
    )
    assert worst_eigenvalue(form, Pi) < -1e-3


# ---------------------------------------------------------------------------------------------
# 3. hard time-domain inequality
# ---------------------------------------------------------------------------------------------

DT = 2e-3
HORIZON = 8.0
TIME = np.linspace(0.0, HORIZON, int(round(HORIZON / DT)) + 1)
#: Relative tolerance of the time-domain check (the integrals are exact up to round-off).
TIME_TOL = 1e-9


def sigma_max(sys, omega):
    """Largest singular value of sys(jw) for each w (batched, without python-control's loop)."""
    n = sys.nstates
    resolvent = 1j * np.asarray(omega)[:, None, None] * np.eye(n) - sys.A
    G = sys.C @ np.linalg.solve(resolvent, np.broadcast_to(sys.B, (len(omega),) + sys.B.shape))
    return np.linalg.norm(G + sys.D, ord=2, axis=(1, 2))


def hinf_norm(sys):
    """H-inf norm of a stable system: dense grid, then a bounded local maximization around the
    grid's peak; for SISO also python-control's norm (the max of the estimates is returned)."""
    omega = np.concatenate([[0.0], np.logspace(-4, 4, 4001)])
    values = sigma_max(sys, omega)
    i = int(np.argmax(values))
    best = float(values[i])
    if 1 <= i < omega.size - 1:
        res = minimize_scalar(
            lambda lw: -sigma_max(sys, [math.exp(lw)])[0],
            bounds=(math.log(omega[max(i - 1, 1)]), math.log(omega[i + 1])),
            method="bounded",
            options={"xatol": 1e-10},
        )
        best = max(best, -float(res.fun))
    best = max(best, float(np.linalg.norm(sys.D, 2)))
    if sys.ninputs == sys.noutputs == 1:
        best = max(best, float(control.norm(sys, "inf", tol=1e-10)))
    return best


def random_siso_delta(rng, bound, kind):
    """A random stable SISO transfer function with H-inf norm equal to ``bound``.

    "first": (d_inf s + a d_0)/(s + a), |H(jw)|^2 a convex combination of d_0^2 and d_inf^2, so
    the norm is max(|d_0|, |d_inf|), set to bound; "allpass": bound (a - s)/(s + a);
    "second": random second order scaled by its norm (python-control + dense grid).
    """
    a = math.exp(rng.uniform(math.log(0.2), math.log(20.0)))
    if kind == "first":
        d = rng.uniform(-bound, bound, 2)
        d[int(rng.integers(0, 2))] = bound * rng.choice([-1.0, 1.0])
        return control.tf([d[1], a * d[0]], [1.0, a])
    if kind == "allpass":
        return control.tf([-bound, a * bound], [1.0, a])
    w0 = math.exp(rng.uniform(math.log(0.3), math.log(10.0)))
    zeta = rng.uniform(0.05, 1.0)
    h = control.tf(rng.standard_normal(3), [1.0, 2.0 * zeta * w0, w0**2])
    return h * (bound / hinf_norm(control.ss(h)))


def random_delta(rng, block, kind):
    """Random LTI Delta (nw x nv state space) with ||Delta||_inf = bound (exactly up to 1e-9).

    SISO: random_siso_delta. MIMO: h(s) * u v^T with unit vectors (norm |h|), or for kind
    "mimo" a random 2-state full system scaled by its computed norm.
    """
    nv, nw, b = block.inputs, block.outputs, block.bound
    if kind == "mimo":
        A = -np.diag(rng.uniform(0.3, 5.0, 2)) + rng.uniform(-2, 2) * np.array([[0, 1], [-1, 0]])
        sys = control.ss(
            A,
            rng.standard_normal((2, nv)),
            rng.standard_normal((nw, 2)),
            rng.standard_normal((nw, nv)),
        )
        return sys * (b / hinf_norm(sys))
    h = control.ss(random_siso_delta(rng, b, kind))
    if nv == nw == 1:
        return h
    left = rng.standard_normal((nw, 1))
    right = rng.standard_normal((1, nv))
    left /= np.linalg.norm(left)
    right /= np.linalg.norm(right)
    return control.ss(h.A, h.B @ right, left @ h.C, left @ h.D @ right)


def as_realization(sys):
    return Realization(sys.A, sys.B, sys.C, sys.D)


def with_uncertainty(iqc, delta):
    """``v -> [v; Delta v] -> Psi``: z of the IQC for w = Delta v, as one LTI system (so that the
    piecewise-linear v is the only interpolated signal and the simulation is exact)."""
    nv, nw = delta.ninputs, delta.noutputs
    lift = Realization(
        delta.A,
        delta.B,
        np.vstack([np.zeros((nv, delta.nstates)), delta.C]),
        np.vstack([np.eye(nv), delta.D]),
    )
    assert lift.outputs == nv + nw
    return cascade(lift, iqc.filter)


DELTA_KINDS = ("first", "allpass", "second")


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("case", DYNAMIC_CASES, ids=case_id)
def test_dynamic_iqc_time_domain(case, seed):
    """Hard IQC: int_0^T' z^T M z >= 0 for every prefix T' <= 8 s, random v through random LTI
    Delta with ||Delta||_inf = b exactly (first-order, all-pass, second-order, full MIMO),
    random PSD X; 3 (signal, Delta, X) combinations per case (54 in total)."""
    block = dynamic_block(case)
    iqc = block_iqc(block)
    rng = np.random.default_rng(1000 * seed + DYNAMIC_CASES.index(case))
    kinds = DELTA_KINDS if block.inputs == block.outputs == 1 else ("allpass", "second", "mimo")
    for kind in kinds:
        delta = random_delta(rng, block, kind)
        v = random_signal(rng, TIME, block.inputs, freq_scale=1.0)
        # the uncertainty is exactly as large as allowed
        assert hinf_norm(delta) == pytest.approx(block.bound, rel=1e-6)
        M = iqc.multiplier(random_parameters(rng, iqc))
        assert prefix_margin(with_uncertainty(iqc, delta), TIME, v, M) >= -TIME_TOL


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("case", DELAY_CASES_TIME, ids=case_id)
def test_delay_iqc_time_domain(case, seed):
    """Hard IQC for the delay: every prefix of int z^T M z >= 0, w(t) = v(t - tau) - v(t)
    exactly on the grid (zero past), tau = tau_max and a random tau in [0, tau_max]; signals
    with a burst at the frequency where the cover is tightest; random PSD X_j, lambda_j >= 0
    (one combination with only the non-expansiveness part); 2-3 combinations per case."""
    block = delay_block(case)
    iqc = block_iqc(block)
    rng = np.random.default_rng(2000 * seed + DELAY_CASES_TIME.index(case))
    max_steps = int(round(block.max_delay / DT))
    tight = (3.0 if block.cover == "first" else 2.5) / block.max_delay
    tau_steps = [max_steps, int(rng.integers(1, max_steps))]
    for k, steps in enumerate(tau_steps + ([max_steps] if block.nonexpansive else [])):
        v = random_signal(rng, TIME, block.channels, 1.0 / block.max_delay, burst=tight)
        w = delayed_deviation(v, steps)
        Xs = random_parameters(rng, iqc)
        if k == 2:  # the non-expansiveness IQC alone (it is tight: int = lambda int v^2 on the end)
            Xs = [
                X if X.shape == (1, 1) and j >= block.channels else 0 * X for j, X in enumerate(Xs)
            ]
        margin = prefix_margin(iqc.filter, TIME, np.hstack([v, w]), iqc.multiplier(Xs))
        assert margin >= -TIME_TOL


def test_nonexpansive_iqc_time_domain_value():
    """The non-expansiveness part gives exactly lambda * int_{T-tau}^T v^2 (the delay IQC's
    second part)."""
    block = lf.DelayUncertainty(0.4, 1, cover="first", basis_order=0, nonexpansive=True)
    iqc = block_iqc(block)
    rng = np.random.default_rng(5)
    v = random_signal(rng, TIME, 1, 2.0) + (np.sin(3.0 * TIME) * TIME)[:, None]
    steps = int(round(0.4 / DT))
    lam = 0.7
    M = iqc.multiplier([np.zeros((1, 1)), lam * np.eye(1)])
    (value,) = exact_prefix_integrals(
        iqc.filter, TIME, np.hstack([v, delayed_deviation(v, steps)]), [M]
    )
    a, b = v[-steps - 1 : -1, 0], v[-steps:, 0]  # int of the piecewise-linear v^2 on [T-tau, T]
    expected = lam * float(np.sum(DT / 3.0 * (a * a + a * b + b * b)))
    assert expected > 0
    assert value[-1] == pytest.approx(expected, rel=1e-8)


# --- negative controls: the time-domain check detects invalid IQCs -------------------------


@pytest.mark.parametrize("case", DYNAMIC_CASES[::2], ids=case_id)
def test_time_domain_detects_too_large_dynamic_uncertainty(case):
    """Negative control: an all-pass Delta with norm 1.5 b violates the inequality."""
    block = dynamic_block(case)
    iqc = block_iqc(block)
    rng = np.random.default_rng(9)
    big = lf.DynamicUncertainty(1.5 * block.bound, block.inputs, block.outputs)
    delta = random_delta(rng, big, "allpass")
    v = random_signal(rng, TIME, block.inputs, 1.0)
    M = iqc.multiplier(random_parameters(rng, iqc))
    assert prefix_margin(with_uncertainty(iqc, delta), TIME, v, M) < -1e-3


@pytest.mark.parametrize("cover", ["first", "second"])
def test_time_domain_detects_too_long_delay(cover):
    """Negative control: tau = 3 tau_max with a sinusoid at w = pi / (3 tau_max) (|delta| = 2)."""
    block = lf.DelayUncertainty(0.2, 1, cover=cover, basis_order=1, nonexpansive=True)
    iqc = block_iqc(block)
    rng = np.random.default_rng(10)
    v = np.sin(np.pi / 0.6 * TIME)[:, None]
    w = delayed_deviation(v, int(round(0.6 / DT)))
    M = iqc.multiplier(random_parameters(rng, iqc))
    assert prefix_margin(iqc.filter, TIME, np.hstack([v, w]), M) < -1e-3


def test_time_domain_detects_insufficient_cover():
    """Negative control: with the non-covering gain 2.1, a long smoothly started sinusoid at
    w tau_max = 3 violates the time-domain IQC, while the shipped gain 2.1030 satisfies it: the
    time-domain check resolves the 1e-3 difference between the two covers."""
    tau, dt, horizon = 0.05, 2.5e-4, 10.0
    t = np.linspace(0.0, horizon, int(round(horizon / dt)) + 1)
    v = (np.sin(3.0 / tau * t) * np.minimum(t / 1.0, 1.0) ** 2)[:, None]
    w = delayed_deviation(v, int(round(tau / dt)))
    margins = {}
    for k in (2.1, FIRST_ORDER_COVER_GAIN):
        phi = Realization([[-1.0 / tau]], [[1.0]], [[-k / tau]], [[k]])
        iqc = IQC(append(phi, static(np.eye(1))), (np.diag([1.0, -1.0])[None, None],), ("X",))
        margins[k] = prefix_margin(iqc.filter, t, np.hstack([v, w]), iqc.multiplier([np.eye(1)]))
    assert margins[2.1] < -1e-4
    assert margins[FIRST_ORDER_COVER_GAIN] >= -TIME_TOL


def test_time_domain_detects_soft_multiplier():
    """Negative control for hardness: lambda < 0 in the non-expansiveness IQC satisfies the
    frequency-domain inequality (with equality) but not the finite-horizon one."""
    block = lf.DelayUncertainty(0.5, 1, cover="second", basis_order=0, nonexpansive=True)
    iqc = block_iqc(block)
    Xs = [np.zeros((1, 1)), -np.eye(1)]
    M = iqc.multiplier(Xs)
    omega = np.logspace(-3, 3, 300) / 0.5
    form, Pi = delay_form(iqc, M, omega, np.linspace(0.0, 0.5, 21), 1)
    assert worst_eigenvalue(form, Pi) >= -1e-12
    v = (np.sin(2.0 * TIME) * np.minimum(TIME, 1.0))[:, None]  # nonzero at the end
    u = np.hstack([v, delayed_deviation(v, int(round(0.5 / DT)))])
    assert prefix_margin(iqc.filter, TIME, u, M) < -1e-3


# ---------------------------------------------------------------------------------------------
# combination of blocks
# ---------------------------------------------------------------------------------------------

COMBINE_BLOCKS = [
    lf.DynamicUncertainty(0.4, 2, 1, basis_order=1, basis_pole=-1.5),
    lf.DelayUncertainty(0.3, 2, cover="second", basis_order=1, nonexpansive=True),
    lf.DynamicUncertainty(1.2, 1, 2, basis_order=0),
]


def test_combine_places_each_block_on_its_own_part():
    """combine: input [v_1; v_2; v_3; w_1; w_2; w_3], z = [z_1; z_2; z_3] with z_k = Psi_k [v_k;
    w_k], M = blkdiag(M_k), parameters stacked in block order with owners and labels."""
    parts = [block_iqc(b) for b in COMBINE_BLOCKS]
    sizes = [(b.inputs, b.outputs) for b in COMBINE_BLOCKS]
    iqc = combine(parts, sizes)
    assert iqc.sizes == sum((p.sizes for p in parts), ())
    assert iqc.owners == sum(((k,) * len(p.sizes) for k, p in enumerate(parts)), ())
    assert iqc.labels[0].startswith("block[0].") and iqc.labels[-1].startswith("block[2].")
    rng = np.random.default_rng(13)
    Xparts = [random_parameters(rng, p) for p in parts]
    M = iqc.multiplier(sum(Xparts, []))
    np.testing.assert_allclose(
        M,
        sla.block_diag(*[p.multiplier(X) for p, X in zip(parts, Xparts, strict=True)]),
        atol=1e-14,
    )
    # input selection: [v; w] stacked per kind -> [v_k; w_k] per block
    nv = sum(s[0] for s in sizes)
    perm_rows = []
    v_at, w_at = 0, nv
    for n_in, n_out in sizes:
        perm_rows += list(range(v_at, v_at + n_in)) + list(range(w_at, w_at + n_out))
        v_at, w_at = v_at + n_in, w_at + n_out
    selection = np.eye(len(perm_rows))[perm_rows]
    omega = np.array([0.0, 0.1, 1.0, 3.0, 30.0])
    expected = np.stack(
        [
            sla.block_diag(*fk)
            for fk in zip(*[p.filter.frequency_response(omega) for p in parts], strict=True)
        ]
    )
    np.testing.assert_allclose(
        iqc.filter.frequency_response(omega), expected @ selection, atol=1e-12
    )


def test_combined_iqc_time_domain():
    """The combined IQC holds in the time domain for simultaneous uncertainties (dynamic blocks
    at their norm bound, the delay at tau_max), for every prefix and several seeds."""
    parts = [block_iqc(b) for b in COMBINE_BLOCKS]
    iqc = combine(parts, [(b.inputs, b.outputs) for b in COMBINE_BLOCKS])
    for seed in range(4):
        rng = np.random.default_rng(300 + seed)
        d1 = random_delta(rng, COMBINE_BLOCKS[0], "mimo")
        d3 = random_delta(rng, COMBINE_BLOCKS[2], "second")
        v1 = random_signal(rng, TIME, 2, 1.0)
        v2 = random_signal(rng, TIME, 2, 1.0 / 0.3, burst=2.5 / 0.3)
        v3 = random_signal(rng, TIME, 1, 1.0)
        w2 = delayed_deviation(v2, int(round(0.3 / DT)))
        # [v1; v2; v3; w2] -> [v1; v2; v3; w1 = d1 v1; w2; w3 = d3 v3] -> Psi: one LTI system
        n1, n3 = d1.nstates, d3.nstates
        lift = Realization(
            sla.block_diag(d1.A, d3.A),
            np.block([[d1.B, np.zeros((n1, 5))], [np.zeros((n3, 4)), d3.B, np.zeros((n3, 2))]]),
            np.vstack(
                [
                    np.zeros((5, n1 + n3)),
                    np.hstack([d1.C, np.zeros((1, n3))]),
                    np.zeros((2, n1 + n3)),
                    np.hstack([np.zeros((2, n1)), d3.C]),
                ]
            ),
            np.vstack(
                [
                    np.hstack([np.eye(5), np.zeros((5, 2))]),
                    np.hstack([d1.D, np.zeros((1, 5))]),
                    np.hstack([np.zeros((2, 5)), np.eye(2)]),
                    np.hstack([np.zeros((2, 4)), d3.D, np.zeros((2, 2))]),
                ]
            ),
        )
        u = np.hstack([v1, v2, v3, w2])
        np.testing.assert_allclose(
            simulate(lift, TIME, u)[:, 5:6], simulate(as_realization(d1), TIME, v1), atol=1e-10
        )
        M = iqc.multiplier(random_parameters(rng, iqc))
        assert prefix_margin(cascade(lift, iqc.filter), TIME, u, M) >= -TIME_TOL
