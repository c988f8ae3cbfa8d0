"""The Pipeline menu's two input dialogs: detecting keypoints with a model, importing another
tool's keypoints.

Each dialog only gathers choices and checks them as they are made (OK stays disabled, with the
reason under the form, until they make sense); the window runs the job. ``options()`` returns
what was chosen, picklable, for the worker process.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QFileDialog,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

#: Import formats as the dialog offers them: (label, the pipeline's format name, file filter).
IMPORT_FORMATS = (
    ("MediaPipe Hands (JSON)", "mediapipe", "JSON files (*.json)"),
    ("OpenPose (folder of *_keypoints.json)", "openpose", ""),
    ("ViTPose / MMPose whole-body (JSON)", "wholebody", "JSON files (*.json)"),
    ("Arrays, as HaMeR tools write them (.npy, .npz)", "array", "Arrays (*.npy *.npz)"),
)

DEVICES = (("Automatic (CUDA when present)", None), ("CPU", "cpu"), ("CUDA", "cuda"))


@dataclass(frozen=True)
class DetectOptions:
    """What to detect with: the model (``None``: the built-in MediaPipe Hands), an optional
    whole-frame detector, cameras, device."""

    model: str | None
    detector: str | None
    cameras: tuple[str, ...]
    device: str | None


@dataclass(frozen=True)
class ImportOptions:
    """What to import: the format, camera -> file (or OpenPose folder), the handedness swap."""

    format: str
    sources: dict[str, str]
    swap_handedness: bool


class PathField(QWidget):
    """A line edit with a Browse button for a file (or a folder)."""

    def __init__(self, caption: str, file_filter: str = "", parent: QWidget | None = None):
        super().__init__(parent)
        self.caption = caption
        self.file_filter = file_filter
        self.folder = False
        self.edit = QLineEdit()
        self.edit.setClearButtonEnabled(True)
        browse = QPushButton("Browse…")
        browse.clicked.connect(self.browse)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.edit, 1)
        layout.addWidget(browse)

    @property
    def path(self) -> str:
        return self.edit.text().strip()

    def browse(self) -> None:
        if self.folder:
            chosen = QFileDialog.getExistingDirectory(self, self.caption, self.path)
        else:
            chosen, _ = QFileDialog.getOpenFileName(self, self.caption, self.path, self.file_filter)
        if chosen:
            self.edit.setText(chosen)


class _FormDialog(QDialog):
    """A dialog whose OK is enabled only while :meth:`problem` finds nothing to say."""

    def __init__(self, title: str, parent: QWidget | None) -> None:
        super().__init__(parent)
        self.setWindowTitle(title)
        self.setMinimumWidth(560)
        self.layout_ = QVBoxLayout(self)
        self.problem_label = QLabel()
        self.problem_label.setWordWrap(True)
        self.problem_label.setStyleSheet("color: #e5534b;")
        self.buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel
        )
        self.buttons.accepted.connect(self.accept)
        self.buttons.rejected.connect(self.reject)

    def finish_layout(self) -> None:
        self.layout_.addWidget(self.problem_label)
        self.layout_.addWidget(self.buttons)
        self.check()

    def problem(self) -> str:
        raise NotImplementedError

    def check(self, *_args) -> None:
        problem = self.problem()
        self.problem_label.setText(problem)
        self.problem_label.setVisible(bool(problem))
        self.buttons.button(QDialogButtonBox.StandardButton.Ok).setEnabled(not problem)

    @property
    def ok_enabled(self) -> bool:
        return self.buttons.button(QDialogButtonBox.StandardButton.Ok).isEnabled()


def _camera_boxes(cameras: Sequence[str], videos: Mapping[str, bool], on_change) -> dict:
    boxes = {}
    for camera in cameras:
        box = QCheckBox(camera)
        has_video = videos.get(camera, False)
        box.setChecked(has_video)
        box.setEnabled(has_video)
        if not has_video:
            box.setToolTip(f"{camera} has no video to detect hands in")
        box.toggled.connect(on_change)
        boxes[camera] = box
    return boxes


class DetectDialog(_FormDialog):
    """Detect Keypoints: an ONNX keypoint model (whole-frame or crop), an optional whole-frame
    hand detector for crop models, the cameras (those with a video) and the device."""

    def __init__(
        self,
        cameras: Sequence[str],
        videos: Mapping[str, bool],
        *,
        model: str = "",
        detector: str = "",
        cuda_available: bool = False,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__("Detect Keypoints", parent)
        form = QFormLayout()
        self.model_field = PathField("Choose a hand keypoint model", "ONNX models (*.onnx)")
        self.model_field.edit.setText(model)
        self.model_field.edit.setPlaceholderText("built-in MediaPipe Hands, or a model (.onnx)")
        self.detector_field = PathField(
            "Choose a whole-frame hand detector", "ONNX models (*.onnx)"
        )
        self.detector_field.edit.setText(detector)
        self.detector_field.edit.setPlaceholderText("optional, for a crop model (.onnx)")
        self.detector_field.setToolTip(
            "A whole-frame hand detector finds the hands where tracking them from the previous "
            "frame's keypoints loses them"
        )
        self.device_box = QComboBox()
        for label, device in DEVICES:
            self.device_box.addItem(label, device)
        if not cuda_available:
            cuda = self.device_box.model().item(2)
            cuda.setEnabled(False)
            cuda.setToolTip("onnxruntime has no CUDA provider here")
        form.addRow("Keypoint model", self.model_field)
        form.addRow("Hand detector", self.detector_field)
        form.addRow("Device", self.device_box)
        self.layout_.addLayout(form)
        group = QGroupBox("Cameras")
        row = QHBoxLayout(group)
        self.camera_boxes = _camera_boxes(cameras, videos, self.check)
        for box in self.camera_boxes.values():
            row.addWidget(box)
        row.addStretch(1)
        self.layout_.addWidget(group)
        note = QLabel("Cameras left out keep their keypoints.")
        note.setStyleSheet("color: palette(mid);")
        self.layout_.addWidget(note)
        self.model_field.edit.textChanged.connect(self.check)
        self.detector_field.edit.textChanged.connect(self.check)
        self.finish_layout()

    def problem(self) -> str:
        model, detector = self.model_field.path, self.detector_field.path
        if model and not Path(model).is_file():
            return f"{model}: no such file."
        if detector and not model:
            return "A hand detector goes with a keypoint model: the built-in one has its own."
        if detector and not Path(detector).is_file():
            return f"{detector}: no such file."
        if not any(box.isChecked() for box in self.camera_boxes.values()):
            return "Choose at least one camera with a video."
        return ""

    def options(self) -> DetectOptions:
        cameras = tuple(name for name, box in self.camera_boxes.items() if box.isChecked())
        return DetectOptions(
            model=self.model_field.path or None,
            detector=self.detector_field.path or None,
            cameras=cameras,
            device=self.device_box.currentData(),
        )


class ImportKeypointsDialog(_FormDialog):
    """Import Keypoints: a format and one file per camera; cameras left empty keep theirs (a
    session without keypoints yet needs every camera)."""

    def __init__(
        self,
        cameras: Sequence[str],
        *,
        has_keypoints: bool,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__("Import Keypoints", parent)
        self.has_keypoints = has_keypoints
        form = QFormLayout()
        self.format_box = QComboBox()
        for label, name, _ in IMPORT_FORMATS:
            self.format_box.addItem(label, name)
        form.addRow("Format", self.format_box)
        self.source_fields = {}
        for camera in cameras:
            field = PathField(f"Keypoints of {camera}")
            field.edit.textChanged.connect(self.check)
            form.addRow(camera, field)
            self.source_fields[camera] = field
        self.swap_box = QCheckBox("The tool's left and right hands are the other way round")
        form.addRow("", self.swap_box)
        self.layout_.addLayout(form)
        self.format_box.currentIndexChanged.connect(self._format_changed)
        self._format_changed(0)
        self.finish_layout()

    def _format_changed(self, index: int) -> None:
        _, name, file_filter = IMPORT_FORMATS[index]
        for field in self.source_fields.values():
            field.folder = name == "openpose"
            field.file_filter = file_filter
        # MediaPipe's classic Hands labels hands as in a mirror (see
        # pipeline.reconstruction.keypoint_import).
        self.swap_box.setChecked(name == "mediapipe")
        self.swap_box.setToolTip(
            "MediaPipe Hands names the hands as if the image were mirrored: on ordinary footage "
            "its Left is the subject's right hand."
            if name == "mediapipe"
            else ""
        )
        self.check()

    def problem(self) -> str:
        chosen = {camera: f.path for camera, f in self.source_fields.items() if f.path}
        if not chosen:
            return "Give the keypoint file of at least one camera."
        folders = self.format_box.currentData() == "openpose"
        for path in chosen.values():
            if not Path(path).exists():
                return f"{path}: no such file or folder."
            if Path(path).is_dir() and not folders:
                return f"{path} is a folder: this format is read from a file."
        if not self.has_keypoints and len(chosen) < len(self.source_fields):
            missing = [camera for camera in self.source_fields if camera not in chosen]
            return f"The session has no keypoints yet: give {', '.join(missing)} too."
        return ""

    def options(self) -> ImportOptions:
        return ImportOptions(
            format=self.format_box.currentData(),
            sources={camera: f.path for camera, f in self.source_fields.items() if f.path},
            swap_handedness=self.swap_box.isChecked(),
        )


def accepted(dialog: QDialog) -> bool:
    """Run ``dialog`` modally; whether it was accepted (tests replace this)."""
    dialog.setWindowModality(Qt.WindowModality.WindowModal)
    return dialog.exec() == QDialog.DialogCode.Accepted
