"""Standalone HTML reports of a study (presentation layer: imports Panel and HoloViews).

:func:`report_html` renders the scenario, the guaranteed bound with its certificate, the
Monte-Carlo lower bounds, the gap, Fig. 7 and Fig. 8, timings, package versions and what the
numbers guarantee, into one HTML document with every script and stylesheet inline, so that it
opens without a network. The command line (``lfexplorer report``) and the dashboard's
"Download HTML report" button both use it.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import panel as pn

from . import plots
from ._files import write_text_atomically
from ._records import accuracy, gap, label, multiplier_summaries
from ._validation import ArgumentError
from .animation import replay_figure
from .engine import ANALYSIS_DEFAULTS, Interface, rendered
from .formation import MEANINGS, Scenario, field_value
from .standalone import standalone_html

#: Packages whose versions the report lists.
PACKAGES = ("lfexplorer", "numpy", "scipy", "numba", "control", "panel", "holoviews", "bokeh")
#: The paper's runtimes (MATLAB 2024b, AMD Ryzen 7 1700X) [s].
PAPER_SECONDS = {"bound": 1338.0, "monte_carlo_8000": 5053.0}

EXPLANATION = """\
### What the numbers mean

* **Upper bound (guaranteed).** For the *linearized* formation loop, every uncertainty
  ‖Δᵢ‖∞ ≤ b (causal LTI, any order), every constant link delay in
  [0, τmax] (exactly, as time shifts, with the default delay model) and every wind
  gust of energy ‖d‖₂ ≤ 1 N s^0.5 on [0, T], the
  follower's deviation ‖δE(T)‖ is at most this number. It is returned only after
  the Riccati differential equation was verified to have no escape on [0, T] for the listed
  multipliers (the certificate).
* **Not guaranteed.** Anything outside the model: nonlinear effects away from the trim
  (the nonlinear simulator is not covered by the proof), time-varying delays, other
  disturbances. The bound is conservative by the IQC class (basis order and pole, delay cover)
  and by the local multiplier optimizer — it can be loose, never too small for the model.
* **Monte-Carlo lower bound.** The largest ‖δE(T)‖ over nonlinear runs of sampled
  members of the set: each run is a real member, so the worst case is at least this large. It
  is only a lower bound; more runs or worst-case gusts can raise it.
* **Gap** (upper - lower) / upper: how much the truth is still unknown.
"""


def package_versions() -> dict[str, str]:
    """Installed versions of :data:`PACKAGES`, and Python's."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    versions["python"] = platform.python_version()
    return versions


def _metres(value: float) -> str:
    return f"{value:.4f} m" if math.isfinite(value) else "none"


def _value(value) -> str:
    if value is None:
        return "auto"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _scenario_table(scenario: Scenario | None) -> str:
    if scenario is None:
        return "No valid scenario.\n"
    rows = []
    nested = []
    for field in dataclasses.fields(scenario):
        value = getattr(scenario, field.name)
        if dataclasses.is_dataclass(value):  # one row per parameter, by its dotted name
            names = [f"{field.name}.{inner.name}" for inner in dataclasses.fields(value)]
        else:
            names = [field.name]
        for name in names:
            info = MEANINGS.get(name)
            meaning = info.text.replace("|", "\\|") if info else ""  # a bare | splits the cell
            row = f"| {label(name)} | {_value(field_value(scenario, name))} | {meaning} |"
            (nested if "." in name else rows).append(row)
    return "| parameter | value | meaning |\n|---|---|---|\n" + "\n".join(rows + nested) + "\n"


def _matrix(matrix: np.ndarray) -> str:
    rows = ("[" + ", ".join(f"{x:.4g}" for x in row) + "]" for row in matrix)
    return "[" + ", ".join(rows) + "]"


def _certificate(analysis, interface: Interface = Interface.PYTHON) -> str:
    result = analysis.result
    message = rendered(analysis.message, analysis.remedies, interface, **ANALYSIS_DEFAULTS)
    lines = [
        "### Certificate\n",
        f"**{analysis.status.value}:** {message}\n",
        "| quantity | value |\n|---|---|",
        f"| nominal gain (no uncertainty, exact) | {_metres(result.nominal_gamma)} |",
        f"| RDE escapes at (these multipliers) | "
        f"{'not located' if math.isnan(result.lower_gamma) else _metres(result.lower_gamma)} |",
        f"| relative accuracy gamma / lower_gamma - 1 | {_percent(accuracy(result), 3)} |",
        f"| proven: no multiplier of this IQC class certifies less than | "
        f"{_metres(analysis.class_lower_bound)} |",
        f"| optimality gap 1 - class lower bound / bound | "
        f"{_percent(analysis.optimality_gap, 2)} |",
        f"| Riccati solves, multiplier evaluations | {result.riccati_solves}, "
        f"{result.evaluations} |",
        f"| states of the extended system | {result.states} |",
        "",
    ]
    summaries = multiplier_summaries(result)
    if summaries:
        what = (
            "Multiplier parameter matrices (positive semidefinite by construction):\n"
            if math.isfinite(analysis.gamma)
            else "The last multipliers tried (no certificate: the analysis found no bound):\n"
        )
        lines += [
            what,
            "| multiplier | shape | eigenvalues (min, max) | matrix |\n|---|---|---|---|",
        ]
        for m in summaries:
            eig = m.eigenvalues
            lines.append(
                f"| {m.label} | {m.shape[0]} x {m.shape[1]} | {eig.min():.4g}, {eig.max():.4g} "
                f"| {_matrix(m.matrix)} |"
            )
    return "\n".join(lines) + "\n"


def _delay_cells(analysis) -> str:
    cover = analysis.cover
    if cover is None:
        how = (
            "exact time shifts (no delay range to cover)"
            if analysis.delay_model == "shift"
            else "the delay cover IQC (delay_model = cover)"
        )
        return f"### Link delays\n\nAnalysed with {how}.\n"
    lines = [
        "### Link delays: exact time shifts and delay cells\n",
        "Each follower is analysed in its own shifted time frame, where the formation has no "
        "delay; a fixed delay of the observed link is exact (the follower's state is read "
        "that much earlier). Between two fixed delays a cell's bound adds "
        f"h²/8 × {cover.curvature:.3g} m/s² (h the cell width; the curvature bound is on "
        "the follower's acceleration part of δE). Upstream link delays of a chain only shift "
        "the parent's read-out time and cannot raise the bound.\n",
        f"Worst cell [{cover.worst_cell.low:.4g}, {cover.worst_cell.high:.4g}] s; the cells "
        f"add {_percent(cover.split_cost, 2)} to the worst fixed-delay bound.\n",
        "| delay cell [s] | bound over the cell | bounds at its ends |\n|---|---|---|",
    ]
    for cell in cover.cells:
        lines.append(
            f"| [{cell.low:.4f}, {cell.high:.4f}] | {_metres(cell.bound)} | "
            f"{_metres(cell.ends[0])}, {_metres(cell.ends[1])} |"
        )
    return "\n".join(lines) + "\n"


def _followers(scenario, studies, string) -> str:
    """Every follower's simulated worst deviation (the first study) and, with a string
    stability report, its guaranteed bound and the amplification per link ('' for a pair)."""
    if scenario is None or scenario.vehicles <= 2:
        return ""
    study = next((s for s in studies if s.runs), None)
    simulated = study.follower_lower_bounds if study is not None else None
    if string is None:
        note = (
            "Guaranteed bounds per follower: `lf.string_stability(scenario)` (one analysis "
            "per follower, each shorter chain's certificate the start of the next)."
        )
        return followers_markdown(scenario, simulated, None, after=note)
    if not hasattr(string, "upper"):  # each follower's stored bound (the dashboard's)
        bounds = tuple(string)
        if len(bounds) != scenario.vehicles - 1:
            raise ArgumentError(
                "string",
                f"string must hold one bound per follower ({scenario.vehicles - 1}) or be a "
                f"StringStabilityReport; got {len(bounds)} values",
            )
        note = "Each follower's bound is the stored analysis of the path from the leader to it."
        return followers_markdown(scenario, simulated, bounds, after=note)
    return followers_markdown(scenario, simulated, string.upper, before=string.message)


def followers_markdown(scenario, simulated, bounds, *, before: str = "", after: str = "") -> str:
    """The followers table: for each follower k = 1 .. N-1 the vehicle it follows, its
    guaranteed bound and its simulated worst deviation [m], each with the ratio to its
    parent's ('' for a pair).

    Parameters
    ----------
    scenario : Scenario
    simulated : (N-1,) array_like or None
        Each follower's largest simulated deviation (``MonteCarloResult.follower_lower_bounds``).
    bounds : (N-1,) array_like or None
        Each follower's guaranteed bound (inf: none certified; nan: not analysed yet).
    before, after : str
        Text above and below the table.
    """
    if scenario is None or scenario.vehicles <= 2:
        return ""
    form = scenario.formation
    lines = ["### Followers\n"] + ([f"{before}\n"] if before else [])
    lines += [
        "| follower | follows | guaranteed bound | per link | simulated worst | per link |",
        "|---|---|---|---|---|---|",
    ]

    def per_link(values, k, parent):
        if values is None or parent == 0:
            return "-"
        return _ratio(values[k - 1] / values[parent - 1])

    for k in range(1, scenario.vehicles):
        parent = form.parent(k)
        bound = "-" if bounds is None else _metres(bounds[k - 1])
        if bounds is not None and math.isnan(bounds[k - 1]):
            bound = "not analysed yet"
        seen = _metres(simulated[k - 1]) if simulated is not None else "-"
        lines.append(
            f"| {k} | {parent} | {bound} | {per_link(bounds, k, parent)} | {seen} | "
            f"{per_link(simulated, k, parent)} |"
        )
    if after:
        lines.append(f"\n{after}")
    return "\n".join(lines) + "\n"


def _sensitivities(result) -> str:
    """The certified sensitivities, ranked (the fields that lose the bound first)."""
    if not result.fields:
        return f"### Which field moves the guarantee\n\n{result.message}.\n"
    rows = [
        "| field | value | bound a step below | bound a step above | elasticity | status |",
        "|---|---|---|---|---|---|",
    ]
    for entry in result.ranked():
        elasticity = (
            f"{round(entry.elasticity, 3) + 0.0:+.3f}" if math.isfinite(entry.elasticity) else "-"
        )
        below = _side(entry.below, entry.bound_below)
        above = _side(entry.above, entry.bound_above)
        rows.append(
            f"| {label(entry.name)} | {_value(entry.value)} | {below} | {above} | {elasticity} "
            f"| {entry.status} |"
        )
    return (
        "### Which field moves the guarantee\n\n"
        f"`lf.sensitivity`: every bound certified for its own values, a {100 * result.step:g} % "
        "step either side of each field, at the scenario's own multipliers (re-certified, not "
        "re-optimized). Elasticity: d ln(bound) / d ln(field), the bound's relative change per "
        f"relative change of the field. {result.message}.\n\n" + "\n".join(rows) + "\n"
    )


def _actuators_row(peak) -> str:
    """The guaranteed rotor-command peak against the margin (:func:`lfexplorer.actuator_peak`)."""
    return f"| rotor commands (guaranteed peak, every vehicle and time) | {peak.summary()} |"


def _side(value, bound: float) -> str:
    if value is None:
        return "outside the model's range"
    if math.isnan(bound):
        return "-"
    return f"{_value(value)}: {'no bound' if math.isinf(bound) else _metres(bound)}"


def _ratio(value: float) -> str:
    return f"{value:.3g} x" if math.isfinite(value) else "-"


def _percent(value: float, digits: int = 1) -> str:
    return f"{100 * value:.{digits}f} %" if math.isfinite(value) else "-"


def _studies_table(studies, upper: float) -> str:
    if not studies:
        return "No Monte-Carlo study.\n"
    rows = [
        "| gusts | runs | seed | lower bound | worst run | gap | time | runs/s | workers |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in studies:
        rows.append(
            f"| {s.disturbance} | {s.runs} of {s.requested_runs} | {s.seed} | "
            f"{_metres(s.lower_bound)} | {s.worst_run} | {_percent(gap(upper, s.lower_bound))} | "
            f"{s.elapsed:.1f} s | {s.runs_per_second:.0f} | {s.n_jobs} ({s.backend}) |"
        )
    kinds = [
        f"| {s.disturbance} | {kind} | {_metres(value)} |"
        for s in studies
        for kind, value in s.lower_bound_by_kind.items()
    ]
    text = "\n".join(rows) + "\n\n" + "\n".join(f"*{s.disturbance}:* {s.gusts}.  " for s in studies)
    text += "\n"
    if any(len(s.lower_bound_by_kind) > 1 for s in studies):
        text += "\nBy gust kind:\n\n| study | gust kind | lower bound |\n|---|---|---|\n"
        text += "\n".join(kinds) + "\n"
    return text


def _timings(analysis, studies) -> str:
    lines = ["### Timings\n", "| work | this run | paper (MATLAB) |", "|---|---|---|"]
    if analysis is not None:
        lines.append(
            f"| IQC upper bound | {analysis.elapsed:.1f} s | {PAPER_SECONDS['bound']:.0f} s |"
        )
    paper_rate = 8000 / PAPER_SECONDS["monte_carlo_8000"]
    for s in studies:
        lines.append(
            f"| Monte-Carlo, {s.runs} runs ({s.disturbance}) | {s.elapsed:.1f} s "
            f"({s.runs_per_second:.0f} runs/s) | {s.runs / paper_rate:.0f} s "
            f"(at the paper's {paper_rate:.2f} runs/s) |"
        )
    return "\n".join(lines) + "\n"


def _versions() -> str:
    rows = "\n".join(f"| {k} | {v} |" for k, v in package_versions().items())
    return f"### Software\n\n| package | version |\n|---|---|\n{rows}\n"


def report_markdown(
    scenario: Scenario | None,
    *,
    analysis=None,
    studies=(),
    notes=(),
    interface: Interface = Interface.PYTHON,
    string=None,
    sensitivities=None,
    actuators=None,
) -> str:
    """The report's text (Markdown) without the figures; see :func:`report_html`."""
    studies = list(studies)
    upper = analysis.gamma if analysis is not None else math.nan
    warnings = list(notes)
    if analysis is not None and scenario is not None and analysis.scenario != scenario:
        warnings.append("The upper bound was computed for another scenario than the one shown.")
    for s in studies:
        if scenario is not None and s.scenario != scenario:
            warnings.append(f"The {s.disturbance} Monte-Carlo study belongs to another scenario.")
        check = s.against(upper)
        if check.exceeded:
            warnings.append(f"The {s.disturbance} study: {check.message}.")
    best = max((s.lower_bound for s in studies if s.runs), default=math.nan)
    seeds = ", ".join(str(s.seed) for s in studies) or "-"
    head = [
        "# lfexplorer report\n",
        f"Generated {time.strftime('%Y-%m-%d %H:%M:%S %Z')} by lfexplorer "
        f"{package_versions()['lfexplorer']}. Bounds on the follower's deviation "
        "||delta_E(T)|| [m] from its formation point at the end of the horizon, for "
        f"{_disturbance(scenario)}.\n",
        "| result | value |\n|---|---|",
        f"| **upper bound** (guaranteed, IQC) | **{_metres(upper)}** |",
        f"| **lower bound** (Monte-Carlo, best of the studies) | {_metres(best)} |",
        f"| gap (upper - lower) / upper | {_percent(gap(upper, best))} |",
        f"| status | {analysis.status.value if analysis is not None else 'not computed'} |",
        f"| Monte-Carlo seed(s) | {seeds} |",
        *([_actuators_row(actuators)] if actuators is not None else []),
        "",
    ]
    if actuators is not None and not actuators.within_margin:
        warnings.append(f"Rotor commands: {actuators.message}.")
    head += [f"**Note:** {w}\n" for w in warnings]
    parts = [
        "\n".join(head),
        "### Scenario\n\n" + _scenario_table(scenario),
        _certificate(analysis, interface)
        if analysis is not None
        else "### Certificate\n\nNo analysis.\n",
        _delay_cells(analysis) if analysis is not None else "",
        "### Monte-Carlo lower bounds\n\n" + _studies_table(studies, upper),
        _followers(scenario, studies, string),
        _sensitivities(sensitivities) if sensitivities is not None else "",
    ]
    for s in studies:
        parts.append(f"*{s.disturbance}:* {s.message}\n")
    return "\n".join(parts)


def report_layout(
    scenario: Scenario | None,
    *,
    analysis=None,
    studies=(),
    notes=(),
    interface: Interface = Interface.PYTHON,
    string=None,
    sensitivities=None,
    actuators=None,
    replay=None,
):
    """The widget-free Panel layout of the report (figures of the first study)."""
    studies = list(studies)
    upper = analysis.gamma if analysis is not None else math.nan
    study = studies[0] if studies else None
    caption = (
        f"Figures: the {study.disturbance} study ({study.runs} runs). Left, the paper's Fig. 7: "
        "each run's deviation at T with the circles of the upper and lower bound. Right, "
        "Fig. 8: every run's ||delta_E(t)||, the worst run highlighted; the guaranteed bound "
        "is on ||delta_E(T)|| at the end of the horizon only (the marker at t = T)."
        if study is not None
        else "Figures: no Monte-Carlo study; only the upper bound is drawn."
    )
    width = 1240
    return pn.Column(
        pn.pane.Markdown(
            report_markdown(
                scenario,
                analysis=analysis,
                studies=studies,
                notes=notes,
                interface=interface,
                string=string,
                sensitivities=sensitivities,
                actuators=actuators,
            ),
            width=width,
        ),
        pn.pane.Markdown(caption, width=width),
        pn.Row(
            pn.pane.HoloViews(plots.deviation_scatter(study, upper)),
            pn.pane.HoloViews(
                plots.deviation_histories(
                    study, upper, horizon=getattr(scenario, "horizon", None)
                ).opts(responsive=False, width=660)
            ),
        ),
        pn.pane.HoloViews(
            plots.delay_bounds(getattr(analysis, "cover", None)).opts(
                responsive=False, width=width - 40
            )
        ),
        *(
            [
                pn.pane.HoloViews(
                    plots.sensitivity_tornado(sensitivities).opts(
                        responsive=False, width=width - 40
                    )
                )
            ]
            if sensitivities is not None and sensitivities.fields
            else []
        ),
        *(_replay_section(replay, width) if replay is not None else []),
        pn.pane.Markdown(
            _timings(analysis, studies) + "\n" + _versions() + "\n" + EXPLANATION, width=width
        ),
    )


def _disturbance(scenario) -> str:
    if scenario is None:
        return "wind gusts of energy ||d||_2 <= 1 N s^0.5 on the leader"
    return scenario.disturbance_text


def _replay_section(replay, width: int) -> list:
    """The animated replay (it plays in the browser, offline) under its heading."""
    text = (
        "### The worst run, replayed\n\n"
        "Press Play, or drag the slider. Every vehicle in the frame of the mission plan (the "
        "leader's nominal position at 0), the observed follower's formation point with the "
        "circle of the guaranteed bound, the gust force on each vehicle it pushes as an "
        "arrow; right, the strongest gust and ||δE(t)|| with the bound at T."
    )
    return [pn.pane.Markdown(text, width=width), pn.pane.Bokeh(replay_figure(replay, width=width))]


def report_html(
    scenario: Scenario | None,
    *,
    analysis=None,
    studies=(),
    notes=(),
    interface: Interface = Interface.PYTHON,
    string=None,
    sensitivities=None,
    actuators=None,
    replay=None,
) -> str:
    """The standalone HTML report (all JavaScript and CSS inline: it opens offline).

    Parameters
    ----------
    scenario : Scenario or None
        The scenario shown (None: no valid scenario).
    analysis : FormationAnalysis, optional
        The upper bound and its certificate (e.g. a precomputed :func:`lfexplorer.analyze`).
    studies : sequence of MonteCarloResult
        Monte-Carlo studies; the figures show the first.
    notes : sequence of str
        Extra remarks printed under the result table.
    interface : Interface
        Who writes the report: the analysis's remedies are said in its words
        (:data:`lfexplorer.engine.remedies.WORDS`; ``Interface.CLI``: the CLI's options instead
        of Python keywords); default: the messages as the library words them.
    string : StringStabilityReport or sequence of float, optional
        :func:`lfexplorer.string_stability` of the scenario: every follower's guaranteed bound
        and amplification per link beside the simulated worst runs (without it the followers'
        table shows the simulated deviations only); or each follower's bound [m] as stored
        (nan: not analysed yet; the dashboard's ``follower_bounds``).
    sensitivities : SensitivityResult, optional
        :func:`lfexplorer.sensitivity` of the scenario: the table of the fields ranked by
        elasticity and the tornado chart.
    actuators : ActuatorPeak, optional
        :func:`lfexplorer.actuator_peak` of the scenario: the guaranteed rotor-command peak
        against the margin to the rotor limits (a row of the result table; a note when it is
        beyond the margin).
    replay : Replay, optional
        A run replayed (:meth:`lfexplorer.MonteCarloResult.replay`,
        :func:`lfexplorer.worst_case`): its animation, which plays offline.
    """
    layout = report_layout(
        scenario,
        analysis=analysis,
        studies=studies,
        notes=notes,
        interface=interface,
        string=string,
        sensitivities=sensitivities,
        actuators=actuators,
        replay=replay,
    )
    return standalone_html(layout, "lfexplorer report")


def save_report(
    path,
    scenario: Scenario | None,
    *,
    analysis=None,
    studies=(),
    notes=(),
    interface: Interface = Interface.PYTHON,
    string=None,
    sensitivities=None,
    actuators=None,
    replay=None,
) -> Path:
    """Write :func:`report_html` to ``path`` (UTF-8) and return the path.

    The file is written atomically: the document is rendered first, written to a temporary
    file in the same folder and moved to ``path`` by :func:`os.replace`, so a failure leaves
    ``path`` as it was (no partial file). Raises OSError when it cannot be written.
    """
    html = report_html(
        scenario,
        analysis=analysis,
        studies=studies,
        notes=notes,
        interface=interface,
        string=string,
        sensitivities=sensitivities,
        actuators=actuators,
        replay=replay,
    )
    return write_text_atomically(Path(path), html)


def replay_html(replay, *, title: str | None = None) -> str:
    """A standalone HTML page of the animated ``replay`` (Bokeh's scripts inline: it plays
    offline)."""
    figure = pn.pane.Bokeh(replay_figure(replay, title=title))
    return standalone_html(pn.Column(figure), "lfexplorer worst case")


def save_replay(path, replay, *, title: str | None = None) -> Path:
    """Write :func:`replay_html` to ``path`` atomically (as :func:`save_report`)."""
    return write_text_atomically(Path(path), replay_html(replay, title=title))
