"""Cuts: affine minorants of gamma*(p)^2 from input signals (see
:mod:`lfexplorer.engine._cutting_plane`).

For any input ``u = (w, d)`` of the extended system from zero state, the dissipation
functional ``a(u) + p . b(u) - gamma^2 c(u)`` is affine in the multiplier parameters p, so
``(a + p . b) / c <= gamma*(p)^2``: every signal gives a valid cut, whatever its accuracy as an
extremal. :func:`signal_cut` computes it for one time-invariant extended system,
:func:`piecewise_signal_cut` for a signal that runs through the segments of a piecewise one;
:func:`r_cuts` gives the cuts of the necessary condition ``R < 0``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from ._cutting_plane import Cut, RawCoordinates
from .extended import ExtendedSystem


def signal_cut(
    extended: ExtendedSystem,
    raw: RawCoordinates,
    t,
    u,
    *,
    with_disturbance: bool,
    performance: bool = True,
) -> Cut:
    """The affine minorant ``(a + p . b) / c`` of gamma*(p)^2 given by one input signal.

    The input is zero before ``t[0]`` and linear between the grid points. The extended system
    is simulated exactly from zero state at ``t[0]``, and the integrals ``Z = int z z^T``,
    ``int |d|^2`` and ``int |e|^2`` are exact too (Van Loan): the cut is valid whatever the
    accuracy of the signal as an extremal.
    """
    return piecewise_signal_cut(
        [(extended, t, u)], raw, with_disturbance=with_disturbance, performance=performance
    )


def piecewise_signal_cut(
    pieces, raw: RawCoordinates, *, with_disturbance: bool, performance: bool = True
) -> Cut:
    """:func:`signal_cut` of a signal through consecutive segments.

    Parameters
    ----------
    pieces : sequence of (ExtendedSystem, (N,) array, (N, m) array)
        Each segment's extended system (in time order, to the end of the horizon) with the
        signal on its own grid; the state is continuous from one piece to the next, the first
        starts from zero state, and the terminal measure is read with the last one's ``C2``.
    """
    n = pieces[0][0].states
    x = np.zeros(n)
    Z, c, a = 0.0, 0.0, 0.0
    for extended, t, u in pieces:
        Z_j, c_j, e_j, x = _integrals(extended, t, u, x, with_disturbance)
        Z, c, a = Z + Z_j, c + c_j, a + e_j
    last = pieces[-1][0]
    if not performance:
        a = 0.0
    elif last.measure == "terminal":
        e = last.C2 @ x
        a = float(e @ e)
    Z = 0.5 * (Z + np.transpose(Z))
    scale = max(abs(a), c, float(np.abs(Z).max(initial=0.0)), 1e-300)
    return Cut(a / scale, raw.coefficients(Z) / scale, c / scale)


def _integrals(extended: ExtendedSystem, t, u, x0: np.ndarray, with_disturbance: bool):
    """``(int z z^T, int |d|^2, int |e|^2, x(t[-1]))`` of the first-order-hold input u on the
    grid t from state ``x0`` at ``t[0]`` (``int |e|^2`` is 0 for the terminal measure)."""
    nw = extended.n_w
    if with_disturbance:
        B, D1, D2 = extended.B, extended.D1, extended.D2
    else:
        B, D1, D2 = extended.B[:, :nw], extended.D1[:, :nw], extended.D2[:, :nw]
    n, m = B.shape
    # Augmented state zeta = [x; u; r] with u' = r on each interval (first-order hold).
    augmented = np.zeros((n + 2 * m, n + 2 * m))
    augmented[:n, :n] = extended.A
    augmented[:n, n : n + m] = B
    augmented[n : n + m, n + m :] = np.eye(m)
    dt = np.diff(t)
    x = np.array(x0, dtype=float)
    W = np.zeros((n + 2 * m, n + 2 * m))
    groups = {}
    for k, step in enumerate(dt):
        if step > 0:
            groups.setdefault(round(float(step), 12), []).append(k)
    propagators = {key: sla.expm(augmented * key) for key in groups}
    starts = np.zeros((dt.size, n + 2 * m))
    for k, step in enumerate(dt):
        if step <= 0:
            continue
        rate = (u[k + 1] - u[k]) / step
        zeta = np.concatenate([x, u[k], rate])
        starts[k] = zeta
        x = (propagators[round(float(step), 12)] @ zeta)[:n]
    for key, members in groups.items():
        Y = starts[members].T @ starts[members]
        # Van Loan: expm([[-A, Y], [0, A^T]] h) = [[., F12], [0, F22]], int = F22^T F12.
        size = n + 2 * m
        block = np.zeros((2 * size, 2 * size))
        block[:size, :size] = -augmented
        block[:size, size:] = Y
        block[size:, size:] = augmented.T
        E = sla.expm(block * key)
        W += E[size:, size:].T @ E[:size, size:]
    W = 0.5 * (W + W.T)
    C_z = np.hstack([extended.C1, D1, np.zeros((D1.shape[0], m))])
    Z = C_z @ W @ C_z.T
    c = 0.0
    if with_disturbance:
        C_d = np.zeros((extended.n_d, n + 2 * m))
        C_d[:, n + nw : n + m] = np.eye(extended.n_d)
        c = float(np.trace(C_d @ W @ C_d.T))
    energy = 0.0
    if extended.measure == "energy":
        C_e = np.hstack([extended.C2, D2, np.zeros((D2.shape[0], m))])
        energy = float(np.trace(C_e @ W @ C_e.T))
    return Z, c, energy, x


def r_matrix(extended: ExtendedSystem, M: np.ndarray, level):
    """``(R, D1, D2)`` of the condition ``R < 0`` at ``level``; ``level=None``: the w-part of
    R (it does not depend on gamma) with the w-columns of D1 and D2."""
    if level is None:
        nw = extended.n_w
        return extended.cost(M, 0.0, disturbance=False)[2], extended.D1[:, :nw], extended.D2[:, :nw]
    return extended.cost(M, level)[2], extended.D1, extended.D2


def r_cuts(extended: ExtendedSystem, raw: RawCoordinates, M: np.ndarray, level) -> list[Cut]:
    """R(p, gamma) < 0 is necessary: a cut along every eigenvector v of R that is not
    clearly negative (one LP step then fixes all offending directions at once).

    ``level=None`` uses the w-part of R alone (it does not depend on gamma).
    """
    nw = extended.n_w
    R, D1, D2 = r_matrix(extended, M, level)
    values, vectors = np.linalg.eigh(R)
    threshold = -1e-6 * float(np.abs(values).max(initial=0.0))
    cuts = []
    for value, v in zip(values, vectors.T, strict=True):
        if value < threshold and cuts:
            continue
        z = D1 @ v
        a = float(np.sum((D2 @ v) ** 2)) if extended.measure == "energy" else 0.0
        c = float(np.sum(v[nw:] ** 2)) if level is not None else 0.0
        cuts.append(Cut(a, raw.coefficients(np.outer(z, z)), c if c > 1e-9 else 0.0))
    return cuts
