"""The dashboard's panels of the results a user asks for: every follower's bound, the
sensitivities, the design and the worst case replayed.
"""

from __future__ import annotations

import dataclasses
import math

import panel as pn

from .. import plots, report
from ..animation import replay_figure
from .redraws import watcher
from .state import DashboardState


class Followers(pn.viewable.Viewer):
    """Every follower's guaranteed bound (as the idle prefetcher analyses them) against its
    simulated worst deviation, with the ratios per link (hidden for a pair)."""

    def __init__(self, state: DashboardState, **params):
        super().__init__(**params)
        self.state = state
        self._text = pn.pane.Markdown(sizing_mode="stretch_width", css_classes=["lf-followers"])
        state.param.watch(watcher(self._refresh), ["follower_bounds", "study", "error"])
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
            watcher(self._refresh),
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
            watcher(self._refresh), ["design", "design_state", "design_message", "design_history"]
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


def shown_upper(state: DashboardState) -> float:
    """The bound valid for the values shown: the exact one, or one from a larger set."""
    if state.analysis is not None:
        return state.analysis.gamma
    if state.provisional is not None:
        return state.provisional.gamma
    return math.nan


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
            watcher(self._refresh), ["replay", "replay_message", "worst_case", "analysis"]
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
        upper = shown_upper(state)
        key = (replay, upper)  # the object itself: an id may be reused once it is freed
        self._text.object = (
            f"### The worst case, replayed\n\n{state.replay_message} Click a run in Fig. 7 "
            "to replay it."
        )
        if self._shown is None or key[0] is not self._shown[0] or key[1] != self._shown[1]:
            shown = replay if replay.bound == upper else with_bound(replay, upper)
            self._pane.object = replay_figure(shown, width=1100)
            self._shown = key
        self._figure.visible = True

    def __panel__(self):
        return pn.Column(self._text, self._back, self._figure, sizing_mode="stretch_width")


def with_bound(replay, upper: float):
    """``replay`` shown against the bound valid now."""
    return dataclasses.replace(replay, bound=upper)
