"""The built-in detector (pipeline/reconstruction/mediapipe_hands.py) against MediaPipe itself.

The fixtures in tests/data/mediapipe_hands/ were made by its ``make_fixtures.py`` with
``mediapipe==0.10.21`` and LiteRT, which the project does not depend on: small images cut from
1280x720 demo renders with MediaPipe's own landmarks for them, and landmark-model inputs with the
TFLite model's own outputs.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.data.capture import load_capture
from pipeline.data.video import VideoWriter
from pipeline.reconstruction.detect import run_detection
from pipeline.reconstruction.mediapipe_hands import (
    HAND_OF_LABEL,
    LANDMARK_MODEL,
    PALM_MODEL,
    MediaPipeHands,
    Palms,
    hands_to_keypoints,
    landmarks_rect,
    palm_tiles,
    rect_crop_matrix,
    ssd_anchors,
    weighted_nms,
)
from tests.sessions import make_calibration, write_minimal_session

DATA = Path(__file__).resolve().parents[2] / "data" / "mediapipe_hands"
#: The issue's bar for "the same model", in pixels of the image MediaPipe saw.
SAME_MODEL_PX = 0.5
#: One tracking step from MediaPipe's own previous landmarks (measured: at most 0.015 px).
TRACKING_STEP_PX = 0.05
#: Four frames of our own tracking (measured: 0.007, 0.07, 0.56, 1.22 px; see the test).
TRACKING_DRIFT_PX = 2.0
#: The same frames through an H.264 video (crf 12): median joint distance per hand.
COMPRESSED_PX = 5.0
#: A hand found in a tile rather than in MediaPipe's whole image: median joint distance
#: (measured: 1.3 and 2.6 px; another palm input gives another region, and the landmark model
#: is sensitive to its region, see test_tracking_on_its_own_stays_with_mediapipe).
TILED_PX = 4.0
#: The converted model against TFLite on the same input, pixels of the 224 px input.
CONVERSION_PX = 1e-3
MAX_MODEL_MIB = 20


def read_rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


@pytest.fixture(scope="module")
def expected():
    with np.load(DATA / "expected.npz") as data:
        return dict(data)


@pytest.fixture(scope="module")
def detector():
    return MediaPipeHands(device="cpu")


def images(name: str) -> list[np.ndarray]:
    paths = sorted(DATA.glob(f"{name}*.png"), key=lambda p: int(p.stem[len(name) :]))
    return [read_rgb(p) for p in paths]


def worst_gap_px(hands, landmarks, labels, size) -> float:
    """Largest landmark distance (px) between our hands and MediaPipe's, in MediaPipe's order.

    Both list the hands in the order of their regions: palms first, then tracked hands.
    """
    found = [str(label) for label in labels if label]
    assert [h.label for h in hands] == found, "not the same hands found"
    gaps = [
        np.linalg.norm((h.landmarks[:, :2] - want) * size, axis=-1).max()
        for h, want in zip(hands, landmarks, strict=False)
    ]
    return max(gaps, default=0.0)


# --------------------------------------------------------------------------------------------
# The shipped models


def test_the_models_ship_with_their_licence_and_are_small():
    for path in (PALM_MODEL, LANDMARK_MODEL):
        assert path.stat().st_size < MAX_MODEL_MIB * 2**20 / 2
    licence = (PALM_MODEL.parent / "LICENSE").read_text()
    assert "Apache License" in licence and "Version 2.0" in licence


def test_converted_landmark_model_gives_tflites_outputs_on_stored_crops(detector):
    with np.load(DATA / "crops_expected.npz") as data:
        want = dict(data)
    crops = np.stack([read_rgb(DATA / f"crop{i}.png") for i in range(2)])
    raw = detector.run_landmark_model(crops.transpose(0, 3, 1, 2).astype(np.float32) / 255)
    for i in range(2):
        gap = np.abs(raw["landmarks"][i, :, :2] - want[f"crop{i}_landmarks"][:, :2]).max()
        assert gap < CONVERSION_PX
        assert raw["presence"][i, 0] == pytest.approx(want[f"crop{i}_presence"][0], abs=1e-4)
        assert raw["handedness"][i, 0] == pytest.approx(want[f"crop{i}_handedness"][0], abs=1e-4)


# --------------------------------------------------------------------------------------------
# The graph around the models


def test_anchors_cover_the_two_grids_two_and_six_to_a_cell():
    anchors = ssd_anchors()
    assert anchors.shape == (2016, 2)
    np.testing.assert_allclose(anchors[:2], [[0.5 / 24, 0.5 / 24]] * 2)
    np.testing.assert_allclose(anchors[1152:1158], [[0.5 / 12, 0.5 / 12]] * 6)
    np.testing.assert_allclose(anchors[-1], [11.5 / 12, 11.5 / 12])


def test_weighted_nms_averages_overlapping_palms_by_score():
    boxes = np.array([[0.1, 0.1, 0.2, 0.2], [0.12, 0.1, 0.2, 0.2], [0.6, 0.6, 0.1, 0.1]])
    keypoints = np.zeros((3, 7, 2))
    keypoints[:, :, 0] = [[0.2], [0.5], [0.9]]
    palms = weighted_nms(Palms(boxes, keypoints, np.array([0.6, 0.9, 0.7])))
    np.testing.assert_allclose(palms.scores, [0.9, 0.7])
    np.testing.assert_allclose(palms.boxes[0], [0.112, 0.1, 0.2, 0.2])
    np.testing.assert_allclose(palms.keypoints[0, :, 0], 0.38)
    np.testing.assert_allclose(palms.boxes[1], boxes[2])


def test_an_upright_hand_gets_an_upright_square_region_and_a_turned_one_turns_it():
    size = (400, 200)
    rng = np.random.default_rng(1)
    hand = np.column_stack([rng.uniform(0.4, 0.5, 21), rng.uniform(0.4, 0.6, 21)])
    hand[0] = [0.45, 0.7]  # the wrist under the MCPs: fingers point up
    hand[[5, 9, 13]] = [[0.43, 0.5], [0.45, 0.5], [0.47, 0.5]]
    rect = landmarks_rect(hand, size)
    assert rect[4] == pytest.approx(0.0, abs=1e-9)
    assert rect[2] * size[0] == pytest.approx(rect[3] * size[1])  # square in pixels
    turned = hand.copy()
    turned[0] = [0.35, 0.5]  # the wrist to the left of the MCPs: fingers point right
    assert landmarks_rect(turned, size)[4] == pytest.approx(math.pi / 2, abs=0.05)


def test_a_region_maps_to_the_crop_corner_to_corner():
    rect = np.array([0.5, 0.25, 0.1, 0.2, math.pi / 2])  # 40 x 40 px in a 400 x 200 frame
    matrix, padding = rect_crop_matrix(rect, (400, 200), 224)
    np.testing.assert_allclose(padding, 0.0, atol=1e-6)
    points = cv2.perspectiveTransform(np.array([[[200.0, 50.0], [220.0, 50.0]]]), matrix)[0]
    np.testing.assert_allclose(points[0], [112, 112], atol=1e-3)
    np.testing.assert_allclose(points[1], [112, 0], atol=1e-3)  # turned a quarter: x -> up


# --------------------------------------------------------------------------------------------
# Against MediaPipe's runtime


def test_palm_detection_on_every_frame_matches_mediapipe(expected):
    detector = MediaPipeHands(device="cpu", static_image_mode=True)
    stills = images("still")
    assert len(stills) == len(expected["still_landmarks"])
    worst = 0.0
    for image, landmarks, labels in zip(
        stills, expected["still_landmarks"], expected["still_labels"], strict=True
    ):
        size = (image.shape[1], image.shape[0])
        worst = max(worst, worst_gap_px(detector.process(image), landmarks, labels, size))
    assert worst < SAME_MODEL_PX


def test_tracking_from_the_previous_landmarks_matches_mediapipe(expected, detector):
    """Each frame's region from MediaPipe's own landmarks of the frame before: the same hands."""
    frames = images("run")
    worst = 0.0
    for f in range(1, len(frames)):
        size = (frames[f].shape[1], frames[f].shape[0])
        rects = [landmarks_rect(hand, size) for hand in expected["run_landmarks"][f - 1]]
        hands = detector.landmarks(frames[f], rects)
        worst = max(
            worst,
            worst_gap_px(hands, expected["run_landmarks"][f], expected["run_labels"][f], size),
        )
    assert worst < TRACKING_STEP_PX


def test_tracking_on_its_own_stays_with_mediapipe(expected, detector):
    """Left to itself, our tracker drifts from MediaPipe's by a few tenths of a pixel.

    Not a difference of method (the step above agrees to a hundredth of a pixel) but of
    arithmetic: the palm model's last float digits differ between onnxruntime and XNNPACK, and
    a region moved by 0.003 px moves the landmarks by 0.1 px (median; up to 0.6), since the
    crop's source positions are rounded to 1/32 pixel. Each frame's region comes from the
    frame before, so these differences are carried on.
    """
    detector.reset()
    worst = 0.0
    for image, landmarks, labels in zip(
        images("run"), expected["run_landmarks"], expected["run_labels"], strict=True
    ):
        size = (image.shape[1], image.shape[0])
        worst = max(worst, worst_gap_px(detector.process(image), landmarks, labels, size))
    assert worst < TRACKING_DRIFT_PX


def distinct_labels_still(expected) -> np.ndarray:
    """The first stored still in which MediaPipe labelled one hand of each."""
    first = next(i for i, labels in enumerate(expected["still_labels"]) if len(set(labels)) == 2)
    return images("still")[first]


def test_hands_go_to_the_side_their_mirrored_label_names(expected, detector):
    detector.reset()
    image = distinct_labels_still(expected)
    size = (image.shape[1], image.shape[0])
    hands = detector.process(image)
    assert sorted(h.label for h in hands) == ["Left", "Right"]
    xy, score = hands_to_keypoints(hands, size)
    for hand in hands:
        side = HAND_OF_LABEL[hand.label]
        np.testing.assert_allclose(xy[side], hand.landmarks[:, :2] * size - 0.5, rtol=1e-6)
        assert (score[side] == np.float32(hand.presence)).all()


def test_two_hands_of_one_label_keep_both_and_one_hand_seen_twice_keeps_one(expected, detector):
    detector.reset()
    image = distinct_labels_still(expected)
    size = (image.shape[1], image.shape[0])
    right, left = sorted(detector.process(image), key=lambda h: h.label)  # "Left", "Right"
    doubtful = replace(left, label=right.label, label_score=0.6)
    xy, score = hands_to_keypoints([doubtful, right], size)
    side = HAND_OF_LABEL[right.label]
    np.testing.assert_allclose(xy[side], right.landmarks[:, :2] * size - 0.5, rtol=1e-6)
    np.testing.assert_allclose(xy[1 - side], left.landmarks[:, :2] * size - 0.5, rtol=1e-6)
    twice = replace(right, label_score=0.6, landmarks=right.landmarks + 0.002)
    xy, score = hands_to_keypoints([twice, right], size)
    assert (score[side] > 0).all() and (score[1 - side] == 0).all()
    assert np.isnan(xy[1 - side]).all()


def test_a_lost_hand_is_found_again_by_palm_detection(detector):
    detector.reset()
    image = images("run")[0]
    assert len(detector.process(image)) == 2
    assert detector.process(np.zeros_like(image)) == []
    assert detector.tracked == []
    assert len(detector.process(image)) == 2


def test_detect_without_a_model_runs_the_built_in_detector(tmp_path, expected):
    frames = [
        frame[: frame.shape[0] // 2 * 2, : frame.shape[1] // 2 * 2] for frame in images("run")
    ]
    height, width = frames[0].shape[:2]  # even, for yuv420p
    session = write_minimal_session(
        tmp_path / "session", cameras=("cam0",), videos={"cam0": "videos/cam0.mp4"}
    )
    (session / "videos").mkdir()
    with VideoWriter(
        session / "videos" / "cam0.mp4", 30, (width, height), audio_rate=None, crf=12
    ) as w:
        for frame in frames:
            w.write_frame(frame)
    from pipeline.data.calibration import save_calibration

    save_calibration(session / "calibration.toml", make_calibration(["cam0"], (width, height)))
    xy, score = run_detection(load_capture(session), device="cpu")["cam0"]
    assert xy.shape == (len(frames), 2, 21, 2) and score.shape == (len(frames), 2, 21)
    assert (score > 0.5).all()  # both hands in every frame, one of them on the side left free
    for f, hands in enumerate(expected["run_landmarks"]):
        for hand in hands:
            pixels = hand * [width, height] - 0.5
            gap = np.linalg.norm(xy[f] - pixels, axis=-1)  # (2, 21), against both sides
            # the video's compression moves them (measured: 0.9-2.2 px, hands some 50 px long)
            assert np.median(gap, axis=-1).min() < COMPRESSED_PX


def test_palm_tiles_cover_the_frame_overlapping():
    tiles = palm_tiles((1280, 720), 480)
    assert tiles.shape == (8, 5)  # 4 across, 2 down
    np.testing.assert_allclose(tiles[:, 2:4], [[480 / 1280, 480 / 720]] * 8)
    left = (tiles[:, 0] - tiles[:, 2] / 2) * 1280
    np.testing.assert_allclose(sorted(set(left.round(6))), [0, 800 / 3, 1600 / 3, 800])
    assert palm_tiles((300, 300), 480).tolist() == [[0.5, 0.5, 1.0, 1.0, 0.0]]


def test_palm_tiles_find_hands_too_small_for_the_whole_frame(expected):
    """A stored cut pasted small into a large dark frame: MediaPipe's whole-frame palm detection
    sees its hands at 192/1200 of their size and misses them; tiles of the cut's size find
    them, and the landmarks land where MediaPipe put them on the cut itself."""
    cut = distinct_labels_still(expected)
    index = next(i for i, labels in enumerate(expected["still_labels"]) if len(set(labels)) == 2)
    frame = np.full((640, 1200, 3), 40, np.uint8)
    x0, y0 = 600, 300
    frame[y0 : y0 + cut.shape[0], x0 : x0 + cut.shape[1]] = cut
    whole = MediaPipeHands(device="cpu", static_image_mode=True)
    assert whole.process(frame) == []
    tiled = MediaPipeHands(device="cpu", static_image_mode=True, palm_tile_px=cut.shape[1])
    hands = tiled.process(frame)
    assert len(hands) == 2
    want = expected["still_landmarks"][index] * [cut.shape[1], cut.shape[0]] + [x0, y0]
    for hand in hands:
        pixels = hand.landmarks[:, :2] * [1200, 640]
        gaps = [np.median(np.linalg.norm(pixels - w, axis=-1)) for w in want]
        assert min(gaps) < TILED_PX
