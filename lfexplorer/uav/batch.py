r"""Batched simulator: many runs of the two-vehicle loop advanced together with fixed-step RK4.

State per run: ``[x_1 (18), xi_1 (3), x_2 (18), xi_2 (3)]`` — both vehicles and both sampled
uncertainties in one array of shape (runs, 42); one call of the right-hand side advances all.

**The delay.** Nothing flows from the follower back to the leader, the follower's dynamics are
time invariant, and the follower sits exactly at its trim until the delayed link shows a
change (the link carries the trim values before ``t = tau``, and the leader is at trim at
``t = 0``). So the follower of a run with delay tau is the *undelayed* follower shifted in time,
``x_2(t) = x_2^0(t - tau)``, and the performance output is
``delta_E(t) = p_2^0(t - tau) - F(x_1(t))``. The simulator integrates leader and undelayed
follower together and reads ``p_2^0`` at ``t - tau`` by cubic Hermite interpolation between
steps (from the states and derivatives RK4 computes anyway). This is the exact delay of the
reference simulator, with no delay buffer and no interpolation inside the integration;
it holds because each run's follower starts at rest at its trim.

**The step.** At most ``MAX_STEP = 0.0125`` s (``horizon / ceil(horizon / MAX_STEP)``): the
fastest modes (motor lag 1/0.03 s, sampled uncertainty poles up to 50 rad/s) give
``|h lambda| <= 0.63``, well inside RK4's stability region (2.8). Measured against the reference
solve_ivp simulator (rtol 1e-13): at most 1e-7 of the deviation's peak on sampled runs at
0.0125 s (3e-8 at 0.01 s, 5e-7 at 0.02 s); tests check 1e-6. Disturbances are constant within
each step (gust edges on the step grid, worst-case signals as a zero-order hold), so RK4 keeps
its fourth order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..sampling import MAX_ORDER, DeltaSamples
from .dynamics import STATES, rotor_commands, vehicle_rhs
from .formation import formation_point, transmitted

#: Largest RK4 step [s] (see the module docstring).
MAX_STEP = 0.0125

_L = slice(0, STATES)
_XI_L = slice(STATES, STATES + MAX_ORDER)
_F = slice(STATES + MAX_ORDER, 2 * STATES + MAX_ORDER)
_XI_F = slice(2 * STATES + MAX_ORDER, 2 * STATES + 2 * MAX_ORDER)
WIDTH = 2 * STATES + 2 * MAX_ORDER


@dataclass(frozen=True, eq=False)
class BatchRun:
    """Output of :func:`simulate_batch`.

    Attributes
    ----------
    times : (M,) ndarray
        History times [s] (multiples of the step).
    deviation : (runs, M, 2) ndarray
        ``delta_E(t)`` [m] relative to the nominal run (trim), at ``times``.
    """

    times: np.ndarray
    deviation: np.ndarray

    @property
    def final(self) -> np.ndarray:
        """``delta_E(T)`` (runs, 2) [m]."""
        return self.deviation[:, -1]


def grid_step(horizon: float, max_step: float = MAX_STEP) -> float:
    """The largest step <= ``max_step`` that divides ``horizon`` into whole steps [s]."""
    if not (isinstance(max_step, int | float) and math.isfinite(max_step) and max_step > 0):
        raise ValueError(f"max_step must be a positive number of seconds; got {max_step!r}")
    return horizon / math.ceil(horizon / max_step - 1e-9)


def _system_matrix(delta: DeltaSamples) -> np.ndarray:
    """``[[A, B], [C, D]]`` per run, (runs, 7, 7): ``[xi'; w] = S [xi; v]``."""
    top = np.concatenate([delta.A, delta.B], axis=2)
    bottom = np.concatenate([delta.C, delta.D], axis=2)
    return np.ascontiguousarray(np.concatenate([top, bottom], axis=1))


def _uncertainty(system: np.ndarray, xi: np.ndarray, v: np.ndarray):
    """``(xi', w)`` of the per-run uncertainties with states xi (runs, 3) and input v (runs, 4)."""
    out = np.einsum("rmn,rn->rm", system, np.concatenate([xi, v], axis=1))
    return out[:, :MAX_ORDER], out[:, MAX_ORDER:]


def simulate_batch(
    scenario,
    forces: np.ndarray,
    *,
    delays: np.ndarray,
    leader: DeltaSamples,
    follower: DeltaSamples,
    step: float | None = None,
    history_stride: int = 10,
) -> BatchRun:
    """Simulate ``runs`` members of the nonlinear loop from trim over the scenario's horizon.

    Parameters
    ----------
    scenario : Scenario
    forces : (runs, N, 2) ndarray
        Wind force on the leader [N] during each of the ``N = horizon / step`` steps.
    delays : (runs,) ndarray
        Link delays tau [s] in [0, horizon].
    leader, follower : DeltaSamples
        Each vehicle's uncertainty on its rotor command deviations, one per run.
    step : float, optional
        RK4 step [s]; the horizon must be a whole number of steps (default:
        :func:`grid_step` of the horizon).
    history_stride : int
        Record ``delta_E`` every this many steps (and at the end).
    """
    horizon = scenario.horizon
    step = grid_step(horizon) if step is None else step
    steps = round(horizon / step)
    if steps < 1 or abs(steps * step - horizon) > 1e-9 * horizon:
        raise ValueError(
            f"step must divide the horizon {horizon:g} s into whole steps; got {step:g} s"
        )
    runs = forces.shape[0]
    if forces.shape != (runs, steps, 2):
        raise ValueError(f"forces must have shape ({runs}, {steps}, 2); got {forces.shape}")
    delays = np.asarray(delays, dtype=float)
    trim = scenario.trim()
    vehicle, gains, v_plan = scenario.vehicle, scenario.controller, scenario.speed
    leader_reference = np.broadcast_to(scenario.leader_reference(), (runs, 4))

    leader_system, follower_system = _system_matrix(leader), _system_matrix(follower)

    def rhs(z, force):
        x1, xi1, x2, xi2 = z[:, _L], z[:, _XI_L], z[:, _F], z[:, _XI_F]
        out = np.empty_like(z)
        commands = rotor_commands(x1, leader_reference, vehicle, gains)
        out[:, _XI_L], w = _uncertainty(leader_system, xi1, commands - trim.commands)
        out[:, _L], _ = vehicle_rhs(
            x1, leader_reference, w, force, vehicle, gains, v_plan, commands=commands
        )
        reference = scenario.follower_reference(transmitted(x1), x2)
        commands = rotor_commands(x2, reference, vehicle, gains)
        out[:, _XI_F], w = _uncertainty(follower_system, xi2, commands - trim.commands)
        out[:, _F], _ = vehicle_rhs(
            x2, reference, w, no_force, vehicle, gains, v_plan, commands=commands
        )
        return out

    no_force = np.zeros((runs, 2))
    z = np.zeros((runs, WIDTH), order="F")  # columns contiguous: x[:, i] is fast
    z[:, _L] = trim.leader
    z[:, _F] = trim.follower
    recorded = list(range(0, steps + 1, history_stride))
    if recorded[-1] != steps:
        recorded.append(steps)
    times = np.array(recorded) * step
    reader = _DelayedPosition(times, delays, step, trim.follower[:2], runs, steps)
    leader_link = np.empty((runs, len(recorded), 5))
    slot = 0
    f = rhs(z, forces[:, 0])
    for k in range(steps + 1):
        if k == recorded[slot]:
            leader_link[:, slot] = transmitted(z[:, _L])
            slot += 1
        if k == steps:
            break
        force = forces[:, k]
        previous, previous_rate = z[:, _F][:, :2].copy(), f[:, _F][:, :2].copy()
        k2 = rhs(z + 0.5 * step * f, force)
        k3 = rhs(z + 0.5 * step * k2, force)
        k4 = rhs(z + step * k3, force)
        z = z + step / 6.0 * (f + 2.0 * k2 + 2.0 * k3 + k4)
        f = rhs(z, forces[:, k + 1] if k + 1 < steps else force)
        reader.interval(k, previous, previous_rate, z[:, _F][:, :2], f[:, _F][:, :2])
    point = formation_point(leader_link, scenario.separation, scenario.bearing)
    nominal = scenario.deviation(trim.leader, trim.follower)
    return BatchRun(times, reader.values - point - nominal)


class _DelayedPosition:
    """The undelayed follower's position read at ``times - delay`` for every run, by cubic
    Hermite interpolation on the step in which each of those instants falls."""

    def __init__(self, times, delays, step, rest, runs, steps):
        self.step = step
        target = times[None, :] - delays[:, None]  # (runs, M)
        self.values = np.empty(target.shape + (2,))
        self.values[target <= 0.0] = rest  # the follower is still at trim
        run, slot = np.nonzero(target > 0.0)
        moment = target[run, slot]
        interval = np.minimum(np.floor(moment / step).astype(int), steps - 1)
        order = np.argsort(interval, kind="stable")
        self.run, self.slot = run[order], slot[order]
        self.fraction = (moment / step - interval)[order][:, None]
        self.bounds = np.searchsorted(interval[order], np.arange(steps + 1))

    def interval(self, k, x0, f0, x1, f1):
        """Fill every target inside step k, ``[k h, (k + 1) h]``, from its end values."""
        chosen = slice(self.bounds[k], self.bounds[k + 1])
        run = self.run[chosen]
        if run.size == 0:
            return
        theta, h = self.fraction[chosen], self.step
        t2, t3 = theta**2, theta**3
        self.values[run, self.slot[chosen]] = (
            (2 * t3 - 3 * t2 + 1) * x0[run]
            + (t3 - 2 * t2 + theta) * h * f0[run]
            + (-2 * t3 + 3 * t2) * x1[run]
            + (t3 - t2) * h * f1[run]
        )
