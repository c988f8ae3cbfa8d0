"""The piano's registration in the application: found by the register stage, loaded or cleared
as undoable edits, and the keyboard drawn over every camera view where it was found."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PySide6.QtCore import Qt

pytest.importorskip("pytestqt")

from app.overlays import keyboard_outlines
from pipeline.data.calibration import METRES_PER_UNIT, load_calibration
from tests.app.test_main_window import run_action


@pytest.fixture(scope="module")
def board_session(tmp_path_factory):
    """A 6 s keypoints-only demo calibrated as a lab would (board frame, millimetres)."""
    from pipeline.synthetic.demo import DemoOptions, write_demo_session

    out = tmp_path_factory.mktemp("board") / "session"
    write_demo_session(out, DemoOptions(seconds=6.0, video=False, seed=4, world="board"))
    return out


@pytest.fixture
def board_copy(board_session, tmp_path):
    import shutil

    copy = tmp_path / "session"
    shutil.copytree(board_session, copy)
    return copy


def true_outlines(session):
    """The keyboard drawn where it truly is, in every camera."""
    truth = json.loads((session / "ground_truth" / "registration.json").read_text())
    calibration = load_calibration(session / "calibration.toml")
    in_piano = calibration.in_frame(np.asarray(truth["world_to_piano"]), METRES_PER_UNIT["mm"])
    return keyboard_outlines(in_piano), truth


def outline_distance_px(view, expected) -> float:
    drawn = np.stack(view.keyboard_outline)
    return float(np.nanmedian(np.linalg.norm(drawn - np.stack(expected), axis=-1)))


def test_registering_draws_the_keyboard_where_it_is_and_undoes(qtbot, window_on, board_copy):
    window = window_on(board_copy)
    expected, _truth = true_outlines(board_copy)
    view = window.camera_grid.view("cam0")
    before = outline_distance_px(view, expected["cam0"])
    assert before > 50  # unregistered: the keys are drawn in the board's frame, far off
    run_action(qtbot, window, window.stage_actions["register"])
    session = window.document.session
    assert session.units == "mm" and session.piano_registration == "auto"
    assert window.document.undo_stack.undoText() == "Register Piano"
    for camera in window.document.cameras:
        assert outline_distance_px(window.camera_grid.view(camera), expected[camera]) < 4.0
    labels = window.quality_panel.registration_labels
    assert labels["units"].text() == "mm" and labels["pose"].text() == "registered"
    window.document.undo_stack.undo()
    assert window.document.session.piano_pose is None
    assert outline_distance_px(view, expected["cam0"]) == pytest.approx(before)


def test_a_loaded_pose_is_kept_and_a_bad_file_is_one_line(qtbot, window_on, board_copy, tmp_path):
    window = window_on(board_copy)
    expected, truth = true_outlines(board_copy)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"world_to_piano": np.diag([2.0, 2.0, 2.0, 1.0]).tolist()}))
    assert not window.load_piano_pose(str(bad))
    assert "orthonormal" in window.statusBar().currentMessage()
    assert window.document.session.piano_pose is None
    assert window.load_piano_pose(str(board_copy / "ground_truth" / "registration.json"))
    session = window.document.session
    assert session.piano_registration == "manual" and session.units == truth["units"]
    assert np.allclose(session.world_to_piano, truth["world_to_piano"])
    assert outline_distance_px(window.camera_grid.view("cam1"), expected["cam1"]) < 1e-6
    window.clear_pose_action.trigger()
    assert window.document.session.piano_pose is None
    assert window.document.undo_stack.undoText() == "Clear Piano Pose"


def test_the_keyboard_overlay_can_be_hidden(window_on, board_copy):
    window = window_on(board_copy)
    action = window.overlay_actions["Keyboard"]
    view = window.camera_grid.view("cam2")
    assert view.keyboard_visible and len(view.keyboard_outline) == 88
    action.setChecked(False)
    assert not view.keyboard_visible
    action.setChecked(True)
    assert view.keyboard_visible


def test_corners_clicked_in_the_views_register_the_piano(qtbot, window_on, board_copy):
    from pipeline.core.rigid import apply_rigid, invert_rigid
    from pipeline.reconstruction.registration import LANDMARKS, landmark_point

    window = window_on(board_copy)
    expected, truth = true_outlines(board_copy)
    dialog = window.register_by_hand()
    calibration = load_calibration(board_copy / "calibration.toml")
    board_from_piano = invert_rigid(np.asarray(truth["world_to_piano"]))
    assert not dialog.fit()  # nothing clicked yet: said in the dialog, no pose
    assert "three corners" in dialog.result_label.text()

    def click_corners():
        for row, landmark in enumerate(LANDMARKS[:4]):
            dialog.corner_list.setCurrentRow(row)
            corner_mm = 1000 * apply_rigid(board_from_piano, landmark_point(landmark))
            for camera in ("cam0", "cam1", "cam3"):
                view = window.camera_grid.view(camera)
                x, y = calibration[camera].project(corner_mm)
                # A click where the corner is seen, as a person would make it on the view.
                point = view.mapFromScene(x, y)
                qtbot.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, pos=point)

    click_corners()
    # The session does not say its unit yet: the clicks' spacing does, and the fit says so.
    assert not dialog.fit() and "looks like mm" in dialog.result_label.text()
    dialog.close()
    window.choose_units("mm")
    dialog = window.register_by_hand()
    click_corners()
    assert len(dialog.clicks) == 4
    assert all(len(views) == 3 for views in dialog.clicks.values())
    assert len(window.camera_grid.view("cam1")._keyboard_item.marks) == 4
    assert dialog.fit() and "Residuals" in dialog.result_label.text()
    dialog.apply_button.click()
    session = window.document.session
    assert session.piano_registration == "manual"
    assert window.document.undo_stack.undoText() == "Register Piano by Hand"
    # Clicks land on whole view pixels, which are a fraction of an image pixel.
    assert outline_distance_px(window.camera_grid.view("cam2"), expected["cam2"]) < 3.0
    dialog.close()
    assert not window.camera_grid.view("cam0")._keyboard_item.marks


def test_saying_the_unit_forgets_the_pose_and_undoes(window_on, board_copy):
    window = window_on(board_copy)
    window.choose_units("mm")
    assert window.document.session.units == "mm"
    assert window.document.undo_stack.undoText() == "Set Calibration Units"
    window.document.undo_stack.undo()
    assert window.document.session.units is None
