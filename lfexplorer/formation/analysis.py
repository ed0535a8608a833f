"""The analysis policy of a scenario: :func:`analyze` (the time shift where it is exact, else the
delay cover IQC; the ladder and cascade starts, fallback basis poles and the non-expansiveness
IQC left out where the default start certifies nothing), :func:`recertify` at a similar
case's multipliers, and the result :class:`FormationAnalysis`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

from .._validation import ArgumentError, ArgumentTypeError, real_in_range
from ..engine import (
    UNSTABLE_RATE,
    PiecewiseOptimum,
    Remedy,
    Status,
    WorstCaseGainResult,
    merged,
    nominal_growth_rate,
    worst_case_gain,
)
from .cascade import cascade_start
from .cover import DelayCell, DelayCover
from .fields import differs_in_numbers_only
from .ladder import LADDER_VEHICLES, ladder_start
from .recertified import RECERTIFY_EVALUATIONS, recertified_bound
from .scenario import Scenario
from .shift import ShiftNotExact, shifted_formation
from .shifted_bound import checked_options, shifted_bound


@dataclass(frozen=True, eq=False)
class FormationAnalysis:
    """The guaranteed bound for a scenario.

    Attributes
    ----------
    gamma : float
        Upper bound [m] on ``||delta_E(T)||`` of the observed follower for every gust with
        ``||d||_2 = 1`` (N s^0.5) and every member of the uncertainty set (for the linearized
        loop); inf if not bounded.
    status : Status
    message : str
    elapsed : float
        Wall time [s], linearization included.
    result : WorstCaseGainResult
        The underlying analysis (multipliers, worst-case gust, solver counts).
    scenario : Scenario
    analysed : Scenario
        The scenario whose uncertain system was analysed: ``scenario.reduced()`` (the same
        performance output with only the vehicles that reach it), or ``scenario`` itself.
    delay_model : {"shift", "cover"}
        How the delays were analysed (``"cover"`` also where the shift was not exact).
    cover : DelayCover or None
        With the shift: the fixed delays evaluated and the cells over the observed link's
        delay range (None without delays).
    undelayed : WorstCaseGainResult or None
        With the shift: the multiplier optimization on the undelayed formation (its
        ``optimality_gap`` is the optimizer's proven gap there).
    curvature : WorstCaseGainResult or None
        With the shift and a delay: the bound kappa on the follower's acceleration part.
    worst_delay_optimum : PiecewiseOptimum or None
        With the shift: the multiplier optimizer on the worst fixed delay's own piecewise
        system, whose proven class lower bound is the formation's (None when the worst delay
        is 0 or there are no cells).
    without_bound : WithoutBound or None
        Without a bound, from :func:`lfexplorer.analyze` (``explain=True``): what the member
        search found (:func:`lfexplorer.montecarlo.unbounded.explain_unbounded`), also said
        in ``message``.
    remedies : tuple of Remedy
        What to try for a bound or a tighter one: the remedies ``message`` names, in the
        Python API's words (each interface shows them in its own,
        :func:`lfexplorer.engine.remedies.rendered`).
    """

    gamma: float
    status: Status
    message: str
    elapsed: float
    result: WorstCaseGainResult = field(repr=False)
    scenario: Scenario = field(repr=False)
    analysed: Scenario | None = field(default=None, repr=False)
    delay_model: str = "cover"
    cover: DelayCover | None = field(default=None, repr=False)
    undelayed: WorstCaseGainResult | None = field(default=None, repr=False)
    curvature: WorstCaseGainResult | None = field(default=None, repr=False)
    worst_delay_optimum: PiecewiseOptimum | None = field(default=None, repr=False)
    without_bound: object | None = field(default=None, repr=False)
    remedies: tuple[Remedy, ...] = ()

    @property
    def class_lower_bound(self) -> float:
        """Proven lower bound [m] on the best bound this IQC class can certify (nan if none).

        Cover model: the optimizer's, for the analysed system. Shift model: the largest of
        the undelayed loop's, the one the optimizer proves on the worst fixed delay's own
        piecewise system (its cuts come from the piecewise Riccati escapes; every bound over
        the delays is at least the class's best at that delay) and the exact nominal
        deviation at the delays evaluated. ``status`` is BOUNDED when the gap to it is at most
        the ``optimality`` asked.
        """
        return self.result.class_lower_bound

    @property
    def optimality_gap(self) -> float:
        """``1 - class_lower_bound / gamma`` (nan when no lower bound is proven)."""
        return self.result.optimality_gap

    def save_certificate(self, path):
        """Write the bound's certificate as JSON; returns the path.

        With the time shift and a delay it holds every fixed delay's claim, the curvature
        claim and the cells, with the base (undelayed) system they are built from (kind
        "delay-cells"); otherwise the analysis's single claim. Either way it holds the
        scenario's fields, so that ``lfexplorer verify PATH`` re-linearizes the scenario and
        checks that the claims are about it. Raises ValueError without a bound.
        """
        from ..engine import save_record
        from .certificate import bound_certificate_record, shift_certificate_record

        if self.cover is not None:
            return save_record(shift_certificate_record(self), path)
        return save_record(bound_certificate_record(self), path)

    @property
    def cells(self) -> tuple[DelayCell, ...]:
        """The delay cells of the observed link (empty without the shift or without delay)."""
        return () if self.cover is None else self.cover.cells

    @property
    def worst_cell(self) -> DelayCell | None:
        """The cell with the largest bound (None without cells)."""
        return None if self.cover is None else self.cover.worst_cell


def analyze(
    scenario: Scenario,
    *,
    reduce: bool = True,
    fallback: bool = True,
    prove_gap: bool = True,
    **options,
) -> FormationAnalysis:
    """Guaranteed upper bound on the observed follower's terminal deviation for ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    reduce : bool
        Analyse :meth:`Scenario.reduced` — only the vehicles on the path from the leader to
        the observed follower (exact: the others do not reach the output). A star is then
        always a pair, a chain observed at follower m has m + 1 vehicles.
    fallback : bool
        With the time shift (the default), where the first attempt certifies no bound: a chain
        of three to five vehicles is analysed again from the ladder start
        (:mod:`lfexplorer.formation.ladder`, the default from six vehicles on), then with the
        rotor uncertainties' IQC basis poles of :data:`FALLBACK_POLES`; the first bound found
        is returned and the message says which attempt gave it. With the delay cover IQC and
        two or more links in the analysed formation, if the default start search finds
        no multiplier certifying robust stability: first analyse again without the delays'
        non-expansiveness IQC (``nonexpansive=False``: fewer constraints on the delays, so the
        bound stays guaranteed, only possibly looser); if that fails too and the formation is
        a chain, analyse it as given from the cascade start of :mod:`lfexplorer.formation.cascade`
        (the pair's multipliers scaled down the chain). ``analysed`` and ``message`` say which
        attempt gave the result. Measured at T = 20 s (2 cores): the chain of three is
        certified by the second attempt (3.25-3.37 m, against 0.64-0.66 m for the pair), the
        chains of four and five only by the third (see the README for the figures).
    prove_gap : bool
        With the time shift: run the multiplier optimizer on the worst fixed delay's piecewise
        system, whose class lower bound proves the formation's gap (about 1 s on the paper's
        scenario). False skips it (a provisional bound, e.g. a dashboard's warm start): the
        bound is the same and as valid, but only the undelayed loop's and the nominal
        deviations' lower bounds are proven, so the status is usually "optimizer stopped
        early".
    **options
        Passed to :func:`lfexplorer.worst_case_gain` (e.g. ``tolerance``), checked before any
        work starts. ``measure`` can only be ``"terminal"``: the formation's performance is the
        observed follower's terminal deviation. With ``delay_model="shift"`` they apply to the
        undelayed formation's analysis (see :func:`lfexplorer.formation.shifted_bound`:
        ``riccati`` can only be ``"hamiltonian"``, ``disturbance`` applies to the undelayed
        analysis only), and the undelayed and the curvature analysis run one optimizer start
        each, side by side (``starts`` is checked, then not used).

    Raises
    ------
    TypeError
        ``scenario`` is not a Scenario, or an unknown option.
    ValueError
        An option out of range or one the analysis cannot honour (named in the message).
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    options = _checked_options(scenario, options)
    if not isinstance(prove_gap, bool):
        raise ArgumentTypeError("prove_gap", f"prove_gap must be True or False; got {prove_gap!r}")
    start = time.perf_counter()
    return _analysis(scenario, reduce, fallback, prove_gap, options, start)


#: Relative accuracy of each gamma search of :func:`recertify`.
RECERTIFY_TOLERANCE = 1e-4


def recertify(
    previous: FormationAnalysis,
    scenario: Scenario,
    *,
    tolerance: float = RECERTIFY_TOLERANCE,
    evaluations: int = RECERTIFY_EVALUATIONS,
) -> FormationAnalysis:
    """The bound of ``scenario`` at the multipliers of ``previous``, a similar scenario's
    analysis: no optimizer, about one gamma search per claim.

    ``scenario`` may differ from ``previous.scenario`` in its numeric fields only (the sliders'
    and the vehicle's and controller's parameters; b on the same side of 0), and ``previous``
    must be a time-shift analysis with a bound. The bound is certified for ``scenario``'s own
    values (:func:`~lfexplorer.formation.recertified.recertified_bound`); it is close to
    :func:`analyze`'s for a small change of the values and may be looser, or absent, after a
    large one. The status is that of a bound whose gap is not proven (usually "optimizer
    stopped early"). ``tolerance`` is the relative accuracy of each gamma search (default
    :data:`RECERTIFY_TOLERANCE`, finer than :func:`analyze`'s 1e-3: differences of nearby
    bounds, e.g. :func:`lfexplorer.sensitivity`'s, stay above it). ``evaluations`` (default
    :data:`~lfexplorer.formation.recertified.RECERTIFY_EVALUATIONS`) is the number of
    optimizer evaluations that move the undelayed multipliers first (0: one gamma search at
    ``previous``'s; as tight after a slider step, and about 0.15 s faster on the paper's pair).

    Raises
    ------
    TypeError
        ``previous`` is not a FormationAnalysis or ``scenario`` not a Scenario.
    ValueError
        ``previous`` cannot start ``scenario`` (named ``previous``, with the reason).
    """
    if not isinstance(previous, FormationAnalysis):
        raise ArgumentTypeError(
            "previous", f"previous must be a FormationAnalysis; got {type(previous).__name__}"
        )
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}")
    start = time.perf_counter()
    if previous.delay_model != "shift" or previous.undelayed is None:
        raise ArgumentError(
            "previous", "previous must be a time-shift analysis (delay_model='shift')"
        )
    if not (math.isfinite(previous.gamma) and previous.undelayed.bounded):
        raise ArgumentError("previous", "previous has no bound: no multipliers to start from")
    if not differs_in_numbers_only(previous.scenario, scenario):
        raise ArgumentError(
            "previous",
            "previous must analyse the same formation with other numbers only (and b on the "
            "same side of 0)",
        )
    analysed = scenario.reduced()
    tolerance = real_in_range("tolerance", tolerance, low=0.0, high=0.5, low_open=True)
    found = recertified_bound(
        shifted_formation(analysed),
        analysed.max_delay,
        previous,
        tolerance=tolerance,
        evaluations=evaluations,
    )
    return _shift_analysis(found, scenario, analysed, start)


def _shift_analysis(
    found, scenario, analysed, start, note: str = "", remedies: tuple = ()
) -> FormationAnalysis:
    """The FormationAnalysis of a time-shift bound ``found`` (a ShiftedBound) of ``analysed``,
    with ``note`` after its message (naming ``remedies``); ``start`` is the analysis's start
    time."""
    result = found.result
    return FormationAnalysis(
        result.gamma,
        result.status,
        result.message + note,
        time.perf_counter() - start,
        result,
        scenario,
        analysed,
        delay_model="shift",
        cover=found.cover,
        undelayed=found.undelayed,
        curvature=found.curvature,
        worst_delay_optimum=found.refined,
        remedies=merged(result.remedies, remedies),
    )


#: IQC basis poles [rad/s] of the rotor uncertainties tried in turn (``fallback=True``) where
#: the scenario's own certifies no bound with the time shift.
FALLBACK_POLES = (-0.5, -3.0)


def _analysis(scenario, reduce, fallback, prove_gap, options, start) -> FormationAnalysis:
    """:func:`analyze` without the member search where no bound is certified."""
    analysed = scenario.reduced() if reduce else scenario
    first = _one_analysis(scenario, analysed, fallback, prove_gap, options, start)
    user_start = any(options.get(name) is not None for name in START_OPTIONS)
    if (
        not fallback
        or math.isfinite(first.gamma)
        or first.delay_model != "shift"
        or user_start
        or analysed.bound == 0
    ):
        return first
    rate, _ = nominal_growth_rate(analysed.uncertain_system())
    if rate > UNSTABLE_RATE:
        # The nominal loop is a member of the set: no start and no basis pole can certify it.
        # The engine's remedies (richer IQCs, less uncertainty) cannot help here.
        return dataclasses.replace(
            first,
            message=f"no bound: the nominal loop is unstable (its fastest mode grows like "
            f"e^({rate:.3g} t)), and no multiplier certifies a set with an unstable member; "
            "no other start or basis pole was tried",
            remedies=(),
        )
    tried = [f"basis pole {analysed.basis_pole:g} rad/s: {first.status.value}"]
    # (scenario, ladder start, how the message says it was certified, how it says it failed)
    attempts = []
    if 3 <= analysed.vehicles < LADDER_VEHICLES:
        attempts.append(
            (analysed, True, "the default start search certified nothing", "the ladder start")
        )
    for pole in FALLBACK_POLES:
        if pole != analysed.basis_pole:
            attempts.append(
                (
                    dataclasses.replace(analysed, basis_pole=pole),
                    False,
                    f"certified with the rotor uncertainties' IQC basis pole {pole:g} rad/s",
                    f"basis pole {pole:g} rad/s",
                )
            )
    failed = []
    for other, ladder, certified, name in attempts:
        found = _one_analysis(scenario, other, fallback, prove_gap, options, start, ladder=ladder)
        if math.isfinite(found.gamma):
            note = certified if ladder else f"{certified}; {'; '.join(tried)}"
            return dataclasses.replace(found, message=f"{found.message} ({note})")
        tried.append(f"{name}: {found.status.value}")
        failed.append(found.remedies)
    return dataclasses.replace(
        first,
        message=f"{first.message} (also tried: {'; '.join(tried[1:])})",
        remedies=merged(first.remedies, *failed),
    )


def _one_analysis(
    scenario, analysed, fallback, prove_gap, options, start, *, ladder: bool = False
) -> FormationAnalysis:
    """One attempt of :func:`analyze`; ``ladder`` starts a chain shorter than
    :data:`~lfexplorer.formation.ladder.LADDER_VEHICLES` from the ladder too."""
    note = ""
    if analysed.delay_model == "shift":
        try:
            shifted = shifted_formation(analysed)
        except ShiftNotExact as exc:
            note = f" ({exc}; analysed with the delay cover IQC instead)"
        else:
            options, started, remedies = _ladder_options(analysed, options, force=ladder)
            found = shifted_bound(
                shifted,
                analysed.max_delay,
                options,
                n_jobs=options.get("n_jobs"),
                prove_gap=prove_gap,
            )
            return _shift_analysis(found, scenario, analysed, start, started, remedies)
    if analysed.vehicles > 2 and options.get("initial_multipliers") is not None:
        # A warm start from a chain's certificate (e.g. the cascade's, badly scaled by design).
        options = {"balance": True, **options}
    result = _bound(analysed, options)
    message, remedies = result.message, result.remedies
    links = analysed.vehicles > 2 and analysed.max_delay > 0
    if fallback and links and result.status == Status.NOT_ROBUSTLY_STABLE:
        analysed, result, message, remedies = _fallbacks(analysed, result, options)
    elapsed = time.perf_counter() - start
    return FormationAnalysis(
        result.gamma,
        result.status,
        message + note,
        elapsed,
        result,
        scenario,
        analysed,
        remedies=remedies,
    )


def _checked_options(scenario: Scenario, options: dict) -> dict:
    """``options`` of :func:`analyze` without ``measure`` (which must be "terminal"), checked
    for the time shift (:func:`~lfexplorer.formation.shifted_bound.checked_options`) when the
    scenario asks for it."""
    options = dict(options)
    measure = options.pop("measure", "terminal")
    if measure != "terminal":
        raise ArgumentError(
            "measure",
            "measure must be 'terminal' for a formation: its performance is the observed "
            f"follower's terminal deviation delta_E(T), ||d||_2 <= 1; got {measure!r}",
        )
    if scenario.delay_model == "shift":
        checked_options(options)
    return options


#: Multiplier evaluations of a long chain's undelayed optimizer after the ladder's start
#: (unless ``max_evaluations`` is given): from :data:`BUDGET_VEHICLES` vehicles on.
CHAIN_EVALUATIONS = 40
#: Chains from this many vehicles on get the budget above.
BUDGET_VEHICLES = 6


def _ladder_options(
    analysed: Scenario, options: dict, *, force: bool
) -> tuple[dict, str, tuple[Remedy, ...]]:
    """``options`` with the ladder's start (:mod:`lfexplorer.formation.ladder`) for a chain of
    :data:`~lfexplorer.formation.ladder.LADDER_VEHICLES` or more vehicles (with ``force``: of
    three or more) without a start of the caller's, and the note for the message ("" without
    it) with the remedies it names."""
    user_start = any(options.get(name) is not None for name in START_OPTIONS)
    fewest = 3 if force else LADDER_VEHICLES
    if analysed.vehicles < fewest or analysed.bound == 0 or user_start:
        return options, "", ()
    ladder = ladder_start(analysed)
    if ladder.multipliers is None:
        note = f" ({ladder.message}; the default start search was used)"
        return options, note, ladder.remedies
    options = {**options, "initial_multipliers": ladder.multipliers}
    if analysed.vehicles >= BUDGET_VEHICLES:
        options.setdefault("max_evaluations", CHAIN_EVALUATIONS)
    return options, f" ({ladder.message})", ladder.remedies


def _bound(analysed: Scenario, options: dict) -> WorstCaseGainResult:
    return worst_case_gain(
        analysed.uncertain_system(), analysed.horizon, measure="terminal", **options
    )


#: Options of :func:`worst_case_gain` by which the caller chooses the optimizer's start.
START_OPTIONS = ("initial_multipliers", "start_multipliers")


def _fallbacks(
    first_scenario: Scenario, first: WorstCaseGainResult, options: dict
) -> tuple[Scenario, WorstCaseGainResult, str, tuple[Remedy, ...]]:
    """The attempts of :func:`analyze` after the default start search found no robustly
    stabilizing multiplier: without the non-expansiveness IQC, then (a chain) from the cascade
    start. Returns the scenario analysed, its result, the message and the remedies it
    names."""
    analysed, result, message = first_scenario, first, first.message
    remedies = first.remedies
    notes = [f"{first.riccati_solves} Riccati solves on the default attempt"]
    if analysed.nonexpansive:
        analysed = dataclasses.replace(analysed, nonexpansive=False)
        result = _bound(analysed, options)
        notes.append(f"{result.riccati_solves} without the non-expansiveness IQC")
        message = (
            f"{result.message} (analysed without the delays' non-expansiveness IQC: with it, "
            f"{first.message}; {first.riccati_solves} Riccati solves spent on that attempt)"
        )
        remedies = merged(result.remedies, first.remedies)
    user_start = any(options.get(name) is not None for name in START_OPTIONS)
    if result.status != Status.NOT_ROBUSTLY_STABLE or analysed.topology != "chain" or user_start:
        return analysed, result, message, remedies
    cascade = cascade_start(first_scenario)
    if cascade.multipliers is None:
        return (
            analysed,
            result,
            f"{message} ({cascade.message})",
            merged(remedies, cascade.remedies),
        )
    result = _bound(
        first_scenario, {**options, "start_multipliers": cascade.multipliers, "balance": True}
    )
    message = (
        f"{result.message} (the default start search found no multiplier certifying robust "
        f"stability; {cascade.message}; {', '.join(notes)} before)"
    )
    return first_scenario, result, message, result.remedies
