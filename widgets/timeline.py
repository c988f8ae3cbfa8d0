"""The session's common timeline, drawn like a DAW's: ruler, piano roll, audio lanes, markers.

:class:`Timeline` shows, against common time (``t = f / fps``):

- a ruler in seconds (top row) and frames (bottom row);
- a piano-roll lane of the MIDI notes, moved onto the common timeline by the MIDI offset
  (``t = tau + midi_offset_s``), pitch upwards within the notes' range;
- one thin lane per camera with its audio onset envelope, mapped from the camera's clock
  (``t = t_camera - offset_frames / fps``);
- marker lanes (rejected detections, IK corrections, ...) drawn as density strips, so that
  clusters stand out at any zoom;
- the playhead. Pressing or dragging on any lane asks for that frame
  (:attr:`Timeline.frameRequested`); the owner answers with :meth:`Timeline.set_frame`.

The wheel zooms around the cursor (with or without Ctrl), Shift+wheel or a horizontal wheel
scrolls, the middle button pans, F fits everything, Left/Right/Home/End ask for frames. The view
pages along when the playhead leaves it (during playback).

Everything but the playhead is painted once into a pixmap, redrawn only when the data, the view
or the size change; moving the playhead repaints two narrow strips.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PySide6.QtCore import QLineF, QPointF, QRect, QRectF, QSize, Qt, Signal
from PySide6.QtGui import (
    QColor,
    QFont,
    QFontMetricsF,
    QKeyEvent,
    QMouseEvent,
    QPainter,
    QPaintEvent,
    QPen,
    QPixmap,
    QPolygonF,
    QResizeEvent,
    QWheelEvent,
)
from PySide6.QtWidgets import QScrollBar, QWidget

from pipeline.core.midi import Notes
from pipeline.core.piano import is_black_pitch, pitch_name
from widgets import palette

__all__ = [
    "Timeline",
    "column_density",
    "column_maxima",
    "format_time",
    "marker_levels",
    "nice_step",
]

GUTTER_W = 112
RULER_H = 36
NOTES_MIN_H = 72
ENVELOPE_LANE_H = 24
MARKER_LANE_H = 18
LANE_GAP = 1
RIGHT_MARGIN = 8
#: Most pixels one frame may span when zoomed in.
MAX_PX_PER_FRAME = 48.0
#: Fit-all leaves this share of the span free on each side.
FIT_MARGIN = 0.01
#: When the playhead leaves the view, the view pages so that it sits this far in (share).
PAGE_LEAD = 0.05

BACKGROUND = QColor("#16181c")
GUTTER = QColor("#191b1f")
GUTTER_TEXT = QColor("#c9ced6")
GUTTER_DIM = QColor("#7d8590")
RULER = QColor("#2a2e35")
RULER_TICK = QColor("#7d8590")
RULER_TEXT = QColor("#d5dae1")
LANE = QColor("#24282e")
LANE_ALT = QColor("#202328")
GRID = QColor(255, 255, 255, 18)
OUT_OF_RANGE = QColor(0, 0, 0, 70)
PLAYHEAD = QColor("#ffd24a")
PLAYHEAD_TEXT = QColor("#1d2025")
ENVELOPE = QColor("#4fc3a1")
NOTE_DEFAULT = QColor("#6fa8e8")
#: Notes coloured by hand: 0 = left, 1 = right (the contract's hand order).
HAND_COLORS = tuple(QColor(color) for color in palette.HAND_COLORS)
#: Notes coloured by MIDI track or channel when the file has several.
GROUP_COLORS = tuple(
    QColor(c) for c in ("#6fa8e8", "#f0875a", "#8fd16a", "#c490e4", "#e8c65a", "#5ad1d1")
)
#: The height of a dense marker lane's typical column (see :func:`marker_levels`).
DENSE_FLOOR = 0.2
MARKER_COLORS = tuple(QColor(c) for c in ("#e5534b", "#b083f0", "#e8a23c", "#57ab5a", "#39c5cf"))

#: Ruler steps (s) and frame steps to choose from, finest first.
TIME_STEPS_S = (
    0.01,
    0.02,
    0.05,
    0.1,
    0.2,
    0.5,
    1.0,
    2.0,
    5.0,
    10.0,
    15.0,
    30.0,
    60.0,
    120.0,
    300.0,
    600.0,
    900.0,
    1800.0,
    3600.0,
)
FRAME_STEPS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000)
MIN_TIME_LABEL_PX = 80.0
MIN_FRAME_LABEL_PX = 44.0


# --------------------------------------------------------------------------------------------
# Pure helpers (no widget state): binning data into pixel columns, choosing ruler steps.


def nice_step(min_step: float, steps: tuple[float, ...]) -> float:
    """The first of ``steps`` that is at least ``min_step`` (the last when none is)."""
    for step in steps:
        if step >= min_step:
            return step
    return steps[-1]


def format_time(seconds: float, step_s: float) -> str:
    """``m:ss`` with as many decimals as ``step_s`` needs: 65.2 s at a 0.1 s step -> ``1:05.2``."""
    decimals = 0 if step_s >= 1 else min(3, math.ceil(-math.log10(step_s) - 1e-9))
    sign = "-" if seconds < -1e-9 else ""
    seconds = abs(seconds)
    minutes = int(seconds // 60)
    rest = seconds - 60 * minutes
    width = 2 if decimals == 0 else 3 + decimals
    text = f"{minutes}:{rest:0{width}.{decimals}f}"
    if text.endswith(":60" if decimals == 0 else ":60." + "0" * decimals):
        text = f"{minutes + 1}:{0:0{width}.{decimals}f}"  # 59.96 rounded up to the next minute
    return sign + text


def column_maxima(
    values: NDArray[np.float32], rate_hz: float, start_s: float, t0_s: float, dt_s: float, n: int
) -> NDArray[np.float64]:
    """Largest sample of a regularly sampled signal in each of ``n`` pixel columns.

    Parameters
    ----------
    values
        (m,) samples; sample ``i`` is at time ``start_s + i / rate_hz`` (s).
    rate_hz
        Samples per second.
    start_s
        Time of sample 0 (s).
    t0_s, dt_s
        Column ``c`` covers ``[t0_s + c * dt_s, t0_s + (c + 1) * dt_s)`` (s).
    n
        Number of columns.

    Returns
    -------
    (n,) float64
        The maximum of the samples in each column; where a column holds none (zoomed in), the
        signal interpolated at its centre; NaN for columns outside the signal.
    """
    out = np.full(max(n, 0), np.nan)
    m = len(values)
    if m == 0 or n <= 0:
        return out
    edges = (t0_s + dt_s * np.arange(n + 1) - start_s) * rate_hz  # in samples
    index = np.clip(np.ceil(edges), 0, m).astype(np.int64)
    low, high = index[:-1], index[1:]  # column c holds samples low[c] .. high[c] - 1
    filled = high > low
    if filled.any():
        # Filled columns tile the samples between them (empty ones hold none), so reduceat over
        # their first samples takes each one's own maximum.
        signal = values[: high[filled][-1]].astype(np.float64)
        out[filled] = np.maximum.reduceat(signal, low[filled])
    centre = 0.5 * (edges[:-1] + edges[1:])
    between = ~filled & (centre >= 0) & (centre <= m - 1)
    out[between] = np.interp(centre[between], np.arange(m), values)
    return out


def column_density(
    times_s: NDArray[np.float64], weights: NDArray[np.float64], t0_s: float, dt_s: float, n: int
) -> NDArray[np.float64]:
    """Sum of the weights of the events in each of ``n`` pixel columns.

    Parameters
    ----------
    times_s, weights
        (k,) event times (s) and their weights.
    t0_s, dt_s
        Column ``c`` covers ``[t0_s + c * dt_s, t0_s + (c + 1) * dt_s)`` (s).
    n
        Number of columns.

    Returns
    -------
    (n,) float64
    """
    if n <= 0:
        return np.zeros(0)
    column = np.floor((times_s - t0_s) / dt_s).astype(np.int64)
    keep = (column >= 0) & (column < n)
    return np.bincount(column[keep], weights=weights[keep], minlength=n).astype(np.float64)


def marker_levels(density: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n,) heights in [0, 1] of a marker lane's columns from their ``density`` (n,).

    A sparse lane (markers in at most half of the columns) goes by the square root of the
    density, so that single markers stay visible next to dense clusters. A dense lane, such as
    the rejections of a session that rejects a few detections in every frame, would then be a
    solid bar: there the columns rise by how far they exceed the lane's median, above a low
    floor, so that the frames with unusually many markers stand out.
    """
    occupied = density > 0
    levels = np.zeros_like(density, dtype=np.float64)
    if not occupied.any():
        return levels
    peak = density.max()
    if occupied.mean() <= 0.5:
        levels[occupied] = np.sqrt(density[occupied] / peak)
        return levels
    typical = np.median(density[occupied])
    excess = np.clip((density - typical) / max(peak - typical, 1e-12), 0.0, 1.0)
    levels[occupied] = DENSE_FLOOR + (1.0 - DENSE_FLOOR) * excess[occupied]
    return levels


# --------------------------------------------------------------------------------------------
# The lanes' data


@dataclass(frozen=True)
class _Envelope:
    values: NDArray[np.float32]  # (m,) scaled so that the loud onsets reach about 1
    rate_hz: float
    offset_frames: float


@dataclass(frozen=True)
class _Markers:
    frames: NDArray[np.int64]  # (n,)
    weights: NDArray[np.float64]  # (n,)
    color: QColor


@dataclass(frozen=True)
class _Layout:
    ruler: QRectF
    notes: QRectF
    envelopes: tuple[tuple[str, QRectF], ...]
    markers: tuple[tuple[str, QRectF], ...]
    bottom: float  # below the last lane


class Timeline(QWidget):
    """A DAW-like view of the common timeline with a playhead that the user scrubs.

    Parameters
    ----------
    frame_count
        Frames of the common timeline.
    fps
        Its frames per second.
    parent
        The parent widget.

    Signals
    -------
    frameRequested(int)
        The user pressed, dragged or stepped to this frame (clamped to the timeline). The
        playhead moves only when the owner calls :meth:`set_frame`.
    viewChanged(float, float)
        The visible window changed: its start and end (s of common time).
    """

    frameRequested = Signal(int)
    viewChanged = Signal(float, float)

    def __init__(
        self, frame_count: int = 0, fps: float = 59.94, parent: QWidget | None = None
    ) -> None:
        super().__init__(parent)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setMouseTracking(False)
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent)
        self._frame_count = 0
        self._fps = 59.94
        self._frame = 0
        self._notes = Notes.empty()
        self._note_groups = np.zeros(0, np.int64)
        self._group_colors: tuple[QColor, ...] = (NOTE_DEFAULT,)
        self._midi_offset_s = 0.0
        self._envelopes: dict[str, _Envelope] = {}
        self._markers: dict[str, _Markers] = {}
        self._view_start_s = 0.0
        self._px_per_s = 50.0
        self._auto_fit = True  # refit as data arrives, until the user zooms or scrolls
        self._follow = True
        self._cache: QPixmap | None = None
        self._drag: str | None = None  # "seek" or "pan"
        self._last_requested: int | None = None
        self._pan_anchor = (0.0, 0.0)  # (x at press, view start at press)
        self._scrollbar = QScrollBar(Qt.Orientation.Horizontal, self)
        self._scrollbar.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self._scrollbar.valueChanged.connect(self._scrolled)
        self._syncing_scrollbar = False
        self._font = QFont(self.font())
        self._font.setPointSizeF(max(7.0, self._font.pointSizeF() * 0.85))
        self._small_font = QFont(self._font)
        self._small_font.setPointSizeF(self._font.pointSizeF() * 0.9)
        self.set_timeline(frame_count, fps)

    # ---------------------------------------------------------------------------------------
    # The model

    def set_timeline(self, frame_count: int, fps: float) -> None:
        """Set the common timeline's length (frames) and rate (frames per second)."""
        if frame_count < 0:
            raise ValueError(f"frame_count must be >= 0, got {frame_count}")
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be finite and > 0, got {fps}")
        self._frame_count = int(frame_count)
        self._fps = float(fps)
        self._frame = min(self._frame, max(self._frame_count - 1, 0))
        self._data_changed()

    def set_frame(self, frame: int) -> None:
        """Move the playhead to ``frame`` (clamped) without emitting; pages the view to it."""
        frame = min(max(int(frame), 0), max(self._frame_count - 1, 0))
        if frame == self._frame:
            return
        old_x = self.frame_to_x(self._frame)
        self._frame = frame
        if self._follow and not self._drag and self._page_to(frame / self._fps):
            return
        self._update_playhead(old_x)
        self._update_playhead(self.frame_to_x(frame))

    def set_notes(self, notes: Notes | None, hand: ArrayLike | None = None) -> None:
        """Show ``notes`` (MIDI time) in the piano-roll lane.

        Parameters
        ----------
        notes
            In seconds of MIDI time; :meth:`set_midi_offset` puts them on the common timeline.
            ``None`` clears the lane.
        hand
            ``(n,)`` int, 0 = left, 1 = right, -1 = unknown, colouring each note by hand.
            Without it, notes are coloured by track (or channel) when there are several.

        Raises
        ------
        ValueError
            When ``hand`` is not ``(n,)`` or holds values other than -1, 0, 1.
        """
        notes = Notes.empty() if notes is None else notes
        if hand is not None:
            groups = np.asarray(hand)
            if groups.shape != (len(notes),):
                raise ValueError(f"hand must have shape ({len(notes)},), got {groups.shape}")
            if not np.isin(groups, (-1, 0, 1)).all():
                raise ValueError("hand values must be -1 (unknown), 0 (left) or 1 (right)")
            groups = groups.astype(np.int64)
            colors: tuple[QColor, ...] = (*HAND_COLORS, NOTE_DEFAULT)  # -1 indexes the last
        else:
            groups, colors = _groups_of(notes)
        self._notes = notes
        self._note_groups = groups
        self._group_colors = colors
        self._data_changed()

    def set_midi_offset(self, seconds: float) -> None:
        """Place the notes at common time ``tau + seconds`` (the session's ``midi_offset_s``)."""
        if not math.isfinite(seconds):
            raise ValueError(f"midi offset must be finite, got {seconds}")
        self._midi_offset_s = float(seconds)
        self._data_changed()

    def set_envelopes(self, envelopes: Mapping[str, tuple[ArrayLike, float, float]] | None) -> None:
        """Show one lane per camera with its audio onset envelope, in the mapping's order.

        Parameters
        ----------
        envelopes
            ``{camera: (envelope, rate_hz, offset_frames)}``: envelope ``(m,)`` float, sample
            ``i`` at ``i / rate_hz`` seconds on the camera's clock; the camera's offset
            (frames) maps it to common time ``i / rate_hz - offset_frames / fps``.

        Raises
        ------
        ValueError
            When an envelope is not 1-D or not finite, or a rate or offset is not a finite
            number (a rate must be > 0).
        """
        lanes = {}
        for camera, (values, rate_hz, offset_frames) in (envelopes or {}).items():
            lanes[str(camera)] = _checked_envelope(camera, values, rate_hz, offset_frames)
        self._envelopes = lanes
        self._data_changed()

    def set_camera_offsets(self, offsets: Mapping[str, float]) -> None:
        """Move the envelope lanes of the cameras named in ``offsets`` (frames)."""
        for camera, offset in offsets.items():
            lane = self._envelopes.get(camera)
            if lane is None:
                continue
            if not math.isfinite(offset):
                raise ValueError(f"{camera}: offset must be finite, got {offset}")
            self._envelopes[camera] = _Envelope(lane.values, lane.rate_hz, float(offset))
        self._data_changed()

    def set_markers(
        self,
        name: str,
        frames: ArrayLike,
        weights: ArrayLike | None = None,
        color: QColor | str | None = None,
    ) -> None:
        """Show (or replace) the marker lane ``name``, e.g. ``"rejections"``.

        Parameters
        ----------
        name
            The lane's label; lanes appear in the order they were first set.
        frames
            ``(n,)`` int common frames of the markers (repeats add up).
        weights
            ``(n,)`` non-negative weights (default 1 each): a marker's share of the density.
        color
            The lane's colour (default: one of :data:`MARKER_COLORS`).

        Raises
        ------
        ValueError
            When ``frames`` is not 1-D integers, or ``weights`` is not ``(n,)`` finite and >= 0.
        """
        frames_a, weights_a = _checked_markers(name, frames, weights)
        if color is None:
            old = self._markers.get(name)
            color = old.color if old else MARKER_COLORS[len(self._markers) % len(MARKER_COLORS)]
        self._markers[name] = _Markers(frames_a, weights_a, QColor(color))
        self._data_changed()

    def remove_markers(self, name: str) -> None:
        """Remove the marker lane ``name`` (nothing happens when there is none)."""
        if self._markers.pop(name, None) is not None:
            self._data_changed()

    # ---------------------------------------------------------------------------------------
    # Reading back

    @property
    def frame(self) -> int:
        """The playhead's frame."""
        return self._frame

    @property
    def frame_count(self) -> int:
        return self._frame_count

    @property
    def fps(self) -> float:
        return self._fps

    @property
    def midi_offset_s(self) -> float:
        return self._midi_offset_s

    def envelope_cameras(self) -> list[str]:
        """The cameras with an envelope lane, top to bottom."""
        return list(self._envelopes)

    def marker_names(self) -> list[str]:
        """The marker lanes, top to bottom."""
        return list(self._markers)

    def visible_range(self) -> tuple[float, float]:
        """Start and end of the visible window (s of common time)."""
        return self._view_start_s, self._view_start_s + self._plot_width() / self._px_per_s

    @property
    def follow_playhead(self) -> bool:
        """Whether the view pages along when the playhead leaves it (default True)."""
        return self._follow

    def set_follow_playhead(self, follow: bool) -> None:
        self._follow = bool(follow)

    # ---------------------------------------------------------------------------------------
    # Geometry: common time <-> widget x

    @property
    def plot_left(self) -> float:
        """x of the plot's left edge (right of the lane labels)."""
        return float(GUTTER_W)

    def time_to_x(self, t_s: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
        """Widget x of common time ``t_s`` (s); works on arrays."""
        return self.plot_left + (t_s - self._view_start_s) * self._px_per_s

    def x_to_time(self, x: float) -> float:
        """Common time (s) at widget x."""
        return self._view_start_s + (x - self.plot_left) / self._px_per_s

    def frame_to_x(self, frame: float) -> float:
        """Widget x of common frame ``frame``."""
        return float(self.time_to_x(frame / self._fps))

    def x_to_frame(self, x: float) -> int:
        """The common frame nearest widget x, clamped to the timeline."""
        frame = round(self.x_to_time(x) * self._fps)
        return min(max(frame, 0), max(self._frame_count - 1, 0))

    def note_time_s(self, midi_time_s: float | NDArray[np.float64]) -> float | NDArray:
        """Common time (s) at which a note ``midi_time_s`` into the MIDI file is drawn."""
        return midi_time_s + self._midi_offset_s

    def envelope_time_s(self, camera: str, camera_time_s: float | NDArray) -> float | NDArray:
        """Common time (s) of ``camera_time_s`` on ``camera``'s clock, as its lane draws it."""
        return camera_time_s - self._envelopes[camera].offset_frames / self._fps

    def pitch_range(self) -> tuple[int, int]:
        """Lowest and highest pitch of the piano-roll lane (the notes' range, padded)."""
        if not len(self._notes):
            return 57, 72
        low, high = int(self._notes.pitch.min()), int(self._notes.pitch.max())
        return max(low - 1, 0), min(high + 1, 127)

    def pitch_to_y(self, pitch: float) -> float:
        """Widget y of the centre of ``pitch``'s row in the piano-roll lane."""
        rect = self._layout().notes
        low, high = self.pitch_range()
        row_h = rect.height() / (high - low + 1)
        return rect.bottom() - (pitch - low + 0.5) * row_h

    def lane_rect(self, kind: str, name: str | None = None) -> QRectF:
        """Where a lane is drawn (widget coordinates, the label gutter included).

        Parameters
        ----------
        kind
            ``"ruler"``, ``"notes"``, ``"envelope"`` or ``"markers"``.
        name
            The camera (``"envelope"``) or marker lane (``"markers"``).

        Raises
        ------
        KeyError
            For an unknown kind or name.
        """
        layout = self._layout()
        if kind in ("ruler", "notes"):
            return QRectF(getattr(layout, kind))
        lanes = {"envelope": layout.envelopes, "markers": layout.markers}[kind]
        return QRectF(dict(lanes)[name])

    # ---------------------------------------------------------------------------------------
    # The view

    def set_view(self, start_s: float, end_s: float) -> None:
        """Show common time ``start_s .. end_s`` (clamped to the zoom and scroll limits)."""
        if not (math.isfinite(start_s) and math.isfinite(end_s)) or end_s <= start_s:
            raise ValueError(f"bad view {start_s} .. {end_s}")
        self._auto_fit = False
        self._set_view(start_s, self._plot_width() / (end_s - start_s))

    def zoom(self, factor: float, anchor_x: float | None = None) -> None:
        """Zoom in by ``factor`` (< 1 zooms out), keeping the time under ``anchor_x`` still."""
        x = self.plot_left + self._plot_width() / 2 if anchor_x is None else anchor_x
        anchor_t = self.x_to_time(x)
        px_per_s = self._clamped_scale(self._px_per_s * factor)
        self._auto_fit = False
        self._set_view(anchor_t - (x - self.plot_left) / px_per_s, px_per_s)

    def scroll_by(self, seconds: float) -> None:
        """Scroll the view by ``seconds`` (positive: later)."""
        self._auto_fit = False
        self._set_view(self._view_start_s + seconds, self._px_per_s)

    def fit_all(self) -> None:
        """Show the whole timeline and all data; later data changes refit until the next zoom."""
        self._auto_fit = True
        low, high = self._extent()
        margin = FIT_MARGIN * (high - low)
        self._set_view(low - margin, self._plot_width() / (high - low + 2 * margin))

    # ---------------------------------------------------------------------------------------
    # Qt events

    def sizeHint(self) -> QSize:
        height = RULER_H + 120 + (ENVELOPE_LANE_H + LANE_GAP) * len(self._envelopes)
        height += (MARKER_LANE_H + LANE_GAP) * len(self._markers)
        return QSize(960, height + self._scrollbar.sizeHint().height() + 2)

    def minimumSizeHint(self) -> QSize:
        return QSize(GUTTER_W + 120, RULER_H + NOTES_MIN_H + self._scrollbar.sizeHint().height())

    def resizeEvent(self, event: QResizeEvent) -> None:
        bar_h = self._scrollbar.sizeHint().height()
        self._scrollbar.setGeometry(
            GUTTER_W, self.height() - bar_h, max(self.width() - GUTTER_W, 0), bar_h
        )
        if self._auto_fit:
            self.fit_all()
        else:
            self._set_view(self._view_start_s, self._px_per_s)
        self._invalidate()
        super().resizeEvent(event)

    def paintEvent(self, event: QPaintEvent) -> None:
        ratio = self.devicePixelRatioF()
        if self._cache is None or self._cache.devicePixelRatioF() != ratio:
            self._cache = self._render_static(ratio)
        painter = QPainter(self)
        rect = event.rect()
        source = QRectF(
            rect.x() * ratio, rect.y() * ratio, rect.width() * ratio, rect.height() * ratio
        )
        painter.drawPixmap(QRectF(rect), self._cache, source)
        self._paint_playhead(painter)
        painter.end()

    def mousePressEvent(self, event: QMouseEvent) -> None:
        x, y = event.position().x(), event.position().y()
        if y >= self._layout().bottom:
            return super().mousePressEvent(event)
        if event.button() == Qt.MouseButton.MiddleButton:
            self._drag = "pan"
            self._pan_anchor = (x, self._view_start_s)
        elif event.button() == Qt.MouseButton.LeftButton and x >= self.plot_left:
            self._drag = "seek"
            self._last_requested = None
            self._request(self.x_to_frame(x))
        else:
            return super().mousePressEvent(event)
        event.accept()

    def mouseMoveEvent(self, event: QMouseEvent) -> None:
        x = event.position().x()
        if self._drag == "seek":
            x = min(max(x, self.plot_left), self.plot_left + self._plot_width())
            self._request(self.x_to_frame(x))
        elif self._drag == "pan":
            press_x, start_s = self._pan_anchor
            self._auto_fit = False
            self._set_view(start_s - (x - press_x) / self._px_per_s, self._px_per_s)
        else:
            return super().mouseMoveEvent(event)
        event.accept()

    def mouseReleaseEvent(self, event: QMouseEvent) -> None:
        if self._drag is None:
            return super().mouseReleaseEvent(event)
        self._drag = None
        event.accept()

    def wheelEvent(self, event: QWheelEvent) -> None:
        delta = event.angleDelta()
        modifiers = event.modifiers()
        horizontal = delta.x() if delta.x() else 0
        if modifiers & Qt.KeyboardModifier.ShiftModifier and not horizontal:
            horizontal = delta.y()
        span_s = self._plot_width() / self._px_per_s
        if horizontal:
            self.scroll_by(-horizontal / 120.0 * 0.1 * span_s)
        elif delta.y():
            self.zoom(2.0 ** (delta.y() / 240.0), event.position().x())
        event.accept()

    def keyPressEvent(self, event: QKeyEvent) -> None:
        key = event.key()
        shift = event.modifiers() & Qt.KeyboardModifier.ShiftModifier
        step = round(self._fps) if shift else 1  # Shift: about one second
        moves = {
            Qt.Key.Key_Left: self._frame - step,
            Qt.Key.Key_Right: self._frame + step,
            Qt.Key.Key_Home: 0,
            Qt.Key.Key_End: self._frame_count - 1,
        }
        if key in moves:
            self._last_requested = None
            self._request(moves[key])
        elif key == Qt.Key.Key_F:
            self.fit_all()
        elif key in (Qt.Key.Key_Plus, Qt.Key.Key_Equal):
            self.zoom(1.5, self.frame_to_x(self._frame))
        elif key == Qt.Key.Key_Minus:
            self.zoom(1 / 1.5, self.frame_to_x(self._frame))
        else:
            return super().keyPressEvent(event)
        event.accept()

    # ---------------------------------------------------------------------------------------
    # View state

    def _plot_width(self) -> float:
        return max(self.width() - GUTTER_W - RIGHT_MARGIN, 1)

    def _extent(self) -> tuple[float, float]:
        """Common time span of the timeline and of everything drawn on it (s)."""
        low, high = 0.0, self._frame_count / self._fps
        if len(self._notes):
            low = min(low, float(self._notes.onset_s.min()) + self._midi_offset_s)
            high = max(high, self._notes.end_s + self._midi_offset_s)
        for lane in self._envelopes.values():
            start = -lane.offset_frames / self._fps
            low = min(low, start)
            high = max(high, start + len(lane.values) / lane.rate_hz)
        if high - low < 1.0 / self._fps:
            high = low + 10.0
        return low, high

    def _clamped_scale(self, px_per_s: float) -> float:
        low, high = self._extent()
        fit = self._plot_width() / ((high - low) * (1 + 2 * FIT_MARGIN))
        return min(max(px_per_s, fit), MAX_PX_PER_FRAME * self._fps)

    def _set_view(self, start_s: float, px_per_s: float) -> None:
        px_per_s = self._clamped_scale(px_per_s)
        low, high = self._extent()
        margin = FIT_MARGIN * (high - low)
        span = self._plot_width() / px_per_s
        start_s = min(max(start_s, low - margin), max(high + margin - span, low - margin))
        if (start_s, px_per_s) == (self._view_start_s, self._px_per_s):
            self._sync_scrollbar()
            return
        self._view_start_s, self._px_per_s = start_s, px_per_s
        self._sync_scrollbar()
        self._invalidate()
        self.viewChanged.emit(*self.visible_range())

    def _page_to(self, t_s: float) -> bool:
        """Page the view so that ``t_s`` is visible; whether the view moved."""
        start, end = self.visible_range()
        if start <= t_s <= end:
            return False
        auto_fit = self._auto_fit
        self._set_view(t_s - PAGE_LEAD * (end - start), self._px_per_s)
        self._auto_fit = auto_fit
        return True

    def _sync_scrollbar(self) -> None:
        low, high = self._extent()
        margin = FIT_MARGIN * (high - low)
        span_ms = round(self._plot_width() / self._px_per_s * 1000)
        self._syncing_scrollbar = True
        self._scrollbar.setRange(
            round((low - margin) * 1000), max(round((high + margin) * 1000) - span_ms, 0)
        )
        self._scrollbar.setPageStep(span_ms)
        self._scrollbar.setSingleStep(max(span_ms // 20, 1))
        self._scrollbar.setValue(round(self._view_start_s * 1000))
        self._syncing_scrollbar = False

    def _scrolled(self, value_ms: int) -> None:
        if self._syncing_scrollbar:
            return
        self._auto_fit = False
        self._set_view(value_ms / 1000.0, self._px_per_s)

    def _data_changed(self) -> None:
        if self._auto_fit:
            self.fit_all()
        else:
            self._set_view(self._view_start_s, self._px_per_s)
        self._invalidate()
        self.updateGeometry()

    def _invalidate(self) -> None:
        self._cache = None
        self.update()

    def _request(self, frame: int) -> None:
        frame = min(max(int(frame), 0), max(self._frame_count - 1, 0))
        if self._frame_count and frame != self._last_requested:
            self._last_requested = frame
            self.frameRequested.emit(frame)

    def _update_playhead(self, x: float) -> None:
        xi = round(x)
        self.update(QRect(xi - 3, 0, 7, round(self._layout().bottom) + 1))
        self.update(QRect(xi - 60, 0, 121, RULER_H))

    # ---------------------------------------------------------------------------------------
    # Painting

    def _layout(self) -> _Layout:
        width = float(self.width())
        bottom = float(self.height() - self._scrollbar.sizeHint().height())
        fixed = (ENVELOPE_LANE_H + LANE_GAP) * len(self._envelopes)
        fixed += (MARKER_LANE_H + LANE_GAP) * len(self._markers)
        notes_h = max(bottom - RULER_H - LANE_GAP - fixed, NOTES_MIN_H)
        y = RULER_H + LANE_GAP
        notes = QRectF(0, y, width, notes_h)
        y += notes_h + LANE_GAP
        envelopes = []
        for camera in self._envelopes:
            envelopes.append((camera, QRectF(0, y, width, ENVELOPE_LANE_H)))
            y += ENVELOPE_LANE_H + LANE_GAP
        markers = []
        for name in self._markers:
            markers.append((name, QRectF(0, y, width, MARKER_LANE_H)))
            y += MARKER_LANE_H + LANE_GAP
        return _Layout(QRectF(0, 0, width, RULER_H), notes, tuple(envelopes), tuple(markers), y)

    def _render_static(self, ratio: float) -> QPixmap:
        pixmap = QPixmap(QSize(max(self.width(), 1), max(self.height(), 1)) * ratio)
        pixmap.setDevicePixelRatio(ratio)
        pixmap.fill(BACKGROUND)
        painter = QPainter(pixmap)
        painter.setFont(self._font)
        layout = self._layout()
        self._paint_ruler(painter, layout.ruler)
        self._paint_notes(painter, layout.notes)
        for camera, rect in layout.envelopes:
            self._paint_envelope(painter, rect, camera)
        for name, rect in layout.markers:
            self._paint_markers(painter, rect, name)
        self._paint_grid(painter, layout)
        self._paint_out_of_range(painter, layout)
        painter.fillRect(QRectF(0, 0, GUTTER_W, layout.bottom), GUTTER)
        self._paint_labels(painter, layout)
        painter.end()
        return pixmap

    def _plot_rect(self, rect: QRectF) -> QRectF:
        return QRectF(self.plot_left, rect.top(), self._plot_width(), rect.height())

    def _columns(self) -> tuple[float, float, int]:
        """Start time, width (s) and number of the plot's pixel columns."""
        return self._view_start_s, 1.0 / self._px_per_s, math.ceil(self._plot_width())

    def _paint_ruler(self, painter: QPainter, rect: QRectF) -> None:
        painter.fillRect(rect, RULER)
        painter.setPen(QPen(QColor(0, 0, 0, 90), 1))
        painter.drawLine(QPointF(0, rect.bottom()), QPointF(rect.right(), rect.bottom()))
        start, end = self.visible_range()
        mid = rect.top() + rect.height() * 0.5
        # Seconds in the upper half.
        step = nice_step(MIN_TIME_LABEL_PX / self._px_per_s, TIME_STEPS_S)
        painter.setFont(self._font)
        metrics = QFontMetricsF(self._font)
        for k in range(math.floor(start / step), math.ceil(end / step) + 1):
            x = float(self.time_to_x(k * step))
            painter.setPen(RULER_TICK)
            painter.drawLine(QPointF(x, rect.top() + 3), QPointF(x, mid))
            painter.setPen(RULER_TEXT)
            painter.drawText(
                QPointF(x + 3, rect.top() + metrics.ascent() + 1), format_time(k * step, step)
            )
            for minor in range(1, 5):
                xm = float(self.time_to_x((k + minor / 5) * step))
                painter.setPen(RULER_TICK)
                painter.drawLine(QPointF(xm, mid - 4), QPointF(xm, mid))
        # Frames in the lower half.
        px_per_frame = self._px_per_s / self._fps
        fstep = int(nice_step(MIN_FRAME_LABEL_PX / px_per_frame, FRAME_STEPS))
        painter.setFont(self._small_font)
        first, last = math.floor(start * self._fps / fstep), math.ceil(end * self._fps / fstep)
        for k in range(first, last + 1):
            x = self.frame_to_x(k * fstep)
            painter.setPen(RULER_TICK)
            painter.drawLine(QPointF(x, rect.bottom() - 6), QPointF(x, rect.bottom()))
            painter.setPen(GUTTER_DIM)
            painter.drawText(QPointF(x + 3, rect.bottom() - 3), str(k * fstep))
        if px_per_frame >= 4:
            painter.setPen(QColor(RULER_TICK.red(), RULER_TICK.green(), RULER_TICK.blue(), 110))
            f0, f1 = math.floor(start * self._fps), math.ceil(end * self._fps)
            for f in range(f0, f1 + 1):
                x = self.frame_to_x(f)
                painter.drawLine(QPointF(x, rect.bottom() - 3), QPointF(x, rect.bottom()))

    def _paint_grid(self, painter: QPainter, layout: _Layout) -> None:
        """Faint vertical lines at the ruler's labelled seconds, across the lanes."""
        start, end = self.visible_range()
        step = nice_step(MIN_TIME_LABEL_PX / self._px_per_s, TIME_STEPS_S)
        painter.setPen(QPen(GRID, 1))
        top = layout.notes.top()
        for k in range(math.floor(start / step), math.ceil(end / step) + 1):
            x = float(self.time_to_x(k * step))
            if x >= self.plot_left:
                painter.drawLine(QPointF(x, top), QPointF(x, layout.bottom - LANE_GAP))

    def _paint_out_of_range(self, painter: QPainter, layout: _Layout) -> None:
        """Shade the lanes before frame 0 and after the timeline's last frame."""
        top, bottom = layout.notes.top(), layout.bottom - LANE_GAP
        x0 = float(self.time_to_x(0.0))
        x1 = self.frame_to_x(self._frame_count - 1) if self._frame_count else x0
        right = self.plot_left + self._plot_width() + RIGHT_MARGIN
        if x0 > self.plot_left:
            painter.fillRect(
                QRectF(self.plot_left, top, x0 - self.plot_left, bottom - top), OUT_OF_RANGE
            )
        if x1 < right:
            left = max(x1, self.plot_left)
            painter.fillRect(QRectF(left, top, right - left, bottom - top), OUT_OF_RANGE)

    def _paint_notes(self, painter: QPainter, rect: QRectF) -> None:
        plot = self._plot_rect(rect)
        low, high = self.pitch_range()
        row_h = rect.height() / (high - low + 1)
        painter.fillRect(rect, LANE)
        for pitch in range(low, high + 1):
            if is_black_pitch(pitch):
                y = rect.bottom() - (pitch - low + 1) * row_h
                painter.fillRect(QRectF(rect.left(), y, rect.width(), row_h), LANE_ALT)
        if not len(self._notes):
            painter.setPen(GUTTER_DIM)
            painter.drawText(plot, Qt.AlignmentFlag.AlignCenter, "No MIDI notes")
            return
        start, end = self.visible_range()
        onset = self._notes.onset_s + self._midi_offset_s
        offset = self._notes.offset_s + self._midi_offset_s
        visible = np.flatnonzero((onset <= end) & (offset >= start))
        x0 = self.time_to_x(onset[visible])
        x1 = np.maximum(self.time_to_x(offset[visible]), x0 + 2.0)
        y = rect.bottom() - (self._notes.pitch[visible] - low + 1) * row_h
        groups = self._note_groups[visible]
        inset = min(1.0, row_h * 0.15)
        painter.save()
        painter.setClipRect(plot)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing, row_h > 4)
        for group in np.unique(groups):
            color = self._group_colors[int(group)]
            painter.setPen(QPen(color.darker(170), 1) if row_h > 5 else Qt.PenStyle.NoPen)
            painter.setBrush(color)
            chosen = np.flatnonzero(groups == group)
            rects = [
                QRectF(x0[i], y[i] + inset, x1[i] - x0[i], row_h - 2 * inset)
                for i in chosen.tolist()
            ]
            radius = min(2.0, row_h / 4)
            if radius >= 1:
                for r in rects:
                    painter.drawRoundedRect(r, radius, radius)
            else:
                painter.drawRects(rects)
        painter.restore()

    def _paint_envelope(self, painter: QPainter, rect: QRectF, camera: str) -> None:
        painter.fillRect(rect, LANE)
        lane = self._envelopes[camera]
        t0, dt, n = self._columns()
        peaks = column_maxima(lane.values, lane.rate_hz, -lane.offset_frames / self._fps, t0, dt, n)
        drawn = np.flatnonzero(np.isfinite(peaks))
        if not len(drawn):
            return
        base = rect.bottom() - 2
        height = rect.height() - 4
        xs = self.plot_left + drawn + 0.5
        ys = base - np.clip(peaks[drawn], 0, 1) * height
        xs_list, ys_list = xs.tolist(), ys.tolist()
        # One line per pixel column fills the area (much faster than filling a polygon).
        fill = QColor(ENVELOPE)
        fill.setAlpha(150)
        painter.save()
        painter.setClipRect(self._plot_rect(rect))
        painter.setPen(QPen(fill, 1))
        painter.drawLines([QLineF(x, base, x, y) for x, y in zip(xs_list, ys_list, strict=True)])
        painter.setPen(QPen(ENVELOPE.lighter(120), 1))
        painter.drawPolyline(
            QPolygonF([QPointF(x, y) for x, y in zip(xs_list, ys_list, strict=True)])
        )
        painter.restore()

    def _paint_markers(self, painter: QPainter, rect: QRectF, name: str) -> None:
        painter.fillRect(rect, LANE_ALT)
        markers = self._markers[name]
        if not len(markers.frames):
            return
        t0, dt, n = self._columns()
        density = column_density(markers.frames / self._fps, markers.weights, t0, dt, n)
        columns = np.flatnonzero(density > 0)
        if not len(columns):
            return
        level = marker_levels(density)[columns]
        height = rect.height() - 3
        painter.save()
        for bucket in range(1, 5):
            low, high = (bucket - 1) / 4, bucket / 4
            chosen = columns[(level > low) & (level <= high)]
            if not len(chosen):
                continue
            color = QColor(markers.color)
            color.setAlphaF(0.45 + 0.55 * high)
            painter.setPen(QPen(color, 1))
            h = max(height * high, 3.0)
            bottom = rect.bottom() - 1
            xs = (self.plot_left + chosen + 0.5).tolist()
            painter.drawLines([QLineF(x, bottom, x, bottom - h) for x in xs])
        painter.restore()

    def _paint_labels(self, painter: QPainter, layout: _Layout) -> None:
        metrics = QFontMetricsF(self._font)
        painter.setFont(self._font)
        painter.setPen(RULER_TEXT)
        painter.drawText(
            QRectF(8, 0, GUTTER_W - 12, RULER_H / 2 + 2), Qt.AlignmentFlag.AlignVCenter, "time"
        )
        painter.setPen(GUTTER_DIM)
        painter.setFont(self._small_font)
        painter.drawText(
            QRectF(8, RULER_H / 2, GUTTER_W - 12, RULER_H / 2),
            Qt.AlignmentFlag.AlignVCenter,
            "frame",
        )
        painter.setFont(self._font)
        self._paint_pitch_labels(painter, layout.notes)
        for camera, rect in layout.envelopes:
            self._gutter_label(painter, rect, camera, metrics)
        for name, rect in layout.markers:
            self._gutter_label(painter, rect, name, metrics, self._markers[name].color)
        painter.setPen(QPen(QColor(0, 0, 0, 120), 1))
        painter.drawLine(QPointF(GUTTER_W - 0.5, 0), QPointF(GUTTER_W - 0.5, layout.bottom))

    def _gutter_label(
        self,
        painter: QPainter,
        rect: QRectF,
        text: str,
        metrics: QFontMetricsF,
        swatch: QColor | None = None,
    ) -> None:
        left = 8.0
        if swatch is not None:
            painter.fillRect(QRectF(left, rect.center().y() - 4, 8, 8), swatch)
            left += 13
        painter.setPen(GUTTER_TEXT)
        box = QRectF(left, rect.top(), GUTTER_W - left - 6, rect.height())
        elided = metrics.elidedText(text, Qt.TextElideMode.ElideRight, box.width())
        painter.drawText(box, Qt.AlignmentFlag.AlignVCenter, elided)

    def _paint_pitch_labels(self, painter: QPainter, rect: QRectF) -> None:
        painter.setPen(GUTTER_TEXT)
        painter.drawText(
            QRectF(8, rect.top() + 4, GUTTER_W - 12, 16), Qt.AlignmentFlag.AlignLeft, "MIDI"
        )
        low, high = self.pitch_range()
        row_h = rect.height() / (high - low + 1)
        painter.setFont(self._small_font)
        painter.setPen(GUTTER_DIM)
        metrics = QFontMetricsF(self._small_font)
        # Label every C when rows are tall enough, else only the range's ends.
        every_c = row_h * 12 >= metrics.height() * 1.5
        labels = [p for p in range(low, high + 1) if p % 12 == 0] if every_c else []
        if not labels:
            labels = [low, high]
        for pitch in labels:
            y = rect.bottom() - (pitch - low + 0.5) * row_h
            if y - metrics.height() / 2 < rect.top() + 18:
                continue  # under the lane's title
            box = QRectF(8, y - metrics.height() / 2, GUTTER_W - 14, metrics.height())
            painter.drawText(
                box, Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter, pitch_name(pitch)
            )
        painter.setFont(self._font)

    def _paint_playhead(self, painter: QPainter) -> None:
        if not self._frame_count:
            return
        x = round(self.frame_to_x(self._frame)) + 0.5
        if x < self.plot_left or x > self.plot_left + self._plot_width() + 1:
            return
        bottom = self._layout().bottom
        painter.setPen(QPen(PLAYHEAD, 1))
        painter.drawLine(QPointF(x, RULER_H * 0.5), QPointF(x, bottom - LANE_GAP))
        painter.setFont(self._small_font)
        metrics = QFontMetricsF(self._small_font)
        text = str(self._frame)
        w = metrics.horizontalAdvance(text) + 8
        box = QRectF(x - w / 2, RULER_H * 0.5, w, metrics.height() + 2)
        box.moveLeft(min(max(box.left(), self.plot_left), self.width() - w - 1))
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        painter.setPen(Qt.PenStyle.NoPen)
        painter.setBrush(PLAYHEAD)
        painter.drawRoundedRect(box, 3, 3)
        painter.setPen(PLAYHEAD_TEXT)
        painter.drawText(box, Qt.AlignmentFlag.AlignCenter, text)


def _groups_of(notes: Notes) -> tuple[NDArray[np.int64], tuple[QColor, ...]]:
    """Colour index of each note: by track when several, else by channel, else one colour."""
    for column in (notes.track, notes.channel):
        values, groups = np.unique(column, return_inverse=True)
        if len(values) > 1:
            colors = tuple(GROUP_COLORS[i % len(GROUP_COLORS)] for i in range(len(values)))
            return groups.astype(np.int64), colors
    return np.zeros(len(notes), np.int64), (NOTE_DEFAULT,)


def _checked_envelope(camera: str, values: ArrayLike, rate_hz: float, offset: float) -> _Envelope:
    array = np.asarray(values, dtype=np.float32)
    if array.ndim != 1:
        raise ValueError(f"{camera}: envelope must have shape (m,), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{camera}: envelope must be finite")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"{camera}: rate must be finite and > 0, got {rate_hz}")
    if not math.isfinite(offset):
        raise ValueError(f"{camera}: offset must be finite, got {offset}")
    # Scale so that the loud onsets reach the lane's top: one spike must not flatten the rest,
    # nor may a few sparse spikes be clipped to nothing.
    scale = max(float(np.percentile(array, 99.5)), 0.5 * float(array.max())) if len(array) else 0
    scaled = array / scale if scale > 0 else np.zeros_like(array)
    return _Envelope(scaled.astype(np.float32), float(rate_hz), float(offset))


def _checked_markers(
    name: str, frames: ArrayLike, weights: ArrayLike | None
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    frames_a = np.asarray(frames)
    if frames_a.ndim != 1:
        raise ValueError(f"{name}: frames must have shape (n,), got {frames_a.shape}")
    is_integral = frames_a.dtype.kind in "iu" or (
        frames_a.dtype.kind == "f" and np.all(frames_a == np.round(frames_a))
    )
    if not is_integral:
        raise ValueError(f"{name}: frames must be integers")
    frames_a = frames_a.astype(np.int64)
    if weights is None:
        return frames_a, np.ones(len(frames_a))
    weights_a = np.asarray(weights, dtype=np.float64)
    if weights_a.shape != frames_a.shape:
        raise ValueError(f"{name}: weights must have shape {frames_a.shape}, got {weights_a.shape}")
    if not (np.isfinite(weights_a).all() and (weights_a >= 0).all()):
        raise ValueError(f"{name}: weights must be finite and >= 0")
    return frames_a, weights_a
