r"""Each sampled member's own worst-case gust, from the linearized loop.

For one member (Delta_0 .. Delta_{N-1}, tau_1 .. tau_{N-1}) the linearized formation maps a
gust d to the observed follower m's ``delta_E(T) = int_0^T K(s) d(s) ds`` with the kernel
``K(s) = C_p e^{A (T - c_p - s)} B_d + C_m e^{A (T - c_m - s)} B_d`` (each term only where its
exponent's time is positive): ``A`` is the undelayed formation closed with its sampled
uncertainties, ``C_p`` and ``C_m`` pick the parts of delta_E on the states of m's parent p and
of m, and ``c_p``, ``c_m`` are their cumulative delays (a pair: ``c_p = 0``, ``c_m = tau``; see
:mod:`lfexplorer.uav.batch` for why the delays are time shifts). Only the vehicles on the path
from the leader to m enter ``A``. Among gusts held constant over intervals of ``hold`` seconds
with ``||d||_2 = 1``, the largest ``||delta_E(T)||`` is ``sqrt(lambda_max(sum_k K_k K_k^T
dt))`` and is reached by ``d_k = K_k^T u / gain``, ``u`` the top eigenvector (``K_k`` the kernel
at the interval's midpoint, ``dt`` its length). All runs of a batch are handled together.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from ..sampling import MAX_ORDER
from .dynamics import STATES

#: Default length [s] of the intervals over which a worst-case gust is held constant.
HOLD = 0.05


def member_worst_gusts(model, deltas, delays, *, formation, observed, horizon, step, hold=HOLD):
    """Worst-case unit-energy gusts of the linearized loop for every member of a batch.

    Parameters
    ----------
    model : LinearFormation
        From :meth:`Scenario.linearize` (its ``channels`` give the input/output layout).
    deltas : sequence of N DeltaSamples
        The vehicles' sampled uncertainties, the leader's first.
    delays : (runs, N - 1) ndarray
        Link delays [s] (a pair also takes (runs,)).
    formation : Formation
    observed : int
        The follower whose deviation ``model`` outputs as ``e``.
    horizon, step : float
        T [s] and the simulation step [s].
    hold : float
        The gust is held constant over intervals of about this length [s] (whole steps).

    Returns
    -------
    forces : (runs, S, 2) ndarray
        The gust per simulation step [N], ``sum |d|^2 step = 1``.
    gains : (runs,) ndarray
        The linear prediction of ``||delta_E(T)||`` [m] for that gust.
    """
    A, B, C, D = model.A, model.B, model.C, model.D
    io = model.channels
    dynamic = slice(0, io.w[-1].stop)
    if np.any(D[dynamic, dynamic]):
        raise ValueError("the linearized model has feedthrough from w to v: not supported")
    delays = np.asarray(delays, dtype=float)
    if delays.ndim == 1:
        delays = delays[:, None]
    path = formation.path(observed)
    rows = np.concatenate([np.arange(io.states(i).start, io.states(i).stop) for i in path])
    n = rows.size
    runs = deltas[0].runs
    size = n + len(path) * MAX_ORDER
    closed = np.zeros((runs, size, size))
    closed[:, :n, :n] = A[np.ix_(rows, rows)]
    for at, vehicle in enumerate(path):
        delta, w, v = deltas[vehicle], io.w[vehicle], io.v[vehicle]
        xi = slice(n + at * MAX_ORDER, n + (at + 1) * MAX_ORDER)
        closed[:, :n, :n] += B[rows, w] @ delta.D @ C[v][:, rows]
        closed[:, :n, xi] = B[rows, w] @ delta.C
        closed[:, xi, :n] = delta.B @ C[v][:, rows]
        closed[:, xi, xi] = delta.A
    B_d = np.zeros((size, 2))
    B_d[:n] = B[rows, io.d]
    lags = formation.cumulative_delays(delays)
    parts = []
    for at in (len(path) - 2, len(path) - 1):  # the parent's part, then the observed one's
        part = np.zeros((2, size))
        part[:, at * STATES : (at + 1) * STATES] = C[io.e, io.states(path[at])]
        parts.append((part, lags[:, path[at]]))

    steps = round(horizon / step)
    hold = max(1, round(hold / step))
    intervals = -(-steps // hold)
    dt = hold * step
    lengths = np.minimum(hold, steps - np.arange(intervals) * hold) * step
    E = sla.expm(closed * dt)  # (runs, size, size)
    kernel = np.zeros((runs, intervals, 2, 2))
    every = np.arange(runs)
    for part, lag in parts:
        if not np.any(lag):
            # Undelayed part at T - s = midpoints[j]: C e^{A m_j} B_d, stepped by E.
            state = sla.expm(closed * (0.5 * dt)) @ B_d
            for j in range(intervals):
                kernel[:, j] += part @ state
                state = E @ state
            continue
        # Delayed part at T - c - s = midpoints[j] - c (zero while negative).
        first = np.ceil((lag - 0.5 * dt) / dt).astype(int).clip(0)
        offset = first * dt + 0.5 * dt - lag  # in [0, dt)
        state = sla.expm(closed * offset[:, None, None]) @ B_d
        for j in range(intervals):
            active = first <= j
            kernel[every[active], j] += part @ state[active]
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
