"""Uncertain LTI systems as an upper LFT of a nominal system and uncertainty blocks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import finite_matrix
from .uncertainty import DelayUncertainty, DynamicUncertainty, with_basis_pole


@dataclass(frozen=True, eq=False)
class UncertainSystem:
    r"""A nominal LTI system ``G`` in feedback with uncertainty blocks.

    ``G`` has inputs ``[w_1 ... w_K, d]`` and outputs ``[v_1 ... v_K, e]``; block k maps
    ``v_k -> w_k``::

        x' = A x + B_w w + B_d d,   v = C_v x + D_vw w + D_vd d,   e = C_e x + D_ew w + D_ed d

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, n_w + n_d) array_like
    C : (n_v + n_e, n) array_like
    D : (n_v + n_e, n_w + n_d) array_like
    blocks : sequence of DynamicUncertainty or DelayUncertainty
        ``n_v`` is the sum of the blocks' inputs, ``n_w`` the sum of their outputs.
        What remains of B's columns is the disturbance d, of C's rows the performance output e;
        both must be at least 1.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    blocks: tuple = ()

    def __post_init__(self):
        A = finite_matrix("A", self.A, shape=(None, None))
        if A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be square; its shape is {A.shape}")
        n = A.shape[0]
        B = finite_matrix("B", self.B, shape=(n, None))
        C = finite_matrix("C", self.C, shape=(None, n))
        D = finite_matrix("D", self.D, shape=(C.shape[0], B.shape[1]))
        blocks = tuple(self.blocks)
        for k, block in enumerate(blocks):
            if not isinstance(block, DynamicUncertainty | DelayUncertainty):
                raise TypeError(
                    f"blocks[{k}] must be a DynamicUncertainty or DelayUncertainty; got {block!r}"
                )
        nv = sum(b.inputs for b in blocks)
        nw = sum(b.outputs for b in blocks)
        if B.shape[1] - nw < 1:
            raise ValueError(
                f"B must have more columns than the blocks' outputs ({nw}) so that a "
                f"disturbance input remains; its shape is {B.shape}"
            )
        if C.shape[0] - nv < 1:
            raise ValueError(
                f"C must have more rows than the blocks' inputs ({nv}) so that a "
                f"performance output remains; its shape is {C.shape}"
            )
        for name, value in zip("ABCD", (A, B, C, D), strict=True):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "blocks", blocks)

    @classmethod
    def from_statespace(cls, G, blocks=()) -> UncertainSystem:
        """Build from a python-control ``StateSpace`` (inputs ``[w; d]``, outputs ``[v; e]``)."""
        for attribute in ("A", "B", "C", "D"):
            if not hasattr(G, attribute):
                raise TypeError(f"G must be a control.StateSpace; got {type(G).__name__}")
        if getattr(G, "dt", 0) not in (0, None):
            raise ValueError(f"G must be continuous-time (dt = 0); got dt = {G.dt}")
        return cls(G.A, G.B, G.C, G.D, blocks=tuple(blocks))

    @property
    def states(self) -> int:
        return self.A.shape[0]

    @property
    def n_v(self) -> int:
        return sum(b.inputs for b in self.blocks)

    @property
    def n_w(self) -> int:
        return sum(b.outputs for b in self.blocks)

    @property
    def n_d(self) -> int:
        return self.B.shape[1] - self.n_w

    @property
    def n_e(self) -> int:
        return self.C.shape[0] - self.n_v

    # Partitions of the nominal system -------------------------------------------------------
    @property
    def B_w(self) -> np.ndarray:
        return self.B[:, : self.n_w]

    @property
    def B_d(self) -> np.ndarray:
        return self.B[:, self.n_w :]

    @property
    def C_v(self) -> np.ndarray:
        return self.C[: self.n_v]

    @property
    def C_e(self) -> np.ndarray:
        return self.C[self.n_v :]

    @property
    def D_vw(self) -> np.ndarray:
        return self.D[: self.n_v, : self.n_w]

    @property
    def D_vd(self) -> np.ndarray:
        return self.D[: self.n_v, self.n_w :]

    @property
    def D_ew(self) -> np.ndarray:
        return self.D[self.n_v :, : self.n_w]

    @property
    def D_ed(self) -> np.ndarray:
        return self.D[self.n_v :, self.n_w :]

    def without_trivial_blocks(self) -> UncertainSystem:
        """The same set with blocks of bound 0 / max_delay 0 removed (their w is identically 0)."""
        keep_v, keep_w, kept = [], [], []
        v_at, w_at = 0, 0
        for block in self.blocks:
            if not block.is_trivial:
                keep_v.extend(range(v_at, v_at + block.inputs))
                keep_w.extend(range(w_at, w_at + block.outputs))
                kept.append(block)
            v_at += block.inputs
            w_at += block.outputs
        if len(kept) == len(self.blocks):
            return self
        rows = keep_v + list(range(self.n_v, self.C.shape[0]))
        cols = keep_w + list(range(self.n_w, self.B.shape[1]))
        return UncertainSystem(
            self.A, self.B[:, cols], self.C[rows], self.D[np.ix_(rows, cols)], blocks=kept
        )

    def with_basis_pole(self, pole: float) -> UncertainSystem:
        """The same system with every automatic dynamic basis pole (None) set to ``pole``."""
        blocks = with_basis_pole(self.blocks, pole)
        if blocks == self.blocks:
            return self
        return UncertainSystem(self.A, self.B, self.C, self.D, blocks=blocks)

    def nominal(self) -> UncertainSystem:
        """The nominal system from d to e (all blocks removed, w = 0)."""
        return UncertainSystem(self.A, self.B_d, self.C_e, self.D_ed, blocks=())

    def describe(self) -> str:
        blocks = "; ".join(b.describe() for b in self.blocks) or "no uncertainty"
        return f"{self.states} states, {self.n_d} disturbance(s), {self.n_e} output(s); {blocks}"
