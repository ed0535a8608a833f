"""Well-conditioned coordinates for positive semidefinite multiplier parameters.

Each ``X_j`` (m x m) is written ``X = diag(e^s) C diag(e^s)`` with ``s`` the m log-scales and
``C`` a correlation matrix ``L L^T`` whose lower-triangular factor has unit rows built from
m(m-1)/2 unconstrained numbers. Every real vector maps to a positive definite X, so the
constraints X >= 0 (and lambda >= 0 for 1 x 1 parameters) hold by construction, and entries
that span decades with correlations near +-1 stay well scaled for a derivative-free optimizer.
"""

from __future__ import annotations

import numpy as np


class Coordinates:
    """Map between a flat vector ``theta`` and the list of PSD matrices ``X_j``.

    Parameters
    ----------
    sizes : sequence of int
        ``m_j`` of each parameter matrix.
    """

    def __init__(self, sizes):
        self.sizes = tuple(int(m) for m in sizes)
        self._slices = []
        at = 0
        for m in self.sizes:
            count = m + m * (m - 1) // 2
            self._slices.append(slice(at, at + count))
            at += count
        self.dimension = at

    def matrices(self, theta: np.ndarray) -> list[np.ndarray]:
        out = []
        for m, part in zip(self.sizes, self._slices, strict=True):
            values = theta[part]
            scales = np.exp(values[:m])
            L = np.eye(m)
            L[np.tril_indices(m, -1)] = values[m:]
            L /= np.linalg.norm(L, axis=1, keepdims=True)
            C = L @ L.T
            out.append(scales[:, None] * C * scales[None, :])
        return out
