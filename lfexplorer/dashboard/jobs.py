"""Analyses in child processes, shared by every session of a server (no Panel import).

:class:`JobBoard` holds at most one running job per scenario: a second session (or the
neighbour prefetcher) asking for a scenario already being analysed joins that job instead of
starting another, and a job is stopped only when the last session holding it lets go.
Results land in the :class:`~lfexplorer.cache.ResultCache`, which every session reads.
"""

from __future__ import annotations

import math
import threading

import joblib

from .. import background
from ..cache import ResultCache, canonical, shared_cache, start_multipliers

#: Niceness of the server's analyses: the server and the browser on the same machine keep
#: the CPU they need to answer at once.
NICENESS = 10
#: Niceness of the Monte-Carlo workers, above the analyses': while both run (a gain moved,
#: nothing stored), the guaranteed bound takes about three quarters of the core it shares
#: with a worker (Linux weights nice 10 against 15 about 3:1), the study the rest.
STUDY_NICENESS = 15
#: Optimizer evaluations of a warm start's re-certification (0: one gamma search at the
#: previous multipliers; a slider step away they certify as tight as after five evaluations,
#: measured on the paper's pair: K_v, d_ref and T steps to 1e-9).
WARM_EVALUATIONS = 0
#: Relative accuracy of its gamma searches: the analysis's (a bound 2e-5 m looser than at
#: 1e-4 after a step on the paper's pair, 0.13 s sooner; the exact bound replaces it).
WARM_TOLERANCE = 1e-3


def _analyse_into(cache: ResultCache, scenario, n_jobs):
    return cache.analysis(scenario, n_jobs=n_jobs)


def _warm_analysis(scenario, previous):
    from ..bounds import analyze  # noqa: PLC0415 (the fork server has it imported)
    from ..formation import recertify  # noqa: PLC0415

    # A provisional bound, replaced by the exact analysis: the previous certificate's
    # multipliers re-certified for these values (about a second on the paper's pair), or,
    # where they certify nothing here, an analysis started from them (its gap not proven).
    try:
        found = recertify(
            previous, scenario, tolerance=WARM_TOLERANCE, evaluations=WARM_EVALUATIONS
        )
    except ValueError:
        found = None
    if found is not None and math.isfinite(found.gamma):
        return found
    return analyze(scenario, initial_multipliers=warm_source(previous, scenario), prove_gap=False)


#: Multiplier evaluations of the quick first pass of a long path (:func:`start_quick`).
QUICK_EVALUATIONS = 10
#: Paths from this many vehicles on get the quick first pass when nothing else gives a bound
#: soon (the chains of six to ten take 1.5 to 6 minutes exactly).
QUICK_VEHICLES = 6


def _quick_analysis(scenario):
    from ..bounds import analyze  # noqa: PLC0415 (the fork server has it imported)

    return analyze(scenario, max_evaluations=QUICK_EVALUATIONS, prove_gap=False)


def start_quick(scenario) -> background.Job:
    """A job analysing ``scenario`` with a small optimizer budget and no gap proof: a valid
    bound of these values sooner than the exact analysis, and within 3 % of it on the default
    chains (measured on 2 cores, quick against exact: six vehicles 1.1256 m in 45 s against
    1.1177 m in 90 s, eight 2.0330 m in 88 s against 2.0211 m in 148 s, ten 3.7930 m in 222 s
    against 3.6943 m in 314 s). Not stored, like a warm start."""
    return background.start(
        _quick_analysis, scenario, name="lfexplorer quick analysis", niceness=NICENESS
    )


def _actuators(cache: ResultCache, analysis):
    return cache.actuator_peak(analysis.scenario, analysis=analysis)


def start_actuators(cache: ResultCache, analysis) -> background.Job:
    """A job computing the guaranteed rotor-command peak of ``analysis``'s scenario into the
    cache (:meth:`lfexplorer.ResultCache.actuator_peak`), niced like the analyses."""
    return background.start(
        _actuators, cache, analysis, name="lfexplorer rotor commands", niceness=NICENESS
    )


def _worst_case(cache: ResultCache, analysis):
    return cache.worst_case(analysis.scenario, analysis=analysis)


def start_worst_case(cache: ResultCache, analysis) -> background.Job:
    """A job finding and replaying the worst member of ``analysis``'s scenario into the cache
    (:meth:`lfexplorer.ResultCache.worst_case`), niced like the analyses."""
    return background.start(
        _worst_case, cache, analysis, name="lfexplorer worst case", niceness=NICENESS
    )


def warm_source(previous, scenario):
    """The multipliers of ``previous`` to start ``scenario``'s analysis from, or None
    (:func:`lfexplorer.cache.start_multipliers`)."""
    return start_multipliers(previous, scenario)


def start_warm(scenario, previous) -> background.Job:
    """A job bounding ``scenario`` from ``previous`` (the last exact analysis, whose
    multipliers fit: :func:`warm_source`): its certificate re-certified for these values, or an
    analysis started from its multipliers where that certifies nothing (a warm start; not
    stored: the stored bound of a scenario is its cold analysis, the number the CLI prints)."""
    return background.start(
        _warm_analysis, scenario, previous, name="lfexplorer warm analysis", niceness=NICENESS
    )


class JobBoard:
    """Running analyses by scenario, with reference counts.

    Parameters
    ----------
    cache : ResultCache
    """

    def __init__(self, cache: ResultCache):
        self.cache = cache
        self._lock = threading.Lock()
        self._jobs: dict[str, tuple[background.Job, int]] = {}

    @staticmethod
    def key(scenario) -> str:
        return joblib.hash(canonical(scenario))

    def acquire(self, scenario, *, n_jobs: int | None = None) -> background.Job:
        """The running job analysing ``scenario``, started if there is none."""
        key = self.key(scenario)
        with self._lock:
            held = self._jobs.get(key)
            if held is not None and not held[0].done():
                self._jobs[key] = (held[0], held[1] + 1)
                return held[0]
            job = background.start(
                _analyse_into,
                self.cache,
                scenario,
                n_jobs,
                name="lfexplorer analysis",
                niceness=NICENESS,
            )
            self._jobs[key] = (job, 1)
            return job

    def running(self, scenario) -> bool:
        """Whether a job for ``scenario`` is running."""
        with self._lock:
            held = self._jobs.get(self.key(scenario))
            return held is not None and not held[0].done()

    def release(self, scenario, job: background.Job):
        """Let go of ``job``; the last holder's release stops it if it is still running."""
        key = self.key(scenario)
        with self._lock:
            held = self._jobs.get(key)
            if held is None or held[0] is not job:
                return
            if held[1] > 1:
                self._jobs[key] = (job, held[1] - 1)
                return
            del self._jobs[key]
        job.cancel()

    def close(self):
        """Stop every job."""
        with self._lock:
            jobs = [job for job, _ in self._jobs.values()]
            self._jobs.clear()
        for job in jobs:
            job.cancel()


_boards: dict = {}
_boards_lock = threading.Lock()


def shared_board(cache: ResultCache) -> JobBoard:
    """One board per cache folder in this process."""
    with _boards_lock:
        board = _boards.get(str(cache.location))
        if board is None:
            board = _boards[str(cache.location)] = JobBoard(cache)
        return board


_warmed: set = set()


def warm_up(
    cache: ResultCache | None = None, *, runs: int = 1000, seed: int = 0, n_jobs: int | None = None
):
    """Compute the default scenario's bound and study into the cache, once per process.

    Called by ``app.py`` when the server starts (``panel serve app.py --warm`` runs it then;
    without ``--warm``, when the first session opens), so that the first page finds them
    stored or in progress. Returns at once; the work runs in the background and is shared
    with the sessions that ask for the same results meanwhile.
    """
    from ..formation import paper_scenario  # noqa: PLC0415

    cache = cache if cache is not None else shared_cache()
    with _boards_lock:
        if str(cache.location) in _warmed:
            return
        _warmed.add(str(cache.location))
    scenario = canonical(paper_scenario())

    def work():
        if not cache.has_analysis(scenario):
            board = shared_board(cache)
            job = board.acquire(scenario)
            try:
                job.result()
            except (background.JobCancelled, background.JobFailed):
                pass
            finally:
                board.release(scenario, job)
        cache.study(
            scenario,
            runs=runs,
            seed=seed,
            n_jobs=n_jobs,
            analysis=cache.cached_analysis(scenario),  # None: computed here after all
            worker_niceness=STUDY_NICENESS,
        )

    threading.Thread(target=work, name="lfexplorer-warm-up", daemon=True).start()
