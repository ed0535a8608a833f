r"""Integral quadratic constraints for the uncertainty blocks.

Every IQC here is *hard*: for every horizon T and every signal v with zero filter state,

.. math:: \int_0^T z^\top M z \, dt \ge 0, \qquad z = \Psi \begin{bmatrix} v \\ w \end{bmatrix},
          \quad w = \Delta v,

and ``M`` is linear in its parameters: ``M = sum_j sum_ab X_j[a, b] E_j[a, b]`` with each
``X_j`` positive semidefinite (a 1x1 ``X_j`` is a nonnegative scalar).

* Dynamic LTI, ``||Delta||_inf <= b``: ``Psi = diag(D ⊗ I_nv, D ⊗ I_nw)`` with the basis
  ``D = [1, 1/(s-p), ..., 1/(s-p)^a]^T`` and ``M = diag(b^2 X ⊗ I_nv, -X ⊗ I_nw)``.
* Delay deviation ``S_tau = e^{-s tau} - 1``, ``tau in [0, tau_max]``, per channel j:
  (i) cover: ``z = [phi D v_j; D w_j]``, ``M = diag(X_j, -X_j)`` where ``|phi(jw)|`` covers
  ``max_tau |e^{-jw tau} - 1|``; (ii) non-expansiveness: ``z = [v_j; w_j]``,
  ``M = -lambda_j [[0, 1], [1, 1]]`` (over [0, T], ``int 2 v w + w^2 = -int_{T-tau}^T v^2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .statespace import Realization, append, kron_eye, series, stack_outputs, static
from .uncertainty import DelayUncertainty, DynamicUncertainty

#: Gain of the first-order cover k tau s / (tau s + 1); 2.1030 is the smallest that covers.
FIRST_ORDER_COVER_GAIN = 2.1030


@dataclass(frozen=True, eq=False)
class IQC:
    """An IQC ``(Psi, M)`` for one block (or several, combined).

    Attributes
    ----------
    filter : Realization
        ``Psi``, with input ``[v; w]`` of size ``inputs + outputs`` of the block(s) and
        output ``z`` of size ``nz``.
    parameters : tuple of (m_j, m_j, nz, nz) ndarray
        Basis tensors ``E_j``: ``M = sum_j tensordot(X_j, E_j)``, each ``X_j`` (m_j, m_j) PSD.
    labels : tuple of str
        A readable name per parameter matrix, e.g. ``"block[0].X"``.
    owners : tuple of int
        Index of the uncertainty block each parameter matrix belongs to.
    """

    filter: Realization
    parameters: tuple[np.ndarray, ...]
    labels: tuple[str, ...]
    owners: tuple[int, ...] = ()

    def __post_init__(self):
        if not self.owners:
            object.__setattr__(self, "owners", (0,) * len(self.parameters))

    @property
    def sizes(self) -> tuple[int, ...]:
        return tuple(e.shape[0] for e in self.parameters)

    def multiplier(self, matrices) -> np.ndarray:
        """``M`` for parameter matrices ``X_j``; returns an (nz, nz) symmetric ndarray."""
        nz = self.filter.outputs
        M = np.zeros((nz, nz))
        for X, basis in zip(matrices, self.parameters, strict=True):
            M += np.tensordot(X, basis, axes=2)
        return 0.5 * (M + M.T)


def basis_filter(order: int, pole: float) -> Realization:
    """``D(s) = [1, 1/(s-p), ..., 1/(s-p)^order]^T`` (one input, order + 1 outputs)."""
    A = pole * np.eye(order) + np.eye(order, k=-1)
    B = np.zeros((order, 1))
    if order:
        B[0, 0] = 1.0
    C = np.vstack([np.zeros((1, order)), np.eye(order)])
    D = np.zeros((order + 1, 1))
    D[0, 0] = 1.0
    return Realization(A, B, C, D)


def delay_cover(max_delay: float, kind: str) -> Realization:
    """Stable ``phi`` with ``|phi(jw)| >= max_{tau <= max_delay} |e^{-jw tau} - 1|``.

    ``"first"``: ``k tau s / (tau s + 1)``, k = 2.1030. ``"second"``:
    ``2 tau s (tau s + sqrt(12.5)) / ((tau s)^2 + a tau s + b)``, b = sqrt(50), a = sqrt(2b + 6.5).
    Realized in time-scaled coordinates (``A = A_1 / tau``, ``B = B_1 / tau`` with O(1) entries
    for the normalized ``phi(s tau)``), so that short delays give no badly scaled matrices.
    """
    if not max_delay > 0:
        raise ValueError(f"max_delay must be > 0 for a delay cover; got {max_delay}")
    tau = max_delay
    if kind == "first":
        k = FIRST_ORDER_COVER_GAIN
        return Realization([[-1.0 / tau]], [[1.0 / tau]], [[-k]], [[k]])
    c = math.sqrt(12.5)
    b = math.sqrt(50.0)
    a = math.sqrt(2.0 * b + 6.5)
    A = np.array([[0.0, 1.0], [-b, -a]]) / tau
    B = np.array([[0.0], [1.0]]) / tau
    C = [[-2.0 * b, 2.0 * (c - a)]]
    return Realization(A, B, C, [[2.0]])


def _unit(n: int, i: int, j: int) -> np.ndarray:
    E = np.zeros((n, n))
    E[i, j] = 1.0
    return E


def dynamic_iqc(block: DynamicUncertainty) -> IQC:
    """The IQC of a full-block LTI uncertainty (see the module docstring)."""
    basis = basis_filter(block.basis_order, block.pole)
    nv, nw, m = block.inputs, block.outputs, block.basis_order + 1
    psi = append(kron_eye(basis, nv), kron_eye(basis, nw))
    tensor = np.zeros((m, m, m * (nv + nw), m * (nv + nw)))
    for a in range(m):
        for b in range(m):
            tensor[a, b] = sla.block_diag(
                block.bound**2 * np.kron(_unit(m, a, b), np.eye(nv)),
                -np.kron(_unit(m, a, b), np.eye(nw)),
            )
    return IQC(psi, (tensor,), ("X",))


def delay_iqc(block: DelayUncertainty) -> IQC:
    """The IQC of a shared uncertain delay on ``channels`` signals (see the module docstring)."""
    if block.is_trivial:
        raise ValueError(
            "a DelayUncertainty with max_delay 0 has no IQC (w = 0); analyses drop such blocks"
        )
    c = block.channels
    m = block.basis_order + 1
    basis = basis_filter(block.basis_order, block.pole)
    cover = delay_cover(block.max_delay, block.cover)
    z_cover = append(kron_eye(series(cover, basis), c), kron_eye(basis, c))
    filters = [z_cover]
    if block.nonexpansive:
        filters.append(static(np.eye(2 * c)))
    psi = stack_outputs(*filters)
    nz = psi.outputs
    parameters, labels = [], []
    for j in range(c):
        tensor = np.zeros((m, m, nz, nz))
        channel = _unit(c, j, j)
        for a in range(m):
            for b in range(m):
                tensor[a, b, : 2 * m * c, : 2 * m * c] = sla.block_diag(
                    np.kron(_unit(m, a, b), channel), -np.kron(_unit(m, a, b), channel)
                )
        parameters.append(tensor)
        labels.append(f"X[{j}]")
    if block.nonexpansive:
        offset = 2 * m * c
        for j in range(c):
            tensor = np.zeros((1, 1, nz, nz))
            v, w = offset + j, offset + c + j
            tensor[0, 0, v, w] = tensor[0, 0, w, v] = -1.0
            tensor[0, 0, w, w] = -1.0
            parameters.append(tensor)
            labels.append(f"lambda[{j}]")
    return IQC(psi, tuple(parameters), tuple(labels))


def block_iqc(block) -> IQC:
    """The default IQC of a block."""
    if isinstance(block, DynamicUncertainty):
        return dynamic_iqc(block)
    if isinstance(block, DelayUncertainty):
        return delay_iqc(block)
    raise TypeError(f"blocks must be DynamicUncertainty or DelayUncertainty; got {block!r}")


def combine(iqcs, sizes) -> IQC:
    """Block-diagonal combination of per-block IQCs into one on the stacked ``[v; w]``.

    Parameters
    ----------
    iqcs : sequence of IQC
        One per block, each with input ``[v_k; w_k]``.
    sizes : sequence of (int, int)
        ``(inputs, outputs)`` of each block, i.e. the sizes of ``v_k`` and ``w_k``.

    Returns
    -------
    IQC
        Input ``[v_1; ...; v_K; w_1; ...; w_K]``; parameters concatenated in block order.
    """
    nv = sum(s[0] for s in sizes)
    nw = sum(s[1] for s in sizes)
    selections = []
    v_at, w_at = 0, nv
    for n_in, n_out in sizes:
        sel = np.zeros((n_in + n_out, nv + nw))
        sel[:n_in, v_at : v_at + n_in] = np.eye(n_in)
        sel[n_in:, w_at : w_at + n_out] = np.eye(n_out)
        selections.append(sel)
        v_at += n_in
        w_at += n_out
    psi = append(*[q.filter for q in iqcs]) if iqcs else static(np.zeros((0, nv + nw)))
    selection = np.vstack(selections) if selections else np.zeros((0, nv + nw))
    psi = Realization(psi.A, psi.B @ selection, psi.C, psi.D @ selection)
    nz = psi.outputs
    parameters, labels, owners = [], [], []
    z_at = 0
    for k, q in enumerate(iqcs):
        nz_k = q.filter.outputs
        for tensor, label in zip(q.parameters, q.labels, strict=True):
            m = tensor.shape[0]
            full = np.zeros((m, m, nz, nz))
            full[:, :, z_at : z_at + nz_k, z_at : z_at + nz_k] = tensor
            parameters.append(full)
            labels.append(f"block[{k}].{label}")
            owners.append(k)
        z_at += nz_k
    return IQC(psi, tuple(parameters), tuple(labels), tuple(owners))
