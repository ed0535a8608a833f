"""Certified sensitivities: which field moves the guarantee, and by how much.

:func:`sensitivity` analyses a scenario (from the shared cache) and then, for every numeric
field (the sliders' and the vehicle's and controller's parameters, see
:data:`lfexplorer.formation.fields.ALL_FIELDS`), the scenario a relative step below and above
it. Each of those bounds is certified for its own values, at the base certificate's
multipliers (:meth:`lfexplorer.ResultCache.recertified`: no optimizer, about a second on the
paper's pair), which for a small step are close to the optimum there; where they certify
nothing, the neighbour is analysed cold. To first order the bound at fixed multipliers moves
like the optimal bound (the envelope theorem), so the central difference of the certified
bounds is the elasticity ``d ln gamma / d ln p`` of the guarantee (measured on the paper's
pair: within 0.3 % of the cold analyses' difference quotient), and a field that loses the bound
one step away is named.

The evaluations run on the sweep's backends (joblib processes, or a Dask cluster) and are
stored in the shared cache.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from joblib import Parallel, delayed

from ._validation import ArgumentError, ArgumentTypeError, real_in_range, worker_count
from .cache import ResultCache, shared_cache
from .formation import (
    ALL_FIELDS,
    LIMIT_FIELDS,
    MEANINGS,
    FormationAnalysis,
    Scenario,
    field_value,
    replace_fields,
)
from .montecarlo import BACKENDS, backend_context

#: Relative step of each field (5 %: small enough for the envelope theorem, large enough that
#: the bounds' bisection tolerance, 1e-3, stays below the difference measured).
DEFAULT_STEP = 0.05


class FieldStatus(StrEnum):
    """Whether one field's neighbours are bounded (a ``str``: it compares and serializes as its
    value)."""

    BOUNDED = "bounded"
    LOSES_BELOW = "loses the bound below"
    LOSES_ABOVE = "loses the bound above"
    LOSES_BOTH = "loses the bound on both sides"


@dataclass(frozen=True)
class FieldSensitivity:
    """The certified bound one step either side of one field's value.

    Attributes
    ----------
    name : str
        The field (``"bound"``, ``"controller.velocity"``, ...).
    label : str
        Its text and unit.
    value : float
        The scenario's value.
    below, above : float or None
        The values a step below and above (None: that side is outside what the model accepts,
        e.g. b = 1 or tau_max > T).
    bound_below, bound_above : float
        Certified bounds there [m] (inf: none certified; nan: not evaluated).
    derivative : float
        ``d gamma / d p`` [m per unit of the field] by central difference (one-sided where one
        side is missing; nan where a side has no bound).
    elasticity : float
        ``d ln gamma / d ln p = p / gamma * d gamma / d p``: the bound's relative change per
        relative change of the field (nan where p = 0 or the derivative is nan).
    status : FieldStatus
        Bounded on both sides, or on which side the bound is lost.
    message : str
    """

    name: str
    label: str
    value: float
    below: float | None
    above: float | None
    bound_below: float
    bound_above: float
    derivative: float
    elasticity: float
    status: FieldStatus
    message: str

    def __post_init__(self):
        object.__setattr__(self, "status", FieldStatus(self.status))

    @property
    def loses_bound(self) -> bool:
        """Whether no bound was certified on one side at least."""
        return self.status != FieldStatus.BOUNDED


class SensitivityStatus(StrEnum):
    """How the sensitivities ended (a ``str``: it compares and serializes as its value)."""

    COMPLETE = "complete"
    NO_BOUND = "no bound"
    FAILED = "failed"


@dataclass(frozen=True, eq=False)
class SensitivityResult:
    """Certified sensitivities of one scenario's bound.

    Attributes
    ----------
    scenario : Scenario
    base : FormationAnalysis
        The scenario's own analysis (the shared cache's).
    fields : tuple of FieldSensitivity
        In the order asked for.
    step : float
        Relative step.
    elapsed : float
        Wall time [s].
    status : SensitivityStatus
        "complete", "no bound" or "failed".
        ``"no bound"``: the scenario itself is not bounded (nothing to differentiate).
    message : str
    """

    scenario: Scenario
    base: FormationAnalysis
    fields: tuple[FieldSensitivity, ...]
    step: float
    elapsed: float
    status: SensitivityStatus
    message: str

    def __post_init__(self):
        object.__setattr__(self, "status", SensitivityStatus(self.status))

    def ranked(self) -> list[FieldSensitivity]:
        """The fields that lose the bound first, then by decreasing ``|elasticity|``."""

        def key(entry):
            size = abs(entry.elasticity) if math.isfinite(entry.elasticity) else -1.0
            return (not entry.loses_bound, -size)

        return sorted(self.fields, key=key)

    def rows(self) -> list[dict]:
        """One JSON-ready dict per field (non-finite numbers as None)."""
        return [
            {
                "field": f.name,
                "label": f.label,
                "value": f.value,
                "below": f.below,
                "above": f.above,
                "bound_below_m": _finite(f.bound_below),
                "bound_above_m": _finite(f.bound_above),
                "derivative_m_per_unit": _finite(f.derivative),
                "elasticity": _finite(f.elasticity),
                "status": f.status,
                "message": f.message,
            }
            for f in self.fields
        ]


def _finite(value: float):
    return value if math.isfinite(value) else None


def sensitivity(
    scenario: Scenario,
    *,
    fields=None,
    step: float = DEFAULT_STEP,
    n_jobs: int | None = None,
    backend: str = "loky",
    scheduler=None,
    cache: ResultCache | None = None,
    progress=None,
    base: FormationAnalysis | None = None,
) -> SensitivityResult:
    """Certified bounds a relative ``step`` below and above each field, and the elasticities.

    Parameters
    ----------
    scenario : Scenario
    fields : sequence of str, optional
        Field names (plain or dotted, see :data:`lfexplorer.formation.fields.MEANINGS`); None:
        every field of :data:`~lfexplorer.formation.fields.ALL_FIELDS` whose value is not 0
        (a relative step of 0 is no step; name such a field to move it by its slider step),
        but the rotor limits (:data:`~lfexplorer.formation.fields.LIMIT_FIELDS`: they never
        move the drift).
    step : float
        Relative step, in (0, 0.5]: the values ``p (1 - step)`` and ``p (1 + step)`` (a field
        at 0 moves by its slider step instead).
    n_jobs : int, optional
        Neighbours analysed at a time (None: one per CPU).
    backend : {"loky", "threading", "dask"}
        As for :func:`lfexplorer.sweep`.
    scheduler : str or distributed.Client, optional
        With ``backend="dask"``.
    cache : ResultCache, optional
        None: the shared cache.
    progress : callable, optional
        ``progress(done, total)`` after each analysis (the base one included).
    base : FormationAnalysis, optional
        The scenario's own analysis if already computed (e.g. with other options); None: the
        shared cache's :meth:`~lfexplorer.ResultCache.analysis`.

    Raises
    ------
    TypeError, ValueError
        An argument of the wrong type or out of range (named in the message).
    """
    begin = time.perf_counter()
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    step = real_in_range("step", step, low=0.0, high=0.5, low_open=True)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    worker_count(n_jobs)
    names = _checked_fields(scenario, fields)
    cache = shared_cache() if cache is None else cache
    sides = [(name, *_neighbours(scenario, name, step)) for name in names]
    total = 1 + sum((below is not None) + (above is not None) for _, below, above in sides)
    if base is None:
        base = cache.analysis(scenario)
    elif not isinstance(base, FormationAnalysis) or base.scenario != scenario:
        raise ArgumentError("base", "base must be a FormationAnalysis of this scenario")
    done = 1
    if progress is not None:
        progress(done, total)
    if not math.isfinite(base.gamma):
        return SensitivityResult(
            scenario,
            base,
            (),
            step,
            time.perf_counter() - begin,
            "no bound",
            f"no sensitivities: the scenario itself has no bound ({base.message})",
        )
    tasks = []
    for name, below, above in sides:
        for side, value in (("below", below), ("above", above)):
            if value is not None:
                tasks.append((name, side, replace_fields(scenario, {name: value})))
    bounds: dict = {}
    errors: list[str] = []
    with backend_context(backend, scheduler=scheduler):
        outputs = Parallel(n_jobs=-1 if n_jobs is None else n_jobs, return_as="generator")(
            delayed(_neighbour_bound)(cache, neighbour, base) for _, _, neighbour in tasks
        )
        for (name, side, _), (gamma, error) in zip(tasks, outputs, strict=True):
            bounds[name, side] = gamma
            if error:
                errors.append(f"{name} {side}: {error}")
            done += 1
            if progress is not None:
                progress(done, total)
    entries = tuple(
        _entry(scenario, base.gamma, name, below, above, bounds) for name, below, above in sides
    )
    lost = [e.name for e in entries if e.loses_bound]
    elapsed = time.perf_counter() - begin
    message = (
        f"{len(entries)} fields, {len(tasks)} certified neighbours a {100 * step:g} % step "
        f"away in {elapsed:.1f} s"
        + (f"; no bound one step away for {', '.join(lost)}" if lost else "")
        + (f"; {len(errors)} failed: {errors[0]}" if errors else "")
    )
    return SensitivityResult(
        scenario, base, entries, step, elapsed, "failed" if errors else "complete", message
    )


def _checked_fields(scenario: Scenario, fields) -> tuple[str, ...]:
    if fields is None:
        return tuple(
            name
            for name in ALL_FIELDS
            if field_value(scenario, name) != 0 and name not in LIMIT_FIELDS
        )
    if isinstance(fields, str):
        fields = (fields,)
    try:
        names = tuple(fields)
    except TypeError:
        raise ArgumentTypeError(
            "fields", f"fields must be a sequence of field names or None; got {fields!r}"
        ) from None
    for name in names:
        meaning = MEANINGS.get(name)
        if meaning is None or meaning.kind is not float:
            numeric = ", ".join(list(ALL_FIELDS)[:4])
            raise ArgumentError(
                "fields",
                f"fields must name numeric scenario fields (e.g. {numeric}, ...: "
                f"lfexplorer.formation.fields.MEANINGS); got {name!r}",
            )
        if field_value(scenario, name) is None:
            raise ArgumentError("fields", f"{name} is 'auto' in this scenario: it has no value")
    return names


def _neighbours(scenario: Scenario, name: str, step: float):
    """The values a relative step below and above (None where the model refuses them)."""
    value = float(field_value(scenario, name))
    if value == 0:
        delta = ALL_FIELDS[name].step if name in ALL_FIELDS else step
        candidates = (value - delta, value + delta)
    else:
        candidates = (value * (1 - step), value * (1 + step))
    found = []
    for candidate in candidates:
        try:
            replace_fields(scenario, {name: candidate})
        except (TypeError, ValueError):
            found.append(None)
        else:
            found.append(candidate)
    return tuple(found)


def _neighbour_bound(cache: ResultCache, scenario: Scenario, base: FormationAnalysis):
    """``(gamma, error)`` of ``scenario`` at ``base``'s multipliers (cold if they certify
    nothing there)."""
    try:
        return cache.recertified(scenario, base, n_jobs=1).gamma, ""
    except Exception as error:  # noqa: BLE001 (reported per neighbour, the others go on)
        return math.nan, f"{type(error).__name__}: {error}"


def _entry(scenario, gamma, name, below, above, bounds) -> FieldSensitivity:
    value = float(field_value(scenario, name))
    low = bounds.get((name, "below"), math.nan)
    high = bounds.get((name, "above"), math.nan)
    points = [(value, gamma)]
    if below is not None:
        points.insert(0, (below, low))
    if above is not None:
        points.append((above, high))
    lost_below = below is not None and math.isinf(low)
    lost_above = above is not None and math.isinf(high)
    if lost_below or lost_above:
        status = (
            FieldStatus.LOSES_BOTH
            if lost_below and lost_above
            else FieldStatus.LOSES_BELOW
            if lost_below
            else FieldStatus.LOSES_ABOVE
        )
        derivative = math.nan
    else:
        status = FieldStatus.BOUNDED
        (p0, g0), (p1, g1) = points[0], points[-1]
        derivative = (g1 - g0) / (p1 - p0) if p1 != p0 else math.nan
    elasticity = derivative * value / gamma if value != 0 else math.nan
    field = ALL_FIELDS.get(name)
    label = field.label if field is not None else name
    if status == FieldStatus.BOUNDED and math.isfinite(elasticity):
        message = f"{label}: {elasticity:+.3g} % of the bound per % of the field"
    elif status == FieldStatus.BOUNDED:
        message = f"{label}: {derivative:+.3g} m per unit"
    else:
        sides = [f"{v:g}" for v, lost in ((below, lost_below), (above, lost_above)) if lost]
        message = f"{label}: no bound certified at {' and '.join(sides)}"
    return FieldSensitivity(
        name,
        label,
        value,
        below,
        above,
        low,
        high,
        float(derivative),
        float(elasticity) if np.isfinite(elasticity) else math.nan,
        status,
        message,
    )
