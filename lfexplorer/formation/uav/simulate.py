r"""Reference simulator of the formation: scipy's solve_ivp with exact delays.

Nothing flows back along a link, so the vehicles are integrated one after the other in index
order (every follower's parent comes first): the leader over the whole horizon (with dense
output), then each follower, reading its parent's link signals at ``t - tau_k`` from the
parent's dense output — an exact delay, with the link showing the trim values before
``t = tau_k`` (the vehicles flew in formation before the mission started). Integration is split
at every discontinuity of the inputs (gust edges, delayed along the links or not).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from ..._validation import real_in_range
from ...engine import static
from .dynamics import STATES, rotor_commands, vehicle_rhs
from .formation_law import transmitted


@dataclass(frozen=True)
class Gust:
    """A step of wind force on a vehicle: ``amplitude [cos, sin](direction)`` N on
    ``[start, start + duration)`` s. Its energy is ``amplitude^2 duration`` (N^2 s)."""

    start: float
    duration: float
    direction: float
    amplitude: float

    def __post_init__(self):
        real_in_range("start", self.start, low=0.0)
        real_in_range("duration", self.duration, low=0.0, low_open=True)
        real_in_range("direction", self.direction)
        real_in_range("amplitude", self.amplitude)

    @classmethod
    def unit(cls, start: float, duration: float, direction: float) -> Gust:
        """The gust with ``||d||_2 = 1``: amplitude ``1 / sqrt(duration)``."""
        return cls(start, duration, direction, 1.0 / np.sqrt(duration))

    def scaled(self, factor: float) -> Gust:
        return Gust(self.start, self.duration, self.direction, self.amplitude * factor)

    def force(self, t):
        """Force [N] at time(s) t, shape (..., 2)."""
        t = np.asarray(t, dtype=float)
        on = (t >= self.start) & (t < self.start + self.duration)
        value = self.amplitude * np.array([np.cos(self.direction), np.sin(self.direction)])
        return np.where(on[..., None], value, 0.0)

    @property
    def edges(self) -> tuple[float, float]:
        return self.start, self.start + self.duration


@dataclass(frozen=True, eq=False)
class HeldForce:
    """A force held over steps: ``values[i]`` [N] (S, 2) on ``[start + i step, start + (i + 1)
    step)`` s, nothing outside (e.g. what the batched simulator applies to a follower in its
    own frame, :func:`lfexplorer.formation.uav.batch.undelayed_forces`)."""

    start: float
    step: float
    values: np.ndarray

    def force(self, t):
        """Force [N] at time(s) t, shape (..., 2)."""
        t = np.asarray(t, dtype=float)
        at = np.floor((t - self.start) / self.step).astype(int)
        on = (at >= 0) & (at < len(self.values))
        return np.where(on[..., None], self.values[at.clip(0, len(self.values) - 1)], 0.0)

    @property
    def edges(self) -> tuple[float, ...]:
        return tuple(self.start + self.step * np.arange(len(self.values) + 1))


@dataclass(frozen=True, eq=False)
class Simulation:
    """Result of :func:`simulate`: times (M,) [s], deviation (M, 2) [m], states (M, 18) each."""

    t: np.ndarray
    deviation: np.ndarray
    leader: np.ndarray
    follower: np.ndarray


@dataclass(frozen=True, eq=False)
class FormationSimulation:
    """Result of :func:`simulate_formation`.

    Attributes
    ----------
    t : (M,) ndarray
        Times [s].
    deviations : (N - 1, M, 2) ndarray
        ``delta_k(t)`` [m] of every follower k = 1 .. N-1 from its formation point (relative
        to the vehicle it follows, whose true state is used).
    states : (N, M, 18) ndarray
        Every vehicle's state, the leader first.
    """

    t: np.ndarray
    deviations: np.ndarray
    states: np.ndarray


def simulate(
    scenario,
    gust: Gust,
    *,
    delay: float = 0.0,
    leader_delta=None,
    follower_delta=None,
    t_eval=None,
    rtol: float = 1e-9,
    atol: float = 1e-10,
):
    """Simulate the nonlinear two-vehicle loop from trim over ``[0, scenario.horizon]``.

    Parameters
    ----------
    scenario : Scenario
        A pair (``vehicles=2``); see :func:`simulate_formation` for more vehicles.
    gust : Gust
        Wind force on the leader.
    delay : float
        Link delay tau [s], >= 0.
    leader_delta, follower_delta : Realization, optional
        Each vehicle's Delta on its rotor command deviations (None: zero).
    t_eval : (M,) array_like, optional
        Output times (default: 401 points over the horizon).
    rtol, atol : float
        solve_ivp tolerances.
    """
    if scenario.vehicles != 2:
        raise ValueError(
            f"simulate is for a pair of vehicles; the scenario has vehicles={scenario.vehicles} "
            "(use simulate_formation)"
        )
    run = simulate_formation(
        scenario,
        gust,
        delays=(delay,),
        deltas=(leader_delta, follower_delta),
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
    )
    return Simulation(run.t, run.deviations[0], run.states[0], run.states[1])


def simulate_formation(
    scenario,
    gust: Gust,
    *,
    delays=None,
    deltas=None,
    t_eval=None,
    rtol: float = 1e-9,
    atol: float = 1e-10,
) -> FormationSimulation:
    """Simulate the nonlinear formation from trim over ``[0, scenario.horizon]``.

    Parameters
    ----------
    scenario : Scenario
    gust : Gust, HeldForce or sequence of N (Gust, HeldForce or None)
        Wind force on the leader, or on each vehicle (the leader's first; None: no wind on
        it), each in its own real time from ``t = 0``.
    delays : (N - 1,) array_like, optional
        Delay tau_k [s] >= 0 of each link k = 1 .. N-1 (None: no delays).
    deltas : sequence of N (Realization or None), optional
        Each vehicle's Delta on its rotor command deviations, the leader's first (None: zero).
    t_eval : (M,) array_like, optional
        Output times (default: 401 points over the horizon).
    rtol, atol : float
        solve_ivp tolerances.
    """
    N = scenario.vehicles
    delays = (0.0,) * (N - 1) if delays is None else tuple(delays)
    deltas = (None,) * N if deltas is None else tuple(deltas)
    if len(delays) != N - 1:
        raise ValueError(f"delays must hold {N - 1} link delays; got {len(delays)}")
    if len(deltas) != N:
        raise ValueError(f"deltas must hold {N} uncertainties (or None); got {len(deltas)}")
    delays = [real_in_range(f"delays[{k}]", tau, low=0.0) for k, tau in enumerate(delays)]
    forcing = Gust | HeldForce
    gusts = (gust,) + (None,) * (N - 1) if isinstance(gust, forcing) else tuple(gust)
    if len(gusts) != N or not all(g is None or isinstance(g, forcing) for g in gusts):
        raise ValueError(
            f"gust must be a Gust (or HeldForce) or {N} of them (or None); got {gust!r}"
        )
    deltas = [delta or static(np.zeros((4, 4))) for delta in deltas]
    T = scenario.horizon
    t_eval = np.linspace(0.0, T, 401) if t_eval is None else np.asarray(t_eval, dtype=float)
    trim = scenario.trim()
    form = scenario.formation

    def closed(x, reference, delta, xi, force):
        """Vehicle and Delta derivatives; the rotor commands are computed once and feed both."""
        commands = rotor_commands(x, reference, scenario.vehicle, scenario.controller)
        v = commands - trim.commands
        w = delta.C @ xi + delta.D @ v
        xdot, _ = vehicle_rhs(
            x,
            reference,
            w,
            force,
            scenario.vehicle,
            scenario.controller,
            scenario.speed,
            commands=commands,
        )
        return np.concatenate([xdot, delta.A @ xi + delta.B @ v])

    leader_reference = scenario.leader_reference()
    no_force = np.zeros(2)

    def force(k, t):
        return no_force if gusts[k] is None else gusts[k].force(t)

    def leader_rhs(t, z):
        return closed(z[:STATES], leader_reference, deltas[0], z[STATES:], force(0, t))

    own = [() if g is None else g.edges for g in gusts]
    z0 = np.concatenate([trim.vehicles[0], np.zeros(deltas[0].states)])
    trajectories = [_piecewise(leader_rhs, z0, T, own[0], rtol, atol)]
    edges = [own[0]]
    for k in range(1, N):
        parent, tau = form.parent(k), delays[k - 1]
        source, link_trim = trajectories[parent], transmitted(trim.vehicles[parent])

        def received(t, source=source, link_trim=link_trim, tau=tau):
            return link_trim if t < tau else transmitted(source(t - tau)[:STATES])

        def follower_rhs(t, z, k=k, received=received):
            x = z[:STATES]
            reference = scenario.follower_reference(received(t), x, follower=k)
            return closed(x, reference, deltas[k], z[STATES:], force(k, t))

        z0 = np.concatenate([trim.vehicles[k], np.zeros(deltas[k].states)])
        cuts = {tau, *(e + tau for e in edges[parent]), *edges[parent], *own[k]}
        cuts = tuple(sorted(cuts))
        trajectories.append(_piecewise(follower_rhs, z0, T, cuts, rtol, atol))
        edges.append(cuts)
    states = np.array([[x(t)[:STATES] for t in t_eval] for x in trajectories])
    deviations = np.array(
        [scenario.deviation(states[form.parent(k)], states[k], follower=k) for k in range(1, N)]
    )
    return FormationSimulation(t_eval, deviations, states)


def _piecewise(rhs, z0, horizon, edges, rtol, atol):
    """Integrate over [0, horizon] split at ``edges``; returns an evaluator z(t)."""
    cuts = sorted({0.0, horizon, *(e for e in edges if 0.0 < e < horizon)})
    pieces = []
    z = np.asarray(z0, dtype=float)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        solution = solve_ivp(
            rhs, (a, b), z, method="DOP853", rtol=rtol, atol=atol, dense_output=True
        )
        if not solution.success:
            raise RuntimeError(f"integration failed on [{a:g}, {b:g}] s: {solution.message}")
        pieces.append((a, b, solution.sol))
        z = solution.y[:, -1]

    def evaluate(t):
        for a, b, sol in pieces:
            if t <= b:
                return sol(min(max(t, a), b))
        return pieces[-1][2](horizon)

    return evaluate
