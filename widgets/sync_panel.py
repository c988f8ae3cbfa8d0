"""Editing the session's sync: each camera's offset, the MIDI offset, and a view that checks them.

:class:`SyncPanel` holds one row per camera (its offset in frames, nudge buttons, the sync
stage's confidence and method), a row for the MIDI offset (in milliseconds), an Auto-sync button
and an :class:`AlignmentView`. The reference camera (the first) is fixed at 0.

The alignment view shows a window of common time (±1.5 s around :meth:`SyncPanel.set_current_time`):
the MIDI note-ons on a shared row, mapped with the current MIDI offset
(``t = tau + midi_offset_s``), and each camera's audio onsets on its own row, mapped from the
camera's clock with its current offset (``t = t_camera - offset_frames / fps - acoustic_delay_s``,
the sound's travel time to that camera taken off when known). Each audio onset is paired with the
nearest note-on; the pair's difference is drawn and labelled in milliseconds, and each row ends
with its median difference. A camera one frame off stands out by about 17 ms (at 59.94 fps),
while a wrong MIDI offset moves every row alike.

Edits emit :attr:`SyncPanel.cameraOffsetEdited` or :attr:`SyncPanel.midiOffsetEdited` once per
user edit (a committed value: Enter, leaving the field, a step of the arrows or wheel, a nudge);
values set by the program (:meth:`SyncPanel.set_offsets`) emit nothing. Page Up/Down in a camera
field steps one frame, in the MIDI field 10 ms.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from itertools import pairwise
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PySide6.QtCore import QPointF, QRectF, QSignalBlocker, QSize, Qt, Signal
from PySide6.QtGui import (
    QColor,
    QFont,
    QFontMetricsF,
    QPainter,
    QPaintEvent,
    QPen,
    QWheelEvent,
)
from PySide6.QtWidgets import (
    QDoubleSpinBox,
    QFrame,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSizePolicy,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from pipeline.core.midi import Notes
from pipeline.data.session import SyncOffsets
from pipeline.reconstruction.sync import SyncResult
from widgets.timeline import (
    BACKGROUND,
    ENVELOPE,
    GUTTER,
    GUTTER_DIM,
    GUTTER_TEXT,
    LANE,
    LANE_ALT,
    NOTE_DEFAULT,
    PLAYHEAD,
    RULER,
    RULER_TEXT,
)

__all__ = [
    "AlignmentView",
    "OnsetPairs",
    "SyncPanel",
    "SyncStatus",
    "camera_to_common_s",
    "nearest_pairs",
    "sync_status",
]

#: Half the alignment view's window of common time (s), and its limits for the wheel.
HALF_WINDOW_S = 1.5
HALF_WINDOW_LIMITS_S = (0.1, 10.0)
#: An audio onset pairs with the nearest note-on no further than this (s).
MAX_PAIR_DISTANCE_S = 0.1
#: Pair differences up to these shares of a frame are drawn as good / fair; beyond, as bad.
GOOD_FRAMES = 0.25
FAIR_FRAMES = 0.5
GOOD = QColor("#57ab5a")
FAIR = QColor("#e8a23c")
BAD = QColor("#e5534b")
#: Confidence at or above these is shown as good / fair (the stage keeps offsets below 0.3).
GOOD_CONFIDENCE = 0.5
FAIR_CONFIDENCE = 0.3

CAMERA_RANGE_FRAMES = 100_000.0
MIDI_RANGE_MS = 3_600_000.0
CAMERA_NUDGE_FRAMES = 1.0
MIDI_NUDGE_MS = 10.0


# --------------------------------------------------------------------------------------------
# The computation behind the alignment view (no Qt)


class OnsetPairs(NamedTuple):
    """Audio onsets paired with their nearest reference events.

    Attributes
    ----------
    onset_index
        ``(k,)`` int64 index of each paired onset.
    reference_index
        ``(k,)`` int64 index of its nearest reference event.
    difference_s
        ``(k,)`` ``onset - reference`` (s): positive when the audio comes late.
    """

    onset_index: NDArray[np.int64]
    reference_index: NDArray[np.int64]
    difference_s: NDArray[np.float64]


def camera_to_common_s(
    camera_time_s: ArrayLike, offset_frames: float, fps: float, acoustic_delay_s: float = 0.0
) -> NDArray[np.float64]:
    """Common time of events heard on a camera's clock.

    Parameters
    ----------
    camera_time_s
        ``(n,)`` times on the camera's clock (s; its video frame ``j`` plays at ``j / fps``).
    offset_frames
        The camera's offset (frames): common frame ``f`` is its video frame ``f + offset``.
    fps
        Frames per second.
    acoustic_delay_s
        The sound's travel time from the piano to the camera (s), taken off.

    Returns
    -------
    (n,) float64 common time (s).
    """
    return np.asarray(camera_time_s, dtype=np.float64) - offset_frames / fps - acoustic_delay_s


def nearest_pairs(
    onsets_s: ArrayLike, references_s: ArrayLike, max_distance_s: float = MAX_PAIR_DISTANCE_S
) -> OnsetPairs:
    """Pair each onset with its nearest reference event, when that is close enough.

    Parameters
    ----------
    onsets_s
        ``(n,)`` onset times (s).
    references_s
        ``(m,)`` reference times (s), any order.
    max_distance_s
        Onsets further than this from every reference stay unpaired.

    Returns
    -------
    OnsetPairs
        In the onsets' order; several onsets may share a reference.
    """
    onsets = np.asarray(onsets_s, dtype=np.float64).reshape(-1)
    references = np.asarray(references_s, dtype=np.float64).reshape(-1)
    if not len(onsets) or not len(references):
        empty = np.zeros(0, np.int64)
        return OnsetPairs(empty, empty.copy(), np.zeros(0))
    order = np.argsort(references, kind="stable")
    ordered = references[order]
    right = np.clip(np.searchsorted(ordered, onsets), 1, len(ordered) - 1)
    left = right - 1
    if len(ordered) == 1:
        nearest = np.zeros(len(onsets), np.int64)
    else:
        closer_left = np.abs(onsets - ordered[left]) <= np.abs(ordered[right] - onsets)
        nearest = np.where(closer_left, left, right)
    difference = onsets - ordered[nearest]
    keep = np.flatnonzero(np.abs(difference) <= max_distance_s)
    return OnsetPairs(
        keep.astype(np.int64), order[nearest[keep]].astype(np.int64), difference[keep]
    )


class SyncStatus(NamedTuple):
    """What the sync stage said of one camera or of the MIDI.

    Attributes
    ----------
    confidence
        In [0, 1]: a camera's correlation confidence; for the MIDI, the share of its notes that
        the offset matched (see :func:`sync_status`).
    method
        How the offset was measured (``"audio"``, ``"midi"``, ``"keypoints"``, ``"reference"``)
        or ``"kept"``: not synced, the session's value stays.
    detail
        Why the value was kept, or a note on the measurement ('' for none): for a camera, what
        each estimate said.
    """

    confidence: float
    method: str
    detail: str = ""


def sync_status(result: SyncResult) -> tuple[dict[str, SyncStatus], SyncStatus]:
    """The per-camera and MIDI statuses of a sync result, for :meth:`SyncPanel.set_sync_result`."""
    cameras = {name: _camera_status(c) for name, c in result.cameras.items()}
    midi = result.midi
    if midi.method != "audio" or midi.reason:
        return cameras, SyncStatus(midi.confidence, midi.method, midi.reason)
    # The MIDI row shows the share of the notes the offset matched: how well it explains the
    # recording. Its candidate confidence (how far ahead of the next-best offset it is) runs low
    # for repetitive music even when nearly every note matches, so it goes in the detail.
    share = midi.matched_notes / midi.midi_notes if midi.midi_notes else 0.0
    detail = f"{midi.matched_notes}/{midi.midi_notes} notes matched"
    if midi.residual_ms is not None:
        detail += f", {midi.residual_ms:.1f} ms RMS"
    detail += f"; the next-best offset matches {1.0 - midi.confidence:.0%} as many"
    return cameras, SyncStatus(share, midi.method, detail)


def _camera_status(camera) -> SyncStatus:
    """A camera's status: the other estimates' offsets (✓ trusted, ✗ not; the one used is the
    offset shown), then the note or reason."""
    shown = [
        f"{e.source} {e.offset_frames:+.2f} {'✓' if e.trusted else '✗'}"
        for e in camera.estimates
        if e.offset_frames is not None and e.source != camera.method
    ]
    parts = [" · ".join(shown)] if shown else []
    if camera.method == "kept":
        parts.insert(0, f"not synced: {camera.reason}; set the offset by hand")
    elif camera.reason:
        parts.append(camera.reason)
    return SyncStatus(camera.confidence, camera.method, " — ".join(parts))


# --------------------------------------------------------------------------------------------
# The alignment view


class AlignmentView(QWidget):
    """Audio onsets of each camera against the MIDI note-ons, around the current time.

    Parameters
    ----------
    parent
        The parent widget.

    The wheel widens or narrows the window (:attr:`half_window_s`).
    """

    GUTTER_W = 92
    SUMMARY_W = 124
    AXIS_H = 24
    #: Rows share the height, within these limits (px).
    ROW_H = 30
    MAX_ROW_H = 48

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Preferred)
        self._cameras: list[str] = []
        self._fps = 59.94
        self._onsets: dict[str, NDArray[np.float64]] = {}
        self._delays: dict[str, float] = {}
        self._offsets: dict[str, float] = {}
        self._note_onsets = np.zeros(0)
        self._note_pitches = np.zeros(0, np.int16)
        self._midi_offset_s = 0.0
        self._time_s = 0.0
        self._half_window_s = HALF_WINDOW_S
        self._font = QFont(self.font())
        self._font.setPointSizeF(max(7.0, self._font.pointSizeF() * 0.85))
        self._small = QFont(self._font)
        self._small.setPointSizeF(self._font.pointSizeF() * 0.88)

    # ---------------------------------------------------------------------------------------
    # The model

    def set_cameras(self, cameras: Sequence[str], fps: float) -> None:
        """The rows, top to bottom, and the frame rate that converts offsets (frames) to s."""
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be finite and > 0, got {fps}")
        self._cameras = list(cameras)
        self._fps = float(fps)
        self.updateGeometry()
        self.update()

    def set_onsets(
        self,
        onsets_s: Mapping[str, ArrayLike],
        acoustic_delays_s: Mapping[str, float] | None = None,
    ) -> None:
        """Each camera's audio onsets (``(n,)`` s on its own clock) and sound travel time (s)."""
        checked = {}
        for camera, times in onsets_s.items():
            array = np.asarray(times, dtype=np.float64)
            if array.ndim != 1 or not np.isfinite(array).all():
                raise ValueError(f"{camera}: onsets must be (n,) finite, got shape {array.shape}")
            checked[str(camera)] = np.sort(array)
        self._onsets = checked
        self._delays = {str(k): float(v) for k, v in (acoustic_delays_s or {}).items()}
        self.update()

    def set_notes(self, notes: Notes | None) -> None:
        """The MIDI notes (MIDI time); their note-ons are drawn."""
        notes = Notes.empty() if notes is None else notes
        self._note_onsets = np.asarray(notes.onset_s, dtype=np.float64)
        self._note_pitches = np.asarray(notes.pitch)
        self.update()

    def set_offsets(self, camera_offsets: Mapping[str, float], midi_offset_s: float) -> None:
        """The offsets to check: frames per camera, seconds for the MIDI."""
        self._offsets = {str(k): float(v) for k, v in camera_offsets.items()}
        self._midi_offset_s = float(midi_offset_s)
        self.update()

    def set_current_time(self, t_s: float) -> None:
        """Centre the window on common time ``t_s`` (s)."""
        self._time_s = float(t_s)
        self.update()

    @property
    def half_window_s(self) -> float:
        """Half the width of the window of common time shown (s)."""
        return self._half_window_s

    def set_half_window(self, seconds: float) -> None:
        low, high = HALF_WINDOW_LIMITS_S
        self._half_window_s = min(max(float(seconds), low), high)
        self.update()

    # ---------------------------------------------------------------------------------------
    # What is drawn, as numbers

    def note_times_s(self) -> NDArray[np.float64]:
        """``(m,)`` common time of every MIDI note-on (s)."""
        return self._note_onsets + self._midi_offset_s

    def onset_times_s(self, camera: str) -> NDArray[np.float64]:
        """``(n,)`` common time of ``camera``'s audio onsets with the current offset (s)."""
        return camera_to_common_s(
            self._onsets.get(camera, np.zeros(0)),
            self._offsets.get(camera, 0.0),
            self._fps,
            self._delays.get(camera, 0.0),
        )

    def pairs(self, camera: str, *, window_only: bool = True) -> OnsetPairs:
        """``camera``'s onsets paired with the nearest note-ons (in the window, by default)."""
        onsets = self.onset_times_s(camera)
        pairs = nearest_pairs(onsets, self.note_times_s())
        if window_only:
            t = onsets[pairs.onset_index]
            inside = np.abs(t - self._time_s) <= self._half_window_s
            pairs = OnsetPairs(*(array[inside] for array in pairs))
        return pairs

    def median_difference_s(self, camera: str) -> float:
        """Median difference (s) of ``camera``'s pairs in the window; NaN without any."""
        pairs = self.pairs(camera)
        return float(np.median(pairs.difference_s)) if len(pairs.difference_s) else math.nan

    # ---------------------------------------------------------------------------------------
    # Painting

    def sizeHint(self) -> QSize:
        return QSize(720, self.AXIS_H + self.ROW_H * (1 + max(len(self._cameras), 1)) + 6)

    def minimumSizeHint(self) -> QSize:
        return QSize(360, self.AXIS_H + self.ROW_H * 2)

    def wheelEvent(self, event: QWheelEvent) -> None:
        steps = event.angleDelta().y() / 120.0
        if steps:
            self.set_half_window(self._half_window_s * 2.0 ** (-steps / 2))
        event.accept()

    def _plot(self) -> QRectF:
        left = float(self.GUTTER_W)
        return QRectF(left, 0, max(self.width() - left - self.SUMMARY_W, 1), self.height())

    def time_to_x(self, t_s: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
        """Widget x of common time ``t_s`` (s)."""
        plot = self._plot()
        start = self._time_s - self._half_window_s
        return plot.left() + (t_s - start) * plot.width() / (2 * self._half_window_s)

    def _severity(self, difference_s: float) -> QColor:
        frames = abs(difference_s) * self._fps
        return GOOD if frames <= GOOD_FRAMES else FAIR if frames <= FAIR_FRAMES else BAD

    def paintEvent(self, event: QPaintEvent) -> None:
        painter = QPainter(self)
        painter.fillRect(self.rect(), BACKGROUND)
        painter.setFont(self._font)
        rows = self._row_rects()
        self._paint_axis(painter)
        for index, rect in enumerate(rows):
            painter.fillRect(rect, LANE if index % 2 == 0 else LANE_ALT)
        midi_row, camera_rows = rows[0], rows[1:]
        notes_x = self._paint_notes(painter, midi_row, rows[-1].bottom())
        for camera, rect in zip(self._cameras, camera_rows, strict=False):
            self._paint_camera(painter, rect, camera)
        self._paint_centre(painter, rows[-1].bottom())
        self._paint_gutters(painter, rows)
        if not len(notes_x) and not any(len(o) for o in self._onsets.values()):
            painter.setPen(GUTTER_DIM)
            painter.drawText(
                self._plot(), Qt.AlignmentFlag.AlignCenter, "No onsets yet: run Auto-sync"
            )
        painter.end()

    def _row_rects(self) -> list[QRectF]:
        count = 1 + len(self._cameras)
        height = min(max((self.height() - self.AXIS_H) / count, self.ROW_H), self.MAX_ROW_H)
        return [QRectF(0, self.AXIS_H + k * height, self.width(), height - 1) for k in range(count)]

    def _paint_axis(self, painter: QPainter) -> None:
        painter.fillRect(QRectF(0, 0, self.width(), self.AXIS_H), RULER)
        plot = self._plot()
        half = self._half_window_s
        step = next(s for s in (0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0) if s >= half / 4)
        painter.setFont(self._small)
        metrics = QFontMetricsF(self._small)
        for k in range(-math.floor(half / step), math.floor(half / step) + 1):
            x = float(self.time_to_x(self._time_s + k * step))
            painter.setPen(GUTTER_DIM)
            painter.drawLine(QPointF(x, self.AXIS_H - 5), QPointF(x, self.AXIS_H))
            if k:
                text = f"{k * step:+g} s"
                w = metrics.horizontalAdvance(text)
                painter.drawText(QPointF(x - w / 2, self.AXIS_H - 8), text)
        painter.setFont(self._font)
        painter.setPen(RULER_TEXT)
        label = f"t = {self._time_s:.3f} s  (frame {round(self._time_s * self._fps)})"
        w = QFontMetricsF(self._font).horizontalAdvance(label)
        box = QRectF(plot.center().x() - w / 2 - 6, 2, w + 12, self.AXIS_H - 12)
        painter.fillRect(box, RULER)
        painter.drawText(box, Qt.AlignmentFlag.AlignCenter, label)

    def _in_window(self, times: NDArray[np.float64]) -> NDArray[np.bool_]:
        return np.abs(times - self._time_s) <= self._half_window_s

    def _paint_notes(self, painter: QPainter, row: QRectF, bottom: float) -> NDArray[np.float64]:
        times = self.note_times_s()
        xs = np.unique(np.round(self.time_to_x(times[self._in_window(times)]), 1))
        plot = self._plot()
        painter.save()
        painter.setClipRect(QRectF(plot.left(), row.top(), plot.width(), bottom - row.top()))
        guide = QColor(NOTE_DEFAULT)
        guide.setAlpha(70)
        painter.setPen(QPen(guide, 1, Qt.PenStyle.DashLine))
        for x in xs.tolist():
            painter.drawLine(QPointF(x, row.center().y()), QPointF(x, bottom))
        painter.setPen(QPen(NOTE_DEFAULT, 2))
        for x in xs.tolist():
            painter.drawLine(QPointF(x, row.top() + 6), QPointF(x, row.bottom() - 6))
        painter.restore()
        return xs

    def _paint_camera(self, painter: QPainter, row: QRectF, camera: str) -> None:
        onsets = self.onset_times_s(camera)
        pairs = self.pairs(camera)
        notes = self.note_times_s()
        plot = self._plot()
        mid = row.center().y() - 3
        tick = min(max(row.height() * 0.25, 6.0), 10.0)
        painter.save()
        painter.setClipRect(QRectF(plot.left(), row.top(), plot.width(), row.height()))
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        painter.setPen(QPen(ENVELOPE, 2))
        for x in np.asarray(self.time_to_x(onsets[self._in_window(onsets)])).tolist():
            painter.drawLine(QPointF(x, mid - tick), QPointF(x, mid + tick))
        painter.setFont(self._small)
        metrics = QFontMetricsF(self._small)
        label_end = -math.inf
        for i, j, difference in zip(*pairs, strict=True):
            x_audio = float(self.time_to_x(onsets[i]))
            x_note = float(self.time_to_x(notes[j]))
            color = self._severity(difference)
            painter.setPen(QPen(color, 2))
            painter.drawLine(QPointF(x_note, mid), QPointF(x_audio, mid))
            painter.setBrush(color)
            painter.drawEllipse(QPointF(x_note, mid), 2.5, 2.5)
            text = f"{difference * 1000:+.1f}"
            w = metrics.horizontalAdvance(text)
            left = x_audio - w / 2
            if left > label_end + 4 and left + w <= plot.right():
                painter.drawText(QPointF(left, row.bottom() - 2), text)
                label_end = left + w
        painter.restore()

    def _paint_centre(self, painter: QPainter, bottom: float) -> None:
        x = float(self.time_to_x(self._time_s))
        painter.setPen(QPen(PLAYHEAD, 1))
        painter.drawLine(QPointF(x, self.AXIS_H), QPointF(x, bottom))

    def _paint_gutters(self, painter: QPainter, rows: list[QRectF]) -> None:
        plot = self._plot()
        right = QRectF(plot.right(), self.AXIS_H, self.SUMMARY_W, rows[-1].bottom() - self.AXIS_H)
        painter.fillRect(QRectF(0, self.AXIS_H, self.GUTTER_W, right.height()), GUTTER)
        painter.fillRect(right, GUTTER)
        painter.setPen(QPen(QColor(0, 0, 0, 120), 1))
        painter.drawLine(QPointF(plot.right(), 0), QPointF(plot.right(), right.bottom()))
        painter.setFont(self._small)
        painter.setPen(GUTTER_DIM)
        painter.drawText(
            QRectF(plot.right(), 0, self.SUMMARY_W - 8, self.AXIS_H),
            Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter,
            "median",
        )
        painter.setFont(self._font)
        names = ["MIDI", *self._cameras]
        for index, (name, rect) in enumerate(zip(names, rows, strict=False)):
            painter.setPen(GUTTER_TEXT)
            box = QRectF(8, rect.top(), self.GUTTER_W - 12, rect.height())
            painter.drawText(box, Qt.AlignmentFlag.AlignVCenter, name)
            if index == 0:
                continue
            median = self.median_difference_s(name)
            summary = QRectF(plot.right() + 4, rect.top(), self.SUMMARY_W - 12, rect.height())
            if math.isnan(median):
                painter.setPen(GUTTER_DIM)
                text = "no pairs"
            else:
                painter.setPen(self._severity(median))
                text = f"{median * 1000:+.1f} ms  {median * self._fps:+.2f} f"
            painter.drawText(
                summary, Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter, text
            )


# --------------------------------------------------------------------------------------------
# The panel


class _Row(NamedTuple):
    spin: QDoubleSpinBox
    minus: QToolButton
    plus: QToolButton
    status: QLabel


class SyncPanel(QWidget):
    """The session's sync offsets as a form, with an alignment view that checks them.

    Parameters
    ----------
    cameras
        The session's cameras in order; the first is the reference (offset fixed at 0).
    fps
        Frames per second of the common timeline.
    parent
        The parent widget.

    Signals
    -------
    cameraOffsetEdited(str, float)
        The user set this camera's offset (frames).
    midiOffsetEdited(float)
        The user set the MIDI offset (s).
    autoSyncRequested()
        The user pressed Auto-sync.
    """

    cameraOffsetEdited = Signal(str, float)
    midiOffsetEdited = Signal(float)
    autoSyncRequested = Signal()

    def __init__(
        self, cameras: Sequence[str] = (), fps: float = 59.94, parent: QWidget | None = None
    ) -> None:
        super().__init__(parent)
        self._cameras: list[str] = []
        self._fps = 59.94
        self._camera_offsets: dict[str, float] = {}
        self._midi_offset_s = 0.0
        self._extra: dict = {}
        self.rows: dict[str, _Row] = {}
        self._row_labels: list[QLabel] = []
        self.grid = QGridLayout()
        self.grid.setHorizontalSpacing(6)
        self.grid.setVerticalSpacing(4)
        self.midi_row = self._make_row("midi", MIDI_NUDGE_MS, suffix=" ms", decimals=1)
        self.midi_spin = self.midi_row.spin
        self.midi_spin.setSingleStep(1.0)
        self.midi_spin.setRange(-MIDI_RANGE_MS, MIDI_RANGE_MS)
        self.midi_spin.setToolTip(
            "Common time of the MIDI file's start (ms). Page Up/Down: ±10 ms."
        )
        self.midi_spin.valueChanged.connect(self._midi_spin_changed)
        self.midi_label = QLabel("MIDI")
        self.midi_label.setBuddy(self.midi_spin)
        self.midi_row.minus.clicked.connect(lambda: self._nudge_midi(-MIDI_NUDGE_MS))
        self.midi_row.plus.clicked.connect(lambda: self._nudge_midi(MIDI_NUDGE_MS))
        self.auto_sync_button = QPushButton("Auto-sync")
        self.auto_sync_button.setToolTip("Find the offsets from the cameras' audio")
        self.auto_sync_button.setAutoDefault(False)
        self.auto_sync_button.clicked.connect(self.autoSyncRequested)
        self.alignment = AlignmentView()
        self._build_layout()
        self.set_cameras(cameras, fps)

    # ---------------------------------------------------------------------------------------
    # The model

    def set_cameras(self, cameras: Sequence[str], fps: float) -> None:
        """Rebuild the rows for ``cameras`` (the first is the reference); offsets start at 0."""
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be finite and > 0, got {fps}")
        old = [widget for row in self.rows.values() for widget in row] + self._row_labels
        for widget in old:
            self.grid.removeWidget(widget)
            widget.deleteLater()
        self._row_labels = []
        self._cameras = [str(c) for c in cameras]
        self._fps = float(fps)
        self._camera_offsets = dict.fromkeys(self._cameras, 0.0)
        self.rows = {}
        for index, camera in enumerate(self._cameras):
            self._add_camera_row(index, camera)
        self._place_midi_row()
        self._set_tab_order()
        self.alignment.set_cameras(self._cameras, self._fps)
        self._update_alignment()

    def set_offsets(self, offsets: SyncOffsets) -> None:
        """Show ``offsets`` without emitting anything (cameras it lacks show 0)."""
        self._extra = dict(offsets.extra)
        for index, camera in enumerate(self._cameras):
            value = 0.0 if index == 0 else float(offsets.camera_offsets.get(camera, 0.0))
            self._camera_offsets[camera] = value
            self._show_camera_value(camera)
        self._midi_offset_s = float(offsets.midi_offset_s)
        self._show_midi_value()
        self._update_alignment()

    def offsets(self) -> SyncOffsets:
        """The offsets shown (at full precision; the fields round them)."""
        return SyncOffsets(dict(self._camera_offsets), self._midi_offset_s, dict(self._extra))

    def camera_offset(self, camera: str) -> float:
        """``camera``'s offset shown (frames)."""
        return self._camera_offsets[camera]

    @property
    def midi_offset_s(self) -> float:
        """The MIDI offset shown (s)."""
        return self._midi_offset_s

    @property
    def cameras(self) -> list[str]:
        return list(self._cameras)

    def set_sync_result(
        self,
        cameras: Mapping[str, tuple[float, str, str]],
        midi: tuple[float, str, str] | None = None,
    ) -> None:
        """Show the sync stage's confidence and method per camera, and for the MIDI.

        Parameters
        ----------
        cameras
            ``{camera: (confidence, method, detail)}``; cameras left out show nothing.
        midi
            ``(confidence, method, detail)`` of the MIDI offset, or ``None``.
        """
        for camera, row in self.rows.items():
            _show_status(row.status, cameras.get(camera))
        _show_status(self.midi_row.status, midi)

    def show_sync_result(self, result: SyncResult) -> None:
        """Show a sync result's statuses and the cameras' audio onsets (not its offsets)."""
        cameras, midi = sync_status(result)
        self.set_sync_result(cameras, midi)
        self.set_onsets(
            {name: c.onsets.time_s for name, c in result.cameras.items()},
            {name: c.acoustic_delay_s for name, c in result.cameras.items()},
        )

    def set_onsets(
        self,
        onsets_s: Mapping[str, ArrayLike],
        acoustic_delays_s: Mapping[str, float] | None = None,
    ) -> None:
        """The cameras' audio onsets (s, each on its own clock) for the alignment view.

        ``acoustic_delays_s`` gives the sound's travel time to each camera (s), taken off.
        """
        self.alignment.set_onsets(onsets_s, acoustic_delays_s)

    def set_notes(self, notes: Notes | None) -> None:
        """The MIDI notes (MIDI time) for the alignment view."""
        self.alignment.set_notes(notes)

    def set_current_time(self, t_s: float) -> None:
        """Centre the alignment view on common time ``t_s`` (s)."""
        self.alignment.set_current_time(t_s)

    def set_auto_sync_enabled(self, enabled: bool) -> None:
        """Enable the Auto-sync button (disable it while a sync runs)."""
        self.auto_sync_button.setEnabled(enabled)

    # ---------------------------------------------------------------------------------------
    # Building

    def _build_layout(self) -> None:
        for column, text in enumerate(("Camera", "Offset", "", "", "Sync")):
            header = QLabel(text)
            font = header.font()
            font.setBold(True)
            header.setFont(font)
            self.grid.addWidget(header, 0, column)
        self.grid.setColumnStretch(4, 1)
        self.grid.setColumnMinimumWidth(1, 120)
        buttons = QHBoxLayout()
        hint = QLabel("Enter commits; Page Up/Down nudges")
        hint.setEnabled(False)
        buttons.addWidget(hint)
        buttons.addStretch(1)
        buttons.addWidget(self.auto_sync_button)
        frame = QFrame()
        frame.setFrameShape(QFrame.Shape.StyledPanel)
        frame_layout = QVBoxLayout(frame)
        frame_layout.setContentsMargins(0, 0, 0, 0)
        frame_layout.addWidget(self.alignment)
        layout = QVBoxLayout(self)
        layout.addLayout(self.grid)
        layout.addLayout(buttons)
        layout.addWidget(frame, stretch=1)

    def _make_row(self, name: str, nudge: float, *, suffix: str, decimals: int) -> _Row:
        spin = QDoubleSpinBox()
        spin.setObjectName(f"offset_{name}")
        spin.setDecimals(decimals)
        spin.setSuffix(suffix)
        spin.setKeyboardTracking(False)  # typing commits on Enter or on leaving the field
        spin.setAlignment(Qt.AlignmentFlag.AlignRight)
        spin.setAccelerated(True)
        minus = _nudge_button(f"−{nudge:g}")
        plus = _nudge_button(f"+{nudge:g}")
        status = QLabel()
        status.setTextFormat(Qt.TextFormat.RichText)
        return _Row(spin, minus, plus, status)

    def _add_camera_row(self, index: int, camera: str) -> None:
        row = self._make_row(camera, CAMERA_NUDGE_FRAMES, suffix=" f", decimals=2)
        row.spin.setRange(-CAMERA_RANGE_FRAMES, CAMERA_RANGE_FRAMES)
        row.spin.setSingleStep(0.1)
        name = QLabel(camera + (" (reference)" if index == 0 else ""))
        name.setBuddy(row.spin)
        self._row_labels.append(name)
        if index == 0:
            for widget in (row.spin, row.minus, row.plus):
                widget.setEnabled(False)
            row.spin.setToolTip("The reference camera defines the common timeline: offset 0.")
        else:
            row.spin.setToolTip(
                f"Frame of {camera}'s video at common frame 0. Page Up/Down: ±1 frame."
            )
            row.spin.valueChanged.connect(
                lambda value, c=camera: self._camera_spin_changed(c, value)
            )
            row.minus.clicked.connect(lambda _=False, c=camera: self._nudge_camera(c, -1.0))
            row.plus.clicked.connect(lambda _=False, c=camera: self._nudge_camera(c, 1.0))
        grid_row = index + 1
        self.grid.addWidget(name, grid_row, 0)
        for column, widget in enumerate(row, start=1):
            self.grid.addWidget(widget, grid_row, column)
        self.rows[camera] = row
        self._show_camera_value(camera)

    def _place_midi_row(self) -> None:
        grid_row = len(self._cameras) + 1
        for column, widget in enumerate((self.midi_label, *self.midi_row)):
            self.grid.removeWidget(widget)
            self.grid.addWidget(widget, grid_row, column)

    def _set_tab_order(self) -> None:
        chain = [row.spin for row in self.rows.values() if row.spin.isEnabled()]
        chain += [self.midi_spin, self.auto_sync_button]
        for first, second in pairwise(chain):
            QWidget.setTabOrder(first, second)

    # ---------------------------------------------------------------------------------------
    # Edits

    def _camera_spin_changed(self, camera: str, value: float) -> None:
        self._camera_offsets[camera] = float(value)
        self._update_alignment()
        self.cameraOffsetEdited.emit(camera, float(value))

    def _nudge_camera(self, camera: str, frames: float) -> None:
        self._camera_offsets[camera] += frames
        self._show_camera_value(camera)
        self._update_alignment()
        self.cameraOffsetEdited.emit(camera, self._camera_offsets[camera])

    def _midi_spin_changed(self, value_ms: float) -> None:
        self._midi_offset_s = value_ms / 1000.0
        self._update_alignment()
        self.midiOffsetEdited.emit(self._midi_offset_s)

    def _nudge_midi(self, milliseconds: float) -> None:
        self._midi_offset_s += milliseconds / 1000.0
        self._show_midi_value()
        self._update_alignment()
        self.midiOffsetEdited.emit(self._midi_offset_s)

    def _show_camera_value(self, camera: str) -> None:
        with QSignalBlocker(self.rows[camera].spin):
            self.rows[camera].spin.setValue(self._camera_offsets[camera])

    def _show_midi_value(self) -> None:
        with QSignalBlocker(self.midi_spin):
            self.midi_spin.setValue(self._midi_offset_s * 1000.0)

    def _update_alignment(self) -> None:
        self.alignment.set_offsets(self._camera_offsets, self._midi_offset_s)


def _nudge_button(text: str) -> QToolButton:
    button = QToolButton()
    button.setText(text)
    button.setAutoRepeat(True)
    button.setFocusPolicy(Qt.FocusPolicy.NoFocus)  # keep the keyboard in the field being nudged
    button.setMinimumWidth(34)
    return button


def _show_status(label: QLabel, status: tuple[float, str, str] | None) -> None:
    if status is None:
        label.setText("")
        label.setToolTip("")
        return
    confidence, method, detail = status
    if method == "kept":
        color = BAD
    elif confidence >= GOOD_CONFIDENCE:
        color = GOOD
    elif confidence >= FAIR_CONFIDENCE:
        color = FAIR
    else:
        color = BAD
    if method == "kept":
        text = f'<span style="color:{color.name()}">● not synced</span>'
    else:
        text = f'<span style="color:{color.name()}">●</span> {confidence:.2f} · {method}'
    if detail:
        text += f' <span style="color:gray">— {detail}</span>'
    label.setText(text)
    label.setToolTip(f"confidence {confidence:.3f}, {method}" + (f": {detail}" if detail else ""))
