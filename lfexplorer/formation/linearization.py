"""The scenario's linear model: the trim, every vehicle linearized on its own and
interconnected (:func:`linearize`), and the LFT with the uncertainty blocks
(:func:`uncertain_system`) that the IQC analysis bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..engine import DelayUncertainty, DynamicUncertainty, UncertainSystem
from .uav.dynamics import STATE_NAMES, STATES
from .uav.formation_law import (
    LINK_NAMES,
    transmitted,
)
from .uav.topology import (
    GUST_CHANNELS,
    LINK,
    ROTORS,
    Channels,
    VehicleJacobians,
    interconnect,
)
from .uav.turbulence import FILTER_STATES, scenario_filter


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


def linearize(scenario) -> LinearFormation:
    """Each vehicle of ``scenario`` (a :class:`~lfexplorer.Scenario`) linearized on its own at
    the trim, then interconnected.

    Returns the matrices of ``G`` with inputs ``[w_0 (4), ..., w_{N-1} (4), w_tau_1 (5),
    ..., w_tau_{N-1} (5), d (2)]`` and outputs ``[v_0, ..., v_{N-1}, v_tau_1, ...,
    v_tau_{N-1}, e]`` (two vehicles: ``[w_1, w_2, w_tau, d]``, ``[v_1, v_2, v_tau, e]``);
    ``v_i`` are rotor command deviations [N], ``v_tau_k`` the link signals sent to follower
    k, ``w_tau_k`` the delay deviation added to what it receives, ``e = delta_E`` [m] of
    the observed follower. States ``[x_0; ...; x_{N-1}]``.
    """
    trim = scenario.trim()
    form = scenario.formation
    zeros4, zeros2 = np.zeros(ROTORS), np.zeros(GUST_CHANNELS)
    W = slice(STATES, STATES + ROTORS)

    def leader(z):
        xdot, cmd = scenario.leader_rhs(z[:STATES], z[STATES : STATES + 4], z[STATES + 4 :])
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
    for k in range(1, scenario.vehicles):

        def follower(z, k=k):
            rotors = slice(STATES + LINK, STATES + LINK + ROTORS)
            xdot, cmd = scenario.follower_rhs(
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
    observed = scenario.observed_follower
    parent = form.parent(observed)
    Je = _jacobian(
        lambda z: scenario.deviation(z[:STATES], z[STATES:], follower=observed),
        np.concatenate([trim.vehicles[parent], trim.vehicles[observed]]),
    )
    shaping = scenario_filter(scenario) if scenario.gust_model == "dryden" else None
    A, B, C, D = interconnect(
        form, jacobians, (observed, Je), gusts=scenario.gusts, gust_filter=shaping
    )
    filters = 0 if shaping is None else FILTER_STATES
    return LinearFormation(A, B, C, D, trim, Channels(scenario.vehicles, scenario.gusts, filters))


def uncertain_system(scenario) -> UncertainSystem:
    """The LFT of :func:`linearize` for ``scenario``: ``Delta_0 ... Delta_{N-1}`` (4 x 4) then
    the delays of links 1 .. N-1 (5 channels each)."""
    model = scenario.linearize()
    dynamic = [
        DynamicUncertainty(
            scenario.bound,
            ROTORS,
            ROTORS,
            basis_order=scenario.basis_order,
            basis_pole=scenario.basis_pole,
        )
        for _ in range(scenario.vehicles)
    ]
    delays = [
        DelayUncertainty(
            scenario.max_delay,
            LINK,
            cover=scenario.delay_cover,
            basis_order=scenario.delay_basis_order,
            basis_pole=scenario.delay_basis_pole,
            nonexpansive=scenario.nonexpansive,
        )
        for _ in range(scenario.vehicles - 1)
    ]
    return UncertainSystem(model.A, model.B, model.C, model.D, blocks=dynamic + delays)
