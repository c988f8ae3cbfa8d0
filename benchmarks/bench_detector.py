"""Frames per second of the built-in hand detector, beside MediaPipe's own runtime.

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_detector.py VIDEO [--frames N] [--device D]
        [--mediapipe-python PYTHON]

``VIDEO`` is a camera's video (say ``demo_session/videos/cam0.mp4`` of ``main.py demo --size
1280x720``). Its first ``N`` frames (default 120) are decoded first, so that decoding is not
timed, then each runtime goes through the same frames twice: tracking (the default,
``static_image_mode=False``) and palm detection on every frame (``static_image_mode=True``).

- **ours**: :class:`pipeline.reconstruction.mediapipe_hands.MediaPipeHands` on onnxruntime, with
  its CUDA provider when onnxruntime has it (``--device`` as for ``main.py detect``);
- **MediaPipe**: ``mediapipe.solutions.hands`` (0.10.21, ``model_complexity=1``), imported only
  when it is there. It is not one of the project's dependencies: install it in an environment of
  its own (docs/detection.md) and pass that environment's interpreter as ``--mediapipe-python``;
  the frames go to it as a ``.npy`` file. Without either, a line says it was not run.

Printed: frames/s, and the share of frames with two hands, for each runtime and mode.
Figures only: no assertion on time.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.data.video import VideoReader
from pipeline.reconstruction.mediapipe_hands import MediaPipeHands

DEFAULT_FRAMES = 120
MODES = (("tracking", False), ("every frame", True))

#: Run by MediaPipe's interpreter: argv[1] the frames (.npy, (F, H, W, 3) uint8 RGB).
MEDIAPIPE_TIMER = """
import sys, time
import numpy as np
import mediapipe as mp
frames = np.load(sys.argv[1])
for static in (False, True):
    with mp.solutions.hands.Hands(
        static_image_mode=static, max_num_hands=2, model_complexity=1
    ) as hands:
        hands.process(frames[0])  # the graph starts on its first frame
        both = 0
        start = time.perf_counter()
        for frame in frames:
            found = hands.process(frame).multi_hand_landmarks
            both += found is not None and len(found) == 2
        seconds = time.perf_counter() - start
    print(static, len(frames) / seconds, both / len(frames))
"""


def read_frames(video: Path, count: int) -> np.ndarray:
    """The first ``count`` frames of ``video``: ``(F, H, W, 3)`` uint8 RGB."""
    with VideoReader(video) as reader:
        count = min(count, reader.frame_count)
        return np.stack([reader.frame(i) for i in range(count)])


def time_ours(frames: np.ndarray, device: str | None) -> list[tuple[str, float, float]]:
    """``(mode, frames/s, share of frames with two hands)`` per mode."""
    rows = []
    for mode, static in MODES:
        detector = MediaPipeHands(device=device, static_image_mode=static)
        detector.process(frames[0])  # onnxruntime's first run allocates
        detector.reset()
        both = 0
        start = time.perf_counter()
        for frame in frames:
            both += len(detector.process(frame)) == 2
        seconds = time.perf_counter() - start
        rows.append((mode, len(frames) / seconds, both / len(frames)))
    return rows


def time_mediapipe(frames: np.ndarray, python: str | None) -> list[tuple[str, float, float]] | str:
    """MediaPipe's rows as :func:`time_ours`, or why it was not run."""
    if python is None and importlib.util.find_spec("mediapipe") is None:
        return "not run: mediapipe is not importable here and no --mediapipe-python was given"
    interpreter = python or sys.executable
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "frames.npy"
        np.save(path, frames)
        done = subprocess.run(
            [interpreter, "-c", MEDIAPIPE_TIMER, str(path)],
            capture_output=True,
            text=True,
            check=False,
        )
    if done.returncode != 0:
        return f"not run: {interpreter} failed ({done.stderr.strip().splitlines()[-1]})"
    rows = []
    for line in done.stdout.strip().splitlines():
        static, fps, both = line.split()
        rows.append((MODES[static == "True"][0], float(fps), float(both)))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("video", type=Path)
    parser.add_argument("--frames", type=int, default=DEFAULT_FRAMES)
    parser.add_argument("--device", help="cpu, cuda or cuda:N (default: CUDA when available)")
    parser.add_argument("--mediapipe-python", help="an interpreter that imports mediapipe")
    args = parser.parse_args(argv)
    frames = read_frames(args.video, args.frames)
    height, width = frames.shape[1:3]
    print(f"{len(frames)} frames of {args.video} ({width}x{height})")
    providers = MediaPipeHands(device=args.device).providers
    print(f"ours: onnxruntime, providers {', '.join(providers)}")
    for mode, fps, both in time_ours(frames, args.device):
        print(f"  ours       {mode:12s} {fps:7.1f} frames/s   two hands in {both:.0%}")
    rows = time_mediapipe(frames, args.mediapipe_python)
    if isinstance(rows, str):
        print(f"  mediapipe  {rows}")
        return 0
    for mode, fps, both in rows:
        print(f"  mediapipe  {mode:12s} {fps:7.1f} frames/s   two hands in {both:.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
