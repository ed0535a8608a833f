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

import math
import threading
import time

import param

from ..cache import ResultCache, canonical, shared_cache
from ..formation import (
    FIELDS,
    FORMATION_CHOICES,
    FORMATION_FIELDS,
    NestedBound,
    Scenario,
    replace_fields,
)
from ..montecarlo import DEFAULT_DISTURBANCE, GUST_WORDS, BoundCheck
from .jobs import (
    shared_board,
)
from .names import (
    ADVANCED_PARAMETERS,
    _advanced,
    _defaults,
    _offered,
)
from .scheduler import Scheduler
from .summary import _actuators_text, _metres, values_text

#: What the status fields can say.
ANALYSIS_STATES = ("idle", "running", "finished", "failed")
MC_STATES = ("idle", "running", "finished", "cancelled", "failed")
DESIGN_STATES = ("idle", "running", "finished", "cancelled", "failed")


class DashboardState(Scheduler, param.Parameterized):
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

    Keywords: ``n_jobs`` (Monte-Carlo worker processes, default None: one per core),
    ``cache`` (a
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
        n_jobs: int | None = None,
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
    def _values_changed(self):
        """A scenario value or a run setting moved: :meth:`restart` (a new generation)."""
        self.restart()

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
