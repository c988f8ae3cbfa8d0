"""A read-only summary of a capture: its name, folder, cameras, offsets, MIDI and notes."""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QFormLayout,
    QHeaderView,
    QLabel,
    QPlainTextEdit,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from pipeline.data.capture import Capture


class SessionSummary(QWidget):
    """Shows a :class:`~pipeline.data.capture.Capture`; call :meth:`set_capture` to change it."""

    CAMERA_COLUMNS = ("Camera", "Image size", "Video", "Offset (frames)")

    def __init__(self, capture: Capture | None = None, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.name_label = QLabel()
        self.name_label.setObjectName("sessionName")
        font = self.name_label.font()
        font.setPointSizeF(font.pointSizeF() * 1.6)
        font.setBold(True)
        self.name_label.setFont(font)
        self.folder_label = QLabel()
        self.folder_label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.timing_label = QLabel()
        self.midi_label = QLabel()
        self.cameras_table = QTableWidget(0, len(self.CAMERA_COLUMNS))
        self.cameras_table.setHorizontalHeaderLabels(self.CAMERA_COLUMNS)
        self.cameras_table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.cameras_table.verticalHeader().setVisible(False)
        self.cameras_table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.notes_view = QPlainTextEdit()
        self.notes_view.setReadOnly(True)
        self.notes_view.setPlaceholderText("No notes")
        self._build_layout()
        self.set_capture(capture)

    def _build_layout(self) -> None:
        form = QFormLayout()
        form.addRow("Folder", self.folder_label)
        form.addRow("Timing", self.timing_label)
        form.addRow("MIDI", self.midi_label)
        layout = QVBoxLayout(self)
        layout.addWidget(self.name_label)
        layout.addLayout(form)
        layout.addWidget(QLabel("Cameras"))
        layout.addWidget(self.cameras_table, stretch=2)
        layout.addWidget(QLabel("Notes"))
        layout.addWidget(self.notes_view, stretch=1)

    def set_capture(self, capture: Capture | None) -> None:
        """Show ``capture``, or an empty state for ``None``."""
        if capture is None:
            self.name_label.setText("No session open")
            self.folder_label.setText("Use File > Open to open a capture session folder.")
            for label in (self.timing_label, self.midi_label):
                label.setText("")
            self.cameras_table.setRowCount(0)
            self.notes_view.setPlainText("")
            return
        session = capture.session
        self.name_label.setText(session.name)
        self.folder_label.setText(str(session.root))
        self.timing_label.setText(
            f"{session.fps:g} fps, {len(session.cameras)} cameras, "
            f"MIDI offset {session.sync.midi_offset_s * 1000:+.1f} ms"
        )
        self.midi_label.setText(_midi_summary(capture))
        self._fill_cameras(capture)
        self.notes_view.setPlainText(session.notes)

    def _fill_cameras(self, capture: Capture) -> None:
        session = capture.session
        self.cameras_table.setRowCount(len(session.cameras))
        for row, camera in enumerate(session.cameras):
            video = session.videos.get(camera, "(keypoints only)")
            offset = session.sync.camera_offsets[camera]
            width, height = capture.calibration[camera].size
            name = camera + (" (reference)" if row == 0 else "")
            cells = (name, f"{width} x {height}", video, f"{offset:+.2f}")
            for column, text in enumerate(cells):
                self.cameras_table.setItem(row, column, QTableWidgetItem(text))


def _midi_summary(capture: Capture) -> str:
    performance = capture.performance
    notes = performance.notes
    text = f"{capture.session.midi}: {len(notes)} notes over {performance.duration_s:.1f} s"
    if performance.warnings:
        count = len(performance.warnings)
        text += f" ({count} warning{'s' if count > 1 else ''}: {performance.warnings[0]})"
    return text
