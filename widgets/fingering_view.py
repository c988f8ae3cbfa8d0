"""The fingering of a performance as a piano roll: each note coloured by the finger that played it.

:class:`FingeringView` shows the notes with time running left to right (seconds on the common
timeline) and pitch upwards, a keyboard strip at the left, and a side panel with each hand's
statistics and an "Export PIG…" button. A note is filled with its finger's colour
(:data:`FINGER_COLORS`) and labelled with its hand and finger (``R3``, ``L1``); right-hand notes
have a solid outline, left-hand notes a dashed one; notes of unknown finger are grey, and notes
found with little confidence are drawn faded. A red playhead marks the current time and the view
scrolls to keep it in sight. Hovering over a note shows its pitch, time, hand, finger and
confidence; clicking one emits :attr:`FingeringView.noteClicked`. The wheel scrolls in time,
Ctrl+wheel zooms.

The view takes plain models (:class:`~pipeline.core.midi.Notes`, a
:class:`~pipeline.reconstruction.fingering.NoteFingering` and its
:class:`~pipeline.reconstruction.fingering.FingeringStatistics`) and never computes them: the
application runs the analysis and shows the file dialog for the export.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from PySide6.QtCore import QEvent, QPointF, QRectF, QSize, Qt, Signal
from PySide6.QtGui import (
    QColor,
    QFont,
    QFontMetricsF,
    QHelpEvent,
    QMouseEvent,
    QPainter,
    QPaintEvent,
    QPalette,
    QPen,
    QWheelEvent,
)
from PySide6.QtWidgets import (
    QGridLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QSizePolicy,
    QTableWidget,
    QTableWidgetItem,
    QToolTip,
    QVBoxLayout,
    QWidget,
)

from pipeline.core.midi import Notes
from pipeline.core.skeleton import FINGER_NAMES
from pipeline.reconstruction.fingering import (
    FingeringStatistics,
    HandStatistics,
    NoteFingering,
)
from widgets.palette import FINGER_COLORS

__all__ = ["FINGER_COLORS", "UNKNOWN_COLOR", "FingeringView", "RollCanvas"]

#: Colours of fingers 1 (thumb) .. 5 (little finger), from the Okabe-Ito palette, which stays
#: distinct for colour-blind viewers: vermillion, sky blue, bluish green, yellow, reddish purple.
#: Colour of a note whose finger is unknown.
UNKNOWN_COLOR = "#a0a0a0"

_HAND_NAMES = {0: "Left", 1: "Right"}
_NAMES = ("C", "C#", "D", "D#", "E", "F", "F#", "G", "G#", "A", "A#", "B")
_BLACK = {1, 3, 6, 8, 10}
_PLAYHEAD = "#d62728"
_KEYBOARD_WIDTH = 46.0
_RULER_HEIGHT = 22.0
_LOW_CONFIDENCE = 0.5
_MIN_NOTE_PX = 3.0
_DEFAULT_SPAN_S = 8.0


def _pitch_name(pitch: int) -> str:
    return f"{_NAMES[pitch % 12]}{pitch // 12 - 1}"


def _text_colour(fill: QColor) -> QColor:
    """Black or white, whichever reads better on ``fill``."""
    luminance = 0.299 * fill.redF() + 0.587 * fill.greenF() + 0.114 * fill.blueF()
    return QColor("#1a1a1a") if luminance > 0.55 else QColor("#ffffff")


def _mix(a: QColor, b: QColor, share_b: float) -> QColor:
    return QColor.fromRgbF(
        a.redF() + (b.redF() - a.redF()) * share_b,
        a.greenF() + (b.greenF() - a.greenF()) * share_b,
        a.blueF() + (b.blueF() - a.blueF()) * share_b,
    )


class RollCanvas(QWidget):
    """The painted piano roll with its keyboard strip and time ruler.

    Signals
    -------
    noteClicked(int, float)
        The index of the clicked note (in the order of the notes given) and its onset in seconds
        on the common timeline.
    """

    noteClicked = Signal(int, float)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setMouseTracking(True)
        self.setMinimumSize(360, 220)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self._onset = np.zeros(0)
        self._offset = np.zeros(0)
        self._pitch = np.zeros(0, dtype=np.int64)
        self._hand = np.zeros(0, dtype=np.int64)
        self._finger = np.zeros(0, dtype=np.int64)
        self._confidence = np.zeros(0)
        self._analysed = False
        self._current_s = 0.0
        self._start_s = 0.0
        self._span_s = _DEFAULT_SPAN_S
        self._low_pitch, self._high_pitch = 48, 84

    def sizeHint(self) -> QSize:
        return QSize(760, 380)

    # Model ------------------------------------------------------------------------------------

    def set_notes(self, onset_s: NDArray, offset_s: NDArray, pitch: NDArray) -> None:
        """Notes on the common timeline; the fingering becomes unknown until set."""
        self._onset = np.asarray(onset_s, dtype=np.float64)
        self._offset = np.asarray(offset_s, dtype=np.float64)
        self._pitch = np.asarray(pitch, dtype=np.int64)
        self.set_fingering(None)
        if len(self._pitch):
            low, high = int(self._pitch.min()), int(self._pitch.max())
            pad = max(2, (24 - (high - low)) // 2)  # at least two octaves shown
            self._low_pitch, self._high_pitch = max(0, low - pad), min(127, high + pad)
            self._start_s = float(self._onset.min()) - 0.5
        self.update()

    def set_fingering(self, fingering: NoteFingering | None) -> None:
        """Colour the notes by ``fingering`` (one entry per note), or grey them for ``None``."""
        n = len(self._pitch)
        if fingering is not None and len(fingering) != n:
            raise ValueError(f"a fingering of {len(fingering)} notes for {n} notes")
        self._analysed = fingering is not None
        fingering = fingering or NoteFingering.unknown(n)
        self._hand = fingering.hand.astype(np.int64)
        self._finger = fingering.finger.astype(np.int64)
        self._confidence = fingering.confidence.astype(np.float64)
        self.update()

    @property
    def note_count(self) -> int:
        """Number of notes shown."""
        return len(self._pitch)

    @property
    def view_range_s(self) -> tuple[float, float]:
        """The seconds of common time shown, ``(start, end)``."""
        return self._start_s, self._start_s + self._span_s

    def set_current_time(self, time_s: float) -> None:
        """Move the playhead; the view scrolls when it nears an edge."""
        self._current_s = float(time_s)
        start, end = self.view_range_s
        if not start + 0.05 * self._span_s <= self._current_s <= end - 0.15 * self._span_s:
            self._start_s = self._current_s - 0.25 * self._span_s
        self.update()

    def set_span(self, seconds: float) -> None:
        """Show ``seconds`` of time across the roll (0.5 s .. 10 min)."""
        self._span_s = float(np.clip(seconds, 0.5, 600.0))
        self.update()

    # Geometry ---------------------------------------------------------------------------------

    def _roll_rect(self) -> QRectF:
        return QRectF(
            _KEYBOARD_WIDTH, 0.0, self.width() - _KEYBOARD_WIDTH, self.height() - _RULER_HEIGHT
        )

    def _row_height(self) -> float:
        return self._roll_rect().height() / (self._high_pitch - self._low_pitch + 1)

    def _x_of(self, time_s: NDArray | float) -> NDArray | float:
        roll = self._roll_rect()
        return roll.left() + (np.asarray(time_s) - self._start_s) / self._span_s * roll.width()

    def _y_of(self, pitch: NDArray | int) -> NDArray | float:
        """Top of the row of ``pitch``."""
        return (self._high_pitch - np.asarray(pitch)) * self._row_height()

    def note_rect(self, index: int) -> QRectF:
        """Where note ``index`` is drawn, in widget coordinates."""
        left = float(self._x_of(self._onset[index]))
        right = max(float(self._x_of(self._offset[index])), left + _MIN_NOTE_PX)
        top = float(self._y_of(self._pitch[index]))
        return QRectF(left, top, right - left, self._row_height())

    def note_at(self, pos: QPointF) -> int | None:
        """The note under ``pos`` (the latest to start, where notes overlap), or ``None``."""
        roll = self._roll_rect()
        if not roll.contains(pos) or not len(self._pitch):
            return None
        pitch = self._high_pitch - math.floor(pos.y() / self._row_height())
        left = self._x_of(self._onset)
        right = np.maximum(self._x_of(self._offset), left + _MIN_NOTE_PX)
        hit = np.flatnonzero((self._pitch == pitch) & (left <= pos.x()) & (pos.x() <= right))
        if not hit.size:
            return None
        return int(hit[np.argmax(self._onset[hit])])

    def describe(self, index: int) -> str:
        """The tooltip of note ``index``: pitch, time, hand, finger and confidence."""
        pitch = int(self._pitch[index])
        lines = [
            f"{_pitch_name(pitch)} (MIDI {pitch})",
            f"{self._onset[index]:.3f} s – {self._offset[index]:.3f} s",
        ]
        finger = int(self._finger[index])
        if not self._analysed:
            lines.append("Fingering not analysed")
        elif finger == 0:
            lines.append("Finger unknown: no fingertip pressed the key")
        else:
            hand = _HAND_NAMES[int(self._hand[index])]
            lines.append(f"{hand} hand, finger {finger} ({FINGER_NAMES[finger - 1]})")
            lines.append(f"Confidence {self._confidence[index]:.2f}")
        return "\n".join(lines)

    # Events -----------------------------------------------------------------------------------

    def event(self, event: QEvent) -> bool:
        if event.type() == QEvent.Type.ToolTip and isinstance(event, QHelpEvent):
            index = self.note_at(QPointF(event.pos()))
            if index is None:
                QToolTip.hideText()
            else:
                QToolTip.showText(event.globalPos(), self.describe(index), self)
            return True
        return super().event(event)

    def mousePressEvent(self, event: QMouseEvent) -> None:
        if event.button() == Qt.MouseButton.LeftButton:
            index = self.note_at(event.position())
            if index is not None:
                self.noteClicked.emit(index, float(self._onset[index]))
                return
        super().mousePressEvent(event)

    def wheelEvent(self, event: QWheelEvent) -> None:
        steps = event.angleDelta().y() / 120.0
        if event.modifiers() & Qt.KeyboardModifier.ControlModifier:
            self.set_span(self._span_s * 0.8**steps)
        else:
            self._start_s -= steps * 0.1 * self._span_s
            self.update()
        event.accept()

    # Painting ---------------------------------------------------------------------------------

    def paintEvent(self, event: QPaintEvent) -> None:
        painter = QPainter(self)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        palette = self.palette()
        painter.fillRect(self.rect(), palette.color(QPalette.ColorRole.Base))
        self._paint_lanes(painter, palette)
        self._paint_grid(painter, palette)
        if not len(self._pitch):
            painter.setPen(palette.color(QPalette.ColorRole.PlaceholderText))
            painter.drawText(self._roll_rect(), Qt.AlignmentFlag.AlignCenter, "No notes")
        else:
            self._paint_notes(painter)
        self._paint_playhead(painter)
        self._paint_keyboard(painter)
        self._paint_ruler(painter, palette)
        painter.end()

    def _paint_lanes(self, painter: QPainter, palette: QPalette) -> None:
        roll = self._roll_rect()
        base = palette.color(QPalette.ColorRole.Base)
        text = palette.color(QPalette.ColorRole.Text)
        black_lane = _mix(base, text, 0.05)
        octave_line = _mix(base, text, 0.22)
        height = self._row_height()
        for pitch in range(self._low_pitch, self._high_pitch + 1):
            top = float(self._y_of(pitch))
            if pitch % 12 in _BLACK:
                painter.fillRect(QRectF(roll.left(), top, roll.width(), height), black_lane)
            if pitch % 12 == 0:  # a line under each C
                painter.setPen(QPen(octave_line, 1.0))
                painter.drawLine(
                    QPointF(roll.left(), top + height), QPointF(roll.right(), top + height)
                )

    def _time_ticks(self) -> tuple[NDArray[np.float64], float]:
        roll = self._roll_rect()
        rough = self._span_s / max(2.0, roll.width() / 90.0)
        step = next((s for s in (0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120) if s >= rough), 300)
        start, end = self.view_range_s
        ticks = np.arange(math.ceil(start / step), math.floor(end / step) + 1) * step
        return ticks, float(step)

    def _paint_grid(self, painter: QPainter, palette: QPalette) -> None:
        roll = self._roll_rect()
        line = _mix(
            palette.color(QPalette.ColorRole.Base), palette.color(QPalette.ColorRole.Text), 0.1
        )
        painter.setPen(QPen(line, 1.0))
        ticks, _ = self._time_ticks()
        for x in np.atleast_1d(self._x_of(ticks)):
            painter.drawLine(QPointF(x, roll.top()), QPointF(x, roll.bottom()))

    def _visible_notes(self) -> NDArray[np.int64]:
        start, end = self.view_range_s
        margin = _MIN_NOTE_PX / max(self._roll_rect().width(), 1.0) * self._span_s
        visible = (self._onset <= end) & (np.maximum(self._offset, self._onset + margin) >= start)
        visible &= (self._pitch >= self._low_pitch) & (self._pitch <= self._high_pitch)
        return np.flatnonzero(visible)

    def _paint_notes(self, painter: QPainter) -> None:
        roll = self._roll_rect()
        painter.save()
        painter.setClipRect(roll)
        font = QFont(self.font())
        font.setPixelSize(int(np.clip(self._row_height() * 0.78, 7, 12)))
        font.setBold(True)
        painter.setFont(font)
        metrics = QFontMetricsF(font)
        for index in self._visible_notes().tolist():
            self._paint_note(painter, index, metrics)
        painter.restore()

    def _note_fill(self, index: int) -> QColor:
        finger = int(self._finger[index])
        fill = QColor(FINGER_COLORS[finger - 1] if finger else UNKNOWN_COLOR)
        if finger and self._confidence[index] < _LOW_CONFIDENCE:
            fill = _mix(fill, QColor("#ffffff"), 0.55)
        return fill

    def _paint_note(self, painter: QPainter, index: int, metrics: QFontMetricsF) -> None:
        rect = self.note_rect(index).adjusted(0.5, 0.5, -0.5, -0.5)
        fill = self._note_fill(index)
        finger, hand = int(self._finger[index]), int(self._hand[index])
        outline = QPen(fill.darker(190), 1.4)
        if hand == 0:
            outline.setStyle(Qt.PenStyle.DashLine)
        elif hand < 0:  # neither hand's outline
            outline.setStyle(Qt.PenStyle.DotLine)
        painter.setPen(outline)
        painter.setBrush(fill)
        radius = min(3.0, rect.height() / 3)
        painter.drawRoundedRect(rect, radius, radius)
        if rect.height() < 7 or not (finger or self._analysed):
            return
        label = f"{'LR'[hand]}{finger}" if finger else "?"
        if metrics.horizontalAdvance(label) + 4 > rect.width():
            label = str(finger)
        if metrics.horizontalAdvance(label) + 2 > rect.width():
            return
        painter.setPen(_text_colour(fill))
        painter.drawText(rect.adjusted(3, 0, 0, 0), Qt.AlignmentFlag.AlignVCenter, label)

    def _paint_playhead(self, painter: QPainter) -> None:
        roll = self._roll_rect()
        x = float(self._x_of(self._current_s))
        if not roll.left() <= x <= roll.right():
            return
        colour = QColor(_PLAYHEAD)
        painter.setPen(QPen(colour, 1.6))
        painter.drawLine(QPointF(x, roll.top()), QPointF(x, roll.bottom()))
        painter.setPen(Qt.PenStyle.NoPen)
        painter.setBrush(colour)
        painter.drawPolygon(
            [QPointF(x - 5, roll.top()), QPointF(x + 5, roll.top()), QPointF(x, roll.top() + 7)]
        )

    def _sounding(self) -> dict[int, QColor]:
        """Pitch -> colour of the notes sounding at the playhead."""
        now = (self._onset <= self._current_s) & (self._current_s < self._offset)
        return {int(self._pitch[i]): self._note_fill(i) for i in np.flatnonzero(now)}

    def _paint_keyboard(self, painter: QPainter) -> None:
        height = self._row_height()
        strip = QRectF(0, 0, _KEYBOARD_WIDTH, self._roll_rect().height())
        painter.fillRect(strip, QColor("#fbfbfb"))
        sounding = self._sounding()
        font = QFont(self.font())
        font.setPixelSize(int(np.clip(height * 0.9, 7, 10)))
        painter.setFont(font)
        edge = QColor("#9a9a9a")
        for pitch in range(self._low_pitch, self._high_pitch + 1):
            top = float(self._y_of(pitch))
            black = pitch % 12 in _BLACK
            width = _KEYBOARD_WIDTH * (0.62 if black else 1.0)
            key = QRectF(0, top, width, height)
            colour = sounding.get(pitch, QColor("#2b2b2b") if black else QColor("#fbfbfb"))
            painter.fillRect(key, colour)
            painter.setPen(QPen(edge, 0.8))
            if pitch % 12 in (0, 5):  # boundaries B|C and E|F between white keys
                painter.drawLine(QPointF(0, top + height), QPointF(_KEYBOARD_WIDTH, top + height))
            elif black:  # the boundary of the two white keys beside it runs through its middle
                middle = top + height / 2
                painter.drawLine(QPointF(width, middle), QPointF(_KEYBOARD_WIDTH, middle))
            if pitch % 12 == 0 and height >= 6:
                painter.setPen(QColor("#505050"))
                label = QRectF(0, top - 2, _KEYBOARD_WIDTH - 3, height + 4)
                painter.drawText(
                    label,
                    Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter,
                    _pitch_name(pitch),
                )
        painter.setPen(QPen(edge, 1.0))
        painter.drawLine(QPointF(_KEYBOARD_WIDTH, 0), QPointF(_KEYBOARD_WIDTH, strip.bottom()))

    def _paint_ruler(self, painter: QPainter, palette: QPalette) -> None:
        roll = self._roll_rect()
        ruler = QRectF(0, roll.bottom(), self.width(), _RULER_HEIGHT)
        painter.fillRect(ruler, palette.color(QPalette.ColorRole.Window))
        text = palette.color(QPalette.ColorRole.WindowText)
        painter.setPen(QPen(_mix(palette.color(QPalette.ColorRole.Window), text, 0.35), 1.0))
        painter.drawLine(QPointF(0, roll.bottom()), QPointF(self.width(), roll.bottom()))
        font = QFont(self.font())
        font.setPixelSize(10)
        painter.setFont(font)
        ticks, step = self._time_ticks()
        decimals = 0 if step >= 1 else 1
        painter.setPen(text)
        for tick, x in zip(ticks.tolist(), np.atleast_1d(self._x_of(ticks)).tolist(), strict=True):
            if x < roll.left() + 12 or x > roll.right() - 12:
                continue  # a label there would run into the keyboard strip or off the edge
            painter.drawLine(QPointF(x, roll.bottom()), QPointF(x, roll.bottom() + 4))
            label = QRectF(x - 30, roll.bottom() + 3, 60, _RULER_HEIGHT - 4)
            painter.drawText(label, Qt.AlignmentFlag.AlignCenter, f"{tick:.{decimals}f} s")


class FingeringView(QWidget):
    """The piano roll of a performance's fingering with per-hand statistics.

    Build it bare and fill it with :meth:`set_notes`, :meth:`set_fingering` and
    :meth:`set_statistics`; move the playhead with :meth:`set_current_time`.

    Signals
    -------
    noteClicked(int, float)
        A note was clicked: its index in the notes given and its onset in seconds of common time.
    exportRequested()
        The "Export PIG…" button was pressed (the application asks where to write).
    """

    noteClicked = Signal(int, float)
    exportRequested = Signal()

    STAT_ROWS = (
        "Notes",
        *(f"{i + 1} {name}" for i, name in enumerate(FINGER_NAMES)),
        "Crossings",
        "Widest step",
        "Confidence",
    )
    STAT_TIPS = (
        "Notes played by the hand (finger found)",
        *(f"Share of the hand's notes played by finger {i + 1}" for i in range(5)),
        "Consecutive notes whose finger order goes against their pitch order:\n"
        "the thumb passing under, or a finger crossing over it",
        "Largest pitch distance between consecutive notes, in semitones",
        "Mean confidence of the hand's notes (0..1)",
    )

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._notes: Notes | None = None
        self._fingering: NoteFingering | None = None
        self.canvas = RollCanvas()
        self.canvas.noteClicked.connect(self.noteClicked)
        self.summary_label = QLabel()
        self.summary_label.setWordWrap(True)
        self.stats_table = self._make_stats_table()
        self.unknown_label = QLabel()
        self.export_button = QPushButton("Export PIG…")
        self.export_button.setToolTip("Write the notes and their fingers as a PIG fingering file")
        self.export_button.clicked.connect(self.exportRequested)
        self._build_layout()
        self.set_statistics(None)
        self._refresh_summary()

    def _make_stats_table(self) -> QTableWidget:
        table = QTableWidget(len(self.STAT_ROWS), 2)
        table.setHorizontalHeaderLabels(["Left", "Right"])
        table.setVerticalHeaderLabels(list(self.STAT_ROWS))
        table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        table.setSelectionMode(QTableWidget.SelectionMode.NoSelection)
        table.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        table.verticalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        for row, tip in enumerate(self.STAT_TIPS):
            table.verticalHeaderItem(row).setToolTip(tip)
        for row in range(1, 6):
            table.verticalHeaderItem(row).setForeground(QColor("#202020"))
            table.verticalHeaderItem(row).setBackground(QColor(FINGER_COLORS[row - 1]))
        table.setSizeAdjustPolicy(QTableWidget.SizeAdjustPolicy.AdjustToContents)
        table.setVerticalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        table.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        return table

    def _build_layout(self) -> None:
        side = QVBoxLayout()
        title = QLabel("Fingering")
        font = title.font()
        font.setBold(True)
        font.setPointSizeF(font.pointSizeF() * 1.15)
        title.setFont(font)
        side.addWidget(title)
        side.addWidget(self.summary_label)
        side.addWidget(self.stats_table)
        side.addWidget(self.unknown_label)
        side.addWidget(self._legend())
        side.addStretch(1)
        side.addWidget(self.export_button)
        panel = QWidget()
        panel.setLayout(side)
        panel.setFixedWidth(290)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(4, 4, 4, 4)
        layout.addWidget(self.canvas, stretch=1)
        layout.addWidget(panel)

    def _legend(self) -> QWidget:
        legend = QWidget()
        grid = QGridLayout(legend)
        grid.setContentsMargins(0, 6, 0, 0)
        grid.setHorizontalSpacing(6)
        grid.setVerticalSpacing(2)
        entries = [(FINGER_COLORS[i], f"{i + 1} {FINGER_NAMES[i]}") for i in range(5)]
        entries.append((UNKNOWN_COLOR, "unknown"))
        for k, (colour, text) in enumerate(entries):
            swatch = QLabel()
            swatch.setFixedSize(14, 14)
            swatch.setStyleSheet(
                f"background: {colour}; border: 1px solid #555; border-radius: 3px;"
            )
            grid.addWidget(swatch, k // 2, 2 * (k % 2))
            grid.addWidget(QLabel(text), k // 2, 2 * (k % 2) + 1)
        note = QLabel("Outline: solid right hand, dashed left.\nFaded: low confidence.")
        note.setStyleSheet("color: palette(placeholder-text);")
        grid.addWidget(note, 3, 0, 1, 4)
        return legend

    # Model ------------------------------------------------------------------------------------

    def set_notes(self, notes: Notes | None, midi_offset_s: float = 0.0) -> None:
        """Show ``notes`` (on the MIDI clock) at common time ``t = tau + midi_offset_s``.

        The fingering and statistics are cleared until set again.
        """
        self._notes = notes
        notes = notes if notes is not None else Notes.empty()
        self.canvas.set_notes(
            notes.onset_s + midi_offset_s, notes.offset_s + midi_offset_s, notes.pitch
        )
        self._fingering = None
        self.set_statistics(None)
        self._refresh_summary()

    def set_fingering(self, fingering: NoteFingering | None) -> None:
        """Colour the notes by ``fingering`` (one entry per note given), or grey for ``None``."""
        self.canvas.set_fingering(fingering)
        self._fingering = fingering
        self._refresh_summary()

    def set_statistics(self, statistics: FingeringStatistics | None) -> None:
        """Fill the side table from ``statistics``, or empty it for ``None``."""
        for column, hand in enumerate(
            (None, None) if statistics is None else (statistics.left, statistics.right)
        ):
            for row, text in enumerate(_statistics_column(hand)):
                item = QTableWidgetItem(text)
                item.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
                self.stats_table.setItem(row, column, item)
        if statistics is None:
            self.unknown_label.setText("")
        else:
            self.unknown_label.setText(
                f"Unknown finger: {statistics.unknown} of {statistics.total} notes"
            )

    def set_current_time(self, time_s: float) -> None:
        """Move the playhead to ``time_s`` seconds of common time."""
        self.canvas.set_current_time(time_s)

    def _refresh_summary(self) -> None:
        count = self.canvas.note_count
        self.export_button.setEnabled(count > 0 and self._fingering is not None)
        if count == 0:
            self.summary_label.setText("No notes.")
        elif self._fingering is None:
            self.summary_label.setText(f"{count} notes. Fingering not analysed yet.")
        else:
            known = int(np.count_nonzero(self._fingering.known))
            self.summary_label.setText(f"{count} notes, finger found for {known}.")


def _statistics_column(hand: HandStatistics | None) -> list[str]:
    """The table's cells for one hand, in the order of :attr:`FingeringView.STAT_ROWS`."""
    if hand is None:
        return ["–"] * len(FingeringView.STAT_ROWS)
    cells = [str(hand.notes)]
    cells += [
        f"{share * 100:.0f} %  ({count})"
        for share, count in zip(hand.finger_share, hand.finger_counts, strict=True)
    ]
    cells.append(str(hand.crossings))
    spans = hand.max_span_semitones
    finite = spans[np.isfinite(spans)]
    cells.append(f"{finite.max():.0f}" if finite.size else "–")
    cells.append("–" if hand.mean_confidence is None else f"{hand.mean_confidence:.2f}")
    return cells
