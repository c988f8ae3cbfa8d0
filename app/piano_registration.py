"""Registering the piano by hand: corners of keys clicked in two or more camera views.

The dialog stays open beside the window while the camera views pick points: a click in a view
marks the chosen corner there. Three corners seen twice, not all on the keyboard's front edge,
give the pose (:func:`pipeline.reconstruction.registration.pose_from_clicks`); applying it is one
undoable edit, kept by the register stage (``piano_registration: "manual"``).
"""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QLabel,
    QListWidget,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from app.document import SessionDocument
from pipeline.core.errors import InputError
from pipeline.data.session import PianoFrame, pose_rows
from pipeline.reconstruction.registration import LANDMARKS, landmark_name, pose_from_clicks

INSTRUCTIONS = (
    "Choose a corner, then click it in every camera view that shows it (two at least). "
    "Three corners are enough; the front corners lie on one line, so include a black key's "
    "corner or a back corner. A drag still pans a view."
)


class ManualRegistrationDialog(QDialog):
    """Clicks of key corners per camera, the fitted pose and its residuals.

    Signals
    -------
    marksChanged(object marks)
        ``{camera: [(x, y, label)]}``: the clicks to draw in the views.
    """

    marksChanged = Signal(object)

    def __init__(self, document: SessionDocument, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Register Piano by Hand")
        self.document = document
        self.clicks: dict[tuple[str, str, str], dict[str, tuple[float, float]]] = {}
        self.pose = None
        self.corner_list = QListWidget()
        for landmark in LANDMARKS:
            self.corner_list.addItem(landmark_name(landmark))
        self.corner_list.setCurrentRow(0)
        self.result_label = QLabel("No pose yet.")
        self.result_label.setWordWrap(True)
        self.fit_button = QPushButton("Fit")
        self.fit_button.clicked.connect(self.fit)
        self.clear_button = QPushButton("Clear Clicks")
        self.clear_button.clicked.connect(self.clear)
        self.buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Apply | QDialogButtonBox.StandardButton.Close
        )
        self.apply_button = self.buttons.button(QDialogButtonBox.StandardButton.Apply)
        self.apply_button.setEnabled(False)
        self.apply_button.clicked.connect(self.apply)
        self.buttons.rejected.connect(self.reject)
        self._build_layout()
        self._show_counts()

    def _build_layout(self) -> None:
        layout = QVBoxLayout(self)
        instructions = QLabel(INSTRUCTIONS)
        instructions.setWordWrap(True)
        layout.addWidget(instructions)
        units = self.document.session.units or "m"
        layout.addWidget(QLabel(f"The calibration's unit: {units}"))
        layout.addWidget(self.corner_list)
        layout.addWidget(self.fit_button)
        layout.addWidget(self.clear_button)
        layout.addWidget(self.result_label)
        layout.addWidget(self.buttons)

    @property
    def current_landmark(self) -> tuple[str, str, str]:
        return LANDMARKS[max(self.corner_list.currentRow(), 0)]

    def add_click(self, camera: str, x: float, y: float) -> None:
        """The current corner seen at image pixel ``(x, y)`` of ``camera`` (a second click in
        the same view moves it)."""
        self.clicks.setdefault(self.current_landmark, {})[camera] = (float(x), float(y))
        self.pose = None
        self.apply_button.setEnabled(False)
        self._show_counts()

    def clear(self) -> None:
        self.clicks.clear()
        self.pose = None
        self.apply_button.setEnabled(False)
        self.result_label.setText("No pose yet.")
        self._show_counts()

    def _show_counts(self) -> None:
        for row, landmark in enumerate(LANDMARKS):
            views = self.clicks.get(landmark, {})
            seen = f"  ({len(views)} views: {', '.join(views)})" if views else ""
            self.corner_list.item(row).setText(landmark_name(landmark) + seen)
        marks: dict[str, list[tuple[float, float, str]]] = {}
        for landmark, views in self.clicks.items():
            for camera, (x, y) in views.items():
                marks.setdefault(camera, []).append((x, y, landmark_name(landmark)))
        self.marksChanged.emit(marks)

    def fit(self) -> bool:
        """Fit the pose to the clicks; its residuals (mm) are shown. Returns whether it fitted."""
        try:
            pose, residuals = pose_from_clicks(self.document.capture.world_calibration, self.clicks)
        except InputError as error:
            self.result_label.setText(str(error))
            return False
        self.pose = pose
        shown = ", ".join(f"{landmark_name(m)} {1000 * r:.1f} mm" for m, r in residuals.items())
        self.result_label.setText(f"Fitted. Residuals: {shown}.")
        self.apply_button.setEnabled(True)
        return True

    def apply(self) -> None:
        """The fitted pose into the session, as one undoable edit."""
        if self.pose is None:
            return
        units = self.document.session.units
        frame = PianoFrame(units, pose_rows(self.pose), "manual")
        self.document.set_piano_frame(frame, "Register Piano by Hand")
        self.result_label.setText(self.result_label.text() + " Applied.")
