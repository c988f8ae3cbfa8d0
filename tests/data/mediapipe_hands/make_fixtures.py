"""Make the fixtures of tests/pipeline/reconstruction/test_mediapipe_hands.py (run by hand, once).

MediaPipe's own runtime gives the expected answers; it is not a dependency of the project, so
this runs in environments of its own (docs/detection.md, "The built-in detector"):

``frames`` (an environment with ``mediapipe==0.10.21``, installed ``--no-deps`` with absl-py,
attrs, flatbuffers, protobuf==4.25.5, matplotlib, numpy and opencv-contrib-python-headless)::

    python make_fixtures.py frames DEMO_SESSION/videos

    Cuts small images around the hands out of a ``main.py demo --size 1280x720`` session's
    videos (found by MediaPipe's tracking): a lone frame of three cameras in which palm
    detection finds both hands, and a run of consecutive frames of one camera. Runs
    ``mediapipe.solutions.hands`` on them (``static_image_mode=True`` on the lone frames,
    tracking mode on the run) and writes the images (PNG) and ``expected.npz``. It also writes
    two 224 x 224 landmark-model inputs cut around the hands MediaPipe found.

``crops`` (an environment with ``ai-edge-litert==2.3.0``)::

    python make_fixtures.py crops MEDIAPIPE_WHEEL_OR_DIR

    Runs the TFLite landmark model itself on those inputs and writes ``crops_expected.npz``.
"""

from __future__ import annotations

import argparse
import sys
import zipfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
#: A cut is the box around the hands MediaPipe tracked, times this, at most this long.
CUT_MARGIN = 1.6
CUT_LONG_SIDE_PX = 256
STILL_CAMERAS = ("cam1", "cam3", "cam4")
RUN_CAMERA, RUN_LENGTH = "cam2", 4
LANDMARK_MEMBER = "mediapipe/modules/hand_landmark/hand_landmark_full.tflite"
LANDMARK_INPUT_PX = 224


def _video(path: Path) -> list[np.ndarray]:
    """Every frame of a video, (H, W, 3) uint8 RGB."""
    import cv2

    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, bgr = capture.read()
        if not ok:
            return frames
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def _tracked(frames: list[np.ndarray]) -> list[np.ndarray]:
    """MediaPipe's tracking over ``frames``: per frame (K, 21, 2) landmarks in pixels."""
    import mediapipe as mp

    out = []
    with mp.solutions.hands.Hands(max_num_hands=2, model_complexity=1) as hands:
        for frame in frames:
            landmarks = _hands(hands.process(frame))[0]
            out.append(landmarks * [frame.shape[1], frame.shape[0]])
    return out


def _cut_window(landmarks: np.ndarray, image_size) -> tuple[int, int, int, int, float]:
    """(x0, y0, x1, y1, shrink) around ``landmarks`` (K, 21, 2) pixels, inside the image."""
    points = landmarks.reshape(-1, 2)
    centre = (points.max(0) + points.min(0)) / 2
    half = (points.max(0) - points.min(0)).max() * CUT_MARGIN / 2
    half_w = max(half, (points[:, 0].max() - points[:, 0].min()) * CUT_MARGIN / 2)
    half_h = max(half / 2, (points[:, 1].max() - points[:, 1].min()) * CUT_MARGIN / 2)
    x0, x1 = int(max(0, centre[0] - half_w)), int(min(image_size[0], centre[0] + half_w))
    y0, y1 = int(max(0, centre[1] - half_h)), int(min(image_size[1], centre[1] + half_h))
    return x0, y0, x1, y1, min(1.0, CUT_LONG_SIDE_PX / max(x1 - x0, y1 - y0))


def _cut(rgb: np.ndarray, window) -> np.ndarray:
    import cv2

    x0, y0, x1, y1, shrink = window
    part = rgb[y0:y1, x0:x1]
    size = (round(part.shape[1] * shrink), round(part.shape[0] * shrink))
    return cv2.resize(part, size, interpolation=cv2.INTER_AREA)


def _hands(results) -> tuple[np.ndarray, list[str], list[float]]:
    """MediaPipe's result -> landmarks (K, 21, 2) normalized, labels, label scores."""
    if not results.multi_hand_landmarks:
        return np.zeros((0, 21, 2), np.float32), [], []
    landmarks = np.array(
        [[[p.x, p.y] for p in hand.landmark] for hand in results.multi_hand_landmarks],
        np.float32,
    )
    labels = [h.classification[0].label for h in results.multi_handedness]
    scores = [h.classification[0].score for h in results.multi_handedness]
    return landmarks, labels, scores


def _padded(items: list[np.ndarray], count: int = 2) -> np.ndarray:
    out = np.full((len(items), count, 21, 2), np.nan, np.float32)
    for i, hands in enumerate(items):
        out[i, : len(hands)] = hands
    return out


def _labels(items: list[list[str]], count: int = 2) -> np.ndarray:
    return np.array([[*labels, *[""] * (count - len(labels))] for labels in items])


def _static(images: list[np.ndarray]) -> list[tuple]:
    import mediapipe as mp

    with mp.solutions.hands.Hands(static_image_mode=True, max_num_hands=2) as hands:
        return [_hands(hands.process(image)) for image in images]


def _stills(videos: Path) -> list[np.ndarray]:
    """Per camera, the first cut of two tracked hands in which palm detection finds both."""
    stills = []
    for camera in STILL_CAMERAS:
        frames = _video(videos / f"{camera}.mp4")
        size = (frames[0].shape[1], frames[0].shape[0])
        for frame, landmarks in zip(frames, _tracked(frames), strict=True):
            if len(landmarks) < 2:
                continue
            cut = _cut(frame, _cut_window(landmarks, size))
            if len(_static([cut])[0][1]) == 2:
                stills.append(cut)
                break
    return stills


def _run(videos: Path) -> list[np.ndarray]:
    """``RUN_LENGTH`` consecutive frames of one camera, cut alike, from one where palm detection
    finds both hands."""
    frames = _video(videos / f"{RUN_CAMERA}.mp4")
    size = (frames[0].shape[1], frames[0].shape[0])
    for first, hands in enumerate(_tracked(frames)):
        window = _cut_window(hands, size) if len(hands) == 2 else None
        if window and len(_static([_cut(frames[first], window)])[0][1]) == 2:
            return [_cut(f, window) for f in frames[first : first + RUN_LENGTH]]
    raise SystemExit(f"{RUN_CAMERA}: palm detection never finds both hands")


def make_frames(videos: Path) -> None:
    import cv2
    import mediapipe as mp

    out: dict[str, np.ndarray] = {}
    for name, images, static in (("still", _stills(videos), True), ("run", _run(videos), False)):
        with mp.solutions.hands.Hands(
            static_image_mode=static, max_num_hands=2, model_complexity=1
        ) as hands:
            found = [_hands(hands.process(image)) for image in images]
        out[f"{name}_landmarks"] = _padded([f[0] for f in found])
        out[f"{name}_labels"] = _labels([f[1] for f in found])
        out[f"{name}_label_scores"] = np.array(
            [[*f[2], *[np.nan] * (2 - len(f[2]))] for f in found], np.float32
        )
        for i, image in enumerate(images):
            cv2.imwrite(str(HERE / f"{name}{i}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        print(name, [image.shape for image in images], [len(f[1]) for f in found])
    np.savez_compressed(HERE / "expected.npz", **out)
    _write_crops(_video_stills(), out["still_landmarks"])


def _video_stills() -> list[np.ndarray]:
    import cv2

    paths = sorted(HERE.glob("still*.png"), key=lambda p: int(p.stem[5:]))
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths]


def _write_crops(images: list[np.ndarray], landmarks: np.ndarray) -> None:
    """Two landmark-model inputs: an axis-aligned square twice the size of a found hand."""
    import cv2

    written = 0
    for image, hands in zip(images, landmarks, strict=True):
        for hand in hands:
            if written == 2 or not np.isfinite(hand).all():
                continue
            pixels = hand * [image.shape[1], image.shape[0]]
            centre = (pixels.max(0) + pixels.min(0)) / 2
            side = 2.0 * (pixels.max(0) - pixels.min(0)).max()
            scale = LANDMARK_INPUT_PX / side
            affine = np.array(
                [
                    [scale, 0, LANDMARK_INPUT_PX / 2 - scale * centre[0]],
                    [0, scale, LANDMARK_INPUT_PX / 2 - scale * centre[1]],
                ]
            )
            crop = cv2.warpAffine(
                image,
                affine,
                (LANDMARK_INPUT_PX,) * 2,
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            cv2.imwrite(str(HERE / f"crop{written}.png"), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
            written += 1


def make_crops(source: Path) -> None:
    from ai_edge_litert.interpreter import Interpreter
    from PIL import Image

    if source.is_dir():
        buffer = (source / LANDMARK_MEMBER).read_bytes()
    else:
        with zipfile.ZipFile(source) as wheel:
            buffer = wheel.read(LANDMARK_MEMBER)
    interpreter = Interpreter(model_content=buffer)
    interpreter.allocate_tensors()
    (detail,) = interpreter.get_input_details()
    outputs = {}
    for i in range(2):
        rgb = np.asarray(Image.open(HERE / f"crop{i}.png").convert("RGB"))
        interpreter.set_tensor(detail["index"], (rgb[None] / np.float32(255)).astype(np.float32))
        interpreter.invoke()
        raw = [interpreter.get_tensor(d["index"]) for d in interpreter.get_output_details()]
        outputs[f"crop{i}_landmarks"] = raw[0].reshape(21, 3)
        outputs[f"crop{i}_presence"] = raw[1].reshape(1)
        outputs[f"crop{i}_handedness"] = raw[2].reshape(1)
    np.savez_compressed(HERE / "crops_expected.npz", **outputs)
    print({k: v.shape for k, v in outputs.items()})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("frames").add_argument("videos", type=Path)
    commands.add_parser("crops").add_argument("source", type=Path)
    args = parser.parse_args(argv)
    if args.command == "frames":
        make_frames(args.videos)
    else:
        make_crops(args.source)
    return 0


if __name__ == "__main__":
    sys.exit(main())
