"""Results as plain data, shared by the command line and the HTML report (no Panel, no plots).

* :func:`scenario_fields` — every :class:`~lfexplorer.Scenario` field with a plain type, with
  its unit and meaning from :data:`lfexplorer.formation.fields.MEANINGS` (a field missing
  there gets a generic description).
* :func:`multiplier_summaries` — the certificate's multipliers: shape, eigenvalue range, matrix.
* :func:`analysis_record`, :func:`monte_carlo_record` — JSON-ready dicts (non-finite -> None).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass

import numpy as np

from .formation import MEANINGS, PARAMETER_MEANINGS, Meaning, Scenario, field_value

_PLAIN = (bool, int, float, str)


@dataclass(frozen=True)
class ScenarioField:
    """A scenario field of a plain type: ``kind`` is bool, int, float or str."""

    name: str
    kind: type
    optional: bool
    default: object
    info: Meaning


def scenario_fields() -> list[ScenarioField]:
    """Every field of :class:`~lfexplorer.Scenario` whose type is a plain value (or None),
    then the vehicle's and the controller's parameters by their dotted names."""
    hints = typing.get_type_hints(Scenario)
    defaults = Scenario()
    fields = []
    for field in dataclasses.fields(Scenario):
        kind, optional = _plain_type(hints[field.name])
        if kind is None:
            continue
        info = MEANINGS.get(field.name, Meaning("", f"Scenario.{field.name}", kind))
        fields.append(
            ScenarioField(field.name, kind, optional, getattr(defaults, field.name), info)
        )
    for name, info in PARAMETER_MEANINGS.items():  # the vehicle's and the controller's
        fields.append(ScenarioField(name, info.kind, False, field_value(defaults, name), info))
    return fields


def _plain_type(hint):
    if hint in _PLAIN:
        return hint, False
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        members = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(members) == 1 and members[0] in _PLAIN:
            return members[0], True
    return None, False


def label(name: str) -> str:
    """``"horizon [s]"``: a field's name with its unit."""
    info = MEANINGS.get(name)
    return f"{name} [{info.unit}]" if info and info.unit else name


@dataclass(frozen=True, eq=False)
class MultiplierSummary:
    """One multiplier parameter matrix of the certificate (PSD by construction)."""

    label: str
    matrix: np.ndarray

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.matrix.shape)

    @property
    def eigenvalues(self) -> np.ndarray:
        symmetric = 0.5 * (self.matrix + self.matrix.T)
        return np.linalg.eigvalsh(symmetric)


def multiplier_summaries(result) -> list[MultiplierSummary]:
    """The multipliers of a :class:`~lfexplorer.WorstCaseGainResult`, in its order."""
    return [
        MultiplierSummary(name, np.atleast_2d(np.asarray(matrix, dtype=float)))
        for name, matrix in result.multipliers.items()
    ]


def finite(value) -> float | None:
    """``float(value)``, or None for nan and inf (JSON has neither)."""
    value = float(value)
    return value if math.isfinite(value) else None


def accuracy(result) -> float:
    """``gamma / lower_gamma - 1``: how far the bound is from the multipliers' own optimum."""
    if math.isfinite(result.gamma) and math.isfinite(result.lower_gamma) and result.lower_gamma:
        return result.gamma / result.lower_gamma - 1.0
    return math.nan


def analysis_record(analysis) -> dict:
    """A :class:`~lfexplorer.FormationAnalysis` as a JSON-ready dict (bound in m, times in s)."""
    result = analysis.result
    return {
        "scenario": dataclasses.asdict(analysis.scenario),
        "upper_bound_m": finite(analysis.gamma),
        "status": analysis.status.value,
        "message": analysis.message,
        "nominal_gain_m": finite(result.nominal_gamma),
        "lower_gamma_m": finite(result.lower_gamma),
        "relative_accuracy": finite(accuracy(result)),
        "class_lower_bound_m": finite(analysis.class_lower_bound),
        "optimality_gap": finite(analysis.optimality_gap),
        "elapsed_s": analysis.elapsed,
        "riccati_solves": result.riccati_solves,
        "evaluations": result.evaluations,
        "states": result.states,
        "delay_model": analysis.delay_model,
        **delay_cover_record(analysis.cover),
        "multipliers": [
            {
                "label": m.label,
                "shape": list(m.shape),
                "eigenvalues": m.eigenvalues.tolist(),
                "matrix": m.matrix.tolist(),
            }
            for m in multiplier_summaries(result)
        ],
    }


def delay_cover_record(cover) -> dict:
    """The delay cells and fixed delays of a time-shift analysis (empty lists without)."""
    if cover is None:
        return {"delay_cells": [], "delay_points": [], "curvature_m_per_s2": None}
    return {
        "delay_cells": [
            {
                "low_s": cell.low,
                "high_s": cell.high,
                "upper_bound_m": finite(cell.bound),
                "end_bounds_m": [finite(b) for b in cell.ends],
            }
            for cell in cover.cells
        ],
        "delay_points": [
            {"delay_s": p.delay, "upper_bound_m": finite(p.bound), "nominal_gain_m": p.nominal}
            for p in cover.points
        ],
        "curvature_m_per_s2": finite(cover.curvature),
    }


def monte_carlo_record(study) -> dict:
    """A :class:`~lfexplorer.MonteCarloResult` as a JSON-ready dict (lengths in m)."""
    return {
        "disturbance": study.disturbance,
        "gusts": study.gusts,
        "runs": study.runs,
        "requested_runs": study.requested_runs,
        "seed": study.seed,
        "lower_bound_m": finite(study.lower_bound),
        "worst_run": study.worst_run,
        "lower_bound_by_kind_m": {k: finite(v) for k, v in study.lower_bound_by_kind.items()},
        "linear_lower_bound_m": finite(study.linear_lower_bound),
        "elapsed_s": study.elapsed,
        "runs_per_second": finite(study.runs_per_second),
        "n_jobs": study.n_jobs,
        "backend": study.backend,
        "chunk_size": study.chunk_size,
        "status": study.status,
        "message": study.message,
    }


def check_record(check) -> dict:
    """A :class:`~lfexplorer.BoundCheck` as a JSON-ready dict."""
    return {"status": check.status, "excess": finite(check.excess), "message": check.message}


def gap(upper: float, lower: float) -> float:
    """``(upper - lower) / upper`` (nan unless both are finite)."""
    if math.isfinite(upper) and math.isfinite(lower) and upper > 0:
        return (upper - lower) / upper
    return math.nan
