"""A persistent cache of analyses and Monte-Carlo studies, shared by the dashboard, the CLI,
sweeps and notebooks.

Results are stored on disk with :class:`joblib.Memory`, keyed by the scenario (its numbers
rounded to 1e-9, so that 0.21000000000000002 and 0.21 are one scenario), the study settings
and :func:`code_version` — the library version *and* a hash of the core's source files, so
that a changed analysis never serves an old number. Only the default analysis
(``lfexplorer.analyze(scenario)``) and complete studies are stored: a cached number is the
number the CLI prints for the same scenario. Errors and cancelled studies are not stored.

Two threads (e.g. two browser tabs) asking for the same result at once compute it once: the
second waits for the first and then reads the cache.

The location is ``$LFEXPLORER_CACHE`` if set, else ``~/.cache/lfexplorer``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import math
import os
import threading
from pathlib import Path

import joblib

from .bounds import analyze
from .formation import (
    ALL_FIELDS,
    FIELDS,
    FormationAnalysis,
    Scenario,
    differs_in_numbers_only,
    field_value,
    recertify,
    replace_fields,
)
from .montecarlo import DEFAULT_DISTURBANCE

#: Environment variable naming the cache folder.
CACHE_ENV = "LFEXPLORER_CACHE"
#: Decimals kept of every scenario number in the key.
KEY_DECIMALS = 9
#: Presentation modules whose changes do not change a number.
_PRESENTATION = ("dashboard", "plots.py", "report.py", "cli.py", "__main__.py")


def default_location() -> Path:
    """``$LFEXPLORER_CACHE`` or ``~/.cache/lfexplorer``."""
    given = os.environ.get(CACHE_ENV)
    return Path(given).expanduser() if given else Path.home() / ".cache" / "lfexplorer"


@functools.cache
def code_version() -> str:
    """``"<version>+<12 hex digits>"``: the version and a SHA-256 over the core's sources."""
    from ._version import __version__  # noqa: PLC0415 (the package imports this module)

    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        relative = path.relative_to(root).as_posix()
        if relative.split("/")[0] in _PRESENTATION:
            continue
        digest.update(relative.encode())
        digest.update(path.read_bytes())
    return f"{__version__}+{digest.hexdigest()[:12]}"


def canonical(scenario: Scenario) -> Scenario:
    """``scenario`` with its interface numbers (the advanced ones too) rounded to
    ``KEY_DECIMALS`` decimals."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    rounded = {name: round(float(field_value(scenario, name)), KEY_DECIMALS) for name in ALL_FIELDS}
    return replace_fields(scenario, rounded)


class _Incomplete(Exception):
    """Carries a study that must not be stored (cancelled or partial)."""

    def __init__(self, result):
        super().__init__("incomplete study")
        self.result = result


def _analysis(scenario: Scenario, version: str, n_jobs=None) -> FormationAnalysis:
    return analyze(scenario, n_jobs=n_jobs)


def _recertified(scenario: Scenario, start: str, version: str, previous=None):
    return recertify(previous, scenario)


def _actuator_peak(scenario: Scenario, version: str, analysis=None):
    from .formation import actuator_peak  # noqa: PLC0415

    return actuator_peak(scenario, analysis=analysis, n_jobs=1)


def _worst_case(scenario: Scenario, version: str, analysis=None):
    from .montecarlo import worst_case  # noqa: PLC0415

    if analysis is not None and analysis.scenario != scenario:  # of the unrounded values
        analysis = None
    return worst_case(scenario, analysis=analysis)


def _start_key(previous: FormationAnalysis) -> str:
    """A digest of the multipliers ``previous`` certifies with (all a re-certification uses)."""
    parts = [getattr(previous.undelayed, "multipliers", None)]
    parts.append(getattr(previous.curvature, "multipliers", None))
    parts.append(getattr(previous.cover, "multipliers", None))
    return joblib.hash(parts)


def start_multipliers(previous: FormationAnalysis, scenario: Scenario) -> dict | None:
    """The multipliers of ``previous`` (a FormationAnalysis) that start ``scenario``'s
    analysis, or None if they do not fit: only the numeric fields (:data:`ALL_FIELDS`) may
    differ, b must stay on the same side of 0, and the previous analysis must have an
    undelayed part (the time-shift analysis's warm start)."""
    undelayed = getattr(previous, "undelayed", None)
    if undelayed is None or not getattr(undelayed, "bounded", False):
        return None
    if not differs_in_numbers_only(previous.scenario, scenario):
        return None
    return undelayed.multipliers


def _study(
    scenario, runs, seed, disturbance, version, n_jobs=None, progress=None, cancel=None, extra=None
):
    from .montecarlo import monte_carlo  # noqa: PLC0415 (keeps this module light)

    result = monte_carlo(
        scenario,
        runs=runs,
        seed=seed,
        disturbance=disturbance,
        n_jobs=n_jobs,
        progress=progress,
        cancel=cancel,
        **(extra or {}),
    )
    if result.partial or result.status != "complete":
        raise _Incomplete(result)
    return result


class ResultCache:
    """Analyses and studies on disk.

    Parameters
    ----------
    location : path-like, optional
        The folder (created if missing); None: :func:`default_location`.
    """

    def __init__(self, location=None, *, version: str | None = None):
        self.location = Path(location) if location is not None else default_location()
        #: The code version in every key; a copy sent to another process keeps it, so that a
        #: job started by a server stores under the server's keys.
        self.version = version if version is not None else code_version()
        self.location.mkdir(parents=True, exist_ok=True)
        self._memory = joblib.Memory(self.location, verbose=0)
        self._analysis = self._memory.cache(_analysis, ignore=["n_jobs"])
        self._study = self._memory.cache(_study, ignore=["n_jobs", "progress", "cancel", "extra"])
        self._recertified = self._memory.cache(_recertified, ignore=["previous"])
        self._actuator_peak = self._memory.cache(_actuator_peak, ignore=["analysis"])
        self._worst_case = self._memory.cache(_worst_case, ignore=["analysis"])
        self._lock = threading.Lock()
        self._running: dict = {}

    def __repr__(self) -> str:
        return f"ResultCache({str(self.location)!r})"

    def __getstate__(self):
        return {"location": self.location, "version": self.version}

    def __setstate__(self, state):
        self.__init__(state["location"], version=state["version"])

    # Analyses ------------------------------------------------------------------------------
    def has_analysis(self, scenario: Scenario) -> bool:
        """Whether the analysis of ``scenario`` is stored."""
        return self._analysis.check_call_in_cache(canonical(scenario), self.version)

    def cached_analysis(self, scenario: Scenario) -> FormationAnalysis | None:
        """The stored analysis of ``scenario``, or None (never computes)."""
        if not self.has_analysis(scenario):
            return None
        return self._analysis(canonical(scenario), self.version)

    def analysis(self, scenario: Scenario, *, n_jobs: int | None = None) -> FormationAnalysis:
        """``lfexplorer.analyze(scenario)``, from the cache or computed and stored.

        ``n_jobs`` (processes of the analysis; None: one per CPU) does not change the result.
        """
        args = (canonical(scenario), self.version)
        return self._once(("analysis", *args), lambda: self._analysis(*args, n_jobs=n_jobs))

    def actuator_peak(self, scenario: Scenario, *, analysis: FormationAnalysis | None = None):
        """:func:`lfexplorer.actuator_peak` of ``scenario`` (one process), from the cache or
        computed and stored; ``analysis`` (its drift's, to start from) does not change the
        stored result's key."""
        args = (canonical(scenario), self.version)
        return self._once(
            ("actuators", *args), lambda: self._actuator_peak(*args, analysis=analysis)
        )

    def cached_actuator_peak(self, scenario: Scenario):
        """The stored :meth:`actuator_peak` of ``scenario``, or None (never computes)."""
        args = (canonical(scenario), self.version)
        if not self._actuator_peak.check_call_in_cache(*args):
            return None
        return self._actuator_peak(*args)

    def worst_case(self, scenario: Scenario, *, analysis: FormationAnalysis | None = None):
        """:func:`lfexplorer.worst_case` of ``scenario``, from the cache or computed and
        stored; ``analysis`` (the scenario's own, which it starts from) is not in the key."""
        args = (canonical(scenario), self.version)
        return self._once(("worst case", *args), lambda: self._worst_case(*args, analysis=analysis))

    def cached_worst_case(self, scenario: Scenario):
        """The stored :meth:`worst_case` of ``scenario``, or None (never computes)."""
        args = (canonical(scenario), self.version)
        if not self._worst_case.check_call_in_cache(*args):
            return None
        return self._worst_case(*args)

    def recertified(
        self,
        scenario: Scenario,
        previous: FormationAnalysis,
        *,
        n_jobs: int | None = None,
        cold: bool = True,
    ) -> FormationAnalysis | None:
        """The bound of ``scenario`` at the multipliers of ``previous`` (a similar scenario's
        analysis, :func:`lfexplorer.formation.analysis.recertify`), from the cache or computed
        and stored apart from the analyses (the stored analysis of a scenario stays its own).

        Where ``previous`` cannot start ``scenario`` (another formation, no bound, the delay
        cover model) or its multipliers certify no bound there, it is :meth:`analysis` (cold,
        with its fallbacks; ``n_jobs`` processes, None: one per CPU). With ``cold=False`` it is
        then the re-certification without a bound, or None where ``previous`` cannot start it
        (a search that moves on rather than wait for a cold analysis, :func:`lfexplorer.design`).
        """
        found = None
        if start_multipliers(previous, scenario) is not None:
            args = (canonical(scenario), _start_key(previous), self.version)
            try:
                found = self._once(
                    ("recertified", *args), lambda: self._recertified(*args, previous=previous)
                )
            except ValueError:  # previous cannot start it after all
                found = None
        if not cold or (found is not None and math.isfinite(found.gamma)):
            return found
        return self.analysis(scenario, n_jobs=n_jobs)

    def nested(self, scenario: Scenario, *, steps: int = 10):
        """The smallest stored bound for ``scenario`` from a containing set (or None).

        Candidates are the scenario with b and tau_max raised by 0 .. ``steps`` slider steps
        (:mod:`lfexplorer.formation.fields`; the exact scenario included), each within its range.
        See
        :mod:`lfexplorer.formation.nested`. Never computes.
        """
        from .formation import NESTED_FIELDS, best_nested  # noqa: PLC0415

        grids = []
        for name in NESTED_FIELDS:
            field, value = FIELDS[name], float(getattr(scenario, name))
            grid = [value + k * field.step for k in range(steps + 1)]
            grids.append([v for v in grid if field.allows(v) or v == value])
        found = []
        for values in itertools.product(*grids):
            raised = dict(zip(NESTED_FIELDS, values, strict=True))
            candidate = dataclasses.replace(scenario, **raised)
            cached = self.cached_analysis(candidate)
            if cached is not None:
                found.append(cached)
        return best_nested(found, canonical(scenario))

    # Studies -------------------------------------------------------------------------------
    def _study_args(self, scenario, runs, seed, disturbance):
        return (canonical(scenario), int(runs), int(seed), disturbance, self.version)

    def has_study(self, scenario, *, runs, seed, disturbance=DEFAULT_DISTURBANCE) -> bool:
        """Whether the complete study is stored."""
        args = self._study_args(scenario, runs, seed, disturbance)
        return self._study.check_call_in_cache(*args)

    def cached_study(self, scenario, *, runs, seed, disturbance=DEFAULT_DISTURBANCE):
        """The stored complete study, or None (never computes)."""
        if not self.has_study(scenario, runs=runs, seed=seed, disturbance=disturbance):
            return None
        return self._study(*self._study_args(scenario, runs, seed, disturbance))

    def study(
        self,
        scenario,
        *,
        runs: int,
        seed: int,
        disturbance: str = DEFAULT_DISTURBANCE,
        n_jobs: int | None = None,
        progress=None,
        cancel=None,
        **extra,
    ):
        """``lfexplorer.monte_carlo(...)``, from the cache or computed (and stored if complete).

        ``n_jobs``, ``progress``, ``cancel`` and ``extra`` (e.g. ``chunk_size``,
        ``on_partial``) do not change the result: the runs are fixed by the seed. A cancelled
        study is returned as it is and not stored.
        """
        args = self._study_args(scenario, runs, seed, disturbance)

        def compute():
            try:
                return self._study(
                    *args, n_jobs=n_jobs, progress=progress, cancel=cancel, extra=extra
                )
            except _Incomplete as incomplete:
                return incomplete.result

        return self._once(("study", *args), compute)

    def study_in_progress(self, scenario, *, runs, seed, disturbance=DEFAULT_DISTURBANCE) -> bool:
        """Whether another thread of this process is computing that study right now."""
        token = joblib.hash(("study", *self._study_args(scenario, runs, seed, disturbance)))
        with self._lock:
            return token in self._running

    # Shared work ---------------------------------------------------------------------------
    def _once(self, key, compute):
        """Compute under ``key`` once at a time: a second caller waits, then reads the cache."""
        token = joblib.hash(key)
        while True:
            with self._lock:
                running = self._running.get(token)
                if running is None:
                    done = self._running[token] = threading.Event()
                    break
            running.wait()
        try:
            return compute()
        finally:
            with self._lock:
                del self._running[token]
            done.set()

    def clear(self):
        """Remove every stored result."""
        self._memory.clear(warn=False)


@functools.cache
def shared_cache(location: str | None = None) -> ResultCache:
    """One :class:`ResultCache` per location in this process (None: the default location),
    so that every session of a server shares its in-flight work."""
    return ResultCache(location)
