"""The 3D scene under a real Qt platform with OpenGL (a virtual X display in CI)."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("pytestqt")

import pyvista as pv
from PySide6.QtGui import QGuiApplication

from pipeline.core.piano import GRAND, KEY_COUNT, key_target_point
from tests.sessions import make_calibration
from widgets.piano_scene import PRESSED_RGB
from widgets.view3d import (
    BONES,
    FINGER_RGB,
    PRESETS,
    Scene3D,
    bone_cells,
    frustum_polydata,
    trail_polydata,
)

FRAMES = 20
PRESS_FRAME = 10
PRESSED_KEY = 39  # middle C
PRESSED_RGB_U8 = (np.asarray(PRESSED_RGB) * 255).astype(np.uint8)


def synthetic_joints(frames: int = FRAMES) -> np.ndarray:
    """(F, 2, 21, 3) two hands hovering 5 cm over the keys, drifting right by 1 mm a frame.

    The right index fingertip (joint 8) goes down into middle C at :data:`PRESS_FRAME` only.
    """
    joint = np.arange(21)
    hand = np.stack([0.012 * (joint % 5), -0.06 + 0.012 * (joint // 5), np.full(21, 0.05)], -1)
    joints = np.empty((frames, 2, 21, 3))
    for h, base_x in enumerate((-0.25, 0.1)):
        joints[:, h] = hand + [base_x, 0.0, 0.0]
    joints[..., 0] += 0.001 * np.arange(frames)[:, None, None]
    press = key_target_point(PRESSED_KEY) - [0.0, 0.0, GRAND.key_travel]
    joints[PRESS_FRAME, 1, 8] = press
    return joints


@pytest.fixture
def scene(qtbot):
    """A shown Scene3D; fails (not skips) where VTK cannot draw into a window."""
    platform = QGuiApplication.platformName()
    if platform in ("offscreen", "minimal"):
        pytest.fail(
            f"Scene3D needs an OpenGL window; Qt platform is {platform!r}: run the tests "
            "under scripts/with_display.sh"
        )
    with pv.VtkErrorCatcher(raise_errors=True):
        view = Scene3D()
        qtbot.addWidget(view)
        view.resize(640, 400)
        view.show()
        qtbot.waitExposed(view)
        image = view.render_image()
        assert image.std() > 5, "VTK rendered a blank image"
        yield view
        view.close()


def key_cell_colours(view: Scene3D, key: int) -> np.ndarray:
    colours = np.asarray(view.keyboard.mesh.cell_data["key_rgb"])
    return colours[view.key_of_cell == key]


def green_keys(view: Scene3D) -> set[int]:
    colours = np.asarray(view.keyboard.mesh.cell_data["key_rgb"])
    green = (colours == PRESSED_RGB_U8).all(axis=1)
    return set(np.unique(view.key_of_cell[green]).tolist())


def test_bare_scene_shows_the_keyboard_only(scene):
    assert scene.frame_count == 0
    assert green_keys(scene) == set()
    for layer in ("skeleton", "mesh", "trails", "cameras"):
        assert not scene.is_drawn(layer)
    assert scene.frame_label.text() == "No motion"
    image = scene.render_image()
    # Keys and case: at least a near-white, a near-black and the background appear.
    assert (image.min(axis=2) > 200).mean() > 0.01
    assert (image.max(axis=2) < 30).mean() > 0.01


def test_a_pressed_key_turns_green_and_goes_down_at_its_frame_only(scene):
    joints = synthetic_joints()
    scene.set_motion(joints)
    key_points = scene.keyboard.key_of_point == PRESSED_KEY
    rest_z = np.array(scene.keyboard.mesh.points[key_points, 2])
    for frame in (PRESS_FRAME - 1, PRESS_FRAME, PRESS_FRAME + 1):
        scene.set_frame(frame)
        pressed = frame == PRESS_FRAME
        assert green_keys(scene) == ({PRESSED_KEY} if pressed else set())
        dipped = scene.keyboard.mesh.points[key_points, 2] < rest_z - 1e-4
        assert dipped.any() == pressed
    assert (key_cell_colours(scene, PRESSED_KEY) != PRESSED_RGB_U8).any(axis=1).all()


def test_given_pressed_keys_and_depression_are_shown_as_given(scene):
    joints = synthetic_joints()
    pressed = np.zeros((FRAMES, KEY_COUNT), dtype=bool)
    pressed[3, [20, 21]] = True
    depression = np.zeros((FRAMES, KEY_COUNT))
    depression[3, 20] = 0.004
    scene.set_motion(joints, pressed=pressed, depression=depression)
    scene.set_frame(3)
    assert green_keys(scene) == {20, 21}
    points = scene.keyboard.mesh.points
    front = points[:, 1] < 1e-9  # a key's front edge dips by the full depression
    for key, dip in ((20, 0.004), (21, 0.0)):
        rest = scene.keyboard.rest_points[(scene.keyboard.key_of_point == key) & front, 2]
        now = points[(scene.keyboard.key_of_point == key) & front, 2]
        np.testing.assert_allclose(rest - now, dip, atol=1e-9)
    scene.set_frame(PRESS_FRAME)  # the fingertip's press is not in the given keys
    assert green_keys(scene) == set()
    with pytest.raises(ValueError, match="pressed must have shape"):
        scene.set_motion(joints, pressed=pressed[:5])


def test_set_frame_moves_the_hand_points_and_renders_once(scene):
    joints = synthetic_joints()
    scene.set_motion(joints, fps=50.0)
    renders = []
    scene.plotter.render_window.AddObserver("EndEvent", lambda *_: renders.append(1))
    started = time.perf_counter()
    for frame in range(FRAMES):
        scene.set_frame(frame)
        for hand in range(2):
            np.testing.assert_allclose(scene.joint_meshes[hand].points, joints[frame, hand])
    elapsed = time.perf_counter() - started
    print(f"\nScene3D.set_frame incl. render: {elapsed / FRAMES * 1000:.1f} ms per frame")
    assert len(renders) == FRAMES
    assert scene.is_drawn("skeleton")
    assert scene.frame_label.text().endswith(f"{(FRAMES - 1) / 50:.2f} s")
    scene.set_frame(10_000)
    assert scene.frame == FRAMES - 1


def test_trails_hold_the_window_of_fingertips_in_finger_colours(scene):
    joints = synthetic_joints()
    scene.set_motion(joints)
    scene.set_trajectory_window(5)
    assert scene.trail_spin.value() == 5
    scene.set_frame(10)
    mesh = scene.trail_mesh
    assert mesh.n_points == 10 * 11  # ten fingertips, frames 5..15
    assert mesh.n_lines == 10 * 10
    rgba = np.asarray(mesh.point_data["rgba"]).reshape(10, 11, 4)
    expected = np.round(np.tile(np.asarray(FINGER_RGB), (2, 1)) * 255)
    np.testing.assert_array_equal(rgba[:, :, :3], np.repeat(expected[:, None], 11, axis=1))
    alpha = rgba[0, :, 3].astype(int)
    assert alpha.argmax() == 5 and alpha[5] == 255
    assert (np.diff(alpha[:6]) > 0).all() and (np.diff(alpha[5:]) < 0).all()
    left_tips = np.asarray(mesh.points).reshape(10, 11, 3)[:5]
    np.testing.assert_allclose(left_tips[:, 5], joints[10, 0, [4, 8, 12, 16, 20]])
    scene.set_frame(0)  # the window is cut at the motion's start
    assert scene.trail_mesh.n_points == 10 * 6
    scene.set_layer_visible("trails", False)
    assert not scene.is_drawn("trails")


def test_trail_polydata_breaks_at_missing_fingertips():
    tips = np.zeros((9, 2, 5, 3))
    tips[..., 0] = np.arange(9)[:, None, None]
    tips[4, 0, 1] = np.nan  # left index missing in the middle frame
    points, lines, rgba = trail_polydata(tips, current=4, window=4)
    assert len(points) == 10 * 9 - 1 and len(rgba) == len(points)
    segments = lines.reshape(-1, 3)
    assert (segments[:, 0] == 2).all()
    assert len(segments) == 10 * 8 - 2  # the gap removes the two segments that touch it
    assert (segments[:, 2] - segments[:, 1] == 1).all()
    assert np.isfinite(points).all()


def test_missing_joints_are_hidden_without_breaking_the_view(scene):
    joints = synthetic_joints()
    joints[5, 0, 8] = np.nan  # left index tip
    joints[6, 1] = np.nan  # the whole right hand
    joints[7] = np.nan  # both hands
    scene.set_motion(joints)
    scene.set_frame(5)
    visible = np.asarray(scene.joint_meshes[0].point_data["visible"]).astype(bool)
    assert visible.sum() == 20 and not visible[8]
    bones = scene.bone_meshes[0].lines.reshape(-1, 3)[:, 1:]
    assert len(bones) == len(BONES) - 1 and 8 not in bones
    assert np.isfinite(scene.joint_meshes[0].points).all()
    scene.set_frame(6)
    assert scene.is_drawn("skeleton", hand=0) and not scene.is_drawn("skeleton", hand=1)
    assert not scene.joint_meshes[1].point_data["visible"].any()
    scene.set_frame(7)
    assert not scene.is_drawn("skeleton")
    assert scene.render_image().std() > 5
    scene.set_frame(8)
    assert scene._skeleton.visible_joints().all()
    np.testing.assert_array_equal(bone_cells(np.ones(21, bool)).reshape(-1, 3)[:, 1:], BONES)


def test_presets_move_the_camera_and_change_the_image(scene):
    scene.set_motion(synthetic_joints())
    scene.set_frame(PRESS_FRAME)
    positions, images = {}, {}
    for name in PRESETS:
        scene.set_preset(name)
        assert scene.preset == name and scene.preset_actions[name].isChecked()
        positions[name] = np.array(scene.plotter.camera.position)
        images[name] = scene.render_image().astype(int)
        assert images[name].std() > 5
    for i, a in enumerate(PRESETS):
        for b in PRESETS[i + 1 :]:
            assert np.linalg.norm(positions[a] - positions[b]) > 0.1
            assert np.abs(images[a] - images[b]).mean() > 3
    assert positions["top"][2] > positions["player"][2]  # looking down from higher up
    scene.preset_actions["side"].trigger()
    np.testing.assert_allclose(scene.plotter.camera.position, positions["side"])
    with pytest.raises(ValueError, match="unknown view preset"):
        scene.set_preset("ceiling")


def test_a_resize_refits_the_preset_unless_the_camera_was_moved(scene, qtbot):
    before = np.array(scene.plotter.camera.position)
    scene.resize(320, 400)  # narrower: the keyboard needs more distance
    qtbot.waitUntil(lambda: scene.plotter.width() < 400)
    after = np.array(scene.plotter.camera.position)
    assert np.linalg.norm(after - before) > 0.05
    scene.plotter.camera.position = tuple(after + [0.1, 0.0, 0.0])
    scene.resize(640, 400)
    qtbot.waitUntil(lambda: scene.plotter.width() > 400)
    np.testing.assert_allclose(scene.plotter.camera.position, after + [0.1, 0.0, 0.0])


def test_camera_frusta_from_a_calibration(scene):
    calibration = make_calibration(("left", "top", "right"))
    scene.set_calibration(calibration)
    assert scene.toggle_actions["cameras"].isEnabled()
    assert not scene.is_drawn("cameras")  # hidden until asked for
    scene.set_layer_visible("cameras", True)
    assert scene.is_drawn("cameras")
    scene.set_preset("overview")
    assert scene.render_image().std() > 5
    camera = calibration["top"]
    pyramid = frustum_polydata(camera, depth_m=0.1)
    np.testing.assert_allclose(pyramid.points[0], camera.center)
    in_camera = camera.world_to_camera(np.asarray(pyramid.points[1:5]))
    np.testing.assert_allclose(in_camera[:, 2], 0.1)
    pixels = in_camera[:, :2] / in_camera[:, 2:] @ camera.matrix[:2, :2].T + camera.matrix[:2, 2]
    width, height = camera.size
    np.testing.assert_allclose(
        pixels,
        [[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]],
    )
    scene.toggle_actions["cameras"].trigger()
    assert not scene.is_drawn("cameras")
    scene.set_calibration(None)
    assert not scene.toggle_actions["cameras"].isEnabled()


def test_hand_meshes_follow_the_frames_and_switch_with_the_skeleton(scene):
    joints = synthetic_joints()
    scene.set_motion(joints)
    tetra = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]], dtype=float)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    verts = tetra[None, None] + joints[:, :, :1]  # (F, 2, 4, 3) on each wrist
    verts[4, 1] = np.nan
    scene.set_hand_meshes(verts, faces)
    assert scene.hand_style == "mesh" and scene.toggle_actions["mesh"].isChecked()
    scene.set_frame(3)
    assert scene.is_drawn("mesh") and not scene.is_drawn("skeleton")
    np.testing.assert_allclose(scene.hand_meshes[1].points, verts[3, 1], rtol=1e-6)
    scene.set_frame(4)
    assert scene.is_drawn("mesh", hand=0) and not scene.is_drawn("mesh", hand=1)
    scene.toggle_actions["mesh"].trigger()  # the toolbar's toggle back to the skeleton
    assert scene.hand_style == "skeleton"
    assert scene.is_drawn("skeleton") and not scene.is_drawn("mesh")
    scene.toggle_actions["hands"].trigger()
    assert not scene.is_drawn("skeleton") and not scene.is_drawn("mesh")
    with pytest.raises(ValueError, match="frames"):
        scene.set_hand_meshes(verts[:5], faces)
    scene.set_hand_meshes(None)
    assert not scene.toggle_actions["mesh"].isEnabled()


class LazyMeshes:
    """Meshes made when a frame is asked for (as the application poses fitted hands)."""

    def __init__(self, verts):
        self.verts = verts
        self.shape = verts.shape
        self.asked: list[int] = []

    def __len__(self):
        return len(self.verts)

    def __getitem__(self, frame):
        self.asked.append(frame)
        return self.verts[frame]


def test_hand_meshes_may_be_made_frame_by_frame(scene):
    joints = synthetic_joints()
    scene.set_motion(joints)
    tetra = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]], dtype=float)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    lazy = LazyMeshes((tetra[None, None] + joints[:, :, :1]).astype(np.float32))
    scene.set_hand_meshes(lazy, faces)
    scene.set_frame(7)
    assert lazy.asked[-1] == 7 and 3 not in lazy.asked  # only the frames shown are made
    np.testing.assert_allclose(scene.hand_meshes[0].points, lazy.verts[7, 0], rtol=1e-6)
    with pytest.raises(ValueError, match="frames"):
        scene.set_hand_meshes(LazyMeshes(lazy.verts[:5]), faces)


def test_close_releases_the_plotter(qtbot):
    if QGuiApplication.platformName() in ("offscreen", "minimal"):
        pytest.fail("Scene3D needs an OpenGL window: run the tests under scripts/with_display.sh")
    view = Scene3D()
    qtbot.addWidget(view)
    view.show()
    qtbot.waitExposed(view)
    plotter = view.plotter
    assert plotter._id_name in pv.plotting._ALL_PLOTTERS
    view.close()
    assert plotter._closed and plotter.render_window is None
    assert plotter._id_name not in pv.plotting._ALL_PLOTTERS
    view.set_frame(3)  # harmless after close
    with pytest.raises(RuntimeError, match="closed"):
        view.render_image()


def test_the_placeholder_answers_every_call_the_window_makes_of_the_3d_view(qtbot):
    import inspect

    from widgets.scene3d_placeholder import Scene3DPlaceholder

    placeholder = Scene3DPlaceholder("no display")
    qtbot.addWidget(placeholder)
    names = [n for n in vars(Scene3DPlaceholder) if not n.startswith("_")]
    assert {"set_motion", "set_hand_meshes", "set_calibration", "set_frame"} <= set(names)
    for name in names:
        ours, theirs = getattr(Scene3DPlaceholder, name), getattr(Scene3D, name)
        if callable(ours):
            assert inspect.signature(ours).parameters.keys() == (
                inspect.signature(theirs).parameters.keys()
            ), name
    placeholder.set_motion(np.zeros((3, 2, 21, 3)), None, 59.94)
    assert not placeholder.has_hand_meshes and placeholder.hand_style == "skeleton"


def test_software_opengl_is_told_from_the_renderer_string():
    from widgets.view3d import software_opengl

    class Window:
        def __init__(self, renderer: str) -> None:
            self.renderer = renderer

        def ReportCapabilities(self) -> str:  # VTK's name
            return f"OpenGL vendor string:  Mesa\nOpenGL renderer string:  {self.renderer}\n"

    assert software_opengl(Window("llvmpipe (LLVM 15.0.6, 256 bits)"))
    assert not software_opengl(Window("NVIDIA GeForce RTX 4090/PCIe/SSE2"))
