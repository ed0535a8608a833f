r"""Worst-case disturbances from an escaping Riccati equation.

Below the bound, the RDE escapes at a conjugate point ``t_c``: the Hamiltonian solution
``[xi; lambda](t) = [X(t); Y(t)] c`` with ``X(t_c) c = 0`` starts from zero state at ``t_c`` and
makes the dissipation functional zero, so ``u = -R^{-1} (B^T lambda + S^T xi)`` is an input on
which the bound is tight. Its d-part, zero before ``t_c`` and scaled to ``||d||_2 = 1``, is the
worst-case disturbance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .riccati import RiccatiSolution


@dataclass(frozen=True, eq=False)
class WorstCaseDisturbance:
    """A disturbance signal on a time grid with unit energy.

    Attributes
    ----------
    t : (N,) ndarray
        Increasing times in [0, T] [s].
    d : (N, n_d) ndarray
        The signal; ``int_0^T |d|^2 dt = 1`` (trapezoidal rule on ``t``).
    level : float
        The gain level it was computed at (just below the bound, or the exact nominal gain).
    """

    t: np.ndarray
    d: np.ndarray
    level: float

    def __post_init__(self):
        for name in ("t", "d"):
            array = np.asarray(getattr(self, name), dtype=float)
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    def energy(self) -> float:
        return float(np.trapezoid(np.sum(self.d**2, axis=1), self.t))


def unit_energy(t: np.ndarray, d: np.ndarray, level: float) -> WorstCaseDisturbance:
    energy = float(np.trapezoid(np.sum(d**2, axis=1), t))
    if energy > 0:
        d = d / np.sqrt(energy)
    return WorstCaseDisturbance(t, d, level)


def escape_trajectory(
    solution: RiccatiSolution,
    hamiltonian: np.ndarray,
    gains: tuple[np.ndarray, np.ndarray],
    horizon: float,
    *,
    substeps: int = 16,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The extremal trajectory of a recorded, escaping Hamiltonian solve.

    Parameters
    ----------
    solution : RiccatiSolution
        From ``solve_rde(..., record=True)`` at a level where the RDE escapes.
    hamiltonian : (2n, 2n) ndarray
        ``H`` of that solve.
    gains : ((m, n) ndarray, (m, n) ndarray)
        ``(K_x, K_p)`` with the maximizing input ``u = K_x xi + K_p lambda``.
    horizon : float
        T [s].
    substeps : int
        Grid points per Hamiltonian step.

    Returns
    -------
    (t, xi, u) or None
        Increasing times (N,) [s] from the conjugate point ``t[0]`` (where ``xi = 0``) to T,
        states (N, n) and inputs (N, m); the signal is zero before ``t[0]``. The overall scale
        is arbitrary.
    """
    if solution.exists or not solution.trajectory:
        return None
    n = hamiltonian.shape[0] // 2
    powers = _substep_powers(hamiltonian, solution.step, substeps)
    Ps = solution.trajectory
    last = len(Ps) - 1
    # Conjugate point inside the last step: X(r) = [I 0] Phi(r) [I; P] singular.
    basis_last = np.vstack([np.eye(n), Ps[last]])
    sigmas, vectors = [], []
    for i in range(1, substeps + 1):
        X = (powers[i] @ basis_last)[:n]
        _, s, vh = np.linalg.svd(X)
        sigmas.append(s[-1] / s[0])
        vectors.append(vh[-1])
        if np.linalg.det(X) <= 0:
            break
    best = int(np.argmin(sigmas))
    return _extremal(solution, powers, gains, horizon, vectors[best], best + 1)


def segment_trajectory(
    solution: RiccatiSolution,
    hamiltonian: np.ndarray,
    gains: tuple[np.ndarray, np.ndarray],
    duration: float,
    start: np.ndarray,
    *,
    substeps: int = 16,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The extremal trajectory through a segment on which the recorded solve *exists*, from
    the state ``start`` at the segment's beginning: ``xi`` follows the Hamiltonian flow with
    ``lambda = P xi`` (the segments of a piecewise equation after the one that escapes).

    Returns ``(t, xi, u)`` as :func:`escape_trajectory`, with ``t`` from 0 to ``duration``.
    """
    powers = _substep_powers(hamiltonian, solution.step, substeps)
    return _extremal(solution, powers, gains, duration, np.asarray(start, float), None)


def _substep_powers(hamiltonian: np.ndarray, step: float, substeps: int) -> np.ndarray:
    """``(substeps + 1, 2n, 2n)``: ``e^{H i step / substeps}``, i = 0 ... substeps."""
    sub = sla.expm(hamiltonian * (step / substeps))
    powers = [np.eye(hamiltonian.shape[0])]
    for _ in range(substeps):
        powers.append(sub @ powers[-1])
    return np.array(powers)


def _extremal(solution, powers, gains, horizon, top, stop):
    """States and inputs of the extremal, from the recorded solve's steps.

    ``top`` is xi at the earliest point: the conjugate direction inside the last recorded step
    (``stop``: the substeps of that step it spans), or with ``stop=None`` the state at the
    start of a solve that exists (reversed time ``steps * step``).
    """
    n = powers.shape[1] // 2
    h = solution.step
    Phi = solution.propagator
    Ps = solution.trajectory
    substeps = powers.shape[0] - 1
    last = len(Ps) - 1
    factors = solution.factors
    # Back through the steps: q_k = X_k^{-1} q_{k+1}, kept as unit vector + log scale.
    qs = [None] * (last + 1)
    logs = np.zeros(last + 1)

    def back(k, q_next):
        if k < len(factors):  # the LU of X_k^T from the solve itself
            return sla.lu_solve(factors[k], q_next, trans=1, check_finite=False)
        return np.linalg.solve((Phi @ np.vstack([np.eye(n), Ps[k]]))[:n], q_next)

    given = stop is None
    if given:
        size = float(np.linalg.norm(top))
        if size == 0.0:
            top = np.zeros(n)
            size = 1.0
        q = back(last, top / size)
        qs[last] = q / np.linalg.norm(q)
        logs[last] = np.log(size) + np.log(np.linalg.norm(q))
        stop = substeps
    else:
        qs[last] = top
    for k in range(last - 1, -1, -1):
        q_k = back(k, qs[k + 1])
        size = float(np.linalg.norm(q_k))
        qs[k] = q_k / size
        logs[k] = logs[k + 1] + np.log(size)
    K_x, K_p = gains
    times, states = [], []
    for k in range(last + 1):
        basis = (np.vstack([np.eye(n), Ps[k]]) @ qs[k]) * np.exp(logs[k] - logs.max())
        first = 0 if k == 0 else 1
        count = stop if k == last else substeps
        states.append(powers[first : count + 1] @ basis)
        times.append(horizon - (k * h + np.arange(first, count + 1) * h / substeps))
    t = np.clip(np.concatenate(times)[::-1], 0.0, horizon)
    both = np.concatenate(states)[::-1]
    if given:
        both = both * np.exp(logs.max())  # the true scale: it continues a given state
    xi = both[:, :n]
    u = xi @ K_x.T + both[:, n:] @ K_p.T
    return t, xi, u


def from_escape(solution, hamiltonian, gains, horizon, n_w, level, *, substeps=16):
    """The worst-case disturbance (the d-part of the extremal input), scaled to unit energy."""
    trajectory = escape_trajectory(solution, hamiltonian, gains, horizon, substeps=substeps)
    if trajectory is None:
        return None
    t, _, u = trajectory
    d = u[:, n_w:]
    if t[0] > 0:  # zero before the conjugate point
        t = np.concatenate([[0.0, t[0] * (1 - 1e-9)], t])
        d = np.vstack([np.zeros((2, d.shape[1])), d])
    return unit_energy(t, d, level)
