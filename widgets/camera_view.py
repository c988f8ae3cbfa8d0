"""Camera views: one camera's video frame with its 2D detections drawn over it, and a grid.

:class:`CameraView` shows one camera: the frame (fitted to the view, aspect kept), zoomed with
the wheel around the cursor, panned by dragging, fitted again by a double-click. Over it, a
:class:`DetectionOverlay` (plain arrays) draws each hand's skeleton and joints, coloured per hand
and faded by score, with a marker per triangulation verdict (:class:`DetectionState`), and the
3D joints projected back into the camera. Clicking a joint selects it; its context menu forces
it in or out of the triangulation. The view only emits signals: the application records the
overrides and recomputes.

:class:`CameraGrid` lays out the views of every camera (3 + 2 for five), asks a
:class:`~widgets.frame_source.FrameSource` for each camera's video frame, and shows each frame
together with its overlay once it has arrived, so that a detection is never drawn over another
frame's image; the views change together, so that they always show the same instant.

Pixel coordinates follow OpenCV's convention, as the detections and the calibration do: the
centre of the top-left pixel is ``(0, 0)``, so the image covers ``[-0.5, W - 0.5]``.

The overlay is one graphics item per view, made once and given new arrays on each frame (no
scene rebuild, no item per joint: a hundred small items cost more to paint than the frame).
Joint markers keep their size on screen when zooming; lines are cosmetic (one screen pixel wide
whatever the zoom).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from functools import cache
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PySide6.QtCore import QEvent, QLineF, QPoint, QPointF, QRectF, QSize, Qt, QTimer, Signal
from PySide6.QtGui import (
    QBrush,
    QColor,
    QContextMenuEvent,
    QFont,
    QFontMetricsF,
    QImage,
    QKeySequence,
    QMouseEvent,
    QPainter,
    QPainterPath,
    QPen,
    QResizeEvent,
    QShortcut,
    QShowEvent,
    QWheelEvent,
)
from PySide6.QtWidgets import (
    QFrame,
    QGraphicsItem,
    QGraphicsScene,
    QGraphicsView,
    QGridLayout,
    QMenu,
    QStyleOptionGraphicsItem,
    QToolTip,
    QWidget,
)

from pipeline.core.skeleton import BONES as HAND_BONES
from pipeline.core.skeleton import HANDS, JOINT_NAMES, JOINTS
from pipeline.core.skeleton import SIDES as HAND_NAMES
from widgets import palette
from widgets.frame_source import FrameSource

__all__ = [
    "HAND_BONES",
    "CameraGrid",
    "CameraView",
    "DetectionOverlay",
    "DetectionState",
    "OverlayDrawing",
    "detection_states",
    "grid_cells",
    "overlay_from_results",
]


class DetectionState(IntEnum):
    """What the triangulation made of one detection (the values of ``DetectionOverlay.state``)."""

    NONE = 0  #: no verdict (not triangulated yet)
    INLIER = 1  #: used for the 3D joint
    REJECTED = 2  #: rejected by RANSAC
    FORCED_IN = 3  #: used because a person said so
    FORCED_OUT = 4  #: left out because a person said so
    NOT_TRIANGULATED = 5  #: detected, but the joint has no 3D point (too few views)


# --------------------------------------------------------------------------------------------
# The overlay model


@dataclass(frozen=True)
class DetectionOverlay:
    """One camera's detections at one frame, and what the triangulation made of them.

    Attributes
    ----------
    xy
        ``(2, 21, 2)`` detected joints, pixels in this camera's image; NaN where none.
    score
        ``(2, 21)`` detector confidence in [0, 1].
    state
        ``(2, 21)`` int8 :class:`DetectionState` values.
    reprojected
        ``(2, 21, 2)`` the 3D joints projected into this camera, pixels; NaN where there is no
        3D joint; ``None`` without 3D results.
    reproj_error
        ``(2, 21)`` pixels between each detection and its reprojection; ``None`` to use the
        distance between ``xy`` and ``reprojected``.
    """

    xy: NDArray[np.float64]
    score: NDArray[np.float64]
    state: NDArray[np.int8]
    reprojected: NDArray[np.float64] | None = None
    reproj_error: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        def checked(name: str, value: ArrayLike, shape: tuple[int, ...], dtype) -> np.ndarray:
            array = np.asarray(value, dtype=dtype)
            if array.shape != shape:
                raise ValueError(f"DetectionOverlay.{name} must be {shape}, got {array.shape}")
            return array

        object.__setattr__(self, "xy", checked("xy", self.xy, (HANDS, JOINTS, 2), np.float64))
        object.__setattr__(self, "score", checked("score", self.score, (HANDS, JOINTS), float))
        object.__setattr__(self, "state", checked("state", self.state, (HANDS, JOINTS), np.int8))
        if self.reprojected is not None:
            value = checked("reprojected", self.reprojected, (HANDS, JOINTS, 2), np.float64)
            object.__setattr__(self, "reprojected", value)
        if self.reproj_error is not None:
            value = checked("reproj_error", self.reproj_error, (HANDS, JOINTS), np.float64)
            object.__setattr__(self, "reproj_error", value)

    def errors_px(self) -> NDArray[np.float64] | None:
        """``(2, 21)`` reprojection error, pixels (NaN where unknown); ``None`` without 3D."""
        if self.reproj_error is not None:
            return self.reproj_error
        if self.reprojected is None:
            return None
        return np.linalg.norm(self.xy - self.reprojected, axis=-1)


def detection_states(
    detected: ArrayLike,
    *,
    inliers: ArrayLike | None = None,
    triangulated: ArrayLike | None = None,
    force_in: ArrayLike | None = None,
    force_out: ArrayLike | None = None,
) -> NDArray[np.int8]:
    """The :class:`DetectionState` of each detection, from the triangulation's arrays.

    Parameters
    ----------
    detected
        ``(..., 2, 21)`` bool: there is a detection.
    inliers
        ``(..., 2, 21)`` bool: the detection was used; ``None`` before triangulation (every
        detection then has no verdict).
    triangulated
        ``(..., 2, 21)`` bool: the joint has a 3D point; ``None`` for "wherever a detection was
        used".
    force_in, force_out
        ``(..., 2, 21)`` bool overrides; they win over the triangulation's verdict.

    Returns
    -------
    numpy.ndarray
        ``(..., 2, 21)`` int8; :attr:`DetectionState.NONE` where nothing was detected.
    """
    detected = np.asarray(detected, dtype=bool)
    states = np.full(detected.shape, DetectionState.NONE, dtype=np.int8)
    if inliers is not None:
        used = np.asarray(inliers, dtype=bool) & detected
        has_point = used if triangulated is None else np.asarray(triangulated, dtype=bool)
        states[detected & has_point] = DetectionState.REJECTED
        states[detected & ~has_point] = DetectionState.NOT_TRIANGULATED
        states[used] = DetectionState.INLIER
    if force_in is not None:
        states[detected & np.asarray(force_in, dtype=bool)] = DetectionState.FORCED_IN
    if force_out is not None:
        states[detected & np.asarray(force_out, dtype=bool)] = DetectionState.FORCED_OUT
    return states


def overlay_from_results(
    xy: ArrayLike,
    score: ArrayLike,
    *,
    inliers: ArrayLike | None = None,
    triangulated: ArrayLike | None = None,
    reprojected: ArrayLike | None = None,
    reproj_error: ArrayLike | None = None,
    force_in: ArrayLike | None = None,
    force_out: ArrayLike | None = None,
) -> DetectionOverlay:
    """Build one camera's overlay at one frame from the pipeline's arrays.

    Parameters
    ----------
    xy, score
        ``(2, 21, 2)`` pixels and ``(2, 21)`` scores of the camera's detections (a frame of
        ``keypoints2d.npz``).
    inliers, triangulated, force_in, force_out
        ``(2, 21)`` bool, as :func:`detection_states` takes them.
    reprojected
        ``(2, 21, 2)`` the 3D joints projected into the camera (pixels), or ``None``.
    reproj_error
        ``(2, 21)`` pixels (``results/keypoints3d.npz``), or ``None``.
    """
    xy = np.asarray(xy, dtype=np.float64)
    score = np.asarray(score, dtype=np.float64)
    detected = np.isfinite(xy).all(axis=-1) & (score > 0)
    if triangulated is None and reprojected is not None:
        triangulated = np.isfinite(np.asarray(reprojected, dtype=np.float64)).all(axis=-1)
    states = detection_states(
        detected,
        inliers=inliers,
        triangulated=triangulated,
        force_in=force_in,
        force_out=force_out,
    )
    return DetectionOverlay(xy, score, states, reprojected, reproj_error)


# --------------------------------------------------------------------------------------------
# Looks


HAND_COLORS = tuple(QColor(color) for color in palette.HAND_COLORS)
REJECTED_COLOR = QColor("#ff5252")
FORCED_IN_COLOR = QColor("#69f0ae")
FORCED_OUT_COLOR = QColor("#b0bec5")
REPROJECTED_COLOR = QColor("#ea80fc")
#: The registered keyboard's key outlines, drawn under the detections.
KEYBOARD_COLOR = QColor(255, 213, 79, 150)
OUTLINE_COLOR = QColor(0, 0, 0, 200)
LABEL_TEXT = QColor("#f2f2f2")
PROBLEM_TEXT = QColor("#ff8a80")
#: Opacity of a detection of score 0 (1 at score 1, linear between).
MIN_OPACITY = 0.25
#: Pixels on screen within which a click picks a joint.
PICK_RADIUS_PX = 8.0
#: Reprojections farther than this from their detection (image pixels) get a residual line.
RESIDUAL_LINE_PX = 6.0


class _Look(NamedTuple):
    """How a marker is drawn: a path in screen pixels around the joint, a pen and a brush."""

    path: QPainterPath
    pen: QPen
    brush: QBrush


def _ring(radius: float) -> QPainterPath:
    path = QPainterPath()
    path.addEllipse(QPointF(0, 0), radius, radius)
    return path


def _square(half: float) -> QPainterPath:
    path = QPainterPath()
    path.addRect(QRectF(-half, -half, 2 * half, 2 * half))
    return path


def _cross(half: float) -> QPainterPath:
    path = QPainterPath()
    path.moveTo(-half, -half)
    path.lineTo(half, half)
    path.moveTo(-half, half)
    path.lineTo(half, -half)
    return path


def _diamond(half: float) -> QPainterPath:
    path = QPainterPath()
    path.moveTo(0, -half)
    path.lineTo(half, 0)
    path.lineTo(0, half)
    path.lineTo(-half, 0)
    path.closeSubpath()
    return path


def _pen(color: QColor, width: float) -> QPen:
    pen = QPen(color, width)
    pen.setCosmetic(True)
    pen.setJoinStyle(Qt.PenJoinStyle.RoundJoin)
    pen.setCapStyle(Qt.PenCapStyle.RoundCap)
    return pen


@cache
def _state_looks() -> dict[tuple[int, int], _Look]:
    """``{(hand, state): look}`` of the detection markers (made once, shared by every view)."""
    none_brush = QBrush(Qt.BrushStyle.NoBrush)
    looks = {}
    for hand, color in enumerate(HAND_COLORS):
        fill = QBrush(color)
        dot = _ring(4.0)
        looks[hand, DetectionState.NONE] = _Look(_ring(3.5), QPen(Qt.PenStyle.NoPen), fill)
        looks[hand, DetectionState.INLIER] = _Look(dot, _pen(OUTLINE_COLOR, 1.2), fill)
        looks[hand, DetectionState.NOT_TRIANGULATED] = _Look(dot, _pen(color, 2.0), none_brush)
        rejected = _ring(6.0)
        rejected.addPath(_cross(3.2))
        red = _pen(REJECTED_COLOR, 2.0)
        looks[hand, DetectionState.REJECTED] = _Look(rejected, red, none_brush)
        forced_in = _square(6.0)
        forced_in.addEllipse(QPointF(0, 0), 2.5, 2.5)
        looks[hand, DetectionState.FORCED_IN] = _Look(forced_in, _pen(FORCED_IN_COLOR, 2.0), fill)
        forced_out = _square(5.5)
        forced_out.addPath(_cross(5.5))
        looks[hand, DetectionState.FORCED_OUT] = _Look(
            forced_out, _pen(FORCED_OUT_COLOR, 2.0), none_brush
        )
    return looks


@cache
def _reprojected_look() -> _Look:
    return _Look(_diamond(4.0), _pen(REPROJECTED_COLOR, 1.5), QBrush(Qt.BrushStyle.NoBrush))


@cache
def _selection_look() -> _Look:
    path = _ring(10.0)
    path.addEllipse(QPointF(0, 0), 12.0, 12.0)
    return _Look(path, _pen(QColor("#ffffff"), 2.0), QBrush(Qt.BrushStyle.NoBrush))


def score_opacity(score: ArrayLike) -> NDArray[np.float64]:
    """Opacity of detections by score: :data:`MIN_OPACITY` at 0 (or NaN), 1 at 1."""
    score = np.nan_to_num(np.asarray(score, dtype=np.float64), nan=0.0)
    return MIN_OPACITY + (1.0 - MIN_OPACITY) * np.clip(score, 0.0, 1.0)


def joint_label(hand: int, joint: int) -> str:
    """``'left index tip (8)'``: a joint's name for people."""
    return f"{HAND_NAMES[hand]} {JOINT_NAMES[joint].replace('_', ' ')} ({joint})"


# --------------------------------------------------------------------------------------------
# Graphics items


class _ImageItem(QGraphicsItem):
    """The video frame, drawn as it is (no conversion) with OpenCV's pixel-centre convention."""

    def __init__(self, size: tuple[int, int], changed: Callable[[], None]) -> None:
        super().__init__()
        self._changed = changed  # see CameraView._build_scene
        self._image = QImage()
        self._rect = QRectF()
        self.set_size(size)

    def set_size(self, size: tuple[int, int]) -> None:
        self.prepareGeometryChange()
        width, height = size
        self._rect = QRectF(-0.5, -0.5, width, height)

    def set_image(self, image: QImage | None) -> None:
        self._image = QImage() if image is None else image
        self._changed()

    @property
    def image(self) -> QImage:
        return self._image

    def boundingRect(self) -> QRectF:
        return self._rect

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem, widget=None) -> None:
        if self._image.isNull():
            painter.fillRect(self._rect, QColor("#2b2b2e"))
            return
        # Smooth when shrinking or enlarging a little; show the pixels themselves when zoomed in.
        smooth = painter.worldTransform().m11() < 3.0
        painter.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, smooth)
        painter.drawImage(self._rect, self._image)


#: Side of one sprite of the marker sheet (screen pixels); markers fit in it.
SPRITE_PX = 32


@cache
def _sprite_looks() -> tuple[_Look, ...]:
    """Every marker look, in sprite order: ``hand * 6 + state``, then reprojected, selection."""
    looks = _state_looks()
    states = [looks[hand, state] for hand in range(HANDS) for state in DetectionState]
    return (*states, _reprojected_look(), _selection_look())


_REPROJECTED_SPRITE = 2 * len(DetectionState)
_SELECTION_SPRITE = _REPROJECTED_SPRITE + 1


#: Marker opacities are drawn at this many levels (rounded up): the sheet holds each look at each
#: level, so that painting a marker is one plain copy.
OPACITY_LEVELS = 8


@cache
def _sprite_sheet(ratio: float) -> QImage:
    """The marker looks drawn once, side by side, a row per opacity level, for a pixel ratio."""
    looks = _sprite_looks()
    sheet = QImage(
        round(SPRITE_PX * len(looks) * ratio),
        round(SPRITE_PX * OPACITY_LEVELS * ratio),
        QImage.Format.Format_ARGB32_Premultiplied,
    )
    sheet.setDevicePixelRatio(ratio)
    sheet.fill(Qt.GlobalColor.transparent)
    painter = QPainter(sheet)
    painter.setRenderHint(QPainter.RenderHint.Antialiasing)
    for level in range(OPACITY_LEVELS):
        painter.setOpacity((level + 1) / OPACITY_LEVELS)
        for index, look in enumerate(looks):
            painter.setPen(look.pen)
            painter.setBrush(look.brush)
            centre = QPointF((index + 0.5) * SPRITE_PX, (level + 0.5) * SPRITE_PX)
            painter.drawPath(look.path.translated(centre))
    painter.end()
    return sheet


def _opacity_level(opacity: NDArray[np.float64]) -> NDArray[np.int64]:
    """The sheet row of each opacity in (0, 1]."""
    levels = np.ceil(np.asarray(opacity) * OPACITY_LEVELS).astype(np.int64) - 1
    return np.clip(levels, 0, OPACITY_LEVELS - 1)


@dataclass(frozen=True)
class OverlayDrawing:
    """What a view draws of its overlay, to check a view (do not modify the arrays).

    Attributes
    ----------
    markers
        ``(2, 21)`` int8: the :class:`DetectionState` drawn at each joint, -1 where none.
    opacity
        ``(2, 21)`` opacity of each joint's marker.
    bones
        ``(2, 20)`` bool: each bone of :data:`HAND_BONES` is drawn.
    reprojected
        ``(2, 21)`` bool: the joint's reprojection is drawn.
    residuals
        ``(2, 21)`` bool: a line joins the detection to its reprojection.
    """

    markers: NDArray[np.int8]
    opacity: NDArray[np.float64]
    bones: NDArray[np.bool_]
    reprojected: NDArray[np.bool_]
    residuals: NDArray[np.bool_]


class _KeyboardItem(QGraphicsItem):
    """The keyboard's key outlines projected into the image: one path, a hairline pen."""

    def __init__(self, changed: Callable[[], None]) -> None:
        super().__init__()
        self._changed = changed  # see CameraView._build_scene
        self._path = QPainterPath()
        self._pen = QPen(KEYBOARD_COLOR, 1.0)
        self._pen.setCosmetic(True)
        self._mark_pen = _pen(REPROJECTED_COLOR, 2.0)
        self.polylines: list[np.ndarray] = []
        self.marks: list[tuple[float, float, str]] = []

    def set_polylines(self, polylines: Sequence[np.ndarray]) -> None:
        """``(P, 2)`` image pixels each; a NaN point breaks its polyline."""
        self.prepareGeometryChange()
        self.polylines = [np.asarray(line, dtype=np.float64) for line in polylines]
        path = QPainterPath()
        for line in self.polylines:
            drawing = False
            for x, y in line:
                if not (math.isfinite(x) and math.isfinite(y)):
                    drawing = False
                elif drawing:
                    path.lineTo(x, y)
                else:
                    path.moveTo(x, y)
                    drawing = True
        self._path = path
        self._changed()

    def set_marks(self, marks: Sequence[tuple[float, float, str]]) -> None:
        self.prepareGeometryChange()
        self.marks = [(float(x), float(y), str(text)) for x, y, text in marks]
        self._changed()

    def boundingRect(self) -> QRectF:
        rect = self._path.boundingRect()
        for x, y, _text in self.marks:
            rect = rect.united(QRectF(x - 400, y - 400, 800, 800))
        return rect.adjusted(-2, -2, 2, 2)

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem, widget=None) -> None:
        painter.setPen(self._pen)
        painter.setBrush(Qt.BrushStyle.NoBrush)
        painter.drawPath(self._path)
        if not self.marks:
            return
        # Marks keep their size on screen: drawn in device coordinates at the mapped point.
        to_screen = painter.transform()
        painter.save()
        painter.resetTransform()
        painter.setPen(self._mark_pen)
        for x, y, text in self.marks:
            at = to_screen.map(QPointF(x, y))
            painter.drawLine(QLineF(at.x() - 6, at.y(), at.x() + 6, at.y()))
            painter.drawLine(QLineF(at.x(), at.y() - 6, at.x(), at.y() + 6))
            painter.drawText(QPointF(at.x() + 8, at.y() - 8), text)
        painter.restore()


class _OverlayItem(QGraphicsItem):
    """Draws every overlay layer of a view in one paint.

    Hundreds of small items cost more to paint than the frame itself; here bones and residual
    lines are drawn in batches (one call per hand and opacity step) and joint markers are
    copied from a sheet of pre-drawn sprites, at a constant size on screen.
    """

    OPACITY_STEPS = 8  # bones are batched by opacity, rounded to this many steps

    def __init__(self, changed: Callable[[], None]) -> None:
        super().__init__()
        self._changed = changed  # see CameraView._build_scene
        self._bounds = QRectF()
        self.show_detections = self.show_skeleton = self.show_reprojection = True
        self._bone_pens = [_pen(color, 2.0) for color in HAND_COLORS]
        self._residual_pen = _pen(REPROJECTED_COLOR, 1.0)
        self.clear()

    def clear(self) -> None:
        self._bone_batches: list[tuple[int, float, list[QLineF]]] = []
        self._residual_lines: list[QLineF] = []
        self._reprojected_xy = np.zeros((0, 2))
        # Sprites: scene positions (n, 2), sprite index (n,), opacity (n,).
        self._sprite_xy = np.zeros((0, 2))
        self._sprite_index = np.zeros(0, dtype=np.int64)
        self._sprite_opacity = np.zeros(0)
        self._selection_xy: tuple[float, float] | None = None
        self.drawing = OverlayDrawing(
            np.full((HANDS, JOINTS), -1, np.int8),
            np.zeros((HANDS, JOINTS)),
            np.zeros((HANDS, len(HAND_BONES)), bool),
            np.zeros((HANDS, JOINTS), bool),
            np.zeros((HANDS, JOINTS), bool),
        )
        self._changed()

    def set_bounds(self, rect: QRectF) -> None:
        self.prepareGeometryChange()
        self._bounds = QRectF(rect)

    def set_overlay(self, overlay: DetectionOverlay, residual_line_px: float) -> None:
        finite = np.isfinite(overlay.xy).all(axis=-1)
        opacity = np.where(finite, score_opacity(overlay.score), 0.0)
        states = np.where(finite, overlay.state, -1).astype(np.int8)
        bones = self._batch_bones(overlay, finite, opacity)
        reprojected, residuals = self._reprojection(overlay, finite, residual_line_px)
        hands, joints = np.nonzero(finite)
        known = np.isin(states[hands, joints], list(DetectionState))
        sprite = hands * len(DetectionState) + np.where(known, states[hands, joints], 0)
        self._sprite_xy = overlay.xy[hands, joints]
        self._sprite_index = sprite
        self._sprite_opacity = opacity[hands, joints]
        self.drawing = OverlayDrawing(states, opacity, bones, reprojected, residuals)
        self._changed()

    def _batch_bones(self, overlay: DetectionOverlay, finite, opacity) -> NDArray[np.bool_]:
        parent, child = np.array(HAND_BONES).T
        drawn = finite[:, parent] & finite[:, child]
        # Bones touching a detection left out of the 3D joint are drawn faint.
        left_out = np.isin(overlay.state, (DetectionState.REJECTED, DetectionState.FORCED_OUT))
        fade = np.where(left_out[:, parent] | left_out[:, child], 0.35, 0.85)
        bone_opacity = fade * np.minimum(opacity[:, parent], opacity[:, child])
        steps = np.round(bone_opacity * self.OPACITY_STEPS) / self.OPACITY_STEPS
        batches: dict[tuple[int, float], list[QLineF]] = {}
        xy = overlay.xy
        for hand, bone in zip(*np.nonzero(drawn), strict=True):
            (x1, y1), (x2, y2) = xy[hand, parent[bone]], xy[hand, child[bone]]
            key = (int(hand), float(steps[hand, bone]))
            batches.setdefault(key, []).append(QLineF(x1, y1, x2, y2))
        self._bone_batches = [(hand, step, lines) for (hand, step), lines in batches.items()]
        return drawn

    def _reprojection(self, overlay: DetectionOverlay, finite, residual_line_px: float):
        projected = overlay.reprojected
        if projected is None:
            self._reprojected_xy = np.zeros((0, 2))
            self._residual_lines = []
            empty = np.zeros((HANDS, JOINTS), bool)
            return empty, empty
        shown = np.isfinite(projected).all(axis=-1)
        errors = np.nan_to_num(overlay.errors_px(), nan=0.0)
        far = shown & finite & (errors > residual_line_px)
        self._reprojected_xy = projected[shown]
        self._residual_lines = [
            QLineF(*overlay.xy[hand, joint], *projected[hand, joint])
            for hand, joint in zip(*np.nonzero(far), strict=True)
        ]
        return shown, far

    def set_selection(self, xy: tuple[float, float] | None) -> None:
        self._selection_xy = xy
        self._changed()

    # -- painting ----------------------------------------------------------------------------

    def boundingRect(self) -> QRectF:
        return self._bounds

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem, widget=None) -> None:
        base_opacity = painter.opacity()
        if self.show_skeleton:
            for hand, step, lines in self._bone_batches:
                painter.setPen(self._bone_pens[hand])
                painter.setOpacity(base_opacity * step)
                painter.drawLines(lines)
        if self.show_reprojection and self._residual_lines:
            painter.setPen(self._residual_pen)
            painter.setOpacity(base_opacity * 0.85)
            painter.drawLines(self._residual_lines)
        # Sprites are copied in screen pixels, centred on each joint's screen position.
        to_screen = painter.worldTransform()
        painter.resetTransform()
        ratio = painter.device().devicePixelRatioF()
        sheet = _sprite_sheet(ratio)
        if self.show_reprojection and len(self._reprojected_xy):
            count = len(self._reprojected_xy)
            index, opacity = np.full(count, _REPROJECTED_SPRITE), np.full(count, 0.9)
            self._draw_sprites(painter, sheet, to_screen, self._reprojected_xy, index, opacity)
        if self.show_detections:
            self._draw_sprites(
                painter, sheet, to_screen, self._sprite_xy, self._sprite_index, self._sprite_opacity
            )
            if self._selection_xy is not None:
                xy = np.array([self._selection_xy])
                index, opacity = np.array([_SELECTION_SPRITE]), np.ones(1)
                self._draw_sprites(painter, sheet, to_screen, xy, index, opacity)
        painter.setOpacity(base_opacity)
        painter.setTransform(to_screen)

    @staticmethod
    def _draw_sprites(painter, sheet, to_screen, xy, index, opacity) -> None:
        if not len(xy):
            return
        x, y = xy[:, 0], xy[:, 1]
        screen_x = to_screen.m11() * x + to_screen.m21() * y + to_screen.dx() - SPRITE_PX / 2
        screen_y = to_screen.m12() * x + to_screen.m22() * y + to_screen.dy() - SPRITE_PX / 2
        side = round(SPRITE_PX * sheet.devicePixelRatio())
        # Whole pixels: a plain copy, where a fraction of a pixel would make Qt interpolate.
        lefts = np.round(screen_x).astype(int).tolist()
        tops = np.round(screen_y).astype(int).tolist()
        levels = _opacity_level(opacity).tolist()
        for left, top, sprite, level in zip(lefts, tops, index.tolist(), levels, strict=True):
            painter.drawImage(left, top, sheet, sprite * side, level * side, side, side)


# --------------------------------------------------------------------------------------------
# One camera


class CameraView(QGraphicsView):
    """One camera's video frame with its detections; zoom, pan, pick and override joints.

    Parameters
    ----------
    camera
        The camera's name (shown in the top-left corner, and the first argument of signals).
    image_size
        ``(width, height)`` pixels of the camera's images, used until an image arrives.
    parent
        The Qt parent.

    Signals
    -------
    detectionClicked(str camera, int hand, int joint)
        A click selected the joint (hand 0 = left, 1 = right; joint in MediaPipe order).
    overrideRequested(str camera, int hand, int joint, str verdict)
        The joint's context menu asked to force the detection ``'in'``, ``'out'``, or to
        ``'clear'`` the override.
    titleDoubleClicked(str camera)
        The camera's name label was double-clicked (the grid maximizes the view).
    imageClicked(str camera, float x, float y)
        While picking (:meth:`set_picking`), a click (not a drag) at image pixel ``(x, y)``.

    Notes
    -----
    Mouse: the wheel zooms around the cursor, a drag pans, a double-click fits the image again,
    a click on a joint selects it, a right click on a joint opens its override menu. Hovering a
    joint shows its score and reprojection error.
    """

    detectionClicked = Signal(str, int, int)
    overrideRequested = Signal(str, int, int, str)
    titleDoubleClicked = Signal(str)
    imageClicked = Signal(str, float, float)

    #: Zoom limits, relative to the scale that fits the image in the view.
    MIN_ZOOM, MAX_ZOOM = 0.5, 40.0

    def __init__(
        self,
        camera: str,
        image_size: tuple[int, int] | None = None,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self._camera = camera
        self._image_size = tuple(image_size) if image_size is not None else (640, 360)
        self._overlay: DetectionOverlay | None = None
        self._selected: tuple[int, int] | None = None
        self._frame_text = ""
        self._status_text = "no frame"
        self._problem = ""
        self._info_text = ""
        self._fitted = True
        self._pan_from: QPoint | None = None
        self._pan_moved = False
        self._residual_line_px = RESIDUAL_LINE_PX
        self._picking = False
        self._chips = _Chips()
        self._setup_view()
        self._build_scene()

    # -- set-up ------------------------------------------------------------------------------

    def _setup_view(self) -> None:
        self.setFrameShape(QFrame.Shape.NoFrame)
        self.setBackgroundBrush(QColor("#1c1c1f"))
        self.setRenderHints(
            QPainter.RenderHint.Antialiasing | QPainter.RenderHint.SmoothPixmapTransform
        )
        self.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.setVerticalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        # The frame changes every time anyway: repaint it whole, with no bookkeeping.
        self.setViewportUpdateMode(QGraphicsView.ViewportUpdateMode.FullViewportUpdate)
        self.setTransformationAnchor(QGraphicsView.ViewportAnchor.NoAnchor)
        self.setResizeAnchor(QGraphicsView.ViewportAnchor.NoAnchor)
        self.setMouseTracking(True)
        self.setMinimumSize(QSize(160, 90))

    def _build_scene(self) -> None:
        scene = QGraphicsScene(self)
        # Items move every frame: a spatial index would cost more than it saves.
        scene.setItemIndexMethod(QGraphicsScene.ItemIndexMethod.NoIndex)
        self.setScene(scene)
        # The items ask the view to repaint, not the scene: the scene would handle its dirty
        # items at once and flush the whole window for each view (in a window with an OpenGL
        # widget, as the main window's 3D view, each flush composites the window again), while
        # the viewports' updates make one repaint of the window for all the views together.
        self._image_item = _ImageItem(self._image_size, self._refresh)
        scene.addItem(self._image_item)
        self._keyboard_item = _KeyboardItem(self._refresh)
        self._keyboard_item.setZValue(0.5)
        scene.addItem(self._keyboard_item)
        self._overlay_item = _OverlayItem(self._refresh)
        self._overlay_item.setZValue(1.0)
        scene.addItem(self._overlay_item)
        self._update_scene_rect()

    def _update_scene_rect(self) -> None:
        # A scene much larger than the image lets the view pan and zoom out freely (the scroll
        # range is the scene's); the scroll bars stay hidden.
        image = self.image_rect()
        margin_x, margin_y = 2 * image.width(), 2 * image.height()
        scene_rect = image.adjusted(-margin_x, -margin_y, margin_x, margin_y)
        self.scene().setSceneRect(scene_rect)
        self._overlay_item.set_bounds(scene_rect)

    def _refresh(self) -> None:
        # The viewport's update is posted: the changes of one frame make one repaint.
        self.viewport().update()

    # -- facts -------------------------------------------------------------------------------

    @property
    def camera(self) -> str:
        return self._camera

    @property
    def image_size(self) -> tuple[int, int]:
        """``(width, height)`` of the camera's images, pixels."""
        return self._image_size

    def image_rect(self) -> QRectF:
        """The image's rectangle in scene (image pixel) coordinates."""
        width, height = self._image_size
        return QRectF(-0.5, -0.5, width, height)

    @property
    def image(self) -> QImage:
        """The image shown (a null image when there is none)."""
        return self._image_item.image

    @property
    def overlay(self) -> DetectionOverlay | None:
        return self._overlay

    @property
    def selected_joint(self) -> tuple[int, int] | None:
        """``(hand, joint)`` selected, or ``None``."""
        return self._selected

    @property
    def frame_text(self) -> str:
        """The frame label in the top-right corner."""
        return self._frame_text

    @property
    def status_text(self) -> str:
        """Why there is no image ('' when there is one)."""
        return "" if not self.image.isNull() else self._status_text

    @property
    def problem(self) -> str:
        """What went wrong with the camera's video ('' when nothing did)."""
        return self._problem

    def set_problem(self, message: str) -> None:
        """Report a problem with the camera's video: shown on hover, and instead of a frame."""
        self._problem = " ".join(str(message).split())
        self._refresh()

    @property
    def info_text(self) -> str:
        """The selected joint's score and reprojection error ('' without selection)."""
        return self._info_text

    @property
    def title_rect(self) -> QRectF:
        """Where the camera's name label is (viewport pixels)."""
        _, place = self._chips.place(
            self._camera,
            self._label_font(True),
            self._label_area(),
            Qt.AlignmentFlag.AlignLeft,
            self.devicePixelRatioF(),
        )
        return place

    @property
    def is_fitted(self) -> bool:
        """Whether the view shows the whole image, fitted (no zoom or pan since)."""
        return self._fitted

    def overlay_drawing(self) -> OverlayDrawing:
        """What the view draws of its overlay (markers, bones, reprojections)."""
        return self._overlay_item.drawing

    def detections_visible(self) -> bool:
        return self._overlay_item.show_detections

    def skeleton_visible(self) -> bool:
        return self._overlay_item.show_skeleton

    def reprojection_visible(self) -> bool:
        return self._overlay_item.show_reprojection

    # -- showing -----------------------------------------------------------------------------

    def set_image(self, image: QImage | None, status: str = "no frame") -> None:
        """Show ``image``; ``None`` shows an empty frame with ``status`` in the middle."""
        self._status_text = status
        if image is not None and not image.isNull():
            size = (image.width(), image.height())
            if size != self._image_size:
                self.set_image_size(size)
        self._image_item.set_image(image)
        self._refresh()

    def set_image_size(self, size: tuple[int, int]) -> None:
        """Change the size of the camera's images (refits a fitted view)."""
        self._image_size = (int(size[0]), int(size[1]))
        self._image_item.set_size(self._image_size)
        self._update_scene_rect()
        if self._fitted:
            self.reset_view()

    def set_frame_label(self, common_frame: int | None, video_frame: int | None = None) -> None:
        """Show the frame number in the top-right corner (and the video's own, when it differs)."""
        if common_frame is None:
            text = ""
        elif video_frame is None or video_frame == common_frame:
            text = f"frame {common_frame}"
        else:
            text = f"frame {common_frame} \u00b7 video {video_frame}"
        if text != self._frame_text:
            self._frame_text = text
            self._refresh()

    def set_overlay(self, overlay: DetectionOverlay | None) -> None:
        """Draw ``overlay`` (``None`` draws nothing); cheap enough to call on every frame."""
        self._overlay = overlay
        if overlay is None:
            self._overlay_item.clear()
        else:
            self._overlay_item.set_overlay(overlay, self._residual_line_px)
        self._update_selection()

    # -- layers ------------------------------------------------------------------------------

    def set_detections_visible(self, visible: bool) -> None:
        """Show or hide the joint markers (hidden joints cannot be picked)."""
        self._overlay_item.show_detections = bool(visible)
        self._refresh()

    def set_skeleton_visible(self, visible: bool) -> None:
        self._overlay_item.show_skeleton = bool(visible)
        self._refresh()

    def set_reprojection_visible(self, visible: bool) -> None:
        self._overlay_item.show_reprojection = bool(visible)
        self._refresh()

    def set_residual_line_px(self, pixels: float) -> None:
        """Draw a line from a detection to its reprojection beyond this error (image pixels)."""
        self._residual_line_px = float(pixels)
        if self._overlay is not None:
            self.set_overlay(self._overlay)

    def set_keyboard_outline(self, polylines: Sequence[np.ndarray]) -> None:
        """Draw the keyboard: ``(P, 2)`` pixel polylines (NaN breaks a line; empty: none)."""
        self._keyboard_item.set_polylines(polylines)

    @property
    def keyboard_outline(self) -> list[np.ndarray]:
        return list(self._keyboard_item.polylines)

    def set_keyboard_visible(self, visible: bool) -> None:
        self._keyboard_item.setVisible(bool(visible))
        self._refresh()

    def set_picking(self, picking: bool) -> None:
        """Clicks pick image points (:attr:`imageClicked`) instead of joints; a cross cursor."""
        self._picking = bool(picking)
        if picking:
            self.viewport().setCursor(Qt.CursorShape.CrossCursor)
        else:
            self.viewport().unsetCursor()

    def set_marks(self, marks: Sequence[tuple[float, float, str]]) -> None:
        """Small labelled crosses at image pixels (the corners picked so far)."""
        self._keyboard_item.set_marks(marks)

    @property
    def keyboard_visible(self) -> bool:
        return self._keyboard_item.isVisible()

    # -- selection ---------------------------------------------------------------------------

    def select_joint(self, hand: int, joint: int) -> None:
        """Highlight ``(hand, joint)`` (kept across frames until cleared)."""
        if not (0 <= hand < HANDS and 0 <= joint < JOINTS):
            raise IndexError(f"no joint ({hand}, {joint}): hands 0..1, joints 0..20")
        self._selected = (int(hand), int(joint))
        self._update_selection()

    def clear_selection(self) -> None:
        self._selected = None
        self._update_selection()

    def _update_selection(self) -> None:
        info, where = "", None
        if self._selected is not None:
            hand, joint = self._selected
            info = self.joint_description(hand, joint)
            overlay = self._overlay
            xy = None if overlay is None else overlay.xy[hand, joint]
            if xy is not None and np.isfinite(xy).all():
                where = (float(xy[0]), float(xy[1]))
        self._overlay_item.set_selection(where)
        if info != self._info_text:
            self._info_text = info
            self._refresh()

    def joint_description(self, hand: int, joint: int) -> str:
        """``'left index tip (8) · score 0.93 · reprojection 2.1 px · inlier'``."""
        parts = [joint_label(hand, joint)]
        overlay = self._overlay
        if overlay is None or not np.isfinite(overlay.xy[hand, joint]).all():
            return parts[0] + " \u00b7 not detected"
        parts.append(f"score {overlay.score[hand, joint]:.2f}")
        errors = overlay.errors_px()
        if errors is not None and np.isfinite(errors[hand, joint]):
            parts.append(f"reprojection {errors[hand, joint]:.1f} px")
        state = int(overlay.state[hand, joint])
        if state != DetectionState.NONE:
            parts.append(DetectionState(state).name.lower().replace("_", " "))
        return " \u00b7 ".join(parts)

    def joint_at(self, pos: QPoint | QPointF) -> tuple[int, int] | None:
        """The detected joint nearest to ``pos`` (viewport pixels) within the pick radius."""
        overlay = self._overlay
        if overlay is None or not self.detections_visible():
            return None
        t = self.viewportTransform()
        x, y = overlay.xy[..., 0], overlay.xy[..., 1]
        screen_x = t.m11() * x + t.m21() * y + t.dx()
        screen_y = t.m12() * x + t.m22() * y + t.dy()
        distance = np.hypot(screen_x - pos.x(), screen_y - pos.y())
        distance = np.where(np.isfinite(distance), distance, np.inf)
        hand, joint = np.unravel_index(int(np.argmin(distance)), distance.shape)
        if distance[hand, joint] > PICK_RADIUS_PX:
            return None
        return int(hand), int(joint)

    # -- override menu -----------------------------------------------------------------------

    def joint_menu(self, hand: int, joint: int) -> QMenu:
        """The context menu of a joint: 'Force in', 'Force out', 'Clear override'.

        Triggering an action emits :attr:`overrideRequested`; the menu is not shown here.
        """
        menu = QMenu(self)
        menu.addSection(f"{self._camera}: {joint_label(hand, joint)}")
        state = None if self._overlay is None else int(self._overlay.state[hand, joint])
        entries = (
            ("Force in", "in", state == DetectionState.FORCED_IN),
            ("Force out", "out", state == DetectionState.FORCED_OUT),
        )
        for text, verdict, current in entries:
            action = menu.addAction(text)
            action.setCheckable(True)
            action.setChecked(current)
            action.triggered.connect(
                lambda _checked=False, v=verdict: self._request_override(hand, joint, v)
            )
        clear = menu.addAction("Clear override")
        clear.setEnabled(state in (DetectionState.FORCED_IN, DetectionState.FORCED_OUT))
        clear.triggered.connect(lambda _checked=False: self._request_override(hand, joint, "clear"))
        return menu

    def _request_override(self, hand: int, joint: int, verdict: str) -> None:
        self.overrideRequested.emit(self._camera, hand, joint, verdict)

    def _view_menu(self) -> QMenu:
        menu = QMenu(self)
        menu.addAction("Fit view", self.reset_view)
        menu.addSeparator()
        layers = (
            ("Detections", self.detections_visible, self.set_detections_visible),
            ("Skeleton", self.skeleton_visible, self.set_skeleton_visible),
            ("Reprojection", self.reprojection_visible, self.set_reprojection_visible),
        )
        for text, visible, setter in layers:
            action = menu.addAction(text)
            action.setCheckable(True)
            action.setChecked(visible())
            action.toggled.connect(setter)
        return menu

    def contextMenuEvent(self, event: QContextMenuEvent) -> None:
        hit = self.joint_at(event.pos())
        if hit is not None:
            self.select_joint(*hit)
            menu = self.joint_menu(*hit)
        else:
            menu = self._view_menu()
        self._show_menu(menu, event.globalPos())
        menu.deleteLater()

    def _show_menu(self, menu: QMenu, global_pos: QPoint) -> None:
        menu.exec(global_pos)  # blocks until an action is chosen or the menu closed

    # -- zoom and pan ------------------------------------------------------------------------

    def reset_view(self) -> None:
        """Fit the whole image in the view, centred (undoes zoom and pan)."""
        self.resetTransform()
        self.fitInView(self.image_rect(), Qt.AspectRatioMode.KeepAspectRatio)
        self._fitted = True

    def _fit_scale(self) -> float:
        # The scale fitInView gives: it keeps a 2 px margin around the rectangle.
        viewport = self.viewport().rect().adjusted(2, 2, -2, -2)
        image = self.image_rect()
        return min(viewport.width() / image.width(), viewport.height() / image.height())

    def zoom_by(self, factor: float, anchor: QPoint | QPointF | None = None) -> None:
        """Zoom by ``factor`` keeping the scene point under ``anchor`` (viewport px) in place."""
        anchor = QPointF(self.viewport().rect().center()) if anchor is None else QPointF(anchor)
        fit = self._fit_scale()
        current = self.transform().m11()
        target = min(max(current * factor, fit * self.MIN_ZOOM), fit * self.MAX_ZOOM)
        if not math.isfinite(target) or math.isclose(target, current):
            return
        fixed = self.mapToScene(anchor.toPoint())
        self.scale(target / current, target / current)
        moved = self.mapFromScene(fixed) - anchor.toPoint()
        self._scroll_by(moved.x(), moved.y())
        self._fitted = False

    def pan_by(self, dx: float, dy: float) -> None:
        """Move the image by ``(dx, dy)`` viewport pixels."""
        self._scroll_by(-dx, -dy)
        self._fitted = False

    def _scroll_by(self, dx: float, dy: float) -> None:
        horizontal, vertical = self.horizontalScrollBar(), self.verticalScrollBar()
        horizontal.setValue(horizontal.value() + round(dx))
        vertical.setValue(vertical.value() + round(dy))

    def wheelEvent(self, event: QWheelEvent) -> None:
        steps = event.angleDelta().y() / 120.0
        if steps:
            self.zoom_by(1.25**steps, event.position())
        event.accept()

    def mousePressEvent(self, event: QMouseEvent) -> None:
        if event.button() != Qt.MouseButton.LeftButton:
            super().mousePressEvent(event)
            return
        hit = None if self._picking else self.joint_at(event.position())
        if hit is not None:
            self.select_joint(*hit)
            self.detectionClicked.emit(self._camera, *hit)
        else:
            self._pan_from = event.position().toPoint()
            self._pan_moved = False
            self.viewport().setCursor(Qt.CursorShape.ClosedHandCursor)
        event.accept()

    def mouseMoveEvent(self, event: QMouseEvent) -> None:
        if self._pan_from is not None:
            position = event.position().toPoint()
            delta = position - self._pan_from
            if delta.manhattanLength():
                self.pan_by(delta.x(), delta.y())
                self._pan_from = position
                self._pan_moved = True
        event.accept()

    def mouseReleaseEvent(self, event: QMouseEvent) -> None:
        if event.button() == Qt.MouseButton.LeftButton and self._pan_from is not None:
            if not self._pan_moved and self._picking:
                point = self.mapToScene(event.position().toPoint())
                self.imageClicked.emit(self._camera, float(point.x()), float(point.y()))
            elif not self._pan_moved:
                self.clear_selection()  # a click on nothing
            self._pan_from = None
            self.set_picking(self._picking)  # the picking cursor back, or none
        event.accept()

    def mouseDoubleClickEvent(self, event: QMouseEvent) -> None:
        if event.button() != Qt.MouseButton.LeftButton:
            return
        if self.title_rect.contains(event.position()):
            self.titleDoubleClicked.emit(self._camera)
        else:
            self.reset_view()
        event.accept()

    def viewportEvent(self, event: QEvent) -> bool:
        if event.type() == QEvent.Type.ToolTip:
            hit = self.joint_at(event.pos())
            text = self._problem if hit is None else self.joint_description(*hit)
            if text:
                QToolTip.showText(event.globalPos(), text, self)
            else:
                QToolTip.hideText()
            return True
        return super().viewportEvent(event)

    def resizeEvent(self, event: QResizeEvent) -> None:
        super().resizeEvent(event)
        if self._fitted:
            self.reset_view()

    def showEvent(self, event: QShowEvent) -> None:
        super().showEvent(event)
        if self._fitted:
            self.reset_view()

    # -- labels ------------------------------------------------------------------------------

    def _label_area(self) -> QRectF:
        return QRectF(self.viewport().rect()).adjusted(6, 6, -6, -6)

    def _label_font(self, bold: bool) -> QFont:
        font = QFont(self.font())
        font.setBold(bold)
        return font

    def drawForeground(self, painter: QPainter, rect: QRectF) -> None:
        painter.save()
        painter.resetTransform()  # viewport pixels from here on
        area, chips, ratio = self._label_area(), self._chips, self.devicePixelRatioF()
        bold, font = self._label_font(True), self._label_font(False)
        labels = [(self._camera, bold, Qt.AlignmentFlag.AlignLeft)]
        if self._frame_text:
            labels.append((self._frame_text, font, Qt.AlignmentFlag.AlignRight))
        if self._info_text:
            labels.append((self._info_text, font, Qt.AlignmentFlag.AlignBottom))
        for text, label_font, where in labels:
            image, place = chips.place(text, label_font, area, where, ratio)
            painter.drawImage(place.topLeft(), image)
        if self.image.isNull() and self._status_text:
            centre = Qt.AlignmentFlag.AlignCenter
            image, place = chips.place(self._status_text, font, area, centre, ratio)
            painter.drawImage(place.topLeft(), image)
            if self._problem:  # one line under the status
                below = area.adjusted(0, 2 * place.height() + 8, 0, 0)
                image, place = chips.place(self._problem, font, below, centre, ratio, PROBLEM_TEXT)
                painter.drawImage(place.topLeft(), image)
        painter.restore()


class _Chips:
    """Text labels on dark rounded backgrounds, each rendered once and then only copied.

    Laying out and drawing text costs more than drawing the whole frame, and the labels change
    at most once per frame while the view may repaint more often.
    """

    PADDING = 7.0
    KEEP = 8  # labels kept (the frame label changes every frame)

    def __init__(self) -> None:
        self._images: OrderedDict[tuple, QImage] = OrderedDict()

    def place(
        self,
        text: str,
        font: QFont,
        area: QRectF,
        where: Qt.AlignmentFlag,
        ratio: float,
        color: QColor = LABEL_TEXT,
    ) -> tuple[QImage, QRectF]:
        """The label of ``text`` and where it goes in ``area``.

        ``where`` is ``AlignLeft`` (top left), ``AlignRight`` (top right), ``AlignBottom``
        (bottom left) or ``AlignCenter``.
        """
        key = (text, font.toString(), round(area.width()), ratio, color.rgba())
        image = self._images.get(key)
        if image is None:
            image = self._render(text, font, area.width(), ratio, color)
            self._images[key] = image
            while len(self._images) > self.KEEP:
                self._images.popitem(last=False)
        else:
            self._images.move_to_end(key)
        width, height = image.width() / ratio, image.height() / ratio
        left, top = area.left(), area.top()
        if where == Qt.AlignmentFlag.AlignRight:
            left = area.right() - width
        elif where == Qt.AlignmentFlag.AlignBottom:
            top = area.bottom() - height
        elif where == Qt.AlignmentFlag.AlignCenter:
            left, top = area.center().x() - width / 2, area.center().y() - height / 2
        return image, QRectF(left, top, width, height)

    def _render(
        self, text: str, font: QFont, max_width: float, ratio: float, color: QColor
    ) -> QImage:
        metrics = QFontMetricsF(font)
        padding = self.PADDING
        width = max(min(metrics.horizontalAdvance(text) + 2 * padding + 1, max_width), 1.0)
        height = metrics.height() + 6
        image = QImage(
            math.ceil(width * ratio),
            math.ceil(height * ratio),
            QImage.Format.Format_ARGB32_Premultiplied,
        )
        image.setDevicePixelRatio(ratio)
        image.fill(Qt.GlobalColor.transparent)
        painter = QPainter(image)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        painter.setPen(Qt.PenStyle.NoPen)
        painter.setBrush(QColor(0, 0, 0, 160))
        painter.drawRoundedRect(QRectF(0, 0, width, height), 4, 4)
        painter.setFont(font)
        painter.setPen(color)
        elided = metrics.elidedText(text, Qt.TextElideMode.ElideMiddle, width - 2 * padding + 1)
        text_rect = QRectF(padding, 0, width - 2 * padding + 1, height)
        painter.drawText(text_rect, Qt.AlignmentFlag.AlignVCenter, elided)
        painter.end()
        return image


# --------------------------------------------------------------------------------------------
# All cameras


def grid_cells(count: int) -> list[tuple[int, int, int]]:
    """Where ``count`` views go: ``(row, column, column_span)`` in a grid of half columns.

    Views are laid out in rows of ``ceil(sqrt(count))``; each takes two half columns, so that a
    shorter last row is centred (five views: three above, two centred below).
    """
    if count <= 0:
        return []
    columns = math.ceil(math.sqrt(count))
    cells = []
    for index in range(count):
        row, column = divmod(index, columns)
        in_row = min(columns, count - row * columns)
        offset = columns - in_row  # half columns on each side of a short row
        cells.append((row, offset + 2 * column, 2))
    return cells


@dataclass
class _Wanted:
    """What a view was last asked to show, and its image once it has come."""

    common_frame: int
    video_frame: int
    overlay: DetectionOverlay | None
    arrived: bool = False  # the image (or the news that there is none) has come
    image: QImage | None = None
    status: str = ""
    shown: bool = False


class CameraGrid(QWidget):
    """The views of several cameras in a grid, fed by a :class:`FrameSource`.

    Parameters
    ----------
    cameras
        Camera names, in the order the views are laid out (row by row).
    image_sizes
        ``{camera: (width, height)}`` of each camera's images (e.g. from the calibration);
        used until images arrive.
    parent
        The Qt parent.

    Signals
    -------
    detectionClicked(str camera, int hand, int joint)
        Re-emitted from the views.
    imageClicked(str camera, float x, float y)
        A click in a view while picking (:meth:`set_picking`).
    overrideRequested(str camera, int hand, int joint, str verdict)
        Re-emitted from the views; ``verdict`` is 'in', 'out' or 'clear'.
    frameShown(int common_frame)
        Every view shows the frame of the latest :meth:`show_frame` (image or "no frame").
    focusChanged(str camera)
        A view was maximized (its camera), or the grid restored ('').
    """

    detectionClicked = Signal(str, int, int)
    imageClicked = Signal(str, float, float)
    overrideRequested = Signal(str, int, int, str)
    frameShown = Signal(int)
    focusChanged = Signal(str)

    #: A view whose new frame has come waits at most this long for the other views' (ms).
    SYNC_WAIT_MS = 100

    def __init__(
        self,
        cameras: Sequence[str],
        image_sizes: Mapping[str, tuple[int, int]] | None = None,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        sizes = image_sizes or {}
        self._views = {camera: CameraView(camera, sizes.get(camera), self) for camera in cameras}
        self._source: FrameSource | None = None
        self._wanted: dict[str, _Wanted] = {}
        self._latest_common: int | None = None
        self._focused: str | None = None
        self._sync_timer = QTimer(self)
        self._sync_timer.setSingleShot(True)
        self._sync_timer.timeout.connect(self._show_arrived)
        self.setAutoFillBackground(True)
        palette = self.palette()
        palette.setColor(self.backgroundRole(), QColor("#111113"))
        self.setPalette(palette)
        self._layout = QGridLayout(self)
        self._layout.setContentsMargins(2, 2, 2, 2)
        self._layout.setSpacing(3)
        for view in self._views.values():
            view.detectionClicked.connect(self.detectionClicked)
            view.imageClicked.connect(self.imageClicked)
            view.overrideRequested.connect(self.overrideRequested)
            view.titleDoubleClicked.connect(self.toggle_focus)
        escape = QShortcut(QKeySequence(Qt.Key.Key_Escape), self)
        escape.setContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
        escape.activated.connect(self.restore_grid)
        self._arrange(list(self._views))

    # -- views -------------------------------------------------------------------------------

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self._views)

    def view(self, camera: str) -> CameraView:
        return self._views[camera]

    @property
    def views(self) -> dict[str, CameraView]:
        """``{camera: view}`` (a copy)."""
        return dict(self._views)

    def _arrange(self, cameras: list[str]) -> None:
        while self._layout.count():
            self._layout.takeAt(0)
        for column in range(self._layout.columnCount()):
            self._layout.setColumnStretch(column, 0)
        for row in range(self._layout.rowCount()):
            self._layout.setRowStretch(row, 0)
        for camera, view in self._views.items():
            view.setVisible(camera in cameras)
        for camera, (row, column, span) in zip(cameras, grid_cells(len(cameras)), strict=True):
            self._layout.addWidget(self._views[camera], row, column, 1, span)
            self._layout.setRowStretch(row, 1)
            for half in range(column, column + span):
                self._layout.setColumnStretch(half, 1)

    @property
    def focused_camera(self) -> str | None:
        """The camera whose view is maximized, or ``None`` when the grid shows them all."""
        return self._focused

    def focus_camera(self, camera: str) -> None:
        """Maximize the view of ``camera`` (the others are hidden until :meth:`restore_grid`)."""
        if camera not in self._views:
            raise KeyError(f"unknown camera {camera!r}")
        if self._focused == camera:
            return
        self._focused = camera
        self._arrange([camera])
        self.focusChanged.emit(camera)

    def restore_grid(self) -> None:
        """Show every view again."""
        if self._focused is None:
            return
        self._focused = None
        self._arrange(list(self._views))
        self.focusChanged.emit("")

    def toggle_focus(self, camera: str) -> None:
        """Maximize ``camera``'s view, or restore the grid if it is the one maximized."""
        if self._focused == camera:
            self.restore_grid()
        else:
            self.focus_camera(camera)

    # -- layers (every view) -----------------------------------------------------------------

    def set_detections_visible(self, visible: bool) -> None:
        for view in self._views.values():
            view.set_detections_visible(visible)

    def set_skeleton_visible(self, visible: bool) -> None:
        for view in self._views.values():
            view.set_skeleton_visible(visible)

    def set_reprojection_visible(self, visible: bool) -> None:
        for view in self._views.values():
            view.set_reprojection_visible(visible)

    def set_keyboard_visible(self, visible: bool) -> None:
        for view in self._views.values():
            view.set_keyboard_visible(visible)

    def set_picking(self, picking: bool) -> None:
        """Clicks in every view pick image points (:attr:`imageClicked`), not joints."""
        for view in self._views.values():
            view.set_picking(picking)

    def set_marks(self, marks: Mapping[str, Sequence[tuple[float, float, str]]]) -> None:
        """``{camera: [(x, y, label)]}`` picked points to draw; a camera not named draws none."""
        for camera, view in self._views.items():
            view.set_marks(marks.get(camera, []))

    def set_keyboard_outlines(self, outlines: Mapping[str, Sequence[np.ndarray]]) -> None:
        """``{camera: polylines}`` (see :meth:`CameraView.set_keyboard_outline`); a camera not
        named draws none."""
        for camera, view in self._views.items():
            view.set_keyboard_outline(outlines.get(camera, []))

    # -- frames ------------------------------------------------------------------------------

    def set_frame_source(self, source: FrameSource | None) -> None:
        """Take frames from ``source`` (``None``: overlays only, over empty frames)."""
        if self._source is not None:
            self._source.frameReady.disconnect(self._on_frame_ready)
            self._source.frameMissing.disconnect(self._on_frame_missing)
            self._source.failed.disconnect(self._on_failed)
        self._source = source
        # Frames asked of the previous source will not come: the views keep what they show.
        self._wanted.clear()
        self._latest_common = None
        self._sync_timer.stop()
        if source is not None:
            source.frameReady.connect(self._on_frame_ready)
            source.frameMissing.connect(self._on_frame_missing)
            source.failed.connect(self._on_failed)

    @property
    def frame_source(self) -> FrameSource | None:
        return self._source

    def show_frame(
        self,
        common_frame: int,
        video_frames: Mapping[str, int],
        overlays: Mapping[str, DetectionOverlay | None] | None = None,
        *,
        prefetch: int = 0,
    ) -> None:
        """Show common frame ``common_frame``: each camera's video frame with its overlay.

        Parameters
        ----------
        common_frame
            The frame of the common timeline (shown in each view's label).
        video_frames
            ``{camera: frame of its video}``; cameras left out keep what they show.
        overlays
            ``{camera: overlay}``; a camera left out (or ``None``) is shown without one.
        prefetch
            Also decode this many following frames of each video while its worker is idle
            (for playback).

        Notes
        -----
        The views change together: each keeps its current image and overlay until every
        camera's new frame has come (or :attr:`SYNC_WAIT_MS` passed since the first came), so
        all views show the same instant, and painting them once costs less than one by one.
        A newer call shows what has come for the older one at once (feedback while dragging)
        and ignores what comes for it later. :attr:`frameShown` follows once every view shows
        its frame (synchronously when every frame is cached).
        """
        overlays = overlays or {}
        self._show_arrived()
        self._latest_common = int(common_frame)
        asked = [camera for camera in video_frames if camera in self._views]
        for camera in asked:
            frame = int(video_frames[camera])
            self._wanted[camera] = _Wanted(int(common_frame), frame, overlays.get(camera))
        for camera in asked:
            wanted = self._wanted[camera]
            source = self._source
            if source is None or camera not in source.cameras or not source.has_video(camera):
                failed = source is not None and source.video_failed(camera)
                self._arrive(camera, None, "video unreadable" if failed else "no video")
                continue
            source.request(camera, wanted.video_frame)  # may answer at once (cache)
            if prefetch > 0:
                start = wanted.video_frame + 1
                source.prefetch(camera, range(start, start + prefetch))
        self._show_if_complete()

    def shown_video_frame(self, camera: str) -> int | None:
        """The video frame whose image ``camera``'s view shows, ``None`` while waiting or empty."""
        wanted = self._wanted.get(camera)
        view = self._views[camera]
        if wanted is None or not wanted.shown or view.image.isNull():
            return None
        return wanted.video_frame

    def is_frame_shown(self) -> bool:
        """Whether every view shows the frame of the latest :meth:`show_frame`."""
        return all(wanted.shown for wanted in self._wanted.values())

    def _arrive(self, camera: str, image: QImage | None, status: str = "") -> None:
        wanted = self._wanted[camera]
        wanted.arrived, wanted.image, wanted.status = True, image, status

    def _show_if_complete(self) -> None:
        if all(wanted.arrived for wanted in self._wanted.values()):
            self._sync_timer.stop()
            self._show_arrived()
        elif not self._sync_timer.isActive():
            self._sync_timer.start(self.SYNC_WAIT_MS)

    def _show_arrived(self) -> None:
        """Show every image that has come and is not shown yet."""
        for camera, wanted in self._wanted.items():
            if wanted.arrived and not wanted.shown:
                view = self._views[camera]
                view.set_image(wanted.image, wanted.status)
                view.set_overlay(wanted.overlay)
                view.set_frame_label(wanted.common_frame, wanted.video_frame)
                wanted.shown, wanted.image = True, None
        if self._latest_common is not None and self.is_frame_shown():
            common, self._latest_common = self._latest_common, None
            self.frameShown.emit(common)

    def _waiting_for(self, camera: str, video_frame: int) -> bool:
        wanted = self._wanted.get(camera)
        return wanted is not None and not wanted.arrived and wanted.video_frame == video_frame

    def _on_frame_ready(self, camera: str, video_frame: int, image: QImage) -> None:
        if self._waiting_for(camera, video_frame):
            self._arrive(camera, image)
            self._show_if_complete()

    def _on_frame_missing(self, camera: str, video_frame: int) -> None:
        if self._waiting_for(camera, video_frame):
            readable = self._source is not None and self._source.has_video(camera)
            status = f"no frame {video_frame} in the video" if readable else "video unreadable"
            self._arrive(camera, None, status)
            self._show_if_complete()

    def _on_failed(self, camera: str, message: str) -> None:
        if camera in self._views:
            self._views[camera].set_problem(message)
