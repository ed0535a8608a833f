r"""Each sampled member's own worst-case gust, from the linearized loop.

For one member (Delta_1, Delta_2, tau) the linearized loop maps a gust d to
``delta_E(T) = int_0^T K(s) d(s) ds`` with the kernel
``K(s) = C_1 e^{A (T - s)} B_d + C_2 e^{A (T - tau - s)} B_d`` (the second term only for
``s < T - tau``): ``A`` is the undelayed cascade of both vehicles closed with their sampled
uncertainties, ``C_1`` and ``C_2`` pick the leader and follower parts of delta_E, and the delay
shifts the follower's part (see :mod:`lfexplorer.uav.batch`). Among gusts held constant over
intervals of ``hold`` seconds with ``||d||_2 = 1``, the largest ``||delta_E(T)||`` is
``sqrt(lambda_max(sum_k K_k K_k^T dt))`` and is reached by ``d_k = K_k^T u / gain``, ``u`` the
top eigenvector (``K_k`` the kernel at the interval's midpoint, ``dt`` its length). All runs of
a batch are handled together.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from ..sampling import MAX_ORDER, DeltaSamples

LINK = 5
#: Default length [s] of the intervals over which a worst-case gust is held constant.
HOLD = 0.05


def member_worst_gusts(
    model, leader: DeltaSamples, follower: DeltaSamples, delays, *, horizon, step, hold=HOLD
):
    """Worst-case unit-energy gusts of the linearized loop for every member of a batch.

    Parameters
    ----------
    model : LinearFormation
        From :meth:`Scenario.linearize` (inputs ``[w_1, w_2, w_tau, d]``, outputs
        ``[v_1, v_2, v_tau, e]``).
    leader, follower : DeltaSamples
    delays : (runs,) ndarray [s]
    horizon, step : float
        T [s] and the simulation step [s].
    hold : float
        The gust is held constant over intervals of about this length [s] (whole steps).

    Returns
    -------
    forces : (runs, N, 2) ndarray
        The gust per simulation step [N], ``sum |d|^2 step = 1``.
    gains : (runs,) ndarray
        The linear prediction of ``||delta_E(T)||`` [m] for that gust.
    """
    A, B, C, D = model.A, model.B, model.C, model.D
    w1, w2, wd = slice(0, 4), slice(4, 8), slice(8 + LINK, 10 + LINK)
    v1, v2, ve = slice(0, 4), slice(4, 8), slice(8 + LINK, 10 + LINK)
    if np.any(D[:8, :8]):
        raise ValueError("the linearized model has feedthrough from w to v: not supported")
    runs = leader.runs
    n = A.shape[0]
    half = n // 2
    size = n + 2 * MAX_ORDER
    closed = np.zeros((runs, size, size))
    closed[:, :n, :n] = A
    for delta, w, v, at in ((leader, w1, v1, n), (follower, w2, v2, n + MAX_ORDER)):
        xi = slice(at, at + MAX_ORDER)
        closed[:, :n, :n] += B[:, w] @ delta.D @ C[v]
        closed[:, :n, xi] = B[:, w] @ delta.C
        closed[:, xi, :n] = delta.B @ C[v]
        closed[:, xi, xi] = delta.A
    B_d = np.zeros((size, 2))
    B_d[:n] = B[:, wd]
    C_leader = np.zeros((2, size))
    C_follower = np.zeros((2, size))
    C_leader[:, :half] = C[ve, :half]
    C_follower[:, half:n] = C[ve, half:n]

    steps = round(horizon / step)
    hold = max(1, round(hold / step))
    intervals = -(-steps // hold)
    dt = hold * step
    lengths = np.minimum(hold, steps - np.arange(intervals) * hold) * step
    E = sla.expm(closed * dt)  # (runs, size, size)
    kernel = np.zeros((runs, intervals, 2, 2))
    # Leader part at T - s = midpoints[j]: C_1 e^{A m_j} B_d, stepped by E.
    state = sla.expm(closed * (0.5 * dt)) @ B_d
    for j in range(intervals):
        kernel[:, j] += C_leader @ state
        state = E @ state
    # Follower part at T - tau - s = midpoints[j] - tau (zero while negative).
    delays = np.asarray(delays, dtype=float)
    first = np.ceil((delays - 0.5 * dt) / dt).astype(int).clip(0)
    offset = first * dt + 0.5 * dt - delays  # in [0, dt)
    state = sla.expm(closed * offset[:, None, None]) @ B_d
    rows = np.arange(runs)
    for j in range(intervals):
        active = first <= j
        kernel[rows[active], j] += C_follower @ state[active]
        state[active] = E[active] @ state[active]
    # Interval j counts back from T: it covers forward steps ending at T - j * dt.
    gram = np.einsum("rjab,rjcb,j->rac", kernel, kernel, lengths)
    values, vectors = np.linalg.eigh(gram)
    gains = np.sqrt(np.maximum(values[:, -1], 0.0))
    top = vectors[:, :, -1]  # (runs, 2)
    d = np.einsum("rjab,ra->rjb", kernel, top)  # (runs, intervals, 2), reversed time
    forces = np.zeros((runs, steps, 2))
    for j in range(intervals):
        end = steps - j * hold
        forces[:, max(0, end - hold) : end] = d[:, j, None, :]
    energy = np.sum(forces**2, axis=(1, 2)) * step
    forces /= np.sqrt(np.where(energy > 0, energy, 1.0))[:, None, None]
    return forces, gains
