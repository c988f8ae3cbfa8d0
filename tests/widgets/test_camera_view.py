"""CameraView and CameraGrid, built from bare overlays and short videos written here."""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import QPoint, QPointF, Qt
from PySide6.QtGui import QColor, QContextMenuEvent, QImage, QWheelEvent
from PySide6.QtWidgets import QApplication

from pipeline.data.video import VideoReader, VideoWriter
from widgets.camera_view import (
    HAND_BONES,
    HAND_COLORS,
    CameraGrid,
    CameraView,
    DetectionOverlay,
    DetectionState,
    detection_states,
    grid_cells,
    overlay_from_results,
)
from widgets.frame_source import FrameSource

IMAGE = (640, 360)


def joint_xy() -> np.ndarray:
    """(2, 21, 2): each hand's joints in a row, 27 px apart; the right hand below the left."""
    joints = np.arange(21)
    xy = np.zeros((2, 21, 2))
    for hand in range(2):
        xy[hand, :, 0] = 40 + 27 * joints
        xy[hand, :, 1] = 100 + 140 * hand
    return xy


def make_overlay(state=DetectionState.INLIER, score=0.9, reprojected=None, xy=None):
    xy = joint_xy() if xy is None else xy
    return DetectionOverlay(
        xy,
        np.full((2, 21), score, dtype=float) if np.isscalar(score) else score,
        np.full((2, 21), state, dtype=np.int8) if np.isscalar(state) else state,
        reprojected,
    )


@pytest.fixture
def view(qtbot):
    view = CameraView("cam0", IMAGE)
    qtbot.addWidget(view)
    view.resize(*IMAGE)
    view.show()
    qtbot.waitExposed(view)
    return view


def screen_pos(view: CameraView, x: float, y: float) -> QPoint:
    return view.mapFromScene(QPointF(x, y))


def pixels(image: QImage) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of an image."""
    image = image.convertToFormat(QImage.Format.Format_RGB32)
    rows = np.frombuffer(image.constBits(), np.uint8).reshape(image.height(), -1, 4)
    return rows[:, : image.width(), 2::-1].copy()  # a copy: the buffer goes with the image


def count_near(rgb: np.ndarray, color: QColor, tolerance: float = 40) -> int:
    target = np.array(color.getRgb()[:3], dtype=float)
    return int((np.linalg.norm(rgb.astype(float) - target, axis=-1) < tolerance).sum())


# --------------------------------------------------------------------------------------------
# The overlay model


def test_states_from_the_triangulation_and_overrides():
    detected = np.array([True, True, True, True, True, False])
    inliers = np.array([True, False, False, True, False, False])
    triangulated = np.array([True, True, False, True, True, False])
    force_in = np.array([False, False, False, False, True, True])
    force_out = np.array([False, False, False, True, False, False])
    states = detection_states(
        detected,
        inliers=inliers,
        triangulated=triangulated,
        force_in=force_in,
        force_out=force_out,
    )
    S = DetectionState
    assert states.tolist() == [S.INLIER, S.REJECTED, S.NOT_TRIANGULATED, S.FORCED_OUT,
                               S.FORCED_IN, S.NONE]  # fmt: skip
    assert detection_states(detected).tolist() == [S.NONE] * 6


def test_overlay_checks_shapes_and_computes_errors():
    with pytest.raises(ValueError, match=r"xy must be \(2, 21, 2\)"):
        DetectionOverlay(np.zeros((21, 2)), np.zeros((2, 21)), np.zeros((2, 21)))
    xy = joint_xy()
    overlay = overlay_from_results(xy, np.ones((2, 21)), reprojected=xy + [3.0, 4.0])
    assert np.allclose(overlay.errors_px(), 5.0)
    assert (overlay.state == DetectionState.NONE).all()  # no inliers given: no verdict


def test_mediapipe_bones_make_a_tree_rooted_at_the_wrist():
    parents = {child: parent for parent, child in HAND_BONES}
    assert len(HAND_BONES) == 20 and sorted(parents) == list(range(1, 21))
    for base in (1, 5, 9, 13, 17):
        assert parents[base] == 0
        assert [parents[j] for j in range(base + 1, base + 4)] == list(range(base, base + 3))


# --------------------------------------------------------------------------------------------
# Drawing


def ink_at(view: CameraView, rgb: np.ndarray, x: float, y: float, radius: int = 9):
    """Pixels within ``radius`` of scene point ``(x, y)`` unlike the gray 60 background."""
    centre = screen_pos(view, x, y)
    rows = slice(centre.y() - radius, centre.y() + radius + 1)
    window = rgb[rows, centre.x() - radius : centre.x() + radius + 1]
    window = window.reshape(-1, 3).astype(int)
    ink = window[np.abs(window - 60).max(axis=1) > 30]
    return len(ink), ink.mean(axis=0) if len(ink) else np.zeros(3)


def gray_image(level: int = 60) -> QImage:
    image = QImage(*IMAGE, QImage.Format.Format_RGB32)
    image.fill(QColor(level, level, level))
    return image


def test_each_state_and_hand_has_its_own_marker(view):
    states = np.zeros((2, 21), np.int8)
    states[:, :6] = np.arange(6)
    xy = joint_xy()
    xy[:, 6:] = np.nan
    view.set_image(gray_image())
    view.set_overlay(make_overlay(states, score=1.0, xy=xy))
    view.set_skeleton_visible(False)
    assert view.overlay_drawing().markers[:, :6].tolist() == [list(range(6))] * 2
    rgb = pixels(view.grab().toImage())
    looks = [[ink_at(view, rgb, *xy[hand, state]) for state in range(6)] for hand in range(2)]
    for hand in range(2):
        signatures = {(count // 8, *(mean // 24)) for count, mean in looks[hand]}
        assert len(signatures) == 6, looks[hand]
    inlier = DetectionState.INLIER
    left, right = looks[0][inlier][1], looks[1][inlier][1]
    assert left[2] > left[0] + 80 and right[0] > right[2] + 80  # blue left, orange right
    red = looks[0][DetectionState.REJECTED][1]
    assert red[0] > red[1] + 80 and red[0] > red[2] + 80


def test_markers_follow_the_detections_and_fade_with_the_score(view):
    xy = joint_xy()
    xy[1, 7] = np.nan  # not detected
    score = np.full((2, 21), 1.0)
    score[0, 3] = 0.1
    view.set_overlay(make_overlay(score=score, xy=xy))
    drawing = view.overlay_drawing()
    assert drawing.markers[0, 5] == DetectionState.INLIER and drawing.markers[1, 7] == -1
    assert drawing.opacity[0, 3] < drawing.opacity[0, 4] == 1.0
    bones_at_7 = [i for i, bone in enumerate(HAND_BONES) if 7 in bone]
    assert not drawing.bones[1, bones_at_7].any() and drawing.bones[0].all()
    assert drawing.bones[1].sum() == len(HAND_BONES) - len(bones_at_7)
    # Drawn where the detection is: a marker's ink is centred on its joint.
    view.set_image(gray_image())
    view.set_skeleton_visible(False)
    rgb = pixels(view.grab().toImage())
    x, y = xy[0, 5]
    assert ink_at(view, rgb, x, y)[0] > 20 and ink_at(view, rgb, x + 13, y + 40)[0] == 0


def test_updating_the_overlay_reuses_its_items(view):
    view.set_overlay(make_overlay())
    items = view.scene().items()
    for frame in range(5):
        view.set_overlay(make_overlay(xy=joint_xy() + frame, reprojected=joint_xy()))
    assert view.scene().items() == items
    view.set_overlay(None)
    assert view.scene().items() == items
    assert (view.overlay_drawing().markers == -1).all()


def test_reprojections_are_marked_with_a_line_when_far(view):
    reprojected = joint_xy()
    reprojected[0, 2] += (0.0, 30.0)  # far from its detection
    reprojected[0, 3] += (1.0, 1.0)  # close
    reprojected[1, 4] = np.nan  # no 3D joint
    view.set_overlay(make_overlay(reprojected=reprojected))
    drawing = view.overlay_drawing()
    assert drawing.reprojected.sum() == 41 and not drawing.reprojected[1, 4]
    assert drawing.residuals.tolist() == (np.arange(42).reshape(2, 21) == 2).tolist()
    view.set_image(gray_image())
    view.set_detections_visible(False)
    view.set_skeleton_visible(False)
    rgb = pixels(view.grab().toImage())
    count, mean = ink_at(view, rgb, *reprojected[0, 2])
    assert count > 10 and min(mean[0], mean[2]) > mean[1] + 40, mean  # magenta
    x, y = joint_xy()[0, 2]
    assert ink_at(view, rgb, x, y + 15)[0] > 0  # the residual line, halfway
    assert ink_at(view, rgb, *joint_xy()[1, 4])[0] == 0


def test_layers_can_be_hidden(view):
    view.set_image(gray_image())
    view.set_overlay(make_overlay(reprojected=joint_xy() + (0.0, 20.0)))
    rgb = pixels(view.grab().toImage())
    x, y = joint_xy()[0, 0]
    between = (x + 13.5, y)  # on the bone from joint 0 to joint 1, between the markers
    below = (x, y + 20)  # on the reprojection
    assert ink_at(view, rgb, *between, radius=4)[0] > 0 and ink_at(view, rgb, *below)[0] > 0
    view.set_skeleton_visible(False)
    view.set_reprojection_visible(False)
    rgb = pixels(view.grab().toImage())
    assert ink_at(view, rgb, *between, radius=4)[0] == 0 < ink_at(view, rgb, x, y)[0]
    assert ink_at(view, rgb, *below)[0] == 0
    view.set_detections_visible(False)
    assert ink_at(view, pixels(view.grab().toImage()), x, y)[0] == 0
    assert view.joint_at(screen_pos(view, x, y)) is None  # hidden: not pickable
    view.set_skeleton_visible(True)
    assert view.skeleton_visible() and not view.detections_visible()


def test_a_rendered_view_shows_the_frame_and_the_overlay(view):
    image = gray_image()
    states = np.full((2, 21), DetectionState.INLIER, np.int8)
    states[0, 10:13] = DetectionState.REJECTED
    view.set_image(image)
    view.set_overlay(make_overlay(states))
    view.set_frame_label(12, 14)
    rgb = pixels(view.grab().toImage())
    assert count_near(rgb, QColor(60, 60, 60), 3) > rgb.shape[0] * rgb.shape[1] // 2
    assert count_near(rgb, HAND_COLORS[0]) > 50
    assert count_near(rgb, HAND_COLORS[1]) > 50
    red = rgb.astype(int)
    reddish = (red[..., 0] > red[..., 1] + 60) & (red[..., 0] > red[..., 2] + 50)
    assert reddish.sum() > 20  # the rejected detections' rings
    assert view.frame_text == "frame 12 \u00b7 video 14"


# --------------------------------------------------------------------------------------------
# Interaction


def test_clicking_a_joint_selects_it_and_says_which(qtbot, view):
    reprojected = joint_xy() + (3.0, 4.0)
    score = np.full((2, 21), 0.5)
    score[1, 8] = 0.93
    view.set_overlay(make_overlay(score=score, reprojected=reprojected))
    x, y = joint_xy()[1, 8]
    with qtbot.waitSignal(view.detectionClicked, timeout=1000) as blocker:
        qtbot.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, pos=screen_pos(view, x + 3, y))
    assert blocker.args == ["cam0", 1, 8]
    assert view.selected_joint == (1, 8)
    assert "right index tip (8)" in view.info_text
    assert "score 0.93" in view.info_text and "reprojection 5.0 px" in view.info_text
    with qtbot.assertNotEmitted(view.detectionClicked):
        qtbot.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, pos=screen_pos(view, x, 300))
    assert view.selected_joint is None and view.info_text == ""


def test_the_joint_menu_requests_overrides(qtbot, view):
    states = np.full((2, 21), DetectionState.REJECTED, np.int8)
    states[0, 4] = DetectionState.FORCED_IN
    view.set_overlay(make_overlay(states))
    menu = view.joint_menu(1, 5)
    actions = {action.text(): action for action in menu.actions() if action.text()}
    assert not actions["Clear override"].isEnabled()  # nothing to clear
    with qtbot.waitSignal(view.overrideRequested, timeout=1000) as blocker:
        actions["Force out"].trigger()
    assert blocker.args == ["cam0", 1, 5, "out"]
    forced = {a.text(): a for a in view.joint_menu(0, 4).actions() if a.text()}
    assert forced["Force in"].isChecked() and forced["Clear override"].isEnabled()
    with qtbot.waitSignal(view.overrideRequested, timeout=1000) as blocker:
        forced["Clear override"].trigger()
    assert blocker.args == ["cam0", 0, 4, "clear"]


def test_a_right_click_on_a_joint_opens_its_menu(qtbot, view, monkeypatch):
    view.set_overlay(make_overlay())
    shown = []

    def show_and_pick(self, menu, global_pos):
        shown.append([action.text() for action in menu.actions()])
        next(a for a in menu.actions() if a.text() == "Force in").trigger()

    monkeypatch.setattr(CameraView, "_show_menu", show_and_pick)
    pos = screen_pos(view, *joint_xy()[0, 9])
    event = QContextMenuEvent(QContextMenuEvent.Reason.Mouse, pos, view.viewport().mapToGlobal(pos))
    with qtbot.waitSignal(view.overrideRequested, timeout=1000) as blocker:
        QApplication.sendEvent(view.viewport(), event)
    assert blocker.args == ["cam0", 0, 9, "in"]
    assert shown[0][1:] == ["Force in", "Force out", "Clear override"]
    assert view.selected_joint == (0, 9)


def wheel(view: CameraView, pos: QPoint, steps: int) -> None:
    event = QWheelEvent(
        QPointF(pos),
        QPointF(view.viewport().mapToGlobal(pos)),
        QPoint(0, 0),
        QPoint(0, 120 * steps),
        Qt.MouseButton.NoButton,
        Qt.KeyboardModifier.NoModifier,
        Qt.ScrollPhase.NoScrollPhase,
        False,
    )
    QApplication.sendEvent(view.viewport(), event)


def test_wheel_zooms_around_the_cursor_drag_pans_double_click_fits(qtbot, view):
    fitted_scale = view.transform().m11()
    fitted_centre = view.mapToScene(view.viewport().rect().center())
    cursor = QPoint(200, 120)
    under_cursor = view.mapToScene(cursor)
    wheel(view, cursor, 2)
    assert view.transform().m11() == pytest.approx(fitted_scale * 1.25**2)
    after = view.mapToScene(cursor)
    assert abs(after.x() - under_cursor.x()) < 1 and abs(after.y() - under_cursor.y()) < 1
    assert not view.is_fitted

    centre = view.mapToScene(view.viewport().rect().center())
    viewport = view.viewport()
    qtbot.mousePress(viewport, Qt.MouseButton.LeftButton, pos=QPoint(300, 330))
    qtbot.mouseMove(viewport, QPoint(340, 300))
    qtbot.mouseRelease(viewport, Qt.MouseButton.LeftButton, pos=QPoint(340, 300))
    moved = view.mapToScene(view.viewport().rect().center())
    scale = view.transform().m11()
    assert moved.x() - centre.x() == pytest.approx(-40 / scale, abs=1)
    assert moved.y() - centre.y() == pytest.approx(30 / scale, abs=1)

    qtbot.mouseDClick(viewport, Qt.MouseButton.LeftButton, pos=QPoint(300, 330))
    assert view.is_fitted and view.transform().m11() == pytest.approx(fitted_scale)
    centre = view.mapToScene(view.viewport().rect().center())
    assert abs(centre.x() - fitted_centre.x()) < 1 and abs(centre.y() - fitted_centre.y()) < 1


def test_zoom_is_limited(view):
    fitted_scale = view.transform().m11()
    for _ in range(40):
        view.zoom_by(2.0)
    assert view.transform().m11() == pytest.approx(fitted_scale * CameraView.MAX_ZOOM)
    view.reset_view()
    view.zoom_by(0.01)
    assert view.transform().m11() == pytest.approx(fitted_scale * CameraView.MIN_ZOOM)


# --------------------------------------------------------------------------------------------
# The grid


def gray_level(frame: int) -> int:
    return 4 + 8 * frame


def write_gray_video(path, frames: int = 20, size=(64, 48)):
    width, height = size
    with VideoWriter(path, 30, size, audio_rate=None, gop=10) as writer:
        for i in range(frames):
            writer.write_frame(np.full((height, width, 3), gray_level(i), np.uint8))
    return path


def frame_of(image: QImage) -> int:
    return round((image.pixelColor(image.width() // 2, image.height() // 2).red() - 4) / 8)


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("videos")
    return {"a": write_gray_video(folder / "a.mp4"), "b": write_gray_video(folder / "b.mp4")}


@pytest.fixture
def grid_and_source(qtbot, videos):
    grid = CameraGrid(["a", "b", "c"], {"a": (64, 48), "b": (64, 48), "c": (640, 360)})
    qtbot.addWidget(grid)
    source = FrameSource({**videos, "c": None})
    grid.set_frame_source(source)
    grid.resize(900, 500)
    grid.show()
    qtbot.waitExposed(grid)
    yield grid, source
    source.close()


def test_five_views_are_three_above_two_centred_below(qtbot):
    assert grid_cells(5) == [(0, 0, 2), (0, 2, 2), (0, 4, 2), (1, 1, 2), (1, 3, 2)]
    assert grid_cells(4) == [(0, 0, 2), (0, 2, 2), (1, 0, 2), (1, 2, 2)]
    cameras = [f"cam{i}" for i in range(5)]
    grid = CameraGrid(cameras)
    qtbot.addWidget(grid)
    grid.resize(1200, 600)
    grid.show()
    qtbot.waitExposed(grid)
    boxes = [grid.view(c).geometry() for c in cameras]
    assert len({box.top() for box in boxes[:3]}) == 1 and boxes[3].top() > boxes[0].bottom()
    bottom_middle = (boxes[3].left() + boxes[4].right()) / 2
    assert abs(bottom_middle - grid.width() / 2) < 10


def test_the_grid_shows_each_cameras_frame_with_its_overlay(qtbot, grid_and_source):
    grid, _ = grid_and_source
    overlay = make_overlay(xy=joint_xy() / 10)
    with qtbot.waitSignal(grid.frameShown, timeout=5000) as blocker:
        grid.show_frame(5, {"a": 5, "b": 7, "c": 5}, {"a": overlay})
        # Until its image arrives, a view keeps its old frame and overlay.
        assert grid.view("a").overlay is None and grid.view("a").image.isNull()
    assert blocker.args == [5]
    assert frame_of(grid.view("a").image) == 5 and frame_of(grid.view("b").image) == 7
    assert grid.view("a").overlay is overlay and grid.view("b").overlay is None
    assert grid.view("b").frame_text == "frame 5 \u00b7 video 7"
    assert grid.view("c").image.isNull() and grid.view("c").status_text == "no video"
    assert grid.shown_video_frame("b") == 7 and grid.shown_video_frame("c") is None


def test_the_grid_ignores_stale_frames_and_reports_missing_ones(qtbot, grid_and_source):
    grid, source = grid_and_source
    with qtbot.waitSignal(grid.frameShown, timeout=5000):
        grid.show_frame(1, {"a": 1, "b": 1})
    with qtbot.waitSignal(grid.frameShown, timeout=5000, check_params_cb=lambda f: f == 3):
        grid.show_frame(2, {"a": 2, "b": 2})
        grid.show_frame(3, {"a": 3, "b": 99})  # newer: frame 2 must not end up shown
    qtbot.wait(20)  # room for frame 2's images to come, which must be ignored
    assert frame_of(grid.view("a").image) == 3
    assert grid.view("b").image.isNull() and "no frame 99" in grid.view("b").status_text
    stale = QImage(64, 48, QImage.Format.Format_RGB32)
    stale.fill(QColor(250, 250, 250))
    source.frameReady.emit("a", 2, stale)  # a late answer to an older request
    assert frame_of(grid.view("a").image) == 3


def test_an_unreadable_video_is_said_in_its_view(qtbot, videos, tmp_path):
    broken = tmp_path / "broken.mp4"
    data = videos["a"].read_bytes()
    broken.write_bytes(data[: len(data) // 2])
    grid = CameraGrid(["a", "b"])
    qtbot.addWidget(grid)
    source = FrameSource({"a": broken, "b": videos["b"]})
    grid.set_frame_source(source)
    try:
        with qtbot.waitSignal(grid.frameShown, timeout=5000):
            grid.show_frame(2, {"a": 2, "b": 2})
        view = grid.view("a")
        assert view.image.isNull() and view.status_text == "video unreadable"
        assert "truncated" in view.problem and "\n" not in view.problem
        assert frame_of(grid.view("b").image) == 2 and grid.view("b").problem == ""
    finally:
        source.close()


class GatedReader:
    """A real reader whose decodes wait until the test opens the gate."""

    def __init__(self, path) -> None:
        self.reader = VideoReader(path)
        self.gate = threading.Event()

    def __len__(self) -> int:
        return len(self.reader)

    def frame(self, i: int) -> np.ndarray:
        self.gate.wait(10)
        return self.reader.frame(i)

    def close(self) -> None:
        self.reader.close()


def test_views_change_together_or_alone_after_a_short_wait(qtbot, videos):
    gated = []

    def factory(path):
        if path != videos["b"]:
            return VideoReader(path)
        gated.append(GatedReader(path))
        return gated[-1]

    grid = CameraGrid(["a", "b"])
    qtbot.addWidget(grid)
    source = FrameSource(videos, prefetch_around=(0, 0), reader_factory=factory)
    grid.set_frame_source(source)
    a, b = grid.view("a"), grid.view("b")
    try:
        with qtbot.waitSignal(source.frameReady, timeout=5000):  # a's frame: b's is held back
            grid.show_frame(3, {"a": 3, "b": 3})
        assert a.image.isNull()  # a waits for b ...
        qtbot.waitUntil(lambda: not a.image.isNull(), timeout=5000)  # ... but not for long
        assert frame_of(a.image) == 3 and b.image.isNull() and not grid.is_frame_shown()
        with qtbot.waitSignal(grid.frameShown, timeout=5000) as blocker:
            gated[0].gate.set()
        assert blocker.args == [3] and frame_of(b.image) == 3
    finally:
        for reader in gated:
            reader.gate.set()
        source.close()


def test_cached_frames_are_shown_at_once(qtbot, grid_and_source):
    grid, _ = grid_and_source
    with qtbot.waitSignal(grid.frameShown, timeout=5000):
        grid.show_frame(4, {"a": 4, "b": 6}, prefetch=3)
    qtbot.waitUntil(lambda: grid.frame_source.cache_size("a") == 4, timeout=5000)
    shown = []
    grid.frameShown.connect(shown.append)
    grid.show_frame(5, {"a": 5, "b": 6})  # a: prefetched, b: the same frame again
    assert shown == [5] and frame_of(grid.view("a").image) == 5


def test_the_grid_re_emits_view_signals_with_the_camera(qtbot, grid_and_source):
    grid, _ = grid_and_source
    view = grid.view("c")
    view.set_overlay(make_overlay())
    with qtbot.waitSignal(grid.overrideRequested, timeout=1000) as blocker:
        next(a for a in view.joint_menu(0, 3).actions() if a.text() == "Force out").trigger()
    assert blocker.args == ["c", 0, 3, "out"]
    with qtbot.waitSignal(grid.detectionClicked, timeout=1000) as blocker:
        pos = screen_pos(view, *joint_xy()[1, 2])
        qtbot.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, pos=pos)
    assert blocker.args == ["c", 1, 2]


def test_a_view_can_be_maximized_and_the_grid_restored(qtbot, grid_and_source):
    grid, _ = grid_and_source
    view = grid.view("b")
    with qtbot.waitSignal(grid.focusChanged, timeout=1000) as blocker:
        qtbot.mouseDClick(
            view.viewport(), Qt.MouseButton.LeftButton, pos=view.title_rect.center().toPoint()
        )
    assert blocker.args == ["b"] and grid.focused_camera == "b"
    assert not grid.view("a").isVisible() and view.isVisible()
    qtbot.waitUntil(lambda: view.width() > grid.width() * 0.95, timeout=1000)  # laid out
    with qtbot.waitSignal(grid.focusChanged, timeout=1000) as blocker:
        grid.restore_grid()
    assert blocker.args == [""] and all(v.isVisible() for v in grid.views.values())
    grid.focus_camera("a")
    grid.toggle_focus("a")
    assert grid.focused_camera is None


def test_new_frames_in_several_views_repaint_the_window_once(qtbot):
    """Each view's change is the view's repaint, posted: in a window that also holds an OpenGL
    widget (the main window's 3D view), a scene handling its own changes would composite the
    whole window once per view."""
    from PySide6.QtCore import QEvent, QObject
    from PySide6.QtOpenGLWidgets import QOpenGLWidget
    from PySide6.QtWidgets import QHBoxLayout, QWidget

    class Counter(QObject):
        requests = 0

        def eventFilter(self, watched, event) -> bool:
            if event.type() == QEvent.Type.UpdateRequest:
                self.requests += 1
            return False

    window = QWidget()
    qtbot.addWidget(window)
    layout = QHBoxLayout(window)
    views = [CameraView(f"cam{i}") for i in range(3)]
    for view in views:
        layout.addWidget(view)
    layout.addWidget(QOpenGLWidget())
    window.resize(900, 300)
    window.show()
    qtbot.waitExposed(window)
    qtbot.wait(50)
    counter = Counter()
    window.windowHandle().installEventFilter(counter)
    window.installEventFilter(counter)
    image = QImage(640, 360, QImage.Format.Format_RGB888)
    image.fill(QColor("gray"))
    for view in views:
        view.set_image(image)
    qtbot.wait(50)
    assert counter.requests == 1
