"""HoloViews plots of a study (presentation layer: imports HoloViews, not Panel).

* :func:`deviation_scatter` — the paper's Fig. 7: ``delta~_E(T)`` of every run, the circle of
  the guaranteed upper bound and the circle of the Monte-Carlo lower bound, equal aspect.
* :func:`deviation_histories` — the paper's Fig. 8: ``||delta~_E(t)||`` of the runs drawn as
  one NaN-separated line (at most ``HISTORY_LINES`` of them) over the band of all runs, the
  worst run in its own colour and the bound as a marker at t = T (where it holds).
* :func:`formation_plan` — the formation at trim: vehicles, links, the observed follower, in a
  frame sized to the formation.
* :func:`delay_bounds` — the guaranteed bound against the observed link's delay: the cells
  as steps, the fixed-delay bounds as points, the exact nominal gain as a line.
* :func:`bound_trend` — the stored bounds along the field moved last (the dashboard's).
* :func:`sensitivity_tornado` — the certified bounds a step either side of every field.
* :class:`LiveFigure` — one of those figures updated in place (a DynamicMap fed by a Pipe).

The scatter, the histories and the delay plot always have the same layers, some of them
empty, each with a fixed key; a hook writes the legend texts (with their numbers) and hides
the entries of empty layers. A live figure thus only sends new data to the browser, which
redraws the glyphs of the figure it has; a new figure object would make it build the whole
figure again (and, in HoloViews, a new label is a new layer, with a new renderer).
"""

from __future__ import annotations

import math

import holoviews as hv
import numpy as np

from .formation import ALL_FIELDS

hv.extension("bokeh", logo=False)

UPPER_COLOR = "#c0392b"
LOWER_COLOR = "#2471a3"
RUN_COLOR = "#7f8c8d"
WORST_COLOR = "#e67e22"
#: At most this many points per history are drawn (the time grid is subsampled).
HISTORY_POINTS = 101
#: At most this many histories are drawn as lines (evenly spread over the runs, the worst
#: always among them); the band of all runs is drawn beneath. A browser's canvas redraws a
#: line of 1000 runs x 101 points continuously: measured, an idle headless Chromium then
#: burns a core, and the page answers tens of seconds late.
HISTORY_LINES = 200
TIME, NORM = "t [s]", "||δE(t)|| [m]"
#: Bokeh options of a plot sized by its frame (``frame_width`` and ``frame_height``, as for an
#: equal aspect). HoloViews leaves such a figure's outer width and height unset (Bokeh sizes it
#: around the frame, the axes and an outside legend) but declares ``sizing_mode="fixed"``,
#: which requires both: Bokeh's W-1005 FIXED_SIZING_MODE warning. No sizing mode and the "min"
#: policies say what is meant: as little room as the frame and its decorations need, neither
#: stretched by a stretching row (the dashboard's) nor squeezed. (Giving ``width``/``height``
#: does not work: with an aspect HoloViews sets them as the frame's size *and* the outer size,
#: and Bokeh then shrinks the frame to make room for the axes and the legend: no equal aspect.)
#: Bokeh's 2D canvas, not HoloViews' default WebGL: the figures hold at most a few thousand
#: points, and a browser without a GPU (a VM, a remote desktop, headless Chromium) emulates
#: WebGL in software and copies each WebGL layer onto the canvas on every repaint (measured in
#: headless Chromium: 3 s of drawImage in the 8 s after one b step, 0.8 s per redraw).
CANVAS = {"plot.output_backend": "canvas"}
FRAME_SIZED = {
    **CANVAS,
    "plot.sizing_mode": None,
    "plot.width_policy": "min",
    "plot.height_policy": "min",
}


def _legend(texts: dict):
    """A hook that shows the legend entry of the layer with key ``k`` as ``texts[k]``, and
    hides it if that is None (the layer is empty). The key is kept in the entry's tags."""

    def relabel(plot, element):
        shown = False
        for legend in plot.state.legend:
            for item in legend.items:
                if not item.tags:
                    label = item.label
                    item.tags = [str(getattr(label, "value", label))]
                text = texts.get(item.tags[0], item.tags[0])
                item.visible = text is not None
                if text is not None:
                    item.label = {"value": text}
                    shown = True
            legend.visible = shown

    return relabel


def _framed(layers: list, **limits) -> hv.Overlay:
    """The overlay of ``layers``, each with the axis ``limits`` of this frame (a live figure
    takes its ranges from its layers' own options: on the overlay they would be the first
    frame's for good)."""
    return hv.Overlay([layer.opts(framewise=True, **limits) for layer in layers])


def _circle(radius: float, color: str, key: str):
    """The circle of ``radius`` [m] (an empty curve if it is not finite)."""
    t = np.linspace(0.0, 2.0 * math.pi, 241)
    if not math.isfinite(radius):
        t = t[:0]
    return hv.Curve((radius * np.cos(t), radius * np.sin(t)), "e_x [m]", "e_y [m]", label=key).opts(
        color=color, line_width=2
    )


def deviation_scatter(study=None, upper: float = math.nan, *, size: int = 380):
    """Scatter of the runs' terminal deviations with the bound circles (Fig. 7).

    Equal aspect, a square frame of ``size`` px; the legend sits outside, below the frame,
    where it hides neither a circle nor a run (and leaves the width to Fig. 8 beside it).
    """
    points = np.zeros((0, 2)) if study is None else np.asarray(study.deviation, dtype=np.float32)
    lower = study.lower_bound if study is not None and study.runs else math.nan
    layers = [
        hv.Scatter(points, "e_x [m]", "e_y [m]", label="runs").opts(
            color=RUN_COLOR, size=3, alpha=0.5
        ),
        _circle(upper, UPPER_COLOR, "upper bound"),
        _circle(lower, LOWER_COLOR, "lower bound"),
    ]
    texts = {
        "runs": "runs",
        "upper bound": f"upper bound {upper:.3f} m" if math.isfinite(upper) else None,
        "lower bound": f"lower bound {lower:.3f} m" if math.isfinite(lower) else None,
    }
    radii = [1e-3, float(np.abs(points).max(initial=0.0))]
    radii += [r for r in (upper, lower) if math.isfinite(r)]
    extent = 1.1 * max(radii)
    return _framed(layers, xlim=(-extent, extent), ylim=(-extent, extent)).opts(
        hooks=[_legend(texts)],
        title="Deviation from the formation point at T",
        data_aspect=1,
        frame_width=size,
        frame_height=size,
        backend_opts=FRAME_SIZED,
        legend_position="bottom",
        shared_axes=False,
        show_grid=True,
    )


def _drawn_rows(runs: int, worst: int) -> np.ndarray:
    """The rows drawn as lines: all of them, or ``HISTORY_LINES`` spread evenly plus ``worst``."""
    if runs <= HISTORY_LINES:
        return np.arange(runs)
    rows = np.linspace(0, runs - 1, HISTORY_LINES).round().astype(int)
    rows[np.argmin(np.abs(rows - worst))] = worst
    return np.sort(rows)


def _worst_row(study) -> int:
    """The row of ``study.history`` with the largest final deviation ``||delta_E(T)||``."""
    return int(np.argmax(np.linalg.norm(np.asarray(study.deviation), axis=1)))


def deviation_histories(
    study=None, upper: float = math.nan, *, horizon: float | None = None, height: int = 420
):
    """``||delta~_E(t)||`` of the runs, the worst run and the bound at T (Fig. 8).

    At most ``HISTORY_LINES`` runs are drawn as lines (one NaN-separated glyph), over the band
    between the smallest and the largest value of all runs at each time.

    The guaranteed bound holds for ``||delta_E(T)||`` at the end of the horizon only, so it is
    drawn as a marker at t = T ("guaranteed bound at T"), not as a line over all t. The run
    with the largest final deviation (the Monte-Carlo lower bound) has its own colour.

    Parameters
    ----------
    study : MonteCarloResult or None
    upper : float
        The guaranteed bound [m] (nan: none).
    horizon : float, optional
        T [s] where the bound is drawn; default the study's last time (no marker without
        either).
    height : int
        Plot height [px].
    """
    empty = np.zeros(0, dtype=np.float32)
    t, low, high, xs, ys, worst_line = (empty,) * 6
    texts = dict.fromkeys(("range", "runs", "worst run", "bound at T"))
    top = 0.0
    if study is not None and study.runs:
        times = np.asarray(study.times)
        step = max(1, math.ceil(times.size / HISTORY_POINTS))
        keep = np.unique(np.append(np.arange(0, times.size, step), times.size - 1))
        t = times[keep].astype(np.float32)
        every = np.asarray(study.history, dtype=np.float32)[:, keep]
        runs = every.shape[0]
        worst = _worst_row(study)
        low, high = every.min(axis=0), every.max(axis=0)
        drawn = _drawn_rows(runs, worst)
        xs = np.concatenate([np.tile(t, (drawn.size, 1)), np.full((drawn.size, 1), np.nan)], 1)
        ys = np.concatenate([every[drawn], np.full((drawn.size, 1), np.nan, np.float32)], 1)
        xs, ys = xs.ravel().astype(np.float32), ys.ravel()
        worst_line = every[worst]
        final = float(np.linalg.norm(np.asarray(study.deviation)[worst]))
        number = getattr(study, "worst_run", worst)
        texts["range"] = f"range of all {runs} runs"
        texts["runs"] = f"runs ({runs})" if drawn.size == runs else f"runs ({drawn.size} of {runs})"
        texts["worst run"] = f"worst run ({number}): {final:.3f} m at T"
        top = float(np.nanmax(study.history, initial=0.0))
        if horizon is None:
            horizon = float(times[-1])
    marked = math.isfinite(upper) and horizon is not None
    if marked:
        texts["bound at T"] = "guaranteed bound at T"
        top = max(top, upper)
    layers = [
        # the band every run stays in, so that no run drawn or not goes unseen
        hv.Area((t, low, high), TIME, [NORM, "upper"], label="range").opts(
            color=RUN_COLOR, alpha=0.15, line_alpha=0
        ),
        # the runs as one line broken at the NaNs: one glyph, and a legend entry
        hv.Curve((xs, ys), TIME, NORM, label="runs").opts(
            color=RUN_COLOR, alpha=0.25, line_width=1
        ),
        hv.Curve((t, worst_line), TIME, NORM, label="worst run").opts(
            color=WORST_COLOR, line_width=2.5
        ),
        hv.Scatter(
            ([horizon], [upper]) if marked else (empty, empty), TIME, NORM, label="bound at T"
        ).opts(color=UPPER_COLOR, marker="dash", size=40, line_width=6),
    ]
    limits = {"ylim": (0.0, 1.2 * top if top > 0 else 1.0)}
    if horizon is not None:
        limits["xlim"] = (0.0, 1.05 * horizon)  # room for the marker at T
    return _framed(layers, **limits).opts(
        hooks=[_legend(texts)],
        backend_opts=CANVAS,
        title="||δE(t)|| of every run; the bound holds at t = T",
        height=height,
        responsive=True,
        # One row at the top, in the band above the data (see ylim): it hides no run. (Outside
        # the frame it would take the width or the height of a fixed-size plot from it.)
        legend_position="top_left",
        legend_cols=3,
        shared_axes=False,
        show_grid=True,
    )


def formation_plan(scenario, *, size: int = 260, margin: float = 0.6):
    """The formation at trim in the plan frame: every vehicle, who follows whom, and the
    observed follower (whose deviation both bounds are about) highlighted.

    The frame fits the formation: equal aspect, the larger side ``size`` px, the data bounds
    with ``margin`` on every side (more above, for the names), the smaller side at least
    0.7 ``size`` (its range widened to match), room for the title.

    Parameters
    ----------
    scenario : lfexplorer.Scenario
    size : int
        The frame's larger side [px].
    margin : float
        Space around the vehicles [m].
    """
    positions = np.asarray(scenario.trim().vehicles)[:, :2]
    formation = scenario.formation
    observed = scenario.observed_follower
    links = [(*positions[formation.parent(k)], *positions[k]) for k in range(1, scenario.vehicles)]
    names = ["leader"] + [str(k) for k in range(1, scenario.vehicles)]
    colors = [LOWER_COLOR] + [
        UPPER_COLOR if k == observed else RUN_COLOR for k in range(1, scenario.vehicles)
    ]
    x, y = positions[:, 0], positions[:, 1]
    table = {"x [m]": x, "y [m]": y, "vehicle": names, "color": colors}
    label_room = 1.5 * margin  # the names sit above the points
    xlim = [float(x.min()) - margin, float(x.max()) + margin]
    ylim = [float(y.min()) - margin, float(y.max()) + margin + label_room]
    spans = [xlim[1] - xlim[0], ylim[1] - ylim[0]]
    scale = size / max(spans)  # px per m
    for lim, span in ((xlim, spans[0]), (ylim, spans[1])):
        grow = max(0.0, 0.7 * size / scale - span)  # keep the smaller side readable
        lim[0], lim[1] = lim[0] - grow / 2, lim[1] + grow / 2
    frame = [round(scale * (xlim[1] - xlim[0])), round(scale * (ylim[1] - ylim[0]))]
    return hv.Overlay(
        [
            hv.Segments(links, ["x [m]", "y [m]", "x1", "y1"]).opts(color=RUN_COLOR, line_width=2),
            hv.Points(table, ["x [m]", "y [m]"], ["vehicle", "color"]).opts(
                color="color", size=12, tools=["hover"]
            ),
            hv.Labels(table, ["x [m]", "y [m]"], "vehicle").opts(
                yoffset=0.75 * label_room, text_font_size="9pt", text_color="#333333"
            ),
        ]
    ).opts(
        title=f"{scenario.topology} of {scenario.vehicles} (red: observed)",
        data_aspect=1,
        xlim=tuple(xlim),
        ylim=tuple(ylim),
        frame_width=frame[0],
        frame_height=frame[1],
        backend_opts=FRAME_SIZED,
        shared_axes=False,
        show_grid=True,
    )


def delay_bounds(cover=None, *, height: int = 300):
    """The bound against the delay of the observed link (a time-shift analysis's cover).

    Parameters
    ----------
    cover : lfexplorer.formation.DelayCover or None
        None draws an empty frame (no delay cells: the cover IQC, or no delay).
    height : int
        Plot height [px].
    """
    kdim, vdim = "delay τ [s]", "bound on ||δE(T)|| [m]"
    cells = cover is not None and bool(cover.cells)
    steps = (
        [(c.low, c.bound, c.high, c.bound) for c in cover.cells if math.isfinite(c.bound)]
        if cells
        else []
    )
    points = [p for p in cover.points if math.isfinite(p.bound)] if cells else []
    delays, bounds = [p.delay for p in points], [p.bound for p in points]
    grid, nominal = cover.nominal_curve if cells and len(cover.nominal_curve) == 2 else ([], [])
    texts = {
        "cells": "bound over each cell" if steps else None,
        "fixed delays": "bound at a fixed delay" if points else None,
        "nominal": "nominal loop (exact)" if len(grid) else None,
    }
    layers = [
        hv.Segments(steps or np.zeros((0, 4)), [kdim, vdim, "τ1", "b1"], label="cells").opts(
            color=UPPER_COLOR, line_width=3
        ),
        hv.Scatter((delays, bounds), kdim, vdim, label="fixed delays").opts(
            color=UPPER_COLOR, size=7, marker="circle"
        ),
        hv.Curve((grid, nominal), kdim, vdim, label="nominal").opts(
            color=LOWER_COLOR, line_width=2, line_dash="dashed"
        ),
    ]
    if cells:
        worst = cover.worst_cell
        title = (
            f"Bound against the link delay: worst cell [{worst.low:.3g}, {worst.high:.3g}] s, "
            f"{worst.bound:.4f} m"
        )
        low = min([*bounds, *nominal])
        limits = {"xlim": (0.0, max(c.high for c in cover.cells))}
        limits["ylim"] = (0.97 * low, 1.02 * cover.bound)
    else:
        title = "No delay cells (delay cover IQC, or no delay)"
        limits = {"xlim": (0.0, 1.0), "ylim": (0.0, 1.0)}
    return _framed(layers, **limits).opts(
        hooks=[_legend(texts)],
        backend_opts=CANVAS,
        title=title,
        height=height,
        responsive=True,
        legend_position="bottom_right",
        shared_axes=False,
        show_grid=True,
    )


def bound_trend(trend=None, *, height: int = 260):
    """The stored bounds along one scenario field, the current value marked.

    Parameters
    ----------
    trend : tuple or None
        ``(field name, values, bounds [m], current value)``, e.g. the dashboard state's
        ``trend``; None draws an empty frame along b.
    height : int
        Minimum plot height [px].
    """
    name, values, bounds, current = trend if trend is not None else ("bound", (), (), math.nan)
    field = ALL_FIELDS[name]
    finite = [(v, g) for v, g in zip(values, bounds, strict=True) if math.isfinite(g)]
    here = [(v, g) for v, g in finite if abs(v - current) < 1e-9]
    kdim, vdim = hv.Dimension("value", label=field.label), "guaranteed bound [m]"
    rows = finite or np.zeros((0, 2))
    layers = [
        hv.Curve(rows, kdim, vdim, label="stored bounds").opts(color=UPPER_COLOR),
        hv.Scatter(rows, kdim, vdim, label="stored points").opts(color=UPPER_COLOR, size=5),
        hv.Scatter(here or np.zeros((0, 2)), kdim, vdim, label="current values").opts(
            color="black", size=10, marker="diamond"
        ),
    ]
    texts = {
        "stored bounds": "stored bounds" if finite else None,
        "stored points": None,
        "current values": "current values" if here else None,
    }
    return _framed(layers).opts(
        hooks=[_legend(texts)],
        backend_opts=CANVAS,
        title=f"bound vs {field.text} (stored results; neighbours fill in while idle)",
        responsive=True,
        min_height=height,
        legend_position="top_left",
        show_grid=True,
    )


def sensitivity_tornado(result, *, height: int | None = None, top: int | None = None):
    """The certified sensitivities as a tornado: each field's change of the bound [%] a step
    below (blue) and a step above (red) its value, the fields that lose the bound and then the
    largest elasticities on top.

    Parameters
    ----------
    result : SensitivityResult or None
        From :func:`lfexplorer.sensitivity` (None: an empty frame).
    height : int, optional
        Plot height [px] (default: 28 px per field, at least 200).
    top : int, optional
        Only the first ``top`` fields of :meth:`SensitivityResult.ranked`.

    A side without a certified bound is drawn as a grey bar to the edge, labelled "no bound".
    """
    entries = [] if result is None else result.ranked()[:top] if top else result.ranked()
    gamma = math.nan if result is None else result.base.gamma
    sides = []  # (row, offset, change [%] or nan for no bound, side)
    for row, entry in enumerate(reversed(entries)):  # the first entry on top
        for offset, side, value, bound in (
            (0.18, "a step below", entry.below, entry.bound_below),
            (-0.18, "a step above", entry.above, entry.bound_above),
        ):
            if value is not None and not math.isnan(bound):
                change = math.nan if math.isinf(bound) else 100.0 * (bound / gamma - 1.0)
                sides.append((row, offset, change, side))
    finite = [abs(change) for *_, change, _ in sides if math.isfinite(change)]
    edge = 1.2 * max(finite, default=1.0) or 1.0
    colors = {"a step below": LOWER_COLOR, "a step above": UPPER_COLOR, "no bound": RUN_COLOR}
    boxes = [
        (
            0.0,
            row + offset - 0.16,
            edge if math.isnan(c) else c,
            row + offset + 0.16,
            "no bound" if math.isnan(c) else side,
        )
        for row, offset, c, side in sides
    ]
    kdims = [hv.Dimension("x0", label="change of the certified bound [%]"), "y0", "x1", "y1"]
    bars = hv.Rectangles(boxes or np.zeros((0, 5)), kdims, ["side"]).opts(
        color=hv.dim("side").categorize(colors), line_color=None
    )
    lost = [(0.5 * edge, row + offset, "no bound") for row, offset, c, _ in sides if math.isnan(c)]
    labels = hv.Labels(lost or np.zeros((0, 3)), ["x0", "y0"], ["text"]).opts(
        text_font_size="9pt", text_color="black"
    )
    zero = hv.VLine(0.0).opts(color="black", line_width=1)
    height = height or max(200, 28 * len(entries) + 80)
    ticks = [(row, entry.name) for row, entry in enumerate(reversed(entries))] or [(0, "")]
    return (bars * labels * zero).opts(
        backend_opts=CANVAS,
        title="Which field moves the guarantee: each bound certified, a "
        f"{100 * (result.step if result is not None else 0.05):g} % step (blue below, red above)",
        responsive=True,
        min_height=height,
        height=height,
        yticks=ticks,
        ylabel="",
        ylim=(-0.6, max(len(entries), 1) - 0.4),
        show_grid=True,
    )


class LiveFigure:
    """A figure drawn by ``function(*args)`` and updated in place by :meth:`show`.

    A HoloViews DynamicMap fed by a Pipe: each :meth:`show` sends new arguments, and since
    the figures above keep their layers, the browser only receives new data.

    Parameters
    ----------
    function : callable
        :func:`deviation_scatter`, :func:`deviation_histories`, :func:`delay_bounds` or
        :func:`bound_trend`.
    *args
        Its first arguments.
    streams : sequence of Stream
        Streams of the figure's events (a click: ``hv.streams.Tap``); their values do not
        change the figure.
    """

    def __init__(self, function, *args, streams=()):
        self._pipe = hv.streams.Pipe(data=args)
        # Other streams (e.g. a Tap) are the DynamicMap's own: HoloViews attaches a stream
        # whose source is a DynamicMap of an overlay to no plot.
        self.figure = hv.DynamicMap(
            lambda data, **_: function(*data), streams=[self._pipe, *streams]
        )

    def show(self, *args):
        """Draw the figure of ``function(*args)``."""
        self._pipe.send(args)


def design_progress(history, *, height: int = 220):
    """The certified drift of a design after each poll (:func:`lfexplorer.design`).

    Parameters
    ----------
    history : sequence of (int, float)
        ``(poll, certified drift [m])``, poll 0 the start (e.g. the dashboard state's
        ``design_history``, or ``enumerate(result.history())``); empty draws an empty frame.
    height : int
        Minimum plot height [px].
    """
    rows = [(int(i), float(g)) for i, g in history if math.isfinite(g)] or np.zeros((0, 2))
    kdim, vdim = hv.Dimension("poll", label="poll"), "certified drift [m]"
    layers = [
        hv.Curve(rows, kdim, vdim, label="design").opts(color=UPPER_COLOR),
        hv.Scatter(rows, kdim, vdim, label="polls").opts(color=UPPER_COLOR, size=6),
    ]
    return _framed(layers).opts(
        hooks=[_legend({"design": "certified drift of the design", "polls": None})],
        backend_opts=CANVAS,
        title="design: certified drift after each poll",
        responsive=True,
        min_height=height,
        legend_position="top_right",
        show_grid=True,
    )
