"""HoloViews plots of a study (presentation layer: imports HoloViews, not Panel).

* :func:`deviation_scatter` — the paper's Fig. 7: ``delta~_E(T)`` of every run, the circle of
  the guaranteed upper bound and the circle of the Monte-Carlo lower bound, equal aspect.
* :func:`deviation_histories` — the paper's Fig. 8: ``||delta~_E(t)||`` of every run drawn as
  one NaN-separated path (one glyph for thousands of runs), with the bound as a line.
* :func:`formation_plan` — the formation at trim: vehicles, links, the observed follower.
* :func:`delay_bounds` — the guaranteed bound against the observed link's delay: the cells
  as steps, the fixed-delay bounds as points, the exact nominal gain as a line.
"""

from __future__ import annotations

import math

import holoviews as hv
import numpy as np

hv.extension("bokeh", logo=False)

UPPER_COLOR = "#c0392b"
LOWER_COLOR = "#2471a3"
RUN_COLOR = "#7f8c8d"
#: At most this many points per history are drawn (the time grid is subsampled).
HISTORY_POINTS = 101
TIME, NORM = "t [s]", "||δE(t)|| [m]"


def _circle(radius: float, color: str, label: str):
    t = np.linspace(0.0, 2.0 * math.pi, 241)
    return hv.Curve(
        (radius * np.cos(t), radius * np.sin(t)), "e_x [m]", "e_y [m]", label=label
    ).opts(color=color, line_width=2)


def deviation_scatter(study=None, upper: float = math.nan, *, size: int = 380):
    """Scatter of the runs' terminal deviations with the bound circles (Fig. 7)."""
    points = np.zeros((0, 2)) if study is None else np.asarray(study.deviation, dtype=np.float32)
    layers = [
        hv.Scatter(points, "e_x [m]", "e_y [m]", label="runs").opts(
            color=RUN_COLOR, size=3, alpha=0.5
        )
    ]
    if math.isfinite(upper):
        layers.append(_circle(upper, UPPER_COLOR, f"upper bound {upper:.3f} m"))
    if study is not None and study.runs and math.isfinite(study.lower_bound):
        layers.append(
            _circle(study.lower_bound, LOWER_COLOR, f"lower bound {study.lower_bound:.3f} m")
        )
    radii = [1e-3, float(np.abs(points).max(initial=0.0))]
    radii += [r for r in (upper, getattr(study, "lower_bound", math.nan)) if math.isfinite(r)]
    extent = 1.1 * max(radii)
    return hv.Overlay(layers).opts(
        title="Deviation from the formation point at T",
        data_aspect=1,
        xlim=(-extent, extent),
        ylim=(-extent, extent),
        frame_width=size,
        frame_height=size,
        legend_position="top_left",
        shared_axes=False,
        show_grid=True,
    )


def deviation_histories(study=None, upper: float = math.nan, *, height: int = 420):
    """``||delta~_E(t)||`` of all runs as one path, with the upper bound line (Fig. 8)."""
    if study is None or not study.runs:
        path = hv.Path([], [TIME, NORM])
    else:
        times = np.asarray(study.times)
        step = max(1, math.ceil(times.size / HISTORY_POINTS))
        keep = np.unique(np.append(np.arange(0, times.size, step), times.size - 1))
        t = times[keep].astype(np.float32)
        histories = np.asarray(study.history, dtype=np.float32)[:, keep]
        runs = histories.shape[0]
        xs = np.concatenate([np.tile(t, (runs, 1)), np.full((runs, 1), np.nan, np.float32)], 1)
        ys = np.concatenate([histories, np.full((runs, 1), np.nan, np.float32)], axis=1)
        path = hv.Path(
            {"t [s]": xs.ravel(), "||δE(t)|| [m]": ys.ravel()}, ["t [s]", "||δE(t)|| [m]"]
        )
    layers = [path.opts(color=RUN_COLOR, alpha=0.25, line_width=1)]
    top = float(np.nanmax(study.history, initial=0.0)) if study is not None and study.runs else 0.0
    if math.isfinite(upper):
        layers.append(hv.HLine(upper, label="upper bound").opts(color=UPPER_COLOR, line_width=2))
        top = max(top, upper)
    return hv.Overlay(layers).opts(
        ylim=(0.0, 1.08 * top if top > 0 else 1.0),
        title="||δE(t)|| of every run; the bound holds at t = T",
        height=height,
        responsive=True,
        shared_axes=False,
        show_grid=True,
    )


def formation_plan(scenario, *, size: int = 260):
    """The formation at trim in the plan frame: every vehicle, who follows whom, and the
    observed follower (whose deviation both bounds are about) highlighted.

    Parameters
    ----------
    scenario : lfexplorer.Scenario
    size : int
        Frame width and height [px].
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
    pad = 0.2 * max(1.0, float(np.ptp(x)), float(np.ptp(y)))
    return hv.Overlay(
        [
            hv.Segments(links, ["x [m]", "y [m]", "x1", "y1"]).opts(color=RUN_COLOR, line_width=2),
            hv.Points(table, ["x [m]", "y [m]"], ["vehicle", "color"]).opts(
                color="color", size=12, tools=["hover"]
            ),
            hv.Labels(table, ["x [m]", "y [m]"], "vehicle").opts(
                yoffset=0.6 * pad, text_font_size="9pt"
            ),
        ]
    ).opts(
        title=f"{scenario.topology} of {scenario.vehicles} (red: observed)",
        data_aspect=1,
        xlim=(float(x.min()) - pad, float(x.max()) + pad),
        ylim=(float(y.min()) - pad, float(y.max()) + 2 * pad),
        frame_width=size,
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
    if cover is None or not cover.cells:
        return hv.Curve([], kdim, vdim).opts(
            title="No delay cells (delay cover IQC, or no delay)",
            height=height,
            responsive=True,
            shared_axes=False,
        )
    steps = [(c.low, c.bound, c.high, c.bound) for c in cover.cells if math.isfinite(c.bound)]
    worst = cover.worst_cell
    delays = [p.delay for p in cover.points if math.isfinite(p.bound)]
    bounds = [p.bound for p in cover.points if math.isfinite(p.bound)]
    layers = [
        hv.Segments(steps, [kdim, vdim, "τ1", "b1"], label="bound over each cell").opts(
            color=UPPER_COLOR, line_width=3
        ),
        hv.Scatter((delays, bounds), kdim, vdim, label="bound at a fixed delay").opts(
            color=UPPER_COLOR, size=7, marker="circle"
        ),
    ]
    if len(cover.nominal_curve) == 2:
        grid, nominal = cover.nominal_curve
        layers.append(
            hv.Curve((grid, nominal), kdim, vdim, label="nominal loop (exact)").opts(
                color=LOWER_COLOR, line_width=2, line_dash="dashed"
            )
        )
    low = min([*bounds, *(cover.nominal_curve[1] if cover.nominal_curve else [])])
    return hv.Overlay(layers).opts(
        title=(
            f"Bound against the link delay: worst cell [{worst.low:.3g}, {worst.high:.3g}] s, "
            f"{worst.bound:.4f} m"
        ),
        ylim=(0.97 * low, 1.02 * cover.bound),
        height=height,
        responsive=True,
        legend_position="bottom_right",
        shared_axes=False,
        show_grid=True,
    )
