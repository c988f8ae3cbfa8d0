"""The Detect and Import Keypoints dialogs: OK only for choices that make sense, and what they
hand to the job."""

from __future__ import annotations

import pytest

from app.dialogs import DetectDialog, ImportKeypointsDialog

CAMERAS = ("cam0", "cam1", "cam2")


@pytest.fixture
def model(tmp_path):
    path = tmp_path / "hands.onnx"
    path.write_bytes(b"model")
    return path


def test_detect_needs_an_existing_model(qtbot, tmp_path, model):
    dialog = DetectDialog(CAMERAS, dict.fromkeys(CAMERAS, True))
    qtbot.addWidget(dialog)
    assert dialog.ok_enabled and dialog.options().model is None  # the built-in detector
    dialog.detector_field.edit.setText(str(model))
    assert not dialog.ok_enabled and "goes with a keypoint model" in dialog.problem_label.text()
    dialog.detector_field.edit.setText("")
    dialog.model_field.edit.setText(str(tmp_path / "missing.onnx"))
    assert not dialog.ok_enabled and "no such file" in dialog.problem_label.text()
    dialog.model_field.edit.setText(str(model))
    assert dialog.ok_enabled
    dialog.detector_field.edit.setText(str(tmp_path / "detector.onnx"))
    assert not dialog.ok_enabled  # a detector named must exist too


def test_detect_offers_only_cameras_with_a_video(qtbot, model):
    dialog = DetectDialog(CAMERAS, {"cam0": True, "cam1": False, "cam2": True}, model=str(model))
    qtbot.addWidget(dialog)
    assert not dialog.camera_boxes["cam1"].isEnabled()
    assert not dialog.camera_boxes["cam1"].isChecked()
    options = dialog.options()
    assert options.cameras == ("cam0", "cam2") and options.model == str(model)
    assert options.detector is None and options.device is None
    for box in dialog.camera_boxes.values():
        box.setChecked(False)
    assert not dialog.ok_enabled and "at least one camera" in dialog.problem_label.text()


def test_detect_offers_cuda_only_where_onnxruntime_has_it(qtbot, model):
    without = DetectDialog(CAMERAS, dict.fromkeys(CAMERAS, True), cuda_available=False)
    with_cuda = DetectDialog(CAMERAS, dict.fromkeys(CAMERAS, True), cuda_available=True)
    qtbot.addWidget(without)
    qtbot.addWidget(with_cuda)
    cuda = without.device_box.findData("cuda")
    assert not without.device_box.model().item(cuda).isEnabled()
    assert with_cuda.device_box.model().item(cuda).isEnabled()
    with_cuda.device_box.setCurrentIndex(cuda)
    assert with_cuda.options().device == "cuda"


def test_import_into_a_session_without_keypoints_needs_every_camera(qtbot, tmp_path):
    files = [tmp_path / f"{camera}.json" for camera in CAMERAS]
    for path in files:
        path.write_text("[]")
    dialog = ImportKeypointsDialog(CAMERAS, has_keypoints=False)
    qtbot.addWidget(dialog)
    assert not dialog.ok_enabled
    dialog.source_fields["cam0"].edit.setText(str(files[0]))
    assert not dialog.ok_enabled and "give cam1, cam2 too" in dialog.problem_label.text()
    for camera, path in zip(CAMERAS, files, strict=True):
        dialog.source_fields[camera].edit.setText(str(path))
    assert dialog.ok_enabled
    assert dialog.options().sources == {c: str(p) for c, p in zip(CAMERAS, files, strict=True)}


def test_import_of_some_cameras_keeps_the_others(qtbot, tmp_path):
    (tmp_path / "cam1.npy").write_bytes(b"")
    dialog = ImportKeypointsDialog(CAMERAS, has_keypoints=True)
    qtbot.addWidget(dialog)
    dialog.source_fields["cam1"].edit.setText(str(tmp_path / "cam1.npy"))
    assert dialog.ok_enabled
    dialog.source_fields["cam2"].edit.setText(str(tmp_path / "missing.npy"))
    assert not dialog.ok_enabled and "no such file" in dialog.problem_label.text()
    dialog.source_fields["cam2"].edit.setText(str(tmp_path))
    assert not dialog.ok_enabled and "is a folder" in dialog.problem_label.text()
    dialog.format_box.setCurrentIndex(dialog.format_box.findData("openpose"))
    assert dialog.ok_enabled  # an OpenPose camera is a folder of per-frame files


def test_import_format_sets_the_handedness_and_the_kind_of_path(qtbot):
    dialog = ImportKeypointsDialog(CAMERAS, has_keypoints=True)
    qtbot.addWidget(dialog)
    formats = {dialog.format_box.itemData(i): i for i in range(dialog.format_box.count())}
    assert set(formats) == {"mediapipe", "openpose", "wholebody", "array"}
    dialog.format_box.setCurrentIndex(formats["mediapipe"])
    assert dialog.swap_box.isChecked()  # MediaPipe Hands names hands as in a mirror
    assert not dialog.source_fields["cam0"].folder
    dialog.format_box.setCurrentIndex(formats["openpose"])
    assert not dialog.swap_box.isChecked()
    assert dialog.source_fields["cam0"].folder  # OpenPose writes a folder per camera
    assert dialog.options().format == "openpose"
