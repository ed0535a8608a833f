"""Uncertainty blocks: what is uncertain, and which IQC describes it.

A block maps its input ``v_k`` (from the nominal system) to its output ``w_k`` (back into it).
The IQC options (basis order and pole, delay cover) live on the block so that a system fully
describes its own analysis; see :mod:`lfexplorer.engine.iqc` for the multipliers themselves.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .._validation import choice, integer_in_range, real_in_range

#: Covers ``phi`` of the delay deviation ``e^{-s tau} - 1`` that the IQC library ships.
DELAY_COVERS = ("first", "second")
#: Basis pole of a dynamic uncertainty without one [rad/s].
DEFAULT_BASIS_POLE = -1.0


def _check_basis(block) -> None:
    """Validate (in place) the basis order in [0, 6] and the basis pole (< 0, or None)."""
    order = integer_in_range("basis_order", block.basis_order, low=0, high=6)
    object.__setattr__(block, "basis_order", order)
    if block.basis_pole is not None:
        pole = real_in_range("basis_pole", block.basis_pole, high=0.0, high_open=True)
        object.__setattr__(block, "basis_pole", pole)


@dataclass(frozen=True)
class DynamicUncertainty:
    """A full-block LTI uncertainty ``w = Delta v`` with ``||Delta||_inf <= bound``.

    Parameters
    ----------
    bound : float
        H-infinity norm bound b >= 0 (for a relative uncertainty, 0.2 means 20 %).
    inputs, outputs : int
        Sizes of ``v`` (what Delta reads) and ``w`` (what Delta returns).
    basis_order : int, keyword-only
        Order a of the IQC basis ``[1, 1/(s-p), ..., 1/(s-p)^a]``; 0 gives static scalings.
    basis_pole : float or None, keyword-only
        Pole p < 0 of the basis [rad/s]. None (default): automatic. The multiplier optimizer
        then runs its first start with -1 (:data:`DEFAULT_BASIS_POLE`) and the others with a
        pole from the plant's time scale (:func:`automatic_pole`); the smallest verified
        bound wins. Where no choice is made (e.g. a single start) it is -1.
    """

    bound: float
    inputs: int = 1
    outputs: int = 1
    basis_order: int = 1
    basis_pole: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "bound", real_in_range("bound", self.bound, low=0.0))
        object.__setattr__(self, "inputs", integer_in_range("inputs", self.inputs, low=1))
        object.__setattr__(self, "outputs", integer_in_range("outputs", self.outputs, low=1))
        _check_basis(self)

    @property
    def pole(self) -> float:
        """The basis pole used when none is chosen automatically [rad/s]."""
        return DEFAULT_BASIS_POLE if self.basis_pole is None else self.basis_pole

    @property
    def is_trivial(self) -> bool:
        """True when the block is identically zero (bound 0)."""
        return self.bound == 0.0

    def describe(self) -> str:
        return f"dynamic LTI {self.outputs}x{self.inputs}, ||Delta||_inf <= {self.bound:g}"


@dataclass(frozen=True)
class DelayUncertainty:
    """An unknown constant delay as a deviation, ``w(t) = v(t - tau) - v(t)``, tau <= max_delay.

    All channels share one tau (one radio link). The block has ``channels`` inputs and outputs.

    Parameters
    ----------
    max_delay : float
        Largest delay tau_max >= 0 [s].
    channels : int
        Number of delayed signals.
    cover : {"second", "first"}, keyword-only
        Stable ``phi`` with ``|phi(jw)| >= max_tau |e^{-jw tau} - 1|``; "second" is tighter.
    basis_order : int, keyword-only
        Order of the dynamic scaling basis (0: static scaling per channel).
    basis_pole : float, keyword-only
        Pole of the scaling basis [rad/s]; ``None`` picks ``-1 / max_delay`` clipped to [-10, -0.5].
    nonexpansive : bool, keyword-only
        Also use the non-expansiveness IQC of the delay (``|1 + delta| = 1``).
    """

    max_delay: float
    channels: int = 1
    cover: str = "second"
    basis_order: int = 1
    basis_pole: float | None = None
    nonexpansive: bool = True

    def __post_init__(self):
        object.__setattr__(self, "max_delay", real_in_range("max_delay", self.max_delay, low=0.0))
        object.__setattr__(self, "channels", integer_in_range("channels", self.channels, low=1))
        choice("cover", self.cover, DELAY_COVERS)
        _check_basis(self)

    @property
    def inputs(self) -> int:
        return self.channels

    @property
    def outputs(self) -> int:
        return self.channels

    @property
    def pole(self) -> float:
        """The scaling basis pole actually used [rad/s]."""
        if self.basis_pole is not None:
            return self.basis_pole
        if self.max_delay == 0.0:
            return -1.0
        return -min(10.0, max(0.5, 1.0 / self.max_delay))

    @property
    def is_trivial(self) -> bool:
        """True when the block is identically zero (max_delay 0)."""
        return self.max_delay == 0.0

    def describe(self) -> str:
        return f"delay on {self.channels} channel(s), tau in [0, {self.max_delay:g}] s"


UncertaintyBlock = DynamicUncertainty | DelayUncertainty


def automatic_pole(A) -> float:
    """A basis pole at the plant's time scale: minus the geometric mean of the moduli of A's
    eigenvalues (those not at 0), clipped to [0.1, 100] rad/s; -1 if all are at 0."""
    moduli = np.abs(np.linalg.eigvals(np.asarray(A, dtype=float)))
    moduli = moduli[moduli > 1e-6 * max(float(moduli.max(initial=0.0)), 1e-300)]
    if moduli.size == 0:
        return DEFAULT_BASIS_POLE
    return -float(np.clip(np.exp(np.mean(np.log(moduli))), 0.1, 100.0))


def with_basis_pole(blocks, pole: float) -> tuple:
    """``blocks`` with every automatic dynamic basis pole (None) set to ``pole``."""
    return tuple(
        dataclasses.replace(b, basis_pole=pole)
        if isinstance(b, DynamicUncertainty) and b.basis_pole is None
        else b
        for b in blocks
    )
