"""The synthetic detector: noise, occlusion, misses, outliers and scores like a real one's."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.synthetic.cameras import synthetic_calibration
from pipeline.synthetic.detections import (
    GROSS_ERROR_SIGMAS,
    JOINT_NOISE,
    DetectorNoise,
    detect,
    joints_at_video_frames,
    occlusion,
    segment_distance,
)


def hands_over_keys(frames: int = 300, seed: int = 0) -> np.ndarray:
    """(F, 2, 21, 3) two flat-ish hands drifting over the keys (not a performance)."""
    rng = np.random.default_rng(seed)
    base = np.zeros((21, 3))
    for finger in range(5):
        for phalanx in range(4):
            base[1 + 4 * finger + phalanx] = [(finger - 2) * 0.02, 0.04 + 0.025 * phalanx, 0.05]
    drift = np.cumsum(rng.normal(0, 0.002, (frames, 2, 1, 3)), axis=0)
    left = base + [-0.2, -0.05, 0.0]
    right = base + [0.2, -0.05, 0.0]
    return np.stack([left, right])[None] + drift


@pytest.fixture(scope="module")
def camera():
    return synthetic_calibration(5, (1920, 1080), seed=3).cameras[0]


def test_clean_detections_err_as_much_as_the_noise(camera):
    joints = hands_over_keys()
    noise = DetectorNoise(noise_px=2.0, miss_rate=0.0, outlier_rate=0.0)
    found = detect(joints, camera, noise, np.random.default_rng(0))
    error = np.linalg.norm(found.xy - camera.project(joints), axis=-1)
    visible = ~found.occluded & np.isfinite(error)
    # Per axis sigma of 2 px (more at fingertips): the radial error's median is about 1.18 sigma.
    assert 1.8 < np.median(error[visible]) < 3.6
    assert not found.outlier.any()


def test_noise_scales_with_the_image_width(camera):
    joints = hands_over_keys()
    small = synthetic_calibration(5, (640, 360), seed=3).cameras[0]
    noise = DetectorNoise(noise_px=2.0, miss_rate=0.0, outlier_rate=0.0)
    big_err = np.nanmedian(
        np.linalg.norm(
            detect(joints, camera, noise, np.random.default_rng(0)).xy - camera.project(joints),
            axis=-1,
        )
    )
    small_err = np.nanmedian(
        np.linalg.norm(
            detect(joints, small, noise, np.random.default_rng(0)).xy - small.project(joints),
            axis=-1,
        )
    )
    assert small_err == pytest.approx(big_err / 3, rel=0.15)


def test_misses_and_outliers_follow_their_rates(camera):
    joints = hands_over_keys(1000)
    noise = DetectorNoise(noise_px=2.0, miss_rate=0.05, outlier_rate=0.08)
    found = detect(joints, camera, noise, np.random.default_rng(1))
    visible = ~found.occluded
    missed = np.isnan(found.xy[..., 0])
    assert 0.03 < missed[visible].mean() < 0.08
    assert 0.06 < found.outlier.mean() < 0.10
    error = np.linalg.norm(found.xy - camera.project(joints), axis=-1)
    assert np.median(error[found.outlier]) > 12 * 2.0
    assert np.all(found.score[missed] == 0)


@pytest.mark.parametrize("noise_px", [2.0, 4.0])
def test_every_outlier_is_a_gross_error(camera, noise_px):
    # An outlier within the noise an occluded detection of its joint can have would be a draw of
    # that noise, not a gross error: each lies 6 of those sigmas out (less the noise of the other
    # joint it may have been taken for).
    joints = hands_over_keys(1000)
    noise = DetectorNoise(noise_px=noise_px, miss_rate=0.0, outlier_rate=0.08)
    found = detect(joints, camera, noise, np.random.default_rng(5))
    error = np.linalg.norm(found.xy - camera.project(joints), axis=-1)
    widest = noise_px * noise.occluded_noise * JOINT_NOISE
    nearest = np.broadcast_to(GROSS_ERROR_SIGMAS * widest, error.shape)[found.outlier]
    assert np.all(error[found.outlier] > nearest - 4 * noise_px)
    assert np.mean(error[found.outlier] > nearest) > 0.95


def test_scores_fall_with_error_but_many_outliers_score_high(camera):
    joints = hands_over_keys(1000)
    found = detect(joints, camera, DetectorNoise(outlier_rate=0.05), np.random.default_rng(2))
    error = np.linalg.norm(found.xy - camera.project(joints), axis=-1)
    good = np.isfinite(error) & ~found.outlier & ~found.occluded
    assert np.corrcoef(error[good], found.score[good])[0, 1] < -0.3
    confident = found.score[found.outlier] > 0.75
    assert 0.3 < confident.mean() < 0.7


def test_a_joint_behind_a_bone_is_occluded():
    joints = hands_over_keys(1).copy()
    above = np.array([0.0, 0.0, 1.5])
    assert not occlusion(joints, above).any()  # flat hands seen from above hide nothing
    # Tuck the left pinky tip under the middle finger.
    joints[0, 0, 20] = joints[0, 0, 10] - [0.0, 0.0, 0.03]
    hidden = occlusion(joints, above)
    assert hidden[0, 0, 20]
    assert hidden.sum() == 1


def test_video_frames_interpolate_the_motion_at_their_offset():
    joints = np.arange(10.0)[:, None, None, None] * np.ones((10, 2, 21, 3))
    seen = joints_at_video_frames(joints, offset_frames=2.5, frame_count=8)
    # Video frame j shows common frame j - 2.5 (held at the ends).
    assert seen[:, 0, 0, 0].tolist() == [0.0, 0.0, 0.0, 0.5, 1.5, 2.5, 3.5, 4.5]


def test_segment_distance_matches_brute_force():
    rng = np.random.default_rng(4)
    p0, p1, q0, q1 = rng.normal(size=(4, 200, 3))
    fast = segment_distance(p0, p1, q0, q1)
    s = np.linspace(0, 1, 201)
    a = p0[:, None] + s[None, :, None] * (p1 - p0)[:, None]
    b = q0[:, None] + s[None, :, None] * (q1 - q0)[:, None]
    brute = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=-1).min(axis=(1, 2))
    assert np.all(fast <= brute + 1e-12)
    assert np.allclose(fast, brute, atol=5e-3)
