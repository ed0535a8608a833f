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
import multiprocessing
import platform
from concurrent.futures import BrokenExecutor, ProcessPoolExecutor
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np
import scipy

from .._validation import worker_count
from .extended import ExtendedSystem
from .piecewise import PiecewiseExtended, PiecewiseSystem, solve_piecewise
from .riccati import feasibility_margin, solve_rde
from .system import UncertainSystem
from .uncertainty import DelayUncertainty, DynamicUncertainty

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


def verify_certificate(
    certificate, *, system=None, n_jobs: int | None = None, consistency=None
) -> Verification:
    """Re-check a certificate with scipy's ODE solver.

    The checks run cheapest first and the first failure is reported: the structure
    (:func:`load_certificate`); for "delay-cells", that every claim has the certificate's
    horizon, measure and uncertainty set, that no fixed delay is claimed twice, and that the
    cells cover ``[0, max_delay]`` one after the other with a claim at both ends of each and a
    bound of at most gamma; then ``consistency``; then every multiplier's admissibility
    (symmetric, PSD); last, one ODE solve of the Riccati equation per claim.

    Parameters
    ----------
    certificate : str, Path or Certificate
    system : UncertainSystem, optional
        The system the caller means (single-claim certificates): a certificate for any other
        system is REFUSED.
    n_jobs : int, optional
        Processes for the claims of a "delay-cells" certificate (one Riccati equation each),
        counted as joblib does (None: one per CPU). The verdict does not depend on it.
    consistency : callable, optional
        ``consistency(certificate) -> str | None``: why the claims do not prove what the
        certificate says, beyond what this module can see (None when they do); run before
        any Riccati equation. Required for "delay-cells" (see
        :func:`lfexplorer.formation.certificate.verify_formation_certificate`): without it
        such a certificate is REFUSED. An exception other than CertificateError raised by it
        counts as a failure.

    Returns
    -------
    Verification
        Never raises for a well-formed file: a claim that cannot be re-checked numerically
        (scipy or LAPACK errors, overflow, non-finite values) FAILS, with the reason.

    Raises
    ------
    CertificateError
        For a malformed file (see :func:`load_certificate`), or multipliers whose labels or
        shapes are not those of the claim's IQC class.
    """
    if not isinstance(certificate, Certificate):
        certificate = load_certificate(certificate)
    gamma = certificate.gamma
    if system is not None and (
        certificate.kind != "bound" or system_hash(system) != system_hash(certificate.system)
    ):
        return Verification(
            Verdict.REFUSED,
            "this certificate is for another system (its matrices or blocks differ from the "
            f"system given: hash {system_hash(certificate.system)[:12]}... against "
            f"{system_hash(system)[:12]}...)",
            gamma,
        )
    if certificate.kind == "delay-cells":
        if consistency is None:
            return Verification(
                Verdict.REFUSED,
                "a delay-cells certificate is a proof about a formation: its claims must be "
                "checked against the base system and the scenario, which this module cannot "
                "do; verify it with lfexplorer.formation.certificate."
                "verify_formation_certificate (or 'lfexplorer verify PATH')",
                gamma,
            )
        failure = _check_shared(certificate) or _check_cells(certificate)
        if failure is not None:
            return Verification(Verdict.FAILS, failure, gamma)
    if consistency is not None:
        try:
            failure = consistency(certificate)
        except CertificateError:
            raise
        except Exception as error:  # a check that cannot be made is not passed
            failure = f"the certificate cannot be checked: {type(error).__name__}: {error}"
        if failure is not None:
            return Verification(Verdict.FAILS, failure, gamma)
    for claim in certificate.claims:
        failure = _admissibility(claim)
        if failure is not None:
            return Verification(Verdict.FAILS, failure, gamma)
    margins = []
    for failure, margin in _verified(certificate.claims, n_jobs):
        if failure is not None:  # in the claims' order: the first failure is reported
            return Verification(Verdict.FAILS, failure, gamma, margin)
        margins.append(margin)
    if certificate.kind == "bound":
        claim = certificate.claims[0]
        return Verification(
            Verdict.HOLDS,
            f"the claim holds: the Riccati equation exists on [0, {claim.horizon:g}] s at "
            f"gamma = {gamma:.6g} (scipy ODE solver, rtol {VERIFY_RTOL:g}), so the worst-case "
            f"gain ({claim.measure}) is at most {gamma:.6g}",
            gamma,
            margins[0],
        )
    return Verification(
        Verdict.HOLDS,
        f"the claim holds: all {len(certificate.claims) - 1} fixed-delay claims and the "
        f"curvature claim hold (scipy ODE solver, rtol {VERIFY_RTOL:g}) and the "
        f"{len(certificate.record['cells'])} cells cover [0, "
        f"{certificate.record['max_delay']:g}] s with bounds of at most {gamma:.6g}",
        gamma,
        min(margins),
    )


def uncertainty_set(system) -> tuple:
    """What a system's blocks say about the uncertainty, without the IQC options.

    ``("dynamic", bound, inputs, outputs)`` or ``("delay", max_delay, channels)`` per block:
    the basis, the cover and the non-expansiveness IQC are choices of the proof, free for
    each claim, while the set of operators is what the claim is about.
    """
    blocks = system.segments[0].blocks if isinstance(system, PiecewiseSystem) else system.blocks
    return tuple(
        ("dynamic", float(b.bound), int(b.inputs), int(b.outputs))
        if isinstance(b, DynamicUncertainty)
        else ("delay", float(b.max_delay), int(b.channels))
        for b in blocks
    )


def _verified(claims, n_jobs):
    """``_verify_claim`` of each claim, in order, on up to ``n_jobs`` processes.

    Spawned processes of the standard library's pool: a claim's ODE solve holds its dense
    Jacobian (300 MB for 78 states), which loky's workers take for a memory leak. When the
    pool breaks (a worker died, or workers cannot be started, e.g. from an interactive
    session without a main module), the claims not yet re-checked are re-checked in this
    process: a verdict never depends on the pool.
    """
    jobs = min(worker_count(n_jobs), len(claims))
    if jobs == 1 or multiprocessing.current_process().daemon:
        yield from map(_verify_claim, claims)
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        futures = [pool.submit(_verify_claim, claim) for claim in claims]
        try:
            for k, future in enumerate(futures):
                try:
                    yield future.result()
                except BrokenExecutor:
                    yield from map(_verify_claim, claims[k:])
                    return
        finally:
            pool.shutdown(cancel_futures=True)


def _check_shared(certificate: Certificate) -> str | None:
    """Why the claims of a "delay-cells" certificate are not about one problem (or None):
    they must share its horizon, measure and uncertainty set, and no delay is claimed twice."""
    record = certificate.record
    horizon, measure = record["horizon"], record["measure"]
    reference = uncertainty_set(certificate.claims[0].system)
    # A formation whose observed follower has its own gust: a fixed delay tau's system runs
    # over T + tau (its frame starts tau early; the formation verifier rebuilds each system).
    grows = bool(record.get("own_gust_frame", False))
    delays = [delay for delay, _ in certificate.points] + [0.0]
    for claim, delay in zip(certificate.claims, delays, strict=True):
        name = claim.where.rstrip(".")
        allowed = horizon + delay if grows else horizon
        if not math.isclose(claim.horizon, allowed, rel_tol=1e-12, abs_tol=0.0):
            return (
                f"{name} is over T = {claim.horizon:g} s, not the certificate's horizon "
                f"{allowed:g} s: the claims do not bound one problem"
            )
        if claim.measure != measure:
            return f"{name} has measure {claim.measure!r}, not the certificate's {measure!r}"
        if uncertainty_set(claim.system) != reference:
            return (
                f"{name} is about another uncertainty set than points[0] (blocks "
                f"{uncertainty_set(claim.system)} against {reference})"
            )
    seen = {}
    for k, (delay, _) in enumerate(certificate.points):
        if delay in seen:
            return f"points[{k}] claims the delay {delay:g} s again (as points[{seen[delay]}] does)"
        seen[delay] = k
    return None


def _check_cells(certificate: Certificate) -> str | None:
    """Why the cells do not prove the bound (None if they do)."""
    record = certificate.record
    at = {delay: claim.gamma for delay, claim in certificate.points}
    kappa = certificate.curvature.gamma
    max_delay = record["max_delay"]
    cells = sorted(record["cells"])
    if not cells or cells[0][0] != 0.0 or cells[-1][1] < max_delay:
        return f"the cells do not cover [0, {max_delay:g}] s"
    for (low, high), following in zip(cells, [*cells[1:], None], strict=True):
        if not low < high:
            return f"cell [{low:g}, {high:g}] s is empty or reversed"
        if following is not None and following[0] != high:
            return f"the cells leave a gap or overlap after {high:g} s"
        if low not in at or high not in at:
            return f"cell [{low:g}, {high:g}] s has no claim at one of its ends"
        bound = max(at[low], at[high]) + (high - low) ** 2 / 8.0 * kappa
        if bound > certificate.gamma * (1 + 1e-12):
            return (
                f"cell [{low:g}, {high:g}] s is bounded by {bound:.6g} only, more than the "
                f"claimed {certificate.gamma:.6g}"
            )
    return None


def _admissibility(claim: Claim) -> str | None:
    """Why the claim's multipliers are not a valid IQC multiplier (None if they are).

    Raises CertificateError when their labels or shapes are not the IQC class's.
    """
    try:
        iqc = _extended(claim.system, claim.measure).iqc
    except Exception as error:  # e.g. feedthrough to e under the terminal measure
        return _not_rechecked(claim, error)
    where = claim.where
    if set(claim.multipliers) != set(iqc.labels):
        raise CertificateError(
            f"{where}multipliers must have the labels {sorted(iqc.labels)} of this system's "
            f"IQC class; got {sorted(claim.multipliers)}"
        )
    for label, size in zip(iqc.labels, iqc.sizes, strict=True):
        X = claim.multipliers[label]
        if X.shape != (size, size) or not np.all(np.isfinite(X)):
            raise CertificateError(
                f"{where}multipliers[{label!r}] must be a finite {size}x{size} matrix; got "
                f"shape {X.shape}"
            )
        if not np.allclose(X, X.T, rtol=1e-12, atol=0.0):
            return f"{where}multipliers[{label!r}] is not symmetric: no valid IQC"
        try:
            values = np.linalg.eigvalsh(X)
        except np.linalg.LinAlgError as error:
            return _not_rechecked(claim, error)
        if values[0] < -PSD_TOLERANCE * max(float(np.abs(values).max()), 1e-300):
            return (
                f"{where}multipliers[{label!r}] is not positive semidefinite (smallest "
                f"eigenvalue {values[0]:.3g}): it is not a valid IQC multiplier"
            )
    return None


def _not_rechecked(claim: Claim, error: BaseException) -> str:
    name = claim.where.rstrip(".") or "the claim"
    return (
        f"the claim does not hold: the Riccati equation of {name} cannot be re-checked "
        f"numerically at gamma = {claim.gamma:.6g} ({type(error).__name__}: {error})"
    )


def _verify_claim(claim: Claim) -> tuple[str | None, float]:
    """``(why it fails or None, the ODE solve's margin)``; never raises."""
    try:
        failure = _admissibility(claim)
        if failure is not None:
            return failure, math.nan
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return _solve_claim(claim)
    except Exception as error:  # scipy, LAPACK, overflow: the claim is not re-checked
        return _not_rechecked(claim, error), math.nan


def _solve_claim(claim: Claim) -> tuple[str | None, float]:
    extended = _extended(claim.system, claim.measure)
    iqc = extended.iqc
    where = claim.where
    M = iqc.multiplier([claim.multipliers[label] for label in iqc.labels])
    gamma = claim.gamma
    if isinstance(extended, PiecewiseExtended):
        solution = solve_piecewise(extended, M, gamma, method="ode")
        if solution is None:
            return f"{where}R is not negative definite at gamma = {gamma:.6g}", math.nan
        if solution.exists:
            if not np.all(np.isfinite(solution.P0)):
                raise FloatingPointError("the solution P(0) is not finite")
            return None, 1.0
        return (
            f"the claim does not hold: {where}the piecewise Riccati equation escapes (segment "
            f"{solution.segment}) at gamma = {gamma:.6g} with these multipliers (scipy ODE "
            "solver)",
            -1.0,
        )
    data = extended.riccati_data(M, gamma)
    if data is None:
        return (
            f"{where}R is not negative definite at gamma = {gamma:.6g}: the claim does not hold",
            math.nan,
        )
    solution = solve_rde(data, claim.horizon, method="ode", rtol=VERIFY_RTOL)
    if solution.exists and not np.all(np.isfinite(solution.P0)):
        raise FloatingPointError("the solution P(0) is not finite")
    margin = feasibility_margin(solution, claim.horizon, data.scale)
    if not math.isfinite(margin):
        raise FloatingPointError(f"the feasibility margin is {margin}")
    if margin > 0:
        return None, margin
    return (
        f"the claim does not hold: {where}the Riccati equation escapes before t = 0 at gamma = "
        f"{gamma:.6g} with these multipliers (scipy ODE solver)",
        margin,
    )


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


def load_system(data, where: str = ""):
    """The system of :func:`system_record`'s dict (CertificateError naming ``where`` if it is
    malformed)."""
    if not isinstance(data, dict):
        raise CertificateError(f"{where}system must be an object")
    if "segments" in data:
        try:
            segments = [
                load_system(segment, f"{where}segments[{k}].")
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
    system = load_system(record["system"], where)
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
