"""The built-in hand detector: MediaPipe Hands' two models, run by onnxruntime.

The models are those of the ``mediapipe`` 0.10.21 wheel (``palm_detection_full`` and
``hand_landmark_full``, Apache-2.0), converted to ONNX once by
``scripts/convert_mediapipe_hands.py`` and shipped in ``resources/mediapipe_hands/``; nothing is
downloaded. This module is MediaPipe's ``HandLandmarkTrackingCpu`` graph (the classic
``solutions.hands`` tracker) written out in numpy and OpenCV, step for step, so that it gives
what MediaPipe's own runtime gives (docs/detection.md, "The built-in detector"):

1. **Palm detection** on the whole frame, letterboxed into 192 x 192 (black border): 2016 SSD
   anchors, scores through a sigmoid, kept above ``min_detection_confidence``, weighted
   non-maximum suppression (IoU 0.3), at most two palms.
2. **The hand's region** from a palm: rotated so that the wrist -> middle-finger-MCP keypoints
   point up, shifted by half its height towards the fingers, squared on its long side and scaled
   by 2.6.
3. **Landmarks** in that rotated square, sampled into 224 x 224 (edge pixels repeated): 21
   landmarks, a hand-presence score and a handedness score.
4. **Tracking**: the next frame's region comes from this frame's landmarks (12 of them: the
   wrist, the thumb's CMC, MCP and IP, each finger's MCP and PIP), aligned with wrist -> MCPs,
   squared and scaled by 2.0, shifted by 0.1 of its height. Palm detection runs only while
   fewer than two hands are tracked (a hand whose presence falls below
   ``min_tracking_confidence`` is lost, and looked for again); palm regions that overlap a
   tracked region (IoU > 0.5) give way to it.

MediaPipe works in normalized image coordinates (``x * W`` is OpenCV's pixel coordinate, as its
crops are made with ``cv2.warpPerspective``). The output follows the contract and the project's
MediaPipe import (``keypoint_import``): pixel ``x = u * W - 0.5``, hand 0 the subject's left.
MediaPipe labels handedness as if the image were mirrored, so its "Left" is hand 1 here.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from pipeline.core.errors import InputError
from pipeline.core.progress import Progress, no_progress
from pipeline.core.skeleton import HANDS, JOINTS
from pipeline.data.video import VideoReader
from pipeline.reconstruction.detect import (
    SAME_HAND_FRACTION,
    KeypointModel,
    load_keypoint_model,
    open_session,
)

RESOURCES = Path(__file__).resolve().parents[2] / "resources" / "mediapipe_hands"
PALM_MODEL = RESOURCES / "palm_detection_full.onnx"
LANDMARK_MODEL = RESOURCES / "hand_landmark_full.onnx"

# -- palm_detection_cpu.pbtxt --------------------------------------------------------------
PALM_INPUT_PX = 192
PALM_ANCHOR_STRIDES = (8, 16, 16, 16)
#: Anchors per grid cell and layer: one aspect ratio plus the interpolated scale.
PALM_ANCHORS_PER_LAYER = 2
PALM_KEYPOINTS = 7
PALM_SCORE_CLIP = 100.0
PALM_NMS_IOU = 0.3
#: Palm tiles (not MediaPipe's, see MediaPipeHands): neighbours overlap by this share of a side.
PALM_TILE_OVERLAP = 0.25
# -- palm_detection_detection_to_roi.pbtxt -------------------------------------------------
PALM_WRIST, PALM_MIDDLE_MCP = 0, 2
PALM_ROI_SCALE = 2.6
PALM_ROI_SHIFT_Y = -0.5
# -- hand_landmark_cpu.pbtxt and hand_landmark_landmarks_to_roi.pbtxt ------------------------
LANDMARK_INPUT_PX = 224
LANDMARK_ROI_SCALE = 2.0
LANDMARK_ROI_SHIFT_Y = -0.1
#: The landmarks that shape the next frame's region (HandLandmarksToRectCalculator).
ROI_LANDMARKS = (0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18)
ROI_WRIST, ROI_INDEX_MCP, ROI_MIDDLE_MCP, ROI_RING_MCP = 0, 4, 6, 8  # within ROI_LANDMARKS
# -- hand_landmark_tracking_cpu.pbtxt and solutions/hands.py ---------------------------------
MAX_HANDS = 2
TRACK_ASSOCIATION_IOU = 0.5
DEFAULT_MIN_DETECTION_CONFIDENCE = 0.5
DEFAULT_MIN_TRACKING_CONFIDENCE = 0.5
#: handedness.txt: the model's handedness output is the score of the first label.
HANDEDNESS_LABELS = ("Left", "Right")
#: MediaPipe's label -> the contract's hand index (its labels are those of a mirrored image).
HAND_OF_LABEL = {"Left": 1, "Right": 0}
FLT_MIN = float(np.finfo(np.float32).tiny)
#: Frames between progress reports of :func:`detect_video_mediapipe`.
PROGRESS_EVERY = 16
# -- OpenCV's fixed-point bilinear sampling (see warp_crop): positions in 1/32 pixel ----------
WARP_BITS = 5
WARP_TAB = 1 << WARP_BITS


# --------------------------------------------------------------------------------------------
# Geometry: regions are (x_center, y_center, width, height, rotation) normalized to the image


def normalize_radians(angle: float) -> float:
    """``angle`` in [-pi, pi), as MediaPipe's ``NormalizeRadians``."""
    return angle - 2 * math.pi * math.floor((angle + math.pi) / (2 * math.pi))


def rotation_up(start: np.ndarray, end: np.ndarray, image_size: tuple[int, int]) -> float:
    """The rotation (radians) that turns the ``start -> end`` vector (normalized xy) to point up."""
    width, height = image_size
    dx = (end[0] - start[0]) * width
    dy = (end[1] - start[1]) * height
    return normalize_radians(math.pi / 2 - math.atan2(-dy, dx))


def transform_rect(
    rect: np.ndarray, image_size: tuple[int, int], scale: float, shift_y: float
) -> np.ndarray:
    """RectTransformationCalculator: shift along the rect's own y, square on the long side, scale.

    ``rect`` and the result are ``(5,)`` normalized ``(xc, yc, w, h, rotation)``.
    """
    xc, yc, w, h, rotation = (float(v) for v in rect)
    width, height = image_size
    rotation = normalize_radians(rotation)
    if rotation == 0.0:
        yc += h * shift_y
    else:
        xc += -height * h * shift_y * math.sin(rotation) / width
        yc += height * h * shift_y * math.cos(rotation) / height
    long_side = max(w * width, h * height)
    return np.array([xc, yc, long_side / width * scale, long_side / height * scale, rotation])


def palm_rect(keypoints: np.ndarray, box: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """The hand's region from a palm's ``keypoints`` (7, 2) and ``box`` (xmin, ymin, w, h).

    All normalized to the frame; returns ``(5,)`` ``(xc, yc, w, h, rotation)``.

    DetectionsToRectsCalculator (rotation wrist -> middle MCP up), then the 2.6 transformation.
    """
    xmin, ymin, w, h = box
    rotation = rotation_up(keypoints[PALM_WRIST], keypoints[PALM_MIDDLE_MCP], image_size)
    rect = np.array([xmin + w / 2, ymin + h / 2, w, h, rotation])
    return transform_rect(rect, image_size, PALM_ROI_SCALE, PALM_ROI_SHIFT_Y)


def landmarks_rect(landmarks: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """The next frame's region from ``landmarks`` (21, 2) normalized: ``(5,)`` normalized.

    HandLandmarksToRectCalculator (a box aligned with wrist -> MCPs, around 12 landmarks), then
    the 2.0 transformation.
    """
    width, height = image_size
    points = np.asarray(landmarks, np.float64)[list(ROI_LANDMARKS), :2]
    mcp = (points[ROI_INDEX_MCP] + points[ROI_RING_MCP]) / 2
    mcp = (mcp + points[ROI_MIDDLE_MCP]) / 2
    rotation = rotation_up(points[ROI_WRIST], mcp, image_size)
    # MediaPipe starts its running maxima at FLT_MIN (the smallest positive float), not -FLT_MAX
    centre = (np.maximum(points.max(axis=0), FLT_MIN) + points.min(axis=0)) / 2
    pixels = (points - centre) * [width, height]
    cos, sin = math.cos(-rotation), math.sin(-rotation)
    projected = pixels @ np.array([[cos, sin], [-sin, cos]])
    low, high = projected.min(axis=0), np.maximum(projected.max(axis=0), FLT_MIN)
    mid = (low + high) / 2
    cos, sin = math.cos(rotation), math.sin(rotation)
    xc = (mid[0] * cos - mid[1] * sin) / width + centre[0]
    yc = (mid[0] * sin + mid[1] * cos) / height + centre[1]
    size = (high - low) / [width, height]
    rect = np.array([xc, yc, size[0], size[1], rotation])
    return transform_rect(rect, image_size, LANDMARK_ROI_SCALE, LANDMARK_ROI_SHIFT_Y)


def rect_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two regions' axis-aligned boxes (rotation ignored, as MediaPipe's association)."""
    ax0, ay0, ax1, ay1 = a[0] - a[2] / 2, a[1] - a[3] / 2, a[0] + a[2] / 2, a[1] + a[3] / 2
    bx0, by0, bx1, by1 = b[0] - b[2] / 2, b[1] - b[3] / 2, b[0] + b[2] / 2, b[1] + b[3] / 2
    iw = max(0.0, min(ax1, bx1) - max(ax0, bx0))
    ih = max(0.0, min(ay1, by1) - max(ay0, by0))
    inter = iw * ih
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def associate(palm_rects: Sequence[np.ndarray], tracked: Sequence[np.ndarray]) -> list[np.ndarray]:
    """AssociationNormRectCalculator: the palms' regions, then the tracked ones, which win.

    Each region added removes those already listed that overlap it by IoU > 0.5.
    """
    result: list[np.ndarray] = []
    for rect in [*palm_rects, *tracked]:
        result = [r for r in result if rect_iou(rect, r) <= TRACK_ASSOCIATION_IOU]
        result.append(rect)
    return result


def rect_crop_matrix(
    rect: np.ndarray, image_size: tuple[int, int], size: int
) -> tuple[np.ndarray, np.ndarray]:
    """The 3 x 3 map from frame pixels to a ``size`` x ``size`` crop of ``rect``, and the padding.

    As ImageToTensorCalculator with ``keep_aspect_ratio``: the region is padded to the square
    input, its corners (``cv2.boxPoints``) go to the input's corners ``0`` and ``size``. The
    padding ``(left, top, right, bottom)`` is the share of the input outside the region.
    """
    width, height = image_size
    xc, yc, w, h, rotation = rect
    roi_w, roi_h = w * width, h * height
    padding = np.zeros(4)
    if roi_h / roi_w < 1.0:
        padding[[1, 3]] = (1.0 - roi_h / roi_w) / 2
        roi_h = roi_w
    else:
        padding[[0, 2]] = (1.0 - roi_w / roi_h) / 2
        roi_w = roi_h
    box = ((xc * width, yc * height), (roi_w, roi_h), math.degrees(rotation))
    corners = cv2.boxPoints(box).astype(np.float32)
    target = np.array([[0, size], [0, 0], [size, 0], [size, size]], np.float32)
    return cv2.getPerspectiveTransform(corners, target), padding


def warp_crop(frame: np.ndarray, matrix: np.ndarray, size: int, replicate: bool) -> np.ndarray:
    """``(size, size, 3)`` uint8: ``frame`` (H, W, 3) sampled bilinearly through ``matrix``.

    This is ``cv2.warpPerspective(..., INTER_LINEAR)`` as OpenCV's classic fixed-point code
    computes it, the code MediaPipe 0.10.21 runs: each source position rounded to 1/32 pixel,
    integer weights summing to 2**15, the sum rounded. The OpenCV of this project (5.1) warps
    at the exact position instead; the palm detector is sensitive enough that the one-level
    differences this makes (at about a tenth of a 192 px input's pixels) moved its keypoints by
    half a frame pixel and the landmarks by up to 1.1 px. So the positions are rounded here and
    handed to ``cv2.remap`` as fixed-point maps, which it samples with those integer weights.
    Outside the frame: black, or (``replicate``) the edge pixels.
    """
    inverse = np.linalg.inv(matrix)
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float64)
    w = inverse[2, 0] * xs + inverse[2, 1] * ys + inverse[2, 2]
    w = np.where(w != 0, WARP_TAB / np.where(w != 0, w, 1.0), 0.0)
    # cvRound: to nearest, ties to even, as np.rint
    fx = np.rint((inverse[0, 0] * xs + inverse[0, 1] * ys + inverse[0, 2]) * w).astype(np.int32)
    fy = np.rint((inverse[1, 0] * xs + inverse[1, 1] * ys + inverse[1, 2]) * w).astype(np.int32)
    whole = np.stack([fx >> WARP_BITS, fy >> WARP_BITS], axis=-1).astype(np.int16)
    fraction = ((fy & (WARP_TAB - 1)) * WARP_TAB + (fx & (WARP_TAB - 1))).astype(np.uint16)
    border = cv2.BORDER_REPLICATE if replicate else cv2.BORDER_CONSTANT
    return cv2.remap(frame, whole, fraction, cv2.INTER_LINEAR, borderMode=border, borderValue=0)


def to_tensor(crops: np.ndarray) -> np.ndarray:
    """``(N, S, S, 3)`` uint8 RGB -> ``(N, 3, S, S)`` float32 in [0, 1]."""
    return np.ascontiguousarray(crops.transpose(0, 3, 1, 2), dtype=np.float32) / np.float32(255)


# --------------------------------------------------------------------------------------------
# Palm detection


def ssd_anchors() -> np.ndarray:
    """``(2016, 2)`` anchor centres (x, y) normalized to the 192 px input (SsdAnchorsCalculator).

    Layers of the same stride share one grid; every cell holds two anchors per layer. Anchor
    sizes are fixed at 1, so only the centres matter.
    """
    centres = []
    layer = 0
    while layer < len(PALM_ANCHOR_STRIDES):
        stride = PALM_ANCHOR_STRIDES[layer]
        same = sum(1 for s in PALM_ANCHOR_STRIDES[layer:] if s == stride)
        cells = math.ceil(PALM_INPUT_PX / stride)
        per_cell = same * PALM_ANCHORS_PER_LAYER
        y, x = np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij")
        grid = np.stack([(x + 0.5) / cells, (y + 0.5) / cells], axis=-1).reshape(-1, 1, 2)
        centres.append(np.repeat(grid, per_cell, axis=1).reshape(-1, 2))
        layer += same
    return np.concatenate(centres)


_ANCHORS = ssd_anchors()


@dataclass(frozen=True)
class Palms:
    """Palm detections in one frame, best first.

    Attributes
    ----------
    boxes
        ``(K, 4)`` ``(xmin, ymin, width, height)`` normalized to the frame.
    keypoints
        ``(K, 7, 2)`` palm keypoints (wrist first, middle-finger MCP third), normalized.
    scores
        ``(K,)`` in (0, 1].
    """

    boxes: np.ndarray
    keypoints: np.ndarray
    scores: np.ndarray


def decode_palms(regressors: np.ndarray, logits: np.ndarray, min_score: float) -> Palms:
    """TensorsToDetectionsCalculator: raw outputs ``(2016, 18)``, ``(2016, 1)`` -> palms.

    Coordinates stay normalized to the 192 px (letterboxed) input.
    """
    clipped = np.clip(logits[:, 0].astype(np.float64), -PALM_SCORE_CLIP, PALM_SCORE_CLIP)
    scores = 1.0 / (1.0 + np.exp(-clipped))
    keep = np.nonzero(scores >= min_score)[0]
    raw = regressors[keep].astype(np.float64) / PALM_INPUT_PX
    anchors = _ANCHORS[keep]
    centre = raw[:, :2] + anchors
    size = raw[:, 2:4]
    boxes = np.concatenate([centre - size / 2, size], axis=1)
    keypoints = raw[:, 4:].reshape(-1, PALM_KEYPOINTS, 2) + anchors[:, None, :]
    return Palms(boxes, keypoints, scores[keep].astype(np.float64))


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of ``box`` (4,) with each of ``boxes`` (K, 4), all ``(xmin, ymin, w, h)``."""
    x0 = np.maximum(box[0], boxes[:, 0])
    y0 = np.maximum(box[1], boxes[:, 1])
    x1 = np.minimum(box[0] + box[2], boxes[:, 0] + boxes[:, 2])
    y1 = np.minimum(box[1] + box[3], boxes[:, 1] + boxes[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    union = box[2] * box[3] + boxes[:, 2] * boxes[:, 3] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def weighted_nms(palms: Palms, iou: float = PALM_NMS_IOU) -> Palms:
    """NonMaxSuppressionCalculator's WEIGHTED algorithm.

    The best remaining palm and all that overlap it by more than ``iou`` become one palm: their
    box corners and keypoints averaged, weighted by score; the best one's score is kept.
    """
    order = np.argsort(-palms.scores, kind="stable")
    boxes, keypoints, scores = [], [], []
    while len(order):
        top = order[0]
        overlap = box_iou(palms.boxes[top], palms.boxes[order]) > iou
        cluster, order = order[overlap], order[~overlap]
        weights = palms.scores[cluster]
        corners = np.concatenate(
            [palms.boxes[cluster, :2], palms.boxes[cluster, :2] + palms.boxes[cluster, 2:]], 1
        )
        mean = weights @ corners / weights.sum()
        boxes.append(np.concatenate([mean[:2], mean[2:] - mean[:2]]))
        keypoints.append(np.einsum("k,kij->ij", weights, palms.keypoints[cluster]) / weights.sum())
        scores.append(palms.scores[top])
    if not scores:
        return Palms(np.zeros((0, 4)), np.zeros((0, PALM_KEYPOINTS, 2)), np.zeros(0))
    return Palms(np.array(boxes), np.array(keypoints), np.array(scores))


def palm_tiles(image_size: tuple[int, int], side_px: int) -> np.ndarray:
    """``(T, 5)`` square regions of ``side_px`` (at most the frame's shorter side) covering it.

    Neighbours overlap by at least :data:`PALM_TILE_OVERLAP` of their side, so that a hand up
    to that size lies whole in one of them. Regions are normalized ``(xc, yc, w, h, 0)``.
    """
    width, height = image_size
    side = float(min(side_px, width, height))

    def starts(length: int) -> np.ndarray:
        if length <= side:
            return np.zeros(1)
        count = math.ceil((length - side) / (side * (1.0 - PALM_TILE_OVERLAP))) + 1
        return np.linspace(0.0, length - side, count)

    return np.array(
        [
            [(x + side / 2) / width, (y + side / 2) / height, side / width, side / height, 0.0]
            for y in starts(height)
            for x in starts(width)
        ]
    )


def region_to_frame(palms: Palms, region: np.ndarray) -> Palms:
    """Palms normalized to an upright ``region`` (5,) -> normalized to the frame."""
    xc, yc, w, h, _ = region
    origin = np.array([xc - w / 2, yc - h / 2])
    scale = np.array([w, h])
    boxes = np.concatenate([palms.boxes[:, :2] * scale + origin, palms.boxes[:, 2:] * scale], 1)
    return Palms(boxes, palms.keypoints * scale + origin, palms.scores)


def remove_letterbox(palms: Palms, padding: np.ndarray) -> Palms:
    """DetectionLetterboxRemovalCalculator: input-normalized palms -> frame-normalized."""
    left, top, right, bottom = padding
    scale = np.array([1.0 - left - right, 1.0 - top - bottom])
    offset = np.array([left, top])
    boxes = np.concatenate(
        [(palms.boxes[:, :2] - offset) / scale, palms.boxes[:, 2:] / scale], axis=1
    )
    return Palms(boxes, (palms.keypoints - offset) / scale, palms.scores)


# --------------------------------------------------------------------------------------------
# The tracker


@dataclass(frozen=True)
class Hand:
    """One hand found in a frame.

    Attributes
    ----------
    landmarks
        ``(21, 3)`` MediaPipe's normalized landmarks: ``x, y`` in [0, 1] of the frame
        (``x * W`` OpenCV pixels), ``z`` scaled as ``x``.
    presence
        The hand-presence score, in [0, 1].
    label
        MediaPipe's handedness label, ``"Left"`` or ``"Right"`` (of a mirrored image).
    label_score
        The score of that label, in [0.5, 1].
    rect
        ``(5,)`` the region the landmarks were found in (normalized, radians).
    """

    landmarks: np.ndarray
    presence: float
    label: str
    label_score: float
    rect: np.ndarray


class MediaPipeHands:
    """MediaPipe Hands (``HandLandmarkTrackingCpu``, two hands) on onnxruntime.

    Parameters
    ----------
    model
        The landmark model (an ``.onnx`` path or a loaded :class:`KeypointModel`); ``None``: the
        built-in one.
    palm_model
        The palm detector's ``.onnx``; ``None``: the built-in one.
    device
        ``None`` (CUDA when onnxruntime has it), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    static_image_mode
        Palm detection on every frame, no tracking (``solutions.hands``' option of that name).
    palm_tile_px
        ``None`` (MediaPipe's way): palm detection sees the whole frame, shrunk to 192 px, where
        the hands of a camera that sees the whole keyboard are some 20 px and often missed.
        A side in frame pixels: it also sees overlapping squares of that side
        (:func:`palm_tiles`), each shrunk to 192 px. Not MediaPipe's: its results differ.
    min_detection_confidence, min_tracking_confidence
        The palm score and the hand-presence score below which nothing is kept.
    """

    def __init__(
        self,
        model: KeypointModel | str | os.PathLike[str] | None = None,
        palm_model: str | os.PathLike[str] | None = None,
        *,
        device: str | None = None,
        static_image_mode: bool = False,
        palm_tile_px: int | None = None,
        min_detection_confidence: float = DEFAULT_MIN_DETECTION_CONFIDENCE,
        min_tracking_confidence: float = DEFAULT_MIN_TRACKING_CONFIDENCE,
    ) -> None:
        if isinstance(model, KeypointModel):
            self.landmark_model = model
        else:
            self.landmark_model = load_keypoint_model(model or LANDMARK_MODEL, device=device)
            # the contract is checked; the session is opened again, its threads not spinning
            self.landmark_model.session = _open_session(self.landmark_model.path, device)
        self._check_landmark_model()
        self.palm_session = _open_session(Path(palm_model or PALM_MODEL), device)
        self.static_image_mode = static_image_mode
        self.palm_tile_px = palm_tile_px
        self.min_detection_confidence = min_detection_confidence
        self.min_tracking_confidence = min_tracking_confidence
        self.tracked: list[np.ndarray] = []

    @property
    def providers(self) -> list[str]:
        """The execution providers the landmark model's session uses, best first."""
        return self.landmark_model.providers

    def reset(self) -> None:
        """Forget the tracked hands (a new video)."""
        self.tracked = []

    def process(self, frame: np.ndarray) -> list[Hand]:
        """Find the hands in one ``(H, W, 3)`` uint8 RGB frame, tracking from the previous one."""
        image_size = (frame.shape[1], frame.shape[0])
        tracked = [] if self.static_image_mode else self.tracked
        palms: list[np.ndarray] = []
        if len(tracked) < MAX_HANDS:
            found = self.detect_palms(frame)
            palms = [
                palm_rect(found.keypoints[k], found.boxes[k], image_size)
                for k in range(min(MAX_HANDS, len(found.scores)))
            ]
        rects = associate(palms, tracked)
        hands = self.landmarks(frame, rects)
        self.tracked = [landmarks_rect(h.landmarks[:, :2], image_size) for h in hands]
        return hands

    def detect_palms(self, frame: np.ndarray) -> Palms:
        """Palms in a ``(H, W, 3)`` uint8 RGB frame, normalized to it, best first.

        The whole frame, letterboxed, as MediaPipe; with ``palm_tile_px`` also the squares of
        :func:`palm_tiles`, all in one batch, their palms merged by the same weighted NMS.
        """
        height, width = frame.shape[:2]
        regions = [np.array([0.5, 0.5, 1.0, 1.0, 0.0])]
        if self.palm_tile_px is not None:
            regions += list(palm_tiles((width, height), self.palm_tile_px))
        maps = [rect_crop_matrix(r, (width, height), PALM_INPUT_PX) for r in regions]
        crops = np.stack([warp_crop(frame, m, PALM_INPUT_PX, replicate=False) for m, _ in maps])
        regressors, logits = self.palm_session.run(None, {"image": to_tensor(crops)})
        found = []
        for k, (region, (_, padding)) in enumerate(zip(regions, maps, strict=True)):
            palms = decode_palms(regressors[k], logits[k], self.min_detection_confidence)
            found.append(region_to_frame(remove_letterbox(weighted_nms(palms), padding), region))
        if len(found) == 1:
            return found[0]
        return weighted_nms(
            Palms(
                np.concatenate([p.boxes for p in found]),
                np.concatenate([p.keypoints for p in found]),
                np.concatenate([p.scores for p in found]),
            )
        )

    def landmarks(self, frame: np.ndarray, rects: Sequence[np.ndarray]) -> list[Hand]:
        """Run the landmark model on the ``rects`` of a frame, all in one batch."""
        if not rects:
            return []
        image_size = (frame.shape[1], frame.shape[0])
        maps = [rect_crop_matrix(r, image_size, LANDMARK_INPUT_PX) for r in rects]
        crops = np.stack([warp_crop(frame, m, LANDMARK_INPUT_PX, replicate=True) for m, _ in maps])
        raw = self.run_landmark_model(to_tensor(crops))
        hands = []
        for k, rect in enumerate(rects):
            presence = float(raw["presence"][k, 0])
            if presence < self.min_tracking_confidence:
                continue
            landmarks = project_landmarks(raw["landmarks"][k], rect, maps[k][1])
            left = float(raw["handedness"][k, 0])
            label = HANDEDNESS_LABELS[0] if left >= 0.5 else HANDEDNESS_LABELS[1]
            hands.append(Hand(landmarks, presence, label, max(left, 1.0 - left), rect))
        return hands

    def run_landmark_model(self, images: np.ndarray) -> dict[str, np.ndarray]:
        """The landmark model's raw outputs for ``(N, 3, 224, 224)`` images in [0, 1].

        ``landmarks`` (N, 21, 3) input pixels, ``presence`` and ``handedness`` (N, 1).
        """
        session = self.landmark_model.session
        names = ["landmarks", "presence", "handedness"]
        values = session.run(names, {self.landmark_model.input_name: images})
        return dict(zip(names, values, strict=True))

    def _check_landmark_model(self) -> None:
        outputs = {o.name for o in self.landmark_model.session.get_outputs()}
        missing = {"landmarks", "presence", "handedness"} - outputs
        if missing or self.landmark_model.contract.input_size != (LANDMARK_INPUT_PX,) * 2:
            raise InputError(
                self.landmark_model.path,
                "is not a MediaPipe Hands landmark model as scripts/convert_mediapipe_hands.py"
                " writes it (224 x 224 input; outputs landmarks, presence, handedness)",
            )


def project_landmarks(raw: np.ndarray, rect: np.ndarray, padding: np.ndarray) -> np.ndarray:
    """Landmarks ``(21, 3)`` in crop-input pixels -> ``(21, 3)`` normalized to the frame.

    TensorsToLandmarks (divide by 224), LandmarkLetterboxRemoval, LandmarkProjection (rotate
    about the region's centre and scale by its size).
    """
    left, top, right, bottom = padding
    xyz = np.asarray(raw, np.float64) / LANDMARK_INPUT_PX
    x = (xyz[:, 0] - left) / (1.0 - left - right) - 0.5
    y = (xyz[:, 1] - top) / (1.0 - top - bottom) - 0.5
    xc, yc, w, h, rotation = rect
    cos, sin = math.cos(rotation), math.sin(rotation)
    return np.column_stack(
        [(cos * x - sin * y) * w + xc, (sin * x + cos * y) * h + yc, xyz[:, 2] * w]
    )


def _open_session(path: Path, device: str | None) -> ort.InferenceSession:
    """An onnxruntime session for one of the two models, its threads not spinning.

    Two small models run one after the other, a few milliseconds each: onnxruntime's worker
    threads spin between runs by default, which on a busy machine slows the other work and then
    the models themselves (the palm model on 2 loaded cores: 168 ms a run spinning, 71 ms not).
    """
    if not path.is_file():
        raise InputError(path, "no such model (scripts/convert_mediapipe_hands.py makes it)")
    return open_session(path, device, spinning=False)


# --------------------------------------------------------------------------------------------
# The contract's arrays


def hands_to_keypoints(
    hands: Sequence[Hand], image_size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """One frame's hands -> ``xy`` (2, 21, 2) contract pixels and ``score`` (2, 21).

    Each hand goes to the side its handedness names (MediaPipe's "Left" is the subject's right).
    Two hands of one label are two hands all the same (their regions do not overlap): the more
    confident label keeps its side and the other hand takes the other side, where the
    reconstruction's identity check can still swap them; unless their joints lie within
    :data:`SAME_HAND_FRACTION` of the region's size of each other, which is one hand seen twice
    (the weaker is dropped). Every joint's score is the hand's presence. NaN and 0 where no hand.
    """
    xy = np.full((HANDS, JOINTS, 2), np.nan, np.float32)
    score = np.zeros((HANDS, JOINTS), np.float32)
    width, height = image_size
    ranked = sorted(hands, key=lambda h: -h.label_score)[:HANDS]
    if len(ranked) == HANDS and _same_hand(*ranked, image_size):
        ranked = ranked[:1]
    sides = [HAND_OF_LABEL[h.label] for h in ranked]
    if len(sides) == HANDS and sides[0] == sides[1]:
        sides[1] = 1 - sides[0]
    for hand, side in zip(ranked, sides, strict=True):
        xy[side] = hand.landmarks[:, :2] * [width, height] - 0.5
        score[side] = hand.presence
    return xy, score


def _same_hand(a: Hand, b: Hand, image_size: tuple[int, int]) -> bool:
    gap = np.linalg.norm((a.landmarks[:, :2] - b.landmarks[:, :2]) * image_size, axis=-1).mean()
    return bool(gap < SAME_HAND_FRACTION * a.rect[2] * image_size[0])


def detect_video_mediapipe(
    video_path: str | os.PathLike[str],
    detector: MediaPipeHands | None = None,
    *,
    device: str | None = None,
    progress: Progress | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Both hands' keypoints in every frame of a video, with the built-in detector.

    Parameters
    ----------
    video_path
        Read frame by frame in order with :class:`pipeline.data.video.VideoReader` (RGB).
    detector
        A :class:`MediaPipeHands` (its tracking is reset first); ``None``: the built-in models.
    device
        For a new detector: ``None``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    progress
        Reports every :data:`PROGRESS_EVERY` frames; cancelling stops at the next report.

    Returns
    -------
    xy
        ``(F, 2, 21, 2)`` float32 pixels, NaN where not detected.
    score
        ``(F, 2, 21)`` float32 hand-presence scores, 0 where not detected.
    """
    progress = progress or no_progress()
    detector = detector or MediaPipeHands(device=device)
    detector.reset()
    name = Path(video_path).name
    with VideoReader(video_path) as reader:
        count = reader.frame_count
        size = reader.size
        xy = np.full((count, HANDS, JOINTS, 2), np.nan, np.float32)
        score = np.zeros((count, HANDS, JOINTS), np.float32)
        progress(0.0, f"{name}: detecting hands (MediaPipe Hands)")
        for i in range(count):
            xy[i], score[i] = hands_to_keypoints(detector.process(reader.frame(i)), size)
            if (i + 1) % PROGRESS_EVERY == 0 or i + 1 == count:
                progress((i + 1) / count, f"{name}: frame {i + 1} of {count}")
    return xy, score
