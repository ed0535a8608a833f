"""Thin Panel views over :class:`~lfexplorer.dashboard.state.DashboardState`."""

from __future__ import annotations

import io
import math

import panel as pn

from .. import plots, report
from ..fields import FIELDS
from .state import FORMATION_FIELDS, SCENARIO_RANGES, DashboardState

pn.extension(notifications=False)

#: Slider steps of the scenario parameters.
STEPS = {name: field.step for name, field in FIELDS.items()}


def _label(name: str) -> str:
    _, unit, text = SCENARIO_RANGES[name]
    return f"{text} [{unit}]" if unit else text


class Controls(pn.viewable.Viewer):
    """Sliders for the scenario (throttled: they act when released) and the run settings."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        widgets = {
            name: {
                "type": pn.widgets.FloatSlider,
                "throttled": True,
                "step": step,
                "name": _label(name),
            }
            for name, step in STEPS.items()
        }
        widgets["vehicles"] = {
            "type": pn.widgets.IntSlider,
            "throttled": True,
            "name": "vehicles N (leader included)",
        }
        widgets["topology"] = {"type": pn.widgets.RadioButtonGroup, "name": "topology"}
        widgets["runs"] = {
            "type": pn.widgets.IntSlider,
            "throttled": True,
            "step": 100,
            "start": 100,
            "end": 10000,
            "name": "Monte-Carlo runs",
        }
        widgets["seed"] = {"type": pn.widgets.IntInput, "name": "seed", "start": 0}
        self._panel = pn.Param(
            state,
            parameters=[*STEPS, *FORMATION_FIELDS, "runs", "seed"],
            widgets=widgets,
            show_name=False,
            sizing_mode="stretch_width",
        )

    def __panel__(self):
        return pn.Column("### Scenario and study", self._panel, sizing_mode="stretch_width")


class Summary(pn.viewable.Viewer):
    """Upper and lower bound, gap, timings and status messages."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        self._text = pn.pane.Markdown(sizing_mode="stretch_width", css_classes=["lf-summary"])
        self._alert = pn.pane.Alert("", alert_type="danger", visible=False)
        self._progress = pn.indicators.Progress(
            value=0, max=1, bar_color="primary", sizing_mode="stretch_width"
        )
        state.param.watch(
            self._refresh,
            [
                "analysis",
                "study",
                "error",
                "mc_done",
                "mc_total",
                "analysis_message",
                "mc_message",
                "analysis_running",
                "mc_running",
            ],
        )
        self._refresh()

    def _refresh(self, *_):
        state = self.state
        numbers = state.summary()
        running = " (computing ...)" if state.analysis_running else ""
        warning = (
            "\n\n**Lower bound above upper bound: this is a bug, please report it.**"
            if not numbers["consistent"]
            else ""
        )
        self._text.object = (
            f"| result | value |\n|---|---|\n"
            f"| **Upper bound** (guaranteed) | **{numbers['upper']}**{running} |\n"
            f"| **Lower bound** (Monte-Carlo) | {numbers['lower']} |\n"
            f"| gap (upper - lower) / upper | {numbers['gap']} |\n"
            f"| best bound this IQC class can prove, at least | {numbers['class_lower']} |\n"
            f"| IQC analysis time | {numbers['iqc_time']} |\n"
            f"| Monte-Carlo time | {numbers['mc_time']} |\n"
            f"| runs | {numbers['runs']} |\n\n"
            f"**IQC:** {state.analysis_message}\n\n**Monte-Carlo:** {state.mc_message}"
            f"{warning}"
        )
        self._alert.object = state.error
        self._alert.visible = bool(state.error)
        self._progress.max = max(1, state.mc_total)
        self._progress.value = min(state.mc_done, self._progress.max)

    def __panel__(self):
        return pn.Column(self._alert, self._text, self._progress, sizing_mode="stretch_width")


def _upper(state: DashboardState) -> float:
    return state.analysis.gamma if state.analysis is not None else math.nan


class Plots(pn.viewable.Viewer):
    """Fig. 7 (scatter with bound circles) and Fig. 8 (histories) of the current study, the
    formation's plan and the bound against the link delay."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        self._scatter = pn.pane.HoloViews(min_height=420)
        self._histories = pn.pane.HoloViews(sizing_mode="stretch_width", min_height=420)
        self._formation = pn.pane.HoloViews(min_height=200)
        self._delays = pn.pane.HoloViews(sizing_mode="stretch_width", min_height=300)
        state.param.watch(self._refresh, ["analysis", "study"])
        state.param.watch(self._refresh_formation, ["generation", "error"])
        self._refresh()
        self._refresh_formation()

    def _refresh(self, *_):
        upper = _upper(self.state)
        self._scatter.object = plots.deviation_scatter(self.state.study, upper)
        self._histories.object = plots.deviation_histories(self.state.study, upper)
        analysis = self.state.analysis
        self._delays.object = plots.delay_bounds(getattr(analysis, "cover", None))

    def _refresh_formation(self, *_):
        try:
            scenario = self.state.scenario()
        except (TypeError, ValueError):
            return  # the error is shown by the summary; keep the last valid plan
        self._formation.object = plots.formation_plan(scenario)

    def __panel__(self):
        return pn.Column(
            pn.Row(self._scatter, self._histories, sizing_mode="stretch_width"),
            pn.Row(self._formation, self._delays, sizing_mode="stretch_width"),
            sizing_mode="stretch_width",
        )


def report_html(state: DashboardState) -> str:
    """The standalone HTML report of the current state (:func:`lfexplorer.report.report_html`)."""
    try:
        scenario = state.scenario()
    except (TypeError, ValueError):
        scenario = None
    notes = [f"IQC: {state.analysis_message}", f"Monte-Carlo: {state.mc_message}"]
    if state.error:
        notes.append(state.error)
    if state.analysis_running:
        notes.append("A new upper bound was being computed when the report was saved.")
    return report.report_html(
        scenario,
        analysis=state.analysis,
        studies=[state.study] if state.study is not None else [],
        notes=[n for n in notes if n.split(": ", 1)[-1]],
    )


class Dashboard(pn.viewable.Viewer):
    """The whole app: controls on the left; summary, progress, plots and download on the right."""

    def __init__(self, state: DashboardState | None = None, **params):
        super().__init__(**params)
        self.state = state if state is not None else DashboardState()
        self._download = pn.widgets.FileDownload(
            callback=self._report,
            filename="lfexplorer-report.html",
            label="Download HTML report",
            button_type="primary",
        )

    def _report(self):
        return io.BytesIO(report_html(self.state).encode("utf-8"))

    def __panel__(self):
        return pn.Row(
            pn.Column(Controls(self.state), self._download, width=330),
            pn.Column(
                "## lfexplorer: how far can the follower drift?",
                Summary(self.state),
                Plots(self.state),
                sizing_mode="stretch_width",
            ),
            sizing_mode="stretch_width",
        )


def app(**state_options) -> Dashboard:
    """The dashboard for ``panel serve`` or a notebook cell (one state per call)."""
    return Dashboard(DashboardState(**state_options))
