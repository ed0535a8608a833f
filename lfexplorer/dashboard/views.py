"""Thin Panel views over :class:`~lfexplorer.dashboard.state.DashboardState`."""

from __future__ import annotations

import dataclasses
import io
import logging
import math
import threading
import time
import weakref

import holoviews as hv
import numpy as np
import panel as pn
from panel.io.document import hold
from panel.io.state import set_curdoc

from .. import plots, report
from ..animation import replay_figure
from ..formation.fields import ADVANCED_FIELDS, FIELDS, FORMATION_FIELDS
from .names import ADVANCED_PARAMETERS
from .state import DashboardState

pn.extension(notifications=False)

LOG = logging.getLogger("lfexplorer.dashboard")

#: Slider steps of the scenario parameters.


#: The views draw what changed at most this long [ms] after the first change, all at once.
#: A new generation resets the display and a stored bound lands 10-40 ms later (measured on
#: the paper's scenario): one drawing for both instead of two.
REDRAW_DELAY_MS = 100


class _Redraws:
    """The views' refreshes asked for (from any thread) within ``REDRAW_DELAY_MS``, run
    together on the session's event loop: one message to the browser and one recomputation of
    the document's model graph for all of them (Bokeh walks every model of the page after
    each change otherwise: measured, half the time of an update). A state change in a
    background thread only asks."""

    def __init__(self, doc):
        self._doc = doc
        self._lock = threading.Lock()
        self._due: dict = {}  # refresh functions, in the order asked, each once

    def ask(self, refresh):
        with self._lock:
            first = not self._due
            self._due[refresh] = None
        if first:
            try:
                # The only call that is safe from any thread (it wakes the event loop); the
                # delay is set on the loop's own thread (from another thread, a timeout
                # callback waited for the loop's next event: seconds, measured).
                self._doc.add_next_tick_callback(self._delay)
            except (RuntimeError, ValueError):  # the session has ended: nothing to draw
                with self._lock:
                    self._due.clear()

    def _delay(self):
        self._doc.add_timeout_callback(self._run, REDRAW_DELAY_MS)

    def _run(self):
        with self._lock:
            due, self._due = list(self._due), {}
        began = time.perf_counter()
        spent = []
        with set_curdoc(self._doc), hold(self._doc, freeze=True):
            for refresh in due:
                name, start = getattr(refresh, "__qualname__", repr(refresh)), time.perf_counter()
                try:
                    refresh()
                except Exception:  # noqa: BLE001 (one view failing must not stop the others)
                    LOG.exception("drawing %s failed", name)
                spent.append((name, time.perf_counter() - start))
            drawn = time.perf_counter()
        if LOG.isEnabledFor(logging.DEBUG):
            LOG.debug(
                "redrawn in %.3f s, sent in %.3f s: %s",
                drawn - began,
                time.perf_counter() - drawn,
                ", ".join(f"{name} {seconds:.3f} s" for name, seconds in spent),
            )


_REDRAWS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


#: Held while a notebook renders a dashboard: outside a server session the state's threads
#: redraw at once, and a redraw that replaced a model being rendered failed the cell ("A Bokeh
#: Model must be part of a Document", seen once in CI).
_RENDERING = threading.RLock()


def _at_once(refresh):
    def run(*_):
        with _RENDERING:
            refresh()

    return run


def _watcher(refresh):
    """``refresh`` as a param watcher: batched on the event loop of the session being built,
    at once outside a server session (a notebook, a test), never while one renders."""
    doc = pn.state.curdoc
    if doc is None or doc.session_context is None:
        return _at_once(refresh)
    redraws = _REDRAWS.setdefault(doc, _Redraws(doc))
    return lambda *_: redraws.ask(refresh)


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
            _watcher(self._refresh),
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


class Followers(pn.viewable.Viewer):
    """Every follower's guaranteed bound (as the idle prefetcher analyses them) against its
    simulated worst deviation, with the ratios per link (hidden for a pair)."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        self._text = pn.pane.Markdown(sizing_mode="stretch_width", css_classes=["lf-followers"])
        state.param.watch(_watcher(self._refresh), ["follower_bounds", "study", "error"])
        self._refresh()

    def _refresh(self, *_):
        self._text.object = followers_text(self.state)
        self._text.visible = bool(self._text.object)

    def __panel__(self):
        return self._text


class Sensitivities(pn.viewable.Viewer):
    """The certified sensitivities of the current values on demand: a button, the progress,
    the tornado chart (:func:`lfexplorer.plots.sensitivity_tornado`)."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        self._button = pn.widgets.Button(
            name="Which field matters? Certify every field a step either side",
            button_type="default",
            css_classes=["lf-sensitivity-button"],
        )
        self._button.on_click(lambda _event: state.compute_sensitivities())
        self._shown = None  # the result drawn
        self._text = pn.pane.Markdown(sizing_mode="stretch_width", css_classes=["lf-sensitivity"])
        # A new figure per result (its rows and ticks are the result's), shown and hidden
        # through its column: toggling a HoloViews pane's own ``visible`` makes Panel re-sync
        # its Bokeh properties, which fails (its stylesheets are models).
        self._pane = pn.pane.HoloViews(
            plots.sensitivity_tornado(None), sizing_mode="stretch_width", min_height=200
        )
        self._figure = pn.Column(
            self._pane,
            visible=False,
            sizing_mode="stretch_width",
        )
        state.param.watch(
            _watcher(self._refresh),
            ["sensitivities", "sensitivity_state", "sensitivity_message"],
        )
        self._refresh()

    def _refresh(self, *_):
        state = self.state
        running = state.sensitivity_state == "running"
        self._button.disabled = running
        result = state.sensitivities
        if state.sensitivity_state == "idle":
            self._text.object = (
                "*Sensitivities: every numeric field (the sliders and the advanced ones) a 5 % "
                "step either side, each bound certified at the current certificate's "
                "multipliers (about 30 s for the paper's pair on 2 cores).*"
            )
        else:
            self._text.object = f"**Sensitivities ({state.sensitivity_state}):** " + (
                state.sensitivity_message
            )
        shown = result is not None and bool(result.fields)
        if shown and result is not self._shown:
            self._pane.object = plots.sensitivity_tornado(result)
            self._shown = result
        self._figure.visible = shown

    def __panel__(self):
        return pn.Column(self._button, self._text, self._figure, sizing_mode="stretch_width")


class Design(pn.viewable.Viewer):
    """The design action: a button, a cancel button, the progress (certified drift per poll)
    and the result; when it ends the sliders move to the design."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        self._button = pn.widgets.Button(
            name="Find the best gains (certified, within the rotor limits)",
            button_type="default",
            css_classes=["lf-design-button"],
        )
        self._button.on_click(lambda _event: state.compute_design())
        self._cancel = pn.widgets.Button(
            name="Stop the design", button_type="light", css_classes=["lf-design-cancel"]
        )
        self._cancel.on_click(lambda _event: state.cancel_design())
        self._text = pn.pane.Markdown(sizing_mode="stretch_width", css_classes=["lf-design"])
        self._pane = pn.pane.HoloViews(
            plots.design_progress(()), sizing_mode="stretch_width", height=220
        )
        self._figure = pn.Column(self._pane, visible=False, sizing_mode="stretch_width")
        state.param.watch(
            _watcher(self._refresh), ["design", "design_state", "design_message", "design_history"]
        )
        self._refresh()

    def _refresh(self, *_):
        state = self.state
        running = state.design_state == "running"
        self._button.disabled = running
        self._cancel.visible = running
        if state.design_state == "idle":
            self._text.object = (
                "*Design: the formation gains and the inner velocity loop (K_v, K_omega, "
                "velocity, velocity integral) with the lowest certified drift, keeping the "
                "guaranteed rotor commands within their limits and a bound at 1.25 b and 1.25 "
                "tau_max (about 2 min on 2 cores); the sliders then move to the design.*"
            )
        else:
            self._text.object = f"**Design ({state.design_state}):** {state.design_message}"
        history = state.design_history
        self._figure.visible = bool(history)
        if history:
            self._pane.object = plots.design_progress(history)

    def __panel__(self):
        return pn.Column(
            pn.Row(self._button, self._cancel, sizing_mode="stretch_width"),
            self._text,
            self._figure,
            sizing_mode="stretch_width",
        )


def followers_text(state: DashboardState) -> str:
    """The followers table of the current values ('' for a pair or invalid values)."""
    try:
        scenario = state.scenario()
    except (TypeError, ValueError):
        return ""
    bounds = state.follower_bounds
    if len(bounds) != scenario.vehicles - 1:
        return ""
    study = state.study
    simulated = study.follower_lower_bounds if study is not None and study.runs else None
    waiting = sum(math.isnan(b) for b in bounds)
    after = "Each follower's bound is the analysis of the path from the leader to it; " + (
        f"{waiting} not analysed yet are computed in the background once the dashboard is "
        "idle (the other followers first, then the sliders' neighbours)."
        if waiting
        else "every follower is analysed."
    )
    return report.followers_markdown(scenario, simulated, bounds, after=after)


def _upper(state: DashboardState) -> float:
    """The bound valid for the values shown: the exact one, or one from a larger set."""
    if state.analysis is not None:
        return state.analysis.gamma
    if state.provisional is not None:
        return state.provisional.gamma
    return math.nan


class Plots(pn.viewable.Viewer):
    """Fig. 7 (scatter with bound circles) and Fig. 8 (histories) of the current study, the
    formation's plan and the bound against the link delay."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        # Updated in place: each change sends the browser new data, not a new figure.
        upper = _upper(state)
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
        state.param.watch(_watcher(self._refresh), ["analysis", "provisional", "study"])
        state.param.watch(_watcher(self._refresh_delays), ["analysis"])
        state.param.watch(_watcher(self._refresh_trend), ["trend"])
        state.param.watch(_watcher(self._refresh_formation), ["generation", "error"])
        self._refresh_formation()
        self._refresh_trend()

    def _cover(self):
        return getattr(self.state.analysis, "cover", None)

    def _replay_tapped(self, x=None, y=None, **_):
        run = nearest_run(self.state.study, x, y)
        if run is not None:
            self.state.replay_run(run)

    def _refresh(self, *_):
        upper = _upper(self.state)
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


class WorstCase(pn.viewable.Viewer):
    """The worst case, replayed and animated: the worst member the member search finds for
    the current values (or the study's worst run until it is found), or the run picked by a
    click in Fig. 7. It plays in the browser (Play, Pause, the slider)."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        self._text = pn.pane.Markdown(sizing_mode="stretch_width", css_classes=["lf-replay-text"])
        self._back = pn.widgets.Button(
            name="Show the worst member found",
            button_type="light",
            css_classes=["lf-replay-back"],
            visible=False,
        )
        self._back.on_click(lambda _event: state.show_worst_case())
        self._pane = pn.pane.Bokeh(sizing_mode="fixed")
        # Shown and hidden as a column: the pane syncs Bokeh's own properties on every change.
        self._figure = pn.Column(self._pane, visible=False, css_classes=["lf-replay"])
        self._shown = None
        state.param.watch(
            _watcher(self._refresh), ["replay", "replay_message", "worst_case", "analysis"]
        )
        self._refresh()

    def _refresh(self, *_):
        state = self.state
        replay = state.replay
        self._back.visible = state.worst_case is not None and (
            replay is not state.worst_case.replay
        )
        if replay is None:
            self._text.object = (
                "### The worst case, replayed\n\n*The replay appears once the study has "
                "finished (its worst run), then the worst member the member search finds "
                "(seconds). Click a run in Fig. 7 to replay it.*"
            )
            self._figure.visible = False
            self._shown = None
            return
        upper = _upper(state)
        key = (replay, upper)  # the object itself: an id may be reused once it is freed
        self._text.object = (
            f"### The worst case, replayed\n\n{state.replay_message} Click a run in Fig. 7 "
            "to replay it."
        )
        if self._shown is None or key[0] is not self._shown[0] or key[1] != self._shown[1]:
            shown = replay if replay.bound == upper else _with_bound(replay, upper)
            self._pane.object = replay_figure(shown, width=1100)
            self._shown = key
        self._figure.visible = True

    def __panel__(self):
        return pn.Column(self._text, self._back, self._figure, sizing_mode="stretch_width")


def _with_bound(replay, upper: float):
    """``replay`` shown against the bound valid now."""
    return dataclasses.replace(replay, bound=upper)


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
        replay=None if state.replay is None else _with_bound(state.replay, _upper(state)),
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
        with _RENDERING:  # the state's threads wait (see _RENDERING)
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
