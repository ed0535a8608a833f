r"""A replay: one member and one gust on the nonlinear formation, every vehicle over time.

A study keeps only each run's deviation; :func:`replay` runs one member again on the same
batched simulator (:func:`lfexplorer.formation.uav.batch.simulate_batch`, the same compiled
kernel, step and delayed reads) and keeps every vehicle's state, rotor commands and formation
point at every step, so that the deviation at T is the study's to the bit.
:meth:`lfexplorer.MonteCarloResult.replay` rebuilds any run of a study from its seed and calls
it; :func:`lfexplorer.worst_case` replays the worst member the member search finds. The figures
are drawn by the presentation layer (:mod:`lfexplorer.animation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..formation import ANGLES, STATES, filtered_forces, grid_step, simulate_batch


@dataclass(frozen=True, eq=False)
class Replay:
    """One run of the nonlinear formation from trim, every vehicle at every simulator step.

    Positions are in the plan frame (moving with the mission plan at the leader's nominal
    speed along x, so the leader's nominal position is the origin), angles in radians.

    Attributes
    ----------
    scenario : Scenario
    label : str
        What was replayed (e.g. "run 540 of the worst-case study, seed 0").
    gust_kind : str
        How the gust was made (one of :data:`lfexplorer.montecarlo.study.GUST_KINDS`).
    times : (M,) ndarray
        Step times 0 .. T [s].
    states : (N, M, 18) ndarray
        Every vehicle's state (:mod:`lfexplorer.formation.uav.dynamics`), the leader first.
    demands : (N, M, 4) ndarray
        Each vehicle's demanded rotor command deviations from trim [N] (before the saturation).
    commands : (N, M, 4) ndarray
        The rotor commands after the saturation [N]: trim plus the demands clipped to the
        limits (the rotors follow these plus the uncertainty's output).
    formation_points : (N - 1, M, 2) ndarray
        Where each follower k = 1 .. N-1 should be [m]: its formation point from the vehicle it
        follows at the same instant, plus the trim offset (``deviations = positions - points``).
    deviations : (N - 1, M, 2) ndarray
        ``delta_k(t)`` [m] of every follower.
    forces : (S, 2) or (S, N, 2) ndarray
        The wind force on the leader during each step [N] (unit energy, ``sum |F|^2 h = 1``),
        or (``wind="all"``) on each vehicle in its real time; with ``gust_model="dryden"`` the
        force the filters made of a unit-energy white input.
    delays : (N - 1,) ndarray
        tau_k [s] of each link.
    bound : float
        The guaranteed bound on ``||delta_E(T)||`` [m] the replay is shown against (nan if not
        known).
    linear : float
        The member's worst case on the linearized loop [m]: ``||delta_E(T)||`` for its own
        worst-case gust, the largest any unit gust gives it (nan if not computed, e.g. a step
        gust's run).
    margin : float
        The rotor commands' margin to their limits at trim [N].
    """

    scenario: object = field(repr=False)
    label: str
    gust_kind: str
    times: np.ndarray = field(repr=False)
    states: np.ndarray = field(repr=False)
    demands: np.ndarray = field(repr=False)
    commands: np.ndarray = field(repr=False)
    formation_points: np.ndarray = field(repr=False)
    deviations: np.ndarray = field(repr=False)
    forces: np.ndarray = field(repr=False)
    delays: np.ndarray
    bound: float = math.nan
    linear: float = math.nan
    margin: float = math.inf

    @property
    def vehicles(self) -> int:
        return int(self.states.shape[0])

    @property
    def observed(self) -> int:
        """The follower whose deviation the bound is on."""
        return self.scenario.observed_follower

    @property
    def step(self) -> float:
        """The simulator's step [s]."""
        return float(self.times[1] - self.times[0])

    @property
    def positions(self) -> np.ndarray:
        """(N, M, 2) plan-frame X, Y [m] of every vehicle."""
        return self.states[..., :2]

    @property
    def attitudes(self) -> np.ndarray:
        """(N, M, 3) roll, pitch, yaw [rad] of every vehicle."""
        return self.states[..., ANGLES]

    @property
    def deviation(self) -> np.ndarray:
        """(M, 2) ``delta_E(t)`` [m] of the observed follower."""
        return self.deviations[self.observed - 1]

    @property
    def distance(self) -> np.ndarray:
        """(M,) ``||delta_E(t)||`` [m]."""
        return np.linalg.norm(self.deviation, axis=1)

    @property
    def final(self) -> float:
        """``||delta_E(T)||`` [m] of the nonlinear vehicles."""
        return float(self.distance[-1])

    @property
    def command_peak(self) -> float:
        """The largest demanded rotor command deviation of any vehicle [N]."""
        return float(np.abs(self.demands).max())

    @property
    def saturated(self) -> bool:
        """Whether a rotor command reached its limit at the step times (a follower's commands
        are read between steps: the study's ``command_peaks`` are the steps' own)."""
        return self.command_peak >= self.margin

    def summary(self) -> str:
        """One line: the nonlinear and linearized deviations at T against the bound."""
        parts = [f"{self.label}: ||delta_E(T)|| = {self.final:.4f} m on the nonlinear vehicles"]
        if math.isfinite(self.linear):
            parts.append(f"the member's worst case on the linearized loop {self.linear:.4f} m")
        if math.isfinite(self.bound):
            parts.append(f"{self.final / self.bound:.1%} of the bound {self.bound:.4f} m")
        return ", ".join(parts)


def replay(
    scenario,
    forces: np.ndarray,
    *,
    delays,
    deltas,
    step: float | None = None,
    label: str = "replay",
    gust_kind: str = "",
    bound: float = math.nan,
    linear: float = math.nan,
) -> Replay:
    """Run one member of ``scenario``'s set with one gust and keep every vehicle's trajectory.

    Parameters
    ----------
    scenario : Scenario
    forces : (S, 2) or (S, N, 2) ndarray
        The wind force on the leader during each of the ``S = T / step`` steps [N], or (the
        scenario's ``wind="all"``) on each vehicle; with ``gust_model="dryden"`` the filters'
        white inputs (the replay keeps the forces they make).
    delays : (N - 1,) array_like
        tau_k [s].
    deltas : sequence of N DeltaSamples
        Each vehicle's uncertainty, one run each (the leader's first).
    step : float, optional
        The simulator's step [s] (default: that of the studies).
    label, gust_kind : str
        What is replayed, for the figures' titles.
    bound, linear : float
        The guaranteed bound and the member's worst case on the linearized loop [m], shown
        beside it.
    """
    step = grid_step(scenario.horizon) if step is None else step
    forces = np.asarray(forces, dtype=float)
    run = simulate_batch(
        scenario,
        forces[None],
        delays=np.asarray(delays, dtype=float).reshape(1, -1),
        deltas=deltas,
        step=step,
        history_stride=1,
        trajectories=True,
    )
    states = run.states[0][..., :STATES]
    demands = run.demands[0]
    trim = scenario.trim()
    vehicle = scenario.vehicle
    low = vehicle.min_rotor_thrust - trim.commands
    high = vehicle.max_rotor_thrust - trim.commands
    commands = trim.commands + np.clip(demands, low, high)
    deviations = run.deviations[0]
    points = states[1:, :, :2] - deviations
    return Replay(
        scenario=scenario,
        label=label,
        gust_kind=gust_kind,
        times=run.times,
        states=states,
        demands=demands,
        commands=commands,
        formation_points=points,
        deviations=deviations,
        forces=filtered_forces(scenario, forces[None], step)[0],
        delays=np.asarray(delays, dtype=float).reshape(-1),
        bound=float(bound),
        linear=float(linear),
        margin=run.margin,
    )
