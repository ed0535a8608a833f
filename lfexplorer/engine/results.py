"""The result of a worst-case gain analysis and its status."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import StrEnum

from .remedies import Remedy, advice
from .system import UncertainSystem
from .worstcase import WorstCaseDisturbance


class Status(StrEnum):
    """Outcome of a worst-case gain computation."""

    BOUNDED = "bounded"
    NOT_ROBUSTLY_STABLE = "not robustly stable"
    R_NOT_NEGATIVE_DEFINITE = "R not negative definite"
    STOPPED_EARLY = "optimizer stopped early"


@dataclass(frozen=True, eq=False)
class WorstCaseGainResult:
    """A guaranteed upper bound on the worst-case gain, with its certificate.

    Attributes
    ----------
    gamma : float
        The bound (``inf`` unless ``status`` is BOUNDED or STOPPED_EARLY). For
        ``||d||_2 = 1`` it bounds ``||e(T)||`` (terminal) or ``||e||_2`` (energy) in e's units.
    status : Status
    message : str
        What happened, and what to try if it is not BOUNDED.
    multipliers : dict of str to ndarray
        The certificate: every multiplier parameter matrix ``X_j`` (PSD) by label.
    elapsed : float
        Wall time [s].
    worst_case_disturbance : WorstCaseDisturbance or None
        A unit-energy d on which the bound is tight for the extended system (from the RDE
        escaping just below gamma).
    nominal_gamma : float
        The exact gain with all blocks removed (always <= gamma).
    lower_gamma : float
        A level just below gamma at which the RDE escapes for the reported multipliers
        (nan if none was found): with these multipliers gamma is accurate to
        ``gamma / lower_gamma - 1``.
    horizon : float
        T [s].
    measure : str
    riccati_solves : int
        Number of RDE solves in total.
    evaluations : int
        Number of multiplier evaluations of the outer optimizer.
    states : int
        States of the extended system (plant + IQC filters).
    start_gammas : tuple of float
        The bound of each optimizer start (``gamma`` is the smallest); ``riccati_solves``,
        ``evaluations`` and ``elapsed`` are totals over the starts.
    class_lower_bound : float
        A proven lower bound on the best bound that *any* multiplier of this IQC class can
        certify (the minimum of the optimizer's cut model over the whole class, at least the
        nominal gain; the largest over the starts). nan when none is proven (not bounded, or
        a piecewise system analysed with the multipliers given).
    optimality : float
        The gap asked for: status BOUNDED means ``optimality_gap <= optimality``.
    system : UncertainSystem or PiecewiseSystem
        The system the bound is for (automatic basis poles chosen).
    stiff_solves : int
        Riccati solves too stiff to resolve as given (counted as escapes); when the result
        is not bounded because of them, the analysis was repeated with ``balance=True``.
    remedies : tuple of Remedy
        What to try for a bound or a tighter one, in the order ``message`` names them (empty
        when BOUNDED); each interface says them in its own words
        (:func:`lfexplorer.engine.remedies.rendered`).
    """

    gamma: float
    status: Status
    message: str
    multipliers: dict = field(repr=False)
    elapsed: float
    worst_case_disturbance: WorstCaseDisturbance | None = field(repr=False)
    nominal_gamma: float
    lower_gamma: float
    horizon: float
    measure: str
    riccati_solves: int
    evaluations: int
    states: int
    start_gammas: tuple = ()
    class_lower_bound: float = math.nan
    optimality: float = math.nan
    system: object = field(default=None, repr=False)
    stiff_solves: int = 0
    remedies: tuple[Remedy, ...] = ()

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.gamma)

    def save_certificate(self, path):
        """Write the certificate as JSON (see :mod:`lfexplorer.engine.certificate`); re-check
        it with ``lfexplorer verify PATH`` or
        :func:`lfexplorer.engine.verification.verify_certificate`.

        Returns the path. Raises ValueError for a result without a finite bound or of a
        piecewise system.
        """
        from .certificate import save_certificate

        return save_certificate(self, path)

    @property
    def optimality_gap(self) -> float:
        """``1 - class_lower_bound / gamma``: how much the class could still lower the bound
        at most (nan when no lower bound is proven)."""
        if not (math.isfinite(self.gamma) and math.isfinite(self.class_lower_bound)):
            return math.nan
        return max(0.0, 1.0 - self.class_lower_bound / self.gamma)


def judged(
    result: WorstCaseGainResult, system: UncertainSystem, *, stalled: bool = False
) -> WorstCaseGainResult:
    """Status and message of a finite bound from its proven optimality gap."""
    if not math.isfinite(result.gamma):
        return result
    blocks = "; ".join(b.describe() for b in system.blocks) or "no uncertainty"
    gamma, lower, gap = result.gamma, result.class_lower_bound, result.optimality_gap
    head = f"worst-case gain <= {gamma:.6g} over T = {result.horizon:g} s ({blocks})"
    if gap <= result.optimality:
        return dataclasses.replace(
            result,
            status=Status.BOUNDED,
            remedies=(),
            message=(
                f"{head}; proven within {100 * gap:.2f} % of the best bound of this IQC class "
                f"(no multiplier of it certifies less than {lower:.6g})"
            ),
        )
    why = "stalled" if stalled else f"stopped after {result.evaluations} evaluations"
    remedies = (
        Remedy.MORE_EVALUATIONS,
        Remedy.NEARBY_MULTIPLIERS,
        Remedy.LARGER_GAP,
        Remedy.OTHER_BASIS,
    )
    return dataclasses.replace(
        result,
        status=Status.STOPPED_EARLY,
        message=(
            f"{head}, valid but maybe loose: the multiplier optimizer {why} with a proven gap "
            f"of {100 * gap:.2f} % (asked: {100 * result.optimality:.2f} %); the best bound "
            f"of this IQC class lies in [{lower:.6g}, {gamma:.6g}]: {advice(*remedies)}"
        ),
        remedies=remedies,
    )
