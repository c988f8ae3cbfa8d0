"""From a detector's landmarks to the hand model's joints, with the detector's profile.

A detector's 21 landmarks are not the hand model's joints: MediaPipe Hands puts its fingertip at
the end of the finger and its other landmarks on the skin the camera sees, where the model's
joints are the centres of rotation inside the finger. Triangulated, the landmarks of every view
agree on that surface point, so the error is systematic (about 8-15 mm at some joints) and no
amount of views averages it out. The detector's profile (:mod:`pipeline.data.detector_profile`)
holds where its landmarks sit in each joint's anatomical frame (``landmark = joint + R_j @
offset_j``); this module inverts that: the frames are taken from the points themselves, first
from the landmarks, then from the joints so found (:data:`FRAME_PASSES`), which converges
where the offsets are small beside the bones they turn with (each pass shrinks the error by
about offset / bone length: a few passes for offsets of a centimetre on bones of 2-4 cm).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pipeline.core.piano import key_target_point
from pipeline.core.skeleton import FINGERTIPS
from pipeline.data.detector_profile import PALM_FRAME_JOINTS, DetectorProfile, joint_frames

#: Passes of taking the frames from the current joints: offsets of up to 1.1 cm on bones of
#: 2.5 cm come within 0.2 mm in 8 (tests/pipeline/reconstruction/test_landmarks.py).
FRAME_PASSES = 8


def landmarks_to_joints(
    landmarks: NDArray, profile: DetectorProfile, pressing: NDArray[np.bool_] | None = None
) -> NDArray[np.float32]:
    """The joints whose landmarks, as ``profile`` places them, are ``landmarks``.

    Parameters
    ----------
    landmarks
        ``(..., 2, 21, 3)`` metres, left hand then right; NaN where not triangulated.
    profile
        Its ``offset_m`` (2, 21, 3) in each joint's (along, thumbward, dorsal) frame, and its
        fingertips' ``pressing_offsets`` (2, 5, 3).
    pressing
        ``(..., 2, 5)`` the fingertips pressing a key (:func:`pressing_fingertips`), which take
        the pressing offsets; ``None``: none.

    Returns
    -------
    ``(..., 2, 21, 3)`` float32 metres. A joint whose own frame cannot be formed (its parent, or
    a palm joint the frame needs, is missing) is moved in the palm's frame; with no palm frame
    either it is left where its landmark is.
    """
    points = np.asarray(landmarks, dtype=np.float64)
    offset = np.array(np.broadcast_to(profile.offset_m, points.shape))
    if pressing is not None:
        tips = offset[..., list(FINGERTIPS), :]
        offset[..., list(FINGERTIPS), :] = np.where(
            pressing[..., None], profile.pressing_offsets, tips
        )
    joints = points
    for _ in range(FRAME_PASSES):
        frames = _frames_with_fallback(joints)
        shift = np.einsum("...ab,...b->...a", frames, offset)
        joints = points - np.nan_to_num(shift)
    return joints.astype(np.float32)


def _frames_with_fallback(joints: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 2, 21, 3, 3) each joint's frame, the palm's where its own is missing."""
    with np.errstate(invalid="ignore"):
        frames = joint_frames(joints)
    palm = frames[..., PALM_FRAME_JOINTS[0] : PALM_FRAME_JOINTS[0] + 1, :, :]
    missing = np.isnan(frames).any(axis=(-2, -1), keepdims=True)
    return np.where(missing, palm, frames)


#: A held key is pressed by the fingertip nearest its target point across the keyboard, when
#: within this (metres): farther, the hand that plays it was not seen there.
PRESS_REACH_M = 0.04


def pressing_fingertips(landmarks: NDArray, held: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``(F, 2, 5)`` which fingertips press a key: for every key the MIDI holds in a frame
    (``held``, (F, 88)), the fingertip landmark (of ``landmarks`` (F, 2, 21, 3)) nearest its
    target point in the keyboard's plane, within :data:`PRESS_REACH_M`."""
    frames = min(len(landmarks), len(held))
    tips = np.asarray(landmarks, dtype=np.float64)[:frames, :, list(FINGERTIPS), :2]
    tips = tips.reshape(frames, -1, 2)  # (F, 10, 2)
    targets = key_target_point(np.arange(held.shape[1]))[:, :2]  # (88, 2)
    result = np.zeros((len(landmarks), 2 * len(FINGERTIPS)), dtype=bool)
    frame, key = np.nonzero(held[:frames])
    if frame.size == 0:
        return result.reshape(len(landmarks), 2, len(FINGERTIPS))
    with np.errstate(invalid="ignore"):
        gap = np.linalg.norm(tips[frame] - targets[key][:, None], axis=-1)  # (n, 10)
    gap = np.where(np.isnan(gap), np.inf, gap)
    nearest = gap.argmin(axis=1)
    close = gap[np.arange(len(frame)), nearest] <= PRESS_REACH_M
    result[frame[close], nearest[close]] = True
    return result.reshape(len(landmarks), 2, len(FINGERTIPS))
