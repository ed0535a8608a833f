"""A formation's certificate: a proof about a scenario, and its re-check.

A time-shift bound is written as kind "delay-cells" (:func:`shift_certificate_record`): every
fixed delay's claim, the curvature claim and the cells, as :mod:`lfexplorer.engine.certificate`
writes them, and what makes them a proof about *this* formation: the base (undelayed) system,
the observed follower, T, the uncertainty bound b, tau_max and the scenario's fields. A
single-claim bound of a formation (kind "bound") carries the scenario's fields too
(:func:`bound_certificate_record`).

:func:`verify_formation_certificate` checks, cheapest first (the first failure is reported):

1. the file's structure and hashes (:func:`lfexplorer.engine.certificate.load_certificate`;
   a malformed file raises CertificateError), the scenario's fields (a valid
   :class:`~lfexplorer.Scenario`), and that the analysed scenario is the scenario or its
   :meth:`~lfexplorer.Scenario.reduced` form (up to the proof's own choices,
   :data:`PROOF_OPTIONS`);
2. (delay-cells) that every claim has the certificate's horizon, measure and uncertainty
   set, and the cells cover ``[0, tau_max]`` with a claim at both ends of each
   (:func:`~lfexplorer.engine.verification.verify_certificate`);
3. that T, b, tau_max and the observed follower are the analysed scenario's, the measure
   terminal;
4. (delay-cells) that every fixed-delay system is
   ``ShiftedFormation(base, observed, T).at_delay(delay)`` and the curvature system is
   ``derivative_system(2)`` of the same base (within :data:`REBUILD_TOLERANCE`);
5. that the base (or the single claim's system) is the scenario's linearization, within
   :data:`LINEARIZATION_TOLERANCE`;
6. every multiplier's admissibility, then every Riccati equation with scipy's ODE solver.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..engine import (
    Certificate,
    CertificateError,
    PiecewiseSystem,
    Verification,
    certificate_record,
    claim_record,
    delay_cells_record,
    load_certificate,
    load_system,
    system_hash,
    system_record,
    uncertainty_set,
    verify_certificate,
)
from .scenario import Scenario
from .shift import ShiftedFormation, shifted_formation
from .uav.params import ControllerGains, QuadcopterParameters

#: Largest difference between a stored system and the one rebuilt from the base, relative to
#: the larger of the two matrices' largest entries (per block of channels). The rebuild
#: repeats the writer's arithmetic on the same numbers (copies, zeroed rows, ``C_m A A``), so
#: only the summation order of another machine's BLAS can differ: about n eps.
REBUILD_TOLERANCE = 1e-9
#: Largest difference between the base and the scenario's re-linearization, relative to the
#: larger of the two matrices' largest entries, per block of channels (A, B_w, B_d, C_v, C_e
#: and the blocks of D). Measured on the pair: re-linearizing the same scenario twice gives
#: bit-identical matrices on one machine; the central differences (steps 1e-6 (1 + |x|))
#: amplify another platform's last-bit differences of the model to about 1e-10. A scenario
#: field changed by 1e-7 relative (speed 10 -> 10.000001 m/s) moves A and C_v by 1e-7.
LINEARIZATION_TOLERANCE = 1e-6
#: Scenario fields that choose the proof (IQC bases, the delay's IQC options, how delays are
#: analysed), not the set of operators the bound is about: the analysed scenario may differ
#: from the scenario in these.
PROOF_OPTIONS = (
    "basis_order",
    "basis_pole",
    "delay_cover",
    "delay_basis_order",
    "delay_basis_pole",
    "nonexpansive",
    "delay_model",
)
#: Blocks of channels compared one by one (each against its own scale).
_PARTS = ("A", "B_w", "B_d", "C_v", "C_e", "D_vw", "D_vd", "D_ew", "D_ed")


# Writing ------------------------------------------------------------------------------------
def scenario_record(scenario: Scenario) -> dict:
    """A :class:`~lfexplorer.Scenario` as a JSON-ready dict of its fields (the vehicle and the
    controller as dicts of theirs); :func:`scenario_from_record` rebuilds it."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    return dataclasses.asdict(scenario)


def scenario_from_record(data, name: str = "scenario") -> Scenario:
    """The :class:`~lfexplorer.Scenario` of :func:`scenario_record`'s dict.

    Raises
    ------
    CertificateError
        When ``data`` is not such a dict or the scenario rejects a value (the message names
        ``name`` and the field).
    """
    if not isinstance(data, dict):
        raise CertificateError(f"{name} must be an object of the scenario's fields")
    known = {f.name for f in dataclasses.fields(Scenario)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise CertificateError(f"{name} has fields that a Scenario does not have: {unknown}")
    fields = dict(data)
    for key, kind in (("vehicle", QuadcopterParameters), ("controller", ControllerGains)):
        if key in fields:
            if not isinstance(fields[key], dict):
                raise CertificateError(f"{name}.{key} must be an object of {kind.__name__} fields")
            try:
                fields[key] = kind(**fields[key])
            except (TypeError, ValueError) as error:
                raise CertificateError(f"{name}.{key} is malformed: {error}") from None
    try:
        return Scenario(**fields)
    except (TypeError, ValueError) as error:
        raise CertificateError(f"{name} is not a valid scenario: {error}") from None


def _scenario_fields(analysis) -> dict:
    analysed = analysis.analysed if analysis.analysed is not None else analysis.scenario
    return {
        "scenario": scenario_record(analysis.scenario),
        "analysed": scenario_record(analysed),
        "delay_model": analysis.delay_model,
    }


def bound_certificate_record(analysis) -> dict:
    """The single-claim ("bound") record of a :class:`lfexplorer.FormationAnalysis` without
    delay cells, with the scenario's fields, so that verify re-linearizes it.

    Raises
    ------
    ValueError
        Without a finite bound.
    """
    record = certificate_record(analysis.result)
    record.update(_scenario_fields(analysis))
    return record


def shift_certificate_record(analysis) -> dict:
    """The "delay-cells" record of a :class:`lfexplorer.FormationAnalysis` with the shift.

    Delay 0 is the undelayed formation's time-invariant claim; every other fixed delay is a
    piecewise claim (the follower frozen for its last tau seconds) with the multipliers that
    certified it; the curvature bound is the analysis of the follower's acceleration part.
    The record also holds the base system, the observed follower, b and the scenario's fields.

    Raises
    ------
    ValueError
        Without a finite bound or without delay cells.
    """
    cover, undelayed, curvature = analysis.cover, analysis.undelayed, analysis.curvature
    if cover is None or undelayed is None or curvature is None:
        raise ValueError("this analysis has no delay cells (no time shift, or no delay)")
    if not math.isfinite(analysis.gamma):
        raise ValueError(f"there is no bound to certify: {analysis.message}")
    shifted = shifted_formation(analysis.analysed)
    horizon = shifted.horizon
    later = undelayed.multipliers
    if cover.multipliers is not None:
        later = dict(zip(undelayed.multipliers, cover.multipliers, strict=True))
    points = []
    for point in cover.points:
        if point.delay == 0.0:
            claim = claim_record(
                undelayed.system, undelayed.multipliers, point.bound, horizon, "terminal"
            )
        else:
            system = shifted.piecewise_at(point.delay)
            claim = claim_record(system, later, point.bound, system.horizon, "terminal")
        points.append((point.delay, claim))
    kappa = claim_record(
        curvature.system, curvature.multipliers, curvature.gamma, horizon, "terminal"
    )
    return delay_cells_record(
        analysis.gamma,
        points,
        kappa,
        [(cell.low, cell.high) for cell in cover.cells],
        analysis.analysed.max_delay,
        horizon=horizon,
        measure="terminal",
        extra={
            "observed": int(shifted.observed),
            "own_gust_frame": bool(shifted.own_gust.size),
            "bound": float(analysis.analysed.bound),
            "base": system_record(shifted.system),
            "base_sha256": system_hash(shifted.system),
            **_scenario_fields(analysis),
        },
    )


# Verifying ----------------------------------------------------------------------------------
def verify_formation_certificate(certificate, *, n_jobs: int | None = None) -> Verification:
    """Re-check any certificate: a formation's against its scenario, others as claims.

    "delay-cells" certificates and "bound" certificates that name a scenario get every check
    of the module docstring; a "bound" certificate without a scenario is a claim about its
    system only (:func:`lfexplorer.engine.verification.verify_certificate`), and says so.

    Parameters
    ----------
    certificate : str, Path or Certificate
    n_jobs : int, optional
        Processes for the Riccati re-checks (None: one per CPU); the verdict does not depend
        on it.

    Returns
    -------
    Verification
        Never raises for a well-formed file: anything that cannot be checked fails.

    Raises
    ------
    CertificateError
        For a malformed file (the message names the field).
    """
    if not isinstance(certificate, Certificate):
        certificate = load_certificate(certificate)
    if certificate.kind == "delay-cells" or "scenario" in certificate.record:
        verification = verify_certificate(
            certificate, n_jobs=n_jobs, consistency=formation_consistency
        )
        if not verification.holds:
            return verification
        rebuilt = (
            "; every fixed-delay and the curvature system is rebuilt from the base system"
            if certificate.kind == "delay-cells"
            else ""
        )
        return dataclasses.replace(
            verification,
            message=f"{verification.message}; the claims are about the scenario: its "
            f"re-linearization matches within {LINEARIZATION_TOLERANCE:g}{rebuilt}",
        )
    verification = verify_certificate(certificate, n_jobs=n_jobs)
    if not verification.holds:
        return verification
    return dataclasses.replace(
        verification,
        message=f"{verification.message} (the file names no scenario: a claim about this "
        "system only)",
    )


def formation_consistency(certificate: Certificate) -> str | None:
    """Why a formation's certificate does not prove its claim about its scenario (None if
    the claims are the ones the method needs); the Riccati equations are not solved here.

    Raises
    ------
    CertificateError
        When a field of the formation (base, observed, bound, scenario, ...) is missing or
        malformed.
    """
    record = certificate.record
    scenario = scenario_from_record(record.get("scenario"), "scenario")
    analysed = scenario_from_record(record.get("analysed"), "analysed")
    delay_model = record.get("delay_model")
    if delay_model not in ("shift", "cover"):
        raise CertificateError(f"delay_model must be 'shift' or 'cover'; got {delay_model!r}")
    if not any(_same_problem(analysed, s) for s in (scenario, scenario.reduced())):
        return (
            "the analysed scenario is neither the scenario nor its reduced form (they differ "
            f"in more than the proof's options {list(PROOF_OPTIONS)})"
        )
    if certificate.kind == "bound":
        return _single_claim(certificate.claims[0], analysed, delay_model)
    return _delay_cells(certificate, analysed, delay_model)


def _single_claim(claim, analysed: Scenario, delay_model: str) -> str | None:
    if claim.horizon != analysed.horizon:
        return (
            f"the claim is over T = {claim.horizon:g} s, the scenario's horizon is "
            f"{analysed.horizon:g} s"
        )
    if claim.measure != "terminal":
        return (
            "a formation's bound is on the terminal deviation; the claim's measure is "
            f"{claim.measure!r}"
        )
    if delay_model == "shift":
        if analysed.max_delay > 0:
            return (
                "a single time-invariant claim of the undelayed formation proves nothing about "
                f"link delays in [0, {analysed.max_delay:g}] s (that needs delay cells)"
            )
        try:
            expected = shifted_formation(analysed).system
        except ValueError as error:
            return f"the scenario's formation has no undelayed form: {error}"
        what = "the scenario's undelayed linearization"
    else:
        expected = analysed.uncertain_system()
        what = "the scenario's linearization (delays as IQC blocks)"
    return _difference("the claim's system", claim.system, expected, what, LINEARIZATION_TOLERANCE)


def _delay_cells(certificate: Certificate, analysed: Scenario, delay_model: str) -> str | None:
    """Why a delay-cells certificate is no proof about ``analysed`` (steps 3 to 5 of the
    module docstring), or None."""
    record = certificate.record
    if delay_model != "shift":
        return (
            "delay cells are a proof of the time shift; this analysis's delay_model is "
            f"{delay_model!r}"
        )
    observed, bound, base = _delay_cells_base(record)
    failure = _delay_cells_problem(certificate, analysed, base, observed, bound)
    if failure is not None:
        return failure
    try:
        gusts = shifted_formation(analysed).gusts  # which vehicle each gust pushes
        shifted = ShiftedFormation(
            base, observed, analysed.horizon, analysed.formation.parents, gusts
        )
    except (TypeError, ValueError) as error:
        return f"the base system is not a formation whose delays are exact time shifts: {error}"
    if bool(record.get("own_gust_frame", False)) != bool(shifted.own_gust.size):
        return (
            "the certificate's own_gust_frame does not say whether the scenario's observed "
            "follower has its own gust"
        )
    failure = _rebuilt_from_base(certificate, shifted)
    if failure is not None:
        return failure
    try:
        linearized = shifted_formation(analysed).system
    except ValueError as error:
        return f"the scenario's link delays are not exact time shifts: {error}"
    return _difference(
        "the base system",
        base,
        linearized,
        "the scenario's undelayed linearization",
        LINEARIZATION_TOLERANCE,
    )


def _delay_cells_base(record: dict):
    """``(observed, bound, base)`` of a delay-cells record: the observed follower, the
    uncertainty bound b and the undelayed formation's system, checked against its hash.

    Raises
    ------
    CertificateError
        When one of them is missing or malformed, or the base does not match its hash.
    """
    observed = record.get("observed")
    if isinstance(observed, bool) or not isinstance(observed, int):
        raise CertificateError(f"observed must be a vehicle index (an integer); got {observed!r}")
    bound = record.get("bound")
    if isinstance(bound, bool) or not isinstance(bound, int | float) or not math.isfinite(bound):
        raise CertificateError(f"bound must be a finite number; got {bound!r}")
    if "base" not in record:
        raise CertificateError("base (the undelayed formation's system) is missing")
    base = load_system(record["base"], where="base.")
    if isinstance(base, PiecewiseSystem):
        raise CertificateError("base must be a time-invariant system, not a piecewise one")
    if record.get("base_sha256") != system_hash(base):
        raise CertificateError(
            "base_sha256 does not match the base system's matrices and blocks: the file was "
            "edited after it was written"
        )
    return observed, bound, base


def _delay_cells_problem(
    certificate: Certificate, analysed: Scenario, base, observed: int, bound: float
) -> str | None:
    """Why the delay cells are not about the analysed scenario's problem (its T, tau_max, b,
    observed follower, the terminal measure and the vehicles' uncertainty set), or None."""
    record = certificate.record
    for name, stored, wanted in (
        ("horizon", record["horizon"], analysed.horizon),
        ("max_delay", record["max_delay"], analysed.max_delay),
        ("bound", bound, analysed.bound),
        ("observed", observed, analysed.observed_follower),
    ):
        if stored != wanted:
            return f"the certificate's {name} is {stored!r}, the scenario's is {wanted!r}"
    if record["measure"] != "terminal":
        return (
            "a formation's bound is on the terminal deviation; the measure is "
            f"{record['measure']!r}"
        )
    if uncertainty_set(base) != uncertainty_set(certificate.claims[0].system):
        return "the claims are about another uncertainty set than the base system's"
    if any(b[0] != "dynamic" or b[1] != bound for b in uncertainty_set(base)):
        return (
            f"the base system's blocks are not the vehicles' uncertainties of bound b = {bound!r}"
        )
    return None


def _rebuilt_from_base(certificate: Certificate, shifted: ShiftedFormation) -> str | None:
    """How a claim's system differs from the one rebuilt from the base (every fixed delay's
    frozen system, the curvature's ``C_m A^2`` output) beyond :data:`REBUILD_TOLERANCE`, or
    None."""
    for k, (delay, claim) in enumerate(certificate.points):
        try:
            expected = shifted.at_delay(delay)
        except ValueError as error:
            return f"points[{k}] claims the delay {delay:g} s, which has no frozen system: {error}"
        what = (
            "the base system"
            if delay == 0.0
            else f"the base system frozen for the observed follower's last {delay:g} s"
        )
        failure = _difference(
            f"points[{k}]'s system (delay {delay:g} s)",
            claim.system,
            expected,
            what,
            REBUILD_TOLERANCE,
        )
        if failure is not None:
            return failure
    return _difference(
        "the curvature claim's system",
        certificate.curvature.system,
        shifted.derivative_system(2),
        "the base system with output C_m A^2 (the observed follower's acceleration part)",
        REBUILD_TOLERANCE,
    )


def _same_problem(analysed: Scenario, scenario: Scenario) -> bool:
    """Whether two scenarios differ only in :data:`PROOF_OPTIONS` (and how the observed
    follower is named)."""
    same = {name: getattr(scenario, name) for name in PROOF_OPTIONS}
    same["observed"] = scenario.observed
    if analysed.observed_follower != scenario.observed_follower:
        return False
    return dataclasses.replace(analysed, **same) == scenario


def _difference(name: str, stored, expected, what: str, tolerance: float) -> str | None:
    """How ``stored`` differs from ``expected`` beyond ``tolerance`` (None if it does not)."""
    if isinstance(expected, PiecewiseSystem) != isinstance(stored, PiecewiseSystem):
        kind = type(stored).__name__
        return f"{name} is not {what}: it is a {kind}, where a {type(expected).__name__} is due"
    if uncertainty_set(stored) != uncertainty_set(expected):
        return (
            f"{name} is not {what}: its blocks {uncertainty_set(stored)} are not "
            f"{uncertainty_set(expected)}"
        )
    if isinstance(expected, PiecewiseSystem):
        if len(stored.segments) != len(expected.segments):
            return (
                f"{name} is not {what}: it has {len(stored.segments)} segments, not "
                f"{len(expected.segments)}"
            )
        if not _close(stored.durations, expected.durations, tolerance):
            return (
                f"{name} is not {what}: its durations {list(stored.durations)} s are not "
                f"{list(expected.durations)} s"
            )
        for j, (mine, theirs) in enumerate(zip(stored.segments, expected.segments, strict=True)):
            failure = _difference(f"{name}, segment {j},", mine, theirs, what, tolerance)
            if failure is not None:
                return failure
        if np.asarray(stored.active).tolist() != np.asarray(expected.active).tolist():
            return f"{name} is not {what}: its IQC windows (active) differ"
        return None
    for part in ("A", "B", "C", "D"):
        if getattr(stored, part).shape != getattr(expected, part).shape:
            return (
                f"{name} is not {what}: its {part} has shape {getattr(stored, part).shape}, "
                f"not {getattr(expected, part).shape}"
            )
    for part in _PARTS:
        mine, theirs = getattr(stored, part), getattr(expected, part)
        if not _close(mine, theirs, tolerance):
            scale = max(float(np.abs(mine).max(initial=0.0)), float(np.abs(theirs).max()))
            relative = float(np.abs(mine - theirs).max()) / scale
            return (
                f"{name} is not {what}: its {part} differs by {relative:.3g} relative to its "
                f"largest entry (tolerance {tolerance:g})"
            )
    return None


def _close(mine, theirs, tolerance: float) -> bool:
    mine, theirs = np.asarray(mine, float), np.asarray(theirs, float)
    if mine.shape != theirs.shape or not np.all(np.isfinite(mine)):
        return False
    scale = max(float(np.abs(mine).max(initial=0.0)), float(np.abs(theirs).max(initial=0.0)))
    return float(np.abs(mine - theirs).max(initial=0.0)) <= tolerance * scale
