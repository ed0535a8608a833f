r"""Link delays as exact time shifts: the formation in each vehicle's own time frame.

Follower k is time invariant and at rest until its delayed input first changes (zero initial
state, the wind acts on the leader only). In its own frame ``t_k = t - c_k`` (``c_k`` the link
delays summed from the leader to k) it is driven by the *undelayed* signals of the vehicle it
follows in that vehicle's frame: in shifted frames the formation has no delay at all. Only
the read-out changes: the observed follower m and its parent p enter ``delta_E(T)`` through
``C_p x_p(T - c_p) + C_m x_m(T - c_p - tau_m)``.

* The parent's lag ``c_p`` (the upstream links of a chain) costs nothing: the map from the
  gust to ``delta_E`` at ``s = T - c_p`` is a time-invariant system read at horizon s, and
  such gains never decrease with the horizon (a gust delayed by ``T - s`` gives at T what the
  original gives at s). The worst case over the upstream delays is ``c_p = 0``.
* The observed link's delay ``tau_m`` is exact as a *piecewise-constant* system: every vehicle
  runs on ``[0, T - tau_m]``, then follower m is frozen (zero dynamics, its uncertainty's IQC
  window closed) while the others run on to T (:class:`lfexplorer.engine.PiecewiseSystem`).

Preconditions, checked on the linear model (:func:`shift_preconditions`) whenever a
:class:`ShiftedFormation` is built: the disturbance enters the leader only (its states and its
uncertainty's input); nothing flows from a vehicle back to the one it follows, nor between
vehicles that do not follow each other, through the states or the uncertainty channels (every
delay sits on a feed-forward link); each vehicle's uncertainty acts on that vehicle alone (so
that freezing the observed follower silences its Delta entirely); ``e`` reads the observed
follower and its parent only (the read-out above), with no feedthrough; and the observed
follower's part of ``delta_E`` has no feedthrough in its first two derivatives (needed by the
delay cells of :mod:`lfexplorer.formation.cells`).
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral

import numpy as np

from .._validation import ArgumentError, ArgumentTypeError, integer_in_range, real_in_range
from ..engine import DynamicUncertainty, PiecewiseSystem, UncertainSystem
from .uav.dynamics import STATES
from .uav.topology import GUST_CHANNELS
from .uav.turbulence import FILTER_STATES

ROTORS = 4


class ShiftNotExact(ValueError):
    """The time-shift analysis does not apply; the message says which precondition failed."""


@dataclass(frozen=True, eq=False)
class ShiftedFormation:
    """The undelayed formation and how its observed follower is read out.

    Built only for a formation where the shift is exact: the layout and every precondition of
    the module docstring are checked here.

    Attributes
    ----------
    system : UncertainSystem
        The formation with every link delay removed: states ``[x_0; ...; x_{N-1}]``
        (:data:`~lfexplorer.formation.uav.dynamics.STATES` per vehicle), inputs
        ``[w_0 .. w_{N-1}, d]``, outputs ``[v_0 .. v_{N-1}, e]``, blocks
        ``Delta_0 .. Delta_{N-1}`` (one 4 x 4 :class:`~lfexplorer.engine.DynamicUncertainty`
        per vehicle, on its rotor channels).
    observed : int
        The observed follower's vehicle index (its block index too), in [1, N - 1].
    horizon : float
        T [s], finite and > 0.
    parents : tuple of int
        ``parents[k - 1]`` is the vehicle follower k follows (a tree rooted at the leader,
        vehicle 0), as :attr:`lfexplorer.formation.uav.topology.Formation.parents`.

    Raises
    ------
    TypeError
        ``system`` is not an UncertainSystem, or an index is not an integer.
    ValueError
        A value out of range or a system without this layout (the message names the
        argument).
    ShiftNotExact
        A precondition fails (the message says which; :func:`shift_preconditions`).
    """

    system: UncertainSystem
    observed: int
    horizon: float
    parents: tuple
    gusts: tuple | None = None

    def __post_init__(self):
        if not isinstance(self.system, UncertainSystem):
            raise ArgumentTypeError(
                "system",
                f"system must be an lfexplorer.UncertainSystem; got {type(self.system).__name__}",
            )
        parents = _checked_parents(self.parents)
        observed = integer_in_range("observed", self.observed, low=1, high=len(parents))
        horizon = real_in_range("horizon", self.horizon, low=0.0, low_open=True)
        gusts = _checked_gusts(self.gusts, self.system, len(parents) + 1)
        reason = shift_preconditions(self.system, parents, observed, gusts=gusts)
        if reason is not None:
            raise ShiftNotExact(f"the link delays are not exact time shifts here: {reason}")
        object.__setattr__(self, "gusts", gusts)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "observed", observed)
        object.__setattr__(self, "horizon", horizon)

    @property
    def vehicles(self) -> int:
        """N, the leader included."""
        return len(self.parents) + 1

    @property
    def parent(self) -> int:
        """The vehicle the observed follower follows."""
        return self.parents[self.observed - 1]

    @property
    def own_gust(self) -> np.ndarray:
        """(k,) int the columns of ``d`` that push the observed follower itself (none with the
        wind on the leader only)."""
        if self.gusts is None:
            return np.zeros(0, dtype=int)
        return np.flatnonzero(np.asarray(self.gusts) == self.observed)

    def horizon_at(self, delay: float) -> float:
        """The length [s] of :meth:`at_delay`'s horizon: T, or ``T + delay`` where the observed
        follower has its own gust (its frame starts ``delay`` before its parent's)."""
        return self.horizon + (delay if self.own_gust.size else 0.0)

    def _descendants(self) -> set:
        """The vehicles downstream of the observed follower (it included)."""
        below = {self.observed}
        for k, parent in enumerate(self.parents, start=1):  # parents come first
            if parent in below:
                below.add(k)
        return below

    @property
    def follower_states(self) -> slice:
        return _states(self.observed, self.system.states // self.vehicles)

    @property
    def follower_output(self) -> np.ndarray:
        """(n_e, n) ``C_m``: the observed follower's part of ``e`` (zero elsewhere); the rest
        of ``C_e`` reads the parent's states only."""
        part = np.zeros_like(self.system.C_e)
        states = self.follower_states
        part[:, states] = self.system.C_e[:, states]
        return part

    def at_delay(self, delay: float) -> UncertainSystem | PiecewiseSystem:
        """The formation with the observed link delayed by exactly ``delay`` [s] (in [0, T]).

        Returns the undelayed system for ``delay = 0``, else a :class:`PiecewiseSystem`: all
        vehicles on ``[0, T - delay]``, then the observed follower frozen. Where the observed
        follower has its own gust, a first segment of length ``delay`` comes before: the
        follower (and what follows it) runs alone in its own frame, pushed by its own gust only,
        while the vehicles ahead of it are still at trim, their IQC windows not yet open
        (horizon ``T + delay``, :meth:`horizon_at`).
        """
        delay = real_in_range("delay", delay, low=0.0, high=self.horizon)
        if delay == 0.0:
            return self.system
        frozen = self.frozen()
        blocks = len(self.system.blocks)
        active = tuple(k != self.observed for k in range(blocks))
        every = (True,) * blocks
        segments, durations, windows = [], [], []
        if self.own_gust.size:
            below = self._descendants()
            segments.append(self.alone())
            durations.append(delay)
            windows.append(tuple(k in below for k in range(blocks)))
        if delay < self.horizon:
            segments.append(self.system)
            durations.append(self.horizon - delay)
            windows.append(every)
        segments.append(frozen)
        durations.append(delay)
        windows.append(active)
        return PiecewiseSystem(segments, durations, active=windows)

    def alone(self) -> UncertainSystem:
        """The formation with every gust but the observed follower's own silenced (the first
        segment of :meth:`at_delay`: the vehicles ahead of it have not started yet)."""
        system = self.system
        B, D = system.B.copy(), system.D.copy()
        silent = np.setdiff1d(np.arange(system.n_d), self.own_gust) + system.n_w
        B[:, silent] = 0.0
        D[:, silent] = 0.0
        return UncertainSystem(system.A, B, system.C, D, blocks=system.blocks)

    def piecewise_at(self, delay: float) -> PiecewiseSystem:
        """:meth:`at_delay` as a :class:`PiecewiseSystem` always (one segment for delay 0)."""
        system = self.at_delay(delay)
        if isinstance(system, PiecewiseSystem):
            return system
        return PiecewiseSystem([system], [self.horizon])

    def frozen(self) -> UncertainSystem:
        """The formation with the observed follower's state held (and its Delta silent: its
        output ``w_m`` enters only the follower's own states, checked at construction, whose
        rows are zeroed, and ``v``, whose columns of D are)."""
        system = self.system
        rows = self.follower_states
        A, B, D = system.A.copy(), system.B.copy(), system.D.copy()
        A[rows] = 0.0
        B[rows] = 0.0
        D[:, _rotors(self.observed)] = 0.0
        return UncertainSystem(A, B, system.C, D, blocks=system.blocks)

    def derivative_system(self, order: int) -> UncertainSystem:
        """The undelayed formation with output ``d^order/dt^order (C_m x)`` (order 1 or 2):
        the observed follower's velocity or acceleration part of ``delta_E``.

        Where the observed follower has its own gust, that gust is left out: the part of
        ``delta_E`` it drives is the follower's own horizon-T response, the same at every
        delay, so the delay cells' interpolation error is that of the part driven from ahead
        (:mod:`lfexplorer.formation.cells`).
        """
        order = integer_in_range("order", order, low=1, high=2)
        system = self.system
        output = self.follower_output
        for _ in range(order):
            output = output @ system.A
        C = np.vstack([system.C_v, output])
        B, D = system.B.copy(), system.D.copy()
        D[system.n_v :] = 0.0
        own = self.own_gust + system.n_w
        B[:, own] = 0.0
        D[:, own] = 0.0
        return UncertainSystem(system.A, B, C, D, blocks=system.blocks)


def _states(k: int, width: int = STATES) -> slice:
    """Vehicle k's states (its own and its gust filter's) among ``width`` per vehicle."""
    return slice(width * k, width * (k + 1))


def _rotors(k: int) -> slice:
    """Vehicle k's uncertainty channels (``v_k`` among the rows, ``w_k`` among the columns)."""
    return slice(ROTORS * k, ROTORS * (k + 1))


def _checked_parents(parents) -> tuple[int, ...]:
    """``parents`` as a tuple of int after checking it is a tree rooted at vehicle 0."""
    if isinstance(parents, str | bytes) or not hasattr(parents, "__len__"):
        raise ArgumentTypeError(
            "parents",
            f"parents must be a sequence of vehicle indices (parents[k - 1]: the vehicle "
            f"follower k follows); got {parents!r}",
        )
    if len(parents) < 1:
        raise ArgumentError("parents", "parents must name at least one follower's parent; got ()")
    vehicles = len(parents) + 1
    checked = []
    for k, parent in enumerate(parents, start=1):
        if isinstance(parent, bool) or not isinstance(parent, Integral):
            raise ArgumentTypeError(
                "parents", f"parents[{k - 1}] must be an integer (a vehicle index); got {parent!r}"
            )
        if not 0 <= parent < vehicles or parent == k:
            raise ArgumentError(
                "parents",
                f"parents[{k - 1}] (the vehicle follower {k} follows) must be in "
                f"[0, {vehicles - 1}] and not {k}; got {int(parent)}",
            )
        checked.append(int(parent))
    for k in range(1, vehicles):
        seen, vehicle = {k}, checked[k - 1]
        while vehicle != 0:
            if vehicle in seen:
                raise ArgumentError(
                    "parents",
                    f"parents must form a tree rooted at the leader (vehicle 0); following "
                    f"them from follower {k} loops back to vehicle {vehicle}: {tuple(checked)}",
                )
            seen.add(vehicle)
            vehicle = checked[vehicle - 1]
    return tuple(checked)


def _check_layout(system: UncertainSystem, vehicles: int) -> None:
    """One vehicle's states and one 4 x 4 DynamicUncertainty per vehicle (ValueError)."""
    widths = (STATES, STATES + FILTER_STATES)  # a vehicle's own, and with its gust filter's
    if system.states not in [width * vehicles for width in widths]:
        raise ArgumentError(
            "system",
            f"system must have {STATES} states per vehicle ({STATES + FILTER_STATES} with gust "
            f"filters): {STATES * vehicles} or {(STATES + FILTER_STATES) * vehicles} for the "
            f"{vehicles} vehicles of parents; it has {system.states}",
        )
    if len(system.blocks) != vehicles:
        raise ArgumentError(
            "system",
            f"system must have one uncertainty block per vehicle ({vehicles} for the "
            f"{vehicles} vehicles of parents); it has {len(system.blocks)}",
        )
    for k, block in enumerate(system.blocks):
        square = getattr(block, "inputs", None) == getattr(block, "outputs", None) == ROTORS
        if not isinstance(block, DynamicUncertainty) or not square:
            raise ArgumentError(
                "system",
                f"system.blocks[{k}] must be a {ROTORS} x {ROTORS} DynamicUncertainty (vehicle "
                f"{k}'s rotor channels); got {block!r}",
            )


def _checked_gusts(gusts, system: UncertainSystem, vehicles: int) -> tuple | None:
    """``gusts`` (the vehicle each column of ``d`` pushes, or None: the leader) as a tuple."""
    if gusts is None:
        return None
    if isinstance(gusts, str | bytes) or not hasattr(gusts, "__len__"):
        raise ArgumentTypeError(
            "gusts", f"gusts must be a sequence of vehicle indices or None; got {gusts!r}"
        )
    if len(gusts) != system.n_d:
        raise ArgumentError(
            "gusts",
            f"gusts must name one vehicle per column of d ({system.n_d}); got {len(gusts)}",
        )
    checked = []
    for j, vehicle in enumerate(gusts):
        if isinstance(vehicle, bool) or not isinstance(vehicle, Integral):
            raise ArgumentTypeError("gusts", f"gusts[{j}] must be an integer; got {vehicle!r}")
        if not 0 <= vehicle < vehicles:
            raise ArgumentError(
                "gusts", f"gusts[{j}] must be a vehicle in [0, {vehicles - 1}]; got {vehicle}"
            )
        checked.append(int(vehicle))
    return tuple(checked)


def shift_preconditions(
    system: UncertainSystem, parents, observed: int, *, gusts=None
) -> str | None:
    """Why the time shift is not exact for this linear formation, or None when it is.

    Checked, in this order (each couplings' check: a block of the matrix that is not exactly
    zero; vehicle i may read only itself and, through its link, the vehicle it follows):

    1. each column of the disturbance enters only the vehicle it pushes (``gusts``; None: the
       leader), neither another vehicle's states (``B_d``) nor its uncertainty's input
       (``D_vd``);
    2. vehicle i's states (``A``) and its uncertainty's input ``v_i`` (``C_v``) read only its
       own states and its parent's;
    3. ``w_k`` enters only vehicle k's states (``B_w``), and no other vehicle's uncertainty
       input (``D_vw``);
    4. ``e`` reads only the observed follower's and its parent's states (``C_e``), with no
       feedthrough (``D_ew = 0``, ``D_ed = 0``);
    5. the observed follower's part of ``e`` has no feedthrough in its first two derivatives.

    Parameters
    ----------
    system : UncertainSystem
        The undelayed formation (layout of :class:`ShiftedFormation`).
    parents : sequence of int
        ``parents[k - 1]`` is the vehicle follower k follows.
    observed : int
        The observed follower, in [1, N - 1].
    gusts : sequence of int, optional
        The vehicle each column of ``d`` pushes (default: the leader, every column).

    Raises
    ------
    TypeError, ValueError
        When the arguments do not have the layout of :class:`ShiftedFormation` (the message
        names the argument).
    """
    if not isinstance(system, UncertainSystem):
        raise ArgumentTypeError(
            "system", f"system must be an lfexplorer.UncertainSystem; got {type(system).__name__}"
        )
    parents = _checked_parents(parents)
    vehicles = len(parents) + 1
    observed = integer_in_range("observed", observed, low=1, high=vehicles - 1)
    _check_layout(system, vehicles)
    gusts = _checked_gusts(gusts, system, vehicles)
    width = system.states // vehicles
    owners = np.zeros(system.n_d, dtype=int) if gusts is None else np.asarray(gusts)
    return (
        _disturbance_failure(system, owners, vehicles, width)
        or _coupling_failure(system, parents, vehicles, width)
        or _uncertainty_failure(system, vehicles, width)
        or _readout_failure(system, parents, observed, vehicles, width)
        or _derivative_failure(system, owners, observed, width)
    )


def _disturbance_failure(system, owners: np.ndarray, vehicles: int, width: int) -> str | None:
    """Precondition 1 of :func:`shift_preconditions`: where a column of ``d`` enters a vehicle
    other than its owner (``owners``: (n_d,) vehicle indices), through ``B_d`` or ``D_vd``."""
    for k in range(1, vehicles):
        foreign = owners != k
        if np.any(system.B_d[_states(k, width)][:, foreign]):
            return f"the disturbance enters follower {k}, downstream of a delayed link"
        if np.any(system.D_vd[_rotors(k)][:, foreign]):
            return (
                f"the disturbance reaches follower {k}'s uncertainty input v_{k} (D_vd), "
                "downstream of a delayed link"
            )
    if np.any(system.B_d[_states(0, width)][:, owners != 0]) or np.any(
        system.D_vd[_rotors(0)][:, owners != 0]
    ):
        return "a follower's gust enters the leader"
    return None


def _coupling_failure(system, parents, vehicles: int, width: int) -> str | None:
    """Precondition 2 of :func:`shift_preconditions`: where a vehicle's states (``A``) or
    uncertainty input (``C_v``) read a vehicle other than itself and its parent."""
    for i in range(vehicles):
        for k in range(vehicles):
            if i == k or (i >= 1 and parents[i - 1] == k):
                continue
            if np.any(system.A[_states(i, width), _states(k, width)]):
                return (
                    f"vehicle {k}'s state reaches vehicle {i}, which does not follow it: a "
                    "delay would sit in a feedback loop (or be bypassed)"
                )
            if np.any(system.C_v[_rotors(i), _states(k, width)]):
                return (
                    f"vehicle {k}'s state reaches vehicle {i}'s uncertainty input v_{i} (C_v), "
                    f"and vehicle {i} does not follow vehicle {k}: a delay would sit in a "
                    "feedback loop (or be bypassed)"
                )
    return None


def _uncertainty_failure(system, vehicles: int, width: int) -> str | None:
    """Precondition 3 of :func:`shift_preconditions`: where ``w_k`` enters another vehicle's
    states (``B_w``) or uncertainty input (``D_vw``)."""
    for i in range(vehicles):
        for k in range(vehicles):
            if i == k:
                continue
            if np.any(system.B_w[_states(i, width), _rotors(k)]):
                return (
                    f"vehicle {k}'s uncertainty output w_{k} enters vehicle {i}'s states "
                    "(B_w): each vehicle's Delta must act on that vehicle alone"
                )
            if np.any(system.D_vw[_rotors(i), _rotors(k)]):
                return (
                    f"vehicle {k}'s uncertainty output w_{k} reaches vehicle {i}'s uncertainty "
                    "input (D_vw): each vehicle's Delta must act on that vehicle alone"
                )
    return None


def _readout_failure(system, parents, observed: int, vehicles: int, width: int) -> str | None:
    """Precondition 4 of :func:`shift_preconditions`: where ``e`` reads a vehicle other than
    the observed follower and its parent (``C_e``), or has feedthrough."""
    parent = parents[observed - 1]
    for k in range(vehicles):
        if k not in (observed, parent) and np.any(system.C_e[:, _states(k, width)]):
            return (
                f"e reads vehicle {k}'s states (C_e), but only the observed follower "
                f"{observed} and the vehicle it follows ({parent}) can be read out by the shift"
            )
    feedthrough = np.hstack([system.D_ew, system.D_ed])
    if np.any(feedthrough):
        return (
            "e has feedthrough (D_ew or D_ed nonzero): the deviation at T must be read from "
            "the states alone"
        )
    return None


def _derivative_failure(system, owners: np.ndarray, observed: int, width: int) -> str | None:
    """Precondition 5 of :func:`shift_preconditions`: whether the observed follower's part of
    ``e`` has feedthrough (from the inputs its delay moves) in its first or second
    derivative."""
    part = np.zeros_like(system.C_e)
    part[:, _states(observed, width)] = system.C_e[:, _states(observed, width)]
    # The follower's own gust drives a part of delta_E that does not move with its delay.
    ahead = np.ones(system.B.shape[1], dtype=bool)
    ahead[system.n_w + np.flatnonzero(owners == observed)] = False
    for order in range(2):
        if np.any(np.abs(part @ system.B[:, ahead]) > 1e-12 * max(1.0, np.abs(part).max())):
            return (
                f"the observed follower's part of e has feedthrough in its derivative of "
                f"order {order + 1}"
            )
        part = part @ system.A
    return None


def shifted_formation(scenario) -> ShiftedFormation:
    """The undelayed formation of ``scenario`` (a :class:`lfexplorer.Scenario`).

    Raises
    ------
    ShiftNotExact
        When a precondition of the module docstring fails (the message says which).
    """
    model = scenario.linearize()
    io = model.channels
    vehicles = scenario.vehicles
    keep = list(range(ROTORS * vehicles)) + list(range(io.d.start, io.d.stop))
    rows = list(range(ROTORS * vehicles)) + list(range(io.e.start, io.e.stop))
    blocks = [
        DynamicUncertainty(
            scenario.bound,
            ROTORS,
            ROTORS,
            basis_order=scenario.basis_order,
            basis_pole=scenario.basis_pole,
        )
        for _ in range(vehicles)
    ]
    system = UncertainSystem(
        model.A, model.B[:, keep], model.C[rows], model.D[np.ix_(rows, keep)], blocks=blocks
    )
    gusts = None
    if scenario.gusts > 1:
        gusts = tuple(j // GUST_CHANNELS for j in range(io.d.stop - io.d.start))
    return ShiftedFormation(
        system, scenario.observed_follower, scenario.horizon, scenario.formation.parents, gusts
    )
