"""The QPainter plot widgets: ticks, colour maps, empty and NaN input, tooltips, heat-map clicks."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import QEvent, QPoint, QPointF, Qt
from PySide6.QtGui import QColor, QHelpEvent, QImage
from PySide6.QtWidgets import QApplication, QToolTip

from widgets.plots import (
    COLORMAPS,
    BarChart,
    HeatMap,
    Histogram,
    colormap_rgb,
    format_tick,
    nice_ticks,
)


def distinct_colours(widget) -> int:
    """How many different colours a grab of ``widget`` holds."""
    image = widget.grab().toImage().convertToFormat(QImage.Format.Format_RGB32)
    pixels = np.frombuffer(image.constBits(), dtype=np.uint32, count=image.width() * image.height())
    return len(np.unique(pixels))


def tooltip_at(widget, pos: QPointF) -> str:
    """The tooltip text ``widget`` shows when the mouse rests at ``pos``."""
    QToolTip.hideText()
    point = pos.toPoint()
    QApplication.sendEvent(
        widget, QHelpEvent(QEvent.Type.ToolTip, point, widget.mapToGlobal(point))
    )
    return QToolTip.text() if QToolTip.isVisible() else ""


def shown(qtbot, widget, size=(420, 260)):
    qtbot.addWidget(widget)
    widget.resize(*size)
    widget.show()
    qtbot.waitExposed(widget)
    widget.repaint()
    return widget


# ----------------------------------------------------------------------------------------------
# Ticks, formats, colour maps


@pytest.mark.parametrize(
    ("low", "high"), [(0, 1), (0, 97), (-3.2, 41.7), (0.0012, 0.0049), (5, 5), (10, 0)]
)
def test_nice_ticks_cover_the_range_in_round_steps(low, high):
    ticks = nice_ticks(low, high, 6)
    assert ticks[0] <= min(low, high) and ticks[-1] >= max(low, high)
    assert 2 <= len(ticks) <= 8
    steps = np.diff(ticks)
    assert np.allclose(steps, steps[0])
    mantissa = steps[0] / 10 ** math.floor(math.log10(steps[0]))
    assert any(math.isclose(mantissa, m) for m in (1, 2, 5))


def test_format_tick_uses_the_step_for_decimals():
    assert format_tick(0.2, 0.2) == "0.2"
    assert format_tick(0.05, 0.05) == "0.05"
    assert format_tick(40.0, 10.0) == "40"
    assert format_tick(20_000.0, 5000.0) == "20k"
    assert format_tick(-1e-17, 0.1) == "0.0"


def test_colormap_maps_the_ends_to_the_anchors_and_nan_to_grey():
    rgb = colormap_rgb([0.0, 10.0, -5.0, 20.0, np.nan], 0.0, 10.0, "viridis")
    first, last = (QColor(COLORMAPS["viridis"][i]).getRgb()[:3] for i in (0, -1))
    assert tuple(rgb[0]) == first and tuple(rgb[2]) == first  # clipped below
    assert tuple(rgb[1]) == last and tuple(rgb[3]) == last  # clipped above
    assert rgb[4][0] == rgb[4][1] == rgb[4][2]
    assert rgb.dtype == np.uint8 and rgb.shape == (5, 3)


# ----------------------------------------------------------------------------------------------
# Bar chart


def test_bar_chart_draws_a_message_when_empty(qtbot):
    chart = shown(qtbot, BarChart("Empty"))
    assert not chart.has_data()
    with_message = distinct_colours(chart)
    chart.set_empty_message("")
    assert distinct_colours(chart) < with_message  # the message's pixels are gone


def test_bar_chart_shows_nan_as_na_and_leaves_none_out(qtbot):
    chart = BarChart("Scores", value_range=(0, 1), value_format="{:.2f}")
    chart.set_data(["a", "b"], {"first": [0.5, math.nan], "second": [None, 0.25]})
    shown(qtbot, chart)
    assert chart.has_data()
    assert chart.series["first"][0] == 0.5 and math.isnan(chart.series["first"][1])
    tips = {tooltip_at(chart, QPointF(x, chart.height() / 2)) for x in np.arange(20, 420, 3)}
    assert "first — a: 0.50" in tips
    assert "first — b: n/a" in tips
    assert "second — b: 0.25" in tips
    assert not any(t.startswith("second — a") for t in tips)


def test_bar_chart_with_only_nan_values_still_paints(qtbot):
    chart = BarChart()
    chart.set_data(["x"], {"only": [math.nan]})
    shown(qtbot, chart)
    assert chart.has_data() and distinct_colours(chart) > 2


def test_bar_chart_refuses_series_of_the_wrong_length():
    chart = BarChart()
    with pytest.raises(ValueError, match="2 values for 3 categories"):
        chart.set_data(["a", "b", "c"], {"s": [1, 2]})
    chart.deleteLater()


# ----------------------------------------------------------------------------------------------
# Histogram


def test_histogram_counts_finite_values_and_notes_the_ones_outside(qtbot):
    values = np.array([0.5, 1.5, 1.6, 2.5, np.nan, np.inf, 50.0, -np.inf, 3.9])
    histogram = Histogram("Errors", x_label="px")
    histogram.set_data(values, bins=4, value_range=(0, 4))
    shown(qtbot, histogram)
    assert histogram.counts.tolist() == [1, 2, 1, 1]
    assert histogram.edges.tolist() == [0, 1, 2, 3, 4]
    assert histogram.outside == (0, 1)


def test_histogram_chooses_round_bins_and_widens_for_markers(qtbot):
    rng = np.random.default_rng(3)
    values = rng.gamma(2.0, 1.0, 5000)
    histogram = Histogram()
    histogram.set_markers([(30.0, "threshold"), (math.nan, "ignored")])
    histogram.set_data(values)
    shown(qtbot, histogram)
    edges = histogram.edges
    assert edges[0] == 0.0 and edges[-1] >= 30.0
    assert np.allclose(np.diff(edges), edges[1] - edges[0])
    assert len(histogram.counts) <= 60
    assert histogram.counts.sum() == values.size
    assert histogram.markers() == [(30.0, "threshold")]


def test_histogram_log_counts_and_empty_input(qtbot):
    histogram = shown(qtbot, Histogram())
    histogram.set_data([np.nan, np.inf])
    assert histogram.counts.size == 0
    empty = distinct_colours(histogram)
    histogram.set_data([1.0, 1.0, 2.0, 9.0])
    histogram.set_log_counts(True)
    assert histogram.log_counts()
    assert distinct_colours(histogram) > empty


def test_histogram_tooltip_gives_the_bin_and_its_count(qtbot):
    histogram = Histogram()
    histogram.set_data([0.2, 0.4, 0.6, 1.2], bins=2, value_range=(0, 2))
    shown(qtbot, histogram)
    tips = {tooltip_at(histogram, QPointF(x, histogram.height() / 2)) for x in range(0, 420, 4)}
    assert "0 – 1: 3" in tips and "1 – 2: 1" in tips


# ----------------------------------------------------------------------------------------------
# Heat map


def heat_map(qtbot, values, **kwargs) -> HeatMap:
    rows, columns = np.shape(values)
    widget = HeatMap("Counts", x_label="time (s)", colorbar_label="count")
    widget.set_data(
        values, [f"r{i}" for i in range(rows)], [f"c{j}" for j in range(columns)], **kwargs
    )
    return shown(qtbot, widget, (500, 320))


@pytest.mark.parametrize(("row", "column"), [(0, 0), (2, 5), (4, 7), (3, 1)])
def test_clicking_a_heat_map_cell_emits_its_row_and_column(qtbot, row, column):
    values = np.arange(40, dtype=float).reshape(5, 8)
    widget = heat_map(qtbot, values, row_groups=[("A", 0), ("B", 3)])
    centre = widget.cell_rect(row, column).center()
    assert widget.cell_at(centre) == (row, column)
    with qtbot.waitSignal(widget.cellClicked) as blocker:
        qtbot.mouseClick(widget, Qt.MouseButton.LeftButton, pos=centre.toPoint())
    assert blocker.args == [row, column]


def test_heat_map_tooltip_names_the_cell_and_its_value(qtbot):
    values = np.array([[1.0, np.nan], [3.0, 4.0]])
    widget = heat_map(qtbot, values, row_groups=[("cam0", 0)], column_names=["0-1 s", "1-2 s"])
    assert tooltip_at(widget, widget.cell_rect(1, 0).center()) == "cam0 r1 · 0-1 s: 3"
    assert tooltip_at(widget, widget.cell_rect(0, 1).center()) == "cam0 r0 · 1-2 s: n/a"
    assert widget.value_range == (1.0, 4.0)


def test_clicks_outside_the_cells_emit_nothing(qtbot):
    widget = heat_map(qtbot, np.ones((3, 3)))
    assert widget.cell_at(QPointF(2, 2)) is None
    with qtbot.assertNotEmitted(widget.cellClicked):
        qtbot.mouseClick(widget, Qt.MouseButton.LeftButton, pos=QPoint(2, 2))
        centre = widget.cell_rect(1, 1).center().toPoint()
        qtbot.mouseClick(widget, Qt.MouseButton.RightButton, pos=centre)


@pytest.mark.parametrize("values", [np.zeros((0, 0)), np.full((3, 4), np.nan)])
def test_heat_map_without_finite_values_shows_a_message(qtbot, values):
    widget = HeatMap()
    widget.set_data(values)
    shown(qtbot, widget)
    assert not widget.has_data()
    assert widget.cell_at(QPointF(widget.width() / 2, widget.height() / 2)) is None
    assert distinct_colours(widget) > 2  # the message


def test_heat_map_refuses_bad_shapes_and_colour_maps():
    widget = HeatMap()
    with pytest.raises(ValueError, match="2D"):
        widget.set_data(np.zeros(4))
    with pytest.raises(ValueError, match="2 row labels for 3 rows"):
        widget.set_data(np.zeros((3, 2)), ["a", "b"])
    with pytest.raises(ValueError, match="unknown colour map"):
        widget.set_colormap("rainbow")
    widget.deleteLater()


def test_a_weighted_sample_counts_for_the_whole(qtbot):
    histogram = Histogram()
    qtbot.addWidget(histogram)
    histogram.set_data([0.5, 1.5, 1.5, 9.0], bins=[0.0, 1.0, 2.0], weight=3)
    assert histogram.counts.tolist() == [3, 6]
    assert histogram.outside == (0, 3)
    assert histogram._caption() == "n = 12"


def test_the_reprojection_histogram_of_millions_counts_them_all(qtbot):
    from widgets.quality_panel import HISTOGRAM_SAMPLE, QualityPanel

    panel = QualityPanel()
    qtbot.addWidget(panel)
    errors = np.tile(np.array([0.5, 1.5, 2.5, 3.5]), HISTOGRAM_SAMPLE)  # 4 x the sample
    panel.set_reprojection_errors(errors, 4.0)
    histogram = panel.reprojection_histogram
    assert histogram.counts.sum() + sum(histogram.outside) == errors.size
