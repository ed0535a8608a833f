"""Minimal state-space algebra on plain matrices (small filters, no python-control overhead)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla


@dataclass(frozen=True, eq=False)
class Realization:
    """A continuous-time realization ``x' = A x + B u, y = C x + D u``.

    Attributes
    ----------
    A : (n, n) ndarray
    B : (n, m) ndarray
    C : (p, n) ndarray
    D : (p, m) ndarray
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    def __post_init__(self):
        for name in "ABCD":
            array = np.atleast_2d(np.asarray(getattr(self, name), dtype=float))
            object.__setattr__(self, name, array)
        n = self.A.shape[0]
        if self.B.shape[0] != n or self.C.shape[1] != n:
            if n == 0:
                object.__setattr__(self, "B", np.zeros((0, self.D.shape[1])))
                object.__setattr__(self, "C", np.zeros((self.D.shape[0], 0)))
            else:
                raise ValueError("inconsistent realization shapes")

    @property
    def states(self) -> int:
        return self.A.shape[0]

    @property
    def inputs(self) -> int:
        return self.D.shape[1]

    @property
    def outputs(self) -> int:
        return self.D.shape[0]

    def frequency_response(self, omega: np.ndarray) -> np.ndarray:
        """Evaluate ``C (jw I - A)^{-1} B + D``; returns an array of shape (len(omega), p, m)."""
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        n = self.states
        out = np.empty((omega.size, self.outputs, self.inputs), dtype=complex)
        for i, w in enumerate(omega):
            if n:
                out[i] = self.C @ np.linalg.solve(1j * w * np.eye(n) - self.A, self.B) + self.D
            else:
                out[i] = self.D
        return out


def static(gain: np.ndarray) -> Realization:
    gain = np.atleast_2d(np.asarray(gain, dtype=float))
    return Realization(
        np.zeros((0, 0)), np.zeros((0, gain.shape[1])), np.zeros((gain.shape[0], 0)), gain
    )


def series(first: Realization, second: Realization) -> Realization:
    """The cascade ``u -> first -> second -> y``."""
    A = np.block(
        [
            [first.A, np.zeros((first.states, second.states))],
            [second.B @ first.C, second.A],
        ]
    )
    B = np.vstack([first.B, second.B @ first.D])
    C = np.hstack([second.D @ first.C, second.C])
    return Realization(A, B, C, second.D @ first.D)


def kron_eye(system: Realization, copies: int) -> Realization:
    """``system ⊗ I_copies``: the same SISO/MIMO filter applied to each of ``copies`` channels.

    Output index ``(i, j)`` (filter output i, channel j) is stored at ``i * copies + j``.
    """
    eye = np.eye(copies)
    return Realization(
        np.kron(system.A, eye),
        np.kron(system.B, eye),
        np.kron(system.C, eye),
        np.kron(system.D, eye),
    )


def append(*systems: Realization) -> Realization:
    """Block-diagonal combination: inputs and outputs stacked, no coupling."""
    return Realization(
        sla.block_diag(*[s.A for s in systems]) if systems else np.zeros((0, 0)),
        sla.block_diag(*[s.B for s in systems]),
        sla.block_diag(*[s.C for s in systems]),
        sla.block_diag(*[s.D for s in systems]),
    )


def stack_outputs(*systems: Realization) -> Realization:
    """Systems sharing one input, outputs stacked: ``y = [y_1; y_2; ...]``."""
    combined = append(*systems)
    m = systems[0].inputs
    tile = np.vstack([np.eye(m)] * len(systems))
    return Realization(combined.A, combined.B @ tile, combined.C, combined.D @ tile)
