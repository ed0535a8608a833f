"""Thin Panel views over :class:`~lfexplorer.dashboard.state.DashboardState`."""

from __future__ import annotations

import io

import holoviews as hv
import numpy as np
import panel as pn

from .. import plots, report
from ..formation import ADVANCED_FIELDS, FIELDS, FORMATION_FIELDS
from .names import ADVANCED_PARAMETERS
from .panels import Design, Followers, Sensitivities, WorstCase, shown_upper, with_bound
from .redraws import RENDERING, watcher
from .state import DashboardState

pn.extension(notifications=False)


#: The labels of the formation choices' button groups (every formation field but the count).
_CHOICE_LABELS = {
    "topology": "topology",
    "wind": "wind on",
    "gust_model": "gusts",
    "turbulence": "Dryden level",
}


def _labelled_choice(state: DashboardState, name: str, label: str) -> pn.Row:
    """A button group for one formation choice with its label to its left."""
    buttons = pn.widgets.RadioButtonGroup.from_param(
        state.param[name], name=label, sizing_mode="stretch_width"
    )
    text = pn.pane.HTML(
        f'<span style="font-size: 14px">{label}</span>', width=95, margin=(12, 5, 0, 15)
    )
    return pn.Row(text, buttons, sizing_mode="stretch_width")


class Controls(pn.viewable.Viewer):
    """Sliders for the scenario (throttled: they act when released) and the run settings."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        widgets = {
            name: {
                "type": pn.widgets.FloatSlider,
                "throttled": True,
                "step": field.step,
                "name": field.label,
            }
            for name, field in FIELDS.items()
        }
        widgets["vehicles"] = {
            "type": pn.widgets.IntSlider,
            "throttled": True,
            "name": "vehicles N (leader included)",
        }
        widgets["observed"] = {
            "type": pn.widgets.IntSlider,
            "throttled": True,
            "name": "observed follower (0: the last)",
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
        self._panel = pn.Column(
            pn.Param(
                state,
                parameters=[*FIELDS, "vehicles"],
                widgets=widgets,
                show_name=False,
                sizing_mode="stretch_width",
            ),
            *(
                _labelled_choice(state, name, _CHOICE_LABELS[name])
                for name in FORMATION_FIELDS
                if name != "vehicles"
            ),
            pn.Param(
                state,
                parameters=["observed", "runs", "seed"],
                widgets=widgets,
                show_name=False,
                sizing_mode="stretch_width",
            ),
            sizing_mode="stretch_width",
        )
        advanced = {
            ADVANCED_FIELDS[name].parameter: {
                "type": pn.widgets.FloatSlider,
                "throttled": True,
                "step": ADVANCED_FIELDS[name].step,
                "format": "0." + "0" * ADVANCED_FIELDS[name].decimals,
                "name": ADVANCED_FIELDS[name].label,
            }
            for name in ADVANCED_PARAMETERS.values()
        }
        self._advanced = pn.Card(
            pn.pane.Markdown(
                "Every vehicle's controller and airframe (the paper's values to start with); "
                "each move is a new scenario, certified and simulated like the others.",
                sizing_mode="stretch_width",
            ),
            pn.Param(
                state,
                parameters=list(ADVANCED_PARAMETERS),
                widgets=advanced,
                show_name=False,
                sizing_mode="stretch_width",
            ),
            title="Advanced: vehicle and controller",
            collapsed=True,
            sizing_mode="stretch_width",
            css_classes=["lf-advanced"],
        )

    def __panel__(self):
        return pn.Column(
            "### Scenario and study", self._panel, self._advanced, sizing_mode="stretch_width"
        )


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
            watcher(self._refresh),
            [
                "analysis",
                "study",
                "error",
                "mc_done",
                "mc_total",
                "analysis_message",
                "mc_message",
                "analysis_state",
                "mc_state",
                "provisional",
                "prefetching",
                "waited_seconds",
                "actuators",
            ],
        )
        self._refresh()

    def _refresh(self, *_):
        state = self.state
        numbers = state.summary()
        warning = ""
        if numbers["check"] == "nonlinear excess":  # a limit of the model, not a bug
            warning = f"\n\n*Note: {numbers['check_message']}.*"
        elif not numbers["consistent"]:
            warning = f"\n\n**Lower bound above upper bound: {numbers['check_message']}.**"
        background = f"\n\n*{state.prefetching}*" if state.prefetching else ""
        self._text.object = (
            f"| result | value |\n|---|---|\n"
            f"| **Upper bound** (guaranteed) | **{numbers['upper']}** |\n"
            f"| the bound holds for | {numbers['valid_for']} |\n"
            f"| **Lower bound** (Monte-Carlo) | {numbers['lower']} |\n"
            f"| the study's gusts | {numbers['gusts']} |\n"
            f"| gap (upper - lower) / upper | {numbers['gap']} |\n"
            f"| best bound this IQC class can prove, at least | {numbers['class_lower']} |\n"
            f"| IQC analysis | {numbers['analysis_state']}, {numbers['iqc_time']} |\n"
            f"| Monte-Carlo | {numbers['mc_state']}, {numbers['mc_time']} |\n"
            f"| runs | {numbers['runs']} |\n"
            f"| rotor commands (guaranteed peak) | {numbers['actuators']} |\n\n"
            f"**IQC:** {state.analysis_message}\n\n**Monte-Carlo:** {state.mc_message}"
            f"{warning}{background}"
        )
        self._alert.object = state.error
        self._alert.visible = bool(state.error)
        self._progress.max = max(1, state.mc_total)
        self._progress.value = min(state.mc_done, self._progress.max)

    def __panel__(self):
        return pn.Column(self._alert, self._text, self._progress, sizing_mode="stretch_width")


class Plots(pn.viewable.Viewer):
    """Fig. 7 (scatter with bound circles) and Fig. 8 (histories) of the current study, the
    formation's plan and the bound against the link delay."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        # Updated in place: each change sends the browser new data, not a new figure.
        upper = shown_upper(state)
        # A click in Fig. 7 replays the nearest run in the worst-case view.
        self._tap = hv.streams.Tap(x=None, y=None)
        self._tap.add_subscriber(self._replay_tapped)
        self._live_scatter = plots.LiveFigure(
            plots.deviation_scatter, state.study, upper, streams=[self._tap]
        )
        self._live_histories = plots.LiveFigure(plots.deviation_histories, state.study, upper)
        self._live_delays = plots.LiveFigure(plots.delay_bounds, self._cover())
        self._scatter = pn.pane.HoloViews(self._live_scatter.figure, min_height=420)
        self._histories = pn.pane.HoloViews(
            self._live_histories.figure, sizing_mode="stretch_width", min_height=420
        )
        self._formation = pn.pane.HoloViews(min_height=200)
        self._delays = pn.pane.HoloViews(
            self._live_delays.figure, sizing_mode="stretch_width", min_height=300
        )
        self._live_trend = plots.LiveFigure(plots.bound_trend, state.trend)
        self._trend = pn.pane.HoloViews(
            self._live_trend.figure, sizing_mode="stretch_width", min_height=280
        )
        self._plan = None
        state.param.watch(watcher(self._refresh), ["analysis", "provisional", "study"])
        state.param.watch(watcher(self._refresh_delays), ["analysis"])
        state.param.watch(watcher(self._refresh_trend), ["trend"])
        state.param.watch(watcher(self._refresh_formation), ["generation", "error"])
        self._refresh_formation()
        self._refresh_trend()

    def _cover(self):
        return getattr(self.state.analysis, "cover", None)

    def _replay_tapped(self, x=None, y=None, **_):
        run = nearest_run(self.state.study, x, y)
        if run is not None:
            self.state.replay_run(run)

    def _refresh(self, *_):
        upper = shown_upper(self.state)
        self._live_scatter.show(self.state.study, upper)
        self._live_histories.show(self.state.study, upper)

    def _refresh_delays(self, *_):
        self._live_delays.show(self._cover())

    def _refresh_trend(self, *_):
        self._live_trend.show(self.state.trend)

    def _refresh_formation(self, *_):
        try:
            scenario = self.state.scenario()
        except (TypeError, ValueError):
            return  # the error is shown by the summary; keep the last valid plan
        # Redrawn only when the plan changes (most slider moves leave it as it is).
        plan = (scenario.trim().vehicles[:, :2].round(9).tobytes(), scenario.observed_follower)
        plan += (scenario.topology, scenario.vehicles)
        if plan != self._plan:
            self._plan = plan
            self._formation.object = plots.formation_plan(scenario)

    def __panel__(self):
        return pn.Column(
            pn.Row(self._scatter, self._histories, sizing_mode="stretch_width"),
            pn.Row(self._formation, self._delays, sizing_mode="stretch_width"),
            self._trend,
            sizing_mode="stretch_width",
        )


def nearest_run(study, x: float, y: float, *, tolerance: float = 0.05) -> int | None:
    """The run whose deviation at T is nearest the point ``(x, y)`` [m] of Fig. 7, if it lies
    within ``tolerance`` times the cloud's extent (None otherwise)."""
    if study is None or not study.runs or x is None or y is None:
        return None
    distances = np.hypot(study.deviation[:, 0] - x, study.deviation[:, 1] - y)
    distances = np.where(np.isfinite(distances), distances, np.inf)  # a diverged run: none
    nearest = int(np.argmin(distances))
    extent = max(float(np.nanmax(np.abs(study.deviation), initial=0.0)), 1e-6)
    if distances[nearest] > tolerance * 2 * extent:
        return None
    return int(study.run_index[nearest])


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
        notes.append("The exact upper bound was still being computed when the report was saved.")
    return report.report_html(
        scenario,
        analysis=state.analysis,
        studies=[state.study] if state.study is not None else [],
        notes=[n for n in notes if n.split(": ", 1)[-1]],
        string=state.follower_bounds or None,
        sensitivities=state.sensitivities,
        actuators=state.actuators,
        replay=None if state.replay is None else with_bound(state.replay, shown_upper(state)),
    )


class Dashboard(pn.viewable.Viewer):
    """The whole app: controls and download on the left; summary, progress and plots."""

    def __init__(self, state: DashboardState | None = None, **params):
        super().__init__(**params)
        self.state = state if state is not None else DashboardState()
        self._download = pn.widgets.FileDownload(
            callback=self._report,
            filename="lfexplorer-report.html",
            label="Download HTML report",
            button_type="primary",
        )
        self.controls = Controls(self.state)
        self.summary = Summary(self.state)
        self.followers = Followers(self.state)
        self.plots = Plots(self.state)
        self.sensitivities = Sensitivities(self.state)
        self.design = Design(self.state)
        self.worst = WorstCase(self.state)

    def _report(self):
        return io.BytesIO(report_html(self.state).encode("utf-8"))

    def sidebar(self) -> pn.Column:
        return pn.Column(self.controls, self._download, sizing_mode="stretch_width")

    def main(self) -> pn.Column:
        return pn.Column(
            self.summary,
            self.followers,
            self.plots,
            self.worst,
            self.sensitivities,
            self.design,
            sizing_mode="stretch_width",
        )

    def _repr_mimebundle_(self, include=None, exclude=None):
        with RENDERING:  # the state's threads wait (see RENDERING)
            return super()._repr_mimebundle_(include, exclude)

    def __panel__(self):
        return pn.Row(
            pn.Column(self.sidebar(), width=330),
            pn.Column(TITLE_MARKDOWN, self.main(), sizing_mode="stretch_width"),
            sizing_mode="stretch_width",
        )

    def page(self) -> pn.template.FastListTemplate:
        """The served page: a template with the controls in its sidebar."""
        return pn.template.FastListTemplate(
            title=TITLE,
            sidebar=[self.sidebar()],
            main=[self.main()],
            sidebar_width=340,
            accent="#c0392b",
            design=OfflineFast,
            # The summary says what runs; a spinner animating for minutes only costs CPU.
            busy_indicator=None,
        )


class OfflineFast(pn.theme.Fast):
    """Panel's Fast design without its web font: the page loads nothing from the internet.

    Panel finds a design's bundled files by the lower-cased class name, hence ``__name__``.
    """

    _resources = {key: value for key, value in pn.theme.Fast._resources.items() if key != "font"}


OfflineFast.__name__ = "Fast"


TITLE = "lfexplorer: how far can the follower drift?"
TITLE_MARKDOWN = f"## {TITLE}"


def app(**state_options) -> Dashboard:
    """The dashboard for a notebook cell (one state per call; it starts computing at once)."""
    return Dashboard(DashboardState(**state_options))


def serve_page(**state_options) -> pn.template.FastListTemplate:
    """The page of one server session (``app.py``).

    Nothing is computed for a bare page fetch: the work starts when a browser has loaded the
    page (``pn.state.onload``) and stops when the session ends
    (``pn.state.on_session_destroyed``). Sessions share results through the cache and the
    analyses in progress (:mod:`lfexplorer.dashboard.jobs`).
    """
    state = DashboardState(autostart=False, **state_options)
    dashboard = Dashboard(state)
    pn.state.onload(state.start)
    pn.state.on_session_destroyed(lambda _context: state.close())
    return dashboard.page()
