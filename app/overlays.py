"""What each camera view draws at a frame: its detections and what triangulation made of them."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from app.session_data import SessionData
from pipeline.core.piano import key_outlines
from widgets.camera_view import DetectionOverlay, DetectionState


def video_frame_of(data: SessionData, camera: str, common_frame: int) -> int:
    """The frame of ``camera``'s video shown at ``common_frame`` (the nearest whole frame)."""
    return int(np.floor(data.document.offsets.video_frame(camera, common_frame) + 0.5))


def overlay_for(data: SessionData, camera: str, common_frame: int) -> DetectionOverlay | None:
    """The camera's detections at the video frame shown for ``common_frame``, with verdicts.

    The detections are the camera's own (at its video frame); the verdicts and the reprojected
    joints are those of the common frame, which is what triangulation used.
    """
    keypoints = data.keypoints
    if keypoints is None:
        return None
    own = keypoints[camera]
    frame = video_frame_of(data, camera, common_frame)
    if not 0 <= frame < own.frame_count:
        return None
    xy = np.asarray(own.xy[frame], dtype=np.float64)
    score = np.asarray(own.score[frame], dtype=np.float64)
    detected = np.isfinite(xy[..., 0]) & (score > 0)
    state = np.zeros(detected.shape, dtype=np.int8)
    reprojected = error = None
    result = data.triangulation
    c = data.document.cameras.index(camera)
    if result is not None and 0 <= common_frame < len(result.xyz):
        # Each detection is drawn against the hand it was given to (the detector's label may
        # have been swapped by the triangulation).
        hands = _hands_of(result, c, common_frame)
        points = np.asarray(result.seen_points[common_frame])[hands]
        state = _states(result.inliers[c, common_frame], points, detected)
        reprojected = _project(data, camera, points)
        error = np.asarray(result.reproj_error[c, common_frame], dtype=np.float64)
    state = _with_overrides(data, camera, common_frame, state, detected)
    return DetectionOverlay(xy, score, state, reprojected, error)


def _hands_of(result, camera: int, frame: int) -> NDArray[np.int64]:
    """``(2,)`` the hand each of the camera's detected hands went to (a detection set aside as
    a hand found twice: its own label's)."""
    own = np.arange(2)
    if result.detection_hands is None:
        return own
    hands = np.asarray(result.detection_hands[camera, frame], dtype=np.int64)
    return np.where(hands >= 0, hands, own)


def _states(inliers: NDArray, xyz: NDArray, detected: NDArray) -> NDArray[np.int8]:
    has_point = np.isfinite(xyz[..., 0])
    state = np.full(detected.shape, DetectionState.NONE, dtype=np.int8)
    state[detected & ~has_point] = DetectionState.NOT_TRIANGULATED
    state[detected & has_point & ~inliers] = DetectionState.REJECTED
    state[detected & inliers] = DetectionState.INLIER
    return state


def _with_overrides(data, camera, frame, state, detected) -> NDArray[np.int8]:
    for hand in range(2):
        for joint in range(21):
            verdict = data.document.override(camera, frame, hand, joint)
            if verdict is not None and detected[hand, joint]:
                forced = DetectionState.FORCED_IN if verdict == "in" else DetectionState.FORCED_OUT
                state[hand, joint] = forced
    return state


def _project(data: SessionData, camera: str, xyz: NDArray) -> NDArray[np.float64]:
    calibration = data.document.capture.calibration
    points = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(points).all(axis=1)
    pixels = np.full((len(points), 2), np.nan)
    if finite.any():
        pixels[finite] = calibration[camera].project(points[finite])
    return pixels.reshape(2, 21, 2)


def keyboard_outlines(calibration) -> dict[str, list[NDArray[np.float64]]]:
    """Every key's top outline projected into each camera (the calibration in the piano frame):
    ``{camera: [(P, 2) pixels per key]}``; points behind a camera are NaN, which breaks the
    line there."""
    outlines = key_outlines()
    return {camera.name: list(camera.project(outlines)) for camera in calibration}
