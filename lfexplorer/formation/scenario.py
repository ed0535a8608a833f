"""The leader-follower scenario of the paper's Section IV as data (its linear model is in
:mod:`.linearization`, the analysis of its bound in :mod:`.analysis`).

Quadcopters (:mod:`lfexplorer.formation.uav.dynamics`), the formation law
(:mod:`lfexplorer.formation.uav.formation_law`), and the uncertainties:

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
from dataclasses import dataclass, field

import numpy as np

from .._validation import ArgumentError, ArgumentTypeError, integer_in_range, real_in_range
from ..engine import UncertainSystem
from .fields import MEANINGS, field_value, replace_fields
from .linearization import LinearFormation, Trim, linearize, uncertain_system
from .uav.dynamics import level_thrust, trim_state, vehicle_rhs
from .uav.formation_law import (
    formation_deviation,
    formation_point,
    formation_reference,
    transmitted,
)
from .uav.params import ControllerGains, QuadcopterParameters
from .uav.topology import (
    NAMED_TOPOLOGIES,
    ROTORS,
    Formation,
    build_formation,
    checked_parents,
    named_parents,
)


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
        above (``delay_cover``, ``delay_basis_*``, ``nonexpansive``), a coarser bound; it is
        also used, with a note, where the shift is not exact.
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
        return build_formation(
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

    # Linear model (lfexplorer.formation.linearization) -----------------------------------------
    def linearize(self) -> LinearFormation:
        """Each vehicle linearized on its own at the trim, then interconnected
        (:func:`lfexplorer.formation.linearization.linearize`)."""
        return linearize(self)

    def uncertain_system(self) -> UncertainSystem:
        """The LFT of :meth:`linearize` with the scenario's uncertainty blocks
        (:func:`lfexplorer.formation.linearization.uncertain_system`)."""
        return uncertain_system(self)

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


def paper_scenario() -> Scenario:
    """The paper's scenario: b = 0.2, tau_max = 0.5 s, T = 20 s, 2 m at 45 deg, 10 m/s, 30 m."""
    return Scenario()
