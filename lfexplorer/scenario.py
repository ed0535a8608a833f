r"""The leader-follower scenario of the paper's Section IV as data, a linear model and a bound.

Two quadcopters (:mod:`lfexplorer.uav.dynamics`), the formation law
(:mod:`lfexplorer.uav.formation`), and three uncertainties:

* ``Delta_1``, ``Delta_2``: each vehicle's rotor thrust commands carry a relative LTI
  uncertainty — the rotors receive ``f_cmd + Delta_i (f_cmd - f_trim)`` with
  ``||Delta_i||_inf <= bound`` (4 x 4, full block). It acts on the control action's deviation
  from trim (unmodeled actuator dynamics); a static thrust-curve error would be absorbed by trim.
* the link: the five leader signals reach the follower after one unknown constant delay
  ``tau in [0, max_delay]``.

The disturbance is a wind force on the leader in world x and y [N] with ``||d||_2 <= 1``;
the performance output is the follower's deviation ``delta_E`` [m] from its formation point.
Straight level flight is an equilibrium in the plan frame, so deviations from the nominal run
are deviations from trim.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ._validation import choice, integer_in_range, real_in_range
from .analysis import Status, WorstCaseGainResult, worst_case_gain
from .system import UncertainSystem
from .uav.dynamics import STATES, trim_state, vehicle_rhs
from .uav.formation import (
    LINK_SIGNALS,
    formation_deviation,
    formation_reference,
    transmitted,
)
from .uav.params import ControllerGains, QuadcopterParameters
from .uncertainty import DELAY_COVERS, DelayUncertainty, DynamicUncertainty

ROTORS = 4
LINK = len(LINK_SIGNALS)
DISTURBANCES = 2


@dataclass(frozen=True)
class Scenario:
    """Every parameter of the two-vehicle study; the defaults are the paper's.

    Attributes
    ----------
    bound : float
        Relative dynamic uncertainty of each vehicle, ``||Delta_i||_inf``, in [0, 1).
    max_delay : float
        Largest link delay tau_max [s], >= 0.
    horizon : float
        Mission length T [s], > 0.
    separation : float
        d_ref [m], > 0.
    bearing_deg : float
        phi_ref [deg], |phi_ref| < 90.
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

    def __post_init__(self):
        real_in_range("bound", self.bound, low=0.0, high=1.0, high_open=True)
        real_in_range("max_delay", self.max_delay, low=0.0)
        real_in_range("horizon", self.horizon, low=0.0, low_open=True)
        real_in_range("separation", self.separation, low=0.0, low_open=True)
        real_in_range(
            "bearing_deg", self.bearing_deg, low=-90.0, high=90.0, low_open=True, high_open=True
        )
        real_in_range("k_v", self.k_v, low=0.0)
        real_in_range("k_omega", self.k_omega, low=0.0)
        real_in_range("speed", self.speed, low=0.0, low_open=True)
        real_in_range("altitude", self.altitude)
        if not isinstance(self.vehicle, QuadcopterParameters):
            raise TypeError(f"vehicle must be QuadcopterParameters; got {self.vehicle!r}")
        if not isinstance(self.controller, ControllerGains):
            raise TypeError(f"controller must be ControllerGains; got {self.controller!r}")
        integer_in_range("basis_order", self.basis_order, low=0, high=6)
        real_in_range("basis_pole", self.basis_pole, high=0.0, high_open=True)
        choice("delay_cover", self.delay_cover, DELAY_COVERS)
        integer_in_range("delay_basis_order", self.delay_basis_order, low=0, high=6)
        if self.delay_basis_pole is not None:
            real_in_range("delay_basis_pole", self.delay_basis_pole, high=0.0, high_open=True)

    @property
    def bearing(self) -> float:
        """phi_ref [rad]."""
        return math.radians(self.bearing_deg)

    # Nonlinear model ------------------------------------------------------------------------
    def leader_reference(self) -> np.ndarray:
        return np.array([self.speed, 0.0, 0.0, self.altitude])

    def trim(self) -> Trim:
        """Straight level flight in formation: the equilibrium of the two-vehicle loop."""
        leader = trim_state(self.speed, self.altitude, self.vehicle)
        offset = -self.separation * np.array([math.cos(self.bearing), math.sin(self.bearing)])
        follower = trim_state(self.speed, self.altitude, self.vehicle, position=offset)
        commands = np.full(ROTORS, leader[12])
        return Trim(leader, follower, commands)

    def leader_rhs(self, x1, actuator, force):
        """``(x1', rotor commands)`` of the leader (batched over leading axes)."""
        reference = np.broadcast_to(self.leader_reference(), x1.shape[:-1] + (4,))
        return vehicle_rhs(
            x1, reference, actuator, force, self.vehicle, self.controller, self.speed
        )

    def follower_reference(self, received, x2):
        """The formation law: the follower's reference (..., 4) from received leader signals."""
        return formation_reference(
            received,
            x2,
            separation=self.separation,
            bearing=self.bearing,
            k_v=self.k_v,
            k_omega=self.k_omega,
        )

    def follower_rhs(self, x2, received, actuator):
        """``(x2', rotor commands)`` of the follower given the received leader signals."""
        return vehicle_rhs(
            x2,
            self.follower_reference(received, x2),
            actuator,
            np.zeros(x2.shape[:-1] + (2,)),
            self.vehicle,
            self.controller,
            self.speed,
        )

    def deviation(self, x1, x2):
        """``delta_E`` [m] (..., 2)."""
        return formation_deviation(x1, x2, separation=self.separation, bearing=self.bearing)

    # Linear model ---------------------------------------------------------------------------
    def linearize(self) -> LinearFormation:
        """Each vehicle linearized on its own at the trim, then interconnected.

        Returns the matrices of ``G`` with inputs ``[w_1 (4), w_2 (4), w_tau (5), d (2)]`` and
        outputs ``[v_1 (4), v_2 (4), v_tau (5), e (2)]``; ``v_i`` are rotor command deviations
        [N], ``v_tau`` the leader's link signals, ``w_tau`` the delay deviation added to what
        the follower receives, ``e = delta_E`` [m].
        """
        trim = self.trim()
        x1, x2 = trim.leader, trim.follower
        s1 = transmitted(x1)
        zeros4, zeros2 = np.zeros(ROTORS), np.zeros(DISTURBANCES)

        def leader(z):
            xdot, cmd = self.leader_rhs(z[:STATES], z[STATES : STATES + 4], z[STATES + 4 :])
            return np.concatenate([xdot, cmd, transmitted(z[:STATES])])

        def follower(z):
            xdot, cmd = self.follower_rhs(z[:STATES], z[STATES : STATES + LINK], z[STATES + LINK :])
            return np.concatenate([xdot, cmd])

        J1 = _jacobian(leader, np.concatenate([x1, zeros4, zeros2]))
        J2 = _jacobian(follower, np.concatenate([x2, s1, zeros4]))
        Je = _jacobian(lambda z: self.deviation(z[:STATES], z[STATES:]), np.concatenate([x1, x2]))
        n = 2 * STATES
        A = np.zeros((n, n))
        B = np.zeros((n, 2 * ROTORS + LINK + DISTURBANCES))
        C = np.zeros((2 * ROTORS + LINK + DISTURBANCES, n))
        S = slice(0, STATES)
        F = slice(STATES, n)
        A1, B1w, B1d = (
            J1[:STATES, :STATES],
            J1[:STATES, STATES : STATES + 4],
            J1[:STATES, STATES + 4 :],
        )
        C1v, C1s = J1[STATES : STATES + 4, :STATES], J1[STATES + 4 :, :STATES]
        A2, B2s, B2w = (
            J2[:STATES, :STATES],
            J2[:STATES, STATES : STATES + LINK],
            J2[:STATES, STATES + LINK :],
        )
        C2v, D2s = J2[STATES:, :STATES], J2[STATES:, STATES : STATES + LINK]
        w1, w2 = slice(0, 4), slice(4, 8)
        wt, d = slice(8, 8 + LINK), slice(8 + LINK, 8 + LINK + 2)
        v1, v2, vt, e = w1, w2, wt, d
        D = np.zeros((C.shape[0], B.shape[1]))
        # Leader: x1' = A1 x1 + B1w w1 + B1d d. Follower: it receives s1 + w_tau.
        A[S, S] = A1
        A[F, F] = A2
        A[F, S] = B2s @ C1s
        B[S, w1] = B1w
        B[S, d] = B1d
        B[F, w2] = B2w
        B[F, wt] = B2s
        C[v1, S] = C1v
        C[v2, S] = D2s @ C1s
        C[v2, F] = C2v
        D[v2, wt] = D2s
        C[vt, S] = C1s
        C[e, :] = Je
        return LinearFormation(A, B, C, D, trim)

    def uncertain_system(self) -> UncertainSystem:
        """The LFT of :meth:`linearize` with ``Delta_1``, ``Delta_2`` (4 x 4) and the delay."""
        model = self.linearize()
        blocks = [
            DynamicUncertainty(
                self.bound, ROTORS, ROTORS, basis_order=self.basis_order, basis_pole=self.basis_pole
            ),
            DynamicUncertainty(
                self.bound, ROTORS, ROTORS, basis_order=self.basis_order, basis_pole=self.basis_pole
            ),
            DelayUncertainty(
                self.max_delay,
                LINK,
                cover=self.delay_cover,
                basis_order=self.delay_basis_order,
                basis_pole=self.delay_basis_pole,
                nonexpansive=self.nonexpansive,
            ),
        ]
        return UncertainSystem(model.A, model.B, model.C, model.D, blocks=blocks)


@dataclass(frozen=True, eq=False)
class Trim:
    """The equilibrium: leader and follower states (18,) and the trim rotor commands (4,) [N]."""

    leader: np.ndarray
    follower: np.ndarray
    commands: np.ndarray


@dataclass(frozen=True, eq=False)
class LinearFormation:
    """Linearized two-vehicle loop (see :meth:`Scenario.linearize`); states ``[x_1; x_2]``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    trim: Trim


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
        Upper bound [m] on ``||delta_E(T)||`` for every gust with ``||d||_2 = 1`` (N s^0.5) and
        every member of the uncertainty set (for the linearized loop); inf if not bounded.
    status : Status
    message : str
    elapsed : float
        Wall time [s], linearization included.
    result : WorstCaseGainResult
        The underlying analysis (multipliers, worst-case gust, solver counts).
    scenario : Scenario
    """

    gamma: float
    status: Status
    message: str
    elapsed: float
    result: WorstCaseGainResult = field(repr=False)
    scenario: Scenario = field(repr=False)


def paper_scenario() -> Scenario:
    """The paper's scenario: b = 0.2, tau_max = 0.5 s, T = 20 s, 2 m at 45 deg, 10 m/s, 30 m."""
    return Scenario()


def analyze(scenario: Scenario, **options) -> FormationAnalysis:
    """Guaranteed upper bound on the follower's terminal deviation for ``scenario``.

    ``options`` are passed to :func:`lfexplorer.worst_case_gain` (e.g. ``tolerance``).
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    start = time.perf_counter()
    system = scenario.uncertain_system()
    result = worst_case_gain(system, scenario.horizon, measure="terminal", **options)
    return FormationAnalysis(
        result.gamma, result.status, result.message, time.perf_counter() - start, result, scenario
    )
