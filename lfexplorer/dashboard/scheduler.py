"""The dashboard's scheduler: which job runs when, in which thread or process, and which
result it may publish (see :class:`Scheduler`; the parameters are in
:mod:`lfexplorer.dashboard.state`).
"""

from __future__ import annotations

import functools
import math
import threading
import time

from .._validation import worker_count
from ..background import JobCancelled, JobFailed
from ..formation import ALL_FIELDS, FormationAnalysis, Scenario
from ..montecarlo import FIRST_CHUNK
from .jobs import (
    QUICK_EVALUATIONS,
    QUICK_VEHICLES,
    STUDY_NICENESS,
    start_actuators,
    start_quick,
    start_warm,
    warm_source,
)
from .names import CHOICE_NAMES, LOG, NUMBER_PARAMETERS
from .ondemand import OnDemand
from .prefetch import Prefetch
from .summary import (
    dashboard_message,
    quick_message,
    running_message,
    values_text,
)

#: The shortest time between two partial studies shown while a study runs [s].
PARTIAL_STUDY_SECONDS = 4.0


def _changes(old: tuple, new: tuple) -> str:
    """``name old -> new`` for each entry of a restart key that changed."""
    names = (*ALL_FIELDS, *CHOICE_NAMES, "runs", "seed")
    moved = [f"{n} {a} -> {b}" for n, a, b in zip(names, old, new, strict=True) if a != b]
    return ", ".join(moved) or "none"


class Scheduler(OnDemand, Prefetch):
    """The dashboard's jobs, for :class:`~lfexplorer.dashboard.state.DashboardState` (a mixin
    of it: the state's parameters are its inputs and outputs). A restart starts a generation: the
    bound (stored, provisional, then exact in a child process), the Monte-Carlo study in
    worker processes, and the neighbours prefetched into the cache; the on-demand jobs
    (sensitivities, worst case, design, replays) run in their own threads. A result reaches the
    parameters only while its generation is current."""

    def restart(self):
        """Start a new generation: drop stale work, show what is known, compute the rest.

        Nothing happens if the values did not really change (widgets may send a value back
        rounded to their step, e.g. 0.30000000000000004 for 0.3)."""
        if self._closed:
            return
        key = tuple(round(float(getattr(self, name)), 9) for name in NUMBER_PARAMETERS)
        key += (*(getattr(self, name) for name in CHOICE_NAMES), self.runs, self.seed)
        if key == self._key:
            return
        if self._key is not None:
            numbers = len(ALL_FIELDS)
            changed = [
                name
                for name, old, new in zip(
                    ALL_FIELDS, self._key[:numbers], key[:numbers], strict=True
                )
                if old != new
            ]
            if changed:
                self.moved = changed[0]
            changes = _changes(self._key, key)
            LOG.info("values changed: %s (generation %d)", changes, self.generation + 1)
        with self._lock:
            self._key = key
            if self.design_state == "running" and not self._design_moving:
                self._design_cancel.set()  # the values it started from are gone
            self._cancel.set()
            self._cancel = cancel = threading.Event()
            self._replay_chosen = False
            self.generation += 1
            generation = self.generation
            self._stale.extend(self._held)
            self._held = []
            warm, self._warm_jobs = self._warm_jobs, []
            self._reset_display()
        for job in warm:
            job.cancel()
        try:
            scenario = self.scenario()
        except (TypeError, ValueError) as error:
            self._release_stale()
            self.param.update(
                error=str(error),
                analysis=None,
                provisional=None,
                study=None,
                analysis_state="failed",
                mc_state="idle",
                analysis_running=False,
                mc_running=False,
                analysis_message="",
                mc_message="",
                prefetching="",
            )
            return
        self._started = time.perf_counter()
        self.param.update(
            error="",
            analysis=None,  # a bound of other values must never be shown as this one's
            provisional=None,
            analysis_state="running",
            analysis_running=True,
            mc_state="running",
            mc_running=True,
            study=None,
            mc_done=0,
            mc_total=self.runs,
            first_bound_seconds=math.nan,
            waited_seconds=math.nan,
            analysis_message="looking for a stored bound of these values ...",
            mc_message=f"running: 0 of {self.runs} runs",
            prefetching="",
        )
        # The stored bounds are read off the slider's thread (one file per follower).
        self._background(self._refresh_followers)
        self._background(self._run_analysis, scenario, generation)
        self._background(self._run_study, scenario, generation, cancel)

    @staticmethod
    def _background(function, *args):
        """Run ``function(*args)`` in a daemon thread: a server that stops never waits for
        it (its child processes are stopped with the server)."""
        thread = threading.Thread(target=function, args=args, name="lfexplorer-dashboard")
        thread.daemon = True
        thread.start()

    def _release_stale(self):
        """Let go of the superseded generations' jobs (after the new one took what it needs,
        so that a neighbour being prefetched for exactly the new values goes on)."""
        with self._lock:
            stale, self._stale = self._stale, []
        for scenario, job in stale:
            self._board.release(scenario, job)

    def _publish(self, generation: int, **values) -> bool:
        """Show ``values`` if ``generation`` is still the current one (checked and shown
        under the lock that a new generation takes, so a stale result can never land after
        the new generation has reset the display). Returns whether they were shown."""
        with self._lock:
            if not self._current(generation):
                return False
            self.param.update(**values)
            return True

    def _current(self, generation: int) -> bool:
        return generation == self.generation and not self._closed

    def _elapsed(self) -> float:
        return time.perf_counter() - self._started

    # Rotor commands --------------------------------------------------------------------------
    def _run_actuators(self, generation: int):
        """The guaranteed rotor-command peak of the shown analysis, once the bound and the
        study are done (seconds in a niced child process, stored in the cache: a value seen
        before is shown at once by :meth:`_finish_analysis`)."""
        analysis = self.analysis
        if self.actuators is not None or analysis is None or not math.isfinite(analysis.gamma):
            return
        if analysis.delay_model != "shift":
            return
        found = self._child_result(start_actuators(self.cache, analysis), generation)
        if found is not None:
            self._publish(generation, actuators=found)

    # The bound -------------------------------------------------------------------------------
    def _run_analysis(self, scenario: Scenario, generation: int):
        try:
            stored = self.cache.cached_analysis(scenario)
            if stored is not None:
                self._release_stale()
                self._finish_analysis(stored, generation, note="(stored result)")
                return
            running = self._board.running(scenario)
            # The warm start first: the stored containing sets are looked up (0.16 s) while
            # it runs; whichever bound is lower is shown.
            warm = None if running else self._start_warm(scenario, generation)
            nested = self.cache.nested(scenario)
            if not self._current(generation):
                return
            if nested is not None and nested.bounded:
                if warm is not None:  # the containing set's bound is there at once
                    warm.cancel()
                with self._lock:
                    if self.provisional is None or nested.gamma < self.provisional.gamma:
                        self.param.update(
                            provisional=nested,
                            first_bound_seconds=self._elapsed(),
                            analysis_message=f"{nested.message}; the exact bound of these "
                            "values is being computed",
                        )
            elif not running:
                self.analysis_message = running_message(scenario)
                if warm is not None:
                    self.analysis_message = (
                        "running: a bound of these values from the previous values' "
                        "certificate (re-certified), then the exact one"
                    )
                else:
                    warm = self._start_quick(scenario, generation)
                    if warm is not None:
                        self.analysis_message = quick_message(scenario)
                if warm is not None:
                    self._release_stale()  # none of them analyses these values
                    # The warm start (or the quick pass) first, alone with the study: a valid
                    # bound soonest.
                    while not warm.done() and self._current(generation):
                        time.sleep(0.05)
                    if not self._current(generation):
                        return
            else:
                self.analysis_message = running_message(scenario)
            job = self._board.acquire(scenario)
            with self._lock:
                current = self._current(generation)
                if current:
                    self._held.append((scenario, job))
            self._release_stale()
            if not current:
                self._board.release(scenario, job)
                return
            result = job.result()
        except JobCancelled:
            return
        except (JobFailed, Exception) as error:  # noqa: BLE001 (shown, never a traceback)
            if self._publish(
                generation,
                analysis=None,
                analysis_state="failed",
                analysis_running=False,
                waited_seconds=self._elapsed(),
                analysis_message=f"analysis failed: {error}",
            ):
                self._maybe_idle(generation)
            return
        self._finish_analysis(result, generation)

    def _start_warm(self, scenario: Scenario, generation: int):
        """Analyse ``scenario`` from the last exact analysis's multipliers if they fit: a valid
        bound for these values, sooner than the exact (cold) one. Returns the job or None."""
        previous = self._last_exact
        if warm_source(previous, scenario) is None:
            return None
        origin = f"from the certificate of {values_text(previous.scenario)}"
        return self._start_provisional(
            lambda: start_warm(scenario, previous), origin, "from a warm start", generation
        )

    def _start_quick(self, scenario: Scenario, generation: int):
        """A quick first pass (a small optimizer budget, no gap proof) for a path of
        :data:`~lfexplorer.dashboard.jobs.QUICK_VEHICLES` vehicles or more, whose exact
        analysis takes minutes. Returns the job or None (a shorter path)."""
        if scenario.reduced().vehicles < QUICK_VEHICLES:
            return None
        origin = (
            f"a quick first pass: {QUICK_EVALUATIONS} multiplier evaluations, its gap not proven"
        )
        return self._start_provisional(
            lambda: start_quick(scenario), origin, "a quick first pass", generation
        )

    def _start_provisional(self, start, origin: str, kind: str, generation: int):
        """The job ``start()`` for ``generation`` (None if it is no longer current), whose
        bound is shown as provisional when it lands (:meth:`_run_warm`)."""
        with self._lock:
            if not self._current(generation):
                return None
            job = start()
            self._warm_jobs.append(job)
        self._background(self._run_warm, job, origin, kind, generation)
        return job

    def _run_warm(self, job, origin: str, kind: str, generation: int):
        """Show the result of a warm start or quick pass ``job`` as the provisional bound if
        it is the best so far; ``origin`` says in the message where it comes from, ``kind``
        in the summary."""
        try:
            result = job.result()
        except (JobCancelled, JobFailed):
            return  # superseded, or the multipliers did not fit: the exact analysis decides
        if not math.isfinite(result.gamma):  # no verified bound from there
            return
        with self._lock:
            if not self._current(generation) or self.analysis_state != "running":
                return
            if self.provisional is not None and self.provisional.gamma <= result.gamma:
                return
            first = self.first_bound_seconds
            self._provisional_kind = kind
            self.param.update(
                provisional=result,
                first_bound_seconds=self._elapsed() if math.isnan(first) else first,
                analysis_message=(
                    f"valid for these values ({origin}): {dashboard_message(result)}; "
                    "the exact bound of these values is being computed"
                ),
            )
        LOG.info(
            "generation %d: provisional bound %.6g m shown after %.2f s",
            generation,
            result.gamma,
            self._elapsed(),
        )

    def _finish_analysis(self, result, generation: int, *, note: str = ""):
        waited = self._elapsed()
        first = self.first_bound_seconds
        warm = self.provisional
        if (
            isinstance(warm, FormationAnalysis)
            and warm.scenario == result.scenario
            and warm.gamma < result.gamma
        ):
            note = (
                f"{note} (the warm start certified {warm.gamma:.6g} m for these values, also valid)"
            ).strip()
        if not self._publish(
            generation,
            analysis=result,
            provisional=None,
            analysis_state="finished",
            analysis_running=False,
            waited_seconds=waited,
            first_bound_seconds=waited if math.isnan(first) else first,
            analysis_message=f"{dashboard_message(result)} {note}".strip(),
        ):
            return
        self._last_exact = result
        stored = self.cache.cached_actuator_peak(result.scenario)
        if stored is not None:
            self._publish(generation, actuators=stored)
        self._refresh_followers()
        LOG.info(
            "generation %d: bound %.6g m shown after %.2f s %s",
            generation,
            result.gamma,
            self._elapsed(),
            note,
        )
        self._refresh_trend()
        self._maybe_idle(generation)

    def _analysis_of(self, generation: int, cancel: threading.Event):
        """The exact analysis of ``generation`` once finished (None if superseded or failed)."""
        while not cancel.is_set():
            with self._lock:
                if not self._current(generation):
                    return None
                if self.analysis_state == "finished":
                    return self.analysis
                if self.analysis_state == "failed":
                    return None
            cancel.wait(0.1)
        return None

    # The Monte-Carlo study -------------------------------------------------------------------
    def _run_study(self, scenario: Scenario, generation: int, cancel: threading.Event):
        """Run the Monte-Carlo study of ``scenario`` for ``generation`` (its progress and
        partial studies shown while it runs) and show its result; ``cancel`` stops it."""
        if not self._current(generation):
            return
        progress, partial = self._study_callbacks(generation)
        if self.cache.study_in_progress(scenario, runs=self.runs, seed=self.seed):
            self._publish(
                generation,
                mc_message=(
                    "running: the same study is running for another session (or since the "
                    "server started); its runs appear when it finishes"
                ),
            )
        try:
            with self._study_lock:
                if not self._current(generation):
                    return
                result = self._computed_study(scenario, generation, cancel, progress, partial)
        except Exception as error:  # noqa: BLE001
            self._publish(
                generation,
                mc_state="failed",
                mc_running=False,
                mc_message=f"Monte-Carlo failed: {error}",
            )
            return
        self._finish_study(result, generation, cancel)

    def _study_callbacks(self, generation: int):
        """``(progress, partial)``: the study's ``progress(done, total)``, which shows the
        runs done, and ``on_partial(result)``, which shows a partial study at most every
        :data:`PARTIAL_STUDY_SECONDS` (the message says how far it is meanwhile)."""

        def progress(done, total):
            self._publish(
                generation,
                mc_done=done,
                mc_total=total,
                mc_message=f"running: {done} of {total} runs",
            )

        began = time.perf_counter()
        shown = [-math.inf]  # when a partial study was last published

        def partial(result):
            message = (
                f"running: {result.runs} of {self.runs} runs, largest deviation so far "
                f"{result.lower_bound:.4g} m"
            )
            # Every published study redraws the plots in each browser: the first once it has
            # first_cloud runs (or after PARTIAL_STUDY_SECONDS), then at most one per
            # PARTIAL_STUDY_SECONDS (the message says how far it is meanwhile).
            now = time.perf_counter()
            if math.isinf(shown[0]):
                due = result.runs >= min(self.first_cloud, self.runs)
                due = due or now - began >= PARTIAL_STUDY_SECONDS
            else:
                due = now - shown[0] >= PARTIAL_STUDY_SECONDS
            if not due:
                self._publish(generation, mc_message=message)
            elif self._publish(generation, study=result, mc_message=message):
                shown[0] = now

        return progress, partial

    def _computed_study(self, scenario: Scenario, generation: int, cancel, progress, partial):
        """The study of ``scenario`` from the cache (run in worker processes unless stored),
        with the callbacks of :meth:`_study_callbacks`."""
        return self.cache.study(
            scenario,
            runs=self.runs,
            seed=self.seed,
            n_jobs=self.n_jobs,
            progress=progress,
            cancel=cancel,
            # A chunk costs about 1.5 ms a run alone, 3-5 times that beside an analysis
            # (the workers are niced): 4-5 chunks after the two first ones, none above
            # 400 runs (a superseded study stops between chunks: within about 2 s).
            chunk_size=min(400, max(100, math.ceil(self.runs / 5))),
            on_partial=partial,
            # The worst-case runs take the stored analysis, or the one this state is
            # computing anyway (in a child process), never a second one in this
            # server's process.
            analysis=self.cache.cached_analysis(scenario)
            or functools.partial(self._analysis_of, generation, cancel),
            worker_niceness=STUDY_NICENESS,
        )

    def _finish_study(self, result, generation: int, cancel: threading.Event):
        """Show the finished (or cancelled, or incomplete) study ``result`` of ``generation``,
        then its worst run's replay unless one is shown already."""
        # "incomplete": worker processes died and some runs are missing (the message says
        # how many): a failure of this study, not a cancellation.
        state = {"complete": "finished", "cancelled": "cancelled"}.get(result.status, "failed")
        message = result.message
        if state == "cancelled" and not cancel.is_set():  # stopped by a failed analysis
            state = "failed"
            message = f"the worst-case runs need the IQC analysis, which failed; {message}"
        # Superseded: never shown (and not stored, since it was cancelled).
        chunks = " ".join(f"{seconds:.2f}" for seconds in result.chunk_elapsed)
        LOG.info(
            "generation %d: study %s after %.2f s (%s)",
            generation,
            state,
            self._elapsed(),
            f"chunks of {result.chunk_size} runs took {chunks} s in the workers"
            if chunks
            else "no chunk ran",
        )
        if not self._publish(
            generation,
            study=result,
            mc_done=result.runs,
            mc_state=state,
            mc_running=False,
            mc_message=f"{state}: {message}",
        ):
            return
        if result.runs and self.worst_case is None and not self._replay_chosen:
            self._show_run(result, result.worst_run, generation)
        self._maybe_idle(generation)

    @property
    def first_cloud(self) -> int:
        """Runs of the first partial study shown: every worker's first chunk. The chunks that
        come in together are drawn once, not a cloud of 100 then one of 200 runs (each
        published study redraws every plot in each browser)."""
        return worker_count(self.n_jobs) * FIRST_CHUNK

    # Idle work -------------------------------------------------------------------------------
    def _maybe_idle(self, generation: int):
        if self._current(generation) and not (self.analysis_running or self.mc_running):
            self._background(self._idle, generation)

    def _idle(self, generation: int):
        """Once the bound and the study are done: the rotor-command peak, then (if enabled)
        the neighbours."""
        self._background(self._run_worst_case, generation)
        self._background(self._run_actuators, generation)  # beside the prefetch: it can take
        if self._prefetch_enabled:  # minutes on a long chain
            self._prefetch(generation)

    # Lifecycle -------------------------------------------------------------------------------
    def wait(self, timeout: float = 120.0) -> bool:
        """Block until the current generation's bound and study are done (tests, scripts)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not (self.analysis_running or self.mc_running):
                return True
            time.sleep(0.05)
        return False

    def wait_idle(self, timeout: float = 600.0) -> bool:
        """Block until the neighbours are analysed too (benchmarks)."""
        deadline = time.monotonic() + timeout
        if not self.wait(timeout):
            return False
        time.sleep(0.2)
        while time.monotonic() < deadline:
            if not self.prefetching and all(self.cache.has_analysis(s) for s in self.neighbours()):
                return True
            time.sleep(0.1)
        return False

    def close(self):
        """Stop running work (the session ended): cancel the study, release the analyses."""
        self._closed = True
        self._cancel.set()
        self._design_cancel.set()
        with self._lock:
            self._stale.extend(self._held)
            self._held = []
            warm, self._warm_jobs = self._warm_jobs, []
        for job in warm:
            job.cancel()
        self._release_stale()
