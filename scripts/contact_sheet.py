"""Write a contact sheet of a session's camera views: python scripts/contact_sheet.py SESSION PNG.

One row per moment (three moments spread over the session), one column per camera, read from the
session's videos with the detections of that frame drawn on top (green: detections, red: planted
outliers when the session has ground truth).
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.data.capture import load_capture  # noqa: E402
from pipeline.data.video import VideoReader  # noqa: E402


def main(session_path: str, png: str) -> None:
    capture = load_capture(session_path)
    session = capture.session
    keypoints = np.load(session.keypoints2d_path)
    truth = session.ground_truth_dir / "outliers.npz"
    outliers = np.load(truth) if truth.is_file() else None
    rows = []
    for moment in (0.3, 0.55, 0.8):
        tiles = []
        for camera in session.cameras:
            with VideoReader(session.video_path(camera)) as video:
                index = int(moment * (video.frame_count - 1))
                image = np.ascontiguousarray(video.frame(index)[..., ::-1])
            xy = keypoints[f"{camera}/xy"][index].reshape(-1, 2)
            bad = (
                outliers[camera][index].reshape(-1)
                if outliers is not None
                else np.zeros(len(xy), bool)
            )
            for point, planted in zip(xy, bad, strict=True):
                if np.all(np.isfinite(point)):
                    colour = (0, 0, 255) if planted else (0, 220, 0)
                    cv2.circle(image, (int(point[0]), int(point[1])), 2, colour, -1)
            cv2.putText(
                image,
                f"{camera}  frame {index}",
                (8, 20),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                (255, 255, 255),
                1,
                cv2.LINE_AA,
            )
            tiles.append(image)
        rows.append(np.concatenate(tiles, axis=1))
    sheet = np.concatenate(rows, axis=0)
    scale = min(1.0, 2400 / sheet.shape[1])
    sheet = cv2.resize(sheet, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    cv2.imwrite(png, sheet)
    print(png)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
