"""Many scenarios analysed in parallel, through the shared cache: ``lf.sweep``.

Each scenario is analysed by ``lfexplorer.analyze`` in a worker (joblib's loky processes on
this machine, or a dask.distributed cluster, as the Monte-Carlo study does), one process per
scenario, and stored in the :class:`~lfexplorer.cache.ResultCache`; scenarios already stored
are read and not recomputed. The dashboard, the CLI (``lfexplorer sweep``) and notebooks use
the same cache, so a sweep computed once is there for all of them.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from joblib import Parallel, delayed

from ._validation import worker_count
from .cache import ResultCache, shared_cache
from .formation import ALL_FIELDS, FIELDS, Scenario, field_value, replace_fields
from .montecarlo import BACKENDS, backend_context


class SweepStatus(StrEnum):
    """How a sweep ended (a ``str``: it compares and serializes as its value)."""

    COMPLETE = "complete"
    FAILED = "failed"


@dataclass(frozen=True, eq=False)
class SweepResult:
    """The analyses of a sweep, in the order of its scenarios.

    Attributes
    ----------
    scenarios : tuple of Scenario
    analyses : tuple of FormationAnalysis or None
        None where the analysis raised (``errors`` says why).
    from_cache : tuple of bool
        Whether each analysis was read from the cache.
    errors : tuple of str
        '' or the error of each scenario.
    elapsed : float
        Wall time [s].
    status : SweepStatus
        ``"failed"`` when some scenario raised.
    message : str
    """

    scenarios: tuple
    analyses: tuple = field(repr=False)
    from_cache: tuple = field(repr=False)
    errors: tuple = field(repr=False)
    elapsed: float
    status: SweepStatus
    message: str

    def __post_init__(self):
        object.__setattr__(self, "status", SweepStatus(self.status))

    @property
    def gammas(self) -> np.ndarray:
        """(K,) the bounds [m] (nan where the analysis failed, inf where it found none)."""
        return np.array([math.nan if a is None else a.gamma for a in self.analyses])

    def values(self, name: str) -> np.ndarray:
        """(K,) the scenarios' values of field ``name``."""
        return np.array([field_value(s, name) for s in self.scenarios], dtype=float)

    def rows(self) -> list[dict]:
        """One dict per scenario: the interface fields (the advanced ones by their dotted
        names), the bound, status and message."""
        rows = []
        for scenario, analysis, cached, error in zip(
            self.scenarios, self.analyses, self.from_cache, self.errors, strict=True
        ):
            row = {name: field_value(scenario, name) for name in ALL_FIELDS}
            row.update(vehicles=scenario.vehicles, topology=scenario.topology)
            if analysis is None:
                row.update(bound_m=None, status="failed", message=error, cached=False)
            else:
                gamma = analysis.gamma
                row.update(
                    bound_m=gamma if math.isfinite(gamma) else None,
                    class_lower_bound_m=_finite(analysis.class_lower_bound),
                    status=analysis.status.value,
                    message=analysis.message,
                    seconds=analysis.elapsed,
                    cached=cached,
                )
            rows.append(row)
        return rows


def _finite(value: float):
    return value if math.isfinite(value) else None


def scenarios_along(base: Scenario, name: str, values) -> list[Scenario]:
    """``base`` with field ``name`` set to each of ``values`` (checked by Scenario).

    ``name`` is a Scenario field (``"bound"``) or a dotted parameter of the vehicle or the
    controller (``"controller.velocity"``, see
    :data:`lfexplorer.formation.fields.PARAMETER_MEANINGS`).
    """
    if not isinstance(base, Scenario):
        raise TypeError(f"base must be an lfexplorer.Scenario; got {type(base).__name__}")
    plain = {f.name for f in dataclasses.fields(Scenario)}
    if "." not in str(name) and name not in plain:
        raise ValueError(
            f"name must be a Scenario field (e.g. {', '.join(FIELDS)}) or a dotted parameter "
            f"(e.g. controller.velocity); got {name!r}"
        )
    return [replace_fields(base, {name: value}) for value in values]


def _one(cache: ResultCache, scenario: Scenario, inner_jobs: int):
    try:
        return cache.analysis(scenario, n_jobs=inner_jobs), ""
    except Exception as error:  # noqa: BLE001 (reported per scenario, the sweep goes on)
        return None, f"{type(error).__name__}: {error}"


def sweep(
    scenarios,
    *,
    n_jobs: int | None = None,
    backend: str = "loky",
    scheduler=None,
    cache: ResultCache | None = None,
    progress=None,
) -> SweepResult:
    """Analyse every scenario (in parallel), reading and filling the cache.

    Parameters
    ----------
    scenarios : iterable of Scenario
    n_jobs : int, optional
        Scenarios analysed at a time (None: one per CPU; with Dask, the cluster decides).
        Each analysis then runs in one process.
    backend : {"loky", "threading", "dask"}
        joblib backend; "dask" sends the scenarios to a dask.distributed cluster.
    scheduler : str or distributed.Client, optional
        With ``backend="dask"``: the scheduler's address or a Client (None: the default
        client).
    cache : ResultCache, optional
        None: the shared cache at the default location (:func:`lfexplorer.cache.shared_cache`).
        With Dask the workers must see the same folder (a shared file system).
    progress : callable, optional
        ``progress(done, total)`` after each scenario.
    """
    begin = time.perf_counter()
    scenarios = tuple(scenarios)
    for i, scenario in enumerate(scenarios):
        if not isinstance(scenario, Scenario):
            raise TypeError(
                f"scenarios[{i}] must be an lfexplorer.Scenario; got {type(scenario).__name__}"
            )
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    worker_count(n_jobs)  # checked before anything starts
    cache = shared_cache() if cache is None else cache
    cached = tuple(cache.has_analysis(s) for s in scenarios)
    todo = [i for i, hit in enumerate(cached) if not hit]
    found: dict[int, tuple] = {
        i: (cache.cached_analysis(scenarios[i]), "") for i in range(len(scenarios)) if cached[i]
    }
    done = len(found)
    if progress is not None and scenarios:
        progress(done, len(scenarios))
    if todo:
        # One process per analysis when several run at once; all CPUs for a single one.
        inner = None if len(todo) == 1 else 1
        with backend_context(backend, scheduler=scheduler):
            jobs = 1 if len(todo) == 1 else n_jobs if n_jobs is not None else -1
            outputs = Parallel(n_jobs=jobs, return_as="generator")(
                delayed(_one)(cache, scenarios[i], inner) for i in todo
            )
            for i, output in zip(todo, outputs, strict=True):
                found[i] = output
                done += 1
                if progress is not None:
                    progress(done, len(scenarios))
    analyses = tuple(found[i][0] for i in range(len(scenarios)))
    errors = tuple(found[i][1] for i in range(len(scenarios)))
    failed = sum(1 for e in errors if e)
    hits = sum(cached)
    elapsed = time.perf_counter() - begin
    message = (
        f"{len(scenarios)} scenarios in {elapsed:.1f} s ({hits} from the cache, "
        f"{len(todo) - failed} computed"
        + (f", {failed} failed: {next(e for e in errors if e)}" if failed else "")
        + ")"
    )
    return SweepResult(
        scenarios,
        analyses,
        cached,
        errors,
        elapsed,
        "failed" if failed else "complete",
        message,
    )


def parse_range(text: str) -> list[float]:
    """``"0.1:0.3:11"`` (start:stop:count, both ends included) or ``"0.1,0.2,0.25"``.

    Raises ValueError naming the text and the accepted forms.
    """
    forms = "'start:stop:count' (e.g. 0.1:0.3:11) or a comma list (e.g. 0.1,0.2)"
    try:
        if ":" in text:
            start, stop, count = text.split(":")
            count = int(count)
            if count < 1:
                raise ValueError
            return [float(v) for v in np.linspace(float(start), float(stop), count)]
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"a range must be {forms}; got {text!r}") from None
