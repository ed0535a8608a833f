"""The dashboard's on-demand jobs: the sensitivities, the worst case and the replay of a run,
and the design, each in its own thread; a mixin of
:class:`~lfexplorer.dashboard.scheduler.Scheduler`.
"""

from __future__ import annotations

import threading
import time

from ..background import JobCancelled, JobFailed
from ..design import design
from ..formation import ALL_FIELDS, Scenario
from ..sensitivities import sensitivity
from .jobs import (
    start_worst_case,
)
from .names import DESIGN_FIELDS, LOG
from .summary import (
    _finite_gamma,
    _worst_text,
)


class OnDemand:
    """The jobs a user asks for (buttons), started and cancelled by the dashboard's views."""

    # Sensitivities ---------------------------------------------------------------------------
    def compute_sensitivities(self):
        """Certify every field a step either side of the current values
        (:func:`lfexplorer.sensitivity`, on ``n_jobs`` processes, through the cache), in the
        background; ``sensitivities`` shows the result if the values have not changed since."""
        try:
            scenario = self.scenario()
        except (TypeError, ValueError) as error:
            self.param.update(sensitivity_state="failed", sensitivity_message=str(error))
            return
        with self._lock:
            if self.sensitivity_state == "running":
                return
            generation = self.generation
            self.param.update(
                sensitivities=None,
                sensitivity_state="running",
                sensitivity_message="certifying every field a step either side ...",
            )
        self._background(self._run_sensitivities, scenario, generation)

    def _run_sensitivities(self, scenario: Scenario, generation: int):
        started = time.perf_counter()

        def progress(done, total):
            self._publish(
                generation,
                sensitivity_message=f"{done} of {total} bounds certified "
                f"({time.perf_counter() - started:.0f} s)",
            )

        try:
            found = sensitivity(scenario, cache=self.cache, n_jobs=self.n_jobs, progress=progress)
        except Exception as error:  # noqa: BLE001 (shown, never a trace in the UI)
            LOG.exception("sensitivities failed")
            self._publish(
                generation,
                sensitivity_state="failed",
                sensitivity_message=f"the sensitivities failed: {type(error).__name__}: {error}",
            )
            return
        self._publish(
            generation,
            sensitivities=found,
            sensitivity_state="finished" if found.status == "complete" else "failed",
            sensitivity_message=found.message,
        )

    def _child_result(self, job, generation: int):
        """What the child-process ``job`` returns, cancelled with the generation (None if
        cancelled, failed or already superseded)."""
        with self._lock:
            if not self._current(generation):
                job.cancel()
                return None
            self._warm_jobs.append(job)
        try:
            return job.result()
        except (JobCancelled, JobFailed):
            return None

    # The worst case, replayed -----------------------------------------------------------------
    def replay_run(self, run: int) -> bool:
        """Show run ``run`` of the current study in the worst-case view (in a thread: it is
        simulated again, about 0.1 s; of several quick requests the last one is shown).
        Returns False if the study has no such run."""
        with self._lock:
            study, generation = self.study, self.generation
            if study is None or run not in set(study.run_index.tolist()):
                return False
            self._replay_requests += 1
            request = self._replay_requests
        self._background(self._show_run, study, int(run), generation, request)
        return True

    def show_worst_case(self):
        """Show the worst member found again (after a run was picked)."""
        with self._lock:
            found = self.worst_case
            self._replay_chosen = False
            self._replay_requests += 1  # a replay still being computed is not shown
            if found is not None:
                self.param.update(
                    replay=found.replay,
                    replay_message=_worst_text(found, _finite_gamma(self.analysis)),
                )

    def _show_run(self, study, run: int, generation: int, request: int = 0):
        """Replay ``run`` of ``study``; ``request`` > 0: picked by the user (shown if it is
        still the latest request), 0: the study's worst run shown until the worst member
        found arrives."""
        chosen = request > 0
        try:
            shown = study.replay(run, bound=_finite_gamma(self.analysis))
        except Exception as error:  # noqa: BLE001 (shown, never raised into the server)
            self._publish(generation, replay_message=f"the replay of run {run} failed: {error}")
            return
        worst = " (its largest deviation)" if run == study.worst_run else ""
        text = (
            f"Run {run} of the study{worst}: {study.gusts}. ||δE(T)|| = {shown.final:.4f} m "
            "on the nonlinear vehicles."
        )
        with self._lock:
            # The study's worst run is shown only until the worst member found arrives.
            automatic_late = not chosen and (self._replay_chosen or self.worst_case is not None)
            superseded = chosen and request != self._replay_requests
            if not self._current(generation) or automatic_late or superseded:
                return
            self._replay_chosen = self._replay_chosen or chosen
            self.param.update(replay=shown, replay_message=text)

    def _run_worst_case(self, generation: int):
        """The worst member found by the member search, once the bound and the study are done
        (seconds in a niced child process, stored in the cache)."""
        analysis = self.analysis
        if self.worst_case is not None or analysis is None:
            return
        found = self.cache.cached_worst_case(analysis.scenario)
        if found is None:
            found = self._child_result(start_worst_case(self.cache, analysis), generation)
        if found is None:
            return
        with self._lock:
            if not self._current(generation):
                return
            values = {"worst_case": found}
            if not self._replay_chosen:
                values.update(
                    replay=found.replay,
                    replay_message=_worst_text(found, _finite_gamma(self.analysis)),
                )
            self.param.update(**values)

    # Design ----------------------------------------------------------------------------------
    def compute_design(self, *, time_budget: float = 120.0, runs: int = 200):
        """Find the gains of :data:`DESIGN_FIELDS` with the lowest certified drift under the
        actuator and robustness constraints (:func:`lfexplorer.design`), in the background;
        progress in ``design_history`` and ``design_message``; when it ends the sliders move
        to the design (a new generation). Moving a slider meanwhile cancels it."""
        with self._lock:  # the values and their key together: a move meanwhile cancels it
            try:
                scenario = self.scenario()
            except (TypeError, ValueError) as error:
                self.param.update(design_state="failed", design_message=str(error))
                return
            if self.design_state == "running":
                return
            self._design_key = self._key
            self._design_cancel = cancel = threading.Event()
            self.param.update(
                design=None,
                design_state="running",
                design_history=[],
                design_message="certifying the start and its constraints ...",
            )
        self._background(self._run_design, scenario, cancel, time_budget, runs)

    def cancel_design(self):
        """Stop the running design after its current poll (the best design so far is kept)."""
        self._design_cancel.set()

    def _run_design(self, scenario, cancel, time_budget, runs):
        started = time.perf_counter()
        history = []

        def progress(iteration, drift, message):
            history.append((iteration, drift))
            self.param.update(
                design_history=list(history),
                design_message=f"{message}: certified drift {drift:.4f} m "
                f"({time.perf_counter() - started:.0f} s)",
            )

        try:
            found = design(
                scenario,
                over=DESIGN_FIELDS,
                time_budget=time_budget,
                runs=runs,
                n_jobs=self.n_jobs,
                cache=self.cache,
                progress=progress,
                cancel=cancel,
            )
        except Exception as error:  # noqa: BLE001 (shown, never a trace in the UI)
            LOG.exception("the design failed")
            self.param.update(
                design_state="failed",
                design_message=f"the design failed: {type(error).__name__}: {error}",
            )
            return
        if self._closed:
            return
        state = "cancelled" if found.status == "cancelled" or cancel.is_set() else "finished"
        if found.status in ("no bound", "infeasible start"):
            state = "failed"
        message = found.message
        if state == "cancelled" and found.status != "cancelled":  # cancelled at its very end
            message = f"cancelled (the values changed): {message}"
        with self._lock:
            unchanged = self._key == self._design_key and not cancel.is_set()
            move = state == "finished" and unchanged and found.scenario != scenario
            if move:  # the new values' first bound: the design's own certificate
                self._last_exact = found.analysis
                self._design_moving = True
            self.param.update(design=found, design_state=state, design_message=message)
        if move:
            try:  # one update: one new generation
                self.param.update(
                    **{ALL_FIELDS[name].parameter: value for name, value in found.values.items()}
                )
            finally:
                self._design_moving = False
