"""Small plot widgets painted with QPainter: grouped bar charts, histograms and heat maps.

Each widget holds its own data (set with ``set_data``), paints a title, axes with "nice" ticks and
labels, and says "No data" when there is nothing finite to show. Colours follow the widget's
palette (the plot area is drawn in the palette's base colour), so they suit light and dark themes.
Hovering shows a tooltip with the exact value under the mouse.

:class:`BarChart`
    Grouped bars: categories along x, one bar per series in each category, a legend, value
    labels. ``NaN`` is drawn as "n/a"; ``None`` means the series has no value there (no bar).
:class:`Histogram`
    Counts of finite values in bins (chosen from the data unless given), optionally on a log
    scale, with labelled vertical marker lines (a threshold, say).
:class:`HeatMap`
    A 2D array as a colour-mapped image with row and column labels, optional row groups and a
    colour bar; clicking a cell emits :attr:`HeatMap.cellClicked`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PySide6.QtCore import QEvent, QPointF, QRectF, QSize, Qt, Signal
from PySide6.QtGui import (
    QColor,
    QFont,
    QFontMetricsF,
    QHelpEvent,
    QImage,
    QMouseEvent,
    QPainter,
    QPaintEvent,
    QPalette,
    QPen,
)
from PySide6.QtWidgets import QToolTip, QWidget

__all__ = [
    "COLORMAPS",
    "SERIES_COLOURS",
    "BarChart",
    "HeatMap",
    "Histogram",
    "colormap_rgb",
    "format_tick",
    "nice_ticks",
]

#: Colours of successive series (bars, legend entries): distinct, calm, readable on white.
#: At most this many values (an even sample) choose a histogram's automatic bin width.
BIN_SAMPLE = 100_000
SERIES_COLOURS = ("#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3")

#: Colour maps as anchor colours from the low end to the high end, interpolated linearly.
COLORMAPS: dict[str, tuple[str, ...]] = {
    # Perceptually uniform, readable by colour-blind viewers (matplotlib's viridis, sampled).
    "viridis": (
        "#440154", "#482878", "#3e4989", "#31688e", "#26828e",
        "#1f9e89", "#35b779", "#6ece58", "#b5de2b", "#fde725",
    ),
    # White for zero, through amber to dark red: for counts, where most cells are empty.
    "heat": ("#ffffff", "#fff3c4", "#fdd27d", "#f9a64a", "#ec6b2d", "#cc3421", "#8f0f1e"),
}  # fmt: skip

_PAD = 8.0
_TICK = 4.0
_NO_DATA = "No data"
_MARKER_COLOUR = "#c44e52"
_BAR_GAP, _BAR_WIDTH = 10.0, 12.0  # a heat map's colour bar: gap to the cells, width
_NAN_COLOUR = (208, 208, 208)


# ----------------------------------------------------------------------------------------------
# Ticks, formats and colour maps


def nice_ticks(low: float, high: float, max_count: int = 6) -> NDArray[np.float64]:
    """Round tick values (steps of 1, 2 or 5 times a power of ten) covering ``[low, high]``.

    Parameters
    ----------
    low, high
        The range to cover; swapped when reversed, widened when empty.
    max_count
        At most about this many ticks.

    Returns
    -------
    (T,) ascending tick values; the first is at or below ``low``, the last at or above ``high``.
    """
    low, high = (float(low), float(high)) if low <= high else (float(high), float(low))
    if not (math.isfinite(low) and math.isfinite(high)):
        return np.array([0.0, 1.0])
    if high - low < 1e-12 * max(1.0, abs(high)):
        low, high = (
            (low - 0.5, high + 0.5) if low == 0 else (low - abs(low) * 0.1, high + abs(high) * 0.1)
        )
    step = _tick_step((high - low) / max(1, max_count - 1))
    first, last = math.floor(low / step + 1e-9), math.ceil(high / step - 1e-9)
    return np.arange(first, last + 1, dtype=np.float64) * step


def _tick_step(rough: float) -> float:
    exponent = math.floor(math.log10(rough))
    for mantissa in (1.0, 2.0, 5.0, 10.0):
        if rough <= mantissa * 10.0**exponent * (1 + 1e-9):
            return mantissa * 10.0**exponent
    return 10.0 ** (exponent + 1)


def format_tick(value: float, step: float) -> str:
    """``value`` with as many decimals as a tick step of ``step`` needs; ``k`` for thousands."""
    if abs(value) < step * 1e-6:
        value = 0.0
    if abs(step) >= 1000 and abs(value) >= 10_000:
        return f"{value / 1000:g}k"
    decimals = max(0, -math.floor(math.log10(abs(step)) + 1e-9)) if step > 0 else 0
    return f"{value:.{decimals}f}"


def colormap_rgb(values: ArrayLike, low: float, high: float, name: str = "viridis") -> NDArray:
    """Map ``values`` to colours of the colour map ``name`` over ``[low, high]``.

    Parameters
    ----------
    values
        ``(...)`` numbers; NaN gets a neutral grey.
    low, high
        The values mapped to the two ends of the map (clipped beyond them).
    name
        A key of :data:`COLORMAPS`.

    Returns
    -------
    ``(..., 3)`` uint8 RGB.
    """
    anchors = np.array([QColor(c).getRgb()[:3] for c in COLORMAPS[name]], dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    span = high - low if high > low else 1.0
    position = np.clip((np.nan_to_num(values, nan=low) - low) / span, 0.0, 1.0)
    position = position * (len(anchors) - 1)
    lower = np.minimum(np.floor(position).astype(np.intp), len(anchors) - 2)
    weight = (position - lower)[..., None]
    rgb = anchors[lower] * (1 - weight) + anchors[lower + 1] * weight
    rgb[np.isnan(values)] = _NAN_COLOUR
    return np.round(rgb).astype(np.uint8)


def _draw_upright_text(painter: QPainter, text: str, baseline_x: float, beside: QRectF) -> None:
    """``text`` read bottom to top, centred on ``beside``'s height with its baseline at
    ``baseline_x`` (px), elided to that height; in the painter's current font and pen."""
    metrics = QFontMetricsF(painter.font())
    half = beside.height() / 2
    painter.save()
    painter.translate(baseline_x, beside.center().y())
    painter.rotate(-90)
    painter.drawText(
        QRectF(-half, -metrics.ascent(), 2 * half, metrics.height()),
        Qt.AlignmentFlag.AlignCenter,
        metrics.elidedText(text, Qt.TextElideMode.ElideRight, 2 * half),
    )
    painter.restore()


def _format_value(value: float, value_format: str) -> str:
    return "n/a" if value is None or not math.isfinite(value) else value_format.format(value)


class _Scale:
    """Linear map from data values ``[low, high]`` to pixels ``[start, end]``."""

    def __init__(self, low: float, high: float, start: float, end: float) -> None:
        self.low, self.high, self.start, self.end = low, high, start, end

    def __call__(self, value: float) -> float:
        span = self.high - self.low or 1.0
        return self.start + (value - self.low) / span * (self.end - self.start)

    def inverse(self, pixel: float) -> float:
        span = self.end - self.start or 1.0
        return self.low + (pixel - self.start) / span * (self.high - self.low)


# ----------------------------------------------------------------------------------------------
# The shared frame: background, title, axes


class _PlotWidget(QWidget):
    """Paints the background, title and axes that every plot here shares."""

    def __init__(
        self, title: str = "", x_label: str = "", y_label: str = "", parent: QWidget | None = None
    ) -> None:
        super().__init__(parent)
        self._title, self._x_label, self._y_label = title, x_label, y_label
        self._empty_message = _NO_DATA
        self.setMinimumSize(220, 150)

    # Labels ------------------------------------------------------------------------------------

    def title(self) -> str:
        return self._title

    def set_title(self, title: str) -> None:
        self._title = title
        self.update()

    def set_axis_labels(self, x_label: str, y_label: str) -> None:
        """Set the labels under the x axis and beside the y axis."""
        self._x_label, self._y_label = x_label, y_label
        self.update()

    def sizeHint(self) -> QSize:
        return QSize(460, 280)

    # Painting helpers ------------------------------------------------------------------------

    def _small_font(self) -> QFont:
        font = QFont(self.font())
        font.setPointSizeF(max(6.0, font.pointSizeF() * 0.86))
        return font

    def _title_font(self) -> QFont:
        font = QFont(self.font())
        font.setBold(True)
        font.setPointSizeF(font.pointSizeF() * 1.05)
        return font

    def _text_colour(self) -> QColor:
        return self.palette().color(QPalette.ColorRole.Text)

    def _muted_colour(self) -> QColor:
        colour = QColor(self._text_colour())
        colour.setAlphaF(0.62)
        return colour

    def _grid_colour(self) -> QColor:
        colour = QColor(self._text_colour())
        colour.setAlphaF(0.1)
        return colour

    def _title_bottom(self) -> float:
        """The y below the title (where the plot's own content starts)."""
        if not self._title:
            return _PAD
        return _PAD + QFontMetricsF(self._title_font()).height() + _PAD / 2

    def _begin(self, painter: QPainter) -> float:
        """Fill the background and draw the title; return the y below the title."""
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        painter.setRenderHint(QPainter.RenderHint.TextAntialiasing)
        painter.fillRect(self.rect(), self.palette().color(QPalette.ColorRole.Base))
        if self._title:
            painter.setFont(self._title_font())
            painter.setPen(self._text_colour())
            height = QFontMetricsF(painter.font()).height()
            painter.drawText(
                QRectF(_PAD, _PAD, self.width() - 2 * _PAD, height),
                Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignVCenter,
                self._title,
            )
        return self._title_bottom()

    def _plot_rect(self, top: float, y_tick_labels: Sequence[str], right: float = _PAD) -> QRectF:
        """The area inside the axes, leaving room for tick labels and axis labels."""
        small = QFontMetricsF(self._small_font())
        left = _PAD + max((small.horizontalAdvance(t) for t in y_tick_labels), default=0.0)
        left += _TICK + 4
        if self._y_label:
            left += small.height() + 4
        bottom = _PAD + small.height() + _TICK + 2
        if self._x_label:
            bottom += small.height() + 2
        top += small.height() / 2  # room for the top tick label's upper half
        return QRectF(left, top, max(10.0, self.width() - left - right), 0).adjusted(
            0, 0, 0, max(10.0, self.height() - top - bottom)
        )

    def set_empty_message(self, text: str) -> None:
        """The text shown while there is nothing to plot ("No data" by default)."""
        self._empty_message = text
        self.update()

    def empty_message(self) -> str:
        return self._empty_message

    def _draw_message(self, painter: QPainter, rect: QRectF, text: str | None = None) -> None:
        text = self._empty_message if text is None else text
        painter.setFont(self.font())
        painter.setPen(self._muted_colour())
        painter.drawText(rect, Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap, text)

    def _draw_y_axis(
        self, painter: QPainter, rect: QRectF, scale: _Scale, ticks: Sequence[float], labels
    ) -> None:
        """Grid lines, tick labels and the y label on the left of ``rect``."""
        painter.setFont(self._small_font())
        metrics = QFontMetricsF(painter.font())
        for value, label in zip(ticks, labels, strict=True):
            y = scale(value)
            painter.setPen(QPen(self._grid_colour(), 1))
            painter.drawLine(QPointF(rect.left(), y), QPointF(rect.right(), y))
            painter.setPen(self._muted_colour())
            width = metrics.horizontalAdvance(label)
            painter.drawText(
                QPointF(rect.left() - _TICK - 2 - width, y + metrics.ascent() / 2 - 1), label
            )
        if self._y_label:
            painter.setPen(self._muted_colour())
            _draw_upright_text(painter, self._y_label, _PAD + metrics.ascent(), rect)

    def _draw_x_label(self, painter: QPainter, rect: QRectF) -> None:
        if not self._x_label:
            return
        painter.setFont(self._small_font())
        painter.setPen(self._muted_colour())
        metrics = QFontMetricsF(painter.font())
        y = rect.bottom() + _TICK + 2 + metrics.height() + 2
        painter.drawText(
            QRectF(rect.left(), y, rect.width(), metrics.height()),
            Qt.AlignmentFlag.AlignCenter,
            self._x_label,
        )

    def _draw_baseline(self, painter: QPainter, rect: QRectF, y: float) -> None:
        colour = QColor(self._text_colour())
        colour.setAlphaF(0.55)
        painter.setPen(QPen(colour, 1))
        painter.drawLine(QPointF(rect.left(), y), QPointF(rect.right(), y))

    def _draw_legend(self, painter: QPainter, names: Sequence[str], y: float) -> float:
        """Swatches and names right-aligned at height ``y``; return the height used."""
        if not names:
            return 0.0
        painter.setFont(self._small_font())
        metrics = QFontMetricsF(painter.font())
        swatch = metrics.ascent() * 0.8
        widths = [swatch + 4 + metrics.horizontalAdvance(n) for n in names]
        x = self.width() - _PAD - sum(widths) - 12 * (len(names) - 1)
        for index, (name, width) in enumerate(zip(names, widths, strict=True)):
            painter.fillRect(
                QRectF(x, y + (metrics.height() - swatch) / 2, swatch, swatch),
                QColor(SERIES_COLOURS[index % len(SERIES_COLOURS)]),
            )
            painter.setPen(self._text_colour())
            painter.drawText(QPointF(x + swatch + 4, y + metrics.ascent()), name)
            x += width + 12
        return metrics.height()

    # Tooltips --------------------------------------------------------------------------------

    def event(self, event: QEvent) -> bool:
        if event.type() == QEvent.Type.ToolTip and isinstance(event, QHelpEvent):
            text = self._tooltip_at(QPointF(event.pos()))
            if text:
                QToolTip.showText(event.globalPos(), text, self)
            else:
                QToolTip.hideText()
                event.ignore()
            return True
        return super().event(event)

    def _tooltip_at(self, pos: QPointF) -> str:
        """The tooltip for a point in widget coordinates ("" for none)."""
        return ""


# ----------------------------------------------------------------------------------------------
# Bar chart


class BarChart(_PlotWidget):
    """Grouped bars: for each category one bar per series, with a legend and value labels.

    Parameters
    ----------
    title, x_label, y_label
        Text above the plot, under the x axis and beside the y axis.
    value_range
        ``(low, high)`` of the value axis, e.g. ``(0, 1)`` for fractions; ``None`` fits the data
        (always including 0).
    value_format
        A :meth:`str.format` pattern for value labels and tooltips, e.g. ``"{:.2f}"``,
        ``"{:.1%}"``.
    parent
        The parent widget.
    """

    def __init__(
        self,
        title: str = "",
        x_label: str = "",
        y_label: str = "",
        *,
        value_range: tuple[float, float] | None = None,
        value_format: str = "{:.2f}",
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(title, x_label, y_label, parent)
        self._value_range = value_range
        self._value_format = value_format
        self._categories: list[str] = []
        self._series: dict[str, list[float | None]] = {}

    @property
    def categories(self) -> list[str]:
        return list(self._categories)

    @property
    def series(self) -> dict[str, list[float | None]]:
        """Series name -> one value per category (NaN: "n/a"; ``None``: no bar)."""
        return {name: list(values) for name, values in self._series.items()}

    def set_data(
        self, categories: Sequence[str], series: Mapping[str, Sequence[float | None]]
    ) -> None:
        """Show ``series`` (name -> one value per category) over ``categories``.

        A value of ``None`` leaves that series out of that category (its bars close up); NaN
        shows an empty slot labelled "n/a" (a figure that could not be computed).
        """
        self._categories = [str(c) for c in categories]
        self._series = {}
        for name, values in series.items():
            values = list(values)
            if len(values) != len(self._categories):
                raise ValueError(
                    f"series {name!r} has {len(values)} values for "
                    f"{len(self._categories)} categories"
                )
            self._series[str(name)] = [None if v is None else float(v) for v in values]
        self.update()

    def set_value_range(self, value_range: tuple[float, float] | None) -> None:
        self._value_range = value_range
        self.update()

    def has_data(self) -> bool:
        """Whether any bar or "n/a" slot would be drawn."""
        return any(v is not None for values in self._series.values() for v in values)

    def _value_axis(self) -> tuple[float, float, NDArray[np.float64]]:
        if self._value_range is not None:
            low, high = map(float, self._value_range)
            ticks = nice_ticks(low, high, 6)
            inside = (ticks >= low - 1e-9 * abs(high - low)) & (
                ticks <= high + 1e-9 * abs(high - low)
            )
            return low, high, ticks[inside]
        finite = [
            v
            for values in self._series.values()
            for v in values
            if v is not None and np.isfinite(v)
        ]
        low, high = min([0.0, *finite]), max([0.0, *finite])
        if low == high:
            high = 1.0
        # Headroom for value labels above the tallest bar.
        ticks = nice_ticks(low, high + (high - low) * 0.08, 6)
        return float(ticks[0]), float(ticks[-1]), ticks

    def _tick_labels(self, ticks: NDArray[np.float64]) -> list[str]:
        step = float(ticks[1] - ticks[0]) if len(ticks) > 1 else 1.0
        if "%" in self._value_format:  # a percentage axis for percentage labels
            return [format_tick(100 * t, 100 * step) + "%" for t in ticks]
        return [format_tick(t, step) for t in ticks]

    def _geometry(self) -> tuple[QRectF, _Scale, NDArray[np.float64], list[str]] | None:
        """The plot area, the value scale, its ticks and tick labels; ``None`` without data."""
        if not self._categories or not self.has_data():
            return None
        top = self._title_bottom()
        if len(self._series) > 1:  # the legend's row
            top += QFontMetricsF(self._small_font()).height() + _PAD / 2
        low, high, ticks = self._value_axis()
        labels = self._tick_labels(ticks)
        rect = self._plot_rect(top, labels)
        return rect, _Scale(low, high, rect.bottom(), rect.top()), ticks, labels

    def _bars(self, rect: QRectF, scale: _Scale) -> list[tuple[int, int, float, QRectF]]:
        """``(series index, category index, value, bar)`` for each bar (NaN: an empty bar)."""
        band = rect.width() / len(self._categories)
        values = list(self._series.values())
        present = [
            [(n, v[i]) for n, v in enumerate(values) if v[i] is not None]
            for i in range(len(self._categories))
        ]
        bar_width = min(band * 0.78 / max(1, max(len(p) for p in present)), 56.0)
        zero = scale(min(max(0.0, scale.low), scale.high))
        bars = []
        for category, entries in enumerate(present):
            x = rect.left() + band * (category + 0.5) - bar_width * len(entries) / 2
            for series, value in entries:
                top = scale(min(max(value, scale.low), scale.high)) if np.isfinite(value) else zero
                bars.append(
                    (series, category, value, QRectF(x + 1, zero, bar_width - 2, top - zero))
                )
                x += bar_width
        return bars

    def paintEvent(self, event: QPaintEvent) -> None:
        painter = QPainter(self)
        top = self._begin(painter)
        geometry = self._geometry()
        if geometry is None:
            self._draw_message(painter, QRectF(self.rect()).adjusted(0, top, 0, 0))
            return
        rect, scale, ticks, labels = geometry
        if len(self._series) > 1:
            self._draw_legend(painter, list(self._series), top)
        self._draw_y_axis(painter, rect, scale, ticks, labels)
        zero = scale(min(max(0.0, scale.low), scale.high))
        for series, _, value, bar in self._bars(rect, scale):
            colour = QColor(SERIES_COLOURS[series % len(SERIES_COLOURS)])
            if np.isfinite(value):
                painter.fillRect(bar.normalized(), colour)
            self._draw_value_label(painter, bar.normalized(), value, colour, zero)
        self._draw_baseline(painter, rect, zero)
        self._draw_category_labels(painter, rect)
        self._draw_x_label(painter, rect)

    def _tooltip_at(self, pos: QPointF) -> str:
        geometry = self._geometry()
        if geometry is None:
            return ""
        rect, scale = geometry[:2]
        names = list(self._series)
        for series, category, value, bar in self._bars(rect, scale):
            column = QRectF(bar.left(), rect.top(), bar.width(), rect.height())
            if column.contains(pos):
                shown = _format_value(value, self._value_format)
                name = self._categories[category]
                return (
                    f"{names[series]} — {name}: {shown}" if len(names) > 1 else f"{name}: {shown}"
                )
        return ""

    def _draw_value_label(self, painter, bar: QRectF, value, colour: QColor, zero) -> None:
        """The value inside the bar's end when it is tall enough, else just beyond it."""
        painter.setFont(self._small_font())
        metrics = QFontMetricsF(painter.font())
        text = _format_value(value, self._value_format)
        if metrics.horizontalAdvance(text) > bar.width() + 4:
            return  # too narrow: the tooltip has it
        height = metrics.height()
        box = QRectF(bar.left() - 2, 0, bar.width() + 4, height)
        if not np.isfinite(value):
            box.moveBottom(zero - 1)
            painter.setPen(self._muted_colour())
        elif bar.height() >= 2 * height:
            if value >= 0:
                box.moveTop(bar.top() + 1)
            else:
                box.moveBottom(bar.bottom() - 1)
            painter.setPen(QColor("white") if colour.lightnessF() < 0.7 else QColor("black"))
        else:
            if value >= 0:
                box.moveBottom(bar.top() - 1)
            else:
                box.moveTop(bar.bottom() + 1)
            painter.setPen(self._text_colour())
        painter.drawText(box, Qt.AlignmentFlag.AlignCenter, text)

    def _draw_category_labels(self, painter: QPainter, rect: QRectF) -> None:
        painter.setFont(self._small_font())
        painter.setPen(self._text_colour())
        metrics = QFontMetricsF(painter.font())
        band = rect.width() / len(self._categories)
        for index, category in enumerate(self._categories):
            text = metrics.elidedText(category, Qt.TextElideMode.ElideRight, band - 4)
            painter.drawText(
                QRectF(rect.left() + band * index, rect.bottom() + _TICK, band, metrics.height()),
                Qt.AlignmentFlag.AlignCenter,
                text,
            )


# ----------------------------------------------------------------------------------------------
# Histogram


class Histogram(_PlotWidget):
    """Counts of finite values in bins, with optional log counts and vertical marker lines.

    Parameters
    ----------
    title, x_label, y_label
        Text above the plot, under the x axis and beside the y axis.
    log_counts
        Whether the count axis is logarithmic (see :meth:`set_log_counts`).
    max_bins
        At most this many bins when they are chosen from the data.
    parent
        The parent widget.
    """

    def __init__(
        self,
        title: str = "",
        x_label: str = "",
        y_label: str = "count",
        *,
        log_counts: bool = False,
        max_bins: int = 60,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(title, x_label, y_label, parent)
        self._log_counts = log_counts
        self._max_bins = max_bins
        self._counts = np.zeros(0, dtype=np.int64)
        self._edges = np.zeros(0, dtype=np.float64)
        self._below = self._above = self._total = 0
        self._markers: list[tuple[float, str]] = []

    @property
    def counts(self) -> NDArray[np.int64]:
        """``(B,)`` values in each bin."""
        return self._counts.copy()

    @property
    def edges(self) -> NDArray[np.float64]:
        """``(B + 1,)`` bin edges, in the values' unit."""
        return self._edges.copy()

    @property
    def outside(self) -> tuple[int, int]:
        """Finite values below the first and above the last edge (counted in no bin)."""
        return self._below, self._above

    def log_counts(self) -> bool:
        return self._log_counts

    def set_log_counts(self, log_counts: bool) -> None:
        """Draw counts on a logarithmic axis (empty bins then show no bar)."""
        self._log_counts = bool(log_counts)
        self.update()

    def markers(self) -> list[tuple[float, str]]:
        return list(self._markers)

    def set_markers(self, markers: Sequence[tuple[float, str]]) -> None:
        """Vertical lines at ``(value, label)`` (a threshold, say); non-finite ones are left out.

        Markers set before :meth:`set_data` with an automatic range widen it to show them.
        """
        self._markers = [(float(v), str(t)) for v, t in markers if v is not None and np.isfinite(v)]
        self.update()

    def set_data(
        self,
        values: ArrayLike,
        *,
        bins: int | ArrayLike | None = None,
        value_range: tuple[float, float] | None = None,
        weight: int = 1,
    ) -> None:
        """Count the finite ``values`` (any shape; NaN and infinities are left out).

        Parameters
        ----------
        values
            The numbers to count.
        bins
            A number of bins, or ``(B + 1,)`` ascending edges; ``None`` chooses round-width bins
            from the data (at most ``max_bins``).
        value_range
            ``(low, high)`` covered by the bins; values outside are counted apart and shown as a
            note. ``None`` covers the data (from 0 for non-negative data) and the markers.
        weight
            How many values each one stands for (``values`` a regular sample of a larger set).
        """
        finite = np.asarray(values, dtype=np.float64).ravel()
        finite = finite[np.isfinite(finite)]
        self._total = int(finite.size)
        if finite.size == 0:
            self._counts, self._edges = np.zeros(0, dtype=np.int64), np.zeros(0)
            self._below = self._above = 0
            self.update()
            return
        edges = self._bin_edges(finite, bins, value_range)
        self._edges = edges
        self._counts = np.histogram(finite, bins=edges)[0].astype(np.int64) * int(weight)
        self._below = int(np.count_nonzero(finite < edges[0])) * int(weight)
        self._above = int(np.count_nonzero(finite > edges[-1])) * int(weight)
        self._total *= int(weight)
        self.update()

    def _bin_edges(self, finite, bins, value_range) -> NDArray[np.float64]:
        if bins is not None and np.ndim(bins) == 1:
            return np.asarray(bins, dtype=np.float64)
        if value_range is None:
            low, high = float(finite.min()), float(finite.max())
            marks = [v for v, _ in self._markers]
            low, high = min([low, *marks]), max([high, *marks])
            if low >= 0 and low < 0.25 * (high - low):
                low = 0.0
        else:
            low, high = map(float, value_range)
        if high <= low:
            high = low + 1.0
        if bins is not None:
            return np.linspace(low, high, int(bins) + 1)
        inside = finite[(finite >= low) & (finite <= high)]
        # The bin width is a statistic of the data: a sample of it chooses it as well (the
        # estimate sorts, which for the millions of a long session takes seconds).
        sample = inside if inside.size else finite
        sample = sample[:: max(1, sample.size // BIN_SAMPLE)]
        auto = np.histogram_bin_edges(sample, bins="auto")
        count = int(np.clip(len(auto) - 1, 8, self._max_bins))
        step = _tick_step((high - low) / count)
        first = math.floor(low / step + 1e-9) * step
        number = max(1, math.ceil((high - first) / step - 1e-9))
        edges = first + np.arange(number + 1) * step
        if value_range is not None:
            edges = np.clip(edges, low, high)
            edges = np.unique(edges)
        return edges

    def _caption(self) -> str:
        return f"n = {self._total:,}" if self._total else ""

    def _count_axis(self) -> tuple[_Scale, NDArray[np.float64], list[str], float]:
        """The count axis' (value -> pixel) scale without pixels yet, ticks, labels, bottom."""
        peak = max(1, int(self._counts.max()))
        if self._log_counts:
            top = max(1.0, math.ceil(math.log10(peak) + 0.05))
            ticks = np.arange(0.0, top + 1)
            labels = [format_tick(10.0**t, 10.0**t) for t in ticks]
            return _Scale(math.log10(0.6), top, 0, 1), ticks, labels, math.log10(0.6)
        ticks = nice_ticks(0, peak, 5)
        ticks = ticks[ticks == np.round(ticks)] if peak >= 4 else np.arange(0, max(2, peak + 1))
        step = float(ticks[1] - ticks[0]) if len(ticks) > 1 else 1.0
        labels = [format_tick(t, step) for t in ticks]
        return _Scale(0.0, float(ticks[-1]), 0, 1), ticks, labels, 0.0

    def _geometry(self):
        """The plot area, count scale, its ticks and labels, the bars' bottom value and the
        value (x) scale; ``None`` without data."""
        if self._counts.size == 0:
            return None
        scale, ticks, labels, bottom_value = self._count_axis()
        rect = self._plot_rect(self._title_bottom(), labels)
        scale.start, scale.end = rect.bottom(), rect.top()
        x_scale = _Scale(float(self._edges[0]), float(self._edges[-1]), rect.left(), rect.right())
        return rect, scale, ticks, labels, bottom_value, x_scale

    def paintEvent(self, event: QPaintEvent) -> None:
        painter = QPainter(self)
        top = self._begin(painter)
        self._draw_caption(painter)
        geometry = self._geometry()
        if geometry is None:
            self._draw_message(painter, QRectF(self.rect()).adjusted(0, top, 0, 0))
            return
        rect, scale, ticks, labels, bottom_value, x_scale = geometry
        self._draw_y_axis(painter, rect, scale, ticks, labels)
        self._draw_bins(painter, scale, x_scale, bottom_value)
        self._draw_baseline(painter, rect, rect.bottom())
        self._draw_x_ticks(painter, rect, x_scale)
        self._draw_markers(painter, rect, x_scale)
        self._draw_outside_note(painter, rect)
        self._draw_x_label(painter, rect)

    def _tooltip_at(self, pos: QPointF) -> str:
        geometry = self._geometry()
        if geometry is None or not geometry[0].contains(pos):
            return ""
        value = geometry[-1].inverse(pos.x())
        index = int(
            np.clip(np.searchsorted(self._edges, value, side="right") - 1, 0, len(self._counts) - 1)
        )
        span = f"{self._edges[index]:.4g} – {self._edges[index + 1]:.4g}"
        return f"{span}: {self._counts[index]:,}"

    def _draw_caption(self, painter: QPainter) -> None:
        caption = self._caption()
        if not caption:
            return
        painter.setFont(self._small_font())
        painter.setPen(self._muted_colour())
        height = QFontMetricsF(self._title_font()).height()
        painter.drawText(
            QRectF(_PAD, _PAD, self.width() - 2 * _PAD, height),
            Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter,
            caption,
        )

    def _draw_bins(self, painter: QPainter, scale: _Scale, x_scale: _Scale, bottom_value) -> None:
        colour = QColor(SERIES_COLOURS[0])
        for index, count in enumerate(self._counts):
            left, right = x_scale(self._edges[index]), x_scale(self._edges[index + 1])
            gap = 1.0 if right - left > 4 else 0.0
            if count <= 0:
                continue
            value = math.log10(count) if self._log_counts else float(count)
            top = scale(max(value, bottom_value))
            painter.fillRect(
                QRectF(left + gap / 2, top, right - left - gap, scale.start - top), colour
            )

    def _draw_x_ticks(self, painter: QPainter, rect: QRectF, x_scale: _Scale) -> None:
        painter.setFont(self._small_font())
        metrics = QFontMetricsF(painter.font())
        count = max(2, int(rect.width() / 70))
        ticks = nice_ticks(x_scale.low, x_scale.high, count)
        ticks = ticks[(ticks >= x_scale.low - 1e-9) & (ticks <= x_scale.high + 1e-9)]
        step = float(ticks[1] - ticks[0]) if len(ticks) > 1 else 1.0
        for value in ticks:
            x = x_scale(value)
            painter.setPen(self._muted_colour())
            painter.drawLine(QPointF(x, rect.bottom()), QPointF(x, rect.bottom() + _TICK))
            label = format_tick(value, step)
            width = metrics.horizontalAdvance(label)
            painter.drawText(
                QPointF(x - width / 2, rect.bottom() + _TICK + metrics.ascent()), label
            )

    def _draw_markers(self, painter: QPainter, rect: QRectF, x_scale: _Scale) -> None:
        painter.setFont(self._small_font())
        metrics = QFontMetricsF(painter.font())
        colour = QColor(_MARKER_COLOUR)
        for value, label in self._markers:
            if not x_scale.low <= value <= x_scale.high:
                continue
            x = x_scale(value)
            painter.setPen(QPen(colour, 1.5, Qt.PenStyle.DashLine))
            painter.drawLine(QPointF(x, rect.top()), QPointF(x, rect.bottom()))
            width = metrics.horizontalAdvance(label)
            left = x + 4 if x + 4 + width <= rect.right() else x - 4 - width
            painter.setPen(colour)
            painter.drawText(QPointF(left, rect.top() + metrics.ascent()), label)

    def _draw_outside_note(self, painter: QPainter, rect: QRectF) -> None:
        notes = []
        if self._below:
            notes.append(f"{self._below:,} below {self._edges[0]:.4g}")
        if self._above:
            notes.append(f"{self._above:,} above {self._edges[-1]:.4g}")
        if not notes:
            return
        painter.setFont(self._small_font())
        painter.setPen(self._muted_colour())
        metrics = QFontMetricsF(painter.font())
        painter.drawText(
            QRectF(rect.left(), rect.top() + metrics.height(), rect.width() - 4, metrics.height()),
            Qt.AlignmentFlag.AlignRight,
            ", ".join(notes),
        )


# ----------------------------------------------------------------------------------------------
# Heat map


class HeatMap(_PlotWidget):
    """A 2D array as a colour-mapped grid with row and column labels and a colour bar.

    Hovering a cell shows its row, column and value; clicking it emits :attr:`cellClicked`.

    Parameters
    ----------
    title, x_label, y_label
        Text above the plot, under the columns and beside the rows.
    colormap
        A key of :data:`COLORMAPS`.
    value_format
        A :meth:`str.format` pattern for values in tooltips.
    colorbar_label
        Text beside the colour bar (the values' meaning and unit).
    parent
        The parent widget.
    """

    #: ``(row, column)`` of the cell clicked with the left button.
    cellClicked = Signal(int, int)

    def __init__(
        self,
        title: str = "",
        x_label: str = "",
        y_label: str = "",
        *,
        colormap: str = "viridis",
        value_format: str = "{:g}",
        colorbar_label: str = "",
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(title, x_label, y_label, parent)
        if colormap not in COLORMAPS:
            raise ValueError(f"unknown colour map {colormap!r}: one of {sorted(COLORMAPS)}")
        self._colormap = colormap
        self._value_format = value_format
        self._colorbar_label = colorbar_label
        self._values = np.zeros((0, 0))
        self._row_labels: list[str] = []
        self._column_labels: list[str] = []
        self._column_names: list[str] = []
        self._groups: list[tuple[str, int]] = []
        self._range = (0.0, 1.0)
        self._image: QImage | None = None
        self._hover: tuple[int, int] | None = None
        self._grid = QRectF()
        self.setMouseTracking(True)

    # Data -------------------------------------------------------------------------------------

    @property
    def values(self) -> NDArray[np.float64]:
        """``(R, C)`` the values shown."""
        return self._values.copy()

    @property
    def value_range(self) -> tuple[float, float]:
        """The values at the two ends of the colour map."""
        return self._range

    def set_data(
        self,
        values: ArrayLike,
        row_labels: Sequence[str] | None = None,
        column_labels: Sequence[str] | None = None,
        *,
        value_range: tuple[float, float] | None = None,
        row_groups: Sequence[tuple[str, int]] = (),
        column_names: Sequence[str] | None = None,
    ) -> None:
        """Show ``values``.

        Parameters
        ----------
        values
            ``(R, C)`` numbers; NaN cells are drawn grey.
        row_labels, column_labels
            ``R`` and ``C`` labels (row and column numbers by default); labels that do not fit
            are thinned out, the tooltip always names the cell.
        value_range
            ``(low, high)`` mapped to the ends of the colour map; ``None``: the finite values'
            minimum and maximum.
        row_groups
            ``(label, first row)`` of consecutive groups of rows (cameras, say): drawn with a
            label beside them and a line between them.
        column_names
            ``C`` names of the columns for tooltips (the column labels by default), e.g.
            ``"12-13 s"`` where the labels say ``"12"``.
        """
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 2:
            raise ValueError(f"a heat map needs a 2D array, got shape {values.shape}")
        rows, columns = values.shape
        self._values = values
        self._row_labels = _labels(row_labels, rows, "row")
        self._column_labels = _labels(column_labels, columns, "column")
        self._column_names = (
            self._column_labels
            if column_names is None
            else _labels(column_names, columns, "column")
        )
        self._groups = sorted(((str(g), int(s)) for g, s in row_groups), key=lambda g: g[1])
        self._range = self._auto_range() if value_range is None else tuple(map(float, value_range))
        self._hover = None
        self._image = self._render_image()
        self.update()

    def set_colormap(self, name: str) -> None:
        if name not in COLORMAPS:
            raise ValueError(f"unknown colour map {name!r}: one of {sorted(COLORMAPS)}")
        self._colormap = name
        self._image = self._render_image()
        self.update()

    def has_data(self) -> bool:
        return bool(self._values.size) and bool(np.isfinite(self._values).any())

    def _auto_range(self) -> tuple[float, float]:
        finite = self._values[np.isfinite(self._values)]
        if finite.size == 0:
            return 0.0, 1.0
        low, high = float(finite.min()), float(finite.max())
        return (low, high) if high > low else (low, low + 1.0)

    def _render_image(self) -> QImage | None:
        if not self.has_data():
            return None
        rgb = np.ascontiguousarray(colormap_rgb(self._values, *self._range, self._colormap))
        rows, columns = self._values.shape
        image = QImage(rgb.tobytes(), columns, rows, 3 * columns, QImage.Format.Format_RGB888)
        return image.copy()  # own the pixels: the bytes object goes away

    # Geometry ---------------------------------------------------------------------------------

    def cell_rect(self, row: int, column: int) -> QRectF:
        """The cell's rectangle in widget coordinates (as last painted)."""
        rows, columns = self._values.shape
        self._ensure_layout()
        width, height = self._grid.width() / columns, self._grid.height() / rows
        return QRectF(
            self._grid.left() + column * width, self._grid.top() + row * height, width, height
        )

    def cell_at(self, pos: QPointF) -> tuple[int, int] | None:
        """``(row, column)`` of the cell under ``pos`` (widget coordinates), or ``None``."""
        if not self.has_data():
            return None
        self._ensure_layout()
        if not self._grid.contains(pos):
            return None
        rows, columns = self._values.shape
        row = int((pos.y() - self._grid.top()) / self._grid.height() * rows)
        column = int((pos.x() - self._grid.left()) / self._grid.width() * columns)
        return min(row, rows - 1), min(column, columns - 1)

    def _ensure_layout(self) -> None:
        self._grid = self._layout_grid(self._title_bottom())

    def _layout_grid(self, top: float) -> QRectF:
        small = QFontMetricsF(self._small_font())
        left = _PAD + (small.height() + 4 if self._y_label else 0)
        if self._groups:
            left += max(small.horizontalAdvance(label) for label, _ in self._groups) + 10
        left += max((small.horizontalAdvance(t) for t in self._row_labels), default=0) + _TICK + 2
        right = _BAR_GAP + _BAR_WIDTH + _TICK + 2 + self._colorbar_text_width(small) + _PAD
        if self._colorbar_label:
            right += small.height() + 4
        bottom = _PAD + small.height() + _TICK + (small.height() + 2 if self._x_label else 0)
        width = max(10.0, self.width() - left - right)
        return QRectF(left, top + 2, width, max(10.0, self.height() - top - 2 - bottom))

    def _colorbar_ticks(self) -> NDArray[np.float64]:
        low, high = self._range
        ticks = nice_ticks(low, high, 5)
        return ticks[(ticks >= low - 1e-9 * abs(high - low)) & (ticks <= high + 1e-9 * abs(high))]

    def _colorbar_text_width(self, metrics: QFontMetricsF) -> float:
        ticks = self._colorbar_ticks()
        step = float(ticks[1] - ticks[0]) if len(ticks) > 1 else 1.0
        return max((metrics.horizontalAdvance(format_tick(t, step)) for t in ticks), default=0.0)

    # Painting ---------------------------------------------------------------------------------

    def paintEvent(self, event: QPaintEvent) -> None:
        painter = QPainter(self)
        top = self._begin(painter)
        if self._image is None:
            self._draw_message(painter, QRectF(self.rect()).adjusted(0, top, 0, 0))
            return
        self._grid = self._layout_grid(top)
        painter.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, False)
        painter.drawImage(self._grid, self._image)
        self._draw_cell_gaps(painter)
        self._draw_row_labels(painter)
        self._draw_column_labels(painter)
        self._draw_colorbar(painter)
        self._draw_hover(painter)
        self._draw_y_label(painter)
        self._draw_x_label(painter, self._grid)

    def _draw_cell_gaps(self, painter: QPainter) -> None:
        """Thin gaps between big cells, wider ones between row groups."""
        rows, columns = self._values.shape
        gap_colour = self.palette().color(QPalette.ColorRole.Base)
        height, width = self._grid.height() / rows, self._grid.width() / columns
        painter.setPen(QPen(gap_colour, 1))
        if height >= 10:
            for row in range(1, rows):
                y = self._grid.top() + row * height
                painter.drawLine(QPointF(self._grid.left(), y), QPointF(self._grid.right(), y))
        if width >= 10:
            for column in range(1, columns):
                x = self._grid.left() + column * width
                painter.drawLine(QPointF(x, self._grid.top()), QPointF(x, self._grid.bottom()))
        separator = QColor(self._text_colour())
        separator.setAlphaF(0.45)
        painter.setPen(QPen(separator, 1))
        for _, start in self._groups:
            if 0 < start < rows:
                y = self._grid.top() + start * height
                painter.drawLine(QPointF(self._grid.left(), y), QPointF(self._grid.right(), y))
        painter.setPen(QPen(self._grid_colour(), 1))
        painter.setBrush(Qt.BrushStyle.NoBrush)
        painter.drawRect(self._grid)

    def _draw_row_labels(self, painter: QPainter) -> None:
        painter.setFont(self._small_font())
        metrics = QFontMetricsF(painter.font())
        rows = self._values.shape[0]
        height = self._grid.height() / rows
        step = max(1, math.ceil(metrics.height() * 0.95 / height))
        painter.setPen(self._text_colour())
        right = self._grid.left() - _TICK
        starts = [start for _, start in self._groups if 0 <= start < rows] or [0]
        ends = [*starts[1:], rows]
        # Thinned labels start again in each group, so every group shows the same rows.
        # A label is left out where it would crowd the next group's first one.
        shown = [
            row
            for a, b in zip(starts, ends, strict=True)
            for row in range(a, max(a + 1, b - step + 1), step)
        ]
        for row in shown:
            y = self._grid.top() + (row + 0.5) * height
            box = QRectF(0, y - metrics.height() / 2, right, metrics.height())
            painter.drawText(
                box,
                Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter,
                self._row_labels[row],
            )
        self._draw_group_labels(painter, metrics, height)

    def _draw_group_labels(self, painter: QPainter, metrics: QFontMetricsF, height: float) -> None:
        if not self._groups:
            return
        rows = self._values.shape[0]
        label_right = (
            self._grid.left()
            - _TICK
            - 6
            - max((metrics.horizontalAdvance(t) for t in self._row_labels), default=0)
        )
        starts = [start for _, start in self._groups] + [rows]
        bold = QFont(painter.font())
        bold.setBold(True)
        painter.setFont(bold)
        for (label, start), end in zip(self._groups, starts[1:], strict=True):
            top, bottom = self._grid.top() + start * height, self._grid.top() + end * height
            painter.setPen(QPen(self._grid_colour(), 1))
            painter.drawLine(
                QPointF(label_right + 3, top + 2), QPointF(label_right + 3, bottom - 2)
            )
            if bottom - top >= metrics.height():
                painter.setPen(self._text_colour())
                box = QRectF(0, top, label_right - 2, bottom - top)
                painter.drawText(
                    box, Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter, label
                )
        painter.setFont(self._small_font())

    def _draw_column_labels(self, painter: QPainter) -> None:
        painter.setFont(self._small_font())
        metrics = QFontMetricsF(painter.font())
        columns = self._values.shape[1]
        width = self._grid.width() / columns
        widest = max(metrics.horizontalAdvance(t) for t in self._column_labels) + 8
        step = _nice_stride(widest / width)
        painter.setPen(self._muted_colour())
        for column in range(0, columns, step):
            x = self._grid.left() + (column + 0.5) * width
            painter.drawLine(
                QPointF(x, self._grid.bottom()), QPointF(x, self._grid.bottom() + _TICK - 1)
            )
            label = self._column_labels[column]
            half = metrics.horizontalAdvance(label) / 2
            painter.drawText(
                QPointF(x - half, self._grid.bottom() + _TICK + metrics.ascent()), label
            )

    def _draw_colorbar(self, painter: QPainter) -> None:
        bar = QRectF(
            self._grid.right() + _BAR_GAP, self._grid.top(), _BAR_WIDTH, self._grid.height()
        )
        steps = np.linspace(self._range[1], self._range[0], max(2, int(bar.height())))
        rgb = np.ascontiguousarray(colormap_rgb(steps[:, None], *self._range, self._colormap))
        image = QImage(rgb.tobytes(), 1, len(steps), 3, QImage.Format.Format_RGB888).copy()
        painter.drawImage(bar, image)
        painter.setPen(QPen(self._grid_colour(), 1))
        painter.drawRect(bar)
        painter.setFont(self._small_font())
        metrics = QFontMetricsF(painter.font())
        ticks = self._colorbar_ticks()
        step = float(ticks[1] - ticks[0]) if len(ticks) > 1 else 1.0
        scale = _Scale(*self._range, bar.bottom(), bar.top())
        painter.setPen(self._muted_colour())
        for value in ticks:
            y = scale(value)
            painter.drawLine(QPointF(bar.right(), y), QPointF(bar.right() + _TICK - 1, y))
            painter.drawText(
                QPointF(bar.right() + _TICK + 1, y + metrics.ascent() / 2 - 1),
                format_tick(value, step),
            )
        if self._colorbar_label:
            left = bar.right() + _TICK + 2 + self._colorbar_text_width(metrics) + 4
            _draw_upright_text(painter, self._colorbar_label, left + metrics.ascent(), bar)

    def _draw_hover(self, painter: QPainter) -> None:
        if self._hover is None:
            return
        painter.setPen(QPen(self._text_colour(), 1.5))
        painter.setBrush(Qt.BrushStyle.NoBrush)
        painter.drawRect(self.cell_rect(*self._hover).adjusted(0.5, 0.5, -0.5, -0.5))

    def _draw_y_label(self, painter: QPainter) -> None:
        if not self._y_label:
            return
        painter.setFont(self._small_font())
        painter.setPen(self._muted_colour())
        ascent = QFontMetricsF(painter.font()).ascent()
        _draw_upright_text(painter, self._y_label, _PAD + ascent, self._grid)

    # Mouse ------------------------------------------------------------------------------------

    def _tooltip_at(self, pos: QPointF) -> str:
        cell = self.cell_at(pos)
        if cell is None:
            return ""
        row, column = cell
        value = _format_value(self._values[row, column], self._value_format)
        group = next((label for label, start in reversed(self._groups) if start <= row), "")
        name = f"{group} {self._row_labels[row]}".strip()
        return f"{name} · {self._column_names[column]}: {value}"

    def mouseMoveEvent(self, event: QMouseEvent) -> None:
        cell = self.cell_at(event.position())
        if cell != self._hover:
            self._hover = cell
            self.update()
        super().mouseMoveEvent(event)

    def leaveEvent(self, event: QEvent) -> None:
        if self._hover is not None:
            self._hover = None
            self.update()
        super().leaveEvent(event)

    def mousePressEvent(self, event: QMouseEvent) -> None:
        left = event.button() == Qt.MouseButton.LeftButton
        cell = self.cell_at(event.position()) if left else None
        if cell is None:
            super().mousePressEvent(event)
            return
        event.accept()
        self.cellClicked.emit(*cell)


def _labels(labels: Sequence[str] | None, count: int, kind: str) -> list[str]:
    if labels is None:
        return [str(i) for i in range(count)]
    labels = [str(label) for label in labels]
    if len(labels) != count:
        raise ValueError(f"{len(labels)} {kind} labels for {count} {kind}s")
    return labels


def _nice_stride(minimum: float) -> int:
    """The smallest of 1, 2, 5, 10, 20, 50, ... that is at least ``minimum``."""
    exponent = 0
    while True:
        for mantissa in (1, 2, 5):
            if mantissa * 10**exponent >= minimum:
                return mantissa * 10**exponent
        exponent += 1
