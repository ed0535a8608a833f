r"""Multiplier optimization that uses convexity: a trust-region cutting-plane method.

For fixed signals ``u = (w, d)`` the dissipation functional is affine in the multiplier
parameters p (the entries of every ``X_j``)::

    J(u) = a(u) + p . b(u) - gamma^2 c(u),   c(u) = ||d||_2^2,

so ``f(p) = gamma*(p)^2 = sup_u (a(u) + p . b(u)) / c(u)`` is a convex function of p, and
*every* signal gives a valid affine minorant ("cut") of it. The extremal signal of the RDE
escaping just below ``gamma*(p)`` gives the tightest cut, a subgradient. A linear program over
the cuts, inside a trust region and an outer approximation of ``X_j >= 0``, proposes the next
p; its value is a lower bound on ``f`` there, and when the trust region is not binding a lower
bound on the optimum of the whole IQC class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import highspy
import numpy as np
from scipy.optimize import linprog

from .iqc import IQC

#: LP re-solves per proposal that refine the outer approximation of X >= 0.
PSD_ROUNDS = 2
#: The same for the lower bound over the whole class (tighter: it is reported).
GLOBAL_PSD_ROUNDS = 8
#: Relative safety margin of the reported lower bound for the LP's tolerances.
LOWER_BOUND_MARGIN = 1e-6


class RawCoordinates:
    """The multiplier parameters as a flat vector p of the upper-triangular entries of the X_j."""

    def __init__(self, iqc: IQC):
        self.iqc = iqc
        self.entries = []  # (parameter j, row a, column b)
        self.basis = []  # (nz, nz) symmetric matrix per entry of p
        self.slices = []
        for j, tensor in enumerate(iqc.parameters):
            m = tensor.shape[0]
            start = len(self.entries)
            for a in range(m):
                for b in range(a, m):
                    E = tensor[a, b] if a == b else tensor[a, b] + tensor[b, a]
                    self.entries.append((j, a, b))
                    self.basis.append(0.5 * (E + E.T))
            self.slices.append(slice(start, len(self.entries)))
        self.dimension = len(self.entries)
        self.stacked = np.array(self.basis).reshape(self.dimension, -1) if self.basis else None

    def from_matrices(self, matrices) -> np.ndarray:
        return np.array([matrices[j][a, b] for j, a, b in self.entries])

    def matrices(self, p: np.ndarray) -> list[np.ndarray]:
        out = [np.zeros((t.shape[0], t.shape[0])) for t in self.iqc.parameters]
        for value, (j, a, b) in zip(p, self.entries, strict=True):
            out[j][a, b] = out[j][b, a] = value
        return out

    def coefficients(self, Z: np.ndarray) -> np.ndarray:
        """``b`` with ``p . b = <M(p), Z>`` for a symmetric (nz, nz) Z."""
        if self.stacked is None:
            return np.zeros(0)
        return self.stacked @ Z.ravel()

    def psd_row(self, j: int, v: np.ndarray) -> np.ndarray:
        """Row r with ``r . p = v^T X_j v``."""
        row = np.zeros(self.dimension)
        for i in range(self.slices[j].start, self.slices[j].stop):
            _, a, b = self.entries[i]
            row[i] = v[a] * v[b] * (1.0 if a == b else 2.0)
        return row

    def project_psd(self, p: np.ndarray) -> np.ndarray:
        matrices = []
        for X in self.matrices(p):
            values, vectors = np.linalg.eigh(X)
            matrices.append((vectors * np.maximum(values, 0.0)) @ vectors.T)
        return self.from_matrices(matrices)

    def scales(self, p: np.ndarray) -> np.ndarray:
        """A size per entry of p for the trust region: the entry's natural magnitude."""
        matrices = self.matrices(p)
        owner_size = {}
        for j, X in enumerate(matrices):
            k = self.iqc.owners[j]
            owner_size[k] = max(owner_size.get(k, 0.0), float(np.max(np.abs(np.diag(X)))))
        out = np.empty(self.dimension)
        for i, (j, a, b) in enumerate(self.entries):
            X = matrices[j]
            floor = 1e-3 * owner_size[self.iqc.owners[j]] + 1e-12
            out[i] = max(math.sqrt(abs(X[a, a] * X[b, b])), abs(X[a, b]), floor)
        return out


@dataclass
class Cut:
    """``(a + p . b) / c <= f(p)`` (c > 0), or the domain condition ``a + p . b < 0`` (c = 0)."""

    a: float
    b: np.ndarray
    c: float


class TrustRegionCuttingPlane:
    """State of the cutting-plane iteration around the best multiplier found so far."""

    def __init__(self, raw: RawCoordinates, *, radius: float = 1.0):
        self.raw = raw
        self.cuts: list[Cut] = []
        self.radius = radius
        # Outer approximation of X_j >= 0, refined with eigenvectors as the LP violates it.
        self.psd_cuts: list[np.ndarray] = _pair_cuts(raw)
        self._arrays = None
        self._lp = _IncrementalLP(raw.dimension)
        self._global_lp = None  # the model over the whole class, for the lower bound

    def add(self, cut) -> None:
        """Add a cut, a list of cuts, or nothing (None)."""
        if isinstance(cut, list):
            for item in cut:
                self.add(item)
            return
        if cut is None or not (np.all(np.isfinite(cut.b)) and math.isfinite(cut.a)):
            return
        if 0 < cut.c < 1e-9 * (abs(cut.a) + float(np.abs(cut.b).max(initial=0.0))):
            cut = Cut(cut.a, cut.b, 0.0)  # (almost) no disturbance energy: a domain cut
        self.cuts.append(cut)
        self._arrays = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The cuts as arrays ``(a, B, c)`` of shapes (k,), (k, dimension), (k,)."""
        if self._arrays is None or self._arrays[0].size != len(self.cuts):
            self._arrays = (
                np.array([cut.a for cut in self.cuts]),
                np.array([cut.b for cut in self.cuts]).reshape(len(self.cuts), -1),
                np.array([cut.c for cut in self.cuts]),
            )
        return self._arrays

    def _add_psd_cuts(self, p: np.ndarray) -> bool:
        """Refine the outer approximation of ``X_j >= 0`` where p violates it."""
        violated = False
        for j, X in enumerate(self.raw.matrices(p)):
            if X.shape[0] < 2:
                continue
            values, vectors = np.linalg.eigh(X)
            if values[0] < -1e-9 * max(1.0, abs(values[-1])):
                self.psd_cuts.append(self.raw.psd_row(j, vectors[:, 0]))
                violated = True
        return violated

    def propose(self, p_best: np.ndarray) -> tuple[np.ndarray, float, bool] | None:
        """Minimize the cut model in the trust region.

        Returns ``(p, model value, trust region binding)`` or None if the LP fails.
        """
        raw = self.raw
        n = raw.dimension
        scales = raw.scales(p_best)
        width = self.radius * scales
        low = p_best - width
        high = p_best + width
        for i, (_, a, b) in enumerate(raw.entries):
            if a == b:
                low[i] = max(low[i], 0.0)
        if not any(cut.c > 0 for cut in self.cuts):
            return None
        a, B, c = self.arrays()
        graph = c > 0  # cuts of f; the others are domain cuts a + p . b < 0
        margin = 1e-6 * (np.abs(B) @ np.abs(p_best) + np.abs(a))
        lp = self._lp
        lp.sync_cuts(a, B, c)
        lp.sync_psd(self.psd_cuts)
        lp.set_domain_margins(np.where(graph, 0.0, margin))
        lp.set_box(low, high)
        for _ in range(PSD_ROUNDS):
            x = lp.solve()
            if x is None:
                return None
            p = x[:n]
            violated = self._add_psd_cuts(p)
            lp.sync_psd(self.psd_cuts)
            if not violated:
                break
        # Binding is judged on the LP's own solution, before the projection onto X >= 0.
        slack = 1e-7 * scales
        binding = bool(
            np.any((np.abs(p - low) < slack) & (low > 0)) or np.any(np.abs(p - high) < slack)
        )
        return raw.project_psd(p), float(x[-1]), binding

    def value(self, p: np.ndarray) -> float:
        """The cut model at p: the largest graph cut (-inf without one)."""
        a, B, c = self.arrays()
        graph = c > 0
        if not np.any(graph):
            return -math.inf
        return float(np.max((a[graph] + B[graph] @ p) / c[graph]))

    def separates(self, p: np.ndarray, level: float, *, since: int = 0) -> bool:
        """Does a cut (from index ``since`` on) put p above ``level`` or outside the domain?"""
        a, B, c = self.arrays()
        a, B, c = a[since:], B[since:], c[since:]
        if a.size == 0:
            return False
        lifted = a + B @ p
        graph = c > 0
        above = lifted[graph] > level * (1 + 1e-9) * c[graph]
        outside = lifted[~graph] > 0
        return bool(np.any(above) or np.any(outside))

    def project_to_level(self, center: np.ndarray, level: float) -> np.ndarray | None:
        """The multiplier nearest to ``center`` (scaled max-norm) where the model is <= level.

        The level method's step: a linear program over the cuts (the graph cuts at
        ``level``, the domain cuts with a small margin), the outer approximation of X >= 0 and
        a box ``|p - center| <= r * scales`` with r minimized. Returns p projected onto X >= 0,
        or None when the level set of the model is empty (then ``level`` is below the
        model's minimum) or the LP fails.
        """
        raw = self.raw
        n = raw.dimension
        scales = raw.scales(center)
        a, B, c = self.arrays()
        graph = c > 0
        margin = 1e-6 * (np.abs(B) @ np.abs(center) + np.abs(a))
        divisor = np.where(graph, c, 1.0)
        rows = [B / divisor[:, None]]
        rhs = [np.where(graph, level - a / divisor, -a - margin)]
        # |p_i - center_i| <= r s_i as two rows each, in the variables [p; r].
        eye = np.eye(n)
        box_rows = np.vstack(
            [np.hstack([eye, -scales[:, None]]), np.hstack([-eye, -scales[:, None]])]
        )
        box_rhs = np.concatenate([center, -center])
        bounds = [(0.0, None) if i == j else (None, None) for _, i, j in raw.entries]
        bounds.append((0.0, None))
        objective = np.zeros(n + 1)
        objective[-1] = 1.0
        p = None
        for _ in range(PSD_ROUNDS + 1):
            psd = -np.array(self.psd_cuts).reshape(-1, n)
            A_ub = np.vstack(
                [
                    np.hstack([np.vstack(rows + [psd]), np.zeros((B.shape[0] + psd.shape[0], 1))]),
                    box_rows,
                ]
            )
            b_ub = np.concatenate(rhs + [np.zeros(psd.shape[0]), box_rhs])
            result = linprog(objective, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
            if result.status != 0:
                return None
            p = result.x[:n]
            if not self._add_psd_cuts(p):
                break
        return raw.project_psd(p)

    def class_minimum(self, floor: float) -> float:
        """A proven lower bound on ``min f`` over the whole IQC class: the cut model's minimum.

        Every cut minorizes f, every domain cut is necessary for f < inf, and the polyhedron
        of the pair and eigenvector rows contains every PSD multiplier, so the minimum of the
        model over it (no trust region) is at most the class optimum. ``floor`` is a proven
        lower bound of f everywhere (the nominal gain squared); the LP's t is kept above it,
        which also keeps the LP bounded.

        Returns the bound: ``floor`` when the model says nothing better, nan if the LP failed.
        """
        raw = self.raw
        if not any(cut.c > 0 for cut in self.cuts):
            return floor
        if self._global_lp is None:
            self._global_lp = _IncrementalLP(raw.dimension)
        lp = self._global_lp
        a, B, c = self.arrays()
        lp.sync_cuts(a, B, c)
        inf = highspy.kHighsInf
        low = np.array([0.0 if i == j else -inf for _, i, j in raw.entries])
        lp.set_box(low, np.full(raw.dimension, inf))
        lp.set_floor(floor)
        x = None
        for _ in range(GLOBAL_PSD_ROUNDS):
            lp.sync_psd(self.psd_cuts)
            x = lp.solve()
            if x is None:
                return math.nan
            if not self._add_psd_cuts(x[:-1]):
                break
        # The LP is solved to HiGHS's tolerances (1e-7, relative): a margin covers them.
        value = float(x[-1]) * (1.0 - LOWER_BOUND_MARGIN)
        return max(floor, value)


def feasibility_point(raw: RawCoordinates, cuts: list[Cut], scales=None, *, box: float = 10.0):
    """A multiplier that satisfies the homogeneous cuts ``p . b < 0`` with the largest
    normalized margin (a linear program).

    Without ``scales``: over all multipliers of unit total trace; a margin <= 0 then proves
    that no multiplier of the IQC class satisfies all cuts (they are necessary conditions).
    With ``scales`` (one positive size per entry, e.g. :meth:`RawCoordinates.scales` of the
    current point): in the coordinates ``p = scales * q`` with every ``|q_i| <= box``, so the
    step is scale-invariant and can change each entry by a factor of ``box`` (affine scaling).

    Returns ``(p, margin)``, or ``(None, nan)`` if the LP fails.
    """
    n = raw.dimension
    S = np.ones(n) if scales is None else np.asarray(scales, dtype=float)
    rows, rhs = [], []
    for cut in cuts:
        b = cut.b * S
        norm = float(np.linalg.norm(b))
        if norm > 0:
            rows.append(np.append(b / norm, 1.0))
            rhs.append(0.0)
    for row in _pair_cuts(raw):
        rows.append(np.append(-row * S, 0.0))
        rhs.append(0.0)
    trace = np.zeros(n + 1)
    bounds = []
    for i, (_, a, b) in enumerate(raw.entries):
        limit = None if scales is None else box
        if a == b:
            trace[i] = 1.0 if scales is None else 1.0
            bounds.append((0.0, limit))
        else:
            bounds.append((None if limit is None else -limit, limit))
    bounds.append((None, 1.0))
    total = 1.0 if scales is None else float(trace.sum())
    objective = np.zeros(n + 1)
    objective[-1] = -1.0
    result = linprog(
        objective,
        A_ub=np.array(rows) if rows else None,
        b_ub=np.array(rhs) if rhs else None,
        A_eq=trace[None, :],
        b_eq=[total],
        bounds=bounds,
        method="highs",
    )
    if result.status != 0:
        return None, float("nan")
    return raw.project_psd(result.x[:n] * S), float(result.x[-1])


def _pair_cuts(raw: RawCoordinates) -> list[np.ndarray]:
    """Rows r with ``r . p = v^T X_j v`` for ``v = e_a +- e_b``: they bound the off-diagonal
    entries by the diagonal ones (|X_ab| <= (X_aa + X_bb) / 2)."""
    rows = []
    for j, tensor in enumerate(raw.iqc.parameters):
        m = tensor.shape[0]
        for a in range(m):
            for b in range(a + 1, m):
                for sign in (1.0, -1.0):
                    v = np.zeros(m)
                    v[a], v[b] = 1.0, sign
                    rows.append(raw.psd_row(j, v))
    return rows


def _quiet_highs():
    """A ``highspy.Highs`` with its output off before it is given anything: HiGHS prints its
    banner on the C stdout when the first model is passed with ``output_flag`` on, which
    would corrupt machine-readable output (``lfexplorer ... --json``)."""
    highs = highspy.Highs()
    highs.setOptionValue("output_flag", False)
    return highs


class _IncrementalLP:
    """The cut model's LP ``min t`` over ``[p; t]``, kept between iterations.

    Rows are only ever added (cuts, then outer-approximation rows of X >= 0) and the trust
    region only changes column bounds, so HiGHS re-solves from the previous basis.
    """

    def __init__(self, dimension: int):
        self.n = dimension
        self.highs = _quiet_highs()
        inf = highspy.kHighsInf
        cost = np.zeros(dimension + 1)
        cost[-1] = 1.0
        lower = np.full(dimension + 1, -inf)
        upper = np.full(dimension + 1, inf)
        empty = np.zeros(0, dtype=np.int32)
        self.highs.addCols(
            dimension + 1,
            cost,
            lower,
            upper,
            0,
            np.zeros(dimension + 1, dtype=np.int32),
            empty,
            np.zeros(0),
        )
        self.cut_rows = []  # row index in the LP of each cut
        self.cut_rhs = []
        self.psd_count = 0

    def _add_rows(self, rows: np.ndarray, upper: np.ndarray) -> np.ndarray:
        count = rows.shape[0]
        first = self.highs.getNumRow()
        nonzero = rows != 0
        starts = np.concatenate([[0], np.cumsum(nonzero.sum(axis=1))[:-1]]).astype(np.int32)
        columns = np.nonzero(nonzero)[1].astype(np.int32)
        self.highs.addRows(
            count,
            np.full(count, -highspy.kHighsInf),
            upper,
            int(columns.size),
            starts,
            columns,
            rows[nonzero],
        )
        return np.arange(first, first + count, dtype=np.int32)

    def sync_cuts(self, a, B, c) -> None:
        known = len(self.cut_rhs)
        if a.size == known:
            return
        a, B, c = a[known:], B[known:], c[known:]
        graph = c > 0
        divisor = np.where(graph, c, 1.0)
        rows = np.hstack([B / divisor[:, None], -graph[:, None].astype(float)])
        rhs = -a / divisor
        self.cut_rows.extend(self._add_rows(rows, rhs))
        self.cut_rhs.extend(rhs)

    def sync_psd(self, psd_cuts) -> None:
        if len(psd_cuts) == self.psd_count:
            return
        new = np.array(psd_cuts[self.psd_count :]).reshape(-1, self.n)
        rows = np.hstack([-new, np.zeros((new.shape[0], 1))])
        self._add_rows(rows, np.zeros(new.shape[0]))
        self.psd_count = len(psd_cuts)

    def set_domain_margins(self, margin: np.ndarray) -> None:
        """Upper ends ``rhs - margin`` of the cut rows (margin > 0 on domain cuts only)."""
        domain = np.nonzero(margin > 0)[0]
        if domain.size:
            rows = np.asarray(self.cut_rows, dtype=np.int32)[domain]
            upper = np.asarray(self.cut_rhs)[domain] - margin[domain]
            self.highs.changeRowsBounds(
                int(domain.size), rows, np.full(domain.size, -highspy.kHighsInf), upper
            )

    def set_box(self, low: np.ndarray, high: np.ndarray) -> None:
        self.highs.changeColsBounds(
            self.n,
            np.arange(self.n, dtype=np.int32),
            np.asarray(low, float),
            np.asarray(high, float),
        )

    def set_floor(self, floor: float) -> None:
        """``t >= floor`` (the column bound of t)."""
        self.highs.changeColsBounds(
            1, np.array([self.n], dtype=np.int32), np.array([floor]), np.array([highspy.kHighsInf])
        )

    def solve(self) -> np.ndarray | None:
        self.highs.run()
        if self.highs.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        return np.array(self.highs.getSolution().col_value)
