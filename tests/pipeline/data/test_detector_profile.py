"""Detector profiles: the joints' anatomical frames, and the profile file."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.errors import InputError
from pipeline.data.detector_profile import (
    EVENTS,
    DetectorProfile,
    EventChain,
    builtin_profile,
    joint_frames,
    read_profile,
    view_angles,
    write_profile,
)


def right_hand(rng: np.random.Generator | None = None) -> np.ndarray:
    """(21, 3) a right hand palm down, fingers along +y, the thumb towards -x, a little curled."""
    joints = np.zeros((21, 3))
    for finger in range(5):
        base = np.array([(2 - finger) * -0.02, 0.08 if finger else 0.02, 0.0])
        if finger == 0:
            base = np.array([-0.025, 0.02, -0.005])
        for phalanx in range(4):
            curl = 0.3 * phalanx
            step = 0.025 * np.array([0.0, math.cos(curl), -math.sin(curl)])
            joints[1 + 4 * finger + phalanx] = base + phalanx * step
    joints[1:5] -= [0.01, 0.0, 0.0]  # the thumb further out
    if rng is not None:
        joints += rng.normal(0.0, 0.003, joints.shape)
    return joints


def both_hands(rng: np.random.Generator | None = None) -> np.ndarray:
    """(2, 21, 3) the left hand as the right's mirror image across x = 0."""
    right = right_hand(rng) + [0.15, 0.0, 0.0]
    left = right * [-1.0, 1.0, 1.0]
    return np.stack([left, right])


def test_frames_are_orthonormal_with_the_sides_handedness():
    frames = joint_frames(both_hands(np.random.default_rng(0)))
    assert frames.shape == (2, 21, 3, 3)
    gram = np.einsum("hjab,hjac->hjbc", frames, frames)
    assert np.allclose(gram, np.eye(3), atol=1e-12)
    det = np.linalg.det(frames)
    assert np.allclose(det[1], 1.0) and np.allclose(det[0], -1.0)


def test_frames_point_along_thumbward_and_out_of_the_back():
    frames = joint_frames(both_hands())
    dorsal = frames[..., 2]
    assert np.all(dorsal[:, 0, 2] > 0.99)  # palm down: the back faces up
    assert np.all(np.einsum("hja,ha->hj", dorsal, dorsal[:, 0]) > 0.1)  # curled, still dorsal
    # The palm's thumbward axis: -x on the right hand, +x on the left.
    assert frames[1, 0, 0, 1] < -0.9 and frames[0, 0, 0, 1] > 0.9
    # A finger's along axis runs from its parent to it.
    assert np.all(frames[:, 6, 1, 0] > 0.9)


def test_frames_mirror_between_hands():
    hands = both_hands(np.random.default_rng(1))
    frames = joint_frames(hands)
    mirror = np.diag([-1.0, 1.0, 1.0])
    assert np.allclose(mirror @ frames[1], frames[0], atol=1e-12)


def test_frames_turn_with_a_rigid_motion():
    hands = both_hands(np.random.default_rng(2))
    q = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    moved = hands @ q.T + [0.4, -0.2, 1.0]
    assert np.allclose(joint_frames(moved), q @ joint_frames(hands), atol=1e-12)


def test_frames_of_nan_joints_are_nan_without_warnings():
    hands = np.stack([both_hands(), both_hands()])
    hands[0, 1, 9] = np.nan  # the right palm's frame needs the middle knuckle
    hands[1, 0] = 0.0  # every joint at one place: no direction at all
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        frames = joint_frames(hands)
        angles = view_angles(hands, np.array([0.0, -0.5, 0.6]))
    assert np.all(np.isnan(frames[0, 1])) and np.all(np.isnan(frames[1, 0]))
    assert np.all(np.isfinite(frames[0, 0])) and np.all(np.isfinite(frames[1, 1]))
    assert np.isnan(angles[0, 1]) and np.isfinite(angles[0, 0])


def test_view_angle_is_zero_above_the_back_of_the_hand():
    hands = both_hands()
    above = hands[1, 0] + [0.0, 0.0, 1.0]
    assert view_angles(hands, above)[1] < math.radians(10)
    below = hands[1, 0] - [0.0, 0.0, 1.0]
    assert view_angles(hands, below)[1] > math.radians(170)


def a_profile(bins: int = 3) -> DetectorProfile:
    rng = np.random.default_rng(0)
    chain = EventChain(enter=np.full(bins, 0.01), mean_run_frames=12.0, share=np.full(bins, 0.1))
    return DetectorProfile(
        detector="test",
        view_angle_edges_rad=np.linspace(0.0, math.pi, bins + 1),
        offset_m=rng.normal(0.0, 0.005, (2, 21, 3)),
        sigma_px=np.full((bins, 21), 4.0),
        tail_share=np.full((bins, 21), 0.1),
        tail_scale=np.full((bins, 21), 5.0),
        joint_noise_frames=3.0,
        hand_shift_px=np.full(bins, 2.0),
        hand_shift_frames=10.0,
        events=dict.fromkeys(EVENTS, chain),
        score_levels=np.linspace(0.0, 1.0, 5),
        score_quantiles={"correct": np.linspace(0.5, 1.0, 5), "wrong": np.linspace(0.4, 1.0, 5)},
        measured_on={"sessions": ["a"]},
    )


def test_profile_round_trips(tmp_path):
    profile = a_profile()
    write_profile(tmp_path / "p.json", profile)
    back = read_profile(tmp_path / "p.json")
    assert back.detector == "test" and back.bins == 3
    assert np.allclose(back.offset_m, profile.offset_m, atol=1e-6)
    assert np.allclose(back.sigma_px, profile.sigma_px)
    assert back.events["swap"].mean_run_frames == 12.0
    assert back.measured_on == {"sessions": ["a"]}


@pytest.mark.parametrize(
    "spoil",
    [
        lambda d: "not json {",
        lambda d: json.dumps({**d, "format": "other"}),
        lambda d: json.dumps({**d, "sigma_px": [[1.0]]}),
        lambda d: json.dumps({k: v for k, v in d.items() if k != "offset_m"}),
        lambda d: json.dumps({**d, "tail_share": [[2.0] * 21] * 3}),
        lambda d: json.dumps({**d, "events": {"swap": 1}}),
        lambda d: json.dumps({**d, "detector": 3}),
    ],
)
def test_a_corrupt_profile_is_refused_in_one_line(tmp_path, spoil):
    path = tmp_path / "p.json"
    write_profile(path, a_profile())
    path.write_text(spoil(json.loads(path.read_text())))
    with pytest.raises(InputError) as error:
        read_profile(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)


def test_view_angle_bins_take_nan_to_the_last():
    profile = a_profile(bins=3)
    assert profile.angle_bin(np.array([0.0, 1.1, 2.2, math.pi, np.nan])).tolist() == [0, 1, 2, 2, 2]


def test_landmarks_are_the_joints_moved_by_the_offsets_in_their_frames():
    profile = a_profile()
    hands = both_hands(np.random.default_rng(3))
    moved = profile.landmarks(hands)
    local = np.einsum("hjba,hjb->hja", joint_frames(hands), moved - hands)
    assert np.allclose(local, profile.offset_m, atol=1e-12)


def test_the_builtin_profile_reads():
    profile = builtin_profile()
    assert profile.detector == "mediapipe_hands"
    assert profile.bins >= 2


def test_pressing_offsets_round_trip_and_default_to_the_tips(tmp_path):
    from dataclasses import replace

    profile = a_profile()
    np.testing.assert_array_equal(profile.pressing_offsets, profile.offset_m[:, [4, 8, 12, 16, 20]])
    pressing = np.full((2, 5, 3), 0.01)
    write_profile(tmp_path / "p.json", replace(profile, pressing_offset_m=pressing))
    np.testing.assert_allclose(read_profile(tmp_path / "p.json").pressing_offsets, pressing)
