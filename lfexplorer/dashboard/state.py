"""The dashboard's state: scenario parameters, run settings and results (no Panel import).

A change of any scenario parameter (or of the run settings) starts a new *generation*: the
IQC analysis and the Monte-Carlo study run in background threads, the previous generation's
Monte-Carlo is cancelled between chunks, and a result is only stored if its generation is
still the current one, so a stale result never overwrites a newer one. The analysis starts
from the previous analysis's multipliers when the uncertainty structure is unchanged.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import param

from ..analysis import Status
from ..fields import FIELDS, FORMATION_CHOICES, FORMATION_FIELDS
from ..montecarlo import monte_carlo
from ..scenario import Scenario, analyze, paper_scenario

#: Scenario fields the dashboard exposes: ((low, high), unit, label) by name.
SCENARIO_RANGES = {
    name: ((field.low, field.high), field.unit, field.text) for name, field in FIELDS.items()
}


#: Budget of a warm-started analysis; if it does not converge, a cold start follows.
WARM_EVALUATIONS = 150


def _defaults() -> Scenario:
    return paper_scenario()


class DashboardState(param.Parameterized):
    """Everything the dashboard shows, observable with ``param``.

    Scenario parameters are bounded numbers, the vehicle count and the topology; ``runs`` and
    ``seed`` set the Monte-Carlo study.
    Results: ``analysis`` (FormationAnalysis or None), ``study`` (MonteCarloResult, partial
    while it runs, or None), ``mc_done``/``mc_total`` for the progress bar, and messages.

    ``n_jobs`` (keyword) sets the Monte-Carlo worker processes (default 2). They are
    processes, not threads, so that the study does not compete with the IQC analysis (a
    thread of this process) for the GIL.
    """

    bound = param.Number(0.2, bounds=SCENARIO_RANGES["bound"][0], inclusive_bounds=(True, False))
    max_delay = param.Number(0.5, bounds=SCENARIO_RANGES["max_delay"][0])
    horizon = param.Number(20.0, bounds=SCENARIO_RANGES["horizon"][0])
    k_v = param.Number(0.5, bounds=SCENARIO_RANGES["k_v"][0])
    k_omega = param.Number(0.3, bounds=SCENARIO_RANGES["k_omega"][0])
    separation = param.Number(2.0, bounds=SCENARIO_RANGES["separation"][0])
    bearing_deg = param.Number(45.0, bounds=SCENARIO_RANGES["bearing_deg"][0])
    vehicles = param.Integer(2, bounds=FORMATION_CHOICES["vehicles"], doc="N, leader included")
    topology = param.Selector(default="chain", objects=list(FORMATION_CHOICES["topology"]))
    runs = param.Integer(1000, bounds=(10, 20000))
    seed = param.Integer(0, bounds=(0, 2**31 - 1))

    analysis = param.Parameter(None, doc="FormationAnalysis of the current scenario")
    study = param.Parameter(None, doc="MonteCarloResult (partial while running)")
    mc_done = param.Integer(0)
    mc_total = param.Integer(1)
    analysis_running = param.Boolean(False)
    mc_running = param.Boolean(False)
    analysis_message = param.String("")
    mc_message = param.String("")
    error = param.String("", doc="why the current scenario could not be analysed")
    generation = param.Integer(0)
    analysis_seconds = param.Number(math.nan, doc="wall time until the bound appeared [s]")

    def __init__(self, *, n_jobs: int = 2, autostart: bool = True, **params):
        super().__init__(**params)
        self.n_jobs = n_jobs
        self._lock = threading.Lock()
        self._cancel = threading.Event()
        self._analysis_pool = ThreadPoolExecutor(1, thread_name_prefix="lfexplorer-iqc")
        self._mc_pool = ThreadPoolExecutor(1, thread_name_prefix="lfexplorer-mc")
        self._warm = None
        self._key = None
        if autostart:
            self.restart()

    # Scenario --------------------------------------------------------------------------------
    def scenario(self) -> Scenario:
        """The scenario of the current parameters (ValueError if they do not make one)."""
        values = {name: getattr(self, name) for name in (*SCENARIO_RANGES, *FORMATION_FIELDS)}
        return dataclasses.replace(_defaults(), **values)

    @param.depends(*SCENARIO_RANGES, *FORMATION_FIELDS, "runs", "seed", watch=True)
    def restart(self):
        """Start a new generation: cancel the running study, start analysis and study.

        Nothing happens if the values did not really change (widgets may send a value back
        rounded to their step, e.g. 0.30000000000000004 for 0.3)."""
        key = tuple(round(float(getattr(self, name)), 9) for name in SCENARIO_RANGES)
        key += (self.vehicles, self.topology, self.runs, self.seed)
        if key == self._key:
            return
        self._key = key
        with self._lock:
            self._cancel.set()
            self._cancel = cancel = threading.Event()
            self.generation += 1
            generation = self.generation
        try:
            scenario = self.scenario()
        except (TypeError, ValueError) as error:
            self.param.update(
                error=str(error),
                analysis=None,
                study=None,
                analysis_running=False,
                mc_running=False,
                analysis_message="",
                mc_message="",
            )
            return
        self.param.update(
            error="",
            analysis_running=True,
            mc_running=True,
            study=None,  # a lower bound of another scenario must not be shown as this one's
            mc_done=0,
            mc_total=self.runs,
            analysis_message="computing the guaranteed bound ...",
            mc_message=f"simulating {self.runs} runs ...",
        )
        started = time.perf_counter()
        self._analysis_pool.submit(self._run_analysis, scenario, generation, started)
        self._mc_pool.submit(self._run_study, scenario, generation, cancel)

    def _current(self, generation: int) -> bool:
        return generation == self.generation

    # Background jobs -------------------------------------------------------------------------
    def _run_analysis(self, scenario: Scenario, generation: int, started: float):
        """Warm start first (fast); if that does not converge, also a cold start, and the
        smaller of the two verified bounds is kept."""
        if not self._current(generation):
            return
        try:
            result = self._warm_analysis(scenario)
            if result is not None and self._current(generation):
                self._show(result, started)
            if (result is None or result.status != Status.BOUNDED) and self._current(generation):
                cold = analyze(scenario)
                if result is None or cold.gamma < result.gamma:
                    result = cold
        except Exception as error:  # noqa: BLE001 (shown to the user, never a traceback)
            if self._current(generation):
                self.param.update(
                    analysis=None,
                    analysis_running=False,
                    analysis_message=f"analysis failed: {error}",
                )
            return
        if not self._current(generation):
            return
        if math.isfinite(result.gamma):
            self._warm = result.result.multipliers
        self._show(result, started)
        self.analysis_running = False

    def _show(self, result, started: float):
        self.param.update(
            analysis=result,
            analysis_seconds=time.perf_counter() - started,
            analysis_message=result.message,
        )

    def _warm_analysis(self, scenario: Scenario):
        if self._warm is None:
            return None
        try:
            # One start: a warm start is meant to be quick (the cold fallback uses two).
            return analyze(
                scenario,
                initial_multipliers=self._warm,
                max_evaluations=WARM_EVALUATIONS,
                starts=1,
            )
        except ValueError:
            return None  # another uncertainty structure (e.g. tau_max = 0): start cold

    def _run_study(self, scenario: Scenario, generation: int, cancel: threading.Event):
        if not self._current(generation):
            return

        def progress(done, total):
            if self._current(generation):
                self.param.update(mc_done=done, mc_total=total)

        def partial(result):
            if self._current(generation):
                self.param.update(study=result, mc_message=result.message)

        try:
            result = monte_carlo(
                scenario,
                runs=self.runs,
                seed=self.seed,
                n_jobs=self.n_jobs,
                chunk_size=max(100, min(500, math.ceil(self.runs / 4))),
                progress=progress,
                cancel=cancel,
                on_partial=partial,
            )
        except Exception as error:  # noqa: BLE001
            if self._current(generation):
                self.param.update(mc_running=False, mc_message=f"Monte-Carlo failed: {error}")
            return
        if self._current(generation):
            self.param.update(study=result, mc_running=False, mc_message=result.message)

    def wait(self, timeout: float = 120.0) -> bool:
        """Block until the current generation's jobs are done (for tests and scripts)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not (self.analysis_running or self.mc_running):
                return True
            time.sleep(0.05)
        return False

    def close(self):
        """Cancel running work and stop the worker threads."""
        self._cancel.set()
        self._analysis_pool.shutdown(wait=False, cancel_futures=True)
        self._mc_pool.shutdown(wait=False, cancel_futures=True)

    # Summary ----------------------------------------------------------------------------------
    def summary(self) -> dict:
        """Numbers for the summary panel (strings ready to show)."""
        analysis, study = self.analysis, self.study
        upper = analysis.gamma if analysis is not None else math.nan
        lower = study.lower_bound if study is not None and study.runs else math.nan
        current = not self.analysis_running  # else `analysis` is the previous scenario's
        both = current and math.isfinite(upper) and math.isfinite(lower)
        gap = (upper - lower) / upper if both else math.nan
        shown = _metres(upper, analysis)
        class_lower = analysis.class_lower_bound if analysis is not None else math.nan
        proven = (
            "-"
            if not (current and math.isfinite(class_lower) and math.isfinite(upper))
            else f"{class_lower:.3f} m ({100 * analysis.optimality_gap:.2f} % below)"
        )
        return {
            "class_lower": proven,
            "upper": shown if current or analysis is None else f"previous {shown}",
            "lower": "..." if math.isnan(lower) else f"{lower:.3f} m",
            "gap": "-" if math.isnan(gap) else f"{100 * gap:.1f} %",
            "iqc_time": "-" if analysis is None else f"{analysis.elapsed:.1f} s",
            "mc_time": "-" if study is None else f"{study.elapsed:.1f} s",
            "runs": f"{self.mc_done} of {self.mc_total}",
            "status": analysis.status.value if analysis is not None else "",
            "consistent": not (both and lower > upper),
        }


def _metres(value: float, analysis) -> str:
    if analysis is None:
        return "..."
    if math.isinf(value):
        return "none (inf)"
    return f"{value:.3f} m"
