"""The replay of one run, animated in the browser (presentation layer: imports Bokeh).

:func:`replay_figure` turns a :class:`lfexplorer.Replay` into a Bokeh layout that plays by
itself in the browser — in the dashboard, in a notebook and in a standalone HTML file alike,
since no Python runs while it plays:

* the plan view in the frame of the mission plan (the leader's nominal position at the origin):
  every vehicle, its trail, the observed follower's formation point with the circle of the
  guaranteed bound around it, and the gust on the leader as an arrow;
* the gust's force ``|F(t)|`` and ``||delta_E(t)||`` with the bound at T, the current time
  marked on both;
* a Play / Pause button and a time slider (scrub).

Every frame is in one ``ColumnDataSource`` (:data:`FRAMES` frames at most); a ``CustomJS``
callback on the slider moves the glyphs, and the button advances the slider on a timer.
"""

from __future__ import annotations

import math
import secrets
from typing import NamedTuple

import numpy as np
from bokeh.layouts import column, row
from bokeh.models import (
    Arrow,
    Button,
    ColumnDataSource,
    CustomJS,
    Div,
    Label,
    Slider,
    Span,
    VeeHead,
)
from bokeh.plotting import figure

#: Frames at most (the replay's steps are subsampled to this many).
FRAMES = 201
#: Milliseconds between frames while playing.
FRAME_MS = 50
LEADER_COLOR = "#2c3e50"
FOLLOWER_COLOR = "#7f8c8d"
OBSERVED_COLOR = "#e67e22"
BOUND_COLOR = "#c0392b"
GUST_COLOR = "#16a085"

_UPDATE = """
const i = slider.value;
const d = frames.data;
const n = vehicles;
const xs = [], ys = [], trail_x = [], trail_y = [];
for (let k = 0; k < n; k++) {
  xs.push(d['x' + k][i]);
  ys.push(d['y' + k][i]);
  trail_x.push(d['x' + k].slice(0, i + 1));
  trail_y.push(d['y' + k].slice(0, i + 1));
}
now.data = {x: xs, y: ys, color: now.data.color, name: now.data.name};
trails.data = {xs: trail_x, ys: trail_y, color: trails.data.color};
target.data = {x: [d.px[i]], y: [d.py[i]], r: [radius]};
const x0 = [], y0 = [], x1 = [], y1 = [];
for (let k = 0; k < pushed; k++) {
  x0.push(xs[k]); y0.push(ys[k]);
  x1.push(xs[k] + d['ax' + k][i]); y1.push(ys[k] + d['ay' + k][i]);
}
gust.data = {x0: x0, y0: y0, x1: x1, y1: y1};
for (const span of spans) { span.location = d.t[i]; }
clock.text = 't = ' + d.t[i].toFixed(2) + ' s   ||δE|| = ' + d.distance[i].toFixed(4) + ' m';
"""

_PLAY = """
if (button.tags.length && button.tags[0]) {
  clearInterval(button.tags[0]);
  button.tags = [];
  button.label = '▶ Play';
  return;
}
if (slider.value >= slider.end) { slider.value = slider.start; }
button.label = '❚❚ Pause';
const timer = setInterval(() => {
  if (slider.value >= slider.end) {
    clearInterval(timer);
    button.tags = [];
    button.label = '▶ Play';
    return;
  }
  slider.value = slider.value + 1;
}, interval);
button.tags = [timer];
"""


def frame_indices(steps: int, frames: int = FRAMES) -> np.ndarray:
    """Indices into the ``steps + 1`` step times: at most ``frames``, both ends included."""
    count = min(frames, steps + 1)
    return np.unique(np.round(np.linspace(0, steps, count)).astype(int))


def frame_data(replay, frames: int = FRAMES) -> dict:
    """The columns of every frame: ``t``, each vehicle's ``x<k>``/``y<k>`` [m], the observed
    follower's formation point ``px``/``py``, the gust arrow ``ax``/``ay`` (scaled, see
    :func:`gust_scale`), ``force`` [N] and ``distance`` ``||delta_E||`` [m]."""
    at = frame_indices(replay.times.size - 1, frames)
    positions = replay.positions[:, at]
    point = replay.formation_points[replay.observed - 1][at]
    forces = _per_vehicle(replay.forces)
    force = forces[np.minimum(at, forces.shape[0] - 1)]  # (frames, G, 2)
    scale = gust_scale(replay)
    data = {"t": replay.times[at], "px": point[:, 0], "py": point[:, 1]}
    for k in range(replay.vehicles):
        data[f"x{k}"], data[f"y{k}"] = positions[k, :, 0], positions[k, :, 1]
    for k in range(force.shape[1]):
        data[f"ax{k}"], data[f"ay{k}"] = scale * force[:, k, 0], scale * force[:, k, 1]
    data["ax"], data["ay"] = data["ax0"], data["ay0"]
    data["force"] = np.linalg.norm(force, axis=2).max(axis=1)
    data["distance"] = replay.distance[at]
    return data


def _per_vehicle(forces: np.ndarray) -> np.ndarray:
    """(S, G, 2) the gust on each pushed vehicle from a replay's (S, 2) or (S, N, 2) forces."""
    return forces[:, None] if forces.ndim == 2 else forces


def gust_scale(replay) -> float:
    """Metres of arrow per newton: the strongest gust is drawn half a separation long."""
    strongest = float(np.linalg.norm(_per_vehicle(replay.forces), axis=2).max(initial=0.0))
    separation = min(replay.scenario.formation.geometry(k)[0] for k in range(1, replay.vehicles))
    return 0.5 * separation / strongest if strongest > 0 else 0.0


def replay_figure(replay, *, width: int = 1100, frames: int = FRAMES, title: str | None = None):
    """The animated replay as a Bokeh layout (see the module docstring).

    Parameters
    ----------
    replay : Replay
    width : int
        Width of the whole layout [px].
    frames : int
        Frames at most.
    title : str, optional
        The heading (default: the replay's summary).
    """
    data = frame_data(replay, frames)
    bound = replay.bound if math.isfinite(replay.bound) else 0.0
    # One tag for this figure's slider and vehicles: a page may still hold a replaced one's.
    tag = secrets.token_hex(6)
    sources = _sources(replay, data, bound, tag)
    plan_size = min(480, width // 2 - 20)
    plan = _plan_view(data, replay.vehicles, bound, sources, plan_size)
    force_plot, distance_plot, spans = _time_plots(
        replay, data, sources.frames, bound, width - plan_size - 20, plan_size // 2
    )
    slider, button = _controls(plan, sources, spans, replay.vehicles, bound, width, tag)
    heading = Div(
        text=f"<b>{_escape(title or replay.summary())}</b><br>{_escape(_caption(replay))}",
        width=width,
        name="lf-replay-caption",
    )
    return column(
        heading,
        row(plan, column(force_plot, distance_plot)),
        row(button, slider),
        name="lf-replay",
    )


class _Sources(NamedTuple):
    """The data sources of a replay figure: every frame, and what the slider's callback moves
    to the current frame."""

    #: Every frame's columns (:func:`frame_data`).
    frames: ColumnDataSource
    #: Each vehicle's position ``x``, ``y`` [m], its ``color`` and ``name``.
    now: ColumnDataSource
    #: Each vehicle's trail ``xs``, ``ys`` [m] up to the frame, and its ``color``.
    trails: ColumnDataSource
    #: The observed follower's formation point ``x``, ``y`` [m] and the bound ``r`` [m].
    target: ColumnDataSource
    #: The gust arrow on each pushed vehicle, from ``x0``, ``y0`` to ``x1``, ``y1`` [m].
    gust: ColumnDataSource
    #: Vehicles the gust pushes (the arrows).
    pushed: int


def _sources(replay, data: dict, bound: float, tag: str) -> _Sources:
    """The figure's sources at the first frame of ``data`` (:func:`frame_data`), ``bound``
    [m] the circle's radius, ``tag`` the one of the vehicles' source."""
    frames_source = ColumnDataSource(data, name="lf-replay-frames")
    n, observed = replay.vehicles, replay.observed
    names = ["leader"] + [f"follower {k}" for k in range(1, n)]
    colors = [LEADER_COLOR] + [
        OBSERVED_COLOR if k == observed else FOLLOWER_COLOR for k in range(1, n)
    ]
    now = ColumnDataSource(
        {
            "x": [data[f"x{k}"][0] for k in range(n)],
            "y": [data[f"y{k}"][0] for k in range(n)],
            "color": colors,
            "name": names,
        },
        name="lf-replay-now",
        tags=[tag],
    )
    trails = ColumnDataSource(
        {
            "xs": [data[f"x{k}"][:1] for k in range(n)],
            "ys": [data[f"y{k}"][:1] for k in range(n)],
            "color": colors,
        },
    )
    target = ColumnDataSource({"x": data["px"][:1], "y": data["py"][:1], "r": [bound]})
    pushed = _per_vehicle(replay.forces).shape[1]
    gust = ColumnDataSource(
        {
            "x0": [data[f"x{k}"][0] for k in range(pushed)],
            "y0": [data[f"y{k}"][0] for k in range(pushed)],
            "x1": [data[f"x{k}"][0] + data[f"ax{k}"][0] for k in range(pushed)],
            "y1": [data[f"y{k}"][0] + data[f"ay{k}"][0] for k in range(pushed)],
        }
    )
    return _Sources(frames_source, now, trails, target, gust, pushed)


def _plan_ranges(data: dict, n: int, bound: float):
    """``(x_range, y_range)`` [m] of the plan view: a square holding every vehicle's and the
    formation point's positions of ``data`` with the bound's circle, for ``n`` vehicles."""
    xs = np.concatenate([data[f"x{k}"] for k in range(n)] + [data["px"]])
    ys = np.concatenate([data[f"y{k}"] for k in range(n)] + [data["py"]])
    pad = max(bound, 0.3) + 0.3
    x_range = (float(xs.min()) - pad, float(xs.max()) + pad)
    y_range = (float(ys.min()) - pad, float(ys.max()) + pad)
    half = max(x_range[1] - x_range[0], y_range[1] - y_range[0]) / 2
    mid_x, mid_y = sum(x_range) / 2, sum(y_range) / 2
    return (mid_x - half, mid_x + half), (mid_y - half, mid_y + half)


def _plan_view(data: dict, n: int, bound: float, sources: _Sources, size: int):
    """The plan view, ``size`` px square: the vehicles of ``n`` with their trails, the
    formation point with the circle of ``bound`` [m] (none at 0) and the gust arrows."""
    x_range, y_range = _plan_ranges(data, n, bound)
    plan = figure(
        title="Plan view (mission-plan frame, leader nominally at 0)",
        x_range=x_range,
        y_range=y_range,
        width=size,
        height=size,
        match_aspect=True,
        x_axis_label="x along the plan [m]",
        y_axis_label="y [m]",
        tools="pan,wheel_zoom,reset,save",
        output_backend="canvas",
        name="lf-replay-plan",
    )
    plan.multi_line(
        "xs", "ys", source=sources.trails, line_color="color", line_alpha=0.5, line_width=2
    )
    if bound > 0:
        plan.circle(
            "x",
            "y",
            radius="r",
            source=sources.target,
            fill_alpha=0.08,
            fill_color=BOUND_COLOR,
            line_color=BOUND_COLOR,
            line_width=2,
            legend_label=f"bound {bound:.3f} m",
        )
    plan.scatter(
        "x",
        "y",
        source=sources.target,
        marker="cross",
        size=14,
        line_width=2,
        color=BOUND_COLOR,
        legend_label="formation point",
    )
    plan.scatter("x", "y", source=sources.now, color="color", size=14, legend_label="vehicles")
    plan.text(
        "x", "y", text="name", source=sources.now, x_offset=8, y_offset=-6, text_font_size="9pt"
    )
    plan.add_layout(
        Arrow(
            end=VeeHead(size=10, fill_color=GUST_COLOR, line_color=GUST_COLOR),
            x_start="x0",
            y_start="y0",
            x_end="x1",
            y_end="y1",
            source=sources.gust,
            line_color=GUST_COLOR,
            line_width=3,
        )
    )
    plan.legend.location = "top_left"
    plan.legend.background_fill_alpha = 0.6
    return plan


def _time_plots(replay, data: dict, frames_source, bound: float, width: int, height: int):
    """``(force_plot, distance_plot, spans)``: the gust's ``|F(t)|`` [N] and
    ``||delta_E(t)||`` [m] with the bound at T (none at 0), ``width`` by ``height`` px each,
    and the spans that mark the current time on both."""
    force_plot = figure(
        title="Gust on the leader" if replay.forces.ndim == 2 else "Strongest gust on a vehicle",
        width=width,
        height=height,
        x_axis_label="t [s]",
        y_axis_label="|F(t)| [N]",
        tools="pan,wheel_zoom,reset",
        output_backend="canvas",
    )
    force_plot.line("t", "force", source=frames_source, color=GUST_COLOR, line_width=2)
    distance_plot = figure(
        title="Deviation of the observed follower",
        width=width,
        height=height,
        x_axis_label="t [s]",
        y_axis_label="||δE(t)|| [m]",
        tools="pan,wheel_zoom,reset",
        x_range=force_plot.x_range,
        output_backend="canvas",
    )
    distance_plot.line("t", "distance", source=frames_source, color=OBSERVED_COLOR, line_width=2)
    if bound > 0:
        distance_plot.scatter(
            [float(data["t"][-1])],
            [bound],
            marker="dash",
            size=24,
            line_width=3,
            color=BOUND_COLOR,
            legend_label=f"bound at T {bound:.3f} m",
        )
        distance_plot.legend.location = "top_left"
    spans = []
    for plot in (force_plot, distance_plot):
        span = Span(location=0.0, dimension="height", line_color="black", line_dash="dashed")
        plot.add_layout(span)
        spans.append(span)
    return force_plot, distance_plot, spans


def _controls(plan, sources: _Sources, spans, n: int, bound: float, width: int, tag: str):
    """``(slider, button)``: the time slider (tagged ``tag``) whose callback moves the glyphs
    of ``sources`` and the ``spans`` and writes the clock on ``plan``, and the Play / Pause
    button that advances it on a timer; ``n`` vehicles, ``bound`` [m], ``width`` [px] of the
    layout."""
    clock = Label(
        x=10,
        y=10,
        x_units="screen",
        y_units="screen",
        text="t = 0.00 s",
        background_fill_color="white",
        background_fill_alpha=0.7,
    )
    plan.add_layout(clock)
    slider = Slider(
        start=0,
        end=len(sources.frames.data["t"]) - 1,
        value=0,
        step=1,
        title="frame",
        width=width - 140,
        name="lf-replay-slider",
        show_value=True,
        tags=[tag],
    )
    button = Button(label="▶ Play", width=110, name="lf-replay-play", button_type="primary")
    update = CustomJS(
        args=dict(
            slider=slider,
            frames=sources.frames,
            now=sources.now,
            trails=sources.trails,
            target=sources.target,
            gust=sources.gust,
            spans=spans,
            clock=clock,
            vehicles=n,
            pushed=sources.pushed,
            radius=bound,
        ),
        code=_UPDATE,
    )
    slider.js_on_change("value", update)
    button.js_on_event(
        "button_click",
        CustomJS(args=dict(button=button, slider=slider, interval=FRAME_MS), code=_PLAY),
    )
    return slider, button


def _caption(replay) -> str:
    delays = ", ".join(f"{tau:.3f}" for tau in replay.delays)
    saturated = "; a rotor command reached its limit" if replay.saturated else ""
    return (
        f"Gust: {replay.gust_kind or 'given'}, unit energy, {_pushed(replay)}. Link delays "
        f"[{delays}] s. The guaranteed bound holds on ||δE(T)|| at the end of the horizon, "
        f"for the linearized loop{saturated}."
    )


def _pushed(replay) -> str:
    if replay.forces.ndim == 2:
        return "on the leader"
    return "shared by every vehicle (an arrow on each)"


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
