r"""Formations of N vehicles: who follows whom, where, and the linear interconnection.

Vehicle 0 is the leader, vehicles 1 .. N-1 are followers; follower k follows its *parent*
``parents[k - 1]``, always a vehicle with a smaller index (a vehicle ahead of it), so index
order is a causal order and the followers form a tree rooted at the leader. Named trees:

* ``"chain"``: follower k follows vehicle k - 1 — an echelon line.
* ``"star"``: every follower follows the leader.
* ``"V"``: two echelon wings — followers 1 and 2 follow the leader, follower k > 2 follows
  follower k - 2 (odd followers on one wing, even ones on the other).
* ``"tree"``: any ``parents`` (see :func:`checked_parents`).

Where each follower flies (:func:`tree_geometry`), so that no two share a formation point:
the j-th follower of a vehicle (j = 1, 2, ... in index order) keeps
``(rank d_ref, sign phi_ref)`` behind it, ``rank = ceil(j / 2)``, and ``sign`` the side of
the vehicle it follows (+ for the leader) for odd j, the other side for even j. A chain is
then an echelon at ``(d_ref, +phi_ref)`` per link, a star a V with ``d_ref`` between the
followers along each arm (followers 1, 3, 5 ... at +phi_ref, 2, 4, 6 ... at -phi_ref), and
the V formation's wings echelons at ``(d_ref, +-phi_ref)``. With two vehicles all are the
paper's pair.

Each link k (to follower k) has its own unknown constant delay ``tau_k`` and each vehicle its
own rotor-command uncertainty ``Delta_i``. The linear model of the formation has the inputs
and outputs (block sizes in brackets, ``L = 5`` link signals)::

    inputs  [w_0 (4), ..., w_{N-1} (4), w_tau_1 (L), ..., w_tau_{N-1} (L), d (2 G)]
    outputs [v_0 (4), ..., v_{N-1} (4), v_tau_1 (L), ..., v_tau_{N-1} (L), e (2)]

with ``G = 1`` (the wind on the leader, the paper's) or ``G = N`` (every vehicle its own gust,
``d = [d_0; ...; d_{N-1}]``), and states ``[x_0; ...; x_{N-1}]`` (18 each). With two
vehicles this is the paper's loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral

import numpy as np

from ..._validation import ArgumentError, ArgumentTypeError, choice, integer_in_range
from .dynamics import STATES

TOPOLOGIES = ("chain", "star", "V", "tree")
#: The topologies with a name (every other tree is ``"tree"`` with explicit parents).
NAMED_TOPOLOGIES = ("chain", "star", "V")
#: Largest number of vehicles of a scenario (the analysis cost grows like N^3 per solve).
MAX_VEHICLES = 10
ROTORS = 4
LINK = 5
#: Force channels of one gust (world x and y) [N].
GUST_CHANNELS = 2


@dataclass(frozen=True)
class Formation:
    """Who follows whom, and at which separation and bearing.

    Attributes
    ----------
    topology : {"chain", "star", "V", "tree"}
    parents : tuple of int
        ``parents[k - 1]``: the vehicle follower k follows.
    separations : tuple of float
        Follower k's ``d_k`` [m] behind its parent.
    bearings : tuple of float
        Follower k's ``phi_k`` [rad].
    """

    topology: str
    parents: tuple
    separations: tuple
    bearings: tuple

    @property
    def vehicles(self) -> int:
        return len(self.parents) + 1

    def parent(self, follower: int) -> int:
        return self.parents[follower - 1]

    def geometry(self, follower: int) -> tuple[float, float]:
        """``(d_k [m], phi_k [rad])`` of follower k."""
        return self.separations[follower - 1], self.bearings[follower - 1]

    def path(self, vehicle: int) -> tuple[int, ...]:
        """The vehicles from the leader to ``vehicle`` (both included), in order."""
        path = [vehicle]
        while path[-1] != 0:
            path.append(self.parent(path[-1]))
        return tuple(reversed(path))

    def cumulative_delays(self, delays: np.ndarray) -> np.ndarray:
        """How late each vehicle sees the leader: (runs, N) [s] from link delays (runs, N-1).

        The leader's entry is 0; follower k's is its parent's plus ``tau_k``.
        """
        delays = np.asarray(delays, dtype=float)
        total = np.zeros(delays.shape[:-1] + (self.vehicles,))
        for k in range(1, self.vehicles):
            total[..., k] = total[..., self.parent(k)] + delays[..., k - 1]
        return total


def named_parents(topology: str, vehicles: int) -> tuple:
    """``parents`` of a named topology (:data:`NAMED_TOPOLOGIES`) of ``vehicles`` vehicles."""
    choice("topology", topology, NAMED_TOPOLOGIES)
    vehicles = integer_in_range("vehicles", vehicles, low=2, high=MAX_VEHICLES)
    followers = range(1, vehicles)
    if topology == "chain":
        return tuple(k - 1 for k in followers)
    if topology == "star":
        return tuple(0 for _ in followers)
    return tuple(0 if k <= 2 else k - 2 for k in followers)


def checked_parents(parents, *, vehicles: int | None = None) -> tuple:
    """``parents`` as a tuple of int after checking that it is a tree rooted at the leader.

    ``parents[k - 1]`` is the vehicle follower k follows: an integer in ``[0, k - 1]`` (a
    vehicle ahead of it; this also rules out cycles). With ``vehicles``, it must hold
    ``vehicles - 1`` entries.

    Raises
    ------
    TypeError
        Not a sequence of integers.
    ValueError
        A parent that does not exist, is the follower itself or comes after it, or the wrong
        length (the message names ``parents``, the entry and its value).
    """
    if isinstance(parents, str | bytes) or not hasattr(parents, "__len__"):
        raise ArgumentTypeError(
            "parents",
            "parents must be a sequence of vehicle indices (parents[k-1] is the vehicle "
            f"follower k follows, the leader is 0); got {parents!r}",
        )
    parents = tuple(parents)
    count = len(parents) + 1
    if vehicles is not None and count != vehicles:
        raise ArgumentError(
            "parents",
            f"parents must hold vehicles - 1 = {vehicles - 1} entries (one per follower); got "
            f"{len(parents)}: {parents!r}",
        )
    if not 2 <= count <= MAX_VEHICLES:
        raise ArgumentError(
            "parents",
            f"parents must hold 1 to {MAX_VEHICLES - 1} entries (2 to {MAX_VEHICLES} "
            f"vehicles); got {len(parents)}",
        )
    checked = []
    for k, parent in enumerate(parents, start=1):
        if isinstance(parent, bool) or not isinstance(parent, Integral):
            raise ArgumentTypeError(
                "parents", f"parents[{k - 1}] must be an integer vehicle index; got {parent!r}"
            )
        parent = int(parent)
        if parent < 0 or parent >= count:
            raise ArgumentError(
                "parents",
                f"parents[{k - 1}] = {parent}: follower {k} follows a vehicle that does not "
                f"exist (vehicles are 0 .. {count - 1}, the leader is 0)",
            )
        if parent >= k:
            what = "itself" if parent == k else f"follower {parent}, which comes after it"
            raise ArgumentError(
                "parents",
                f"parents[{k - 1}] = {parent}: follower {k} follows {what}; every follower "
                f"must follow a vehicle ahead of it (an index in [0, {k - 1}]), which also "
                "rules out cycles",
            )
        checked.append(parent)
    return tuple(checked)


def tree_geometry(parents: tuple, separation: float, bearing: float) -> tuple[tuple, tuple]:
    """``(separations, bearings)`` of every follower of the tree (rule: the module docstring).

    Parameters
    ----------
    parents : tuple of int
        Checked by :func:`checked_parents`.
    separation : float
        d_ref [m].
    bearing : float
        phi_ref [rad].
    """
    side = [1.0]  # the leader's side
    children = [0] * (len(parents) + 1)
    separations, bearings = [], []
    for parent in parents:
        children[parent] += 1
        j = children[parent]
        sign = side[parent] if j % 2 else -side[parent]
        side.append(sign)
        separations.append(math.ceil(j / 2) * separation)
        bearings.append(sign * bearing)
    return tuple(separations), tuple(bearings)


def build_formation(
    topology: str,
    vehicles: int,
    separation: float,
    bearing: float,
    *,
    parents: tuple | None = None,
    geometry: tuple | None = None,
) -> Formation:
    """The :class:`Formation` of ``vehicles`` vehicles (see the module docstring).

    Parameters
    ----------
    topology : {"chain", "star", "V", "tree"}
    vehicles : int
        N, in [2, :data:`MAX_VEHICLES`].
    separation : float
        d_ref [m].
    bearing : float
        phi_ref [rad].
    parents : tuple of int, optional
        Required for ``"tree"`` (and only there): ``parents[k - 1]`` is follower k's parent.
    geometry : tuple of (float, float), optional
        ``(d_k [m], phi_k [rad])`` of every follower instead of the rule of
        :func:`tree_geometry` (e.g. a path cut out of a larger tree).
    """
    choice("topology", topology, TOPOLOGIES)
    vehicles = integer_in_range("vehicles", vehicles, low=2, high=MAX_VEHICLES)
    if topology == "tree":
        if parents is None:
            raise ArgumentError("parents", "topology 'tree' needs parents=(...); got None")
        parents = checked_parents(parents, vehicles=vehicles)
    else:
        parents = named_parents(topology, vehicles)
    if geometry is None:
        separations, bearings = tree_geometry(parents, separation, bearing)
    else:
        separations = tuple(float(d) for d, _ in geometry)
        bearings = tuple(float(phi) for _, phi in geometry)
    return Formation(topology, parents, separations, bearings)


@dataclass(frozen=True)
class Channels:
    """Column (input) and row (output) slices of the formation's linear model.

    ``w[i]`` / ``v[i]``: vehicle i's uncertainty channels; ``tau[k - 1]``: link k's channels
    (the same slice for inputs ``w_tau`` and outputs ``v_tau``); ``d`` / ``e``: disturbance and
    performance output. ``gusts``: how many vehicles the wind pushes, the first ``gusts``
    (1: the leader only, the paper's; N: every vehicle, ``d = [d_0; ...; d_{N-1}]``, two
    force components [N] each, ``gust[k]`` vehicle k's).
    """

    vehicles: int
    gusts: int = 1
    filters: int = 0

    @property
    def width(self) -> int:
        """States per vehicle: its 18, then its gust filter's ``filters`` (Dryden: 3)."""
        return STATES + self.filters

    def vehicle(self, k: int) -> slice:
        """Vehicle k's own 18 states (without its gust filter's)."""
        return slice(self.width * k, self.width * k + STATES)

    def filter(self, k: int) -> slice:
        """Vehicle k's gust filter states (empty without one)."""
        return slice(self.width * k + STATES, self.width * (k + 1))

    @property
    def w(self) -> tuple[slice, ...]:
        return tuple(slice(ROTORS * i, ROTORS * (i + 1)) for i in range(self.vehicles))

    v = w

    @property
    def tau(self) -> tuple[slice, ...]:
        start = ROTORS * self.vehicles
        return tuple(slice(start + LINK * k, start + LINK * (k + 1)) for k in range(self.links))

    @property
    def links(self) -> int:
        return self.vehicles - 1

    @property
    def size(self) -> int:
        """Number of outputs: ``4 N + 5 (N - 1) + 2`` (the inputs with the leader's gust only)."""
        return ROTORS * self.vehicles + LINK * self.links + GUST_CHANNELS

    @property
    def inputs(self) -> int:
        """Number of inputs: ``4 N + 5 (N - 1) + 2 gusts``."""
        return ROTORS * self.vehicles + LINK * self.links + GUST_CHANNELS * self.gusts

    @property
    def d(self) -> slice:
        return slice(self.inputs - GUST_CHANNELS * self.gusts, self.inputs)

    def gust(self, vehicle: int) -> slice:
        """The columns of vehicle ``vehicle``'s gust (< ``gusts``) among the inputs."""
        start = self.d.start + GUST_CHANNELS * vehicle
        return slice(start, start + GUST_CHANNELS)

    @property
    def e(self) -> slice:
        return slice(self.size - GUST_CHANNELS, self.size)

    def states(self, vehicle: int) -> slice:
        """Every state of ``vehicle``: its own, then its gust filter's."""
        return slice(self.width * vehicle, self.width * (vehicle + 1))


@dataclass(frozen=True, eq=False)
class VehicleJacobians:
    """One vehicle linearized at its trim (each (rows, columns) ndarray).

    ``x' = A x + B_s s + B_w w (+ B_d d)``, commands ``v = C_v x + D_s s``, link signals sent on
    ``s_out = C_s x``; ``s`` the received link signals (zero columns for the leader), ``w`` the
    uncertainty, ``d`` the wind force on this vehicle.
    """

    A: np.ndarray
    B_s: np.ndarray
    B_w: np.ndarray
    B_d: np.ndarray
    C_v: np.ndarray
    D_s: np.ndarray
    C_s: np.ndarray


def interconnect(
    form: Formation,
    vehicles: list[VehicleJacobians],
    deviation: tuple,
    *,
    gusts: int = 1,
    gust_filter=None,
):
    """``(A, B, C, D)`` of the formation's linear model (layout: the module docstring).

    Parameters
    ----------
    form : Formation
    vehicles : list of VehicleJacobians
        One per vehicle, the leader first.
    deviation : (observed, (2, 36) ndarray)
        The performance output's follower and the Jacobian of its ``delta_E`` with respect to
        ``[x_parent; x_observed]``.
    gusts : int
        The wind pushes vehicles ``0 .. gusts - 1`` (1 or N; :class:`Channels`).
    gust_filter : DrydenFilter, optional
        A shaping filter in front of every vehicle's gust (its states follow the vehicle's):
        the inputs ``d`` are then the filters' white inputs.
    """
    N = form.vehicles
    filters = 0 if gust_filter is None else gust_filter.A.shape[0]
    io = Channels(N, gusts, filters)
    n = io.width * N
    A = np.zeros((n, n))
    B = np.zeros((n, io.inputs))
    C = np.zeros((io.size, n))
    D = np.zeros((io.size, io.inputs))

    def push(k: int, J: VehicleJacobians) -> None:
        """Vehicle k's gust: straight into its states, or through its filter."""
        X = io.vehicle(k)
        if gust_filter is None:
            if k < gusts:
                B[X, io.gust(k)] = J.B_d
            return
        F = io.filter(k)
        A[F, F] = gust_filter.A
        A[X, F] = J.B_d @ gust_filter.C
        if k < gusts:
            B[F, io.gust(k)] = gust_filter.B

    leader = vehicles[0]
    X0 = io.vehicle(0)
    A[X0, X0] = leader.A
    B[X0, io.w[0]] = leader.B_w
    push(0, leader)
    C[io.v[0], X0] = leader.C_v
    # Follower k receives s_parent + w_tau_k.
    for k in range(1, N):
        p, J, link = form.parent(k), vehicles[k], io.tau[k - 1]
        Xk, Xp = io.vehicle(k), io.vehicle(p)
        A[Xk, Xk] = J.A
        A[Xk, Xp] = J.B_s @ vehicles[p].C_s
        B[Xk, io.w[k]] = J.B_w
        B[Xk, link] = J.B_s
        push(k, J)
        C[io.v[k], Xp] = J.D_s @ vehicles[p].C_s
        C[io.v[k], Xk] = J.C_v
        D[io.v[k], link] = J.D_s
        C[link, Xp] = vehicles[p].C_s
    observed, jacobian = deviation
    C[io.e, io.vehicle(form.parent(observed))] = jacobian[:, :STATES]
    C[io.e, io.vehicle(observed)] += jacobian[:, STATES:]
    return A, B, C, D
