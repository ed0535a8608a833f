r"""Batched simulator: many runs of the formation, each advanced with fixed-step RK4.

State per run: ``(N, 21)``, every vehicle's 18 states and its sampled uncertainty's three.
The time loop and the right-hand side are compiled (:mod:`lfexplorer.formation.uav.kernel`): a run
costs about a millisecond on the paper's pair, whatever the batch. This module checks the
inputs, builds the model's arrays once per scenario and turns the delayed reads into the
followers' deviations.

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

**The step.** At most ``MAX_STEP = 0.025`` s (``horizon / ceil(horizon / MAX_STEP)``): the
fastest modes of the linearized loop closed with sampled members (motor lag 1/0.03 s with the
uncertainty's feedthrough, uncertainty poles up to 50 rad/s) have ``|lambda| <= 51.3`` rad/s
over 1000 members of the paper's set, so ``|h lambda| <= 1.3``, inside RK4's stability
interval (2.78 on the real axis). Measured against the reference solve_ivp simulator (rtol and
atol 1e-13, seed 1, delays from 0 to tau_max), as the largest error over the run relative to
the deviation's peak:

=====================  ==========  ==========  ==========
gust                   h = 0.0125  h = 0.025   h = 0.05
=====================  ==========  ==========  ==========
step (8 runs)          1.0e-7      1.7e-6      3.0e-5
member worst (4 runs)  5.2e-9      6.9e-8      1.2e-6
=====================  ==========  ==========  ==========

(fourth order: x16 per doubling of the step). Step gusts, which start and stop within 0.2 s,
are the hardest; the worst-case gusts of the default study are held over 0.05 s (whole steps
on both grids, so the same signal) and their runs are accurate to 1e-7. The tests check 5e-6
with step gusts. Halving the step doubles the cost; the lower bounds move by the integration
error only (see :mod:`lfexplorer.montecarlo.study`). Disturbances
are constant within each step (gust edges on the step grid, worst-case signals as a
zero-order hold), so RK4 keeps its fourth order.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .dynamics import READ, STATES, WIDTH
from .formation_law import formation_point
from .turbulence import filtered_forces

#: Largest RK4 step [s] (see the module docstring).
MAX_STEP = 0.025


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
    command_peaks : (runs, N) ndarray or None
        Each vehicle's largest rotor command deviation from trim the cascade demanded over
        the run, ``max_t max_j |v_j(t)|`` [N] at the step times, before the saturation (a
        peak above the vehicle's margin to its rotor limits means the run saturated).
    margin : float
        The rotor commands' margin to saturation at trim [N]: ``min(max_rotor_thrust - trim,
        trim - min_rotor_thrust)``.
    states : (runs, N, M, WIDTH) ndarray or None
        With ``trajectories=True``: every vehicle's state (the 18 of
        :mod:`~lfexplorer.formation.uav.dynamics`, then its uncertainty's) at ``times`` in real
        time (each follower's undelayed trajectory read ``c_k`` earlier, trim before it starts).
    demands : (runs, N, M, 4) ndarray or None
        With ``trajectories=True``: the rotor command deviations from trim the cascade demanded
        [N] at ``times`` (before the saturation), in real time like ``states``.
    """

    times: np.ndarray
    deviations: np.ndarray
    observed: int = 1
    command_peaks: np.ndarray | None = None
    margin: float = math.inf
    states: np.ndarray | None = None
    demands: np.ndarray | None = None

    @property
    def saturated(self) -> np.ndarray:
        """(runs,) bool: a rotor command of some vehicle reached its limit during the run."""
        if self.command_peaks is None:
            return np.zeros(self.deviations.shape[0], dtype=bool)
        return saturated(self.command_peaks, self.margin)

    @property
    def deviation(self) -> np.ndarray:
        """``delta_E(t)`` (runs, M, 2) [m] of the observed follower."""
        return self.deviations[:, self.observed - 1]

    @property
    def final(self) -> np.ndarray:
        """``delta_E(T)`` (runs, 2) [m] of the observed follower."""
        return self.deviation[:, -1]


def saturated(command_peaks: np.ndarray, margin: float) -> np.ndarray:
    """(runs,) bool from each run's and vehicle's demanded command peaks (runs, N) [N]: some
    rotor command reached the ``margin`` [N] to its limits."""
    return (command_peaks >= margin).any(axis=1)


#: Largest ``step x pole`` of the members' uncertainties [1]: the sampled members' fastest
#: pole, 50 rad/s, at MAX_STEP (see the module docstring).
STABLE_STEP_POLE = 1.3


def stable_step(horizon: float, deltas, *, max_step: float = MAX_STEP) -> float:
    """:func:`grid_step` of the horizon, smaller where a member's uncertainty has a pole above
    ``STABLE_STEP_POLE / max_step`` (52 rad/s: a fitted member of the search may have one) so
    that RK4 stays within its stability interval for every run of the batch.

    Parameters
    ----------
    horizon : float
        T [s].
    deltas : sequence of DeltaSamples
    max_step : float
        The step the batch would take otherwise [s].
    """
    poles = [d.poles[np.isfinite(d.poles)] for d in deltas]
    fastest = max((float(p.max()) for p in poles if p.size), default=0.0)
    if fastest * max_step > STABLE_STEP_POLE:
        max_step = STABLE_STEP_POLE / fastest
    return grid_step(horizon, max_step=max_step)


def grid_step(horizon: float, *, max_step: float = MAX_STEP) -> float:
    """The largest step <= ``max_step`` that divides ``horizon`` into whole steps [s]."""
    if not (isinstance(max_step, int | float) and math.isfinite(max_step) and max_step > 0):
        raise ValueError(f"max_step must be a positive number of seconds; got {max_step!r}")
    return horizon / math.ceil(horizon / max_step - 1e-9)


def simulate_batch(
    scenario,
    forces: np.ndarray,
    *,
    delays: np.ndarray,
    deltas,
    step: float | None = None,
    history_stride: int = 10,
    trajectories: bool = False,
) -> BatchRun:
    """Simulate ``runs`` members of the nonlinear formation from trim over the horizon.

    Parameters
    ----------
    scenario : Scenario
    forces : (runs, S, 2) or (runs, S, N, 2) ndarray
        Wind force on the leader [N] during each of the ``S = horizon / step`` steps, or (the
        scenario's ``wind="all"``) on every vehicle, in real time; a follower's is applied
        on the steps of its own frame (:func:`undelayed_forces`). With
        ``gust_model="dryden"`` these are the gust inputs, the white inputs of the Dryden
        filters, which make the forces
        (:func:`~lfexplorer.formation.uav.turbulence.filtered_forces`).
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
    trajectories : bool
        Also return every vehicle's full state and demanded commands at the history times
        (``states``, ``demands``: a replay; a study needs only the deviations). The
        deviations are the same to the bit either way.
    """
    step, steps, delays, deltas = _checked_inputs(scenario, forces, delays, deltas, step)
    runs = forces.shape[0]
    N = scenario.vehicles
    # Imported on first use: numba takes 0.2 s to import, which lfexplorer alone does not need.
    from .kernel import integrate, model_arrays  # noqa: PLC0415

    trim = scenario.trim()
    form = scenario.formation

    recorded = list(range(0, steps + 1, history_stride))
    if recorded[-1] != steps:
        recorded.append(steps)
    times = np.array(recorded) * step
    start = np.zeros((N, WIDTH))
    start[:, :STATES] = trim.vehicles
    values = np.empty((runs, N, len(recorded), len(READ)))
    peaks = np.empty((runs, N))
    kept = runs if trajectories else 0
    lags = form.cumulative_delays(delays)  # (runs, N)
    forces = filtered_forces(scenario, forces, step)
    if scenario.gusts == 1:
        pushes = (forces / scenario.vehicle.mass)[:, :, None, :]
    else:
        pushes = undelayed_forces(forces, lags, step) / scenario.vehicle.mass
    prelude = pushes.shape[1] - steps
    states = np.empty((kept, prelude + steps + 1, N, WIDTH))
    slopes = np.empty_like(states)
    demands = np.empty((kept, prelude + steps + 1, N, 4))
    integrate(
        start,
        np.ascontiguousarray(pushes),
        step,
        _systems(deltas),
        model_arrays(scenario),
        np.ascontiguousarray(lags),
        np.array(recorded),
        np.ascontiguousarray(trim.vehicles[:, READ]),
        values,
        peaks,
        states,
        slopes,
        demands,
    )
    deviations = _follower_deviations(scenario, trim, values)
    run = BatchRun(
        times, deviations, scenario.observed_follower, peaks, saturation_margin(scenario)
    )
    if not trajectories:
        return run
    rest = start.copy()
    # (runs, N, M) undelayed times [s] from the first recorded step (P steps before t = 0)
    moments = times[None, :] - lags[:, :, None] + prelude * step
    return dataclasses.replace(
        run,
        states=_hermite(states, slopes, moments, step, rest),
        demands=_linear(demands, moments, step),
    )


def _checked_inputs(scenario, forces, delays, deltas, step):
    """:func:`simulate_batch`'s inputs checked against each other: ``(step, steps, delays,
    deltas)``, the RK4 step [s] (:func:`grid_step` of the horizon if None) and the number of
    steps over the horizon, the delays as a float (runs, N - 1) array and the deltas as a
    tuple. Raises ValueError naming the input whose shape does not fit."""
    horizon = scenario.horizon
    step = grid_step(horizon) if step is None else step
    steps = round(horizon / step)
    if steps < 1 or abs(steps * step - horizon) > 1e-9 * horizon:
        raise ValueError(
            f"step must divide the horizon {horizon:g} s into whole steps; got {step:g} s"
        )
    runs = forces.shape[0]
    N = scenario.vehicles
    shape = (runs, steps, 2) if scenario.gusts == 1 else (runs, steps, N, 2)
    if forces.shape != shape:
        raise ValueError(
            f"forces must have shape {shape} (wind={scenario.wind!r}); got {forces.shape}"
        )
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
    return step, steps, delays, deltas


def _follower_deviations(scenario, trim, values) -> np.ndarray:
    """``delta_k(t)`` (runs, N - 1, M, 2) [m] of every follower from the kernel's delayed reads
    ``values`` (runs, N, M, 3) of X, Y and heading: its position less its formation point
    behind its parent, less the same at trim."""
    N, form = scenario.vehicles, scenario.formation
    runs, _, points, _ = values.shape
    read = values.transpose(1, 0, 2, 3)  # (N, runs, M, 3)
    deviations = np.empty((runs, N - 1, points, 2))
    for k in range(1, N):
        separation, bearing = form.geometry(k)
        point = formation_point(read[form.parent(k)], separation, bearing)
        nominal = scenario.deviation(trim.vehicles[form.parent(k)], trim.vehicles[k], follower=k)
        deviations[:, k - 1] = read[k][..., :2] - point - nominal
    return deviations


def undelayed_forces(forces: np.ndarray, lags: np.ndarray, step: float) -> np.ndarray:
    """Each vehicle's gust on the steps of the undelayed frame: (runs, P + S, N, 2) [N].

    Vehicle k runs ``c_k`` (its cumulative delay, ``lags`` (runs, N) [s]) behind the undelayed
    frame, so the frame's step ``[i h, (i + 1) h)`` is ``[c_k + i h, c_k + (i + 1) h)`` of its
    real time; it gets the average of its real-time gust ``forces`` (runs, S, N, 2) [N] (held
    over the steps ``[j h, (j + 1) h)``) over that interval when the interval lies in
    ``[0, T]``, and nothing otherwise. Exact where ``c_k`` is a whole number of steps; else a
    moving average over one step, which never adds energy (``sum |F|^2 h`` only falls). The
    frame starts ``P = ceil(max c_k / h)`` steps before ``t = 0``.
    """
    runs, steps, vehicles, _ = forces.shape
    shift = lags / step  # (runs, N) in steps
    prelude = int(math.ceil(float(shift.max(initial=0.0)) - 1e-9))
    out = np.zeros((runs, prelude + steps, vehicles, 2))
    whole = np.floor(shift + 1e-9).astype(int)
    theta = np.clip(shift - whole, 0.0, None)
    theta[theta < 1e-9] = 0.0
    index = np.arange(-prelude, steps)  # the undelayed steps i
    for k in range(vehicles):
        first = index[None, :] + whole[:, k : k + 1]  # real-time step j holding the start
        partial = theta[:, k : k + 1] > 0.0
        inside = (first >= 0) & (first + partial < steps)
        low = np.take_along_axis(forces[:, :, k], first.clip(0, steps - 1)[..., None], axis=1)
        high = np.take_along_axis(
            forces[:, :, k], (first + 1).clip(0, steps - 1)[..., None], axis=1
        )
        weight = theta[:, k : k + 1, None]
        mixed = np.where(partial[..., None], (1.0 - weight) * low + weight * high, low)
        out[:, :, k] = np.where(inside[..., None], mixed, 0.0)
    return out


def _hermite(states, slopes, moments, step, rest) -> np.ndarray:
    """(runs, N, M, WIDTH): the recorded step states (runs, S + 1, N, WIDTH) at ``moments``
    (runs, N, M) [s] by cubic Hermite interpolation on each step (the kernel's rule for the
    reads), ``rest`` (N, WIDTH) up to 0."""
    at, theta = _steps_at(moments, step, states.shape[1] - 1)
    t2, t3 = theta * theta, theta * theta * theta
    value = (
        (2 * t3 - 3 * t2 + 1) * states[at]
        + (t3 - 2 * t2 + theta) * step * slopes[at]
        + (-2 * t3 + 3 * t2) * states[_next(at)]
        + (t3 - t2) * step * slopes[_next(at)]
    )
    return np.where((moments <= 0.0)[..., None], rest[None, :, None, :], value)


def _linear(demands, moments, step) -> np.ndarray:
    """(runs, N, M, 4): the recorded demands (runs, S + 1, N, 4) at ``moments`` (runs, N, M)
    [s] by linear interpolation, 0 (trim) before 0."""
    at, theta = _steps_at(moments, step, demands.shape[1] - 1)
    value = (1 - theta) * demands[at] + theta * demands[_next(at)]
    return np.where((moments < 0.0)[..., None], 0.0, value)


def _steps_at(moments, step, steps):
    """``(index, theta)``: the recorded step holding each moment (runs, N, M) [s], as an index
    tuple ``(run, step, vehicle)`` into (runs, S + 1, N, ...) arrays, and the moment's fraction
    of that step (runs, N, M, 1) (clipped to the horizon)."""
    position = np.clip(moments / step, 0.0, steps)
    interval = np.clip(np.floor(position).astype(int), 0, steps - 1)
    runs, vehicles = np.indices(moments.shape[:2])
    index = (runs[..., None], interval, vehicles[..., None])
    return index, (position - interval)[..., None]


def _next(index):
    """The index tuple of :func:`_steps_at` one step later."""
    runs, interval, vehicles = index
    return runs, interval + 1, vehicles


def saturation_margin(scenario) -> float:
    """How far a rotor command may move from trim before it saturates [N]:
    ``min(max_rotor_thrust - trim, trim - min_rotor_thrust)`` (the same for every vehicle)."""
    trim = float(scenario.trim().commands[0])
    vehicle = scenario.vehicle
    return min(vehicle.max_rotor_thrust - trim, trim - vehicle.min_rotor_thrust)


def _systems(deltas) -> np.ndarray:
    """Every run's and vehicle's ``[[A, B], [C, D]]``: (runs, N, 7, 7)."""
    blocks = [np.block([[d.A, d.B], [d.C, d.D]]) for d in deltas]  # N of (runs, 7, 7)
    return np.ascontiguousarray(np.stack(blocks, axis=1))
