r"""Reference simulator of the two-vehicle loop: scipy's solve_ivp with an exact delay.

Nothing flows from the follower back to the leader, so the leader is integrated first over the
whole horizon (with dense output), and the follower afterwards, reading the leader's link
signals at ``t - tau`` from that dense output — an exact delay, with the link showing the trim
values before ``t = tau`` (the vehicles flew in formation before the mission started).
Integration is split at every discontinuity of the inputs (gust edges, delayed or not).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from .._validation import real_in_range
from .dynamics import STATES, rotor_commands, vehicle_rhs
from .formation import transmitted


@dataclass(frozen=True)
class Gust:
    """A step of wind force on the leader: ``amplitude [cos, sin](direction)`` N on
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
class LTIUncertainty:
    """A sampled 4 x 4 LTI Delta as a realization (A, B, C, D); input v, output w."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    @property
    def states(self) -> int:
        return np.shape(self.A)[0]

    @classmethod
    def zero(cls, size: int = 4) -> LTIUncertainty:
        return cls(
            np.zeros((0, 0)), np.zeros((0, size)), np.zeros((size, 0)), np.zeros((size, size))
        )


@dataclass(frozen=True, eq=False)
class Simulation:
    """Result of :func:`simulate`: times (N,) [s], deviation (N, 2) [m], states (N, 18) each."""

    t: np.ndarray
    deviation: np.ndarray
    leader: np.ndarray
    follower: np.ndarray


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
    gust : Gust
        Wind force on the leader.
    delay : float
        Link delay tau [s], >= 0.
    leader_delta, follower_delta : LTIUncertainty, optional
        Each vehicle's Delta on its rotor command deviations (None: zero).
    t_eval : (N,) array_like, optional
        Output times (default: 401 points over the horizon).
    rtol, atol : float
        solve_ivp tolerances.
    """
    delay = real_in_range("delay", delay, low=0.0)
    T = scenario.horizon
    t_eval = np.linspace(0.0, T, 401) if t_eval is None else np.asarray(t_eval, dtype=float)
    trim = scenario.trim()
    leader_delta = leader_delta or LTIUncertainty.zero()
    follower_delta = follower_delta or LTIUncertainty.zero()
    link_trim = transmitted(trim.leader)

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

    def leader_rhs(t, z):
        return closed(z[:STATES], leader_reference, leader_delta, z[STATES:], gust.force(t))

    z0 = np.concatenate([trim.leader, np.zeros(leader_delta.states)])
    leader = _piecewise(leader_rhs, z0, T, gust.edges, rtol, atol)

    def received(t):
        return link_trim if t < delay else transmitted(leader(t - delay)[:STATES])

    def follower_rhs(t, z):
        x = z[:STATES]
        reference = scenario.follower_reference(received(t), x)
        return closed(x, reference, follower_delta, z[STATES:], no_force)

    z0 = np.concatenate([trim.follower, np.zeros(follower_delta.states)])
    edges = (delay,) + tuple(e + delay for e in gust.edges) + gust.edges
    follower = _piecewise(follower_rhs, z0, T, edges, rtol, atol)
    x1 = np.array([leader(t)[:STATES] for t in t_eval])
    x2 = np.array([follower(t)[:STATES] for t in t_eval])
    return Simulation(t_eval, scenario.deviation(x1, x2), x1, x2)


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
