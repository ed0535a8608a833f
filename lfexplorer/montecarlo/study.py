"""Monte-Carlo lower bound: many nonlinear runs of sampled members of the uncertainty set.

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
default RK4 step of 0.025 s and at half that step alike, to 4e-8;
the IQC runs' own bound moves by 4e-5 relative, since their disturbance is a zero-order hold
on the step grid (0.446194 m vs 0.446211 m).

**Faults.** A worker process that dies (SIGKILL, out of memory) costs only its chunk: the
unfinished chunks are run again with the same seeds, so the result is the undisturbed one;
after :data:`ATTEMPTS` attempts the result holds every finished chunk, with status
"incomplete" and a message saying how many runs are missing and why.

**Threads.** In this process (``n_jobs=1`` or the threading backend) BLAS is limited to one
thread while the chunks run: its threads only compete with the chunks for the cores (loky
workers get one thread each from joblib). The chunk schedule gives each worker large chunks
after its first: small chunks cost more per run (numpy's overhead).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
import time

import numpy as np

from .._validation import choice, integer_in_range, worker_count
from ..formation import (
    MAX_STEP,
    Scenario,
    analyze,
    grid_step,
    simulate_batch,
    stable_step,
)
from .assembly import assembled
from .extremal_member import path_reflection, search_starts
from .linear_worst import linearized, member_gusts
from .member_search import member_samples, ranked_members
from .parallel import BACKENDS, DASK_WORKERS, FIRST_CHUNK, Pending, chunk_bounds, niced, run_phases
from .results import MonteCarloResult
from .sampling import (
    draw_runs,
    random_forces,
)

#: The studies' kinds of gust (``disturbance=``).
DISTURBANCES = ("random", "worst-case", "search")
#: The default study of every interface: worst-case gusts (the lower bound that makes the gap
#: to the guaranteed bound meaningful; random step gusts, the paper's, are a choice).
DEFAULT_DISTURBANCE = "worst-case"
#: Random members the search mode starts from, at least (more if the study has more runs).
SEARCH_CANDIDATES = 500
#: Share of the worst-case runs driven by the IQC analysis's worst-case disturbance.
IQC_SHARE = 0.1


def monte_carlo(
    scenario,
    *,
    runs: int = 8000,
    seed: int = 0,
    n_jobs: int | None = None,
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
    n_jobs : int or None
        joblib workers (None or -1: one per core, the default of every function of
        lfexplorer; see :func:`lfexplorer._validation.worker_count`).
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
    n_jobs = -1 if n_jobs is None else n_jobs  # joblib's "one per core"
    if chunk_size is not None:
        chunk_size = integer_in_range("chunk_size", chunk_size, low=1)
    if backend is not None:
        choice("backend", backend, BACKENDS)
    choice("disturbance", disturbance, DISTURBANCES)
    history_points = integer_in_range("history_points", history_points, low=2)
    worker_niceness = integer_in_range("worker_niceness", worker_niceness, low=0, high=19)
    step = grid_step(scenario.horizon, max_step=max_step)
    searched = None
    if disturbance == "search":
        searched = _searched(scenario, runs, seed, analysis, cancel)
        if searched is not None:  # a fitted member's fast pole may need a shorter step
            step = stable_step(scenario.horizon, searched[1], max_step=max_step)
    steps = round(scenario.horizon / step)
    stride = max(1, steps // (history_points - 1))

    if backend == "dask":
        workers = DASK_WORKERS
    held = {}  # the IQC runs' gust, once known (the result keeps it for replays)
    phases = _phases(
        scenario,
        seed,
        runs,
        disturbance,
        searched=searched,
        analysis=analysis,
        cancel=cancel,
        held=held,
        step=step,
        stride=stride,
        workers=workers,
        chunk_size=chunk_size,
    )
    start = time.perf_counter()
    largest = max(b - a for bounds, _ in phases for a, b in bounds)

    def assemble(parts, failure=None, rerun=0):
        elapsed = time.perf_counter() - start
        options = (largest, n_jobs, backend or "loky", failure, rerun)
        result = assembled(scenario, seed, runs, disturbance, parts, elapsed, *options)
        return dataclasses.replace(result, step=step, iqc_forces=held.get("iqc"))

    def report(parts):
        if on_partial is not None:
            on_partial(assemble(parts))

    if worker_niceness and backend in (None, "loky") and n_jobs != 1:
        phases = [(bounds, niced(make_chunk, worker_niceness)) for bounds, make_chunk in phases]
    parts, failure, rerun = run_phases(
        phases, n_jobs, backend, scheduler, progress, cancel, runs, report
    )
    return assemble(parts, failure, rerun)


def _phases(
    scenario,
    seed,
    runs,
    disturbance,
    *,
    searched,
    analysis,
    cancel,
    held,
    step,
    stride,
    workers,
    chunk_size,
):
    """The study's phases for :func:`~lfexplorer.montecarlo.parallel.run_phases`: a list of
    ``(bounds, make_chunk)``, the ``(start, stop)`` of each phase's chunks and the callable
    that returns their runner (None to stop the study there), for ``workers`` workers and at
    most ``chunk_size`` runs a chunk. ``searched`` is the search mode's ``(delays, deltas)``
    (None: cancelled); ``held["iqc"]`` gets the IQC runs' gust once known."""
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
    if disturbance == "search":
        searched_chunk = None
        if searched is not None:
            searched_chunk = functools.partial(
                _search_chunk, scenario, *searched, step=step, stride=stride
            )
        return [(chunk_bounds(runs, workers, chunk_size), lambda: searched_chunk)]
    if iqc_runs == 0:
        return [(chunk_bounds(runs, workers, chunk_size), lambda: chunk)]
    iqc_chunk = _iqc_chunk_maker(scenario, chunk, analysis, cancel, held, step)
    if analysis is not None and not callable(analysis):
        # Known already: every chunk drives its share of the runs with it (the IQC runs
        # are the first ones), in one schedule. Two phases would leave a worker idle
        # while the last chunk of the first phase runs.
        driven = iqc_chunk()
        return [(chunk_bounds(runs, workers, chunk_size), lambda: driven)]
    others = chunk_bounds(runs - iqc_runs, workers, chunk_size)
    others = [(a + iqc_runs, b + iqc_runs) for a, b in others]
    largest = max((b - a for a, b in others), default=FIRST_CHUNK)
    return [
        (others, lambda: chunk),
        (chunk_bounds(iqc_runs, workers, largest, first=largest), iqc_chunk),
    ]


def _iqc_chunk_maker(scenario, chunk, analysis, cancel, held, step):
    """The ``make_chunk`` of the worst-case runs driven by the IQC analysis's worst-case gust:
    ``chunk`` with that gust (None if the study was cancelled while the analysis ran).

    Without the analysis at hand, the runs driven by its worst case come last, so that the
    others start at once while it is computed: in a thread started here (``analysis`` None),
    or by ``analysis()``."""
    pending = Pending(analyze, scenario) if analysis is None else None

    def iqc_chunk():
        if pending is not None:
            found = pending.result(cancel)
        else:
            found = analysis() if callable(analysis) else analysis
        if found is None:
            return None  # cancelled while the analysis ran
        signal = iqc_forces(found, scenario, step)
        if signal is not None and mirrored(scenario, found):
            signal = signal * np.array([1.0, -1.0])
        held["iqc"] = signal
        return functools.partial(chunk, iqc_signal=signal)

    return iqc_chunk


def mirrored(scenario, analysis) -> bool:
    """Whether the analysis is of the mirror image of the observed follower's path (a star's
    or a V's far-side follower is analysed on the other side, :meth:`Scenario.reduced`): its
    worst-case gust then drives the follower after the reflection y -> -y."""
    return path_reflection(scenario, getattr(analysis, "analysed", None)) == -1


def iqc_forces(analysis, scenario, step: float):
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
        model=linearized(scenario),
    )
    return member_samples(members, scenario)


def _search_chunk(scenario, delays, deltas, start, stop, *, step, stride):
    began = time.perf_counter()
    delays = delays[start:stop]
    deltas = tuple(d.take(slice(start, stop)) for d in deltas)
    forces, prediction = member_gusts(scenario, deltas, delays, step, hold=step)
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
        forces, prediction = member_gusts(scenario, deltas, delays, step)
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
    :func:`.assembly.assembled`: ``draws = (delays, deltas, gusts)`` what they drew,
    ``driven = (forces, kind, prediction)`` the gusts that drive them."""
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
