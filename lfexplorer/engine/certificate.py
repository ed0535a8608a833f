"""Certificates as files: a bound's claim, its multipliers, and an independent re-check.

A certificate says: *for this system and this IQC class, with these multipliers, the Riccati
differential equation exists on [0, T] at level gamma*, which proves that the worst-case gain
is at most gamma. :func:`save_certificate` writes it as JSON (the system's matrices and
blocks with a SHA-256 hash, the multiplier matrices by label, gamma, T, the measure and the
versions that produced it). :func:`verify_certificate` rebuilds the extended system from the
file and integrates the Riccati equation with scipy's ODE solver, not with the Hamiltonian
stepping that produced the bound, so the check shares no solver with the claim.

Only time-invariant bounds (:class:`lfexplorer.UncertainSystem`) have certificates for now.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import platform
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np
import scipy

from ..extended import ExtendedSystem
from ..riccati import feasibility_margin, solve_rde
from ..system import UncertainSystem
from ..uncertainty import DelayUncertainty, DynamicUncertainty

FORMAT = "lfexplorer-certificate/1"
#: Relative tolerance of the ODE re-check.
VERIFY_RTOL = 1e-9
#: Smallest eigenvalue of a multiplier matrix tolerated, relative to its largest (rounding).
PSD_TOLERANCE = 1e-10


class CertificateError(ValueError):
    """A certificate file that cannot be read: the message names the field that is wrong."""


class Verdict(StrEnum):
    """Outcome of :func:`verify_certificate`."""

    HOLDS = "holds"
    FAILS = "fails"
    REFUSED = "refused"


@dataclass(frozen=True)
class Verification:
    """What :func:`verify_certificate` found.

    Attributes
    ----------
    verdict : Verdict
        HOLDS: the RDE exists at gamma on [0, T] (the bound is proven). FAILS: it does not, or
        the multipliers are not admissible. REFUSED: the certificate is for another system.
    message : str
    gamma : float
        The claimed bound.
    margin : float
        The ODE solve's feasibility margin (> 0 when it exists; nan if not solved).
    """

    verdict: Verdict
    message: str
    gamma: float
    margin: float = math.nan

    @property
    def holds(self) -> bool:
        return self.verdict is Verdict.HOLDS


def system_hash(system: UncertainSystem) -> str:
    """SHA-256 of the system's matrices (float64, C order, with shapes) and blocks."""
    digest = hashlib.sha256()
    for name in "ABCD":
        matrix = np.ascontiguousarray(getattr(system, name), dtype="<f8")
        digest.update(f"{name}{matrix.shape}".encode())
        digest.update(matrix.tobytes())
    digest.update(json.dumps([_block_record(b) for b in system.blocks], sort_keys=True).encode())
    return digest.hexdigest()


def certificate_record(result) -> dict:
    """The JSON-ready record of a :class:`lfexplorer.WorstCaseGainResult`."""
    from .. import __version__

    system = getattr(result, "system", None)
    if system is None:
        raise ValueError(
            "this bound combines several claims (the time-shift delay model's fixed delays, "
            "curvature and cells), which one certificate file cannot hold yet; analyse with "
            "delay_model='cover' for a bound with a certificate"
        )
    if not isinstance(system, UncertainSystem):
        raise ValueError(
            "only bounds of a time-invariant UncertainSystem have a certificate file; this "
            f"result's system is {type(system).__name__} (for a formation, use "
            "delay_model='cover', whose bound is one time-invariant claim)"
        )
    if not math.isfinite(result.gamma):
        raise ValueError(
            f"there is no bound to certify: status {result.status!s} ({result.message})"
        )
    reduced = system.without_trivial_blocks()
    iqc = ExtendedSystem.build(reduced, result.measure).iqc
    return {
        "format": FORMAT,
        "claim": (
            f"the worst-case gain is at most gamma = {result.gamma!r} over T = "
            f"{result.horizon!r} s ({result.measure} measure): the Riccati equation of the "
            "system with these IQC multipliers exists on [0, T] at that level"
        ),
        "gamma": float(result.gamma),
        "horizon": float(result.horizon),
        "measure": result.measure,
        "system": {
            "A": system.A.tolist(),
            "B": system.B.tolist(),
            "C": system.C.tolist(),
            "D": system.D.tolist(),
            "blocks": [_block_record(b) for b in system.blocks],
        },
        "system_sha256": system_hash(system),
        "iqc": {"labels": list(iqc.labels), "sizes": list(iqc.sizes)},
        "multipliers": {label: np.asarray(X).tolist() for label, X in result.multipliers.items()},
        "class_lower_bound": _finite_or_none(result.class_lower_bound),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "versions": {
            "lfexplorer": __version__,
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "python": platform.python_version(),
        },
    }


def save_certificate(result, path) -> Path:
    """Write the certificate of ``result`` as JSON to ``path``; returns the path.

    Raises
    ------
    ValueError
        For a result without a finite bound, or of a piecewise system.
    """
    record = certificate_record(result)
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise FileNotFoundError(f"path's folder {str(path.parent)!r} does not exist")
    path.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return path


@dataclass(frozen=True)
class Certificate:
    """A parsed certificate file."""

    system: UncertainSystem
    gamma: float
    horizon: float
    measure: str
    multipliers: dict
    record: dict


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
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CertificateError(f"{str(path)!r} is not a JSON certificate: {error}") from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        found = record.get("format") if isinstance(record, dict) else type(record).__name__
        raise CertificateError(f"format must be {FORMAT!r}; got {found!r}")
    gamma = _number(record, "gamma", positive=True)
    horizon = _number(record, "horizon", positive=True)
    measure = record.get("measure")
    if measure not in ("terminal", "energy"):
        raise CertificateError(f"measure must be 'terminal' or 'energy'; got {measure!r}")
    data = record.get("system")
    if not isinstance(data, dict):
        raise CertificateError("system must be an object with A, B, C, D and blocks")
    try:
        matrices = {name: np.array(data[name], dtype=float) for name in "ABCD"}
        blocks = [_block(b, k) for k, b in enumerate(data.get("blocks", []))]
        system = UncertainSystem(**matrices, blocks=blocks)
    except KeyError as missing:
        raise CertificateError(f"system.{missing.args[0]} is missing") from None
    except (TypeError, ValueError) as error:
        raise CertificateError(f"system is malformed: {error}") from None
    if record.get("system_sha256") != system_hash(system):
        raise CertificateError(
            "system_sha256 does not match the system's matrices and blocks: the file was "
            "edited after it was written"
        )
    multipliers = record.get("multipliers")
    if not isinstance(multipliers, dict):
        raise CertificateError("multipliers must be an object of label to matrix")
    try:
        multipliers = {k: np.array(v, dtype=float) for k, v in multipliers.items()}
    except (TypeError, ValueError) as error:
        raise CertificateError(f"multipliers are malformed: {error}") from None
    return Certificate(system, gamma, horizon, measure, multipliers, record)


def verify_certificate(certificate, *, system: UncertainSystem | None = None) -> Verification:
    """Re-check a certificate with scipy's ODE solver.

    Parameters
    ----------
    certificate : str, Path or Certificate
    system : UncertainSystem, optional
        The system the caller means: a certificate for any other system is REFUSED.

    Returns
    -------
    Verification

    Raises
    ------
    CertificateError
        For a malformed file (see :func:`load_certificate`).
    """
    if not isinstance(certificate, Certificate):
        certificate = load_certificate(certificate)
    gamma = certificate.gamma
    if system is not None and system_hash(system) != system_hash(certificate.system):
        return Verification(
            Verdict.REFUSED,
            "this certificate is for another system (its matrices or blocks differ from the "
            f"system given: hash {certificate.record['system_sha256'][:12]}... against "
            f"{system_hash(system)[:12]}...)",
            gamma,
        )
    reduced = certificate.system.without_trivial_blocks()
    extended = ExtendedSystem.build(reduced, certificate.measure)
    iqc = extended.iqc
    if set(certificate.multipliers) != set(iqc.labels):
        raise CertificateError(
            f"multipliers must have the labels {sorted(iqc.labels)} of this system's IQC "
            f"class; got {sorted(certificate.multipliers)}"
        )
    matrices = []
    for label, size in zip(iqc.labels, iqc.sizes, strict=True):
        X = certificate.multipliers[label]
        if X.shape != (size, size) or not np.all(np.isfinite(X)):
            raise CertificateError(
                f"multipliers[{label!r}] must be a finite {size}x{size} matrix; got shape "
                f"{X.shape}"
            )
        if not np.allclose(X, X.T, rtol=1e-12, atol=0.0):
            return Verification(
                Verdict.FAILS, f"multipliers[{label!r}] is not symmetric: no valid IQC", gamma
            )
        values = np.linalg.eigvalsh(X)
        if values[0] < -PSD_TOLERANCE * max(float(np.abs(values).max()), 1e-300):
            return Verification(
                Verdict.FAILS,
                f"multipliers[{label!r}] is not positive semidefinite (smallest eigenvalue "
                f"{values[0]:.3g}): it is not a valid IQC multiplier",
                gamma,
            )
        matrices.append(X)
    M = iqc.multiplier(matrices)
    data = extended.riccati_data(M, gamma)
    if data is None:
        return Verification(
            Verdict.FAILS,
            f"R is not negative definite at gamma = {gamma:.6g}: the claim does not hold",
            gamma,
        )
    solution = solve_rde(data, certificate.horizon, method="ode", rtol=VERIFY_RTOL)
    margin = feasibility_margin(solution, certificate.horizon, data.scale)
    if margin > 0:
        return Verification(
            Verdict.HOLDS,
            f"the claim holds: the Riccati equation exists on [0, {certificate.horizon:g}] s "
            f"at gamma = {gamma:.6g} (scipy ODE solver, rtol {VERIFY_RTOL:g}), so the "
            f"worst-case gain ({certificate.measure}) is at most {gamma:.6g}",
            gamma,
            margin,
        )
    return Verification(
        Verdict.FAILS,
        f"the claim does not hold: the Riccati equation escapes before t = 0 at gamma = "
        f"{gamma:.6g} with these multipliers (scipy ODE solver)",
        gamma,
        margin,
    )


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


def _block(record, index: int):
    if not isinstance(record, dict) or record.get("type") not in ("dynamic", "delay"):
        raise CertificateError(f"system.blocks[{index}] must have type 'dynamic' or 'delay'")
    fields = {k: v for k, v in record.items() if k != "type"}
    kind = DynamicUncertainty if record["type"] == "dynamic" else DelayUncertainty
    try:
        return kind(**fields)
    except (TypeError, ValueError) as error:
        raise CertificateError(f"system.blocks[{index}] is malformed: {error}") from None


def _number(record: dict, name: str, *, positive: bool) -> float:
    value = record.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise CertificateError(f"{name} must be a finite number; got {value!r}")
    if positive and value <= 0:
        raise CertificateError(f"{name} must be > 0; got {value!r}")
    return float(value)


def _finite_or_none(value: float):
    return float(value) if math.isfinite(value) else None
