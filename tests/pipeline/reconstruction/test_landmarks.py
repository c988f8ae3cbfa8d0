"""Landmarks to joints: the detector profile's offsets undone in frames found from the points."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pipeline.reconstruction.landmarks import landmarks_to_joints
from tests.pipeline.data.test_detector_profile import a_profile, both_hands


def hands_in_motion(frames: int, seed: int = 0) -> np.ndarray:
    """(F, 2, 21, 3) the test hands, jittered and turned a little differently in every frame."""
    rng = np.random.default_rng(seed)
    result = []
    for _ in range(frames):
        hands = both_hands(rng)
        angle = rng.uniform(-0.4, 0.4)
        turn = np.array(
            [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
        )
        result.append(hands @ turn.T + rng.normal(0, 0.05, 3))
    return np.stack(result)


def test_the_joints_come_back_from_their_landmarks():
    profile = replace(a_profile(), offset_m=np.random.default_rng(1).normal(0, 0.004, (2, 21, 3)))
    joints = hands_in_motion(50)
    landmarks = profile.landmarks(joints)
    assert np.linalg.norm(landmarks - joints, axis=-1).mean() > 0.005  # a real bias...
    back = landmarks_to_joints(landmarks, profile)
    error = np.linalg.norm(back - joints, axis=-1)
    assert error.max() < 0.5e-3  # ... undone to well under a millimetre


def test_a_joint_without_its_own_frame_moves_in_the_palms():
    profile = a_profile()
    joints = hands_in_motion(3, seed=2)
    landmarks = profile.landmarks(joints)
    landmarks[:, 1, 7] = np.nan  # the index DIP: the tip's frame is gone
    back = landmarks_to_joints(landmarks, profile)
    assert np.isnan(back[:, 1, 7]).all()
    assert np.isfinite(back[:, 1, 8]).all()
    assert np.linalg.norm(back[:, 1, 8] - joints[:, 1, 8], axis=-1).max() < 0.02
    others = np.ones(21, bool)
    others[[7, 8]] = False
    assert np.linalg.norm(back[:, 1, others] - joints[:, 1, others], axis=-1).max() < 0.5e-3
