r"""A guaranteed bound on the rotor commands, and whether the vehicle saturates.

The certified drift holds for the *linear* loop. A real quadcopter's rotors give
``0 .. max_rotor_thrust`` N (:class:`~lfexplorer.formation.uav.params.QuadcopterParameters`),
and the cascade's commands saturate there (the simulators clip them). While no command leaves
its limits, the nonlinear vehicle is the linearized one plus the terms the linearization drops;
once a command saturates, the guarantee no longer describes it. :func:`actuator_peak` bounds

    sup over the set, ||d||_2 <= 1, 0 <= t <= T of  max_k ||v_k(t)||   [N]

(``v_k``: vehicle k's four rotor command deviations from trim, before its uncertainty) with the
same IQCs and Riccati equation as the drift, and compares it with the margin to saturation.

Why the terminal bound at T covers every t <= T and every delay: each vehicle is time invariant
and at rest until its input first changes, and in its own time frame (the leader's shifted by
the link delays summed along its path) it is driven by the *undelayed* formation
(:mod:`lfexplorer.formation.shift`); its command at its own time ``s`` is that of the undelayed
formation at ``s``, ``0 <= s <= T``. In the undelayed formation, the command at ``s`` under a gust
``d`` is the command at ``T`` under the gust delayed by ``T - s`` (same energy; zero initial
state; the uncertainties are time invariant). So the undelayed formation's terminal bound with
the stacked commands as output bounds every vehicle's command at every time, whatever the
delays. The rotors receive ``v + Delta v``; ``Delta`` models the actuator after the command's
saturation, so commands inside the limits mean the saturation never acts.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .._validation import ArgumentTypeError
from ..engine import Status, UncertainSystem, WorstCaseGainResult, worst_case_gain
from .analysis import FormationAnalysis
from .scenario import Scenario
from .shift import ShiftedFormation, shifted_formation
from .uav.batch import saturation_margin

#: Relative accuracy of the peak's gamma search.
PEAK_TOLERANCE = 1e-3


@dataclass(frozen=True, eq=False)
class ActuatorPeak:
    """Outcome of :func:`actuator_peak`: the guaranteed rotor-command peak against the margin.

    Attributes
    ----------
    peak : float
        Guaranteed ``sup ||v_k(t)||`` [N] over every vehicle, every time in [0, T],
        every member of the set and every gust with ``||d||_2 <= 1`` (inf: none certified). A
        bound on every single rotor's deviation too.
    nominal : float
        The nominal loop's exact worst case of the same quantity [N] (a member's: a lower bound
        of the true peak).
    margin : float
        How far a rotor command can move from trim before it saturates [N]:
        ``min(max_rotor_thrust - trim, trim - min_rotor_thrust)``.
    trim_thrust, max_rotor_thrust : float
        One rotor's trim thrust and limit [N].
    within_margin : bool
        ``peak < margin``: no admissible gust saturates a rotor, the linear guarantee describes
        the real vehicle's rotors. False also when no peak was certified.
    status : Status
        The engine's status of the peak's bound.
    message : str
    elapsed : float
        Wall time [s].
    result : WorstCaseGainResult or None
        The engine's result (multipliers, certificate data); None where no analysis ran.
    scenario : Scenario
        The scenario analysed: every vehicle of the formation, not only those on the observed
        follower's path.
    """

    peak: float
    nominal: float
    margin: float
    trim_thrust: float
    max_rotor_thrust: float
    within_margin: bool
    status: Status
    message: str
    elapsed: float
    result: WorstCaseGainResult | None = field(repr=False)
    scenario: object = field(repr=False)

    @property
    def utilization(self) -> float:
        """``peak / margin``: the share of the margin the worst admissible gust uses."""
        return self.peak / self.margin

    @property
    def largest_gust(self) -> float:
        """``margin / peak`` [N s^0.5]: the guarantee describes the real vehicle (no rotor
        saturates) for every gust with ``||d||_2`` up to this; the bounds scale with it."""
        return self.margin / self.peak if self.peak > 0 else math.inf

    def summary(self) -> str:
        """``"0.367 N of the 2.5 N margin (15 %, within the margin)"``: for tables."""
        if not math.isfinite(self.peak):
            return "no bound certified"
        verdict = "within the margin" if self.within_margin else "beyond the margin: may saturate"
        return (
            f"{self.peak:.3g} N of the {self.margin:.3g} N margin "
            f"({100 * self.utilization:.0f} %, {verdict})"
        )

    def rows(self) -> list[dict]:
        """One row for a table or JSON: the figures with their units."""
        return [
            {
                "peak_N": self.peak,
                "nominal_N": self.nominal,
                "margin_N": self.margin,
                "utilization": self.utilization,
                "largest_gust": self.largest_gust,
                "within_margin": self.within_margin,
                "status": self.status.value,
                "message": self.message,
            }
        ]


def command_system(shifted: ShiftedFormation) -> UncertainSystem:
    """The undelayed formation with every vehicle's rotor command deviations ``v_0 .. v_{N-1}``
    (4 N) as its performance output instead of ``delta_E``."""
    system = shifted.system
    n_v = system.n_v
    C = np.vstack([system.C_v, system.C_v])
    D = np.vstack([system.D[:n_v], system.D[:n_v]])
    return UncertainSystem(system.A, system.B, C, D, blocks=system.blocks)


def actuator_peak(
    scenario,
    *,
    analysis=None,
    tolerance: float = PEAK_TOLERANCE,
    max_evaluations: int | None = None,
    n_jobs: int | None = None,
    initial_multipliers: dict | None = None,
) -> ActuatorPeak:
    """Guaranteed peak of every vehicle's rotor commands over the mission, and its margin.

    See the module docstring for what it bounds and why it holds at every time and delay.

    Parameters
    ----------
    scenario : Scenario
    analysis : FormationAnalysis, optional
        The drift's analysis of ``scenario`` (same uncertainty structure): its undelayed
        multipliers start the optimizer (usually faster). Unused when ``initial_multipliers``
        is given.
    tolerance : float
        Relative accuracy of the gamma search.
    max_evaluations : int, optional
        Multiplier evaluations of the optimizer (default: the engine's; 0 with
        ``initial_multipliers``: one gamma search at those multipliers).
    n_jobs : int, optional
        Processes for the optimizer's starts (see :func:`lfexplorer.worst_case_gain`).
    initial_multipliers : dict, optional
        A similar case's multipliers for the command output (``ActuatorPeak.result.multipliers``).

    Raises
    ------
    TypeError
        ``scenario`` or ``analysis`` of the wrong type.
    lfexplorer.formation.shift.ShiftNotExact
        The formation's delays are not time shifts of an undelayed one (the argument of the
        module docstring needs them).
    """
    if not isinstance(scenario, Scenario):
        raise ArgumentTypeError(
            "scenario", f"scenario must be an lfexplorer.Scenario; got {type(scenario).__name__}"
        )
    if analysis is not None and not isinstance(analysis, FormationAnalysis):
        raise ArgumentTypeError(
            "analysis", f"analysis must be a FormationAnalysis; got {type(analysis).__name__}"
        )
    begin = time.perf_counter()
    trim = float(scenario.trim().commands[0])
    margin = saturation_margin(scenario)
    # Every vehicle: those off the observed follower's path too (not scenario.reduced()).
    shifted = shifted_formation(scenario)
    options = {"tolerance": tolerance, "n_jobs": n_jobs}
    if initial_multipliers is None and analysis is not None and analysis.undelayed is not None:
        initial_multipliers = analysis.undelayed.multipliers
    if initial_multipliers is not None:
        options["initial_multipliers"] = initial_multipliers
    if max_evaluations is not None:
        options["max_evaluations"] = max_evaluations
    result = worst_case_gain(command_system(shifted), scenario.horizon, **options)
    peak = float(result.gamma)
    within = bool(math.isfinite(peak) and peak < margin)
    if not math.isfinite(peak):
        message = f"no rotor-command bound certified ({result.message})"
    else:
        share = 100.0 * peak / margin
        verdict = (
            "within the margin: no admissible gust saturates a rotor"
            if within
            else "beyond the margin: a gust of unit energy may saturate a rotor, and then the "
            "linear guarantee does not describe the real vehicle"
        )
        message = (
            f"rotor commands move at most {peak:.4g} N from trim ({trim:.4g} N), {share:.0f} % "
            f"of the {margin:.4g} N margin to the rotor limits: {verdict} (guarantee without "
            f"saturation for gusts up to ||d||_2 = {margin / peak if peak > 0 else math.inf:.3g})"
        )
    return ActuatorPeak(
        peak=peak,
        nominal=float(result.nominal_gamma),
        margin=margin,
        trim_thrust=trim,
        max_rotor_thrust=scenario.vehicle.max_rotor_thrust,
        within_margin=within,
        status=result.status,
        message=message,
        elapsed=time.perf_counter() - begin,
        result=result,
        scenario=scenario,
    )
