"""The main window under a real Qt platform (a virtual display in CI): the curation loop."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QMessageBox

from app.document import autosave_path
from app.main_window import MainWindow
from pipeline.core.errors import InputError
from pipeline.data.capture import load_capture
from pipeline.reconstruction.inspection import list_detections
from pipeline.stages import STAGES
from tests.app.conftest import wait_loaded
from tests.sessions import write_minimal_session
from tests.test_cli import run_main
from widgets.session_summary import SessionSummary

JOB_TIMEOUT_MS = 120_000


def run_action(qtbot, window, action) -> list:
    """Trigger a job's action; wait for the job and for the results it wrote to arrive."""
    with qtbot.waitSignal(window.jobs.finished, timeout=JOB_TIMEOUT_MS) as blocker:
        action.trigger()
    wait_loaded(qtbot, window)
    return blocker.args


# ----------------------------------------------------------------------------------------------
# Opening


def test_window_shows_name_cameras_and_notes(window_on, tmp_path):
    folder = write_minimal_session(
        tmp_path / "take_07",
        cameras=("left", "top", "right"),
        notes="Bars 1-16, second take.",
        sync={"camera_offsets": {"top": 3.5}, "midi_offset_s": 0.125},
    )
    window = window_on(folder)
    summary = window.summary
    assert window.windowTitle().startswith("take_07")
    assert summary.name_label.text() == "take_07"
    table = summary.cameras_table
    assert [table.item(r, 0).text() for r in range(table.rowCount())] == [
        "left (reference)",
        "top",
        "right",
    ]
    assert table.item(1, 3).text() == "+3.50"
    assert summary.midi_label.text().startswith("performance.mid: 4 notes over 2.6 s")
    assert window.camera_grid.cameras == ("left", "top", "right")
    assert window.sync_panel.camera_offset("top") == 3.5
    assert not window.grab().isNull()


def test_opening_a_bad_session_keeps_the_current_one(window_on, tmp_path, no_dialogs):
    good = write_minimal_session(tmp_path / "good")
    window = window_on(good)
    assert not window.open_session(tmp_path / "missing")
    assert window.document.session.name == "good"
    assert len(no_dialogs) == 1 and "no such session file" in no_dialogs[0][1]


def test_the_menus_hold_every_action(window_on, tmp_path):
    window = window_on(write_minimal_session(tmp_path / "s"))
    menus = {
        action.text().replace("&", ""): [a.text().replace("&", "") for a in action.menu().actions()]
        for action in window.menuBar().actions()
    }
    assert {"Open Session…", "Open Recent", "Save", "Save As…", "Export"} <= set(menus["File"])
    assert "Import a FürElise Piece…" in menus["File"]
    assert menus["Edit"][:2] == ["Undo", "Redo"]
    pipeline = [text.split("  ")[0] for text in menus["Pipeline"]]
    for name in ("Auto-sync", "Detect Keypoints…", "Import Keypoints…", "Triangulate", "Filter",
                 "Fit Hands", "Refine with MIDI (IK)", "Evaluate", "Run All"):  # fmt: skip
        assert name in pipeline
    assert "Timeline" in menus["View"] and "3D View" in menus["View"]


def test_opening_shows_a_wait_cursor_and_takes_it_back(window_on, tmp_path, monkeypatch):
    from PySide6.QtGui import QGuiApplication

    window = window_on(write_minimal_session(tmp_path / "first"))
    cursors = []
    original = QGuiApplication.setOverrideCursor
    monkeypatch.setattr(
        QGuiApplication, "setOverrideCursor", lambda c: (cursors.append(c), original(c))
    )
    assert window.open_session(write_minimal_session(tmp_path / "second"))
    assert cursors and cursors[0] == Qt.CursorShape.WaitCursor
    assert QGuiApplication.overrideCursor() is None
    assert not window.open_session(tmp_path / "missing")  # a refused session too
    assert QGuiApplication.overrideCursor() is None


def test_recent_sessions_are_remembered(window_on, tmp_path, settings):
    first = write_minimal_session(tmp_path / "first")
    second = write_minimal_session(tmp_path / "second")
    window = window_on(first)
    window.open_session(second)
    assert window.recent_sessions()[:2] == [str(second.resolve()), str(first.resolve())]
    assert [a.text() for a in window.recent_menu.actions()][:2] == window.recent_sessions()[:2]


# ----------------------------------------------------------------------------------------------
# Navigating


def test_keyboard_steps_frames(window_on, qtbot, processed_copy):
    window = window_on(processed_copy)
    window.playback.set_frame(20)
    window.step_actions[0].trigger()
    assert window.playback.frame == 21
    window.step_actions[3].trigger()  # shift+left
    assert window.playback.frame == 11
    assert window.timeline.frame == 11
    assert window.play_action.shortcut().toString() == "Space"


def test_a_frame_change_reaches_every_view(window_on, qtbot, processed_copy):
    window = window_on(processed_copy)
    for frame in (38, 39, 40):  # scrubbing: the 3D view renders the newest once
        window.playback.set_frame(frame)
    qtbot.waitUntil(lambda: window.scene3d.frame == 40, timeout=2000)
    assert window.timeline.frame == 40
    overlay = window.camera_grid.view("cam1").overlay
    assert overlay is not None and (overlay.state > 0).any()


def test_the_3d_view_shows_the_fitted_hands_as_meshes(window_on, qtbot, processed_copy):
    window = window_on(processed_copy)
    scene = window.scene3d
    assert scene.hand_style == "mesh"
    window.playback.set_frame(60)
    qtbot.waitUntil(lambda: scene.frame == 60, timeout=2000)
    points = np.asarray(scene.hand_meshes[1].points)
    wrist = window.data.motion.joints[60, 1, 0]
    assert np.linalg.norm(points.mean(axis=0) - wrist) < 0.1  # the right hand's mesh is there
    scene.set_hand_style("skeleton")
    window.data.reload_results()  # a stage finished: the user's choice of style stays
    assert scene.hand_style == "skeleton"


def test_a_fit_of_another_hand_model_is_shown_as_skeletons(window_on, processed_copy):
    # As a dataset piece fitted with the official MANO files would be: the built-in model's
    # mesh does not wear its joints.
    for stage in ("fit", "ik"):
        path = STAGES[stage].result_path(processed_copy)
        with np.load(path) as saved:
            arrays = {key: saved[key] for key in saved.files}
        arrays["joints"] = arrays["joints"] + np.float32(0.01)
        np.savez(path, **arrays)
    window = window_on(processed_copy)
    assert window.scene3d.hand_style == "skeleton"
    assert not window.scene3d.toggle_actions["mesh"].isEnabled()
    assert "showing skeletons, not meshes" in window.log_view.toPlainText()


# ----------------------------------------------------------------------------------------------
# Editing


def test_an_offset_edit_is_undoable_and_makes_triangulation_stale(window_on, processed_copy):
    window = window_on(processed_copy)
    assert "triangulate ✓" in window.stage_label.text()
    original = window.document.offsets.camera_offsets["cam2"]
    window.sync_panel.cameraOffsetEdited.emit("cam2", 1.5)
    assert window.document.offsets.camera_offsets["cam2"] == 1.5
    assert window.windowTitle().split(" — ")[0].endswith("*")
    assert "triangulate stale" in window.stage_label.text()
    assert "stale" in window.stage_actions["triangulate"].text()
    window.undo_action.trigger()
    assert window.document.offsets.camera_offsets["cam2"] == original
    assert window.sync_panel.camera_offset("cam2") == original
    assert "triangulate ✓" in window.stage_label.text()
    window.redo_action.trigger()
    assert window.sync_panel.camera_offset("cam2") == 1.5


def test_forcing_a_detection_out_retriangulates_its_frame(window_on, qtbot, processed_copy):
    window = window_on(processed_copy)
    data = window.data
    frame = 30
    window.playback.set_frame(frame)
    c, hand, joint = map(int, np.argwhere(data.triangulation.inliers[:, frame])[0])
    camera = window.document.cameras[c]
    before = data.triangulation.xyz[frame, hand, joint].copy()
    window.camera_grid.overrideRequested.emit(camera, hand, joint, "out")
    assert window.document.override(camera, frame, hand, joint) == "out"
    assert not data.triangulation.inliers[c, frame, hand, joint]
    assert not np.array_equal(data.triangulation.xyz[frame, hand, joint], before)
    # The inspector's list had only the edited frame listed again: it equals a whole new list.
    wait_loaded(qtbot, window)  # the views take the edit in steps
    rows = window.ransac_inspector.model.rows
    force_in, force_out = window.document.override_masks(data.detections.frame_count)
    whole = list_detections(
        data.detections.score > 0,
        data.triangulation.inliers,
        data.triangulation.reproj_error,
        data.detections.score,
        force_in,
        force_out,
    )
    for name in ("frame", "camera", "hand", "joint", "override", "rejected"):
        np.testing.assert_array_equal(getattr(rows, name), getattr(whole, name))
    assert window.ransac_inspector.model.rowCount() == len(whole)
    window.undo_action.trigger()
    assert window.document.override(camera, frame, hand, joint) is None
    assert data.triangulation.inliers[c, frame, hand, joint]
    np.testing.assert_allclose(data.triangulation.xyz[frame, hand, joint], before, atol=1e-6)


def test_the_ransac_inspector_goes_to_a_detection(window_on, processed_copy):
    window = window_on(processed_copy)
    window.ransac_inspector.goTo.emit(55, "cam3", 1, 8)
    assert window.playback.frame == 55
    assert window.camera_grid.focused_camera == "cam3"


def test_save_writes_the_edits(window_on, processed_copy):
    window = window_on(processed_copy)
    window.sync_panel.midiOffsetEdited.emit(0.02)
    assert window.save()
    assert load_capture(processed_copy).session.sync.midi_offset_s == 0.02
    assert not window.windowTitle().split(" — ")[0].endswith("*")


def test_recovery_after_a_crash(qtbot, settings, no_dialogs, monkeypatch, processed_copy):
    crashed = MainWindow(load_capture(processed_copy), settings=settings)
    qtbot.addWidget(crashed)
    original = crashed.document.offsets.camera_offsets["cam1"]
    crashed.sync_panel.cameraOffsetEdited.emit("cam1", 2.25)
    crashed.autosave()
    assert autosave_path(processed_copy).exists()
    crashed.document.release_lock()  # as the OS does for a process that dies
    crashed.document = None  # it dies here: no save, no clean-up
    monkeypatch.setattr(QMessageBox, "question", lambda *args, **kw: QMessageBox.StandardButton.Yes)
    window = MainWindow(load_capture(processed_copy), settings=settings)
    qtbot.addWidget(window)
    assert window.document.offsets.camera_offsets["cam1"] == 2.25
    assert window.document.dirty
    assert window.sync_panel.camera_offset("cam1") == 2.25
    window.undo_action.trigger()
    assert window.document.offsets.camera_offsets["cam1"] == original
    window.document.undo_stack.setClean()
    window.close()


# ----------------------------------------------------------------------------------------------
# Jobs


@pytest.mark.parametrize("stage", ["triangulate", "filter", "fit", "ik"])
def test_each_stage_action_runs_to_completion(window_on, qtbot, processed_copy, stage):
    window = window_on(processed_copy)
    before = STAGES[stage].result_path(processed_copy).stat().st_mtime_ns
    _, status, message = run_action(qtbot, window, window.stage_actions[stage])
    assert status == "done", message
    assert STAGES[stage].result_path(processed_copy).stat().st_mtime_ns > before
    assert f"{stage} ✓" in window.stage_label.text()
    assert not window.progress_bar.isVisible()


def test_evaluate_fills_the_quality_panel(window_on, qtbot, processed_copy):
    window = window_on(processed_copy)
    _, status, message = run_action(qtbot, window, window.evaluate_action)
    assert status == "done", message
    report = window.quality_panel.report()
    assert report is not None and report["f1_after_ik"] is not None
    assert (processed_copy / "results" / "evaluation.json").is_file()


def test_run_all_on_a_fresh_session(window_on, qtbot, small_synthetic_session, tmp_path):
    folder = tmp_path / "fresh"
    shutil.copytree(small_synthetic_session, folder)
    window = window_on(folder)
    assert window.data.motion is None
    _, status, message = run_action(qtbot, window, window.run_all_action)
    assert status == "done", message
    assert window.data.motion is not None and window.data.motion.stage == "ik"
    assert "ik ✓" in window.stage_label.text()
    assert window.quality_panel.report()["f1_after_ik"] > 0.8


def test_run_all_asks_before_triangulating_an_unsynced_camera(
    window_on, qtbot, small_synthetic_session, tmp_path, monkeypatch
):
    """cam3 is set six frames off what its keypoints say: Run All stops and asks; on Yes it
    triangulates with the offsets as set."""
    from PySide6.QtWidgets import QMessageBox

    folder = tmp_path / "off"
    shutil.copytree(small_synthetic_session, folder)
    data = json.loads((folder / "session.json").read_text(encoding="utf-8"))
    data["sync"]["camera_offsets"]["cam3"] += 6.0
    (folder / "session.json").write_text(json.dumps(data), encoding="utf-8")
    window = window_on(folder)
    asked = []

    def answer(parent, title, text, *args):
        asked.append(text)
        return QMessageBox.StandardButton.Yes

    monkeypatch.setattr(QMessageBox, "question", answer)
    with qtbot.waitSignal(window.jobs.finished, timeout=JOB_TIMEOUT_MS):
        window.run_all_action.trigger()
    assert len(asked) == 1 and "cam3: the session's offset is" in asked[0]
    assert not STAGES["triangulate"].result_path(folder).exists()
    qtbot.waitUntil(lambda: STAGES["ik"].result_path(folder).exists(), timeout=JOB_TIMEOUT_MS)
    qtbot.waitUntil(lambda: not window.jobs.busy, timeout=JOB_TIMEOUT_MS)
    assert len(asked) == 1


def test_a_cancelled_job_writes_nothing(window_on, qtbot, small_synthetic_session, tmp_path):
    folder = tmp_path / "fresh"
    shutil.copytree(small_synthetic_session, folder)
    window = window_on(folder)
    with qtbot.waitSignal(window.jobs.finished, timeout=JOB_TIMEOUT_MS) as blocker:
        window.run_all_action.trigger()
        assert window.cancel_button.isVisible()
        window.cancel_action.trigger()
    assert blocker.args[1] == "cancelled"
    assert not STAGES["ik"].result_path(folder).exists()
    assert not window.cancel_button.isVisible()
    # the session stays usable: the same job runs again
    _, status, _ = run_action(qtbot, window, window.stage_actions["triangulate"])
    assert status == "done"


@pytest.mark.parametrize("name", ["triangulate", "filter", "fit", "ik", "Evaluate", "Run All"])
def test_each_job_action_can_be_cancelled(window_on, qtbot, processed_copy, name):
    window = window_on(processed_copy)
    actions = {**window.stage_actions, "Evaluate": window.evaluate_action,
               "Run All": window.run_all_action}  # fmt: skip
    files = sorted((processed_copy / "results").iterdir())
    before = {path.name: path.stat().st_mtime_ns for path in files}
    with qtbot.waitSignal(window.jobs.finished, timeout=JOB_TIMEOUT_MS) as blocker:
        actions[name].trigger()
        window.cancel_button.click()
    assert blocker.args[1] == "cancelled", blocker.args
    after = {path.name: path.stat().st_mtime_ns for path in (processed_copy / "results").iterdir()}
    assert after == before  # nothing written
    assert "cancelled" in window.statusBar().currentMessage()


def test_auto_sync_and_detect_can_be_cancelled(
    window_on, qtbot, small_video_session, tmp_path, monkeypatch
):
    from tests.pipeline.reconstruction.test_detect import frame_model

    folder = tmp_path / "video"
    shutil.copytree(small_video_session, folder)
    model = frame_model(tmp_path / "hands.onnx")
    accept_dialogs(monkeypatch, lambda d: d.model_field.edit.setText(str(model)))
    window = window_on(folder)
    keypoints = (folder / "keypoints2d.npz").read_bytes()
    offsets = dict(window.document.offsets.camera_offsets)
    for action in (window.sync_action, window.detect_action):
        with qtbot.waitSignal(window.jobs.finished, timeout=JOB_TIMEOUT_MS) as blocker:
            action.trigger()
            window.cancel_action.trigger()
        assert blocker.args[1] == "cancelled", blocker.args
    assert not (folder / "results" / "sync.json").exists()
    assert (folder / "keypoints2d.npz").read_bytes() == keypoints
    assert window.document.offsets.camera_offsets == offsets
    assert window.document.undo_stack.count() == 0


def accept_dialogs(monkeypatch, fill) -> list:
    """Let ``fill(dialog)`` make the choices of the next dialogs, then press OK (if enabled)."""
    from app import dialogs

    seen = []

    def accepted(dialog):
        fill(dialog)
        seen.append(dialog)
        return dialog.ok_enabled

    monkeypatch.setattr(dialogs, "accepted", accepted)
    return seen


def test_the_detect_action_runs_a_model_on_the_videos(
    window_on, qtbot, small_video_session, tmp_path, monkeypatch
):
    import json

    from tests.pipeline.reconstruction.test_detect import frame_model

    folder = tmp_path / "video"
    shutil.copytree(small_video_session, folder)
    (folder / "keypoints2d.npz").unlink()
    data = json.loads((folder / "session.json").read_text())
    del data["keypoints2d"]  # a session not detected yet
    (folder / "session.json").write_text(json.dumps(data))
    model = frame_model(tmp_path / "hands.onnx")
    accept_dialogs(monkeypatch, lambda d: d.model_field.edit.setText(str(model)))
    window = window_on(folder)
    _, status, message = run_action(qtbot, window, window.detect_action)
    assert status == "done", message
    assert "Detected hands in" in message
    assert (folder / "keypoints2d.npz").is_file()
    assert window.data.keypoints is not None
    assert set(window.data.keypoints) == set(window.document.cameras)
    assert json.loads((folder / "session.json").read_text())["keypoints2d"] == "keypoints2d.npz"
    assert window.settings.value("detect/model") == str(model)  # offered again next time


def test_detecting_in_some_cameras_keeps_the_others(
    window_on, qtbot, small_video_session, tmp_path, monkeypatch
):
    from tests.pipeline.reconstruction.test_detect import frame_model

    folder = tmp_path / "video"
    shutil.copytree(small_video_session, folder)
    before = dict(np.load(folder / "keypoints2d.npz"))
    model = frame_model(tmp_path / "hands.onnx")

    def choose(dialog):
        dialog.model_field.edit.setText(str(model))
        for camera, box in dialog.camera_boxes.items():
            box.setChecked(camera == "cam1")

    accept_dialogs(monkeypatch, choose)
    window = window_on(folder)
    _, status, message = run_action(qtbot, window, window.detect_action)
    assert status == "done", message
    assert "of 1 cameras" in message
    after = dict(np.load(folder / "keypoints2d.npz"))
    for camera in window.document.cameras:
        same = np.array_equal(after[f"{camera}/xy"], before[f"{camera}/xy"], equal_nan=True)
        assert same == (camera != "cam1"), camera


def test_the_import_action_reads_another_tools_keypoints(
    window_on, qtbot, small_video_session, tmp_path, monkeypatch
):
    folder = tmp_path / "video"
    shutil.copytree(small_video_session, folder)
    before = dict(np.load(folder / "keypoints2d.npz"))
    # cam2's keypoints as a HaMeR-style (F, 42, 3) array of x, y, score, one pixel to the right.
    xy, score = before["cam2/xy"] + [1.0, 0.0], before["cam2/score"]
    array = np.concatenate([xy, score[..., None]], axis=-1).reshape(len(xy), 42, 3)
    np.save(tmp_path / "cam2.npy", array)

    def choose(dialog):
        dialog.format_box.setCurrentIndex(dialog.format_box.findData("array"))
        dialog.source_fields["cam2"].edit.setText(str(tmp_path / "cam2.npy"))

    accept_dialogs(monkeypatch, choose)
    window = window_on(folder)
    _, status, message = run_action(qtbot, window, window.import_keypoints_action)
    assert status == "done", message
    assert "Imported keypoints" in message
    after = dict(np.load(folder / "keypoints2d.npz"))
    np.testing.assert_allclose(after["cam2/xy"], xy, equal_nan=True)
    np.testing.assert_array_equal(after["cam0/xy"], before["cam0/xy"])
    shown = window.data.keypoints["cam2"].xy
    np.testing.assert_allclose(shown, xy, equal_nan=True)  # the views show the new keypoints


def test_a_bad_keypoint_file_is_one_line_and_changes_nothing(
    window_on, qtbot, small_video_session, tmp_path, monkeypatch
):
    folder = tmp_path / "video"
    shutil.copytree(small_video_session, folder)
    before = (folder / "keypoints2d.npz").read_bytes()
    (tmp_path / "hands.json").write_text("[{not json")

    def choose(dialog):
        dialog.source_fields["cam0"].edit.setText(str(tmp_path / "hands.json"))

    accept_dialogs(monkeypatch, choose)
    window = window_on(folder)
    _, status, message = run_action(qtbot, window, window.import_keypoints_action)
    assert status == "failed"
    assert "hands.json" in message and "\n" not in message
    assert (folder / "keypoints2d.npz").read_bytes() == before


def test_auto_sync_finds_the_offsets_and_is_one_undo(
    window_on, qtbot, small_video_session, tmp_path
):
    import json

    folder = tmp_path / "video"
    shutil.copytree(small_video_session, folder)
    window = window_on(folder)
    truth = json.loads((folder / "ground_truth" / "sync.json").read_text())
    _, status, message = run_action(qtbot, window, window.sync_action)
    assert status == "done", message
    found = window.document.offsets
    for camera, offset in truth["camera_offsets"].items():
        assert abs(found.camera_offsets[camera] - offset) < 0.5
    # 1.5 s hold too few notes to place the MIDI: it keeps its offset and says why
    assert found.midi_offset_s == 0.0
    assert (
        "kept the session's (too few audio onsets match the MIDI" in window.log_view.toPlainText()
    )
    assert window.sync_panel.camera_offset("cam1") == found.camera_offsets["cam1"]
    assert window.document.undo_stack.undoText() == "Auto-sync"
    window.undo_action.trigger()
    assert window.document.offsets.camera_offsets["cam1"] == 0.0


def test_a_failing_job_is_one_line(window_on, qtbot, processed_copy, no_dialogs):
    window = window_on(processed_copy)
    STAGES["fit"].result_path(processed_copy).unlink()
    _, status, message = run_action(qtbot, window, window.stage_actions["ik"])
    assert status == "failed"
    assert "fit.npz" in message and "\n" not in message
    assert no_dialogs[-1][0] == "warning"


# ----------------------------------------------------------------------------------------------
# Export and screenshots


def test_export_pig_writes_the_fingering(window_on, processed_copy, tmp_path):
    from pipeline.reconstruction.pig import read_pig

    window = window_on(processed_copy)
    target = tmp_path / "fingering.txt"
    assert window.export_pig(str(target))
    pig = read_pig(target)
    assert len(pig.notes) == len(window.document.capture.performance.notes)
    assert (np.abs(pig.pig_finger) <= 5).all() and (pig.pig_finger != 0).mean() > 0.9


def test_the_fingering_follows_the_midi_offset(window_on, qtbot, processed_copy):
    from pipeline.reconstruction.fingering import fingering_from_motion

    window = window_on(processed_copy)
    document, view = window.document, window.fingering_view
    assert window.fingering is not None and view._fingering is window.fingering
    document.set_camera_offset("cam1", document.offsets.camera_offsets["cam1"] + 1)
    assert view._fingering is window.fingering  # a camera's offset does not move the notes
    offset = document.offsets.midi_offset_s + 0.25
    document.set_midi_offset(offset)
    assert view._fingering is None  # the notes moved: their fingers are not known yet
    qtbot.waitUntil(lambda: view._fingering is not None, timeout=3000)
    motion, notes = window.data.motion, document.capture.performance.notes
    expected = fingering_from_motion(motion.joints, notes, document.session.fps, offset)
    np.testing.assert_array_equal(window.fingering.finger, expected.finger)
    np.testing.assert_array_equal(window.fingering.hand, expected.hand)


def test_export_joints_as_csv(window_on, processed_copy, tmp_path):
    window = window_on(processed_copy)
    target = tmp_path / "joints.csv"
    assert window.export_joints(str(target))
    lines = target.read_text().splitlines()
    assert lines[0].startswith("frame,time_s,left_wrist_x")
    assert len(lines) == len(window.data.motion.joints) + 1


@pytest.mark.parametrize(
    "dock", ["Timeline", "Fingering", "3D View", "Sync", "RANSAC Inspector", "Quality", "Session"]
)
def test_each_panel_renders(window_on, processed_copy, dock):
    window = window_on(processed_copy)
    panel = window.docks[dock]
    panel.show()
    panel.raise_()
    image = panel.widget().grab().toImage()
    assert not image.isNull() and image.width() > 50 and image.height() > 50
    step = 7
    colours = {
        image.pixel(x, y)
        for x in range(0, image.width(), step)
        for y in range(0, image.height(), step)
    }
    assert len(colours) > 3  # something is drawn, not a flat fill


def test_summary_builds_from_a_bare_model(qtbot):
    summary = SessionSummary()
    qtbot.addWidget(summary)
    assert summary.name_label.text() == "No session open"
    assert summary.cameras_table.rowCount() == 0


def test_an_empty_window_says_how_to_start(qtbot, settings):
    window = MainWindow(settings=settings)
    qtbot.addWidget(window)
    assert window.centre.currentWidget() is window.empty_label
    assert not window.save_action.isEnabled()
    assert window.is_loaded()
    assert Qt.AlignmentFlag.AlignCenter & window.empty_label.alignment()
    window.close()


# ----------------------------------------------------------------------------------------------
# One writer per session


def test_a_session_another_writer_holds_opens_read_only(window_on, qtbot, processed_copy):
    from tests.pipeline.data.test_session_lock import hold_in_another_process

    child = hold_in_another_process(processed_copy)
    try:
        window = window_on(processed_copy)
        assert window.document.read_only
        assert "[read-only]" in window.windowTitle()
        assert "a test writer" in window.statusBar().currentMessage()
        for action in (
            window.save_action,
            window.run_all_action,
            window.sync_action,
            *window.stage_actions.values(),
        ):
            assert not action.isEnabled()
        assert window.play_action.isEnabled()  # viewing goes on
        with pytest.raises(InputError, match="read-only"):
            window.document.save()
    finally:
        child.kill()
        child.wait()


def test_the_command_line_is_refused_while_the_app_holds_a_session(window_on, processed_copy):
    window = window_on(processed_copy)
    assert not window.document.read_only
    result = run_main("process", str(processed_copy), "--force")
    assert result.returncode == 2
    assert "is being written by the app" in result.stderr
    window.close()  # closing the session frees it
    assert run_main("process", str(processed_copy), "--stages", "filter").returncode == 0


def test_offset_nudges_sample_the_detections_again_ahead_on_a_thread(window_on, processed_copy):
    from pipeline.reconstruction.triangulation import common_timeline_detections

    window = window_on(processed_copy)
    data, document = window.data, window.document
    camera = document.cameras[1]
    for _nudge in range(2):  # the second nudge outdates the first one's sampling
        document.set_camera_offset(camera, document.offsets.camera_offsets[camera] + 0.5)
    assert data._resampling is not None and data._detections is None  # under way, not done here
    got = data.detections
    expected = common_timeline_detections(document.capture, data.keypoints)
    assert got.offsets == expected.offsets and got.offsets[camera] == expected.offsets[camera]
    for name in ("xy", "score", "uncertainty_px"):
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name))
