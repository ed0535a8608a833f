"""Certificates re-checked independently: :func:`verify_certificate` rebuilds the IQC
multipliers from the file and integrates the Riccati equation at the claimed gamma with
scipy's ODE solver (the hidden escape and the admissibility checked first), and says whether
the claim holds (:class:`Verification`).
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import BrokenExecutor, ProcessPoolExecutor
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from .._validation import worker_count
from .certificate import (
    PSD_TOLERANCE,
    VERIFY_RTOL,
    Certificate,
    CertificateError,
    Claim,
    _extended,
    load_certificate,
    system_hash,
)
from .piecewise import PiecewiseExtended, PiecewiseSystem, solve_piecewise
from .riccati import feasibility_margin, solve_rde
from .uncertainty import DynamicUncertainty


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
