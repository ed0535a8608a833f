r"""The extended system (nominal system with the IQC filter attached) and its dissipation data.

With ``u = [w; d]`` and state ``xi = [x; x_Psi]``::

    xi' = A xi + B u,    z = C1 xi + D1 u,    e = C2 xi + D2 u.

For a multiplier ``M`` and a level ``gamma`` the dissipation condition asks that
``J = |e(T)|^2 + int_0^T (z^T M z - gamma^2 |d|^2) dt`` (terminal) or
``J = int_0^T (|e|^2 + z^T M z - gamma^2 |d|^2) dt`` (energy) be negative for every nonzero u
from zero state. That holds when ``R < 0`` and the RDE of :mod:`lfexplorer.engine.riccati` with

    F = A - B R^{-1} S^T,  G = -B R^{-1} B^T,  Q = Qbar - S R^{-1} S^T

has no escape on [0, T]; then the worst-case gain is below gamma.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import choice
from .iqc import IQC, block_iqc, combine
from .riccati import RiccatiData
from .system import UncertainSystem

MEASURES = ("terminal", "energy")


def check_measure(system: UncertainSystem, measure, *, where: str = "") -> str:
    """``measure`` after checking it is known and, for "terminal", that ``system`` has no
    feedthrough to e (``where`` names the system in the message, e.g. "on the last segment")."""
    choice("measure", measure, MEASURES)
    if measure == "terminal":
        feedthrough = np.hstack([system.D_ew, system.D_ed])
        if np.any(feedthrough != 0):
            raise ValueError(
                f"measure='terminal' needs no feedthrough to e{where} (D_ew = 0 and D_ed = 0, "
                f"the rows of D for e); max |entry| is {np.abs(feedthrough).max():g}. "
                "Use measure='energy' or remove the feedthrough."
            )
    return measure


@dataclass(frozen=True, eq=False)
class ExtendedSystem:
    """Matrices of the extended system for one uncertain system and its combined IQC.

    Attributes
    ----------
    A : (n, n) ndarray
        ``n`` = plant states + filter states.
    B : (n, n_w + n_d) ndarray
    C1, D1 : ndarray
        Map to the IQC output z, shapes (n_z, n) and (n_z, n_w + n_d).
    C2, D2 : ndarray
        Map to the performance output e, shapes (n_e, n) and (n_e, n_w + n_d).
    n_w, n_d : int
    iqc : IQC
    measure : {"terminal", "energy"}
    """

    A: np.ndarray
    B: np.ndarray
    C1: np.ndarray
    D1: np.ndarray
    C2: np.ndarray
    D2: np.ndarray
    n_w: int
    n_d: int
    iqc: IQC
    measure: str

    @classmethod
    def build(cls, system: UncertainSystem, measure: str) -> ExtendedSystem:
        sizes = [(b.inputs, b.outputs) for b in system.blocks]
        iqc = combine([block_iqc(b) for b in system.blocks], sizes)
        psi = iqc.filter
        nx, nf = system.states, psi.states
        nv, nw, nd = system.n_v, system.n_w, system.n_d
        B_psi_v, B_psi_w = psi.B[:, :nv], psi.B[:, nv:]
        D_psi_v, D_psi_w = psi.D[:, :nv], psi.D[:, nv:]
        A = np.block([[system.A, np.zeros((nx, nf))], [B_psi_v @ system.C_v, psi.A]])
        B = np.block(
            [
                [system.B_w, system.B_d],
                [B_psi_v @ system.D_vw + B_psi_w, B_psi_v @ system.D_vd],
            ]
        )
        C1 = np.hstack([D_psi_v @ system.C_v, psi.C])
        D1 = np.hstack([D_psi_v @ system.D_vw + D_psi_w, D_psi_v @ system.D_vd])
        C2 = np.hstack([system.C_e, np.zeros((system.n_e, nf))])
        D2 = np.hstack([system.D_ew, system.D_ed])
        return cls(A, B, C1, D1, C2, D2, nw, nd, iqc, measure)

    @property
    def states(self) -> int:
        return self.A.shape[0]

    def cost(
        self, M: np.ndarray, gamma: float, *, disturbance: bool = True, performance: bool = True
    ):
        """Cost matrices ``(Qbar, S, R, B, P_T)`` of the dissipation functional.

        ``disturbance=False`` drops the d channel (gamma is then irrelevant): the RDE exists
        iff ``J(w, d=0) < 0`` for every nonzero w, necessary for any finite bound.
        ``performance=False`` also drops e: existence then means robust stability certified by
        M alone, independent of the scale of M.
        """
        nw = self.n_w
        B, D1, D2 = (
            (self.B, self.D1, self.D2)
            if disturbance
            else (self.B[:, :nw], self.D1[:, :nw], self.D2[:, :nw])
        )
        Qbar = self.C1.T @ M @ self.C1
        S = self.C1.T @ M @ D1
        R = D1.T @ M @ D1
        n = self.states
        P_T = np.zeros((n, n))
        if disturbance:
            R[nw:, nw:] -= gamma**2 * np.eye(self.n_d)
        if performance:
            if self.measure == "energy":
                Qbar = Qbar + self.C2.T @ self.C2
                S = S + self.C2.T @ D2
                R = R + D2.T @ D2
            else:
                P_T = self.C2.T @ self.C2
        return Qbar, S, 0.5 * (R + R.T), B, P_T

    def riccati_data(
        self, M: np.ndarray, gamma: float, *, disturbance: bool = True, performance: bool = True
    ) -> RiccatiData | None:
        """RDE data for ``(M, gamma)``, or None when ``R`` is not negative definite."""
        Qbar, S, R, B, P_T = self.cost(M, gamma, disturbance=disturbance, performance=performance)
        try:
            L = np.linalg.cholesky(-R)
        except np.linalg.LinAlgError:
            return None
        # R^{-1} = -(L L^T)^{-1}; use triangular solves for B R^{-1} and S R^{-1}.
        BL = np.linalg.solve(L, B.T).T  # B L^{-T}
        SL = np.linalg.solve(L, S.T).T  # S L^{-T}
        F = self.A + BL @ SL.T
        G = BL @ BL.T
        Q = Qbar + SL @ SL.T
        return RiccatiData(F, 0.5 * (G + G.T), 0.5 * (Q + Q.T), P_T)

    def gamma_floor(self, M: np.ndarray) -> float:
        """Smallest gamma with ``R < 0`` (nan if the w-part of R is not negative definite)."""
        Qbar, S, R, B, P_T = self.cost(M, 0.0)
        nw = self.n_w
        Rww, Rwd, Rdd = R[:nw, :nw], R[:nw, nw:], R[nw:, nw:]
        if nw:
            if np.linalg.eigvalsh(Rww).max() >= 0:
                return float("nan")
            Rdd = Rdd - Rwd.T @ np.linalg.solve(Rww, Rwd)
        return float(np.sqrt(max(0.0, np.linalg.eigvalsh(0.5 * (Rdd + Rdd.T)).max())))

    def feedback(
        self, M: np.ndarray, gamma: float, *, disturbance: bool = True, performance: bool = True
    ):
        """``(K_x, K_p)`` with the maximizing input ``u = K_x xi + K_p lambda``, lambda = P xi."""
        Qbar, S, R, B, P_T = self.cost(M, gamma, disturbance=disturbance, performance=performance)
        return -np.linalg.solve(R, S.T), -np.linalg.solve(R, B.T)
