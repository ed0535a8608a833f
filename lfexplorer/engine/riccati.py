r"""Riccati differential equations of finite-horizon dissipation, and where they escape.

In reversed time ``s = T - t`` the RDE of the dissipation condition reads

.. math:: \frac{dP}{ds} = F^\top P + P F + P G P + Q, \qquad P(s = 0) = P_T,

with ``G`` positive semidefinite (``G = -B R^{-1} B^T``, ``R < 0``). Its solution either exists
on the whole horizon or escapes to ``+inf`` at a finite time. Two solvers share one result type:

* :func:`solve_rde` with ``method="hamiltonian"`` (default): the exact Hamiltonian flow for
  constant data. ``[X; Y](s + h) = e^{H h} [I; P(s)]``, ``P <- Y X^{-1}``, restarted from
  ``X = I`` every step. An escape hidden inside a step (``P`` through infinity and back from
  below) is caught because a true solution always stays above the solution ``P_L`` of the
  linear part (``G`` dropped) from the same start: each step checks ``P - P_L >= 0``,
  ``det X > 0`` and a blow-up threshold.
* ``method="ode"``: scipy's ``solve_ivp`` (LSODA) on the entries on and above the diagonal,
  the independent cross-check.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import scipy.linalg as sla
from scipy.integrate import solve_ivp

#: Largest 1-norm of e^{Hh} accepted for one step (digits lost in a step ~ log10 of it).
GROWTH_LIMIT = 1e8
#: Largest rotation [rad] of an oscillatory Hamiltonian mode within one step. For a mode
#: rotating at rate w the solution behaves like tan(w s + c): it can escape and come back above
#: the linear-part solution P_L within one step only if the step turns it by pi or more.
ROTATION_LIMIT = 0.8 * math.pi
#: |P| beyond this many times the data's scale counts as an escape.
BLOWUP_FACTOR = 1e12

_gesv = sla.lapack.get_lapack_funcs("gesv", dtype=np.float64)
_potrf = sla.lapack.get_lapack_funcs("potrf", dtype=np.float64)


@dataclass(frozen=True, eq=False)
class RiccatiData:
    r"""Constant data of ``dP/ds = F^T P + P F + P G P + Q``, ``P(0) = P_T`` (all (n, n))."""

    F: np.ndarray
    G: np.ndarray
    Q: np.ndarray
    P_T: np.ndarray

    @property
    def scale(self) -> float:
        return 1.0 + float(np.abs(self.P_T).max(initial=0.0) + np.abs(self.Q).max(initial=0.0))


class RiccatiOutcome(StrEnum):
    """How one RDE solve ended."""

    EXISTS = "exists"  #: a solution on all of [0, T]
    ESCAPES = "escapes"  #: a finite escape time inside [0, T]
    TOO_STIFF = "too stiff"  #: even ``max_steps`` steps lose all digits: no existence claimed
    NOT_FINITE = "not finite"  #: the Hamiltonian has non-finite eigenvalues


@dataclass(frozen=True, eq=False)
class RiccatiSolution:
    """Outcome of one RDE solve over the horizon.

    Attributes
    ----------
    exists : bool
        True if the solution exists on all of [0, T] (no finite escape).
    P0 : (n, n) ndarray or None
        ``P`` at t = 0 (the end of the backward integration) when it exists.
    escape_time : float or None
        Forward time t [s] of the step in which the solution escaped (None if it exists).
    steps : int
        Steps (Hamiltonian) or right-hand-side evaluations (ODE) used.
    step : float
        Hamiltonian step length [s] (nan for the ODE path).
    trajectory : list of (n, n) ndarray
        With ``record=True``: ``P`` at the start of each Hamiltonian step (reversed time
        ``k * step``), up to and including the step in which it escaped.
    propagator : (2n, 2n) ndarray or None
        With ``record=True``: ``e^{H step}``.
    factors : list of ((n, n) ndarray, (n,) ndarray)
        With ``record=True``: LU factors ``(lu, piv)`` (0-based pivots, as from
        ``scipy.linalg.lu_factor``) of ``X_k^T``, where ``[X_k; Y_k] = e^{H step} [I; P_k]``,
        for each step ``k`` that completed its factorization.
    balanced : float
        1, or the factor sigma > 1 of a balanced solve: the data was too stiff for the step
        growth limit as given, and ``P / sigma`` was integrated instead (same answer).
    outcome : RiccatiOutcome
        Why it exists or not (``exists`` is ``outcome is RiccatiOutcome.EXISTS``).
    """

    exists: bool
    P0: np.ndarray | None
    escape_time: float | None
    steps: int
    step: float = math.nan
    trajectory: list = field(default_factory=list)
    propagator: np.ndarray | None = None
    factors: list = field(default_factory=list)
    balanced: float = 1.0
    outcome: RiccatiOutcome | None = None

    def __post_init__(self):
        if self.outcome is None:
            found = RiccatiOutcome.EXISTS if self.exists else RiccatiOutcome.ESCAPES
            object.__setattr__(self, "outcome", found)
        elif self.exists != (self.outcome is RiccatiOutcome.EXISTS):
            raise ValueError(f"exists={self.exists} contradicts outcome {self.outcome!r}")


def feasibility_margin(solution: RiccatiSolution, horizon: float, scale: float) -> float:
    """Continuous in the parameters and zero at the boundary of existence.

    Positive ``scale / (scale + ||P(0)||_F)``-like value when the solution exists (it tends to 0
    as P(0) blows up), negative ``-(t_escape / T)`` when it escapes at ``t_escape``.
    """
    if solution.exists:
        return scale / (scale + float(np.linalg.norm(solution.P0)))
    return -float(solution.escape_time) / horizon


def hamiltonian(data: RiccatiData) -> np.ndarray:
    """``H = [[-F, -G], [Q, F^T]]`` so that ``d/ds [X; Y] = H [X; Y]`` and ``P = Y X^{-1}``."""
    return np.block([[-data.F, -data.G], [data.Q, data.F.T]])


def _propagator(H: np.ndarray, horizon: float, min_steps: int, max_steps: int):
    steps = min_steps
    while True:
        h = horizon / steps
        with np.errstate(over="ignore", invalid="ignore"):
            Phi = sla.expm(H * h)
            growth = float(np.abs(Phi).sum(axis=0).max())
        if not np.isfinite(growth):
            growth = math.inf
        if growth <= GROWTH_LIMIT or steps >= max_steps:
            return Phi, h, steps, growth
        factor = (
            2
            if math.isinf(growth)
            else 2 ** math.ceil(math.log2(math.log(growth) / math.log(GROWTH_LIMIT)))
        )
        steps = min(max_steps, steps * max(2, factor))


def solve_rde(
    data: RiccatiData,
    horizon: float,
    *,
    method: str = "hamiltonian",
    min_steps: int = 16,
    max_steps: int = 4096,
    steps_hint: int | None = None,
    record: bool = False,
    rtol: float = 1e-9,
    balance: bool = False,
) -> RiccatiSolution:
    """Integrate the RDE backward over ``[0, horizon]`` and report whether it escapes.

    Parameters
    ----------
    data : RiccatiData
        Constant RDE data (reversed time).
    horizon : float
        T > 0 [s].
    method : {"hamiltonian", "ode"}
        Exact Hamiltonian stepping (default) or scipy's ``solve_ivp`` (cross-check).
    min_steps, max_steps : int
        Bounds on the number of Hamiltonian steps; the step is shortened until
        ``||e^{H h}||_1 <= GROWTH_LIMIT``. Data that would need more than ``max_steps`` is
        reported as escaping at once (a conservative answer: existence is never claimed
        without the accuracy to show it).
    steps_hint : int, optional
        Number of steps to try first (e.g. from the previous solve of similar data).
    record : bool
        Keep the step-start solutions and the propagator (for worst-case signals).
    rtol : float
        Relative tolerance of the ODE path.
    balance : bool
        If the data is too stiff as given (the step growth limit is exceeded even with
        ``max_steps`` steps), solve again for ``P / sigma`` with a balanced Hamiltonian
        (``sigma G`` and ``Q / sigma`` of one size): needed when the multipliers span many
        decades. The answer is the same question's; ``balanced`` reports sigma.
    """
    if method == "ode":
        return _solve_ode(data, horizon, rtol=rtol)
    if method != "hamiltonian":
        raise ValueError(f"method must be 'hamiltonian' or 'ode'; got {method!r}")
    solution = _solve_hamiltonian(data, horizon, min_steps, max_steps, steps_hint, record)
    if not balance or solution.outcome is not RiccatiOutcome.TOO_STIFF:
        return solution
    # Too stiff as given: retry with a balanced Hamiltonian (only then, so that every solve
    # that needs no balancing is unchanged to the last bit).
    sigma = _balancing_factor(data, horizon)
    if sigma == 1.0:
        return solution
    scaled = RiccatiData(data.F, sigma * data.G, data.Q / sigma, data.P_T / sigma)
    return _unscaled(
        _solve_hamiltonian(scaled, horizon, min_steps, max_steps, steps_hint, record), sigma
    )


def _balancing_factor(data: RiccatiData, horizon: float) -> float:
    """A power of two ``sigma >= 1`` with ``sigma G`` and ``Q / sigma`` of one size if it exists.

    ``P / sigma`` solves the RDE with data ``(F, sigma G, Q / sigma, P_T / sigma)``: the same
    question (existence, escape time) with a balanced Hamiltonian, whose step growth
    ``||e^{H h}||`` no longer carries the ratio of the multipliers' scale to the gain's.
    """
    g = float(np.abs(data.G).max(initial=0.0))
    q = max(
        float(np.abs(data.Q).max(initial=0.0)), float(np.abs(data.P_T).max(initial=0.0)) / horizon
    )
    if not (g > 0 and q > 0 and math.isfinite(g) and math.isfinite(q)):
        return 1.0
    # Only large multipliers are scaled away: G much larger than Q means R is nearly singular,
    # a truly ill-conditioned problem whose "too stiff" answer the start search relies on.
    return 2.0 ** max(0, round(0.5 * math.log2(q / g)))


def _unscaled(solution: RiccatiSolution, sigma: float) -> RiccatiSolution:
    """The solution of the original data from that of the balanced data (``P = sigma P'``).

    The LU factors of ``X_k`` are the same for both: ``X = Phi'_11 + Phi'_12 P'``.
    """
    propagator = solution.propagator
    if propagator is not None:
        n = propagator.shape[0] // 2
        propagator = propagator.copy()
        propagator[:n, n:] /= sigma
        propagator[n:, :n] *= sigma
    return dataclasses.replace(
        solution,
        P0=None if solution.P0 is None else sigma * solution.P0,
        trajectory=[sigma * P for P in solution.trajectory],
        propagator=propagator,
        balanced=sigma,
    )


def _solve_hamiltonian(data, horizon, min_steps, max_steps, steps_hint, record):
    n = data.F.shape[0]
    H = hamiltonian(data)
    van_loan = np.block([[-data.F.T, data.Q], [np.zeros((n, n)), data.F]])
    # A step must not span a whole turn of an oscillatory mode: within one, the solution can
    # escape and climb back above P_L before the step ends (det X and P - P_L both pass).
    guess = min_steps if steps_hint is None else min(max(steps_hint, min_steps), max_steps)
    rotation = _rotation_rate(H)
    if not math.isfinite(rotation):
        return RiccatiSolution(False, None, horizon, 0, outcome=RiccatiOutcome.NOT_FINITE)
    needed = min(max_steps, math.ceil(horizon * rotation / ROTATION_LIMIT))
    Phi, h, steps, growth = _propagator(H, horizon, max(guess, needed), max_steps)
    linear = _expm(van_loan * h)
    if growth > GROWTH_LIMIT:
        # Data so stiff that even max_steps steps lose all digits: no existence is claimed.
        return RiccatiSolution(False, None, horizon, 0, h, outcome=RiccatiOutcome.TOO_STIFF)
    # Linear part (G dropped): P_L(s + h) = E^T P E + W, E = e^{F h}, W its Gramian term.
    # Van Loan: expm([[-F^T, Q], [0, F]] h) = [[., V], [0, E]], W = E^T V.
    E = linear[n:, n:]
    with np.errstate(all="ignore"):  # non-finite entries fail the checks below (escape)
        W = E.T @ linear[:n, n:]
        W = 0.5 * (W + W.T)
    Phi_left, Phi_right = Phi[:, :n], Phi[:, n:]
    scale = data.scale
    limit = BLOWUP_FACTOR * scale
    P = np.array(data.P_T, dtype=float)
    trajectory, factors = [], []
    diagonal = np.arange(n), np.arange(n)
    unpivoted = np.arange(n, dtype=np.int32)  # scipy returns 0-based pivots
    # Overflow and invalid values only show up as failed checks (escape): no warnings, and
    # one error-state switch for the whole loop rather than one per step.
    with np.errstate(all="ignore"):
        for k in range(steps):
            if record:
                trajectory.append(P)
            XY = Phi_left + Phi_right @ P
            # X^T P_new = Y^T (P_new symmetric), solved with one LAPACK call that also gives
            # det X.
            lu, piv, P_new, info = _gesv(XY[:n].T, XY[n:].T)
            if info != 0:
                return _escaped(horizon, k, h, steps, trajectory, Phi, record, factors)
            if record:
                factors.append((lu, piv))
            negative = np.count_nonzero(lu.diagonal() < 0) + np.count_nonzero(piv != unpivoted)
            if negative % 2 == 1:
                return _escaped(horizon, k, h, steps, trajectory, Phi, record, factors)
            P_new = 0.5 * (P_new + P_new.T)
            size = float(np.abs(P_new).max())
            if not size <= limit:
                return _escaped(horizon, k, h, steps, trajectory, Phi, record, factors)
            P_lin = E.T @ P @ E + W
            tolerance = 1e-9 * (size + float(np.abs(P_lin).max()) + scale)
            if not math.isfinite(tolerance):
                return _escaped(horizon, k, h, steps, trajectory, Phi, record, factors)
            excess = P_new - P_lin
            excess[diagonal] += tolerance
            _, info = _potrf(excess, lower=1, overwrite_a=1, clean=0)
            if info != 0:
                return _escaped(horizon, k, h, steps, trajectory, Phi, record, factors)
            P = P_new
    return RiccatiSolution(True, P, None, steps, h, trajectory, Phi if record else None, factors)


def _expm(matrix: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):
        return sla.expm(matrix)


def _rotation_rate(H: np.ndarray) -> float:
    """Largest imaginary part of the eigenvalues of H [rad/s] (inf if they cannot be computed)."""
    if H.size == 0:
        return 0.0
    try:
        with np.errstate(all="ignore"):
            values = np.linalg.eigvals(H)
    except np.linalg.LinAlgError:
        return math.inf
    if not np.all(np.isfinite(values)):
        return math.inf
    return float(np.abs(values.imag).max())


def _escaped(horizon, k, h, steps, trajectory, Phi, record, factors) -> RiccatiSolution:
    # The escape happened in reversed time (k h, (k+1) h]: forward time [T-(k+1)h, T-kh).
    escape = max(0.0, horizon - (k + 1) * h)
    return RiccatiSolution(
        False, None, escape, k + 1, h, trajectory, Phi if record else None, factors
    )


def _solve_ode(data: RiccatiData, horizon: float, *, rtol: float) -> RiccatiSolution:
    # The n (n + 1) / 2 entries on and above the diagonal (P stays symmetric), with the exact
    # Jacobian: the stiff steps' LU costs an eighth of the full n^2 system's, and no step
    # spends n^2 right-hand sides on finite differences.
    n = data.F.shape[0]
    _check_memory(n)
    F = data.F
    G, Q = 0.5 * (data.G + data.G.T), 0.5 * (data.Q + data.Q.T)
    upper = np.triu_indices(n)
    jacobian = _SymmetricJacobian(n)
    limit = 1e8 * data.scale

    def full(p):
        P = np.empty((n, n))
        P[upper] = p
        P.T[upper] = p
        return P

    def rhs(_s, p):
        P = full(p)
        FP = F.T @ P
        return (FP + FP.T + P @ G @ P + Q)[upper]

    def jac(_s, p):
        return jacobian(F + G @ full(p))

    def blowup(_s, p):
        return limit - float(np.abs(p).max())

    blowup.terminal = True
    P_T = np.asarray(data.P_T, float)
    result = solve_ivp(
        rhs,
        (0.0, horizon),
        (0.5 * (P_T + P_T.T))[upper],
        method="LSODA",
        jac=jac,
        rtol=rtol,
        atol=1e-12 * data.scale,
        events=blowup,
    )
    if result.status == 1 or not result.success:
        reached = float(result.t[-1])
        return RiccatiSolution(False, None, max(0.0, horizon - reached), result.nfev)
    return RiccatiSolution(True, full(result.y[:, -1]), None, result.nfev)


def _check_memory(n: int) -> None:
    """Raise MemoryError, saying what is needed, if the dense Jacobians of the ODE path (the
    one returned and LSODA's iteration matrix, (n(n+1)/2)^2 doubles each) do not fit into the
    memory available: gigabytes from a chain of six vehicles on (156 states)."""
    unknowns = n * (n + 1) // 2
    needed = 2 * 8 * unknowns**2
    available = _available_memory()
    if available is not None and needed > available:
        raise MemoryError(
            f"the ODE re-check of this {n}-state Riccati equation needs about "
            f"{_size(needed)} for LSODA's dense Jacobians ({unknowns} unknowns), and "
            f"{_size(available)} are available"
        )


def _size(size: int) -> str:
    return f"{size / 1e9:.1f} GB" if size >= 1e9 else f"{size / 1e6:.1f} MB"


def _available_memory() -> int | None:
    """Bytes of physical memory available now (None where the system does not say)."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None


class _SymmetricJacobian:
    """d/dp of the upper entries of ``A^T P + P A`` for P's upper entries p: an (N, N) matrix,
    N = n (n + 1) / 2, for the closed-loop A = F + G P of the RDE's right-hand side.

    The entry p_ij moves P by E = e_i e_j^T + e_j e_i^T (E = e_i e_i^T on the diagonal), so the
    right-hand side by S + S^T with S = A^T E: column j of S is row i of A, column i is row j.
    Entry (a, b) of S + S^T sits at the upper position of {a, b}, twice on the diagonal.
    """

    def __init__(self, n: int):
        rows, cols = np.triu_indices(n)
        position = np.empty((n, n), dtype=np.intp)
        position[rows, cols] = np.arange(rows.size)
        position[cols, rows] = np.arange(rows.size)
        a = np.arange(n)[:, None]
        self._columns = np.broadcast_to(np.arange(rows.size), (n, rows.size))
        self._rows_j = position[a, cols]
        self._rows_i = position[a, rows]
        self._weight_j = np.where(a == cols, 2.0, 1.0)
        self._weight_i = np.where(a == rows, 2.0, 1.0) * (rows != cols)
        self._i, self._j, self._a = rows, cols, a
        self._size = rows.size

    def __call__(self, A: np.ndarray) -> np.ndarray:
        J = np.zeros((self._size, self._size))
        J[self._rows_j, self._columns] += A[self._i, self._a] * self._weight_j
        J[self._rows_i, self._columns] += A[self._j, self._a] * self._weight_i
        return J
