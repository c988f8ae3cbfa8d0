"""The fingering piano roll: colours, playhead, tooltip, clicks, statistics and export."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import QEvent, QPoint, QPointF, Qt
from PySide6.QtGui import QColor, QHelpEvent, QWheelEvent
from PySide6.QtWidgets import QApplication, QToolTip

from pipeline.core.midi import Notes
from pipeline.reconstruction.fingering import NoteFingering, fingering_statistics
from widgets.fingering_view import FINGER_COLORS, UNKNOWN_COLOR, FingeringView

OFFSET_S = 0.25


def _model():
    notes = Notes([0.5, 0.5, 1.8, 3.0], [1.5, 1.5, 2.8, 4.0], [60, 64, 48, 67])
    fingering = NoteFingering(
        np.array([1, 1, 0, -1]), np.array([1, 3, 5, 0]), np.array([1.0, 0.3, 0.9, 0.0])
    )
    return notes, fingering


def _shown(qtbot, view: FingeringView) -> FingeringView:
    qtbot.addWidget(view)
    view.resize(1000, 420)
    view.show()
    qtbot.waitExposed(view)
    return view


def _filled(qtbot) -> FingeringView:
    notes, fingering = _model()
    view = _shown(qtbot, FingeringView())
    view.set_notes(notes, OFFSET_S)
    view.set_fingering(fingering)
    view.set_statistics(fingering_statistics(fingering, notes))
    return view


def _colour_inside(view: FingeringView, index: int) -> QColor:
    """The colour painted in note ``index``, right of its label."""
    rect = view.canvas.note_rect(index)
    image = view.canvas.grab().toImage()
    point = QPoint(int(rect.left() + 0.75 * rect.width()), int(rect.center().y()))
    return image.pixelColor(point)


def _close(a: QColor, b: QColor, tolerance: int = 6) -> bool:
    return all(abs(x - y) <= tolerance for x, y in zip(a.getRgb()[:3], b.getRgb()[:3], strict=True))


def test_a_bare_view_shows_no_notes_and_cannot_export(qtbot):
    view = _shown(qtbot, FingeringView())
    assert view.summary_label.text() == "No notes."
    assert not view.export_button.isEnabled()
    assert view.stats_table.item(0, 0).text() == "–"
    assert view.canvas.note_at(QPointF(300, 100)) is None
    assert not view.grab().isNull()


def test_notes_are_painted_in_their_finger_s_colour(qtbot):
    view = _filled(qtbot)
    assert _close(_colour_inside(view, 0), QColor(FINGER_COLORS[0]))  # right thumb
    assert _close(_colour_inside(view, 2), QColor(FINGER_COLORS[4]))  # left little finger
    assert _close(_colour_inside(view, 3), QColor(UNKNOWN_COLOR))
    # Low confidence fades the colour toward white.
    faded, full = _colour_inside(view, 1), QColor(FINGER_COLORS[2])
    assert not _close(faded, full) and faded.lightness() > full.lightness()


def test_without_a_fingering_every_note_is_grey_and_export_is_off(qtbot):
    notes, _ = _model()
    view = _shown(qtbot, FingeringView())
    view.set_notes(notes, OFFSET_S)
    assert all(_close(_colour_inside(view, i), QColor(UNKNOWN_COLOR)) for i in range(4))
    assert not view.export_button.isEnabled()
    assert "not analysed" in view.summary_label.text()


def test_notes_sit_at_their_common_time(qtbot):
    view = _filled(qtbot)
    canvas = view.canvas
    left_of = [canvas.note_rect(i).left() for i in range(4)]
    start, end = canvas.view_range_s
    roll_left, width = 46.0, canvas.width() - 46.0
    expected = roll_left + (0.5 + OFFSET_S - start) / (end - start) * width
    assert left_of[0] == pytest.approx(expected)
    assert left_of[0] == left_of[1] < left_of[2] < left_of[3]
    # Higher pitches are drawn higher.
    assert canvas.note_rect(3).top() < canvas.note_rect(1).top() < canvas.note_rect(0).top()


def test_the_playhead_is_followed(qtbot):
    view = _filled(qtbot)
    view.set_current_time(1.0)
    first = view.canvas.view_range_s
    assert first[0] <= 1.0 <= first[1]
    view.set_current_time(30.0)
    start, end = view.canvas.view_range_s
    assert start < 30.0 < end and start > first[1]
    view.set_current_time(30.5)  # a small step keeps the view still
    assert view.canvas.view_range_s == (start, end)


def test_hovering_a_note_tells_its_pitch_time_hand_finger_and_confidence(qtbot):
    view = _filled(qtbot)
    canvas = view.canvas
    assert canvas.note_at(canvas.note_rect(1).center()) == 1
    text = _tooltip_at(canvas, canvas.note_rect(1).center())
    assert text.splitlines() == [
        "E4 (MIDI 64)",
        "0.750 s – 1.750 s",
        "Right hand, finger 3 (middle)",
        "Confidence 0.30",
    ]
    assert "Left hand, finger 5" in _tooltip_at(canvas, canvas.note_rect(2).center())
    assert "unknown" in _tooltip_at(canvas, canvas.note_rect(3).center())


def _tooltip_at(widget, pos: QPointF) -> str:
    QToolTip.hideText()
    point = pos.toPoint()
    QApplication.sendEvent(
        widget, QHelpEvent(QEvent.Type.ToolTip, point, widget.mapToGlobal(point))
    )
    return QToolTip.text() if QToolTip.isVisible() else ""


def test_clicking_a_note_emits_its_index_and_common_onset(qtbot):
    view = _filled(qtbot)
    centre = view.canvas.note_rect(2).center().toPoint()
    with qtbot.waitSignal(view.noteClicked) as signal:
        qtbot.mouseClick(view.canvas, Qt.MouseButton.LeftButton, pos=centre)
    assert signal.args == [2, pytest.approx(1.8 + OFFSET_S)]
    with qtbot.assertNotEmitted(view.noteClicked):
        qtbot.mouseClick(view.canvas, Qt.MouseButton.LeftButton, pos=QPoint(60, 5))


def test_the_side_table_shows_each_hand_s_statistics(qtbot):
    view = _filled(qtbot)
    table = view.stats_table
    rows = {table.verticalHeaderItem(r).text(): r for r in range(table.rowCount())}
    assert table.item(rows["Notes"], 0).text() == "1"
    assert table.item(rows["Notes"], 1).text() == "2"
    assert table.item(rows["5 little"], 0).text() == "100 %  (1)"
    assert table.item(rows["3 middle"], 1).text() == "50 %  (1)"
    assert table.item(rows["Widest step"], 1).text() == "4"
    assert table.item(rows["Confidence"], 1).text() == "0.65"
    assert view.unknown_label.text() == "Unknown finger: 1 of 4 notes"
    view.set_statistics(None)
    assert table.item(rows["Notes"], 1).text() == "–" and view.unknown_label.text() == ""


def test_the_export_button_asks_the_application_to_export(qtbot):
    view = _filled(qtbot)
    assert view.export_button.isEnabled()
    with qtbot.waitSignal(view.exportRequested):
        view.export_button.click()


def test_a_fingering_of_other_notes_is_refused(qtbot):
    view = _filled(qtbot)
    with pytest.raises(ValueError, match="3 notes for 4 notes"):
        view.set_fingering(NoteFingering.unknown(3))


def _wheel(widget, steps: int, modifiers=Qt.KeyboardModifier.NoModifier) -> None:
    centre = QPointF(widget.width() / 2, widget.height() / 2)
    event = QWheelEvent(
        centre,
        widget.mapToGlobal(centre),
        QPoint(0, 0),
        QPoint(0, 120 * steps),
        Qt.MouseButton.NoButton,
        modifiers,
        Qt.ScrollPhase.NoScrollPhase,
        False,
    )
    QApplication.sendEvent(widget, event)


def test_ctrl_wheel_zooms_and_the_wheel_scrolls(qtbot):
    view = _filled(qtbot)
    canvas = view.canvas
    start, end = canvas.view_range_s
    _wheel(canvas, 1, Qt.KeyboardModifier.ControlModifier)
    zoomed = canvas.view_range_s
    assert zoomed[1] - zoomed[0] == pytest.approx(0.8 * (end - start))
    _wheel(canvas, -2)  # scrolling the wheel down moves on in time
    later = canvas.view_range_s
    assert later[0] > zoomed[0] and later[1] - later[0] == pytest.approx(zoomed[1] - zoomed[0])


def test_the_finger_colours_are_five_distinct_colours():
    colours = {QColor(c).name() for c in FINGER_COLORS}
    assert len(colours) == 5 and QColor(UNKNOWN_COLOR).name() not in colours
