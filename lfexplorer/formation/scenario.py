r"""The leader-follower scenario of the paper's Section IV as data, a linear model and a bound.

Quadcopters (:mod:`lfexplorer.formation.uav.dynamics`), the formation law
(:mod:`lfexplorer.formation.uav.formation`), and the uncertainties:

* ``Delta_i``, one per vehicle: its rotor thrust commands carry a relative LTI
  uncertainty — the rotors receive ``f_cmd + Delta_i (f_cmd - f_trim)`` with
  ``||Delta_i||_inf <= bound`` (4 x 4, full block). It acts on the control action's deviation
  from trim (unmodeled actuator dynamics); a static thrust-curve error would be absorbed by trim.
* the links: the five signals of the vehicle a follower follows reach it after an unknown
  constant delay ``tau_k in [0, max_delay]``, one per link.

The paper's pair is ``vehicles=2``; larger formations are a chain or a star
(:mod:`lfexplorer.formation.uav.topology`, where the geometry is documented). The disturbance is a
wind force on the leader in world x and y [N] with ``||d||_2 <= 1``; the performance output is the
observed follower's deviation ``delta_E`` [m] from its formation point (relative to the vehicle
it follows). Straight level flight is an equilibrium in the plan frame, so deviations from the
nominal run are deviations from trim.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .._validation import ArgumentError, ArgumentTypeError, integer_in_range, real_in_range
from ..engine.analysis import (
    UNSTABLE_RATE,
    Status,
    WorstCaseGainResult,
    nominal_growth_rate,
    worst_case_gain,
)
from ..engine.piecewise_search import PiecewiseOptimum
from ..engine.remedies import Remedy, merged
from ..engine.system import UncertainSystem
from ..engine.uncertainty import DelayUncertainty, DynamicUncertainty
from .cascade import cascade_start
from .cells import DelayCell, DelayCover
from .fields import MEANINGS, differs_in_numbers_only, field_value, replace_fields
from .ladder import LADDER_VEHICLES, ladder_start
from .shift import ShiftNotExact, shifted_formation
from .shifted_bound import (
    RECERTIFY_EVALUATIONS,
    checked_options,
    recertified_bound,
    shifted_bound,
)
from .uav.dynamics import STATE_NAMES, STATES, level_thrust, trim_state, vehicle_rhs
from .uav.formation import (
    LINK_NAMES,
    formation_deviation,
    formation_point,
    formation_reference,
    transmitted,
)
from .uav.params import ControllerGains, QuadcopterParameters
from .uav.topology import (
    DISTURBANCES,
    LINK,
    NAMED_TOPOLOGIES,
    ROTORS,
    Channels,
    Formation,
    VehicleJacobians,
    checked_parents,
    formation,
    interconnect,
    named_parents,
)
from .uav.turbulence import FILTER_STATES, scenario_filter


@dataclass(frozen=True)
class Scenario:
    """Every parameter of the formation study; the defaults are the paper's (two vehicles).

    Attributes
    ----------
    bound : float
        Relative dynamic uncertainty of each vehicle, ``||Delta_i||_inf``, in [0, 1).
    max_delay : float
        Largest delay of each link tau_max [s], in [0, horizon].
    horizon : float
        Mission length T [s], > 0.
    separation : float
        d_ref [m], > 0.
    bearing_deg : float
        phi_ref [deg], ``|phi_ref| < 90``.
    k_v : float
        Formation gain from forward error to speed [1/s], >= 0.
    k_omega : float
        Formation gain from lateral error to yaw rate [rad/(s m)], >= 0.
    speed : float
        Formation speed [m/s], > 0.
    altitude : float
        Flight altitude [m].
    vehicle : QuadcopterParameters
    controller : ControllerGains
    basis_order, basis_pole : int, float
        IQC basis of the dynamic uncertainties (order, pole [rad/s]).
    delay_cover : {"second", "first"}
    delay_basis_order : int
    delay_basis_pole : float or None
        IQC options of the delay (None: ``-1/max_delay`` clipped to [-10, -0.5] rad/s).
    nonexpansive : bool
        Also use the delay's non-expansiveness IQC.
    vehicles : int
        N, the leader included, in [2, 10].
    topology : {"chain", "star", "V", "tree"}
        Who follows whom (see :mod:`lfexplorer.formation.uav.topology`; irrelevant for two
        vehicles). ``"tree"``: the ``parents`` given.
    parents : tuple of int or None
        Any tree: ``parents[k - 1]`` is the vehicle follower k follows, one ahead of it (the
        leader is 0), N - 1 entries. Given with the default topology it makes the scenario a
        ``"tree"`` (or the named topology whose parents these are: ``(0, 0, 0)`` is the star
        of four); with another named topology it must be that topology's. A cycle, a parent
        that does not exist or comes later is refused, naming ``parents``.
    geometry : tuple of (float, float) or None
        ``(d_k [m], phi_k [deg])`` of every follower behind the vehicle it follows, instead of
        the rule of :mod:`lfexplorer.formation.uav.topology` (from ``separation`` and
        ``bearing_deg``); :meth:`reduced` uses it for a path whose links differ.
    observed : int or None
        The follower (1 .. N-1) whose deviation is the performance output; None: the last.
    delay_model : {"shift", "cover"}
        How :func:`analyze` treats the link delays. ``"shift"`` (default): exactly, as time
        shifts of each follower's own time frame, the observed link's delay range covered by
        cells (:mod:`lfexplorer.formation`). ``"cover"``: as operators inside the delay IQCs
        above (``delay_cover``, ``delay_basis_*``, ``nonexpansive``), the first release's
        analysis, kept for comparison; it is also used, with a note, where the shift is not
        exact.
    wind : {"leader", "all"}
        Which vehicles the wind pushes: the leader only (the paper's), or every vehicle, each
        with its own gust ``d_k`` (2 components [N]); the gusts are independent and share the
        unit energy budget, ``sum_k ||d_k||_2^2 <= 1``.
    gust_model : {"flat", "dryden"}
        ``"flat"``: a gust is any unit-energy force signal. ``"dryden"``: the force is the
        output of the Dryden shaping filters (:mod:`lfexplorer.formation.uav.turbulence`, from
        the altitude, the speed and ``turbulence``) driven by a unit-energy white input; the
        bound and the Monte-Carlo are then over such turbulence.
    turbulence : {"light", "moderate", "severe"}
        The Dryden model's turbulence level (its wind speed at 20 ft: 15, 30, 45 kt).
    """

    bound: float = 0.2
    max_delay: float = 0.5
    horizon: float = 20.0
    separation: float = 2.0
    bearing_deg: float = 45.0
    k_v: float = 0.5
    k_omega: float = 0.3
    speed: float = 10.0
    altitude: float = 30.0
    vehicle: QuadcopterParameters = field(default_factory=QuadcopterParameters)
    controller: ControllerGains = field(default_factory=ControllerGains)
    basis_order: int = 1
    basis_pole: float = -1.0
    delay_cover: str = "second"
    delay_basis_order: int = 1
    delay_basis_pole: float | None = None
    nonexpansive: bool = True
    vehicles: int = 2
    topology: str = "chain"
    observed: int | None = None
    delay_model: str = "shift"
    parents: tuple | None = None
    geometry: tuple | None = None
    wind: str = "leader"
    gust_model: str = "flat"
    turbulence: str = "light"

    def __post_init__(self):
        if not isinstance(self.vehicle, QuadcopterParameters):
            raise TypeError(f"vehicle must be QuadcopterParameters; got {self.vehicle!r}")
        if not isinstance(self.controller, ControllerGains):
            raise TypeError(f"controller must be ControllerGains; got {self.controller!r}")
        for name, meaning in MEANINGS.items():  # the registry's accepted values
            meaning.check(name, field_value(self, name))
        self._normalize_tree()
        if self.observed is not None:  # the follower must exist
            integer_in_range("observed", self.observed, low=1, high=self.vehicles - 1)
        hover = level_thrust(self.speed, self.vehicle)
        if hover / ROTORS >= self.vehicle.max_rotor_thrust:  # the rotors can hold the trim
            raise ArgumentError(
                "vehicle.thrust_to_weight",
                f"vehicle.thrust_to_weight = {self.vehicle.thrust_to_weight:g} cannot hold "
                f"straight flight at {self.speed:g} m/s: each rotor must give "
                f"{hover / ROTORS:.4g} N, the limit is {self.vehicle.max_rotor_thrust:.4g} N; "
                f"allowed: above {hover / (self.vehicle.mass * self.vehicle.gravity):.4g}",
            )
        if self.max_delay > self.horizon:  # a link delay fits in the mission
            raise ArgumentError(
                "max_delay",
                f"max_delay must be at most horizon ({self.horizon:g} s): a link delay longer "
                f"than the mission is not analysed; got {self.max_delay:g}",
            )

    def _normalize_tree(self):
        """Check ``parents`` and ``geometry``; store them as tuples, and a named topology's
        parents as that topology (so that equal formations compare equal)."""
        parents = self.parents
        if parents is None:
            if self.topology == "tree":
                raise ArgumentError(
                    "parents",
                    "topology 'tree' needs parents=(...): parents[k-1] is the vehicle follower "
                    "k follows (the leader is 0); got None",
                )
        else:
            parents = checked_parents(parents, vehicles=self.vehicles)
            own = (
                named_parents(self.topology, self.vehicles)
                if self.topology in NAMED_TOPOLOGIES
                else None
            )
            named = [t for t in NAMED_TOPOLOGIES if named_parents(t, self.vehicles) == parents]
            if parents == own:
                topology = self.topology
            elif self.topology not in ("chain", "tree"):
                raise ArgumentError(
                    "parents",
                    f"parents {parents} are not those of the topology {self.topology!r} "
                    f"({own}); pass topology='tree' (or leave it out) for another tree",
                )
            else:
                topology = named[0] if named else "tree"
            object.__setattr__(self, "topology", topology)
            object.__setattr__(self, "parents", None if topology != "tree" else parents)
        if self.geometry is not None:
            object.__setattr__(self, "geometry", _checked_geometry(self.geometry, self.vehicles))

    def value(self, name: str):
        """The value of field ``name``: a plain field (``"horizon"``) or a dotted parameter of
        the vehicle or the controller (``"controller.velocity"``, ``"vehicle.mass"``)."""
        return field_value(self, name)

    def with_values(self, values=None, /, **plain) -> Scenario:
        """This scenario with fields replaced and checked, dotted names included.

        ``scenario.with_values({"controller.velocity": 0.5}, bound=0.3)``; errors name the
        field as given.
        """
        return replace_fields(self, {**(values or {}), **plain})

    @property
    def bearing(self) -> float:
        """phi_ref [rad]."""
        return math.radians(self.bearing_deg)

    @property
    def observed_follower(self) -> int:
        """The index (1 .. N-1) of the follower whose deviation is the performance output."""
        return self.vehicles - 1 if self.observed is None else self.observed

    @property
    def formation(self) -> Formation:
        """Parents, separations and bearings of every follower."""
        geometry = None
        if self.geometry is not None:
            geometry = tuple((d, math.radians(phi)) for d, phi in self.geometry)
        return formation(
            self.topology,
            self.vehicles,
            self.separation,
            self.bearing,
            parents=self.parents,
            geometry=geometry,
        )

    def _follower(self, follower: int | None) -> int:
        if follower is None:
            return self.observed_follower
        return integer_in_range("follower", follower, low=1, high=self.vehicles - 1)

    # Nonlinear model ------------------------------------------------------------------------
    def leader_reference(self) -> np.ndarray:
        return np.array([self.speed, 0.0, 0.0, self.altitude])

    def trim(self) -> Trim:
        """Straight level flight in formation: the equilibrium of the whole loop."""
        form = self.formation
        states = [trim_state(self.speed, self.altitude, self.vehicle)]
        for k in range(1, self.vehicles):
            separation, bearing = form.geometry(k)
            point = formation_point(transmitted(states[form.parent(k)]), separation, bearing)
            states.append(trim_state(self.speed, self.altitude, self.vehicle, position=point))
        commands = np.full(ROTORS, states[0][12])
        return Trim(np.array(states), commands)

    def leader_rhs(self, x1, actuator, force):
        """``(x1', rotor commands)`` of the leader (batched over leading axes)."""
        reference = np.broadcast_to(self.leader_reference(), x1.shape[:-1] + (4,))
        return vehicle_rhs(
            x1, reference, actuator, force, self.vehicle, self.controller, self.speed
        )

    def follower_reference(self, received, x, *, follower: int | None = None):
        """The formation law of ``follower`` (default: the observed one): its reference
        (..., 4) from the received signals (..., 5) of the vehicle it follows."""
        separation, bearing = self.formation.geometry(self._follower(follower))
        return formation_reference(
            received,
            x,
            separation=separation,
            bearing=bearing,
            k_v=self.k_v,
            k_omega=self.k_omega,
        )

    @property
    def disturbance_text(self) -> str:
        """What the bound covers, in words: "wind gusts of energy ||d||_2 <= 1 N s^0.5 on the
        leader", or on every vehicle, or the Dryden turbulence model."""
        where = "on the leader" if self.wind == "leader" else "on every vehicle (one gust each)"
        if self.gust_model == "dryden":
            return (
                f"{self.turbulence} Dryden turbulence (MIL-F-8785C filters at {self.altitude:g} m "
                f"and {self.speed:g} m/s) {where}, from white inputs of energy ||w||_2 <= 1"
            )
        return f"wind gusts of energy ||d||_2 <= 1 N s^0.5 {where}"

    @property
    def gusts(self) -> int:
        """How many vehicles the wind pushes (the first ones): 1 (``wind="leader"``) or N."""
        return self.vehicles if self.wind == "all" else 1

    def follower_rhs(self, x, received, actuator, *, follower: int | None = None, force=None):
        """``(x', rotor commands)`` of ``follower`` (default: the observed one) given the
        received signals of the vehicle it follows, and the wind ``force`` (..., 2) [N] on it
        (default none)."""
        if force is None:
            force = np.zeros(x.shape[:-1] + (2,))
        return vehicle_rhs(
            x,
            self.follower_reference(received, x, follower=follower),
            actuator,
            force,
            self.vehicle,
            self.controller,
            self.speed,
        )

    def deviation(self, x_parent, x, *, follower: int | None = None):
        """``delta_E`` [m] (..., 2) of ``follower`` (default: the observed one) from the true
        states of the vehicle it follows and its own."""
        separation, bearing = self.formation.geometry(self._follower(follower))
        return formation_deviation(x_parent, x, separation=separation, bearing=bearing)

    # Linear model ---------------------------------------------------------------------------
    def linearize(self) -> LinearFormation:
        """Each vehicle linearized on its own at the trim, then interconnected.

        Returns the matrices of ``G`` with inputs ``[w_0 (4), ..., w_{N-1} (4), w_tau_1 (5),
        ..., w_tau_{N-1} (5), d (2)]`` and outputs ``[v_0, ..., v_{N-1}, v_tau_1, ...,
        v_tau_{N-1}, e]`` (two vehicles: ``[w_1, w_2, w_tau, d]``, ``[v_1, v_2, v_tau, e]``);
        ``v_i`` are rotor command deviations [N], ``v_tau_k`` the link signals sent to follower
        k, ``w_tau_k`` the delay deviation added to what it receives, ``e = delta_E`` [m] of
        the observed follower. States ``[x_0; ...; x_{N-1}]``.
        """
        trim = self.trim()
        form = self.formation
        zeros4, zeros2 = np.zeros(ROTORS), np.zeros(DISTURBANCES)
        W = slice(STATES, STATES + ROTORS)

        def leader(z):
            xdot, cmd = self.leader_rhs(z[:STATES], z[STATES : STATES + 4], z[STATES + 4 :])
            return np.concatenate([xdot, cmd, transmitted(z[:STATES])])

        J = _jacobian(leader, np.concatenate([trim.vehicles[0], zeros4, zeros2]))
        sends = J[STATES + 4 :, :STATES]
        jacobians = [
            VehicleJacobians(
                A=J[:STATES, :STATES],
                B_s=np.zeros((STATES, 0)),
                B_w=J[:STATES, W],
                B_d=J[:STATES, STATES + 4 :],
                C_v=J[STATES : STATES + 4, :STATES],
                D_s=np.zeros((ROTORS, 0)),
                C_s=sends,
            )
        ]
        for k in range(1, self.vehicles):

            def follower(z, k=k):
                rotors = slice(STATES + LINK, STATES + LINK + ROTORS)
                xdot, cmd = self.follower_rhs(
                    z[:STATES],
                    z[STATES : STATES + LINK],
                    z[rotors],
                    follower=k,
                    force=z[rotors.stop :],
                )
                return np.concatenate([xdot, cmd])

            x, s = trim.vehicles[k], transmitted(trim.vehicles[form.parent(k)])
            J = _jacobian(follower, np.concatenate([x, s, zeros4, zeros2]))
            U = slice(STATES + LINK, STATES + LINK + ROTORS)
            has_child = k in form.parents
            sends = _jacobian(transmitted, x) if has_child else np.zeros((LINK, STATES))
            R = slice(STATES, STATES + LINK)
            jacobians.append(
                VehicleJacobians(
                    A=J[:STATES, :STATES],
                    B_s=J[:STATES, R],
                    B_w=J[:STATES, U],
                    B_d=J[:STATES, U.stop :],
                    C_v=J[STATES:, :STATES],
                    D_s=J[STATES:, R],
                    C_s=sends,
                )
            )
        observed = self.observed_follower
        parent = form.parent(observed)
        Je = _jacobian(
            lambda z: self.deviation(z[:STATES], z[STATES:], follower=observed),
            np.concatenate([trim.vehicles[parent], trim.vehicles[observed]]),
        )
        shaping = scenario_filter(self) if self.gust_model == "dryden" else None
        A, B, C, D = interconnect(
            form, jacobians, (observed, Je), gusts=self.gusts, gust_filter=shaping
        )
        filters = 0 if shaping is None else FILTER_STATES
        return LinearFormation(A, B, C, D, trim, Channels(self.vehicles, self.gusts, filters))

    def uncertain_system(self) -> UncertainSystem:
        """The LFT of :meth:`linearize`: ``Delta_0 ... Delta_{N-1}`` (4 x 4) then the delays
        of links 1 .. N-1 (5 channels each)."""
        model = self.linearize()
        dynamic = [
            DynamicUncertainty(
                self.bound, ROTORS, ROTORS, basis_order=self.basis_order, basis_pole=self.basis_pole
            )
            for _ in range(self.vehicles)
        ]
        delays = [
            DelayUncertainty(
                self.max_delay,
                LINK,
                cover=self.delay_cover,
                basis_order=self.delay_basis_order,
                basis_pole=self.delay_basis_pole,
                nonexpansive=self.nonexpansive,
            )
            for _ in range(self.vehicles - 1)
        ]
        return UncertainSystem(model.A, model.B, model.C, model.D, blocks=dynamic + delays)

    def reduced(self) -> Scenario:
        """The smallest scenario with the same worst case: the vehicles on the path from the
        leader to the observed follower (nothing else reaches it — nothing flows back along a
        link), as a chain. A chain observed at follower m keeps vehicles 0 .. m; a star's
        follower becomes a pair at its separation; a V formation's or a tree's path a chain.

        Where every link of the path is at ``(d, s phi_ref)`` with one separation d and one
        side s, the chain has ``separation=d`` and ``bearing_deg`` as given: a path on the
        other side (s = -1) is the mirror image, and the reflection y -> -y maps the
        linearized loop, the uncertainty set and the gust set onto those of the mirrored
        path (on the rotors it is the orthogonal map ``M^-1 diag(1, -1, 1, -1) M``, M the
        mixer, whose rows are orthogonal; it flips the signs of the Y, heading and gust-y
        channels). The uncertainty set seen by the output is the same, so the bound is too;
        mirror-image followers share one analysis. Other paths keep their links' geometry
        (the ``geometry`` field).
        """
        if self.vehicles == 2:
            return self
        observed = self.observed_follower
        form = self.formation
        path = form.path(observed)
        if self.topology == "chain" and self.geometry is None:
            if observed == self.vehicles - 1:
                return self if self.observed is None else dataclasses.replace(self, observed=None)
            return dataclasses.replace(self, vehicles=observed + 1, observed=None)
        links = [form.geometry(k) for k in path[1:]]
        first_d, first_phi = links[0]
        sign = 1.0 if first_phi * self.bearing >= 0 else -1.0
        uniform = self.geometry is None and all(
            math.isclose(d, first_d) and math.isclose(phi, sign * self.bearing, abs_tol=1e-12)
            for d, phi in links
        )
        chain = dict(
            vehicles=len(path), topology="chain", parents=None, observed=None, geometry=None
        )
        if uniform:
            return dataclasses.replace(self, separation=first_d, **chain)
        geometry = tuple((d, math.degrees(phi)) for d, phi in links)
        return dataclasses.replace(self, **{**chain, "geometry": geometry})


def _checked_geometry(geometry, vehicles: int) -> tuple:
    """``geometry`` as a tuple of ``(d_k, phi_k)`` floats after checking its length and that
    every separation is > 0 and every bearing in (-90, 90) deg."""
    if isinstance(geometry, str | bytes) or not hasattr(geometry, "__len__"):
        raise ArgumentTypeError(
            "geometry",
            f"geometry must be a sequence of (separation m, bearing deg) pairs, one per "
            f"follower; got {geometry!r}",
        )
    if len(geometry) != vehicles - 1:
        raise ArgumentError(
            "geometry",
            f"geometry must hold vehicles - 1 = {vehicles - 1} (separation, bearing) pairs; "
            f"got {len(geometry)}",
        )
    checked = []
    for k, pair in enumerate(geometry, start=1):
        if isinstance(pair, str | bytes) or not hasattr(pair, "__len__") or len(pair) != 2:
            raise ArgumentTypeError(
                "geometry", f"geometry[{k - 1}] must be a (separation, bearing) pair; got {pair!r}"
            )
        d = real_in_range(f"geometry[{k - 1}][0]", pair[0], low=0.0, low_open=True)
        phi = real_in_range(
            f"geometry[{k - 1}][1]", pair[1], low=-90.0, high=90.0, low_open=True, high_open=True
        )
        checked.append((d, phi))
    return tuple(checked)


@dataclass(frozen=True, eq=False)
class Trim:
    """The equilibrium: every vehicle's state and the trim rotor commands.

    Attributes
    ----------
    vehicles : (N, 18) ndarray
        The leader first.
    commands : (4,) ndarray
        Rotor commands [N] (the same for every vehicle).
    """

    vehicles: np.ndarray
    commands: np.ndarray

    @property
    def leader(self) -> np.ndarray:
        """(18,) the leader's state."""
        return self.vehicles[0]

    @property
    def follower(self) -> np.ndarray:
        """(18,) the first follower's state (the follower of a pair)."""
        return self.vehicles[1]


@dataclass(frozen=True, eq=False)
class LinearFormation:
    """Linearized formation (see :meth:`Scenario.linearize`); states ``[x_0; ...; x_{N-1}]``,
    ``channels`` the slices of its inputs and outputs."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    trim: Trim
    channels: Channels

    def to_statespace(self):
        """The model as a python-control ``StateSpace`` with named signals.

        Inputs ``w{i}[f1]`` .. ``w{i}[f4]`` (vehicle i's rotor channels [N]),
        ``wtau{k}[X]``, ``[Y]``, ``[heading]``, ``[speed]``, ``[altitude]`` (link k's delay
        deviations) and ``d[x]``, ``d[y]`` (wind force [N]; ``d{k}[x]``, ``d{k}[y]`` on vehicle
        k with ``wind="all"``); outputs ``v...`` and ``vtau...``
        likewise, and ``e[x]``, ``e[y]`` (the observed follower's deviation [m]); states
        ``x{i}[name]`` with the names of :data:`lfexplorer.formation.uav.dynamics.STATE_NAMES`.
        """
        import control  # only here: the core never needs python-control

        vehicles, gusts = self.channels.vehicles, self.channels.gusts
        rotors = [f"{i}[f{j + 1}]" for i in range(vehicles) for j in range(ROTORS)]
        links = [f"tau{k}[{s}]" for k in range(1, vehicles) for s in LINK_NAMES]
        owners = [""] if gusts == 1 else [str(k) for k in range(gusts)]
        winds = [f"d{k}[{axis}]" for k in owners for axis in "xy"]
        return control.ss(
            self.A,
            self.B,
            self.C,
            self.D,
            inputs=[f"w{n}" for n in rotors + links] + winds,
            outputs=[f"v{n}" for n in rotors + links] + ["e[x]", "e[y]"],
            states=[
                f"x{i}[{name}]"
                for i in range(vehicles)
                for name in (*STATE_NAMES, *FILTER_NAMES[: self.channels.filters])
            ],
            name="formation",
        )


#: Names of a vehicle's Dryden filter states (after its own).
FILTER_NAMES = ("gust_u", "gust_v_1", "gust_v_2")


def _jacobian(function, point: np.ndarray) -> np.ndarray:
    """Central finite differences with steps ``1e-6 (1 + |x_i|)``."""
    f0 = function(point)
    J = np.empty((f0.size, point.size))
    for i in range(point.size):
        h = 1e-6 * (1.0 + abs(point[i]))
        up, down = point.copy(), point.copy()
        up[i] += h
        down[i] -= h
        J[:, i] = (function(up) - function(down)) / (2 * h)
    return J


@dataclass(frozen=True, eq=False)
class FormationAnalysis:
    """The guaranteed bound for a scenario.

    Attributes
    ----------
    gamma : float
        Upper bound [m] on ``||delta_E(T)||`` of the observed follower for every gust with
        ``||d||_2 = 1`` (N s^0.5) and every member of the uncertainty set (for the linearized
        loop); inf if not bounded.
    status : Status
    message : str
    elapsed : float
        Wall time [s], linearization included.
    result : WorstCaseGainResult
        The underlying analysis (multipliers, worst-case gust, solver counts).
    scenario : Scenario
    analysed : Scenario
        The scenario whose uncertain system was analysed: ``scenario.reduced()`` (the same
        performance output with only the vehicles that reach it), or ``scenario`` itself.
    delay_model : {"shift", "cover"}
        How the delays were analysed (``"cover"`` also where the shift was not exact).
    cover : DelayCover or None
        With the shift: the fixed delays evaluated and the cells over the observed link's
        delay range (None without delays).
    undelayed : WorstCaseGainResult or None
        With the shift: the multiplier optimization on the undelayed formation (its
        ``optimality_gap`` is the optimizer's proven gap there).
    curvature : WorstCaseGainResult or None
        With the shift and a delay: the bound kappa on the follower's acceleration part.
    worst_delay_optimum : PiecewiseOptimum or None
        With the shift: the multiplier optimizer on the worst fixed delay's own piecewise
        system, whose proven class lower bound is the formation's (None when the worst delay
        is 0 or there are no cells).
    without_bound : WithoutBound or None
        Without a bound, from :func:`lfexplorer.analyze` (``explain=True``): what the member
        search found (:func:`lfexplorer.montecarlo.unbounded.explain_unbounded`), also said
        in ``message``.
    remedies : tuple of Remedy
        What to try for a bound or a tighter one: the remedies ``message`` names, in the
        Python API's words (each interface shows them in its own,
        :func:`lfexplorer.engine.remedies.rendered`).
    """

    gamma: float
    status: Status
    message: str
    elapsed: float
    result: WorstCaseGainResult = field(repr=False)
    scenario: Scenario = field(repr=False)
    analysed: Scenario | None = field(default=None, repr=False)
    delay_model: str = "cover"
    cover: DelayCover | None = field(default=None, repr=False)
    undelayed: WorstCaseGainResult | None = field(default=None, repr=False)
    curvature: WorstCaseGainResult | None = field(default=None, repr=False)
    worst_delay_optimum: PiecewiseOptimum | None = field(default=None, repr=False)
    without_bound: object | None = field(default=None, repr=False)
    remedies: tuple[Remedy, ...] = ()

    @property
    def class_lower_bound(self) -> float:
        """Proven lower bound [m] on the best bound this IQC class can certify (nan if none).

        Cover model: the optimizer's, for the analysed system. Shift model: the largest of
        the undelayed loop's, the one the optimizer proves on the worst fixed delay's own
        piecewise system (its cuts come from the piecewise Riccati escapes; every bound over
        the delays is at least the class's best at that delay) and the exact nominal
        deviation at the delays evaluated. ``status`` is BOUNDED when the gap to it is at most
        the ``optimality`` asked.
        """
        return self.result.class_lower_bound

    @property
    def optimality_gap(self) -> float:
        """``1 - class_lower_bound / gamma`` (nan when no lower bound is proven)."""
        return self.result.optimality_gap

    def save_certificate(self, path):
        """Write the bound's certificate as JSON; returns the path.

        With the time shift and a delay it holds every fixed delay's claim, the curvature
        claim and the cells, with the base (undelayed) system they are built from (kind
        "delay-cells"); otherwise the analysis's single claim. Either way it holds the
        scenario's fields, so that ``lfexplorer verify PATH`` re-linearizes the scenario and
        checks that the claims are about it. Raises ValueError without a bound.
        """
        from ..engine.certificate import save_record
        from .certificate import bound_certificate_record, shift_certificate_record

        if self.cover is not None:
            return save_record(shift_certificate_record(self), path)
        return save_record(bound_certificate_record(self), path)

    @property
    def cells(self) -> tuple[DelayCell, ...]:
        """The delay cells of the observed link (empty without the shift or without delay)."""
        return () if self.cover is None else self.cover.cells

    @property
    def worst_cell(self) -> DelayCell | None:
        """The cell with the largest bound (None without cells)."""
        return None if self.cover is None else self.cover.worst_cell


def paper_scenario() -> Scenario:
    """The paper's scenario: b = 0.2, tau_max = 0.5 s, T = 20 s, 2 m at 45 deg, 10 m/s, 30 m."""
    return Scenario()


def analyze(
    scenario: Scenario,
    *,
    reduce: bool = True,
    fallback: bool = True,
    prove_gap: bool = True,
    **options,
) -> FormationAnalysis:
    """Guaranteed upper bound on the observed follower's terminal deviation for ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    reduce : bool
        Analyse :meth:`Scenario.reduced` — only the vehicles on the path from the leader to
        the observed follower (exact: the others do not reach the output). A star is then
        always a pair, a chain observed at follower m has m + 1 vehicles.
    fallback : bool
        With the time shift (the default), where the first attempt certifies no bound: a chain
        of three to five vehicles is analysed again from the ladder start
        (:mod:`lfexplorer.formation.ladder`, the default from six vehicles on), then with the
        rotor uncertainties' IQC basis poles of :data:`FALLBACK_POLES`; the first bound found
        is returned and the message says which attempt gave it. With the delay cover IQC and
        two or more links in the analysed formation, if the default start search finds
        no multiplier certifying robust stability: first analyse again without the delays'
        non-expansiveness IQC (``nonexpansive=False``: fewer constraints on the delays, so the
        bound stays guaranteed, only possibly looser); if that fails too and the formation is
        a chain, analyse it as given from the cascade start of :mod:`lfexplorer.formation.cascade`
        (the pair's multipliers scaled down the chain). ``analysed`` and ``message`` say which
        attempt gave the result. Measured at T = 20 s (2 cores): the chain of three is
        certified by the second attempt (3.25-3.37 m, against 0.64-0.66 m for the pair), the
        chains of four and five only by the third (see the README for the figures).
    prove_gap : bool
        With the time shift: run the multiplier optimizer on the worst fixed delay's piecewise
        system, whose class lower bound proves the formation's gap (about 1 s on the paper's
        scenario). False skips it (a provisional bound, e.g. a dashboard's warm start): the
        bound is the same and as valid, but only the undelayed loop's and the nominal
        deviations' lower bounds are proven, so the status is usually "optimizer stopped
        early".
    **options
        Passed to :func:`lfexplorer.worst_case_gain` (e.g. ``tolerance``), checked before any
        work starts. ``measure`` can only be ``"terminal"``: the formation's performance is the
        observed follower's terminal deviation. With ``delay_model="shift"`` they apply to the
        undelayed formation's analysis (see :func:`lfexplorer.formation.shifted_bound`:
        ``riccati`` can only be ``"hamiltonian"``, ``disturbance`` applies to the undelayed
        analysis only), and the undelayed and the curvature analysis run one optimizer start
        each, side by side (``starts`` is checked, then not used).

    Raises
    ------
    TypeError
        ``scenario`` is not a Scenario, or an unknown option.
    ValueError
        An option out of range or one the analysis cannot honour (named in the message).
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    options = _checked_options(scenario, options)
    if not isinstance(prove_gap, bool):
        raise ArgumentTypeError("prove_gap", f"prove_gap must be True or False; got {prove_gap!r}")
    start = time.perf_counter()
    return _analysis(scenario, reduce, fallback, prove_gap, options, start)


#: Relative accuracy of each gamma search of :func:`recertify`.
RECERTIFY_TOLERANCE = 1e-4


def recertify(
    previous: FormationAnalysis,
    scenario: Scenario,
    *,
    tolerance: float = RECERTIFY_TOLERANCE,
    evaluations: int = RECERTIFY_EVALUATIONS,
) -> FormationAnalysis:
    """The bound of ``scenario`` at the multipliers of ``previous``, a similar scenario's
    analysis: no optimizer, about one gamma search per claim.

    ``scenario`` may differ from ``previous.scenario`` in its numeric fields only (the sliders'
    and the vehicle's and controller's parameters; b on the same side of 0), and ``previous``
    must be a time-shift analysis with a bound. The bound is certified for ``scenario``'s own
    values (:func:`~lfexplorer.formation.shifted_bound.recertified_bound`); it is close to
    :func:`analyze`'s for a small change of the values and may be looser, or absent, after a
    large one. The status is that of a bound whose gap is not proven (usually "optimizer
    stopped early"). ``tolerance`` is the relative accuracy of each gamma search (default
    :data:`RECERTIFY_TOLERANCE`, finer than :func:`analyze`'s 1e-3: differences of nearby
    bounds, e.g. :func:`lfexplorer.sensitivity`'s, stay above it). ``evaluations`` (default
    :data:`~lfexplorer.formation.shifted_bound.RECERTIFY_EVALUATIONS`) is the number of
    optimizer evaluations that move the undelayed multipliers first (0: one gamma search at
    ``previous``'s; as tight after a slider step, and about 0.15 s faster on the paper's pair).

    Raises
    ------
    TypeError
        ``previous`` is not a FormationAnalysis or ``scenario`` not a Scenario.
    ValueError
        ``previous`` cannot start ``scenario`` (named ``previous``, with the reason).
    """
    if not isinstance(previous, FormationAnalysis):
        raise ArgumentTypeError(
            "previous", f"previous must be a FormationAnalysis; got {type(previous).__name__}"
        )
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    start = time.perf_counter()
    if previous.delay_model != "shift" or previous.undelayed is None:
        raise ArgumentError(
            "previous", "previous must be a time-shift analysis (delay_model='shift')"
        )
    if not (math.isfinite(previous.gamma) and previous.undelayed.bounded):
        raise ArgumentError("previous", "previous has no bound: no multipliers to start from")
    if not differs_in_numbers_only(previous.scenario, scenario):
        raise ArgumentError(
            "previous",
            "previous must analyse the same formation with other numbers only (and b on the "
            "same side of 0)",
        )
    analysed = scenario.reduced()
    tolerance = real_in_range("tolerance", tolerance, low=0.0, high=0.5, low_open=True)
    found = recertified_bound(
        shifted_formation(analysed),
        analysed.max_delay,
        previous,
        tolerance=tolerance,
        evaluations=evaluations,
    )
    return _shift_analysis(found, scenario, analysed, start)


def _shift_analysis(
    found, scenario, analysed, start, note: str = "", remedies: tuple = ()
) -> FormationAnalysis:
    """The FormationAnalysis of a time-shift bound ``found`` (a ShiftedBound) of ``analysed``,
    with ``note`` after its message (naming ``remedies``); ``start`` is the analysis's start
    time."""
    result = found.result
    return FormationAnalysis(
        result.gamma,
        result.status,
        result.message + note,
        time.perf_counter() - start,
        result,
        scenario,
        analysed,
        delay_model="shift",
        cover=found.cover,
        undelayed=found.undelayed,
        curvature=found.curvature,
        worst_delay_optimum=found.refined,
        remedies=merged(result.remedies, remedies),
    )


#: IQC basis poles [rad/s] of the rotor uncertainties tried in turn (``fallback=True``) where
#: the scenario's own certifies no bound with the time shift.
FALLBACK_POLES = (-0.5, -3.0)


def _analysis(scenario, reduce, fallback, prove_gap, options, start) -> FormationAnalysis:
    """:func:`analyze` without the member search where no bound is certified."""
    analysed = scenario.reduced() if reduce else scenario
    first = _one_analysis(scenario, analysed, fallback, prove_gap, options, start)
    user_start = any(options.get(name) is not None for name in START_OPTIONS)
    if (
        not fallback
        or math.isfinite(first.gamma)
        or first.delay_model != "shift"
        or user_start
        or analysed.bound == 0
    ):
        return first
    rate, _ = nominal_growth_rate(analysed.uncertain_system())
    if rate > UNSTABLE_RATE:
        # The nominal loop is a member of the set: no start and no basis pole can certify it.
        # The engine's remedies (richer IQCs, less uncertainty) cannot help here.
        return dataclasses.replace(
            first,
            message=f"no bound: the nominal loop is unstable (its fastest mode grows like "
            f"e^({rate:.3g} t)), and no multiplier certifies a set with an unstable member; "
            "no other start or basis pole was tried",
            remedies=(),
        )
    tried = [f"basis pole {analysed.basis_pole:g} rad/s: {first.status.value}"]
    # (scenario, ladder start, how the message says it was certified, how it says it failed)
    attempts = []
    if 3 <= analysed.vehicles < LADDER_VEHICLES:
        attempts.append(
            (analysed, True, "the default start search certified nothing", "the ladder start")
        )
    for pole in FALLBACK_POLES:
        if pole != analysed.basis_pole:
            attempts.append(
                (
                    dataclasses.replace(analysed, basis_pole=pole),
                    False,
                    f"certified with the rotor uncertainties' IQC basis pole {pole:g} rad/s",
                    f"basis pole {pole:g} rad/s",
                )
            )
    failed = []
    for other, ladder, certified, name in attempts:
        found = _one_analysis(scenario, other, fallback, prove_gap, options, start, ladder=ladder)
        if math.isfinite(found.gamma):
            note = certified if ladder else f"{certified}; {'; '.join(tried)}"
            return dataclasses.replace(found, message=f"{found.message} ({note})")
        tried.append(f"{name}: {found.status.value}")
        failed.append(found.remedies)
    return dataclasses.replace(
        first,
        message=f"{first.message} (also tried: {'; '.join(tried[1:])})",
        remedies=merged(first.remedies, *failed),
    )


def _one_analysis(
    scenario, analysed, fallback, prove_gap, options, start, *, ladder: bool = False
) -> FormationAnalysis:
    """One attempt of :func:`analyze`; ``ladder`` starts a chain shorter than
    :data:`~lfexplorer.formation.ladder.LADDER_VEHICLES` from the ladder too."""
    note = ""
    if analysed.delay_model == "shift":
        try:
            shifted = shifted_formation(analysed)
        except ShiftNotExact as exc:
            note = f" ({exc}; analysed with the delay cover IQC instead)"
        else:
            options, started, remedies = _ladder_options(analysed, options, force=ladder)
            found = shifted_bound(
                shifted,
                analysed.max_delay,
                options,
                n_jobs=options.get("n_jobs"),
                prove_gap=prove_gap,
            )
            return _shift_analysis(found, scenario, analysed, start, started, remedies)
    if analysed.vehicles > 2 and options.get("initial_multipliers") is not None:
        # A warm start from a chain's certificate (e.g. the cascade's, badly scaled by design).
        options = {"balance": True, **options}
    result = _bound(analysed, options)
    message, remedies = result.message, result.remedies
    links = analysed.vehicles > 2 and analysed.max_delay > 0
    if fallback and links and result.status == Status.NOT_ROBUSTLY_STABLE:
        analysed, result, message, remedies = _fallbacks(analysed, result, options)
    elapsed = time.perf_counter() - start
    return FormationAnalysis(
        result.gamma,
        result.status,
        message + note,
        elapsed,
        result,
        scenario,
        analysed,
        remedies=remedies,
    )


def _checked_options(scenario: Scenario, options: dict) -> dict:
    """``options`` of :func:`analyze` without ``measure`` (which must be "terminal"), checked
    for the time shift (:func:`~lfexplorer.formation.shifted_bound.checked_options`) when the
    scenario asks for it."""
    options = dict(options)
    measure = options.pop("measure", "terminal")
    if measure != "terminal":
        raise ArgumentError(
            "measure",
            "measure must be 'terminal' for a formation: its performance is the observed "
            f"follower's terminal deviation delta_E(T), ||d||_2 <= 1; got {measure!r}",
        )
    if scenario.delay_model == "shift":
        checked_options(options)
    return options


#: Multiplier evaluations of a long chain's undelayed optimizer after the ladder's start
#: (unless ``max_evaluations`` is given): from :data:`BUDGET_VEHICLES` vehicles on.
CHAIN_EVALUATIONS = 40
#: Chains from this many vehicles on get the budget above.
BUDGET_VEHICLES = 6


def _ladder_options(
    analysed: Scenario, options: dict, *, force: bool
) -> tuple[dict, str, tuple[Remedy, ...]]:
    """``options`` with the ladder's start (:mod:`lfexplorer.formation.ladder`) for a chain of
    :data:`~lfexplorer.formation.ladder.LADDER_VEHICLES` or more vehicles (with ``force``: of
    three or more) without a start of the caller's, and the note for the message ("" without
    it) with the remedies it names."""
    user_start = any(options.get(name) is not None for name in START_OPTIONS)
    fewest = 3 if force else LADDER_VEHICLES
    if analysed.vehicles < fewest or analysed.bound == 0 or user_start:
        return options, "", ()
    ladder = ladder_start(analysed)
    if ladder.multipliers is None:
        note = f" ({ladder.message}; the default start search was used)"
        return options, note, ladder.remedies
    options = {**options, "initial_multipliers": ladder.multipliers}
    if analysed.vehicles >= BUDGET_VEHICLES:
        options.setdefault("max_evaluations", CHAIN_EVALUATIONS)
    return options, f" ({ladder.message})", ladder.remedies


def _bound(analysed: Scenario, options: dict) -> WorstCaseGainResult:
    return worst_case_gain(
        analysed.uncertain_system(), analysed.horizon, measure="terminal", **options
    )


#: Options of :func:`worst_case_gain` by which the caller chooses the optimizer's start.
START_OPTIONS = ("initial_multipliers", "start_multipliers")


def _fallbacks(
    first_scenario: Scenario, first: WorstCaseGainResult, options: dict
) -> tuple[Scenario, WorstCaseGainResult, str, tuple[Remedy, ...]]:
    """The attempts of :func:`analyze` after the default start search found no robustly
    stabilizing multiplier: without the non-expansiveness IQC, then (a chain) from the cascade
    start. Returns the scenario analysed, its result, the message and the remedies it
    names."""
    analysed, result, message = first_scenario, first, first.message
    remedies = first.remedies
    notes = [f"{first.riccati_solves} Riccati solves on the default attempt"]
    if analysed.nonexpansive:
        analysed = dataclasses.replace(analysed, nonexpansive=False)
        result = _bound(analysed, options)
        notes.append(f"{result.riccati_solves} without the non-expansiveness IQC")
        message = (
            f"{result.message} (analysed without the delays' non-expansiveness IQC: with it, "
            f"{first.message}; {first.riccati_solves} Riccati solves spent on that attempt)"
        )
        remedies = merged(result.remedies, first.remedies)
    user_start = any(options.get(name) is not None for name in START_OPTIONS)
    if result.status != Status.NOT_ROBUSTLY_STABLE or analysed.topology != "chain" or user_start:
        return analysed, result, message, remedies
    cascade = cascade_start(first_scenario)
    if cascade.multipliers is None:
        return (
            analysed,
            result,
            f"{message} ({cascade.message})",
            merged(remedies, cascade.remedies),
        )
    result = _bound(
        first_scenario, {**options, "start_multipliers": cascade.multipliers, "balance": True}
    )
    message = (
        f"{result.message} (the default start search found no multiplier certifying robust "
        f"stability; {cascade.message}; {', '.join(notes)} before)"
    )
    return first_scenario, result, message, result.remedies
