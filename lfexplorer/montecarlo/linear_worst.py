r"""Each sampled member's own worst-case gust, from the linearized loop.

For one member (Delta_0 .. Delta_{N-1}, tau_1 .. tau_{N-1}) the linearized formation maps a
gust d to the observed follower m's ``delta_E(T) = int_0^T K(s) d(s) ds`` with the kernel
``K(s) = C_p e^{A (T - c_p - s)} B_d + C_m e^{A (T - c_m - s)} B_d`` (each term only where its
exponent's time is positive): ``A`` is the undelayed formation closed with its sampled
uncertainties, ``C_p`` and ``C_m`` pick the parts of delta_E on the states of m's parent p and
of m, and ``c_p``, ``c_m`` are their cumulative delays (a pair: ``c_p = 0``, ``c_m = tau``; see
:mod:`lfexplorer.formation.uav.batch` for why the delays are time shifts). Only the vehicles on the
path from the leader to m enter ``A``. Among gusts held constant over intervals of ``hold`` seconds
with ``||d||_2 = 1``, the largest ``||delta_E(T)||`` is ``sqrt(lambda_max(sum_k K_k K_k^T
dt))`` and is reached by ``d_k = K_k^T u / gain``, ``u`` the top eigenvector (``K_k`` the kernel
at the interval's midpoint, ``dt`` its length). All runs of a batch are handled together: a
delayed part's kernel at ``T - c - s`` is ``(C e^{A offset}) E^i B_d`` with ``E = e^{A dt}``
(the matrices commute), so both parts apply their rows to the same powers ``E^i B_d``, which
are computed by doubling and then 32 at a time (a few large matrix products per batch).
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg as sla

from .sampling import MAX_ORDER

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
    forces : (runs, S, 2) or (runs, S, N, 2) ndarray
        The gust per simulation step [N], ``sum |d|^2 step = 1``: on the leader, or (the
        model's wind on every vehicle) on each vehicle, in real time (zero off the path).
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
    lags = formation.cumulative_delays(delays)
    parts = []
    for at in (len(path) - 2, len(path) - 1):  # the parent's part, then the observed one's
        part = np.zeros((2, size))
        part[:, at * io.width : (at + 1) * io.width] = C[io.e, io.states(path[at])]
        parts.append((part, at))
    # The gusts: the leader's, or (wind on every vehicle) each vehicle's on the path.
    sources = [0] if io.gusts == 1 else list(range(len(path)))

    steps = round(horizon / step)
    hold = max(1, round(hold / step))
    intervals = -(-steps // hold)
    dt = hold * step
    lengths = np.minimum(hold, steps - np.arange(intervals) * hold) * step
    half = sla.expm(closed * (0.5 * dt))  # (runs, size, size)
    E = half @ half
    kernels = []
    for source in sources:
        B_d = np.zeros((size, 2))
        B_d[:n] = B[rows, io.gust(path[source])]
        # A gust on vehicle j reaches part k's read-out T - c_k from real time s through
        # e^{A (T - s - (c_k - c_j))} (nothing when j is neither k nor ahead of it).
        reached = [(part, at) for part, at in parts if at >= source]
        lag = [lags[:, path[at]] - lags[:, path[source]] for _, at in reached]
        kernels.append(_kernel(closed, half, E, B_d, [p for p, _ in reached], lag, intervals, dt))
    kernel = np.concatenate(kernels, axis=3)  # (runs, intervals, 2, 2 per gust)
    # Interval j counts back from T: it covers forward steps ending at T - j dt.
    weighted = (kernel * np.sqrt(lengths)[:, None, None]).transpose(0, 2, 1, 3)
    weighted = weighted.reshape(runs, 2, -1)
    gram = weighted @ weighted.transpose(0, 2, 1)  # sum_j K_j K_j^T dt_j, (runs, 2, 2)
    values, vectors = np.linalg.eigh(gram)
    gains = np.sqrt(np.maximum(values[:, -1], 0.0))
    top = vectors[:, :, -1]  # (runs, 2)
    d = (top[:, None, None, :] @ kernel)[:, :, 0]  # K_j^T u, (runs, intervals, 2 per gust)
    # Interval j covers the steps ending at T - j dt: repeat, cut to the horizon, reverse.
    forces = np.ascontiguousarray(np.repeat(d, hold, axis=1)[:, steps - 1 :: -1])
    energy = np.sum(forces**2, axis=(1, 2)) * step
    forces /= np.sqrt(np.where(energy > 0, energy, 1.0))[:, None, None]
    if io.gusts == 1:
        return forces, gains
    every = np.zeros((runs, steps, io.gusts, 2))
    every[:, :, list(path)] = forces.reshape(runs, steps, len(path), 2)
    return every, gains


def _kernel(closed, half, E, B_d, parts, lags, intervals: int, dt: float) -> np.ndarray:
    """(runs, intervals, 2, 2) one gust's kernel on the read-out: the sum over ``parts`` (2,
    size) of each part's kernel at ``T - s = midpoint_j - lag`` (zero while negative).

    That is ``part e^{A (offset + i dt)} B_d`` for ``i = j - first >= 0``, offset in [0, dt)
    (no lag: dt / 2 for every run): ``(part e^{A offset})`` applied to the powers ``E^i B_d``
    of ``E = e^{A dt}``.
    """
    runs = closed.shape[0]
    outputs, firsts = [], []
    for part, lag in zip(parts, lags, strict=True):
        first = np.ceil((lag - 0.5 * dt) / dt).astype(int).clip(0)
        offset = first * dt + 0.5 * dt - lag
        if np.all(offset == 0.5 * dt):
            outputs.append(part @ half)
        else:
            outputs.append(part @ sla.expm(closed * offset[:, None, None]))
        firsts.append(first)
    # (runs, intervals, parts x 2 outputs, 2): part e^{A offset} E^i B_d
    applied = _powers_applied(np.concatenate(outputs, axis=1), E, B_d, intervals)
    kernel = np.zeros((runs, intervals, 2, 2))
    every = np.arange(intervals)
    for at, first in enumerate(firsts):
        values = applied[:, :, 2 * at : 2 * at + 2]  # placed at j = first + i
        if not np.any(first):
            kernel += values
            continue
        shift = every[None, :] - first[:, None]
        shifted = np.take_along_axis(values, shift.clip(0)[:, :, None, None], axis=1)
        kernel += np.where((shift >= 0)[:, :, None, None], shifted, 0.0)
    return kernel


#: Powers of E computed by doubling before they are applied a block at a time.
_BLOCK = 32


def _powers_applied(outputs, E, start, count: int) -> np.ndarray:
    """``outputs_r E_r^i start`` for i = 0 .. count - 1, shape (runs, count, rows, columns),
    from outputs (runs, rows, size), E (runs, size, size) and start (size, columns): the first
    :data:`_BLOCK` powers by doubling, then that block advanced by ``E^_BLOCK`` (large matrix
    products, few numpy calls)."""
    runs, rows, size = outputs.shape
    columns = start.shape[1]
    target = min(_BLOCK, count)
    block, power, have = np.broadcast_to(start, (runs, size, columns)), E, 1
    while have < target:
        block = np.concatenate([block, power @ block], axis=2)
        power = power @ power
        have *= 2
    # block: E^i start for i < have (columns i * columns ...); power: E^have.
    out = np.empty((runs, count, rows, columns))
    for at in range(0, count, have):
        if at:
            block = power @ block
        n = min(have, count - at)
        applied = (outputs @ block[:, :, : n * columns]).reshape(runs, rows, n, columns)
        out[:, at : at + n] = applied.transpose(0, 2, 1, 3)
    return out


def member_gusts(scenario, deltas, delays, step, hold=HOLD):
    """``(forces, gains)``: each member's own worst-case gust on the linearized loop."""
    return member_worst_gusts(
        linearized(scenario),
        deltas,
        delays,
        formation=scenario.formation,
        observed=scenario.observed_follower,
        horizon=scenario.horizon,
        step=step,
        hold=hold,
    )


@functools.lru_cache(maxsize=8)
def linearized(scenario):
    """The scenario's linear model, once per process (every chunk of a study needs it)."""
    return scenario.linearize()
