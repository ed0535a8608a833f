r"""Monte-Carlo lower bound: many nonlinear runs of sampled members of the uncertainty set.

Each run ``r`` draws, from its own random stream
(:func:`lfexplorer.montecarlo.sampling.run_generator`), a delay ``tau_k ~ U[0, tau_max]`` per link,
one uncertainty per vehicle with ``||Delta_i||_inf = b`` (:mod:`lfexplorer.montecarlo.sampling`)
and, with ``disturbance="random"``, a unit-energy step gust of random start, duration and
direction. The draws come in the order ``tau_1, Delta_0, Delta_1, gust`` and then ``tau_k,
Delta_k`` for k = 2 .. N-1, so the first two vehicles of any formation see the same members as the
pair with the same seed. Runs are simulated in chunks by the batched RK4 simulator
(:mod:`lfexplorer.formation.uav.batch`), the chunks in parallel with joblib — local processes, or a
Dask cluster through joblib's dask backend. The largest ``||delta_E(T)||`` over the runs is a lower
bound on the worst case: each run *is* a member of the set with a gust of unit energy. Every
follower's terminal deviation is kept (for :func:`lfexplorer.string_stability`).

``disturbance="worst-case"`` (beyond the paper; the default of every interface, since it makes
the gap to the guaranteed bound meaningful) drives each sampled member with its own worst-case
gust for the linearized loop (:mod:`lfexplorer.montecarlo.linear_worst`), and the first tenth of
the runs with the IQC analysis's worst-case disturbance; this pulls the lower bound towards the
upper bound. Those IQC runs are simulated last, so that without a given ``analysis`` the others
start at once while the analysis is computed in a thread.

``disturbance="search"`` makes the member search (:func:`lfexplorer.search_members`, started
from the analysis's extremal members) the study: it ranks ``max(runs, 500)`` random members and
its evolution's offspring on the linearized loop, and run r is its r-th best member, driven by
its own worst gust held over the simulator's step.

**Replays.** :meth:`MonteCarloResult.replay` runs any finished run again from the seed (the
member and the gust rebuilt, the same simulator and step) and returns every vehicle's
trajectory (:class:`lfexplorer.Replay`); its deviation at T is the study's.

**Chunks.** Each worker's first chunk is small (:data:`FIRST_CHUNK` runs, so that the first
results come quickly) and the later ones larger (fewer results to send and assemble). A chunk
costs about 1.5 ms a run on the paper's pair with worst-case gusts (the compiled simulation
1.1 ms, each member's worst gust 0.34 ms) and nothing fixed: measured 0.075 / 0.15 / 0.31 /
0.61 s for 50 / 100 / 200 / 400 runs in one process. The result never depends on the chunks nor on
the number of jobs: every run is fixed by the seed and its index. On the paper's scenario
(1000 worst-case runs, seed 0, T = 20 s) the lower bound is 0.450044 m (run 540) at the
default RK4 step of 0.025 s and at 0.0125 s (the step of earlier versions) alike, to 4e-8;
the IQC runs' own bound moves by 4e-5 relative, since their disturbance is a zero-order hold
on the step grid (0.446194 m vs 0.446211 m).

**Faults.** A worker process that dies (SIGKILL, out of memory) costs only its chunk: the
unfinished chunks are run again with the same seeds, so the result is the undisturbed one;
after :data:`ATTEMPTS` attempts the result holds every finished chunk, with status
"incomplete" and a message saying how many runs are missing and why.

**Threads.** In this process (``n_jobs=1`` or the threading backend) BLAS is limited to one
thread while the chunks run: its threads only compete with the chunks for the cores (loky
workers get one thread each from joblib). That ``n_jobs=2`` once ran no faster than
``n_jobs=1`` came from the chunks: two jobs got chunks half as large, whose per-run cost was
then almost twice as high (numpy's overhead); the simulator's cost now depends much less on
the chunk size, and the chunk schedule gives each worker large chunks after its first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from joblib import Parallel, delayed, parallel_config
from threadpoolctl import threadpool_limits

from .._validation import ArgumentError, choice, integer_in_range, worker_count
from ..formation.analysis import analyze
from ..formation.scenario import Scenario
from ..formation.uav.batch import (
    MAX_STEP,
    grid_step,
    saturated,
    saturation_margin,
    simulate_batch,
    stable_step,
)
from ..formation.uav.turbulence import white_inputs
from .extremal_member import path_reflection, search_starts
from .linear_worst import HOLD, member_worst_gusts
from .member_search import member_samples, ranked_members
from .replay import Replay, replay
from .sampling import DeltaSamples, draw_delta, realize_deltas, run_generator, sample_gust

DISTURBANCES = ("random", "worst-case", "search")
#: The default study of every interface: worst-case gusts (the lower bound that makes the gap
#: to the guaranteed bound meaningful; random step gusts, the paper's, are a choice).
DEFAULT_DISTURBANCE = "worst-case"
#: Random members the search mode starts from, at least (more if the study has more runs).
SEARCH_CANDIDATES = 500
BACKENDS = ("loky", "threading", "dask")
#: Share of the worst-case runs driven by the IQC analysis's worst-case disturbance.
IQC_SHARE = 0.1
#: Workers a Dask cluster is planned for (the chunk schedule; the cluster may have others).
DASK_WORKERS = 8
#: Seconds to wait for a Dask scheduler before reporting it unreachable.
CONNECT_TIMEOUT = 10.0
GUST_KINDS = ("step", "member worst case", "IQC worst case")
#: What each mode's gusts are, as the views say it.
GUST_WORDS = {
    "random": "random step gusts (the paper's)",
    "worst-case": "worst-case gusts (each member's own, a tenth the IQC worst case)",
    "search": "searched worst members, each with its own worst-case gust",
}
#: Largest default chunk: about 70 MB of forces and states (larger ones gain nothing per run).
MAX_CHUNK = 2000
#: Largest first chunk of each worker: the first results come back after one small chunk's
#: time (0.15 s for 100 runs on the paper's pair); the later chunks are larger.
FIRST_CHUNK = 100
#: Attempts at the chunks of a study when worker processes die (killed, out of memory):
#: the unfinished chunks are run again, halved if large; after this many attempts the result
#: holds the finished chunks and says how many runs are missing.
ATTEMPTS = 3
#: What a dying worker process raises: joblib's loky backend raises TerminatedWorkerError,
#: a subclass of the standard library's BrokenProcessPool.
WORKER_DEATHS = (BrokenProcessPool,)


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


#: Status of a result.
STATUSES = tuple(StudyStatus)
#: Outcomes of :meth:`BoundCheck.of`.
CHECKS = tuple(Check)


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
            forces, gains = _member_gusts(scenario, deltas, delays, self.step, hold)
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


def monte_carlo(
    scenario,
    runs: int = 8000,
    seed: int = 0,
    *,
    n_jobs: int = -1,
    chunk_size: int | None = None,
    backend: str | None = None,
    scheduler=None,
    progress=None,
    cancel: threading.Event | None = None,
    on_partial=None,
    disturbance: str = DEFAULT_DISTURBANCE,
    analysis=None,
    max_step: float = MAX_STEP,
    history_points: int = 201,
    worker_niceness: int = 0,
) -> MonteCarloResult:
    """Simulate ``runs`` sampled members of the scenario's uncertainty set.

    Parameters
    ----------
    scenario : Scenario
    runs : int
        Number of runs, >= 1.
    seed : int
        Seed of the study (>= 0); the result does not depend on ``n_jobs`` or ``chunk_size``.
    n_jobs : int
        joblib workers (-1: all cores).
    chunk_size : int, optional
        Largest number of runs simulated together in one array (default: after the first
        chunks, about two chunks per worker, between 50 and :data:`MAX_CHUNK` runs). Each
        worker's first chunk holds at most :data:`FIRST_CHUNK` runs, so that the first results
        come quickly.
    backend : {None, "loky", "threading", "dask"}
        joblib backend (None: loky processes). "dask" runs the chunks on a dask.distributed
        cluster: ``scheduler`` is its address (e.g. "tcp://10.0.0.5:8786") or a
        ``distributed.Client``; without it the current default client is used.
    progress : callable, optional
        ``progress(done_runs, total_runs)``, called as chunks finish.
    cancel : threading.Event, optional
        Set it to stop between chunks; the result then holds the runs finished so far, with
        ``partial=True`` and status "cancelled".
    on_partial : callable, optional
        ``on_partial(result)`` after each chunk with a :class:`MonteCarloResult` of every run
        finished so far (e.g. to draw a growing scatter).
    disturbance : {"worst-case", "random", "search"}
        Worst-case gusts (the default), random step gusts (the paper's), or the member
        search's best members (see the module docstring).
    analysis : FormationAnalysis or callable, optional
        Search mode: the analysis whose extremal members start the search (computed first if
        not given). Worst-case mode: the IQC analysis whose worst-case disturbance drives a
        tenth of the runs (computed with :func:`lfexplorer.analyze` in a thread if not given).
        Given, those runs are spread over the chunks (the first ones among them); not given, or
        given as a callable, they run last: ``analysis()`` is called when they start and returns the
        analysis (e.g. waiting for one computed elsewhere), or None to stop the study there
        (status "cancelled"). The runs are the same either way (to rounding: a chunk's
        matrix products may sum in another order).
    worker_niceness : int
        The worker processes' scheduling niceness is raised to at least this (loky only,
        POSIX; 0 to 19):
        an interactive caller keeps its share of the CPU while a study runs.
    max_step : float
        Largest RK4 step [s]; the step used is ``horizon / ceil(horizon / max_step)``.
    history_points : int
        Points of the coarse time grid of ``history`` (>= 2).
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    runs = integer_in_range("runs", runs, low=1)
    seed = integer_in_range("seed", seed, low=0)
    workers = worker_count(n_jobs)  # checked before anything starts
    if chunk_size is not None:
        chunk_size = integer_in_range("chunk_size", chunk_size, low=1)
    if backend is not None:
        choice("backend", backend, BACKENDS)
    choice("disturbance", disturbance, DISTURBANCES)
    history_points = integer_in_range("history_points", history_points, low=2)
    worker_niceness = integer_in_range("worker_niceness", worker_niceness, low=0, high=19)
    step = grid_step(scenario.horizon, max_step)
    searched = None
    if disturbance == "search":
        searched = _searched(scenario, runs, seed, analysis, cancel)
        if searched is not None:  # a fitted member's fast pole may need a shorter step
            step = stable_step(scenario.horizon, searched[1], max_step)
    steps = round(scenario.horizon / step)
    stride = max(1, steps // (history_points - 1))

    if backend == "dask":
        workers = DASK_WORKERS
    chunk = functools.partial(
        _simulate_chunk,
        scenario,
        seed,
        total=runs,
        disturbance=disturbance,
        iqc_signal=None,
        step=step,
        stride=stride,
    )
    iqc_runs = math.ceil(IQC_SHARE * runs) if disturbance == "worst-case" else 0
    held = {}  # the IQC runs' gust, once known (the result keeps it for replays)
    if disturbance == "search":
        searched_chunk = None
        if searched is not None:
            searched_chunk = functools.partial(
                _search_chunk, scenario, *searched, step=step, stride=stride
            )
        phases = [(chunk_bounds(runs, workers, chunk_size), lambda: searched_chunk)]
    elif iqc_runs == 0:
        phases = [(chunk_bounds(runs, workers, chunk_size), lambda: chunk)]
    else:
        # Without the analysis at hand, the runs driven by its worst case come last, so that the
        # others start at once while it is computed (in a thread, or by ``analysis()``).
        pending = _Pending(analyze, scenario) if analysis is None else None

        def iqc_chunk():
            if pending is not None:
                found = pending.result(cancel)
            else:
                found = analysis() if callable(analysis) else analysis
            if found is None:
                return None  # cancelled while the analysis ran
            signal = _iqc_forces(found, scenario, step)
            if signal is not None and _mirrored(scenario, found):
                signal = signal * np.array([1.0, -1.0])
            held["iqc"] = signal
            return functools.partial(chunk, iqc_signal=signal)

        if analysis is not None and not callable(analysis):
            # Known already: every chunk drives its share of the runs with it (the IQC runs
            # are the first ones), in one schedule. Two phases would leave a worker idle
            # while the last chunk of the first phase runs.
            driven = iqc_chunk()
            phases = [(chunk_bounds(runs, workers, chunk_size), lambda: driven)]
        else:
            others = chunk_bounds(runs - iqc_runs, workers, chunk_size)
            others = [(a + iqc_runs, b + iqc_runs) for a, b in others]
            largest = max((b - a for a, b in others), default=FIRST_CHUNK)
            phases = [
                (others, lambda: chunk),
                (chunk_bounds(iqc_runs, workers, largest, first=largest), iqc_chunk),
            ]
    start = time.perf_counter()
    largest = max(b - a for bounds, _ in phases for a, b in bounds)

    def assemble(parts, failure=None, rerun=0):
        elapsed = time.perf_counter() - start
        options = (largest, n_jobs, backend or "loky", failure, rerun)
        result = _assemble(scenario, seed, runs, disturbance, parts, elapsed, *options)
        return dataclasses.replace(result, step=step, iqc_forces=held.get("iqc"))

    def report(parts):
        if on_partial is not None:
            on_partial(assemble(parts))

    if worker_niceness and backend in (None, "loky") and n_jobs != 1:
        phases = [(bounds, _niced(make_chunk, worker_niceness)) for bounds, make_chunk in phases]
    parts, failure, rerun = _execute(
        phases, n_jobs, backend, scheduler, progress, cancel, runs, report
    )
    return assemble(parts, failure, rerun)


def _niced(make_chunk, niceness: int):
    """``make_chunk`` whose chunk functions first lower their worker process's priority."""

    def make():
        chunk = make_chunk()
        return None if chunk is None else functools.partial(_nice_chunk, niceness, chunk)

    return make


def _nice_chunk(niceness: int, chunk, start, stop):
    """``chunk(start, stop)`` in a worker whose niceness is raised to ``niceness`` first."""
    if hasattr(os, "getpriority"):
        current = os.getpriority(os.PRIO_PROCESS, 0)
        if current < niceness:
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
    return chunk(start, stop)


class _Pending:
    """``function(*args)`` computed in a thread; :meth:`result` waits for it (or raises its
    error)."""

    def __init__(self, function, *args):
        self._outcome = None
        self._thread = threading.Thread(target=self._run, args=(function, args), daemon=True)
        self._thread.start()

    def _run(self, function, args):
        try:
            self._outcome = (True, function(*args))
        except Exception as error:  # noqa: BLE001 (re-raised by result())
            self._outcome = (False, error)

    def result(self, cancel: threading.Event | None = None):
        """The value (None if ``cancel`` is set first)."""
        while self._thread.is_alive():
            if cancel is not None and cancel.is_set():
                return None
            self._thread.join(timeout=0.05)
        ok, value = self._outcome
        if not ok:
            raise value
        return value


def chunk_bounds(
    runs: int, workers: int, chunk_size: int | None = None, *, first: int = FIRST_CHUNK
) -> list:
    """``[(start, stop), ...]``: the chunks of ``runs`` runs on ``workers`` workers.

    Each worker's first chunk holds at most ``first`` runs (the first results come quickly);
    the others at most ``chunk_size`` (default: the rest split into about two chunks per
    worker, between 50 and :data:`MAX_CHUNK` runs). Which runs a chunk holds does not change
    the result: each run draws from its own stream.
    """
    first = [first if chunk_size is None else min(chunk_size, first)] * workers
    bounds, at = [], 0
    for size in first:
        if at >= runs:
            break
        bounds.append((at, min(at + size, runs)))
        at = bounds[-1][1]
    rest = runs - at
    if chunk_size is None:
        chunk_size = int(np.clip(math.ceil(rest / (2 * workers)), 50, MAX_CHUNK))
    count = math.ceil(rest / chunk_size)
    for i in range(count):  # equal chunks, none larger than chunk_size
        bounds.append((at + rest * i // count, at + rest * (i + 1) // count))
    return bounds


def _mirrored(scenario, analysis) -> bool:
    """Whether the analysis is of the mirror image of the observed follower's path (a star's
    or a V's far-side follower is analysed on the other side, :meth:`Scenario.reduced`): its
    worst-case gust then drives the follower after the reflection y -> -y."""
    return path_reflection(scenario, getattr(analysis, "analysed", None)) == -1


def _iqc_forces(analysis, scenario, step: float):
    """The analysis's worst-case disturbance as a zero-order hold on the step grid, with
    exactly unit energy (None if the analysis has none): (S, 2) on the leader, or (S, N, 2)
    with the wind on every vehicle.

    With the wind on every vehicle the analysis's gust lives on the piecewise system's horizon
    ``T + tau`` (:meth:`~lfexplorer.formation.shift.ShiftedFormation.at_delay`): the observed
    follower's own gust in its real time, the others' ``tau`` later; each is read back in its
    vehicle's real time (vehicle ``path[i]`` of the analysed path gets the i-th gust).
    """
    signal = getattr(analysis.result, "worst_case_disturbance", None)
    if signal is None:
        return None
    horizon = scenario.horizon
    steps = round(horizon / step)
    middles = (np.arange(steps) + 0.5) * step
    columns = signal.d.shape[1]
    if scenario.gusts == 1 or columns == 2:
        forces = np.stack([np.interp(middles, signal.t, signal.d[:, i]) for i in range(2)], axis=1)
        if scenario.gusts > 1:  # a cover analysis's gust: on the leader
            forces = np.concatenate(
                [forces[:, None], np.zeros((steps, scenario.vehicles - 1, 2))], axis=1
            )
    else:
        path = scenario.formation.path(scenario.observed_follower)
        late = max(0.0, float(signal.t[-1]) - horizon)  # the worst delay
        forces = np.zeros((steps, scenario.vehicles, 2))
        for at, vehicle in enumerate(path):
            shift = 0.0 if vehicle == path[-1] else late
            for i in range(2):
                forces[:, vehicle, i] = np.interp(
                    middles + shift, signal.t, signal.d[:, 2 * at + i], left=0.0, right=0.0
                )
    energy = float(np.sum(forces**2) * step)
    return forces / math.sqrt(energy) if energy > 0 else None


def _execute(phases, n_jobs, backend, scheduler, progress, cancel, total, report):
    """Run every chunk of each phase ``(bounds, make_chunk)``, the phases one after the other
    (``make_chunk()`` gives the phase's chunk function ``chunk(start, stop)`` when it starts,
    None if cancelled meanwhile); ``(parts, failure, rerun)``.

    Worker processes that die (killed, out of memory: :data:`WORKER_DEATHS`) cost only their
    chunks: those not finished are run again (chunks over 2 * :data:`FIRST_CHUNK` runs
    halved), up to :data:`ATTEMPTS` attempts in all; then ``failure`` says how many runs are
    missing and why, and the parts hold every chunk that finished (``rerun``: how many chunks
    were run again). Other errors propagate.
    """
    parts, done, failure, rerun = [], 0, None, 0
    with contextlib.ExitStack() as stack:
        if backend == "dask":
            enter_dask_client(stack, scheduler)
        elif backend == "threading" or n_jobs == 1:
            # In this process: BLAS threads would only compete with the chunks (loky workers
            # get one thread each from joblib).
            stack.enter_context(threadpool_limits(limits=1, user_api="blas"))
        stack.enter_context(parallel_config(backend=backend or "loky"))
        for bounds, make_chunk in phases:
            pending = list(bounds)
            if cancel is not None and cancel.is_set():
                return parts, None, rerun
            chunk = make_chunk() if pending else None
            if pending and chunk is None:
                return parts, None, rerun
            for attempt in range(1, ATTEMPTS + 1):
                if not pending:
                    break
                finished = set()
                generator = Parallel(n_jobs=n_jobs, return_as="generator_unordered")(
                    delayed(_run_chunk)(chunk, a, b) for a, b in pending
                )
                try:
                    for part in generator:
                        parts.append(part)
                        finished.add(part["bounds"])
                        done += part["run_index"].size
                        if progress is not None:
                            progress(done, total)
                        report(parts)
                        if cancel is not None and cancel.is_set():
                            return parts, None, rerun
                    pending = []
                except WORKER_DEATHS as error:
                    failure = f"{type(error).__name__}: {error}".split("\n")[0]
                    pending = _split([c for c in pending if c not in finished])
                    rerun += len(pending) if attempt < ATTEMPTS else 0
                finally:
                    generator.close()
    if done == total:
        return parts, None, rerun
    return (
        parts,
        f"{total - done} of {total} runs are missing: worker processes died in each of "
        f"{ATTEMPTS} attempts at their chunks (last: {failure})",
        rerun,
    )


def _run_chunk(chunk, start, stop):
    part = chunk(start, stop)
    part["bounds"] = (start, stop)
    return part


def _split(bounds) -> list:
    """The chunks to run again: those over 2 * FIRST_CHUNK runs halved (less memory)."""
    out = []
    for a, b in bounds:
        if b - a > 2 * FIRST_CHUNK:
            middle = (a + b) // 2
            out += [(a, middle), (middle, b)]
        else:
            out.append((a, b))
    return out


def enter_dask_client(stack: contextlib.ExitStack, scheduler) -> None:
    """Make the Client for ``scheduler`` current within ``stack`` (closed with it if owned)."""
    client, owned = _dask_client(scheduler)
    if owned:
        stack.callback(client.close)
    stack.enter_context(client.as_current())


def _dask_client(scheduler):
    """``(client, owned)``: a Client for ``scheduler`` (address, Client or None)."""
    try:
        from distributed import Client, get_client  # noqa: PLC0415
    except ImportError as error:
        raise ImportError(
            "backend='dask' needs dask.distributed: pip install 'lfexplorer[dask]'"
        ) from error
    if isinstance(scheduler, Client):
        return scheduler, False
    if scheduler is None:
        try:
            return get_client(), False
        except ValueError as error:
            raise ValueError(
                "backend='dask' needs scheduler= (an address such as 'tcp://host:8786' or a "
                "distributed.Client), or a running default client"
            ) from error
    if not isinstance(scheduler, str):
        raise TypeError(
            "scheduler must be an address string or a distributed.Client; "
            f"got {type(scheduler).__name__}"
        )
    try:
        return Client(scheduler, timeout=CONNECT_TIMEOUT), True
    except (OSError, TimeoutError) as error:
        raise ConnectionError(
            f"could not reach the Dask scheduler at {scheduler!r} within {CONNECT_TIMEOUT:g} s "
            f"({error})"
        ) from error


def draw_runs(scenario, seed: int, start: int, stop: int, *, step: float | None = None):
    """The samples of runs ``start .. stop - 1``: ``(delays, deltas, gusts)``.

    Returns
    -------
    delays : (runs, N - 1) ndarray
        Link delays [s].
    deltas : tuple of N DeltaSamples
        The vehicles' uncertainties, the leader's first.
    gusts : (runs, 3) ndarray
        Step-gust start [s], duration [s], direction [rad] on the grid of ``step`` (default:
        the simulator's step for this horizon).
    """
    if step is None:
        step = grid_step(scenario.horizon)
    N = scenario.vehicles
    delays, deltas, gusts = [], [[] for _ in range(N)], []
    for run in range(start, stop):
        rng = run_generator(seed, run)
        link = [rng.uniform(0.0, scenario.max_delay)]
        deltas[0].append(draw_delta(rng, scenario.bound))
        deltas[1].append(draw_delta(rng, scenario.bound))
        gusts.append(sample_gust(rng, scenario.horizon, step))
        for k in range(2, N):
            link.append(rng.uniform(0.0, scenario.max_delay))
            deltas[k].append(draw_delta(rng, scenario.bound))
        delays.append(link)
    samples = tuple(realize_deltas(draws) for draws in deltas)
    delays = np.array(delays, dtype=float).reshape(-1, N - 1)
    return delays, samples, np.array(gusts).reshape(-1, 3)


def step_forces(gusts: np.ndarray, horizon: float, step: float) -> np.ndarray:
    """(runs, N, 2) wind forces [N] of unit-energy step gusts ``(start, duration, direction)``."""
    steps = round(horizon / step)
    forces = np.zeros((len(gusts), steps, 2))
    for r, (start, duration, direction) in enumerate(gusts):
        first = round(start / step)
        count = round(duration / step)
        amplitude = 1.0 / math.sqrt(count * step)
        forces[r, first : first + count] = amplitude * np.array(
            [math.cos(direction), math.sin(direction)]
        )
    return forces


#: The spawn key's second entry of a run's turbulence stream (apart from its other draws, so
#: that the delays and the uncertainties of run r are the same whatever the gust model).
TURBULENCE_STREAM = 1


def random_forces(scenario, seed: int, start: int, gusts: np.ndarray, step: float):
    """The random study's gust inputs of runs ``start ..`` (one per row of ``gusts``): (runs,
    S, 2), or (runs, S, N, 2) with the wind on every vehicle.

    Flat gusts: the runs' step gusts (:func:`step_forces`); with the wind on every vehicle the
    same step blows on each, with 1/N of its energy. Dryden turbulence: a unit-energy white
    input for each vehicle the wind pushes (the simulators put it through the filters), from
    the run's own turbulence stream.
    """
    horizon, pushed = scenario.horizon, scenario.gusts
    if scenario.gust_model == "dryden":
        steps = round(horizon / step)
        inputs = []
        for run in range(start, start + len(gusts)):
            stream = np.random.SeedSequence(seed, spawn_key=(run, TURBULENCE_STREAM))
            inputs.append(white_inputs(np.random.default_rng(stream), steps, pushed, step))
        inputs = np.array(inputs)
        return inputs[:, :, 0] if pushed == 1 else inputs
    forces = step_forces(gusts, horizon, step)
    if pushed == 1:
        return forces
    return np.repeat(forces[:, :, None], pushed, axis=2) / math.sqrt(pushed)


def _member_gusts(scenario, deltas, delays, step, hold=HOLD):
    """``(forces, gains)``: each member's own worst-case gust on the linearized loop."""
    return member_worst_gusts(
        _linearized(scenario),
        deltas,
        delays,
        formation=scenario.formation,
        observed=scenario.observed_follower,
        horizon=scenario.horizon,
        step=step,
        hold=hold,
    )


def _searched(scenario, runs, seed, analysis, cancel):
    """Search mode's runs: ``(delays, deltas)`` of the member search's ``runs`` best members
    (started from the analysis's extremal members), best first; None if the study was
    cancelled before (or while the given callable ``analysis`` waited)."""
    if callable(analysis):
        analysis = analysis()
        if analysis is None:
            return None
    elif analysis is None:
        analysis = analyze(scenario)
    if cancel is not None and cancel.is_set():
        return None
    members, _, _, _ = ranked_members(
        scenario,
        candidates=max(runs, SEARCH_CANDIDATES),
        keep=runs,
        seed=seed,
        starts=search_starts(analysis, scenario, seed=seed),
        model=_linearized(scenario),
    )
    return member_samples(members, scenario)


def _search_chunk(scenario, delays, deltas, start, stop, *, step, stride):
    began = time.perf_counter()
    delays = delays[start:stop]
    deltas = tuple(d.take(slice(start, stop)) for d in deltas)
    forces, prediction = _member_gusts(scenario, deltas, delays, step, hold=step)
    kind = np.ones(stop - start, dtype=int)
    gusts = np.full((stop - start, 3), np.nan)
    draws, driven = (delays, deltas, gusts), (forces, kind, prediction)
    return _simulated_part(scenario, (start, stop), draws, driven, began, step=step, stride=stride)


def _simulate_chunk(scenario, seed, start, stop, *, total, disturbance, iqc_signal, step, stride):
    began = time.perf_counter()
    delays, deltas, gusts = draw_runs(scenario, seed, start, stop, step=step)
    count = stop - start
    kind = np.zeros(count, dtype=int)
    prediction = np.full(count, np.nan)
    if disturbance == "random":
        forces = random_forces(scenario, seed, start, gusts, step)
        if scenario.gust_model != "flat":
            gusts = np.full_like(gusts, np.nan)
    else:
        forces, prediction = _member_gusts(scenario, deltas, delays, step)
        kind[:] = 1
        if iqc_signal is not None:
            iqc_runs = np.arange(start, stop) < math.ceil(IQC_SHARE * total)
            forces[iqc_runs] = iqc_signal
            kind[iqc_runs] = 2
        gusts = np.full_like(gusts, np.nan)
    draws, driven = (delays, deltas, gusts), (forces, kind, prediction)
    return _simulated_part(scenario, (start, stop), draws, driven, began, step=step, stride=stride)


def _simulated_part(scenario, bounds, draws, driven, began, *, step, stride):
    """One chunk's runs ``bounds = (start, stop)`` on the batched simulator, packed for
    :func:`_assemble`: ``draws = (delays, deltas, gusts)`` what they drew, ``driven = (forces,
    kind, prediction)`` the gusts that drive them."""
    (start, stop), (delays, deltas, gusts), (forces, kind, prediction) = bounds, draws, driven
    simulated = simulate_batch(
        scenario, forces, delays=delays, deltas=deltas, step=step, history_stride=stride
    )
    return {
        "run_index": np.arange(start, stop),
        "deviation": simulated.final,
        "followers": simulated.deviations[:, :, -1],
        "times": simulated.times,
        "history": np.linalg.norm(simulated.deviation, axis=2),
        "delays": delays,
        "deltas": deltas,
        "gusts": gusts,
        "kind": kind,
        "prediction": prediction,
        "peaks": simulated.command_peaks,
        "margin": simulated.margin,
        "elapsed": time.perf_counter() - began,
    }


@functools.lru_cache(maxsize=8)
def _linearized(scenario):
    """The scenario's linear model, once per process (every chunk of a study needs it)."""
    return scenario.linearize()


def _assemble(
    scenario,
    seed,
    runs,
    disturbance,
    parts,
    elapsed,
    chunk_size,
    n_jobs,
    backend,
    failure=None,
    rerun=0,
):
    parts = sorted(parts, key=lambda p: int(p["run_index"][0]))
    N, observed = scenario.vehicles, scenario.observed_follower
    if parts:
        index = np.concatenate([p["run_index"] for p in parts])
        deviation = np.concatenate([p["deviation"] for p in parts])
        followers = np.concatenate([p["followers"] for p in parts])
        times = parts[0]["times"]
        history = np.concatenate([p["history"] for p in parts])
        gusts = np.concatenate([p["gusts"] for p in parts])
        samples = RunSamples(
            np.concatenate([p["delays"] for p in parts]),
            tuple(DeltaSamples.stack([p["deltas"][i] for p in parts]) for i in range(N)),
            gusts[:, 0],
            gusts[:, 1],
            gusts[:, 2],
            np.concatenate([p["kind"] for p in parts]),
            observed,
        )
        prediction = np.concatenate([p["prediction"] for p in parts])
        peaks = np.concatenate([p["peaks"] for p in parts])
    else:
        index = np.zeros(0, dtype=int)
        deviation, times, history = np.zeros((0, 2)), np.zeros(0), np.zeros((0, 0))
        followers = np.zeros((0, N - 1, 2))
        empty = tuple(DeltaSamples.from_draws([]) for _ in range(N))
        nothing = np.zeros(0)
        samples = RunSamples(
            np.zeros((0, N - 1)), empty, nothing, nothing, nothing, nothing.astype(int), observed
        )
        prediction = nothing
        peaks = np.zeros((0, N))
    margin = saturation_margin(scenario)
    norms = np.linalg.norm(deviation, axis=1)
    diverged = int(np.count_nonzero(~np.isfinite(norms)))
    norms = np.where(np.isfinite(norms), norms, -np.inf)  # a diverged run bounds nothing
    if norms.size and diverged < norms.size:
        worst = int(np.argmax(norms))
        lower, worst_run = float(norms[worst]), int(index[worst])
    else:
        lower, worst_run = math.nan, -1
    by_kind = {
        GUST_KINDS[k]: float(norms[samples.gust_kind == k].max())
        for k in range(len(GUST_KINDS))
        if np.any(samples.gust_kind == k)
    }
    partial = index.size < runs
    status = (
        StudyStatus.COMPLETE
        if not partial
        else StudyStatus.INCOMPLETE
        if failure
        else StudyStatus.CANCELLED
    )
    if norms.size:
        message = (
            f"{index.size} of {runs} runs in {elapsed:.1f} s; largest ||delta_E(T)|| = "
            f"{lower:.4f} m (run {worst_run})"
        )
    else:
        message = f"none of the {runs} runs finished"
    if failure:
        message = f"incomplete: {failure}; {message}"
    elif partial and norms.size:
        message = "cancelled: " + message
    elif partial:
        message = f"cancelled before any of the {runs} runs finished"
    if rerun:
        message += f"; {rerun} chunks run again after worker processes died"
    if diverged:
        message += (
            f"; {diverged} runs diverged in the simulator (not counted): a bug to report, or a "
            "member too fast for the step (max_step)"
        )
    count = int(saturated(peaks, margin).sum())
    if count:
        message += (
            f"; {count} runs drove a rotor command to its limit (margin {margin:.3g} N): "
            "there the nonlinear vehicle saturates and the linear guarantee does not describe it"
        )
    return MonteCarloResult(
        scenario=scenario,
        seed=seed,
        requested_runs=runs,
        disturbance=disturbance,
        deviation=deviation,
        follower_deviation=followers,
        times=times,
        history=history,
        run_index=index,
        samples=samples,
        lower_bound=lower,
        worst_run=worst_run,
        lower_bound_by_kind=by_kind,
        linear_prediction=prediction,
        elapsed=elapsed,
        chunk_elapsed=tuple(float(p["elapsed"]) for p in parts),
        chunk_size=chunk_size,
        n_jobs=n_jobs,
        backend=backend,
        partial=partial,
        status=status,
        message=message,
        command_peaks=peaks,
        saturation_margin=margin,
    )
