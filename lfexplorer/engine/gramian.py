r"""Finite-horizon controllability Gramians, without any Riccati equation.

``W(T) = int_0^T e^{A s} B B^T e^{A^T s} ds`` solves ``W' = A W + W A^T + B B^T``, ``W(0) = 0``.
It is computed by Van Loan's block exponential on a short interval ``t0 = T / 2^k`` (where
``e^{-A t0}`` is harmless) and then doubled, ``W(2t) = W(t) + e^{At} W(t) e^{A^T t}``. The
block exponential over the whole horizon would contain ``e^{-A T}`` and lose every digit.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla


def finite_gramian(A: np.ndarray, B: np.ndarray, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(W(T), e^{A T})`` for the pair (A, B).

    Parameters
    ----------
    A : (n, n) ndarray
    B : (n, m) ndarray
    horizon : float
        T > 0 [s].
    """
    n = A.shape[0]
    norm = float(np.abs(A).sum(axis=0).max(initial=0.0))
    doublings = max(0, math.ceil(math.log2(max(norm * horizon / 0.25, 1.0))))
    t0 = horizon / 2**doublings
    block = np.block([[-A, B @ B.T], [np.zeros((n, n)), A.T]]) * t0
    E = sla.expm(block)
    expA = E[n:, n:].T
    W = E[n:, n:].T @ E[:n, n:]
    for _ in range(doublings):
        W = W + expA @ W @ expA.T
        expA = expA @ expA
    return 0.5 * (W + W.T), expA


def terminal_gain(A, B_d, C_e, horizon: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Exact ``sup ||e(T)|| / ||d||_2`` of ``x' = A x + B_d d, e = C_e x`` from zero state.

    Returns
    -------
    gain : float
        ``sqrt(lambda_max(C_e W(T) C_e^T))``.
    direction : (n_e,) ndarray
        Unit top eigenvector u; the worst input is ``d(t) = B_d^T e^{A^T (T-t)} C_e^T u / gain``.
    gramian : (n, n) ndarray
        ``W(T)``.
    """
    W, _ = finite_gramian(A, B_d, horizon)
    values, vectors = np.linalg.eigh(C_e @ W @ C_e.T)
    return float(np.sqrt(max(values[-1], 0.0))), vectors[:, -1], W


def adjoint_worst_input(A, B_d, C_e, horizon: float, direction, gain: float, *, points: int):
    """The worst input ``d(t) = B_d^T e^{A^T (T-t)} C_e^T u / gain`` on ``points`` grid times.

    Returns ``(t, d)`` with t of shape (points,) [s] and d of shape (points, n_d), ||d||_2 = 1.
    """
    t = np.linspace(0.0, horizon, points)
    step = sla.expm(A.T * (t[1] - t[0]))
    costate = C_e.T @ direction
    d = np.empty((points, B_d.shape[1]))
    for i in range(points - 1, -1, -1):
        d[i] = B_d.T @ costate
        costate = step @ costate
    return t, d / gain if gain > 0 else d
