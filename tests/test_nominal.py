"""Nominal gains against closed forms and against Gramians computed without any Riccati equation."""

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import brentq

import lfexplorer as lf
from lfexplorer.engine.gramian import finite_gramian


def eigen_gramian(A, B, T):
    """W(T) from the eigendecomposition A = V diag(l) V^{-1} (diagonalizable A), elementwise:
    int_0^T e^{(l_i + conj l_j) s} ds. Independent of the library's doubling scheme."""
    lam, V = np.linalg.eig(A)
    Vi = np.linalg.inv(V)
    K = Vi @ B @ B.T @ Vi.conj().T
    S = lam[:, None] + lam.conj()[None, :]
    small = np.abs(S) < 1e-12
    factor = np.where(small, T, np.expm1(S * T) / np.where(small, 1.0, S))
    return np.real(V @ (K * factor) @ V.conj().T)


def random_system(rng, n, *, stable):
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    shift = np.linalg.eigvals(A).real.max()
    A -= (shift + rng.uniform(0.05, 1.0)) * np.eye(n) if stable else (shift - 0.15) * np.eye(n)
    nd, ne = rng.integers(1, 4), rng.integers(1, 4)
    B = rng.standard_normal((n, nd))
    C = rng.standard_normal((ne, n))
    return A, B, C


CASES = [
    (seed, n, stable)
    for seed, (n, stable) in enumerate(
        [
            (1, True),
            (2, True),
            (3, False),
            (4, True),
            (5, False),
            (6, True),
            (8, True),
            (8, False),
            (10, True),
            (12, False),
            (15, True),
            (16, True),
            (20, False),
            (20, True),
            (24, True),
            (25, False),
            (30, True),
            (32, False),
            (35, True),
            (40, True),
            (40, False),
            (7, True),
        ]
    )
]


@pytest.mark.parametrize("seed,n,stable", CASES)
def test_terminal_gain_matches_eigen_gramian(seed, n, stable):
    """22 random systems (stable and unstable, 1 to 40 states): nominal_gain equals
    sqrt(lambda_max(C W(T) C^T)) with W from an eigendecomposition, to 1e-6 relative."""
    rng = np.random.default_rng(seed)
    A, B, C = random_system(rng, n, stable=stable)
    T = float(rng.choice([1.0, 5.0, 20.0]))
    system = lf.UncertainSystem(A, B, C, np.zeros((C.shape[0], B.shape[1])))
    reference = np.sqrt(np.linalg.eigvalsh(C @ eigen_gramian(A, B, T) @ C.T).max())
    assert lf.nominal_gain(system, T) == pytest.approx(reference, rel=1e-6)


def test_library_gramian_residual():
    """W(T) solves W' = A W + W A^T + B B^T: compare W(T + h) - W(T - h) with 2h W'."""
    rng = np.random.default_rng(7)
    A, B, _ = random_system(rng, 6, stable=True)
    h, T = 1e-4, 3.0
    Wp, _ = finite_gramian(A, B, T + h)
    Wm, _ = finite_gramian(A, B, T - h)
    W, _ = finite_gramian(A, B, T)
    derivative = (Wp - Wm) / (2 * h)
    assert np.allclose(derivative, A @ W + W @ A.T + B @ B.T, rtol=1e-6, atol=1e-8)


def test_long_horizon_gramian_keeps_its_digits():
    """A 20 s horizon with fast modes: the naive block exponential loses every digit."""
    A = np.diag([-1.0, -10.0, -40.0])
    B = np.ones((3, 1))
    W, _ = finite_gramian(A, B, 20.0)
    assert np.allclose(W, eigen_gramian(A, B, 20.0), rtol=1e-10)


@pytest.mark.parametrize(
    "A,B,C,T,expected",
    [
        ([[-1.0]], [[1.0]], [[1.0]], 1.0, 0.65752),
        ([[0.0]], [[1.0]], [[1.0]], 4.0, 2.0),
        ([[0.0]], [[1.0]], [[1.0]], 20.0, np.sqrt(20.0)),
        ([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), 1.0, 1.12587),
    ],
    ids=["first-order", "integrator-4", "integrator-20", "double-integrator"],
)
def test_closed_form_cases(A, B, C, T, expected):
    """x' = -x + d (0.65752), integrator (sqrt T), double integrator (1.12587), T as given."""
    system = lf.UncertainSystem(A, B, C, np.zeros((np.shape(C)[0], 1)))
    assert lf.nominal_gain(system, T) == pytest.approx(expected, rel=1e-5)
    robust = lf.worst_case_gain(system, T)
    assert robust.status is lf.Status.BOUNDED
    assert expected * (1 - 1e-5) <= robust.gamma <= expected * (1 + 1.1e-3)


def hamiltonian_energy_gain(A, B, C, T):
    """Largest gamma with det(Phi_ll(T)) = 0 for the Euler-Lagrange system of ||e||_2/||d||_2
    (x(0) = 0, lambda(T) = 0): a two-point boundary value problem, no Riccati equation."""
    n = A.shape[0]

    def det(gamma):
        H = np.block([[A, B @ B.T / gamma**2], [-C.T @ C, -A.T]])
        Phi = sla.expm(H * T)
        return np.linalg.det(Phi[n:, n:])

    top = np.sqrt(T) * np.sqrt(np.linalg.eigvalsh(C @ eigen_gramian(A, B, T) @ C.T).max()) * 1.01
    grid = np.geomspace(top, top * 1e-3, 4000)
    values = [det(g) for g in grid]
    for i in range(len(grid) - 1):
        if np.sign(values[i]) != np.sign(values[i + 1]):
            return brentq(det, grid[i + 1], grid[i], xtol=1e-14, rtol=1e-13)
    raise AssertionError("no singular value found")


@pytest.mark.parametrize("seed,n", [(11, 1), (12, 2), (13, 3), (14, 4), (15, 5)])
def test_energy_gain_matches_boundary_value_problem(seed, n):
    """Energy measure: nominal_gain equals the top singular value of the input-output operator
    from the Hamiltonian boundary-value condition, to 1e-6 relative."""
    rng = np.random.default_rng(seed)
    A, B, C = random_system(rng, n, stable=seed % 2 == 0)
    T = 3.0
    system = lf.UncertainSystem(A, B, C, np.zeros((C.shape[0], B.shape[1])))
    reference = hamiltonian_energy_gain(A, B, C, T)
    assert lf.nominal_gain(system, T, measure="energy") == pytest.approx(reference, rel=1e-6)


def test_energy_gain_of_integrator():
    """x' = d, e = x over [0, T]: the operator's top singular value is 2T/pi."""
    system = lf.UncertainSystem([[0.0]], [[1.0]], [[1.0]], [[0.0]])
    assert lf.nominal_gain(system, 2.0, measure="energy") == pytest.approx(4 / np.pi, rel=1e-8)


def test_energy_gain_with_feedthrough_is_at_least_the_feedthrough():
    system = lf.UncertainSystem([[-1.0]], [[1.0]], [[1.0]], [[2.0]])
    gain = lf.nominal_gain(system, 5.0, measure="energy")
    assert gain > 2.0
    static = lf.UncertainSystem([[-1.0]], [[0.0]], [[0.0]], [[2.0]])
    assert lf.nominal_gain(static, 5.0, measure="energy") == pytest.approx(2.0, rel=1e-8)
