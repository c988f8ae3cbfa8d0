"""The 3D scene: the keyboard, both hands, fingertip trails and the cameras, in one VTK view.

:class:`Scene3D` is a toolbar over a pyvistaqt ``QtInteractor``. It renders on demand only (no
auto-update timer), once per :meth:`Scene3D.set_frame`, so that several VTK views in one window
do not slow each other down. Every layer is built once and then updated in place: a frame moves
the points of existing meshes and rewrites their colour arrays, nothing is added or removed.

Layers
------
- Keyboard: the 88 keys of :class:`widgets.piano_scene.KeyboardMesh` and the case; a pressed key
  goes down and turns green.
- Hands as a skeleton (the default): a sphere on every joint, a tube along every bone, the left
  hand blue and the right hand coral, the fingertips in their finger's colour. Joints that are
  missing (NaN) are hidden with the bones that touch them.
- Hands as skinned meshes, when :meth:`Scene3D.set_hand_meshes` gave vertices for every frame.
- Fingertip trails: the path of each fingertip over a window around the current frame, in the
  finger's colour (:data:`FINGER_RGB`), fading out towards the window's ends.
- Camera frusta: a small pyramid per calibrated camera, with its name.

World frame = piano frame (see :mod:`pipeline.core.piano`): x along the keyboard, y from the keys'
front edge to the back, z up, metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import pyvista as pv
from numpy.typing import ArrayLike, NDArray
from PySide6.QtCore import QEvent, QObject, QSignalBlocker, Qt, QTimer
from PySide6.QtGui import QAction, QActionGroup
from PySide6.QtWidgets import QLabel, QSizePolicy, QSpinBox, QToolBar, QVBoxLayout, QWidget
from pyvistaqt import QtInteractor
from vtkmodules.vtkFiltersCore import vtkTubeFilter
from vtkmodules.vtkRenderingCore import vtkGlyph3DMapper

from pipeline.core.metrics import motion_pressed_keys
from pipeline.core.piano import GRAND, KEY_COUNT, PianoGeometry
from pipeline.core.skeleton import FINGERTIPS
from pipeline.data.calibration import Calibration, Camera
from widgets.palette import FINGER_COLORS, HAND_COLORS, hex_to_rgb
from widgets.piano_scene import CASE_RGB, SKIN_LOOK, KeyboardMesh, case_mesh, hand_mesh

__all__ = [
    "BONES",
    "FINGER_RGB",
    "HAND_RGB",
    "PRESETS",
    "HandMeshFrames",
    "Scene3D",
    "bone_cells",
    "frustum_polydata",
    "playing_range_x",
    "preset_camera",
    "trail_polydata",
]

FINGER_RGB = tuple(hex_to_rgb(color) for color in FINGER_COLORS)
"""Colour of each finger's fingertip and trail, thumb to pinky (RGB in [0, 1])."""

HAND_RGB = tuple(hex_to_rgb(color) for color in HAND_COLORS)
"""Colour of the left (0) and right (1) skeleton (RGB in [0, 1])."""

BONES = (
    (0, 1), (1, 2), (2, 3), (3, 4),
    (0, 5), (5, 6), (6, 7), (7, 8),
    (9, 10), (10, 11), (11, 12),
    (13, 14), (14, 15), (15, 16),
    (0, 17), (17, 18), (18, 19), (19, 20),
    (5, 9), (9, 13), (13, 17),
)  # fmt: skip
"""Joint pairs joined by a tube: the five fingers and the palm's outline (MediaPipe order)."""

PRESETS = ("player", "top", "side", "overview")
"""View presets of :meth:`Scene3D.set_preset`: from the bench, from above, from the bass end,
and from far enough to see the cameras."""

BACKGROUND_TOP_RGB = (0.27, 0.29, 0.33)
BACKGROUND_BOTTOM_RGB = (0.11, 0.12, 0.14)
FRUSTUM_RGB = (0.78, 0.82, 0.88)
JOINT_RADIUS_M = 0.005
BONE_RADIUS_M = 0.0027
FRUSTUM_DEPTH_M = 0.09
TRAIL_LINE_WIDTH_PX = 3.0
DEFAULT_TRAIL_FRAMES = 30
MAX_TRAIL_FRAMES = 600
VIEW_ANGLE_DEG = 30.0
# The hands' working space above the keys that every preset keeps in view (metres).
HAND_SPACE_TOP_M = 0.16


# --------------------------------------------------------------------------------------------
# Geometry helpers (numpy and pyvista only, no Qt)
# --------------------------------------------------------------------------------------------


def bone_cells(visible: NDArray[np.bool_]) -> NDArray[np.int64]:
    """VTK line cells ``[2, a, b, 2, ...]`` of the :data:`BONES` whose both joints are visible.

    Parameters
    ----------
    visible
        (21,) bool per joint.
    """
    bones = np.asarray(BONES, dtype=np.int64)
    kept = bones[visible[bones[:, 0]] & visible[bones[:, 1]]]
    return np.hstack([np.full((len(kept), 1), 2, dtype=np.int64), kept]).ravel()


#: How long the view waits for its OpenGL context (and between the two renders) when warming up.
WARM_UP_RETRY_MS = 50
#: At most about this many frames are read to find where a motion plays (:func:`playing_range_x`).
PLAYING_RANGE_FRAMES = 2048


def software_opengl(render_window) -> bool:
    """Whether ``render_window`` (with a current context) draws on the CPU (Mesa's llvmpipe or
    softpipe, as on a machine without a GPU or under a virtual display)."""
    capabilities = render_window.ReportCapabilities() or ""
    renderer = next((line for line in capabilities.splitlines() if "renderer" in line), "")
    return any(name in renderer.lower() for name in ("llvmpipe", "softpipe", "software"))


def playing_range_x(
    joints: NDArray[np.float64], pad_m: float = 0.06, min_width_m: float = 0.5
) -> tuple[float, float] | None:
    """The stretch of keyboard ``(x_min, x_max)`` in metres where a motion's hands play.

    Parameters
    ----------
    joints
        (F, 2, 21, 3) joint positions in metres, NaN where missing.
    pad_m
        Added on each side of the range the joints cover (1st to 99th percentile).
    min_width_m
        The range is widened about its centre to at least this.

    Returns
    -------
    ``None`` when no joint is finite.
    """
    # A few thousand frames spread over the motion frame it as well as all of them would.
    step = max(1, len(joints) // PLAYING_RANGE_FRAMES)
    x = np.asarray(joints[::step, ..., 0], dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None
    lo, hi = np.percentile(x, [1, 99])
    lo, hi = lo - pad_m, hi + pad_m
    grow = max(min_width_m - (hi - lo), 0.0) / 2
    return float(lo - grow), float(hi + grow)


def trail_polydata(
    tips: NDArray[np.float64], current: int, window: int
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.uint8]]:
    """Points, line cells and RGBA colours of fingertip trails around one frame.

    Parameters
    ----------
    tips
        (F, 2, 5, 3) fingertip positions in metres (thumb to pinky per hand), NaN where missing.
    current
        The frame the trails are centred on.
    window
        Frames shown on each side of ``current``.

    Returns
    -------
    points
        (P, 3) the finite fingertip positions within the window, trail after trail
        (left thumb .. left pinky, right thumb .. right pinky), in frame order.
    lines
        VTK line cells ``[2, a, b, ...]``: one segment between each two consecutive frames of a
        trail whose positions are both finite, so that a gap breaks the trail.
    rgba
        (P, 4) uint8: the finger's colour; alpha falls from 255 at ``current`` towards 0 at the
        window's ends.
    """
    lo, hi = max(current - window, 0), min(current + window, len(tips) - 1)
    span = tips[lo : hi + 1]  # (n, 2, 5, 3)
    n = len(span)
    per_trail = np.moveaxis(span, 0, 2).reshape(10, n, 3)
    valid = np.isfinite(per_trail).all(axis=-1)  # (10, n)
    flat_valid = valid.ravel()
    points = per_trail.reshape(-1, 3)[flat_valid]
    new_index = np.cumsum(flat_valid) - 1
    joined = valid[:, :-1] & valid[:, 1:]  # (10, n - 1)
    rows, cols = np.nonzero(joined)
    start = new_index[rows * n + cols]
    lines = np.column_stack([np.full(len(start), 2), start, start + 1]).astype(np.int64).ravel()
    distance = np.abs(np.arange(lo, hi + 1) - current) / (window + 1)
    alpha = np.broadcast_to(255 * (1 - distance) ** 1.5, (10, n))[valid]
    finger = np.broadcast_to(np.tile(np.arange(5), 2)[:, None], (10, n))[valid]
    rgb = np.asarray(FINGER_RGB)[finger] * 255
    rgba = np.column_stack([rgb, alpha]).round().astype(np.uint8)
    return points, lines, rgba


def frustum_polydata(camera: Camera, depth_m: float = FRUSTUM_DEPTH_M) -> pv.PolyData:
    """A camera's viewing pyramid: its centre joined to the image corners at ``depth_m`` metres.

    The image's top edge carries a small triangle (pointing up in the image) so that the
    camera's roll can be read.
    """
    width, height = camera.size
    corners_px = np.array([[0, 0], [width, 0], [width, height], [0, height]], dtype=np.float64)
    # A triangle above the top edge, a fifth of the width wide.
    marker_px = np.array(
        [[0.4 * width, 0], [0.5 * width, -0.12 * width], [0.6 * width, 0]], dtype=np.float64
    )
    pixels = np.vstack([corners_px, marker_px]) - 0.5  # pixel edges, OpenCV centres
    homogeneous = np.column_stack([pixels, np.ones(len(pixels))])
    rays_camera = homogeneous @ np.linalg.inv(camera.matrix).T  # z = 1
    points_world = (rays_camera * depth_m) @ camera.rotation_matrix + camera.center
    points = np.vstack([camera.center, points_world])  # 0 centre, 1-4 corners, 5-7 marker
    lines = [2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 5, 1, 2, 3, 4, 1, 4, 5, 6, 7, 5]
    return pv.PolyData(points, lines=np.array(lines, dtype=np.int64))


@dataclass(frozen=True)
class CameraPose:
    """A view camera: where it is, what it looks at, which way is up (world frame, metres)."""

    position: tuple[float, float, float]
    focal_point: tuple[float, float, float]
    up: tuple[float, float, float]


def _fit_distance(
    points: NDArray[np.float64],
    focal: NDArray[np.float64],
    toward_eye: NDArray[np.float64],
    up: NDArray[np.float64],
    view_angle_deg: float,
    aspect: float,
) -> float:
    """Smallest eye distance along ``toward_eye`` at which every point is in the view frustum."""
    view = -toward_eye / np.linalg.norm(toward_eye)
    right = np.cross(view, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, view)
    tan_v = np.tan(np.radians(view_angle_deg) / 2)
    tan_h = tan_v * aspect
    offsets = points - focal
    farther = offsets @ view  # how much farther than the focal point each point lies
    needed = np.maximum(
        np.abs(offsets @ right) / tan_h - farther, np.abs(offsets @ true_up) / tan_v - farther
    )
    return float(needed.max())


def preset_camera(
    name: str,
    aspect: float,
    geometry: PianoGeometry = GRAND,
    extra_points: NDArray[np.float64] | None = None,
    focus_x: tuple[float, float] | None = None,
    view_angle_deg: float = VIEW_ANGLE_DEG,
) -> CameraPose:
    """The camera of a view preset (:data:`PRESETS`), framing the keyboard and the hands' space.

    Parameters
    ----------
    name
        One of :data:`PRESETS`.
    aspect
        Width / height of the view, so that the keyboard fills its width.
    geometry
        The keyboard.
    extra_points
        (N, 3) points the ``overview`` preset keeps in view as well (the camera centres).
    focus_x
        ``(x_min, x_max)`` metres of keyboard that the ``player``, ``top`` and ``side`` presets
        frame (where the hands play); the whole keyboard by default.
    view_angle_deg
        Vertical field of view, degrees.
    """
    if name not in PRESETS:
        raise ValueError(f"unknown view preset {name!r}; choose one of {', '.join(PRESETS)}")
    margin = 0.04
    x0, x1 = geometry.x_range
    if focus_x is not None and name != "overview":
        x0, x1 = max(focus_x[0], x0), min(focus_x[1], x1)
    depth = geometry.white_key_length
    box = np.array(
        [
            [x, y, z]
            for x in (x0 - margin, x1 + margin)
            for y in (-0.03, depth + 0.03)
            for z in (-0.06, HAND_SPACE_TOP_M)
        ]
    )
    focal = np.array([(x0 + x1) / 2, depth * 0.45, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    # Directions from the focal point to the eye.
    if name == "player":
        toward_eye = np.array([0.0, -0.62, 0.78])
    elif name == "top":
        toward_eye = np.array([0.0, 0.0, 1.0])
        up = np.array([0.0, 1.0, 0.0])
    elif name == "side":
        toward_eye = np.array([-1.0, -0.22, 0.34])
    else:
        toward_eye = np.array([0.3, -1.0, 1.05])
        if extra_points is not None and len(extra_points):
            box = np.vstack([box, extra_points])
            focal = (box.min(axis=0) + box.max(axis=0)) / 2
    toward_eye = toward_eye / np.linalg.norm(toward_eye)
    # The overview leaves room for the cameras' name labels.
    slack = 1.12 if name == "overview" else 1.04
    distance = _fit_distance(box, focal, toward_eye, up, view_angle_deg, aspect) * slack
    position = focal + distance * toward_eye
    return CameraPose(tuple(position), tuple(focal), tuple(up))


# --------------------------------------------------------------------------------------------
# Layers: each owns its meshes and actors and updates them in place
# --------------------------------------------------------------------------------------------


class _KeyboardLayer:
    """The keys (pressed ones down and green) and the case."""

    def __init__(self, plotter: QtInteractor, geometry: PianoGeometry) -> None:
        self.geometry = geometry
        self.keyboard = KeyboardMesh(geometry)
        mesh = self.keyboard.mesh
        self.key_of_cell = self.keyboard.key_of_point[mesh.regular_faces[:, 0]]
        self._rest_rgb = self.keyboard.key_colors()
        self._pressed_rgb = self.keyboard.key_colors(np.ones(KEY_COUNT, dtype=bool))
        mesh.cell_data["key_rgb"] = self._rest_rgb.copy()
        plotter.add_mesh(
            mesh,
            scalars="key_rgb",
            rgb=True,
            preference="cell",
            ambient=0.22,
            diffuse=0.78,
            specular=0.25,
            specular_power=30,
            name="keys",
            render=False,
        )
        plotter.add_mesh(
            case_mesh(geometry),
            color=CASE_RGB,
            ambient=0.35,
            specular=0.45,
            specular_power=40,
            name="case",
            render=False,
        )
        self._pressed = np.zeros(KEY_COUNT, dtype=bool)
        self._dip = np.zeros(KEY_COUNT)

    def update(self, pressed: NDArray[np.bool_], dip_m: NDArray[np.float64]) -> None:
        """Colour the ``pressed`` (88,) keys and push every key down by ``dip_m`` (88,) metres."""
        if not np.array_equal(pressed, self._pressed):
            self._pressed = pressed.copy()
            down = pressed[self.key_of_cell][:, None]
            colours = np.where(down, self._pressed_rgb, self._rest_rgb)
            self.keyboard.mesh.cell_data["key_rgb"][:] = colours
        if not np.array_equal(dip_m, self._dip):
            self._dip = dip_m.copy()
            self.keyboard.set_depression(dip_m)


class _SkeletonLayer:
    """Both hands as spheres on the joints and tubes along the bones."""

    def __init__(self, plotter: QtInteractor) -> None:
        self.joints: list[pv.PolyData] = []
        self.bones: list[pv.PolyData] = []
        self.actors: list[pv.Actor] = []
        sphere = pv.Sphere(radius=JOINT_RADIUS_M, theta_resolution=14, phi_resolution=10)
        for hand in range(2):
            joints, bones = self._meshes(hand)
            joint_actor = self._joint_actor(joints, sphere)
            plotter.add_actor(joint_actor, name=f"joints{hand}", render=False)
            tube = vtkTubeFilter()
            tube.SetInputData(bones)
            tube.SetRadius(BONE_RADIUS_M)
            tube.SetNumberOfSides(10)
            tube.CappingOn()
            bone_actor = plotter.add_mesh(
                tube,
                color=HAND_RGB[hand],
                smooth_shading=True,
                ambient=0.25,
                diffuse=0.75,
                specular=0.3,
                specular_power=25,
                name=f"bones{hand}",
                render=False,
            )
            self.joints.append(joints)
            self.bones.append(bones)
            self.actors += [joint_actor, bone_actor]
        self._visible = np.zeros((2, 21), dtype=bool)
        self.shown = True
        self._apply_visibility()

    @staticmethod
    def _meshes(hand: int) -> tuple[pv.PolyData, pv.PolyData]:
        joints = pv.PolyData(np.zeros((21, 3)))
        rgb = np.tile(np.asarray(HAND_RGB[hand]) * 0.8 + 0.2, (21, 1))
        rgb[list(FINGERTIPS)] = FINGER_RGB
        joints.point_data["rgb"] = (rgb * 255).round().astype(np.uint8)
        joints.point_data["visible"] = np.zeros(21, dtype=np.uint8)
        bones = pv.PolyData()
        bones.SetPoints(joints.GetPoints())  # one point array moves spheres and tubes
        return joints, bones

    @staticmethod
    def _joint_actor(joints: pv.PolyData, sphere: pv.PolyData) -> pv.Actor:
        mapper = vtkGlyph3DMapper()
        mapper.SetInputData(joints)
        mapper.SetSourceData(sphere)
        mapper.ScalingOff()
        mapper.SetMasking(True)
        mapper.SetMaskArray("visible")
        mapper.SetScalarModeToUsePointFieldData()
        mapper.SelectColorArray("rgb")
        mapper.SetColorModeToDirectScalars()
        actor = pv.Actor(mapper=mapper)
        prop = actor.prop
        prop.ambient, prop.diffuse, prop.specular, prop.specular_power = 0.25, 0.75, 0.4, 30
        prop.interpolation = "phong"
        return actor

    def update(self, frame_joints: NDArray[np.float64]) -> None:
        """Move the skeletons to ``frame_joints`` (2, 21, 3) metres; NaN joints are hidden."""
        visible = np.isfinite(frame_joints).all(axis=-1)
        for hand in range(2):
            points = frame_joints[hand]
            if visible[hand].any():
                # Hidden joints sit on a visible one so that they never widen the bounds.
                points = np.where(visible[hand][:, None], points, points[visible[hand]][0])
                self.joints[hand].points[:] = points
            if not np.array_equal(visible[hand], self._visible[hand]):
                self.joints[hand].point_data["visible"][:] = visible[hand]
                self.bones[hand].lines = bone_cells(visible[hand])
        if not np.array_equal(visible, self._visible):
            self._visible = visible
            self._apply_visibility()

    def hide_all(self) -> None:
        self.update(np.full((2, 21, 3), np.nan))

    def set_shown(self, shown: bool) -> None:
        self.shown = shown
        self._apply_visibility()

    def visible_joints(self) -> NDArray[np.bool_]:
        """(2, 21) bool: the joints drawn now (before the layer's own on/off switch)."""
        return self._visible.copy()

    def _apply_visibility(self) -> None:
        for hand in range(2):
            on = self.shown and bool(self._visible[hand].any())
            for actor in self.actors[2 * hand : 2 * hand + 2]:
                actor.SetVisibility(on)


@runtime_checkable
class HandMeshFrames(Protocol):
    """Skinned hand meshes made one frame at a time: ``shape`` is (F, 2, V, 3) and
    ``frames[f]`` the (2, V, 3) vertices of frame ``f`` in metres."""

    @property
    def shape(self) -> tuple[int, int, int, int]: ...

    def __len__(self) -> int: ...

    def __getitem__(self, frame: int) -> NDArray[np.float32]: ...


class _HandMeshLayer:
    """Both hands as skinned meshes, moved to the current frame's vertices."""

    def __init__(self, plotter: QtInteractor) -> None:
        self._plotter = plotter
        self.meshes: list[pv.PolyData] = []
        self.actors: list[pv.Actor] = []
        self.verts: NDArray[np.float32] | None = None
        self.shown = False

    def set_meshes(
        self,
        verts: NDArray[np.float32] | HandMeshFrames | None,
        faces: Sequence[NDArray[np.int64]],
    ) -> None:
        """Keep ``verts`` (F, 2, V, 3); (re)build the two meshes when the topology changes."""
        self.verts = verts
        if verts is None:
            self._set_actors_visible(False)
            return
        vertex_count = verts.shape[2]
        same = len(self.meshes) == 2 and all(
            mesh.n_points == vertex_count and np.array_equal(mesh.regular_faces, f)
            for mesh, f in zip(self.meshes, faces, strict=True)
        )
        if not same:
            for hand in range(len(self.actors)):
                self._plotter.remove_actor(f"hand_mesh{hand}", render=False)
            self.meshes = [hand_mesh(np.zeros((vertex_count, 3)), f) for f in faces]
            self.actors = [
                self._plotter.add_mesh(mesh, **SKIN_LOOK, name=f"hand_mesh{hand}", render=False)
                for hand, mesh in enumerate(self.meshes)
            ]

    def update(self, frame: int) -> None:
        if self.verts is None or not self.shown:
            self._set_actors_visible(False)
            return
        frame_verts = self.verts[frame]
        for hand, mesh in enumerate(self.meshes):
            verts = frame_verts[hand]
            finite = bool(np.isfinite(verts).all())
            if finite:
                mesh.points[:] = verts
            self.actors[hand].SetVisibility(finite)

    def _set_actors_visible(self, visible: bool) -> None:
        for actor in self.actors:
            actor.SetVisibility(visible)


class _TrailLayer:
    """The ten fingertip trails as one polyline mesh with per-point RGBA colours."""

    def __init__(self, plotter: QtInteractor) -> None:
        self.mesh = pv.PolyData(np.zeros((1, 3)))
        self.mesh.point_data["rgba"] = np.zeros((1, 4), dtype=np.uint8)
        self.actor = plotter.add_mesh(
            self.mesh,
            scalars="rgba",
            rgba=True,
            line_width=TRAIL_LINE_WIDTH_PX,
            render_lines_as_tubes=True,
            lighting=False,
            name="trails",
            render=False,
        )
        self.actor.SetVisibility(False)
        self.window = DEFAULT_TRAIL_FRAMES
        self.shown = True

    def update(self, tips: NDArray[np.float64] | None, frame: int) -> None:
        """Show the trails of ``tips`` (F, 2, 5, 3) around ``frame``; hide them for ``None``."""
        if tips is None or not self.shown or self.window == 0:
            self.actor.SetVisibility(False)
            return
        points, lines, rgba = trail_polydata(tips, frame, self.window)
        if len(lines) == 0:
            self.actor.SetVisibility(False)
            return
        self.mesh.points = points
        self.mesh.lines = lines
        self.mesh.point_data.set_array(rgba, "rgba")
        self.mesh.point_data.active_scalars_name = "rgba"
        self.actor.SetVisibility(True)


class _FrustumLayer:
    """A pyramid and a name label per calibrated camera."""

    def __init__(self, plotter: QtInteractor) -> None:
        self._plotter = plotter
        self.actors: list = []
        self.centres = np.zeros((0, 3))
        self.points = np.zeros((0, 3))  # every frustum's corners, for the overview's framing
        self.names: tuple[str, ...] = ()
        self.shown = False

    def set_calibration(self, calibration: Calibration | None) -> None:
        self._plotter.remove_actor("frusta", render=False)
        self._plotter.remove_actor("frustum_labels", render=False)
        self.actors = []
        if calibration is None or len(calibration) == 0:
            self.centres, self.points, self.names = np.zeros((0, 3)), np.zeros((0, 3)), ()
            return
        self.names = calibration.names
        self.centres = np.array([camera.center for camera in calibration])
        pyramids = pv.merge([frustum_polydata(camera) for camera in calibration])
        self.points = np.array(pyramids.points)
        lines = self._plotter.add_mesh(
            pyramids,
            color=FRUSTUM_RGB,
            line_width=1.5,
            lighting=False,
            name="frusta",
            render=False,
        )
        labels = self._plotter.add_point_labels(
            self.centres,
            list(self.names),
            font_size=12,
            text_color="white",
            shape_color=(0.16, 0.18, 0.22),
            shape_opacity=0.7,
            margin=3,
            show_points=False,
            always_visible=True,
            name="frustum_labels",
            render=False,
        )
        self.actors = [lines, labels]
        self.set_shown(self.shown)

    def set_shown(self, shown: bool) -> None:
        self.shown = shown
        for actor in self.actors:
            actor.SetVisibility(shown)


class _ResizeWatcher(QObject):
    """Calls back when the watched widget is resized (the view keeps a preset framed)."""

    def __init__(self, callback, parent: QObject) -> None:
        super().__init__(parent)
        self._callback = callback

    def eventFilter(self, watched: QObject, event: QEvent) -> bool:
        if event.type() == QEvent.Type.Resize:
            self._callback()
        return False


# --------------------------------------------------------------------------------------------
# The widget
# --------------------------------------------------------------------------------------------


class Scene3D(QWidget):
    """The keyboard, the hands, the fingertip trails and the cameras in an interactive 3D view.

    Built bare it shows the keyboard alone; :meth:`set_motion` adds the hands and
    :meth:`set_calibration` the cameras. :meth:`set_frame` moves everything to one frame and
    renders once. Whoever owns the view calls :meth:`close` when done with it, which releases
    the plotter's render window: Qt sends no close event to a child widget when its window
    closes.

    Parameters
    ----------
    parent
        The parent widget.
    geometry
        The keyboard drawn (and used to tell the pressed keys from the joints).

    Attributes
    ----------
    plotter
        The ``QtInteractor`` (render on demand: no auto-update timer).
    toolbar
        View presets, layer toggles, trail length and the frame read-out.
    preset_actions
        ``{preset name: QAction}`` of the toolbar's preset buttons.
    toggle_actions
        ``{"hands" | "trails" | "cameras" | "mesh": QAction}`` of its checkable toggles; the
        cameras start hidden, the mesh toggle is enabled once meshes are given.
    trail_spin
        The toolbar's spin box of :attr:`trajectory_window`.
    frame_label
        The toolbar's read-out of the frame and its time.
    """

    def __init__(self, parent: QWidget | None = None, geometry: PianoGeometry = GRAND) -> None:
        super().__init__(parent)
        # A window of its own: an OpenGL widget makes Qt composite its whole top-level window
        # through OpenGL on every repaint of any widget in it (20 ms instead of 6 for a camera
        # frame with software OpenGL); in a native child window only this view pays for that.
        self.setAttribute(Qt.WidgetAttribute.WA_NativeWindow)
        self.geometry = geometry
        self._joints: NDArray[np.float64] | None = None
        self._tips: NDArray[np.float64] | None = None
        self._pressed: NDArray[np.bool_] | None = None
        self._dip: NDArray[np.float64] | None = None
        self.fps = 59.94
        self._frame = 0
        self._preset = "player"
        self._preset_pose: CameraPose | None = None
        self._focus_x: tuple[float, float] | None = None
        self._closed = False
        self._warmed_up = False

        self.plotter = QtInteractor(self, auto_update=False, lighting="none")
        self.plotter.setMinimumSize(320, 200)
        # pyvista's single-key shortcuts ("q" closes the plotter) do not belong in a dock.
        if self.plotter.iren is not None:
            self.plotter.iren.clear_key_event_callbacks()
        self._set_up_rendering()
        self._keyboard = _KeyboardLayer(self.plotter, geometry)
        self._skeleton = _SkeletonLayer(self.plotter)
        self._hand_meshes = _HandMeshLayer(self.plotter)
        self._trails = _TrailLayer(self.plotter)
        self._frusta = _FrustumLayer(self.plotter)

        self.toolbar = QToolBar("3D view")
        self.preset_actions: dict[str, QAction] = {}
        self.toggle_actions: dict[str, QAction] = {}
        self.trail_spin = QSpinBox()
        self.frame_label = QLabel()
        self._build_toolbar()
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(0)
        layout.addWidget(self.toolbar)
        layout.addWidget(self.plotter, stretch=1)
        self.plotter.installEventFilter(_ResizeWatcher(self._keep_preset_framed, self))
        self._apply_preset("player")
        self._update_frame_label()

    # ---- public API -------------------------------------------------------------------------

    @property
    def keyboard(self) -> KeyboardMesh:
        """The keyboard mesh; its cell array ``"key_rgb"`` (cells, 3) uint8 holds key colours."""
        return self._keyboard.keyboard

    @property
    def key_of_cell(self) -> NDArray[np.int64]:
        """(cells,) key index of every cell of :attr:`keyboard`'s mesh."""
        return self._keyboard.key_of_cell

    @property
    def frame(self) -> int:
        """The frame shown."""
        return self._frame

    @property
    def frame_count(self) -> int:
        """Frames of the motion (0 without one)."""
        return 0 if self._joints is None else len(self._joints)

    @property
    def preset(self) -> str:
        """The last view preset applied."""
        return self._preset

    @property
    def trajectory_window(self) -> int:
        """Frames of fingertip trail shown on each side of the current frame."""
        return self._trails.window

    @property
    def joint_meshes(self) -> tuple[pv.PolyData, pv.PolyData]:
        """The left and right skeleton's joints: points (21, 3) m, point array ``"visible"``."""
        return self._skeleton.joints[0], self._skeleton.joints[1]

    @property
    def bone_meshes(self) -> tuple[pv.PolyData, pv.PolyData]:
        """The left and right skeleton's bones: line cells between visible joints."""
        return self._skeleton.bones[0], self._skeleton.bones[1]

    @property
    def trail_mesh(self) -> pv.PolyData:
        """The fingertip trails (:func:`trail_polydata`), point array ``"rgba"`` (P, 4) uint8."""
        return self._trails.mesh

    @property
    def hand_meshes(self) -> tuple[pv.PolyData, ...]:
        """The left and right skinned meshes (empty before :meth:`set_hand_meshes`)."""
        return tuple(self._hand_meshes.meshes)

    def is_drawn(self, layer: str, hand: int | None = None) -> bool:
        """Whether anything of ``layer`` is drawn now.

        Parameters
        ----------
        layer
            ``"skeleton"``, ``"mesh"``, ``"trails"`` or ``"cameras"``. A layer is not drawn when
            it is switched off, has no data, or nothing to show at this frame.
        hand
            For ``"skeleton"`` and ``"mesh"``: only the left (0) or the right (1) hand.
        """
        actors = {
            "skeleton": self._skeleton.actors,
            "mesh": self._hand_meshes.actors,
            "trails": [self._trails.actor],
            "cameras": self._frusta.actors,
        }
        if layer not in actors:
            raise ValueError(f"unknown layer {layer!r}")
        chosen = actors[layer]
        if hand is not None:
            if layer not in ("skeleton", "mesh"):
                raise ValueError(f"layer {layer!r} is not drawn per hand")
            per_hand = len(chosen) // 2
            chosen = chosen[hand * per_hand : (hand + 1) * per_hand]
        return any(actor.GetVisibility() for actor in chosen)

    def set_motion(
        self,
        joints: ArrayLike | None,
        pressed: ArrayLike | None = None,
        fps: float = 59.94,
        depression: ArrayLike | None = None,
        *,
        render: bool = True,
    ) -> None:
        """Show a two-hand motion (or none).

        Parameters
        ----------
        joints
            (F, 2, 21, 3) joint positions in metres in the piano frame, hand 0 left, MediaPipe
            joint order; NaN where missing. ``None`` removes the hands.
        pressed
            (F, 88) bool keys drawn pressed (green, down). By default the keys the motion's
            fingertips press (:func:`pipeline.core.metrics.motion_pressed_keys`).
        fps
            Frames per second of the motion (for the time read-out).
        depression
            (F, 88) key dip at the front edge in metres. By default a pressed key is fully down.
        render
            ``False`` leaves the drawing to a later :meth:`render` (a software renderer takes
            tens of milliseconds: a caller may want the GUI thread to answer in between).
        """
        self.fps = float(fps)
        if joints is None:
            self._joints = self._tips = self._pressed = self._dip = self._focus_x = None
            self._hand_meshes.set_meshes(None, ())
            self._set_mesh_available(False)
            self._keep_preset_framed()
            self._show_frame(0, render)
            return
        joints = np.asarray(joints)  # float32 stays so: a long motion is not copied
        if not np.issubdtype(joints.dtype, np.floating):
            joints = joints.astype(np.float64)
        if joints.ndim != 4 or joints.shape[1:] != (2, 21, 3):
            raise ValueError(f"joints must have shape (F, 2, 21, 3), got {joints.shape}")
        frames = len(joints)
        pressed = (
            motion_pressed_keys(joints, geometry=self.geometry)
            if pressed is None
            else (_checked_keys(pressed, frames, "pressed").astype(bool))
        )
        if depression is None:
            dip = None  # a pressed key is fully down: worked out per frame
        else:
            dip = np.nan_to_num(_checked_keys(depression, frames, "depression").astype(float))
        self._joints = joints
        self._tips = joints[:, :, list(FINGERTIPS)]
        self._focus_x = playing_range_x(joints)
        self._pressed, self._dip = pressed, dip
        if self._hand_meshes.verts is not None and len(self._hand_meshes.verts) != frames:
            self._hand_meshes.set_meshes(None, ())
            self._set_mesh_available(False)
        self._keep_preset_framed()
        self._show_frame(min(self._frame, frames - 1), render)

    def set_hand_meshes(
        self,
        verts: ArrayLike | None,
        faces: ArrayLike | Sequence[ArrayLike] | None = None,
        *,
        render: bool = True,
    ) -> None:
        """Give the skinned hand meshes of every frame of the motion, or ``None`` to drop them.

        Parameters
        ----------
        verts
            (F, 2, V, 3) vertex positions in metres, F as in :meth:`set_motion`; a hand whose
            vertices hold a NaN in a frame is hidden there. Either an array or a
            :class:`HandMeshFrames` that poses each frame when it is shown (a long piece's
            meshes would not fit in memory at once).
        faces
            (T, 3) triangles shared by both hands, or a pair of (T, 3) arrays (left, right).

        render
            ``False`` leaves the drawing to a later :meth:`render`.

        Showing the meshes switches the hands to mesh style; :meth:`set_hand_style` switches
        back.
        """
        if verts is None:
            self._hand_meshes.set_meshes(None, ())
            self._set_mesh_available(False)
            self.set_hand_style("skeleton", render=render)
            return
        if isinstance(verts, np.ndarray) or not isinstance(verts, HandMeshFrames):
            verts = np.asarray(verts, dtype=np.float32)
        if len(verts.shape) != 4 or verts.shape[1] != 2 or verts.shape[3] != 3:
            raise ValueError(f"verts must have shape (F, 2, V, 3), got {verts.shape}")
        if verts.shape[0] != self.frame_count:
            raise ValueError(
                f"verts has {verts.shape[0]} frames but the motion has {self.frame_count}"
            )
        if faces is None:
            raise ValueError("faces are needed with verts")
        pair = _face_pair(faces, verts.shape[2])
        self._hand_meshes.set_meshes(verts, pair)
        self._set_mesh_available(True)
        self.set_hand_style("mesh", render=render)

    def set_hand_style(self, style: str, *, render: bool = True) -> None:
        """Draw the hands as ``"skeleton"`` or as ``"mesh"`` (when meshes were given)."""
        if style not in ("skeleton", "mesh"):
            raise ValueError(f"hand style must be 'skeleton' or 'mesh', not {style!r}")
        mesh = style == "mesh" and self._hand_meshes.verts is not None
        with QSignalBlocker(self.toggle_actions["mesh"]):
            self.toggle_actions["mesh"].setChecked(mesh)
        self._apply_layer_switches()
        self._render_frame(render)

    @property
    def has_hand_meshes(self) -> bool:
        """Whether skinned meshes were given for the motion (the hands can be drawn as meshes)."""
        return self._hand_meshes.verts is not None

    @property
    def hand_style(self) -> str:
        """``"mesh"`` when the skinned meshes are drawn, else ``"skeleton"``."""
        return "mesh" if self._hand_meshes.shown else "skeleton"

    def set_calibration(self, calibration: Calibration | None) -> None:
        """Draw a frustum and the name of each camera of ``calibration`` (``None``: no cameras)."""
        self._frusta.set_calibration(calibration)
        self.toggle_actions["cameras"].setEnabled(calibration is not None)
        self._frusta.set_shown(self.toggle_actions["cameras"].isChecked())
        self._keep_preset_framed()
        self._render()

    def set_frame(self, frame: int) -> None:
        """Move keys, hands and trails to ``frame`` (clamped to the motion) and render once."""
        self._show_frame(frame, render=True)

    def render(self) -> None:
        """Draw the scene as it is now (after changes made with ``render=False``)."""
        self._render()

    def _show_frame(self, frame: int, render: bool) -> None:
        if self._closed:
            return
        self._frame = int(np.clip(frame, 0, max(self.frame_count - 1, 0)))
        self._render_frame(render)

    def set_trajectory_window(self, frames: int) -> None:
        """Show ``frames`` frames of fingertip trail on each side of the current frame."""
        frames = int(np.clip(frames, 0, MAX_TRAIL_FRAMES))
        self._trails.window = frames
        with QSignalBlocker(self.trail_spin):
            self.trail_spin.setValue(frames)
        self._render_frame()

    def set_layer_visible(self, layer: str, visible: bool) -> None:
        """Switch a layer on or off: ``"hands"``, ``"trails"`` or ``"cameras"``."""
        if layer not in ("hands", "trails", "cameras"):
            raise ValueError(f"unknown layer {layer!r}")
        with QSignalBlocker(self.toggle_actions[layer]):
            self.toggle_actions[layer].setChecked(visible)
        self._apply_layer_switches()
        self._render_frame()

    def set_preset(self, name: str) -> None:
        """Move the view to a preset of :data:`PRESETS` and render."""
        self._apply_preset(name)
        self._render()

    def render_image(self) -> NDArray[np.uint8]:
        """(H, W, 3) uint8 RGB image of the view as it is now."""
        if self._closed:
            raise RuntimeError("the 3D view is closed")
        return np.asarray(self.plotter.screenshot(return_img=True))[..., :3].copy()

    def close(self) -> bool:
        """Close the plotter (releasing its render window) and the widget."""
        self._close_plotter()
        return super().close()

    def showEvent(self, event) -> None:
        super().showEvent(event)
        if not self._warmed_up:
            self._warmed_up = True
            QTimer.singleShot(0, self, self._warm_up)

    def _warm_up(self) -> None:
        """Draw the hands' and trails' kinds of actor once, hidden inside the keys, before any
        motion comes: OpenGL compiles their shaders at their first draw, which with software
        OpenGL more than doubled the first frame of a motion (86 ms instead of 34)."""
        if self._closed or self._joints is not None:
            return
        if not self.plotter.isValid():  # no OpenGL context until the window is first shown
            QTimer.singleShot(WARM_UP_RETRY_MS, self, self._warm_up)
            return
        if software_opengl(self.plotter.render_window):
            # Anti-aliasing is a full-screen pass: on a CPU it made each frame 40 % slower
            # (31 ms instead of 19), more than a smooth edge is worth while scrubbing.
            self.plotter.disable_anti_aliasing()
        x0, x1, y0, y1, z0, _z1 = self._keyboard.keyboard.mesh.bounds
        inside = np.array([(x0 + x1) / 2, (y0 + y1) / 2, z0 + 0.004])
        still = np.broadcast_to(inside, (2, 2, len(FINGERTIPS), 3)).copy()
        self._skeleton.update(np.broadcast_to(inside, (2, 21, 3)).copy())
        self._trails.update(still, 0)
        self._render()
        self._skeleton.hide_all()
        self._trails.update(None, 0)
        QTimer.singleShot(WARM_UP_RETRY_MS, self, self._render)

    def closeEvent(self, event) -> None:
        self._close_plotter()
        super().closeEvent(event)

    # ---- internals --------------------------------------------------------------------------

    def _set_up_rendering(self) -> None:
        plotter = self.plotter
        plotter.set_background(BACKGROUND_BOTTOM_RGB, top=BACKGROUND_TOP_RGB)
        # A key light from above the player, a fill from the bass side and a rim from behind,
        # as in the synthetic camera views, so that neighbouring fingers separate by shading.
        for position, intensity in (
            ((0.1, -0.9, 1.6), 0.8),
            ((-1.2, 0.2, 0.8), 0.35),
            ((0.8, 1.2, 1.0), 0.35),
            ((0.0, -0.4, -1.0), 0.12),
        ):
            light = pv.Light(position=position, focal_point=(0.0, 0.05, 0.0), intensity=intensity)
            light.positional = False
            plotter.add_light(light)
        plotter.enable_anti_aliasing("fxaa")
        plotter.camera.view_angle = VIEW_ANGLE_DEG

    def _build_toolbar(self) -> None:
        bar = self.toolbar
        bar.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextOnly)
        bar.setMovable(False)
        group = QActionGroup(self)
        group.setExclusive(True)
        tips = {
            "player": "View from the bench",
            "top": "View from above",
            "side": "View from the bass end",
            "overview": "View the keyboard and the cameras",
        }
        for name in PRESETS:
            action = QAction(name.capitalize(), self, checkable=True, toolTip=tips[name])
            action.triggered.connect(lambda _checked=False, n=name: self.set_preset(n))
            group.addAction(action)
            bar.addAction(action)
            self.preset_actions[name] = action
        bar.addSeparator()
        toggles = {
            "hands": ("Hands", "Show the hands"),
            "trails": ("Trails", "Show the fingertip trails"),
            "cameras": ("Cameras", "Show the camera frusta"),
            "mesh": ("Mesh", "Draw the hands as meshes instead of skeletons"),
        }
        for key, (text, tip) in toggles.items():
            # The cameras start hidden: the player's view usually looks out of one of them.
            checked = key in ("hands", "trails")
            action = QAction(text, self, checkable=True, checked=checked, toolTip=tip)
            action.toggled.connect(self._on_toggle)
            bar.addAction(action)
            self.toggle_actions[key] = action
        self.toggle_actions["cameras"].setEnabled(False)
        self.toggle_actions["mesh"].setEnabled(False)
        bar.addSeparator()
        self.trail_spin.setRange(0, MAX_TRAIL_FRAMES)
        self.trail_spin.setValue(DEFAULT_TRAIL_FRAMES)
        self.trail_spin.setPrefix("Trail ±")
        self.trail_spin.setSuffix(" frames")
        self.trail_spin.setSingleStep(10)
        self.trail_spin.setToolTip("Frames of fingertip trail before and after the current frame")
        self.trail_spin.valueChanged.connect(self.set_trajectory_window)
        bar.addWidget(self.trail_spin)
        spacer = QWidget()
        spacer.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Preferred)
        bar.addWidget(spacer)
        self.frame_label.setContentsMargins(8, 0, 8, 0)
        bar.addWidget(self.frame_label)

    def _on_toggle(self, _checked: bool) -> None:
        self._apply_layer_switches()
        self._render_frame()

    def _set_mesh_available(self, available: bool) -> None:
        action = self.toggle_actions["mesh"]
        action.setEnabled(available)
        if not available:
            with QSignalBlocker(action):
                action.setChecked(False)
        self._apply_layer_switches()

    def _apply_layer_switches(self) -> None:
        hands = self.toggle_actions["hands"].isChecked()
        mesh = self.toggle_actions["mesh"].isChecked() and self._hand_meshes.verts is not None
        self._skeleton.set_shown(hands and not mesh)
        self._hand_meshes.shown = hands and mesh
        self._trails.shown = self.toggle_actions["trails"].isChecked()
        self._frusta.set_shown(self.toggle_actions["cameras"].isChecked())

    def _render_frame(self, render: bool = True) -> None:
        """Update every layer to the current frame, then render once (unless not ``render``)."""
        if self._closed:
            return
        frame = self._frame
        if self._joints is None:
            self._keyboard.update(np.zeros(KEY_COUNT, dtype=bool), np.zeros(KEY_COUNT))
            self._skeleton.hide_all()
        else:
            pressed = self._pressed[frame]
            dip = pressed * self.geometry.key_travel if self._dip is None else self._dip[frame]
            self._keyboard.update(pressed, dip)
            self._skeleton.update(np.asarray(self._joints[frame], dtype=np.float64))
        self._hand_meshes.update(frame)
        self._trails.update(self._tips, frame)
        self._update_frame_label()
        if render:
            self._render()

    def _render(self) -> None:
        # Before its window is first shown the view has no OpenGL context yet (Qt warns "No
        # fbo" at each try); it draws the scene as it is then when the window appears.
        if not self._closed and self.plotter.isValid():
            self.plotter.render()

    def _update_frame_label(self) -> None:
        if self._joints is None:
            self.frame_label.setText("No motion")
            return
        self.frame_label.setText(
            f"Frame {self._frame} / {self.frame_count - 1}   {self._frame / self.fps:.2f} s"
        )

    def _apply_preset(self, name: str) -> None:
        size = self.plotter.size()
        aspect = size.width() / max(size.height(), 1)
        pose = preset_camera(
            name,
            aspect,
            self.geometry,
            extra_points=self._frusta.points,
            focus_x=self._focus_x,
        )
        camera = self.plotter.camera
        camera.position, camera.focal_point, camera.up = pose.position, pose.focal_point, pose.up
        camera.view_angle = VIEW_ANGLE_DEG
        self.plotter.renderer.ResetCameraClippingRange()
        self._preset = name
        self._preset_pose = self._current_pose()
        with QSignalBlocker(self.preset_actions[name]):
            self.preset_actions[name].setChecked(True)

    def _current_pose(self) -> CameraPose:
        camera = self.plotter.camera
        return CameraPose(tuple(camera.position), tuple(camera.focal_point), tuple(camera.up))

    def _keep_preset_framed(self) -> None:
        # Re-fit the preset to the new shape, unless the user has moved the camera since.
        if self._closed or self._preset_pose is None:
            return
        if _poses_close(self._current_pose(), self._preset_pose):
            self._apply_preset(self._preset)

    def _close_plotter(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.plotter.close()


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------


def _checked_keys(values: ArrayLike, frames: int, what: str) -> NDArray:
    array = np.asarray(values)
    if array.shape != (frames, KEY_COUNT):
        raise ValueError(f"{what} must have shape ({frames}, {KEY_COUNT}), got {array.shape}")
    return array


def _face_pair(
    faces: ArrayLike | Sequence[ArrayLike], vertex_count: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The left and right hands' (T, 3) triangles from one shared array or a pair."""
    if isinstance(faces, Sequence) and len(faces) == 2 and np.ndim(faces[0]) == 2:
        pair = (faces[0], faces[1])
    else:
        array = np.asarray(faces)
        pair = (array[0], array[1]) if array.ndim == 3 and len(array) == 2 else (array, array)
    out = []
    for f in pair:
        array = np.asarray(f, dtype=np.int64)
        if array.ndim != 2 or array.shape[1] != 3:
            raise ValueError(f"faces must have shape (T, 3), got {array.shape}")
        if array.size and (array.min() < 0 or array.max() >= vertex_count):
            raise ValueError(f"faces index vertices outside 0..{vertex_count - 1}")
        out.append(array)
    return out[0], out[1]


def _poses_close(a: CameraPose, b: CameraPose, tolerance: float = 1e-6) -> bool:
    return all(
        np.allclose(getattr(a, key), getattr(b, key), atol=tolerance)
        for key in ("position", "focal_point", "up")
    )
