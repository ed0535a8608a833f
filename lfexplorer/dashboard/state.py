"""The dashboard's state: scenario parameters, run settings and results (no Panel import).

A change of any scenario parameter (or of the run settings) starts a new *generation*:

1. The bound. A stored analysis of these exact values (the shared
   :class:`~lfexplorer.cache.ResultCache`) is shown at once. Otherwise the smallest stored
   bound of a *containing* set (larger b or tau_max, :mod:`lfexplorer.formation.nested`) is
   shown at once as ``provisional`` — a guarantee for the values shown, labelled with the set
   it comes from. Otherwise the last exact analysis shown is re-certified for these values
   (:func:`lfexplorer.formation.analysis.recertify`: its multipliers, a verified bound of these
   values in about a second on the paper's pair, shown as ``provisional`` too). Then the
   exact analysis runs in a child process (:mod:`lfexplorer.dashboard.jobs`); every job is
   stopped as soon as the values move on.
2. The Monte-Carlo study runs in worker processes and shows its runs as chunks arrive; a
   superseded study is cancelled between chunks and never shown.
3. When both are done, the neighbours of the slider positions (one step either way) are
   analysed in the background into the cache, so that the next step is answered at once.

A result is only stored in the state if its generation is still the current one, so a stale
result never overwrites a newer one.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import threading
import time

import param

from .._validation import worker_count
from ..background import JobCancelled, JobFailed
from ..cache import ResultCache, canonical, shared_cache
from ..design import design
from ..engine import Interface, rendered
from ..formation.analysis import FormationAnalysis
from ..formation.fields import (
    ADVANCED_FIELDS,
    ALL_FIELDS,
    FIELDS,
    FORMATION_CHOICES,
    FORMATION_FIELDS,
    expected_seconds,
    field_value,
    quick_seconds,
    replace_fields,
)
from ..formation.nested import NestedBound
from ..formation.scenario import Scenario, paper_scenario
from ..montecarlo import DEFAULT_DISTURBANCE, FIRST_CHUNK, GUST_WORDS, BoundCheck
from ..sensitivities import sensitivity
from .jobs import (
    QUICK_EVALUATIONS,
    QUICK_VEHICLES,
    STUDY_NICENESS,
    shared_board,
    start_actuators,
    start_quick,
    start_warm,
    start_worst_case,
    warm_source,
)

#: Steps either side of the current value drawn in the bound-vs-parameter plot.
TREND_STEPS = 10
#: What the status fields can say.
ANALYSIS_STATES = ("idle", "running", "finished", "failed")
MC_STATES = ("idle", "running", "finished", "cancelled", "failed")
DESIGN_STATES = ("idle", "running", "finished", "cancelled", "failed")
#: The fields the dashboard's design moves (its sliders and advanced sliders).
DESIGN_FIELDS = ("k_v", "k_omega", "controller.velocity", "controller.velocity_integral")


LOG = logging.getLogger("lfexplorer.dashboard")

#: The shortest time between two partial studies shown while a study runs [s].
PARTIAL_STUDY_SECONDS = 4.0


def _offered(name: str) -> tuple[float, float]:
    """The range the dashboard offers for a numeric field (the registry's)."""
    return FIELDS[name].low, FIELDS[name].high


def _defaults() -> Scenario:
    return paper_scenario()


#: The dashboard's parameter of each advanced field (``controller_velocity`` for
#: ``controller.velocity``).
ADVANCED_PARAMETERS = {field.parameter: name for name, field in ADVANCED_FIELDS.items()}


def _advanced(name: str) -> param.Number:
    """The dashboard parameter of advanced field ``name``: the paper's value, the offered
    range."""
    field = ADVANCED_FIELDS[name]
    return param.Number(
        field_value(_defaults(), name), bounds=(field.low, field.high), doc=field.label
    )


def dashboard_message(outcome) -> str:
    """An outcome's message with its remedies in the words of the dashboard (what it offers:
    the sliders, or the command line for what it does not), from the one table
    :data:`lfexplorer.engine.remedies.WORDS`."""
    return rendered(outcome.message, outcome.remedies, Interface.DASHBOARD)


#: The numeric parameters of the restart key (the sliders', then the advanced ones), in the
#: order of :data:`~lfexplorer.formation.fields.ALL_FIELDS`.
NUMBER_PARAMETERS = (*FIELDS, *ADVANCED_PARAMETERS)
#: The formation choices of the restart key, after the numeric fields.
CHOICE_NAMES = (*FORMATION_FIELDS, "observed")


class DashboardState(param.Parameterized):
    """Everything the dashboard shows, observable with ``param``.

    Scenario parameters are bounded numbers, the vehicle count and the topology; the
    vehicle's and the controller's parameters are the advanced numbers
    (:data:`ADVANCED_PARAMETERS`: ``controller_velocity`` is ``controller.velocity``); ``runs``
    and ``seed`` set the Monte-Carlo study.

    Results: ``analysis`` (the FormationAnalysis of the values shown, or None),
    ``provisional`` (valid for the values shown while ``analysis`` is computed: a NestedBound
    of a larger set, or an analysis of these values started from the previous values'
    multipliers; or None), ``study`` (MonteCarloResult, partial while it runs, or None),
    ``mc_done``/``mc_total`` for the progress bar, ``analysis_state``/``mc_state`` (what is
    happening, truthfully), ``waited_seconds`` (from the change to the exact bound) and
    ``trend`` (stored bounds along the parameter moved last) and ``follower_bounds`` (every
    follower's stored bound, filled in by the idle prefetcher, which analyses the other
    followers before the neighbours).

    Keywords: ``n_jobs`` (Monte-Carlo worker processes, default 2), ``cache`` (a
    ResultCache; default the shared one), ``autostart`` (start at once; False: call
    :meth:`start`, as the server does when a browser has loaded the page), ``prefetch``
    (analyse the neighbours when idle).
    """

    bound = param.Number(0.2, bounds=_offered("bound"), inclusive_bounds=(True, False))
    max_delay = param.Number(0.5, bounds=_offered("max_delay"))
    horizon = param.Number(20.0, bounds=_offered("horizon"))
    k_v = param.Number(0.5, bounds=_offered("k_v"))
    k_omega = param.Number(0.3, bounds=_offered("k_omega"))
    separation = param.Number(2.0, bounds=_offered("separation"))
    bearing_deg = param.Number(45.0, bounds=_offered("bearing_deg"))
    # The vehicle's and the controller's parameters (the "advanced" section).
    controller_velocity = _advanced("controller.velocity")
    controller_velocity_integral = _advanced("controller.velocity_integral")
    controller_attitude_bandwidth = _advanced("controller.attitude_bandwidth")
    controller_attitude_damping = _advanced("controller.attitude_damping")
    controller_yaw_rate = _advanced("controller.yaw_rate")
    controller_altitude = _advanced("controller.altitude")
    controller_climb = _advanced("controller.climb")
    vehicle_mass = _advanced("vehicle.mass")
    vehicle_inertia_xx = _advanced("vehicle.inertia_xx")
    vehicle_inertia_yy = _advanced("vehicle.inertia_yy")
    vehicle_inertia_zz = _advanced("vehicle.inertia_zz")
    vehicle_arm = _advanced("vehicle.arm")
    vehicle_yaw_moment = _advanced("vehicle.yaw_moment")
    vehicle_motor_time_constant = _advanced("vehicle.motor_time_constant")
    vehicle_drag = _advanced("vehicle.drag")
    vehicle_thrust_to_weight = _advanced("vehicle.thrust_to_weight")
    vehicles = param.Integer(2, bounds=FORMATION_CHOICES["vehicles"], doc="N, leader included")
    topology = param.Selector(default="chain", objects=list(FORMATION_CHOICES["topology"]))
    gust_model = param.Selector(
        default="flat", objects=list(FORMATION_CHOICES["gust_model"]), doc="what a gust is"
    )
    turbulence = param.Selector(
        default="light", objects=list(FORMATION_CHOICES["turbulence"]), doc="Dryden level"
    )
    wind = param.Selector(
        default="leader",
        objects=list(FORMATION_CHOICES["wind"]),
        doc="which vehicles the wind pushes",
    )
    observed = param.Integer(
        0, bounds=(0, FORMATION_CHOICES["vehicles"][1] - 1), doc="observed follower (0: the last)"
    )
    runs = param.Integer(1000, bounds=(10, 20000))
    seed = param.Integer(0, bounds=(0, 2**31 - 1))

    analysis = param.Parameter(None, doc="FormationAnalysis of the current values")
    provisional = param.Parameter(
        None, doc="NestedBound or warm-started FormationAnalysis valid for the current values"
    )
    study = param.Parameter(None, doc="MonteCarloResult (partial while running)")
    mc_done = param.Integer(0)
    mc_total = param.Integer(1)
    analysis_state = param.Selector(default="idle", objects=list(ANALYSIS_STATES))
    mc_state = param.Selector(default="idle", objects=list(MC_STATES))
    analysis_running = param.Boolean(False)
    mc_running = param.Boolean(False)
    analysis_message = param.String("")
    mc_message = param.String("")
    error = param.String("", doc="why the current values could not be analysed")
    generation = param.Integer(0)
    first_bound_seconds = param.Number(math.nan, doc="wall time until a valid bound [s]")
    waited_seconds = param.Number(math.nan, doc="wall time until the exact bound [s]")
    analysis_seconds = param.Number(math.nan, doc="alias of waited_seconds")
    moved = param.String("bound", doc="the field changed last")
    trend = param.Parameter(None, doc="(field, values, bounds) stored along `moved`")
    prefetching = param.String("", doc="what the idle prefetcher analyses")
    follower_bounds = param.Parameter(
        (), doc="each follower's stored bound [m] (nan: not analysed yet; () for a pair)"
    )
    sensitivities = param.Parameter(
        None, doc="SensitivityResult of the current values (None: not computed)"
    )
    sensitivity_state = param.Selector(default="idle", objects=list(ANALYSIS_STATES))
    sensitivity_message = param.String("")
    actuators = param.Parameter(
        None, doc="ActuatorPeak of the current values (None: not computed yet)"
    )
    replay = param.Parameter(None, doc="Replay shown in the worst-case view (None: none yet)")
    replay_message = param.String("", doc="what the worst-case view shows")
    worst_case = param.Parameter(None, doc="WorstCase of the current values (None: not yet)")
    design = param.Parameter(None, doc="DesignResult of the last design (None: none)")
    design_state = param.Selector(default="idle", objects=list(DESIGN_STATES))
    design_message = param.String("")
    design_history = param.List([], doc="(iteration, certified drift [m]) of the running design")

    def __init__(
        self,
        *,
        n_jobs: int = 2,
        autostart: bool = True,
        cache: ResultCache | None = None,
        prefetch: bool = True,
        **params,
    ):
        super().__init__(**params)
        self.n_jobs = n_jobs
        self.cache = cache if cache is not None else shared_cache()
        self._board = shared_board(self.cache)
        self._prefetch_enabled = prefetch
        self._lock = threading.RLock()
        self._followers_lock = threading.Lock()
        # One study at a time: a superseded study stops between chunks, and the next one must
        # not start on the worker pool while the old one is still shutting down its tasks.
        self._study_lock = threading.Lock()
        self._cancel = threading.Event()
        self._held: list = []  # (scenario, job) this state holds on the board
        self._warm_jobs: list = []  # warm-start analyses of the current generation
        self._last_exact = None  # the last exact analysis shown (a warm start's source)
        self._provisional_kind = "from a warm start"  # how the provisional bound was found
        self._stale: list = []  # held by superseded generations, released once superseded
        self._replay_chosen = False  # the user picked a run: the worst case does not replace it
        self._replay_requests = 0  # the runs picked so far (only the latest is shown)
        self._design_cancel = threading.Event()
        self._design_key = None  # the restart key of the values the design started from
        self._design_moving = False  # the design sets the sliders to its result
        self._key = None
        self._started = time.perf_counter()
        self._closed = False
        if autostart:
            self.start()

    # Scenario --------------------------------------------------------------------------------
    def scenario(self) -> Scenario:
        """The scenario of the current parameters (ValueError if they do not make one)."""
        values = {name: getattr(self, name) for name in (*FIELDS, *FORMATION_FIELDS)}
        values.update({name: getattr(self, p) for p, name in ADVANCED_PARAMETERS.items()})
        values["observed"] = self.observed or None  # 0: the last follower
        return canonical(replace_fields(_defaults(), values))

    def _reset_display(self):
        """Nothing of the previous values stays on show (called under the lock)."""
        self.param.update(
            analysis=None,
            provisional=None,
            study=None,
            sensitivities=None,
            sensitivity_state="idle",
            sensitivity_message="",
            actuators=None,
            replay=None,
            replay_message="",
            worst_case=None,
            analysis_running=True,
            mc_running=True,
            analysis_state="running",
            mc_state="running",
            mc_done=0,
            mc_total=self.runs,
        )

    def start(self):
        """Start the first generation (the server calls this once the page has loaded)."""
        self.restart()

    @param.depends(
        *FIELDS, *ADVANCED_PARAMETERS, *FORMATION_FIELDS, "observed", "runs", "seed", watch=True
    )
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
            analysis_seconds=math.nan,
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
                DESIGN_FIELDS,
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
            analysis_seconds=waited,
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
        if not self._current(generation):
            return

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
                result = self.cache.study(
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
        except Exception as error:  # noqa: BLE001
            self._publish(
                generation,
                mc_state="failed",
                mc_running=False,
                mc_message=f"Monte-Carlo failed: {error}",
            )
            return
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

    def neighbours(self) -> list[Scenario]:
        """The scenarios one slider step from the current values, nested fields first."""
        try:
            scenario = self.scenario()
        except (TypeError, ValueError):
            return []
        found = []
        for name, field in FIELDS.items():
            value = getattr(scenario, name)
            for sign in (1, -1):
                moved = round(value + sign * field.step, 9)
                if field.allows(moved):
                    try:
                        found.append(canonical(dataclasses.replace(scenario, **{name: moved})))
                    except ValueError:
                        continue
        return found

    def followers(self) -> list[Scenario]:
        """The current values observed at each follower 1 .. N-1 ([] for a pair; the last
        follower as ``observed=None``, the scenario the dashboard's 0 means)."""
        try:
            scenario = self.scenario()
        except (TypeError, ValueError):
            return []
        last = scenario.vehicles - 1
        if last <= 1:
            return []
        return [
            canonical(dataclasses.replace(scenario, observed=None if k == last else k))
            for k in range(1, last + 1)
        ]

    def _refresh_followers(self):
        """Every follower's stored bound (the current analysis for the observed one).

        One refresh at a time, each reading the values and the analysis when it starts: the
        last one to start is the last to publish."""
        with self._followers_lock:
            bounds = []
            current = self.analysis
            for scenario in self.followers():
                if current is not None and canonical(current.scenario) == scenario:
                    bounds.append(current.gamma)
                    continue
                stored = self.cache.cached_analysis(scenario)
                bounds.append(math.nan if stored is None else stored.gamma)
            self.follower_bounds = tuple(bounds)

    def _prefetch(self, generation: int):
        # The other followers first (the followers table), then the neighbours (the sliders).
        followers = self.followers()
        for scenario in followers + self.neighbours():
            if not self._current(generation):
                return
            if self.design_state == "running":  # the design has the cores; it moves on after
                self.prefetching = ""
                return
            if self.cache.has_analysis(scenario):
                continue
            if scenario in followers:
                changed = f"follower {scenario.observed_follower}"
            else:
                changed = next(
                    f"{name} = {getattr(scenario, name):g}"
                    for name in FIELDS
                    if getattr(scenario, name) != getattr(self.scenario(), name)
                )
            job = self._board.acquire(scenario)
            with self._lock:
                if not self._current(generation):
                    self._board.release(scenario, job)
                    return
                self._held.append((scenario, job))
            self.prefetching = f"analysing the neighbour {changed} in the background"
            try:
                job.result()
            except (JobCancelled, JobFailed):
                pass
            with self._lock:
                if (scenario, job) in self._held:
                    self._held.remove((scenario, job))
            self._board.release(scenario, job)
            if self._current(generation):
                self._refresh_trend()
                self._refresh_followers()
        if self._current(generation):
            self.prefetching = ""

    def _refresh_trend(self):
        """Stored bounds along the field moved last, around the current value."""
        try:
            scenario = self.scenario()
        except (TypeError, ValueError):
            return
        name = self.moved
        field = ALL_FIELDS[name]
        value = field_value(scenario, name)
        values, bounds = [], []
        for k in range(-TREND_STEPS, TREND_STEPS + 1):
            candidate = round(value + k * field.step, 9)
            if not field.allows(candidate):
                continue
            try:
                stored = self.cache.cached_analysis(replace_fields(scenario, {name: candidate}))
            except ValueError:
                continue
            if stored is not None:
                values.append(candidate)
                bounds.append(stored.gamma)
        self.trend = (name, tuple(values), tuple(bounds), value)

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

    # Summary ----------------------------------------------------------------------------------
    def summary(self) -> dict:
        """Numbers for the summary panel (strings ready to show)."""
        analysis, study, provisional = self.analysis, self.study, self.provisional
        upper = analysis.gamma if analysis is not None else math.nan
        lower = study.lower_bound if study is not None and study.runs else math.nan
        gap = (upper - lower) / upper if math.isfinite(upper) and math.isfinite(lower) else math.nan
        if analysis is not None:
            shown = _metres(upper)
        elif isinstance(provisional, NestedBound):
            shown = f"{_metres(provisional.gamma)} (valid, from a larger set; refining ...)"
        elif provisional is not None:
            shown = f"{_metres(provisional.gamma)} (valid, {self._provisional_kind}; refining ...)"
        elif self.analysis_state == "running":
            shown = "computing ..."
        else:
            shown = "-"
        class_lower = analysis.class_lower_bound if analysis is not None else math.nan
        proven = (
            "-"
            if not (math.isfinite(class_lower) and math.isfinite(upper))
            else f"{class_lower:.3f} m ({100 * analysis.optimality_gap:.2f} % below)"
        )
        waited = self.waited_seconds
        first = self.first_bound_seconds
        holder = analysis if analysis is not None else provisional
        check = study.against(upper) if study is not None else BoundCheck.of(upper, lower, math.nan)
        return {
            "valid_for": "-" if holder is None else values_text(holder.scenario),
            "class_lower": proven,
            "upper": shown,
            "lower": "..." if math.isnan(lower) else f"{lower:.3f} m",
            "gap": "-" if math.isnan(gap) else f"{100 * gap:.1f} %",
            "iqc_time": (
                "-"
                if math.isnan(waited)
                else f"{waited:.1f} s waited"
                + (
                    f" (a valid bound after {first:.1f} s)"
                    if math.isfinite(first) and first < waited - 0.05
                    else ""
                )
            ),
            "mc_time": "-" if study is None else f"{study.elapsed:.1f} s",
            "gusts": GUST_WORDS[DEFAULT_DISTURBANCE if study is None else study.disturbance],
            "runs": f"{self.mc_done} of {self.mc_total}",
            "status": analysis.status.value if analysis is not None else "",
            "analysis_state": self.analysis_state,
            "mc_state": self.mc_state,
            "consistent": not check.exceeded,
            "check": check.status,
            "check_message": check.message,
            "actuators": _actuators_text(self.actuators, analysis),
        }


def _finite_gamma(analysis) -> float:
    gamma = getattr(analysis, "gamma", math.nan)
    return gamma if math.isfinite(gamma) else math.nan


def _worst_text(found, upper: float) -> str:
    """What the worst-case view says of :func:`lfexplorer.worst_case`'s member, against the
    bound ``upper`` [m] shown (the stored worst case may have been found beside another
    analysis of the same values)."""
    replay = found.replay
    started = "started from the bound's extremal signal" if found.starts else "from random members"
    gust = (
        "its own worst-case gust"
        if replay.gust_kind == "member worst case"
        else ("the analysis's worst-case gust")
    )
    text = (
        f"The worst member found by the member search ({found.search.evaluations} members "
        f"scored, {started}), driven by {gust}: ||δE(T)|| = {replay.final:.4f} m on the "
        f"nonlinear vehicles; its worst case on the linearized loop {found.linear:.4f} m"
    )
    if math.isfinite(upper):
        text += f", {100 * replay.final / upper:.1f} % of the bound"
    check = BoundCheck.of(upper, replay.final, found.linear)
    return f"{text}. {check.message[0].upper()}{check.message[1:]}."


def _actuators_text(peak, analysis) -> str:
    """The guaranteed rotor-command peak against the margin, for the summary's table."""
    if peak is None:
        return "computing ..." if analysis is not None and math.isfinite(analysis.gamma) else "-"
    return peak.summary() if math.isfinite(peak.peak) else "no bound certified"


def _changes(old: tuple, new: tuple) -> str:
    """``name old -> new`` for each entry of a restart key that changed."""
    names = (*ALL_FIELDS, *CHOICE_NAMES, "runs", "seed")
    moved = [f"{n} {a} -> {b}" for n, a, b in zip(names, old, new, strict=True) if a != b]
    return ", ".join(moved) or "none"


def running_message(scenario) -> str:
    """ "running: the exact bound ... (... expect about 3 min on 2 cores)": what is computed and
    how long it is expected to take (:func:`~lfexplorer.formation.fields.expected_seconds`)."""
    vehicles = scenario.reduced().vehicles
    return (
        f"running: the exact bound of these values (a path of {vehicles} vehicles: expect "
        f"about {_duration(expected_seconds(vehicles))} on 2 cores)"
    )


def quick_message(scenario) -> str:
    """ "running: a quick first bound ... then the exact one (...)": the quick pass of a long
    path and how long each part is expected to take."""
    vehicles = scenario.reduced().vehicles
    return (
        f"running: a quick first bound of these values (a path of {vehicles} vehicles: expect "
        f"about {_duration(quick_seconds(vehicles))}), then the exact one (about "
        f"{_duration(expected_seconds(vehicles))} more) on 2 cores"
    )


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.1f} min"


def values_text(scenario) -> str:
    """The interface fields of ``scenario`` as "b = 0.2, tau_max = 0.5 s, ..."."""
    parts = []
    for name, field in FIELDS.items():
        symbol = field.text.split()[-1]
        unit = f" {field.unit}" if field.unit else ""
        parts.append(f"{symbol} = {getattr(scenario, name):g}{unit}")
    defaults = _defaults()
    for name, field in ADVANCED_FIELDS.items():  # only those moved from the paper's values
        value = field_value(scenario, name)
        if value != field_value(defaults, name):
            unit = f" {field.unit}" if field.unit else ""
            parts.append(f"{field.text} = {value:g}{unit}")
    parts.append(f"N = {scenario.vehicles} ({scenario.topology})")
    if scenario.wind != "leader":
        parts.append(f"wind on {scenario.wind} vehicles")
    if scenario.gust_model != "flat":
        parts.append(f"{scenario.turbulence} Dryden turbulence")
    if scenario.observed is not None:
        parts.append(f"observed follower {scenario.observed}")
    return ", ".join(parts)


def _metres(value: float) -> str:
    if math.isinf(value):
        return "none (inf)"
    return f"{value:.3f} m"
