"""Landmarks to joints: the detector profile's offsets undone in frames found from the points."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pipeline.data.detector_profile import joint_frames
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


def test_pressing_fingertips_take_the_pressing_offsets():
    from pipeline.core.piano import key_target_point
    from pipeline.reconstruction.landmarks import pressing_fingertips

    profile = replace(a_profile(), pressing_offset_m=np.full((2, 5, 3), [-0.02, 0.0, 0.01]))
    joints = hands_in_motion(2, seed=3)
    key = 40
    joints[:, 1, 8, :2] = key_target_point(key)[:2]  # the right index fingertip on the key
    held = np.zeros((2, 88), dtype=bool)
    held[0, key] = True  # held in the first frame only
    pressing = pressing_fingertips(joints, held)
    assert pressing[0, 1, 1] and pressing.sum() == 1
    landmarks = profile.landmarks(joints)
    frames = joint_frames(joints)
    landmarks[0, 1, 8] = joints[0, 1, 8] + frames[0, 1, 8] @ profile.pressing_offset_m[1, 1]
    back = landmarks_to_joints(landmarks, profile, pressing)
    np.testing.assert_allclose(back, joints, atol=0.5e-3)


def test_a_held_key_out_of_every_fingertips_reach_presses_none():
    from pipeline.reconstruction.landmarks import PRESS_REACH_M, pressing_fingertips

    joints = hands_in_motion(1, seed=4)
    joints[..., 1] += 0.2 + PRESS_REACH_M  # behind the keys, out of reach of every target
    held = np.ones((1, 88), dtype=bool)
    assert not pressing_fingertips(joints, held).any()
