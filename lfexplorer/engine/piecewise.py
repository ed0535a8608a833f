r"""Piecewise-constant uncertain systems: the matrices switch at known times on [0, T].

Segment j holds on ``[t_j, t_j + durations[j])`` (``t_0 = 0``); the state is continuous at
the switches and the measure is read at ``T = sum(durations)``: ``||e(T)||`` with the last
segment's ``C_e`` (terminal), or ``int_0^T |e|^2`` with each segment's own ``C_e, D_e``
(energy). Mission phases, switching controllers and vehicles that stop at known times are
such systems.

An uncertainty block's IQC is integrated on a *window*: one interval of segments (``active``).
A hard IQC holds on a window that starts from a zero block state, so outside it:

* before the window opens, the block's input ``v`` must be identically zero (whatever the
  disturbance and the other blocks do), so that the block's state, and its output ``w``, are
  still zero when it opens (an LTI block remembers what it saw: a late window on a block that
  already had an input is not a valid IQC);
* after the window closes, the block's output must affect nothing (zero columns of ``B_w``,
  ``D_vw``, ``D_ew``).

Its filter state is held and its ``w`` dropped from those segments' dissipation inequality,
which stays exact. Anything else is refused when the system is built.

The Riccati equation is solved segment by segment backward from T with the exact
Hamiltonian flow of :mod:`lfexplorer.engine.riccati` on each (its hidden-escape checks per step);
``P`` is continuous at the switches.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .._validation import real_in_range
from .extended import ExtendedSystem
from .gramian import finite_gramian
from .iqc import block_iqc
from .riccati import RiccatiData, solve_rde
from .system import UncertainSystem
from .worstcase import WorstCaseDisturbance, unit_energy

#: Relative mismatch accepted between ``sum(durations)`` and a horizon passed with them.
HORIZON_RTOL = 1e-9
#: Least Hamiltonian steps over the whole horizon (each segment takes its share of them).
MIN_STEPS = 16


@dataclass(frozen=True, eq=False)
class PiecewiseSystem:
    """An uncertain system with piecewise-constant matrices on ``[0, sum(durations)]``.

    Parameters
    ----------
    segments : sequence of UncertainSystem
        One per segment, in time order. All have the same states, disturbances, performance
        outputs and blocks (the uncertainty is one and the same operator on the whole horizon).
    durations : sequence of float
        Segment lengths [s], each > 0.
    active : sequence of sequence of bool, optional
        ``active[j][k]``: block k's IQC is integrated on segment j (default: every block on
        every segment). Each block's True flags form one interval (its window); before it the
        block's input must be identically zero, after it the block's output must reach
        nothing (see the module docstring).

    Raises
    ------
    TypeError, ValueError
        Naming the argument (``segments[2]``, ``durations[1]``, ``active[1][0]``) and what is
        wrong with it.
    """

    segments: tuple
    durations: tuple
    active: tuple | None = None

    def __post_init__(self):
        segments = tuple(self.segments) if isinstance(self.segments, Sequence) else None
        if not segments:
            raise ValueError(
                f"segments must be a non-empty sequence of UncertainSystem; got {self.segments!r}"
            )
        for j, segment in enumerate(segments):
            if not isinstance(segment, UncertainSystem):
                raise TypeError(
                    f"segments[{j}] must be an lfexplorer.UncertainSystem; "
                    f"got {type(segment).__name__}"
                )
        durations = np.atleast_1d(np.asarray(self.durations, dtype=float))
        if durations.ndim != 1 or durations.size != len(segments):
            raise ValueError(
                f"durations must have one entry per segment ({len(segments)}); "
                f"got shape {durations.shape}"
            )
        for j, duration in enumerate(durations):
            real_in_range(f"durations[{j}]", float(duration), low=0.0, low_open=True)
        first = segments[0]
        shape = (first.states, first.n_d, first.n_e)
        for j, segment in enumerate(segments[1:], start=1):
            if (segment.states, segment.n_d, segment.n_e) != shape:
                raise ValueError(
                    f"segments[{j}] must have the states, disturbances and outputs of "
                    f"segments[0] {shape}; it has "
                    f"{(segment.states, segment.n_d, segment.n_e)}"
                )
            if segment.blocks != first.blocks:
                raise ValueError(
                    f"segments[{j}] must have the blocks of segments[0] (one uncertainty on "
                    f"the whole horizon); got {[b.describe() for b in segment.blocks]}"
                )
        active = self._checked_active(segments)
        object.__setattr__(self, "segments", segments)
        durations.setflags(write=False)
        object.__setattr__(self, "durations", durations)
        object.__setattr__(self, "active", active)

    def _checked_active(self, segments) -> tuple:
        blocks = len(segments[0].blocks)
        if self.active is None:
            return tuple((True,) * blocks for _ in segments)
        if not isinstance(self.active, Sequence) or len(self.active) != len(segments):
            raise ValueError(
                f"active must have one entry per segment ({len(segments)}); got {self.active!r}"
            )
        rows = []
        for j, row in enumerate(self.active):
            if not isinstance(row, Sequence) or len(row) != blocks:
                raise ValueError(
                    f"active[{j}] must have one bool per block ({blocks}); got {row!r}"
                )
            for k, flag in enumerate(row):
                if not isinstance(flag, bool | np.bool_):
                    raise TypeError(f"active[{j}][{k}] must be a bool; got {flag!r}")
            rows.append(tuple(bool(flag) for flag in row))
        rows = tuple(rows)
        windows = [_window(rows, k) for k in range(blocks)]
        _check_after_windows(segments, windows)
        _check_before_windows(segments, rows, windows)
        return rows

    @property
    def horizon(self) -> float:
        """T = sum of the durations [s]."""
        return float(self.durations.sum())

    @property
    def blocks(self) -> tuple:
        return self.segments[0].blocks

    @property
    def starts(self) -> np.ndarray:
        """(K,) start time of each segment [s]."""
        return np.concatenate([[0.0], np.cumsum(self.durations)[:-1]])

    def without_trivial_blocks(self) -> PiecewiseSystem:
        """The same set with blocks of bound 0 / max_delay 0 removed on every segment."""
        keep = [k for k, block in enumerate(self.blocks) if not block.is_trivial]
        if len(keep) == len(self.blocks):
            return self
        return PiecewiseSystem(
            [segment.without_trivial_blocks() for segment in self.segments],
            self.durations,
            [tuple(row[k] for k in keep) for row in self.active],
        )

    def with_basis_pole(self, pole: float) -> PiecewiseSystem:
        """The same system with every automatic basis pole (None) set to ``pole``."""
        return PiecewiseSystem(
            [segment.with_basis_pole(pole) for segment in self.segments],
            self.durations,
            self.active,
        )

    def longest_segment(self) -> int:
        """Index of the longest segment (the first on ties)."""
        return int(np.argmax(self.durations))

    def describe(self) -> str:
        return (
            f"piecewise constant, {len(self.segments)} segments over "
            f"{self.horizon:g} s; {self.segments[0].describe()}"
        )


#: Entries of a block's input map below this, relative to the map's largest entry (or 1),
#: count as zero when its input must be identically zero before its IQC window.
SILENT_RTOL = 1e-10


def _window(rows: tuple, block: int) -> tuple[int, int]:
    """``(first, last + 1)`` of the segments on which ``block``'s IQC is integrated ((0, 0)
    for none), after checking they are one interval."""
    on = [j for j, row in enumerate(rows) if row[block]]
    if not on:
        return 0, 0
    first, last = on[0], on[-1]
    if len(on) != last - first + 1:
        gap = next(j for j in range(first, last) if not rows[j][block])
        raise ValueError(
            f"active[{gap}][{block}] is False between segments {first} and {last}, where "
            f"block {block}'s IQC is integrated: a block's IQC window must be one interval of "
            "segments (a hard IQC holds on a window only from a zero block state)"
        )
    return first, last + 1


def _block_slices(segment: UncertainSystem):
    """``(rows of v, columns of w)`` of each block in ``segment``'s C, D and B, D."""
    v_at, w_at, slices = 0, 0, []
    for block in segment.blocks:
        slices.append((slice(v_at, v_at + block.inputs), slice(w_at, w_at + block.outputs)))
        v_at += block.inputs
        w_at += block.outputs
    return slices


def _check_after_windows(segments, windows) -> None:
    """After its window closes (or everywhere, for a block never integrated) a block's output
    w must reach nothing: the block's state is no longer described by its IQC there."""
    for j, segment in enumerate(segments):
        for k, ((_, columns), (_, end)) in enumerate(
            zip(_block_slices(segment), windows, strict=True)
        ):
            if j < end:
                continue
            reach = np.vstack([segment.B[:, columns], segment.D[:, columns]])
            if np.any(reach != 0):
                raise ValueError(
                    f"active[{j}][{k}] is False after block {k}'s IQC window but its output w "
                    f"still enters segments[{j}] (max |entry| of its columns of B and D is "
                    f"{np.abs(reach).max():g}): an inactive block must affect nothing"
                )


def _check_before_windows(segments, rows, windows) -> None:
    """Before its window opens a block's input v must be identically zero, whatever the
    disturbance and the other blocks' outputs do: then the block's state (and its output w)
    is zero when the window opens, and the hard IQC holds on the window.

    Checked on the states the system can visit from zero: on each segment, the smallest
    A-invariant subspace holding the states reached so far and the range of the inputs that
    can be nonzero there (d, and w of the blocks integrated there).
    """
    n = segments[0].states
    opens = [first for first, end in windows if end > 0 and first > 0]
    if not opens:
        return
    visited = np.zeros((n, 0))
    for j in range(max(opens)):
        segment = segments[j]
        slices = _block_slices(segment)
        live = [slice(segment.n_w, segment.B.shape[1])]
        live += [columns for (_, columns), flag in zip(slices, rows[j], strict=True) if flag]
        inputs = np.hstack([segment.B[:, cols] for cols in live])
        norms = np.linalg.norm(inputs, axis=0)
        inputs = inputs[:, norms > 0] / norms[norms > 0]
        visited = _invariant_span(segment.A, np.hstack([visited, inputs]))
        for k, ((v_rows, _), (first, end)) in enumerate(zip(slices, windows, strict=True)):
            if end == 0 or j >= first:
                continue
            C_v = segment.C[v_rows]
            D_v = np.hstack([segment.D[v_rows, cols] for cols in live])
            size = max(1.0, float(np.abs(C_v).max(initial=0.0)))
            seen = float(np.abs(C_v @ visited).max(initial=0.0)) / size
            if np.any(D_v != 0):
                seen = max(seen, float(np.abs(D_v).max()))
            if seen > SILENT_RTOL:
                raise ValueError(
                    f"active[{j}][{k}] is False before block {k}'s IQC window opens (segment "
                    f"{first}), but the block's input v is not identically zero on "
                    f"segments[{j}]: it reads states the disturbance or another block reaches "
                    f"(relative size {seen:.3g}). A block may be inactive before its window "
                    "only while its input is zero (an LTI block remembers what it saw)"
                )


def _invariant_span(A: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n, r) of the smallest A-invariant subspace containing
    ``range(vectors)``."""
    basis = sla.orth(vectors) if vectors.size else vectors
    scale = max(1.0, float(np.abs(A).max(initial=0.0)))
    while 0 < basis.shape[1] < A.shape[0]:
        grown = sla.orth(np.hstack([basis, A @ basis / scale]), rcond=1e-12)
        if grown.shape[1] == basis.shape[1]:
            break
        basis = grown
    return basis


def check_horizon(system: PiecewiseSystem, horizon) -> float:
    """``horizon`` as a float after checking it equals ``sum(system.durations)``."""
    horizon = real_in_range("horizon", horizon, low=0.0, low_open=True)
    if abs(horizon - system.horizon) > HORIZON_RTOL * system.horizon:
        raise ValueError(
            f"horizon must equal the sum of the piecewise system's durations "
            f"({system.horizon:.12g} s); got {horizon:.12g}"
        )
    return horizon


@dataclass(frozen=True, eq=False)
class PiecewiseExtended:
    """The extended system (plant + IQC filters) of each segment, ready for Riccati data.

    Attributes
    ----------
    segments : tuple of ExtendedSystem
        Inactive blocks have their filter states held, their z rows zeroed and their w
        columns dropped (``n_w`` counts the active blocks' outputs only).
    durations : (K,) ndarray
    measure : {"terminal", "energy"}
    """

    segments: tuple
    durations: np.ndarray
    measure: str

    @classmethod
    def build(cls, system: PiecewiseSystem, measure: str) -> PiecewiseExtended:
        parts = []
        for segment, active in zip(system.segments, system.active, strict=True):
            extended = ExtendedSystem.build(segment, measure)
            parts.append(_deactivate(extended, segment, active))
        return cls(tuple(parts), system.durations, measure)

    @property
    def iqc(self):
        return self.segments[0].iqc

    @property
    def states(self) -> int:
        return self.segments[0].states

    def gamma_floor(self, M: np.ndarray) -> float:
        """Smallest gamma with ``R < 0`` on every segment (nan if none)."""
        floors = [segment.gamma_floor(M) for segment in self.segments]
        return math.nan if any(math.isnan(f) for f in floors) else max(floors)


def _deactivate(extended: ExtendedSystem, segment: UncertainSystem, active) -> ExtendedSystem:
    if all(active):
        return extended
    nx = segment.states
    filter_at, z_at, w_at = nx, 0, 0
    held, silent, dropped = [], [], []
    for block, flag in zip(segment.blocks, active, strict=True):
        psi = block_iqc(block).filter
        if not flag:
            held.extend(range(filter_at, filter_at + psi.states))
            silent.extend(range(z_at, z_at + psi.outputs))
            dropped.extend(range(w_at, w_at + block.outputs))
        filter_at += psi.states
        z_at += psi.outputs
        w_at += block.outputs
    keep = [i for i in range(extended.B.shape[1]) if i not in set(dropped)]
    A, B = extended.A.copy(), extended.B.copy()
    C1, D1 = extended.C1.copy(), extended.D1.copy()
    A[held] = 0.0
    B[held] = 0.0
    C1[silent] = 0.0
    D1[silent] = 0.0
    return dataclasses.replace(
        extended,
        A=A,
        B=B[:, keep],
        C1=C1,
        D1=D1[:, keep],
        D2=extended.D2[:, keep],
        n_w=extended.n_w - len(dropped),
    )


@dataclass(frozen=True, eq=False)
class PiecewiseSolution:
    """Outcome of a piecewise RDE solve.

    Attributes
    ----------
    exists : bool
        The solution exists on all of [0, T].
    P0 : (n, n) ndarray or None
        ``P(0)`` when it exists.
    escape_time : float or None
        Forward time [s] of the step in which it escaped.
    segment : int or None
        The segment in which it escaped.
    parts : tuple of (int, RiccatiData, RiccatiSolution)
        With ``record=True``: every segment solved, in time order (from the one that escaped,
        or the first, to the last), with the data it was solved with (its ``P_T`` the ``P``
        at the start of the next segment) and its recorded solution.
    balanced : float
        The largest balancing factor of the segments' solves (1: none was balanced).
    """

    exists: bool
    P0: np.ndarray | None
    escape_time: float | None
    segment: int | None = None
    parts: tuple = ()
    balanced: float = 1.0


def solve_piecewise(
    extended: PiecewiseExtended,
    M: np.ndarray,
    gamma: float,
    *,
    disturbance: bool = True,
    performance: bool = True,
    method: str = "hamiltonian",
    balance: bool = False,
    record: bool = False,
) -> PiecewiseSolution | None:
    """Solve the dissipation RDE backward through the segments (None if R is not < 0).

    ``P(T)`` is the last segment's terminal cost; each earlier segment starts from the ``P``
    at the beginning of the one after it. Each segment is stepped as
    :func:`lfexplorer.engine.riccati.solve_rde` steps it (rotation and growth limits per step), with
    at least its share of ``MIN_STEPS`` steps over the horizon. ``record`` keeps every
    segment's recorded solve (for the extremal signal of an escape).
    """
    P = None
    ends = np.cumsum(extended.durations)
    horizon = float(ends[-1])
    parts, balanced = [], 1.0
    for j in range(len(extended.segments) - 1, -1, -1):
        data = extended.segments[j].riccati_data(
            M, gamma, disturbance=disturbance, performance=performance
        )
        if data is None:
            return None
        if P is not None:
            data = RiccatiData(data.F, data.G, data.Q, P)
        duration = float(extended.durations[j])
        # The least number of steps in proportion to the segment's share of the horizon (a
        # short segment needs only the steps its rotation and growth limits ask for).
        min_steps = max(1, math.ceil(MIN_STEPS * duration / horizon))
        solution = solve_rde(
            data, duration, method=method, balance=balance, min_steps=min_steps, record=record
        )
        balanced = max(balanced, solution.balanced)
        if record:
            parts.insert(0, (j, data, solution))
        if not solution.exists:
            start = float(ends[j]) - duration
            return PiecewiseSolution(
                False,
                None,
                start + float(solution.escape_time),
                j,
                parts=tuple(parts),
                balanced=balanced,
            )
        P = solution.P0
    return PiecewiseSolution(True, P, None, parts=tuple(parts), balanced=balanced)


def nominal_gramian(system: PiecewiseSystem) -> np.ndarray:
    """``W(T)`` of ``x' = A(t) x + B_d(t) d`` from zero state: forward through the segments,
    ``W <- E W E^T + W_j`` with ``(W_j, E) = finite_gramian(A_j, B_d_j, duration_j)``."""
    n = system.segments[0].states
    W = np.zeros((n, n))
    for segment, duration in zip(system.segments, system.durations, strict=True):
        W_j, E = finite_gramian(segment.A, segment.B_d, float(duration))
        W = E @ W @ E.T + W_j
    return 0.5 * (W + W.T)


def nominal_terminal_gain(system: PiecewiseSystem) -> tuple[float, np.ndarray]:
    """Exact ``sup ||e(T)|| / ||d||_2`` with every block removed, and the top direction u."""
    C_e = system.segments[-1].C_e
    values, vectors = np.linalg.eigh(C_e @ nominal_gramian(system) @ C_e.T)
    return float(np.sqrt(max(values[-1], 0.0))), vectors[:, -1]


def nominal_worst_disturbance(system: PiecewiseSystem, *, points: int = 801):
    """The exact worst unit-energy input of the nominal piecewise system (terminal measure).

    ``d(t) = B_d(t)^T lambda(t)`` with the costate ``lambda' = -A(t)^T lambda``,
    ``lambda(T) = C_e^T u`` (u the top eigenvector of ``C_e W(T) C_e^T``).

    Returns
    -------
    WorstCaseDisturbance
        On a grid of about ``points`` times that includes every switch.
    """
    gain, direction = nominal_terminal_gain(system)
    costate = system.segments[-1].C_e.T @ direction
    times, signals = [], []
    ends = np.cumsum(system.durations)
    for j in range(len(system.segments) - 1, -1, -1):
        segment, duration = system.segments[j], float(system.durations[j])
        count = max(2, round(points * duration / system.horizon))
        grid = np.linspace(ends[j] - duration, ends[j], count + 1)
        step = sla.expm(segment.A.T * (duration / count))
        d = np.empty((count + 1, segment.n_d))
        for i in range(count, -1, -1):
            d[i] = segment.B_d.T @ costate
            if i:
                costate = step @ costate
        times.append(grid)
        signals.append(d)
    t = np.concatenate(times[::-1])
    d = np.vstack(signals[::-1])
    if gain > 0:
        d = d / gain
    return unit_energy(t, d, gain) if gain > 0 else WorstCaseDisturbance(t, d, gain)
