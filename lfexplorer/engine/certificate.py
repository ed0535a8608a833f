"""Certificates as files: a bound's claim, its multipliers, and an independent re-check.

A certificate says: *for this system and this IQC class, with these multipliers, the Riccati
differential equation exists on [0, T] at level gamma*, which proves that the worst-case gain
is at most gamma. :func:`save_certificate` writes it as JSON (the system's matrices and
blocks with a SHA-256 hash, the multiplier matrices by label, gamma, T, the measure and the
versions that produced it). :func:`verify_certificate` rebuilds the extended system from the
file and integrates the Riccati equation with scipy's ODE solver, not with the Hamiltonian
stepping that produced the bound, so the check shares no solver with the claim.

A certificate holds one claim (``kind: "bound"``: a time-invariant
:class:`lfexplorer.UncertainSystem`), or several that together prove a formation's
time-shift bound (``kind: "delay-cells"``): one claim per fixed delay evaluated (a
:class:`~lfexplorer.engine.PiecewiseSystem`, or the undelayed system at delay 0), one for the
curvature bound kappa, and the cells. That these claims are the ones the method needs (every
fixed-delay system the frozen formation of one base system, kappa the bound of that base's
acceleration output, the base the linearization of a scenario) is a fact about formations:
:func:`lfexplorer.formation.certificate.verify_formation_certificate` checks it and passes
the check to :func:`verify_certificate` as ``consistency``; without it a "delay-cells"
certificate is REFUSED. That the numbers combine to a bound over the whole delay range is the
mathematics of :mod:`lfexplorer.formation.cells` (exact time shifts and the chord inequality).

Checks run cheapest first, so that a wrong certificate is refused in milliseconds: the file's
structure and hashes (:func:`load_certificate`, CertificateError), the claims' shared horizon,
measure and uncertainty set, the cells' coverage and arithmetic, the caller's ``consistency``,
every multiplier's admissibility (symmetric, PSD), and last the Riccati equations, one ODE
solve per claim. Verification never raises for a well-formed file: a claim whose re-check
fails numerically (an exception in scipy or LAPACK, overflow, a non-finite solution) does not
hold.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy

from .extended import ExtendedSystem
from .piecewise import PiecewiseExtended, PiecewiseSystem
from .system import UncertainSystem
from .uncertainty import DelayUncertainty, DynamicUncertainty

FORMAT = "lfexplorer-certificate/1"
#: Relative tolerance of the ODE re-check.
VERIFY_RTOL = 1e-9
#: Smallest eigenvalue of a multiplier matrix tolerated, relative to its largest (rounding).
PSD_TOLERANCE = 1e-10


class CertificateError(ValueError):
    """A certificate file that cannot be read: the message names the field that is wrong."""


def system_hash(system) -> str:
    """SHA-256 of a system's matrices (float64, C order, with shapes) and blocks; for a
    piecewise system also its durations and active flags."""
    digest = hashlib.sha256()
    if isinstance(system, PiecewiseSystem):
        for segment in system.segments:
            digest.update(system_hash(segment).encode())
        digest.update(np.ascontiguousarray(system.durations, dtype="<f8").tobytes())
        digest.update(json.dumps([list(map(bool, row)) for row in system.active]).encode())
        return digest.hexdigest()
    for name in "ABCD":
        matrix = np.ascontiguousarray(getattr(system, name), dtype="<f8")
        digest.update(f"{name}{matrix.shape}".encode())
        digest.update(matrix.tobytes())
    digest.update(json.dumps([_block_record(b) for b in system.blocks], sort_keys=True).encode())
    return digest.hexdigest()


def claim_record(system, multipliers: dict, gamma: float, horizon: float, measure: str) -> dict:
    """One claim: the RDE of ``system`` with these multipliers exists on [0, T] at gamma.

    Parameters
    ----------
    system : UncertainSystem or PiecewiseSystem
    multipliers : dict of str to (m, m) ndarray
    gamma, horizon : float
        The level and T [s].
    measure : {"terminal", "energy"}
    """
    if not math.isfinite(gamma):
        raise ValueError(f"there is no bound to certify (gamma = {gamma})")
    iqc = _extended(system, measure).iqc
    return {
        "gamma": float(gamma),
        "horizon": float(horizon),
        "measure": measure,
        "system": system_record(system),
        "system_sha256": system_hash(system),
        "iqc": {"labels": list(iqc.labels), "sizes": list(iqc.sizes)},
        "multipliers": {label: np.asarray(X).tolist() for label, X in multipliers.items()},
    }


def certificate_record(result) -> dict:
    """The JSON-ready record of a :class:`lfexplorer.WorstCaseGainResult` (kind "bound")."""
    system = getattr(result, "system", None)
    if system is None:
        raise ValueError(
            "this bound combines several claims (the time-shift delay model's fixed delays, "
            "curvature and cells): write it with FormationAnalysis.save_certificate"
        )
    if not isinstance(system, UncertainSystem):
        raise ValueError(
            "only bounds of a time-invariant UncertainSystem have a single-claim certificate; "
            f"this result's system is {type(system).__name__}"
        )
    if not math.isfinite(result.gamma):
        raise ValueError(
            f"there is no bound to certify: status {result.status!s} ({result.message})"
        )
    claim = claim_record(system, result.multipliers, result.gamma, result.horizon, result.measure)
    return _envelope(
        "bound",
        f"the worst-case gain is at most gamma = {result.gamma!r} over T = {result.horizon!r} s "
        f"({result.measure} measure): the Riccati equation of the system with these IQC "
        "multipliers exists on [0, T] at that level",
        claim,
        class_lower_bound=_finite_or_none(result.class_lower_bound),
    )


def delay_cells_record(
    bound: float,
    points,
    curvature: dict,
    cells,
    max_delay: float,
    *,
    horizon: float,
    measure: str = "terminal",
    extra: dict | None = None,
) -> dict:
    """The record of a time-shift bound (kind "delay-cells").

    Parameters
    ----------
    bound : float
        The claimed bound over every delay in ``[0, max_delay]``.
    points : sequence of (float, dict)
        ``(delay, claim)`` for every fixed delay evaluated (see :func:`claim_record`).
    curvature : dict
        The claim of the curvature bound kappa (its gamma).
    cells : sequence of (float, float)
        The cells' delay intervals.
    max_delay : float
        tau_max [s].
    horizon : float
        T [s], shared by every claim.
    measure : {"terminal", "energy"}
        Shared by every claim.
    extra : dict, optional
        Further JSON-ready fields of the record (the formation's base system and scenario:
        :mod:`lfexplorer.formation.certificate`).
    """
    return _envelope(
        "delay-cells",
        f"for every link delay in [0, {max_delay!r}] s the worst-case deviation is at most "
        f"{bound!r}: each fixed delay's claim holds, the curvature claim bounds kappa, and "
        "every cell [a, b] is bounded by max(gamma(a), gamma(b)) + (b - a)^2 / 8 kappa",
        {
            "gamma": float(bound),
            "max_delay": float(max_delay),
            "horizon": float(horizon),
            "measure": measure,
            "points": [{"delay": float(delay), **claim} for delay, claim in points],
            "curvature": curvature,
            "cells": [[float(low), float(high)] for low, high in cells],
            **(extra or {}),
        },
    )


def save_record(record: dict, path) -> Path:
    """Write a certificate record as JSON; returns the path."""
    path = Path(path)
    if not path.parent.resolve().is_dir():
        raise FileNotFoundError(f"path's folder {str(path.parent)!r} does not exist")
    path.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return path


def save_certificate(result, path) -> Path:
    """Write the certificate of ``result`` as JSON to ``path``; returns the path.

    Raises
    ------
    ValueError
        For a result without a finite bound, of a piecewise system, or combined of several
        claims.
    """
    return save_record(certificate_record(result), path)


@dataclass(frozen=True)
class Claim:
    """One parsed claim: the system, the level, the multipliers."""

    system: object
    gamma: float
    horizon: float
    measure: str
    multipliers: dict
    where: str


@dataclass(frozen=True)
class Certificate:
    """A parsed certificate file: its claims (and, for "delay-cells", the cells).

    ``claims`` of a "delay-cells" certificate are the fixed delays' in the order of
    ``record["points"]``, then the curvature claim.
    """

    kind: str
    gamma: float
    claims: tuple
    record: dict

    @property
    def system(self):
        """The system of a single-claim certificate."""
        return self.claims[0].system

    @property
    def points(self) -> tuple:
        """``(delay, claim)`` of every fixed delay ("delay-cells"; empty otherwise)."""
        if self.kind != "delay-cells":
            return ()
        delays = [float(point["delay"]) for point in self.record["points"]]
        return tuple(zip(delays, self.claims[:-1], strict=True))

    @property
    def curvature(self) -> Claim | None:
        """The curvature claim ("delay-cells"; None otherwise)."""
        return self.claims[-1] if self.kind == "delay-cells" else None


def load_certificate(path) -> Certificate:
    """Read and check the structure of a certificate file.

    Raises
    ------
    CertificateError
        When the file is not JSON, not a certificate, a field is missing or malformed, or the
        matrices do not match their hash (the message says which).
    """
    try:
        record = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CertificateError(f"no certificate file at {str(path)!r}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise CertificateError(f"{str(path)!r} is not a JSON certificate: {error}") from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        found = record.get("format") if isinstance(record, dict) else type(record).__name__
        raise CertificateError(f"format must be {FORMAT!r}; got {found!r}")
    kind = record.get("kind", "bound")
    if kind == "bound":
        claim = _load_claim(record, "")
        return Certificate(kind, claim.gamma, (claim,), record)
    if kind != "delay-cells":
        raise CertificateError(f"kind must be 'bound' or 'delay-cells'; got {kind!r}")
    gamma = _number(record, "gamma", positive=True)
    _number(record, "max_delay", positive=True)
    _number(record, "horizon", positive=True)
    if record.get("measure") not in ("terminal", "energy"):
        raise CertificateError(
            f"measure must be 'terminal' or 'energy'; got {record.get('measure')!r}"
        )
    points = record.get("points")
    if not isinstance(points, list) or not points or not all(isinstance(p, dict) for p in points):
        raise CertificateError("points must be a non-empty list of claims (objects)")
    claims = [_load_claim(point, f"points[{k}].") for k, point in enumerate(points)]
    for k, point in enumerate(points):
        _number(point, "delay", positive=False, where=f"points[{k}].")
    if not isinstance(record.get("curvature"), dict):
        raise CertificateError("curvature must be a claim (an object)")
    claims.append(_load_claim(record["curvature"], "curvature."))
    cells = record.get("cells")
    if not isinstance(cells, list) or not all(
        isinstance(c, list) and len(c) == 2 and all(_is_number(x) for x in c) for c in cells
    ):
        raise CertificateError("cells must be a list of [low, high] delay pairs")
    return Certificate(kind, gamma, tuple(claims), record)


def _extended(system, measure: str):
    if isinstance(system, PiecewiseSystem):
        return PiecewiseExtended.build(system.without_trivial_blocks(), measure)
    return ExtendedSystem.build(system.without_trivial_blocks(), measure)


def _envelope(kind: str, claim: str, body: dict, **extra) -> dict:
    from .._version import __version__

    return {
        "format": FORMAT,
        "kind": kind,
        "claim": claim,
        **body,
        **extra,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "versions": {
            "lfexplorer": __version__,
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "python": platform.python_version(),
        },
    }


def system_record(system) -> dict:
    """A system (time-invariant or piecewise) as a JSON-ready dict; :func:`load_system`
    reads it back."""
    if isinstance(system, PiecewiseSystem):
        return {
            "segments": [system_record(segment) for segment in system.segments],
            "durations": [float(d) for d in system.durations],
            "active": [[bool(flag) for flag in row] for row in system.active],
        }
    return {
        "A": system.A.tolist(),
        "B": system.B.tolist(),
        "C": system.C.tolist(),
        "D": system.D.tolist(),
        "blocks": [_block_record(b) for b in system.blocks],
    }


def load_system(data, *, where: str = ""):
    """The system of :func:`system_record`'s dict (CertificateError naming ``where`` if it is
    malformed)."""
    if not isinstance(data, dict):
        raise CertificateError(f"{where}system must be an object")
    if "segments" in data:
        try:
            segments = [
                load_system(segment, where=f"{where}segments[{k}].")
                for k, segment in enumerate(data["segments"])
            ]
            return PiecewiseSystem(segments, data["durations"], data.get("active"))
        except KeyError as missing:
            raise CertificateError(f"{where}system.{missing.args[0]} is missing") from None
        except (TypeError, ValueError) as error:
            raise CertificateError(f"{where}system is malformed: {error}") from None
    try:
        matrices = {name: np.array(data[name], dtype=float) for name in "ABCD"}
        blocks = [_block(b, k, where) for k, b in enumerate(data.get("blocks", []))]
        return UncertainSystem(**matrices, blocks=blocks)
    except KeyError as missing:
        raise CertificateError(f"{where}system.{missing.args[0]} is missing") from None
    except (TypeError, ValueError) as error:
        raise CertificateError(f"{where}system is malformed: {error}") from None


def _load_claim(record: dict, where: str) -> Claim:
    gamma = _number(record, "gamma", positive=True, where=where)
    horizon = _number(record, "horizon", positive=True, where=where)
    measure = record.get("measure")
    if measure not in ("terminal", "energy"):
        raise CertificateError(f"{where}measure must be 'terminal' or 'energy'; got {measure!r}")
    if "system" not in record:
        raise CertificateError(f"{where}system is missing")
    system = load_system(record["system"], where=where)
    if record.get("system_sha256") != system_hash(system):
        raise CertificateError(
            f"{where}system_sha256 does not match the system's matrices and blocks: the file "
            "was edited after it was written"
        )
    multipliers = record.get("multipliers")
    if not isinstance(multipliers, dict):
        raise CertificateError(f"{where}multipliers must be an object of label to matrix")
    try:
        multipliers = {k: np.array(v, dtype=float) for k, v in multipliers.items()}
    except (TypeError, ValueError) as error:
        raise CertificateError(f"{where}multipliers are malformed: {error}") from None
    return Claim(system, gamma, horizon, measure, multipliers, where)


def _block_record(block) -> dict:
    if isinstance(block, DynamicUncertainty):
        return {
            "type": "dynamic",
            "bound": block.bound,
            "inputs": block.inputs,
            "outputs": block.outputs,
            "basis_order": block.basis_order,
            "basis_pole": block.basis_pole,
        }
    return {
        "type": "delay",
        "max_delay": block.max_delay,
        "channels": block.channels,
        "cover": block.cover,
        "basis_order": block.basis_order,
        "basis_pole": block.basis_pole,
        "nonexpansive": block.nonexpansive,
    }


def _block(record, index: int, where: str = ""):
    if not isinstance(record, dict) or record.get("type") not in ("dynamic", "delay"):
        raise CertificateError(f"{where}system.blocks[{index}] must have type 'dynamic' or 'delay'")
    fields = {k: v for k, v in record.items() if k != "type"}
    kind = DynamicUncertainty if record["type"] == "dynamic" else DelayUncertainty
    try:
        return kind(**fields)
    except (TypeError, ValueError) as error:
        raise CertificateError(f"{where}system.blocks[{index}] is malformed: {error}") from None


def _is_number(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)


def _number(record: dict, name: str, *, positive: bool, where: str = "") -> float:
    value = record.get(name)
    if not _is_number(value):
        raise CertificateError(f"{where}{name} must be a finite number; got {value!r}")
    if positive and value <= 0:
        raise CertificateError(f"{where}{name} must be > 0; got {value!r}")
    if not positive and value < 0:
        raise CertificateError(f"{where}{name} must be >= 0; got {value!r}")
    return float(value)


def _finite_or_none(value: float):
    return float(value) if math.isfinite(value) else None
