"""What a Monte-Carlo study returns: :class:`MonteCarloResult` (the runs, the largest deviation
found, how the study ended), :class:`RunSamples` (the members and gusts of its runs) and
:class:`BoundCheck` (the largest deviation against a guaranteed bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from .._validation import ArgumentError
from ..formation import saturated
from .linear_worst import HOLD, member_gusts
from .replay import Replay, replay
from .sampling import (
    DeltaSamples,
    draw_runs,
    random_forces,
)

GUST_KINDS = ("step", "member worst case", "IQC worst case")
#: What each mode's gusts are, as the views say it.
GUST_WORDS = {
    "random": "random step gusts (the paper's)",
    "worst-case": "worst-case gusts (each member's own, a tenth the IQC worst case)",
    "search": "searched worst members, each with its own worst-case gust",
}


class StudyStatus(StrEnum):
    """How a study ended (a ``str``: it compares and serializes as its value)."""

    COMPLETE = "complete"  #: every run finished
    CANCELLED = "cancelled"  #: stopped by ``cancel`` (or a failed analysis): the runs so far
    INCOMPLETE = "incomplete"  #: worker processes died in every attempt: some runs missing


class Check(StrEnum):
    """How a study's lower bounds compare with the guaranteed bound (see :class:`BoundCheck`)."""

    CONSISTENT = "consistent"
    NONLINEAR_EXCESS = "nonlinear excess"
    UNEXPLAINED_EXCESS = "unexplained excess"
    CONTRADICTION = "contradiction"
    UNKNOWN = "unknown"


@dataclass(frozen=True)
class BoundCheck:
    """A study's lower bounds against the guaranteed upper bound.

    The bound is proven for the linearized loop; the study's largest deviation comes from the
    nonlinear simulator. The nonlinear runs may exceed the bound by what the linearization
    leaves out (a limitation of the model, said as such); the linearized loop may not (that
    would be a bug).

    Attributes
    ----------
    status : Check
        ``"consistent"`` (the largest deviation is at most the bound),
        ``"nonlinear excess"`` (a nonlinear run above the bound, the linearized loop within
        it), ``"unexplained excess"`` (a nonlinear run above the bound and no linearized
        figure, random gusts), ``"contradiction"`` (the linearized loop above its own bound: a
        bug), ``"unknown"`` (a number is missing).
    excess : float
        ``(lower - upper) / upper`` of the nonlinear lower bound (nan if unknown).
    message : str
    """

    status: Check
    excess: float
    message: str

    @property
    def exceeded(self) -> bool:
        """Whether a lower bound is above the upper bound (any cause)."""
        return self.status not in (Check.CONSISTENT, Check.UNKNOWN)

    @classmethod
    def of(cls, upper: float, lower: float, linear: float, run: int = -1) -> BoundCheck:
        """Compare ``upper`` with the nonlinear ``lower`` and the ``linear`` lower bound [m]
        (``linear`` nan if the study has none, e.g. random gusts)."""
        if not (math.isfinite(upper) and math.isfinite(lower)):
            return cls(Check.UNKNOWN, math.nan, "no bound or no finished run to compare")
        excess = (lower - upper) / upper
        if math.isfinite(linear) and linear > upper:
            return cls(
                Check.CONTRADICTION,
                excess,
                f"the linearized loop reaches {linear:.4f} m, above its guaranteed bound "
                f"{upper:.4f} m: this is a bug, please report it",
            )
        if lower <= upper:
            return cls(Check.CONSISTENT, excess, f"every run is within the bound {upper:.4f} m")
        where = f" (run {run})" if run >= 0 else ""
        above = (
            f"the nonlinear simulator reaches {lower:.4f} m{where}, {100 * excess:.2f} % "
            f"above the bound {upper:.4f} m proven for the linearized loop"
        )
        if not math.isfinite(linear):
            return cls(
                Check.UNEXPLAINED_EXCESS,
                excess,
                f"{above}; this study has no linearized figure to tell a nonlinear effect "
                "from a bug (run it with worst-case gusts)",
            )
        return cls(
            Check.NONLINEAR_EXCESS,
            excess,
            f"{above}; on the linearized loop, which the bound covers, the same members reach "
            f"at most {linear:.4f} m: an effect of the nonlinear dynamics, which the guarantee "
            "does not cover",
        )


@dataclass(frozen=True, eq=False)
class RunSamples:
    """What each run drew (arrays over runs, ordered like the result's ``run_index``).

    Attributes
    ----------
    delays : (runs, N - 1) ndarray
        tau_k [s] of each link k = 1 .. N-1.
    deltas : tuple of N DeltaSamples
        The vehicles' uncertainties (realizations, orders, poles), the leader's first.
    gust_start, gust_duration, gust_direction : (runs,) ndarray
        Step gusts [s], [s], [rad]; nan for runs driven by a worst-case gust.
    gust_kind : (runs,) ndarray of int
        Index into :data:`GUST_KINDS`.
    observed : int
        The scenario's observed follower.
    """

    delays: np.ndarray
    deltas: tuple
    gust_start: np.ndarray
    gust_duration: np.ndarray
    gust_direction: np.ndarray
    gust_kind: np.ndarray
    observed: int = 1

    @property
    def delay(self) -> np.ndarray:
        """(runs,) [s] the observed follower's own link delay (a pair: the delay)."""
        return self.delays[:, self.observed - 1]

    @property
    def leader(self) -> DeltaSamples:
        return self.deltas[0]

    @property
    def follower(self) -> DeltaSamples:
        """The observed follower's uncertainty."""
        return self.deltas[self.observed]


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """Outcome of :func:`monte_carlo`.

    Attributes
    ----------
    deviation : (runs, 2) ndarray
        ``delta~_E(T)`` [m] of the observed follower in every completed run, relative to the
        nominal run.
    follower_deviation : (runs, N - 1, 2) ndarray
        The same for every follower k = 1 .. N-1 (each from the vehicle it follows).
    times : (M,) ndarray
        The coarse time grid [s] of ``history``.
    history : (runs, M) ndarray
        ``||delta~_E(t)||`` [m] per run.
    run_index : (runs,) ndarray of int
        Which runs of the study these are (all of them unless ``partial``).
    samples : RunSamples
    lower_bound : float
        ``max ||delta~_E(T)||`` [m] (nan if no run completed).
    worst_run : int
        Run index giving it (-1 if none).
    lower_bound_by_kind : dict of str to float
        The same maximum per gust kind (worst-case mode).
    linear_prediction : (runs,) ndarray
        Worst-case mode: each run's member's own worst-case ``||delta_E(T)||`` [m] on the
        linearized loop (what the member's worst gust gives there; the "member worst case"
        runs are driven by that gust). nan in random mode.
    elapsed : float
        Wall time [s].
    chunk_elapsed : tuple of float
        Wall time of each chunk in its worker [s].
    partial : bool
        True if some runs did not finish (cancelled, or lost with worker processes).
    status : StudyStatus
        ``"complete"``, ``"cancelled"`` or ``"incomplete"`` (worker processes died in every
        attempt at some chunks: the message says how many runs are missing and why).
    message : str
        A readable summary.
    command_peaks : (runs, N) ndarray
        Each run's and vehicle's largest rotor command deviation from trim the cascade
        demanded, ``max_t max_j |v_j(t)|`` [N] (before the saturation).
    saturation_margin : float
        The rotor commands' margin to their limits at trim [N]; a run whose peak reaches it
        saturated (the simulator clips the commands there).
    """

    scenario: object = field(repr=False)
    seed: int
    requested_runs: int
    disturbance: str
    deviation: np.ndarray = field(repr=False)
    follower_deviation: np.ndarray = field(repr=False)
    times: np.ndarray = field(repr=False)
    history: np.ndarray = field(repr=False)
    run_index: np.ndarray = field(repr=False)
    samples: RunSamples = field(repr=False)
    lower_bound: float
    worst_run: int
    lower_bound_by_kind: dict
    linear_prediction: np.ndarray = field(repr=False)
    elapsed: float
    chunk_elapsed: tuple = field(repr=False)
    chunk_size: int
    n_jobs: int
    backend: str
    partial: bool
    status: StudyStatus
    message: str
    command_peaks: np.ndarray = field(default=None, repr=False)
    saturation_margin: float = math.inf
    step: float = math.nan
    iqc_forces: np.ndarray | None = field(default=None, repr=False)

    @property
    def gusts(self) -> str:
        """Which gusts drove the runs, in words (for every view that shows the study)."""
        words = GUST_WORDS[self.disturbance]
        scenario = self.scenario
        if scenario.gust_model == "dryden" and self.disturbance == "random":
            words = f"random {scenario.turbulence} Dryden turbulence (white noise, unit energy)"
        elif scenario.gust_model == "dryden":
            words = f"{words}, through the {scenario.turbulence} Dryden filters"
        if scenario.wind == "all":
            spread = " (the same step on each, 1/N of the energy)"
            random_step = self.disturbance == "random" and scenario.gust_model == "flat"
            words = f"{words}, on every vehicle{spread if random_step else ''}"
        return words

    def replay(self, run: int, *, bound: float = math.nan) -> Replay:
        """Run ``run`` of this study again with every vehicle's trajectory.

        The member and the gust are rebuilt from the seed (random and worst-case studies: the
        run's own random stream; search studies: the searched member the study holds) and run
        on the same simulator with the same step, so the replay's deviation at T is the
        study's: to the bit with a step or IQC gust, to rounding with a member's own worst gust
        (computed again for this run alone; measured within 6e-16 m).

        Parameters
        ----------
        run : int
            A run index of this study (one of ``run_index``).
        bound : float
            The guaranteed bound [m] the replay is shown against.
        """
        positions = (
            np.flatnonzero(self.run_index == run) if isinstance(run, int | np.integer) else []
        )
        if len(positions) == 0:
            finished = f"0 .. {self.requested_runs - 1}" if not self.partial else "run_index"
            raise ArgumentError(
                "run",
                f"run must be one of the study's finished runs ({finished}); got {run!r}",
            )
        at = int(positions[0])
        scenario, run = self.scenario, int(run)
        if self.disturbance == "search":
            delays = self.samples.delays[at : at + 1]
            deltas = tuple(d.take(slice(at, at + 1)) for d in self.samples.deltas)
            gusts = None
        else:
            delays, deltas, gusts = draw_runs(scenario, self.seed, run, run + 1, step=self.step)
        kind = int(self.samples.gust_kind[at])
        linear = math.nan
        if kind == 0:
            forces = random_forces(scenario, self.seed, run, gusts, self.step)[0]
        elif kind == 2:
            forces = self.iqc_forces
        else:
            hold = self.step if self.disturbance == "search" else HOLD
            forces, gains = member_gusts(scenario, deltas, delays, self.step, hold)
            forces, linear = forces[0], float(gains[0])
        return replay(
            scenario,
            forces,
            delays=delays[0],
            deltas=deltas,
            step=self.step,
            label=f"run {run} of the {self.disturbance} study (seed {self.seed})",
            gust_kind=GUST_KINDS[kind],
            bound=bound,
            linear=linear,
        )

    @property
    def command_peak(self) -> float:
        """``max command_peaks`` [N]: a lower bound on the guaranteed rotor-command peak
        (:func:`lfexplorer.actuator_peak`) while no run saturated (nan without runs)."""
        peaks = self.command_peaks
        return float(peaks.max()) if peaks is not None and peaks.size else math.nan

    @property
    def saturated_runs(self) -> int:
        """How many runs drove a rotor command to its limit."""
        if self.command_peaks is None:
            return 0
        return int(saturated(self.command_peaks, self.saturation_margin).sum())

    @property
    def runs(self) -> int:
        """Number of completed runs."""
        return int(self.run_index.size)

    @property
    def linear_lower_bound(self) -> float:
        """``max linear_prediction`` [m]: a lower bound on the linearized loop's worst case,
        the system the IQC bound is proven for (nan in random mode or without runs)."""
        finite = self.linear_prediction[np.isfinite(self.linear_prediction)]
        return float(finite.max()) if finite.size else math.nan

    def against(self, upper: float) -> BoundCheck:
        """How this study's lower bounds compare with the guaranteed ``upper`` bound [m]."""
        return BoundCheck.of(upper, self.lower_bound, self.linear_lower_bound, self.worst_run)

    @property
    def runs_per_second(self) -> float:
        return self.runs / self.elapsed if self.elapsed > 0 else math.nan

    @property
    def follower_lower_bounds(self) -> np.ndarray:
        """(N - 1,) ``max ||delta~_k(T)||`` [m] over the runs, per follower (nan if none)."""
        if self.runs == 0:
            return np.full(self.follower_deviation.shape[1], math.nan)
        return np.linalg.norm(self.follower_deviation, axis=2).max(axis=0)
