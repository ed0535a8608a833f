"""The HoloViews figures rendered to Bokeh models: legend entries, the bound marker at t = T
only, the worst run highlighted, frames sized to their content, and no Bokeh warnings.

The studies are small stand-ins with the attributes the plots read (no simulation), so these
tests take a second or two.
"""

from __future__ import annotations

import logging
import math
import types
import warnings

import holoviews as hv
import numpy as np
import pytest
from bokeh.core.validation import check_integrity
from bokeh.embed import file_html
from bokeh.models import Legend, Span
from bokeh.resources import INLINE

import lfexplorer as lf
from lfexplorer import plots

UPPER = 0.45
HORIZON = 20.0


def fake_study(runs: int = 30, *, worst: int = 7, seed: int = 0):
    """A study with ``runs`` histories on [0, HORIZON] whose run ``worst`` ends farthest."""
    rng = np.random.default_rng(seed)
    times = np.linspace(0.0, HORIZON, 401)
    deviation = rng.uniform(-0.1, 0.1, size=(runs, 2))
    deviation[worst] = (0.2, -0.15)  # norm 0.25, the largest
    final = np.linalg.norm(deviation, axis=1)
    shape = np.sin(np.pi * times / HORIZON / 2.0) ** 2  # 0 at t = 0, 1 at t = T
    history = final[:, None] * shape[None, :] + 0.01 * rng.random((runs, times.size))
    history[:, -1] = final
    return types.SimpleNamespace(
        runs=runs,
        times=times,
        history=history,
        deviation=deviation,
        lower_bound=float(final.max()),
        worst_run=100 + worst,  # a run index, not the row
        disturbance="random",
    )


class BokehLog(logging.Handler):
    """Collects what Bokeh and param (HoloViews) log while a test runs."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.records = []

    def emit(self, record):
        self.records.append(record)

    @property
    def messages(self) -> list[str]:
        return [record.getMessage() for record in self.records]


@pytest.fixture
def bokeh_log():
    handler = BokehLog()
    loggers = [logging.getLogger(name) for name in ("bokeh", "param")]
    for logger in loggers:
        logger.addHandler(handler)
    yield handler
    for logger in loggers:
        logger.removeHandler(handler)


def render(element, bokeh_log):
    """The Bokeh figure of ``element``, validated as Bokeh validates a document it saves."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a BokehUserWarning (or any other) fails the test
        figure = hv.render(element, backend="bokeh")
        issues = check_integrity([figure])
        file_html(figure, INLINE)  # saving runs Bokeh's validation and logs its warnings
    assert not issues.warning and not issues.error, issues
    assert bokeh_log.messages == []
    return figure


def legend_items(figure) -> dict:
    """Legend label -> its renderers, over every visible entry of the figure's legends."""
    items = {}
    for legend in figure.select(type=Legend):
        for item in legend.items:
            if item.visible and legend.visible:
                items[item.label.value] = item.renderers
    return items


def outside_legends(figure) -> list:
    return [
        m
        for side in (figure.left, figure.right, figure.above, figure.below)
        for m in side
        if isinstance(m, Legend)
    ]


# Fig. 8 -------------------------------------------------------------------------------------
def test_histories_draw_the_bound_at_t_equal_T_only(bokeh_log):
    study = fake_study()
    figure = render(plots.deviation_histories(study, UPPER), bokeh_log)
    items = legend_items(figure)
    assert "guaranteed bound at T" in items
    (marker,) = items["guaranteed bound at T"]
    data = marker.data_source.data
    assert list(data["t [s]"]) == [HORIZON]  # one point, at T
    assert list(data["||δE(t)|| [m]"]) == [UPPER]
    assert not figure.select(type=Span)  # no line across all t (hv.HLine is a Span)
    assert figure.x_range.end > HORIZON  # the marker is inside the frame
    assert figure.y_range.end > UPPER


def test_histories_highlight_the_worst_run(bokeh_log):
    study = fake_study(worst=7)
    figure = render(plots.deviation_histories(study, UPPER), bokeh_log)
    items = legend_items(figure)
    (label,) = [k for k in items if k.startswith("worst run")]
    assert label == "worst run (107): 0.250 m at T"
    (worst,) = items[label]
    ys = np.asarray(worst.data_source.data["||δE(t)|| [m]"])
    assert ys[-1] == pytest.approx(0.25, rel=1e-6)
    np.testing.assert_allclose(
        ys, study.history[7, :: math.ceil(401 / plots.HISTORY_POINTS)], rtol=1e-6
    )
    assert worst.glyph.line_color == plots.WORST_COLOR != plots.RUN_COLOR
    (runs,) = items["runs (30)"]
    assert runs.glyph.line_color == plots.RUN_COLOR
    xs = np.asarray(runs.data_source.data["t [s]"])
    assert np.isnan(xs).sum() == 30  # one line for all runs, broken between them


def test_histories_of_many_runs_draw_some_lines_over_the_band_of_all(bokeh_log):
    study = fake_study(runs=1000, worst=555)
    figure = render(plots.deviation_histories(study, UPPER), bokeh_log)
    items = legend_items(figure)
    (runs,) = items[f"runs ({plots.HISTORY_LINES} of 1000)"]
    assert np.isnan(np.asarray(runs.data_source.data["t [s]"])).sum() == plots.HISTORY_LINES
    (band,) = items["range of all 1000 runs"]
    kept = study.history[:, :: math.ceil(401 / plots.HISTORY_POINTS)]
    data = band.data_source.data
    # A Bokeh area is a polygon: the upper edge forward, the lower edge back.
    edge = np.asarray(data["||δE(t)|| [m]"] if "||δE(t)|| [m]" in data else data["y"])
    assert edge.max() == pytest.approx(kept.max(), rel=1e-6)
    assert edge.min() == pytest.approx(kept.min(), rel=1e-6)
    (label,) = [k for k in items if k.startswith("worst run")]
    assert label == "worst run (655): 0.250 m at T"


def test_histories_take_the_horizon_without_a_study(bokeh_log):
    figure = render(plots.deviation_histories(None, UPPER, horizon=12.0), bokeh_log)
    (marker,) = legend_items(figure)["guaranteed bound at T"]
    assert list(marker.data_source.data["t [s]"]) == [12.0]
    figure = render(plots.deviation_histories(None, math.nan), bokeh_log)  # nothing to mark
    assert "guaranteed bound at T" not in legend_items(figure)


# Fig. 7 -------------------------------------------------------------------------------------
def test_scatter_legend_is_outside_the_circles(bokeh_log):
    study = fake_study()
    figure = render(plots.deviation_scatter(study, UPPER), bokeh_log)
    assert set(legend_items(figure)) == {"runs", "upper bound 0.450 m", "lower bound 0.250 m"}
    (legend,) = outside_legends(figure)  # beside the frame, not on it
    assert legend in figure.below
    assert not [m for m in figure.center if isinstance(m, Legend)]
    assert figure.frame_width == figure.frame_height  # round circles
    # sized by its frame: a stretching row neither stretches nor squeezes it
    assert (figure.width_policy, figure.height_policy) == ("min", "min")
    assert figure.x_range.end - figure.x_range.start == pytest.approx(
        figure.y_range.end - figure.y_range.start
    )


def test_scatter_without_a_study(bokeh_log):
    figure = render(plots.deviation_scatter(None, math.nan), bokeh_log)
    assert set(legend_items(figure)) <= {"runs"}


# Formation plan -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "scenario",
    [lf.paper_scenario(), lf.Scenario(vehicles=6), lf.Scenario(vehicles=5, topology="star")],
    ids=["pair", "chain of 6", "star of 5"],
)
def test_formation_plan_fits_its_content(bokeh_log, scenario):
    size = 260
    figure = render(plots.formation_plan(scenario, size=size), bokeh_log)
    x, y = np.asarray(scenario.trim().vehicles)[:, :2].T
    xr, yr = figure.x_range, figure.y_range
    # every vehicle inside, with a margin, and not lost in an empty frame
    assert xr.start < x.min() - 0.3 and x.max() + 0.3 < xr.end
    assert yr.start < y.min() - 0.3 and y.max() + 0.3 < yr.end
    spans = (xr.end - xr.start, yr.end - yr.start)
    data = (np.ptp(x), np.ptp(y))
    assert max(d / s for d, s in zip(data, spans, strict=True)) > 0.5
    # equal aspect: the same metres per pixel both ways; the larger side is `size`
    assert spans[0] / figure.frame_width == pytest.approx(spans[1] / figure.frame_height, rel=0.02)
    assert max(figure.frame_width, figure.frame_height) == size
    assert min(figure.frame_width, figure.frame_height) >= 0.7 * size - 1


# Delay bounds -------------------------------------------------------------------------------
def test_delay_bounds_without_cells_renders_cleanly(bokeh_log):
    render(plots.delay_bounds(None), bokeh_log)


# Live figures -------------------------------------------------------------------------------
def _cover():
    """A delay cover stand-in with two cells, their fixed delays and the nominal curve."""
    cell = types.SimpleNamespace
    cells = [cell(low=0.0, high=0.25, bound=0.44), cell(low=0.25, high=0.5, bound=0.45)]
    points = [cell(delay=d, bound=b) for d, b in ((0.0, 0.43), (0.25, 0.44), (0.5, 0.449))]
    grid = np.linspace(0.0, 0.5, 11)
    return types.SimpleNamespace(
        cells=cells,
        points=points,
        worst_cell=cells[1],
        bound=0.45,
        nominal_curve=(grid, 0.42 + 0.05 * grid),
    )


@pytest.mark.parametrize(
    ("function", "frames"),
    [
        (plots.deviation_scatter, [(None, math.nan), (fake_study(), UPPER), (None, 0.5)]),
        (
            plots.deviation_histories,
            [(None, math.nan), (fake_study(runs=300, worst=9), UPPER), (fake_study(), 0.5)],
        ),
        (plots.delay_bounds, [(None,), (_cover(),), (None,)]),
    ],
    ids=["scatter", "histories", "delays"],
)
def test_a_live_figure_updates_in_place(function, frames, bokeh_log):
    live = plots.LiveFigure(function, *frames[0])
    plot = hv.renderer("bokeh").get_plot(live.figure)
    figure = plot.state
    models = {model.id for model in figure.references()}
    for args in frames[1:]:
        live.show(*args)
        assert plot.state is figure
        # new data and legend texts, no new glyphs: the browser keeps the figure it drew
        assert {model.id for model in figure.references()} == models
        static = render(function(*args), bokeh_log)
        assert legend_items(figure).keys() == legend_items(static).keys()
        assert figure.title.text == static.title.text
    if function is plots.deviation_scatter:
        (circle,) = legend_items(figure)["upper bound 0.500 m"]
        assert max(circle.data_source.data["e_x [m]"]) == pytest.approx(0.5)
        assert figure.x_range.end == pytest.approx(0.55, rel=1e-6)  # the new frame's extent
    if function is plots.deviation_histories:
        assert figure.y_range.end == pytest.approx(1.2 * 0.5, rel=1e-6)  # the last bound's room


def test_the_trend_follows_the_field_moved_in_place(bokeh_log):
    live = plots.LiveFigure(plots.bound_trend, None)
    plot = hv.renderer("bokeh").get_plot(live.figure)
    figure = plot.state
    models = {model.id for model in figure.references()}
    live.show(("k_v", (0.45, 0.5, 0.55), (0.452, 0.451, float("nan")), 0.5))
    assert {model.id for model in figure.references()} == models
    assert figure.xaxis[0].axis_label == lf.formation.fields.FIELDS["k_v"].label
    assert set(legend_items(figure)) == {"stored bounds", "current values"}
    (current,) = legend_items(figure)["current values"]
    assert list(current.data_source.data["value"]) == [0.5]
    render(plots.bound_trend(None), bokeh_log)  # an empty frame is valid too


def test_every_figure_draws_on_the_2d_canvas(bokeh_log):
    # HoloViews' default is WebGL, which a browser without a GPU emulates in software.
    figures = {
        "scatter": plots.deviation_scatter(fake_study(), 0.5),
        "histories": plots.deviation_histories(fake_study(), 0.5, horizon=20.0),
        "plan": plots.formation_plan(lf.paper_scenario()),
        "delays": plots.delay_bounds(),
        "trend": plots.bound_trend(),
    }
    backends = {name: render(figure, bokeh_log).output_backend for name, figure in figures.items()}
    assert backends == dict.fromkeys(figures, "canvas")


def _sensitivities(*entries):
    """A SensitivityResult of hand-made entries around a bound of 0.45 m."""
    fields = tuple(
        lf.FieldSensitivity(name, name, value, 0.95 * value, 1.05 * value, low, high, 0, e, s, "")
        for name, value, low, high, e, s in entries
    )
    base = types.SimpleNamespace(gamma=0.45)
    return lf.SensitivityResult(None, base, fields, 0.05, 1.0, "complete", "")


def test_the_tornado_ranks_the_fields_and_marks_a_lost_bound(bokeh_log):
    result = _sensitivities(
        ("k_v", 0.5, 0.4506, 0.4512, 0.013, "bounded"),
        ("controller.velocity", 0.25, 0.4703, 0.4333, -0.82, "bounded"),
        ("bound", 0.2, 0.44, math.inf, math.nan, "loses the bound above"),
    )
    figure = render(plots.sensitivity_tornado(result), bokeh_log)
    # Top down: the lost bound, the largest elasticity, then the smallest.
    ticks = figure.yaxis[0].major_label_overrides
    assert [ticks[k] for k in (2, 1, 0)] == ["bound", "controller.velocity", "k_v"]
    quads = next(r for r in figure.renderers if "left" in getattr(r, "data_source", {}).data)
    data = quads.data_source.data
    bars = {
        round(0.5 * (bottom + top), 2): (left if left < 0 else right, color)
        for left, right, bottom, top, color in zip(
            data["left"], data["right"], data["bottom"], data["top"], data["color"], strict=True
        )
    }
    assert bars[0.82] == (pytest.approx(100 * (0.4333 / 0.45 - 1)), plots.UPPER_COLOR)
    assert bars[1.18] == (pytest.approx(100 * (0.4703 / 0.45 - 1)), plots.LOWER_COLOR)
    assert bars[1.82] == (pytest.approx(1.2 * 100 * (0.4703 / 0.45 - 1)), plots.RUN_COLOR)
    labels = next(r for r in figure.renderers if "text" in getattr(r, "data_source", {}).data)
    assert list(labels.data_source.data["text"]) == ["no bound"]
    assert list(labels.data_source.data["y0"]) == [pytest.approx(1.82)]


def test_the_design_progress_draws_the_certified_drifts_of_the_polls():
    figure = plots.design_progress([(0, 0.4509), (1, 0.3782), (2, math.inf)])
    curve, points = figure.values()
    assert list(curve.dimension_values(0)) == [0, 1]  # a poll without a bound is left out
    assert list(points.dimension_values(1)) == [0.4509, 0.3782]
    hv.render(figure)  # draws, empty or not
    hv.render(plots.design_progress(()))
