r"""Batched simulator: many runs of the formation advanced together with fixed-step RK4.

State per run: ``[x_0 (18), xi_0 (3), x_1 (18), xi_1 (3), ...]`` — every vehicle and its
sampled uncertainty in one array of shape (runs, 21 N); one call of the right-hand side
advances all.

**The delays.** Nothing flows back along a link, every follower's dynamics are time invariant,
and each follower sits exactly at its trim until its delayed link shows a change (a link
carries the trim values before ``t = tau_k``, and the leader is at trim at ``t = 0``). So the
follower of a pair with delay tau is the *undelayed* follower shifted in time,
``x_1(t) = x_1^0(t - tau)``, and by induction along the links follower k of a formation is its
undelayed trajectory shifted by its *cumulative* delay ``c_k = c_parent + tau_k`` (star:
``c_k = tau_k``; chain: ``tau_1 + ... + tau_k``), the undelayed trajectories being those of all
vehicles integrated together, each driven by its parent at the same time. The deviation of
follower k is ``delta_k(t) = p_k^0(t - c_k) - F_k(x_parent^0(t - c_parent))``. The simulator
integrates the undelayed formation and reads positions and headings at ``t - c`` by cubic
Hermite interpolation between steps (from the states and derivatives RK4 computes anyway).
This is the exact delay of the reference simulator, with no delay buffer and no interpolation
inside the integration; it holds because each run's followers start at rest at their trim.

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
from .formation import formation_point, formation_reference, transmitted

#: Largest RK4 step [s] (see the module docstring).
MAX_STEP = 0.0125
#: Columns of one vehicle and its uncertainty in the batch state.
WIDTH = STATES + MAX_ORDER
#: States read at delayed times: plan-frame position and heading (what F_k needs).
_READ = [0, 1, 8]


@dataclass(frozen=True, eq=False)
class BatchRun:
    """Output of :func:`simulate_batch`.

    Attributes
    ----------
    times : (M,) ndarray
        History times [s] (multiples of the step).
    deviations : (runs, N - 1, M, 2) ndarray
        ``delta_k(t)`` [m] of every follower k = 1 .. N-1 relative to the nominal run (trim),
        at ``times``.
    observed : int
        The scenario's observed follower.
    """

    times: np.ndarray
    deviations: np.ndarray
    observed: int = 1

    @property
    def deviation(self) -> np.ndarray:
        """``delta_E(t)`` (runs, M, 2) [m] of the observed follower."""
        return self.deviations[:, self.observed - 1]

    @property
    def final(self) -> np.ndarray:
        """``delta_E(T)`` (runs, 2) [m] of the observed follower."""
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


def _columns(vehicle: int) -> tuple[slice, slice]:
    """Columns of vehicle i's states and of its uncertainty's states in the batch state."""
    base = WIDTH * vehicle
    return slice(base, base + STATES), slice(base + STATES, base + WIDTH)


def simulate_batch(
    scenario,
    forces: np.ndarray,
    *,
    delays: np.ndarray,
    deltas,
    step: float | None = None,
    history_stride: int = 10,
) -> BatchRun:
    """Simulate ``runs`` members of the nonlinear formation from trim over the horizon.

    Parameters
    ----------
    scenario : Scenario
    forces : (runs, S, 2) ndarray
        Wind force on the leader [N] during each of the ``S = horizon / step`` steps.
    delays : (runs, N - 1) ndarray
        Delay tau_k [s] of each link k = 1 .. N-1 (a pair also takes (runs,)).
    deltas : sequence of N DeltaSamples
        Each vehicle's uncertainty on its rotor command deviations, one per run; the leader's
        first.
    step : float, optional
        RK4 step [s]; the horizon must be a whole number of steps (default:
        :func:`grid_step` of the horizon).
    history_stride : int
        Record the deviations every this many steps (and at the end).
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
    N = scenario.vehicles
    delays = np.asarray(delays, dtype=float)
    if N == 2 and delays.shape == (runs,):
        delays = delays[:, None]
    if delays.shape != (runs, N - 1):
        raise ValueError(f"delays must have shape ({runs}, {N - 1}); got {delays.shape}")
    deltas = tuple(deltas)
    if len(deltas) != N or any(d.runs != runs for d in deltas):
        raise ValueError(
            f"deltas must be {N} DeltaSamples of {runs} runs each; got {[d.runs for d in deltas]}"
        )
    trim = scenario.trim()
    form = scenario.formation
    vehicle, gains, v_plan = scenario.vehicle, scenario.controller, scenario.speed
    leader_reference = np.broadcast_to(scenario.leader_reference(), (runs, 4))
    systems = [_system_matrix(delta) for delta in deltas]
    columns = [_columns(i) for i in range(N)]
    geometry = [None] + [form.geometry(k) for k in range(1, N)]

    def rhs(z, force):
        out = np.empty_like(z)
        for i, (X, XI) in enumerate(columns):
            x = z[:, X]
            if i == 0:
                reference, push = leader_reference, force
            else:
                sent = transmitted(z[:, columns[form.parent(i)][0]])
                separation, bearing = geometry[i]
                reference = formation_reference(
                    sent,
                    x,
                    separation=separation,
                    bearing=bearing,
                    k_v=scenario.k_v,
                    k_omega=scenario.k_omega,
                )
                push = no_force
            commands = rotor_commands(x, reference, vehicle, gains)
            out[:, XI], w = _uncertainty(systems[i], z[:, XI], commands - trim.commands)
            out[:, X], _ = vehicle_rhs(
                x, reference, w, push, vehicle, gains, v_plan, commands=commands
            )
        return out

    no_force = np.zeros((runs, 2))
    z = np.zeros((runs, WIDTH * N), order="F")  # columns contiguous: x[:, i] is fast
    for i, (X, _) in enumerate(columns):
        z[:, X] = trim.vehicles[i]
    recorded = list(range(0, steps + 1, history_stride))
    if recorded[-1] != steps:
        recorded.append(steps)
    times = np.array(recorded) * step
    lags = form.cumulative_delays(delays)
    readers = [None] + [
        _DelayedPosition(times, lags[:, i], step, trim.vehicles[i][_READ], runs, steps)
        for i in range(1, N)
    ]
    leader_read = np.empty((runs, len(recorded), len(_READ)))
    slot = 0
    f = rhs(z, forces[:, 0])
    for k in range(steps + 1):
        if k == recorded[slot]:
            leader_read[:, slot] = z[:, _READ]
            slot += 1
        if k == steps:
            break
        force = forces[:, k]
        previous = [(z[:, X][:, _READ], f[:, X][:, _READ]) for X, _ in columns[1:]]
        k2 = rhs(z + 0.5 * step * f, force)
        k3 = rhs(z + 0.5 * step * k2, force)
        k4 = rhs(z + step * k3, force)
        z = z + step / 6.0 * (f + 2.0 * k2 + 2.0 * k3 + k4)
        f = rhs(z, forces[:, k + 1] if k + 1 < steps else force)
        for reader, (X, _), (x0, f0) in zip(readers[1:], columns[1:], previous, strict=True):
            reader.interval(k, x0, f0, z[:, X][:, _READ], f[:, X][:, _READ])
    read = [leader_read] + [reader.values for reader in readers[1:]]
    deviations = np.empty((runs, N - 1, len(recorded), 2))
    for k in range(1, N):
        separation, bearing = form.geometry(k)
        point = formation_point(read[form.parent(k)], separation, bearing)
        nominal = scenario.deviation(trim.vehicles[form.parent(k)], trim.vehicles[k], follower=k)
        deviations[:, k - 1] = read[k][..., :2] - point - nominal
    return BatchRun(times, deviations, scenario.observed_follower)


class _DelayedPosition:
    """A vehicle's undelayed position and heading read at ``times - delay`` for every run,
    by cubic Hermite interpolation on the step in which each of those instants falls."""

    def __init__(self, times, delays, step, rest, runs, steps):
        self.step = step
        target = times[None, :] - delays[:, None]  # (runs, M)
        self.values = np.empty(target.shape + (len(rest),))
        self.values[target <= 0.0] = rest  # the vehicle is still at trim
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
