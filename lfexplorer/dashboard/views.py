"""Thin Panel views over :class:`~lfexplorer.dashboard.state.DashboardState`."""

from __future__ import annotations

import base64
import io
import math
import re
from pathlib import Path

import panel as pn
from bokeh.resources import INLINE
from panel.io.resources import set_resource_mode

from .. import plots
from .state import SCENARIO_RANGES, DashboardState

pn.extension(notifications=False)

#: Slider steps of the scenario parameters.
STEPS = {
    "bound": 0.01,
    "max_delay": 0.05,
    "horizon": 1.0,
    "k_v": 0.05,
    "k_omega": 0.05,
    "separation": 0.1,
    "bearing_deg": 1.0,
}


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
            parameters=[*STEPS, "runs", "seed"],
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
    """Fig. 7 (scatter with bound circles) and Fig. 8 (histories) of the current study."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        self._scatter = pn.pane.HoloViews(min_height=420)
        self._histories = pn.pane.HoloViews(sizing_mode="stretch_width", min_height=420)
        state.param.watch(self._refresh, ["analysis", "study"])
        self._refresh()

    def _refresh(self, *_):
        upper = _upper(self.state)
        self._scatter.object = plots.deviation_scatter(self.state.study, upper)
        self._histories.object = plots.deviation_histories(self.state.study, upper)

    def __panel__(self):
        return pn.Row(self._scatter, self._histories, sizing_mode="stretch_width")


def report_layout(state: DashboardState):
    """A widget-free layout of the current state, for the HTML export."""
    upper = _upper(state)
    scenario_rows = "\n".join(
        f"| {_label(name)} | {getattr(state, name):g} |" for name in SCENARIO_RANGES
    )
    numbers = state.summary()
    text = (
        "# lfexplorer report\n\n"
        f"| quantity | value |\n|---|---|\n{scenario_rows}\n"
        f"| Monte-Carlo runs, seed | {state.runs}, {state.seed} |\n"
        f"| **upper bound** (guaranteed) | **{numbers['upper']}** |\n"
        f"| **lower bound** (Monte-Carlo) | {numbers['lower']} |\n"
        f"| gap | {numbers['gap']} |\n"
        f"| IQC time / Monte-Carlo time | {numbers['iqc_time']} / {numbers['mc_time']} |\n\n"
        f"IQC: {state.analysis_message}\n\nMonte-Carlo: {state.mc_message}\n"
    )
    return pn.Column(
        pn.pane.Markdown(text, sizing_mode="stretch_width"),
        pn.Row(
            pn.pane.HoloViews(plots.deviation_scatter(state.study, upper)),
            pn.pane.HoloViews(plots.deviation_histories(state.study, upper), width=620),
        ),
    )


def report_html(state: DashboardState) -> str:
    """The standalone HTML report (all JavaScript and CSS inline: opens offline)."""
    buffer = io.StringIO()
    with set_resource_mode("inline"):
        report_layout(state).save(buffer, resources=INLINE, title="lfexplorer report")
    return _inline_panel_stylesheets(buffer.getvalue())


_PANEL_CDN = re.compile(
    r"https://cdn\.holoviz\.org/panel/[^/\"']+/dist/([^\"'?\s]+)(\?v=[^\"'\s]*)?"
)


def _inline_panel_stylesheets(html: str) -> str:
    """Replace the links to Panel's CDN that ``save`` leaves in the document (Panel issues
    #6759, #7073) by ``data:`` URIs of the same files shipped with the installed Panel."""
    dist = Path(pn.__file__).parent / "dist"

    def local(match):
        path = dist / match.group(1)
        if not path.is_file():
            return match.group(0)
        encoded = base64.b64encode(path.read_bytes()).decode("ascii")
        return f"data:text/css;base64,{encoded}"

    return _PANEL_CDN.sub(local, html)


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
