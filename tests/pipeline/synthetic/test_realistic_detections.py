"""The realistic detector model: what it draws comes back as the profile's figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.core.skeleton import JOINTS
from pipeline.data.detector_profile import EVENTS, DetectorProfile, EventChain
from pipeline.synthetic import demo
from pipeline.synthetic.cameras import synthetic_calibration
from pipeline.synthetic.detections import DetectorNoise, detect, joints_at_video_frames
from pipeline.synthetic.realistic_detections import (
    DOUBLE,
    MISS,
    OK,
    SWAP,
    classify_hands,
    detect_realistic,
    undo_swaps,
)
from tests.pipeline.data.test_detector_profile import both_hands

SWAP_SHARE, SWAP_RUN = 0.12, 25.0
MISS_SHARE, MISS_RUN = 0.25, 40.0
DOUBLE_SHARE, DOUBLE_RUN = 0.03, 6.0


def chain(share: float, run: float, bins: int) -> EventChain:
    """A chain of stationary ``share`` and mean run ``run`` frames."""
    leave = 1.0 / run
    enter = share * leave / (1.0 - share)
    return EventChain(np.full(bins, enter), run, np.full(bins, share))


def profile_for_test(shift_px: float = 0.0) -> DetectorProfile:
    bins = 2
    return DetectorProfile(
        detector="test",
        view_angle_edges_rad=np.array([0.0, 1.0, math.pi]),
        offset_m=np.tile([0.0, 0.002, 0.006], (2, JOINTS, 1)),
        sigma_px=np.tile(np.linspace(3.0, 9.0, JOINTS), (bins, 1)),
        tail_share=np.full((bins, JOINTS), 0.05),
        tail_scale=np.full((bins, JOINTS), 4.0),
        joint_noise_frames=2.0,
        hand_shift_px=np.full(bins, shift_px),
        hand_shift_frames=15.0,
        events={
            "swap": chain(SWAP_SHARE, SWAP_RUN, bins),
            "miss": chain(MISS_SHARE, MISS_RUN, bins),
            "double": chain(DOUBLE_SHARE, DOUBLE_RUN, bins),
        },
        score_levels=np.linspace(0.0, 1.0, 3),
        score_quantiles={"correct": np.array([0.6, 0.9, 1.0]), "wrong": np.array([0.5, 0.8, 1.0])},
    )


def playing_hands(frames: int) -> np.ndarray:
    """(F, 2, 21, 3) two hands over the keys, swaying slowly (not a performance)."""
    hands = both_hands(np.random.default_rng(0)) + [0.0, 0.0, 0.03]
    t = np.arange(frames)[:, None, None, None] / 60.0
    sway = 0.05 * np.sin(2 * np.pi * 0.2 * t) * np.array([1.0, 0.3, 0.2])
    return hands[None] + sway


@pytest.fixture(scope="module")
def camera():
    return synthetic_calibration(5, (1920, 1080), seed=3).cameras[1]


@pytest.fixture(scope="module")
def long_run(camera):
    profile = profile_for_test()
    joints = playing_hands(12000)
    found = detect_realistic(joints, camera, profile, np.random.default_rng(1))
    landmarks = camera.project(profile.landmarks(joints))
    outcomes = classify_hands(found.xy, landmarks, camera.size)
    return profile, found, landmarks, outcomes


def run_lengths(state: np.ndarray) -> np.ndarray:
    padded = np.concatenate([[0], state.astype(np.int8), [0]])
    change = np.diff(padded)
    return np.nonzero(change == -1)[0] - np.nonzero(change == 1)[0]


def test_whole_hand_events_come_back(long_run):
    _, found, _, outcomes = long_run
    assert outcomes.visible.all()
    outcome = outcomes.outcome
    detected = outcome != MISS
    miss = np.mean(outcome == MISS)
    # A hand missed by the chain or pushed out by the other hand's double.
    expected_miss = MISS_SHARE + (1 - MISS_SHARE) * DOUBLE_SHARE * (1 - MISS_SHARE)
    assert miss == pytest.approx(expected_miss, rel=0.2)
    assert np.mean(outcome[detected] == SWAP) == pytest.approx(SWAP_SHARE, rel=0.3)
    assert np.mean(outcome[detected] == DOUBLE) == pytest.approx(DOUBLE_SHARE, rel=0.4)
    # The misses of the chain: not those of a hand pushed out by the other's double.
    chained = [(outcome[:, h] == MISS) & (outcome[:, 1 - h] != DOUBLE) for h in range(2)]
    runs = np.concatenate([run_lengths(state) for state in chained])
    assert np.mean(runs) == pytest.approx(MISS_RUN, rel=0.3)
    # A detected hand has all its landmarks, one score.
    present = np.isfinite(found.xy[..., 0])
    assert np.all(present.all(-1) == present.any(-1))
    scores = found.score[present.any(-1)]
    assert np.all(scores == scores[:, :1])


def test_swapped_and_doubled_hands_are_marked_as_outliers(long_run):
    _, found, _, outcomes = long_run
    for h in range(2):
        swapped = outcomes.outcome[:, h] == SWAP
        assert found.outlier[swapped, 1 - h].all()
        ok = outcomes.outcome[:, h] == OK
        assert found.outlier[ok, h].mean() < 0.05


def test_median_error_per_joint_comes_back(long_run):
    profile, found, landmarks, outcomes = long_run
    xy, _ = undo_swaps(found.xy, found.score, outcomes)
    error = np.linalg.norm(xy - landmarks, axis=-1)  # (F, 2, 21) pixels at 1920
    median = np.nanmedian(error.reshape(-1, JOINTS), axis=0)
    # The radial median of a 2D Gaussian is 1.1774 sigma; the 5% tail moves it a little.
    expected = 1.1774 * profile.sigma_px[0]
    assert np.allclose(median, expected, rtol=0.15)


def test_landmarks_lie_off_the_joints_by_the_offsets(camera):
    profile = profile_for_test()
    joints = playing_hands(50)
    quiet = DetectorProfile(
        **{
            **profile.__dict__,
            "sigma_px": np.full_like(profile.sigma_px, 1e-6),
            "tail_share": np.zeros_like(profile.tail_share),
            "events": {name: chain(1e-9, 1.0, 2) for name in EVENTS},
        }
    )
    found = detect_realistic(joints, camera, quiet, np.random.default_rng(0))
    assert np.allclose(found.xy, camera.project(profile.landmarks(joints)), atol=1e-2)
    assert not np.allclose(found.xy, camera.project(joints), atol=1.0)


def test_the_noise_model_is_still_the_old_one(tmp_path):
    calibration = synthetic_calibration(3, (640, 360), seed=2)
    joints = playing_hands(40)
    offsets = dict(zip(calibration.names, (0.0, 2.5, -3.0), strict=True))
    counts = {c: 40 + math.ceil(offsets[c]) for c in calibration.names}
    (tmp_path / "ground_truth").mkdir()
    options = demo.DemoOptions(detections="noise", noise_px=3.0, miss_rate=0.1, outlier_rate=0.05)
    demo._write_detections(
        tmp_path, options, joints, calibration, offsets, counts, np.random.default_rng(5)
    )
    written = np.load(tmp_path / "keypoints2d.npz")
    rng = np.random.default_rng(5)
    noise = DetectorNoise(noise_px=3.0, miss_rate=0.1, outlier_rate=0.05)
    for camera in calibration.cameras:
        seen = joints_at_video_frames(joints, offsets[camera.name], counts[camera.name])
        old = detect(seen, camera, noise, rng)
        assert np.array_equal(written[f"{camera.name}/xy"], old.xy, equal_nan=True)
        assert np.array_equal(written[f"{camera.name}/score"], old.score)


def test_the_realistic_model_writes_whole_hands(tmp_path):
    calibration = synthetic_calibration(3, (640, 360), seed=2)
    joints = playing_hands(200)
    offsets = dict.fromkeys(calibration.names, 0.0)
    counts = dict.fromkeys(calibration.names, 200)
    (tmp_path / "ground_truth").mkdir()
    options = demo.DemoOptions(detections="realistic")
    demo._write_detections(
        tmp_path, options, joints, calibration, offsets, counts, np.random.default_rng(5)
    )
    written = np.load(tmp_path / "keypoints2d.npz")
    for name in calibration.names:
        present = np.isfinite(written[f"{name}/xy"][..., 0])
        assert np.all(present.all(-1) == present.any(-1))
        assert present.any()
