"""2D detections shaped like a good off-the-shelf hand keypoint detector's on 4K footage.

From the true joints, each camera's view gets:

- the joint projected at the instant its frame shows (cameras start at fractional offsets);
- Gaussian noise of ``noise_px`` (at 1920 px width, scaled to the image), larger at fingertips,
  plus a per-hand shift shared by its joints (detectors err per crop, not per joint);
- occlusion from the geometry: a joint behind a bone of either hand (capsules around the bones)
  or below the keys' surface seen through neighbouring keys is missed, or detected with a larger
  error and a low score;
- random misses (``miss_rate``) and gross outliers (``outlier_rate``): a wrong place, the same
  joint of a neighbouring finger, or of the other hand (a left/right swap), marked as outliers,
  each at least 6 sigmas of its joint's occluded noise from the truth;
- a score that falls with the error, as real detectors' confidences do, except that outliers are
  often confident too (half of them score like good detections).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipeline.core.skeleton import BONES as SKELETON_BONES
from pipeline.data.calibration import Camera

#: The capsules that occlude: the 20 bones, then across the knuckles (parent, child).
BONES = np.array([*SKELETON_BONES, (5, 9), (9, 13), (13, 17)])
#: Each capsule's radius, metres.
BONE_RADIUS = np.array(
    [0.012, 0.010, 0.009, 0.008]  # thumb
    + [0.014, 0.009, 0.008, 0.007] * 3  # index, middle, ring
    + [0.014, 0.008, 0.007, 0.006]  # little
    + [0.012] * 3  # knuckles
)
# How much noisier each joint is than the wrist: fingertips are the hardest.
JOINT_NOISE = np.array([1.0] + [0.9, 1.0, 1.1, 1.35] * 5)
#: A planted outlier lies at least this many sigmas of its joint's occluded noise from the truth.
GROSS_ERROR_SIGMAS = 6.0
NEIGHBOUR_FINGER = {0: (1,), 1: (0, 2), 2: (1, 3), 3: (2, 4), 4: (3,)}


@dataclass(frozen=True)
class DetectorNoise:
    """The detector's error model; pixel figures are at 1920 px image width."""

    noise_px: float = 2.0
    miss_rate: float = 0.05
    outlier_rate: float = 0.03
    hand_shift_share: float = 0.35
    occluded_noise: float = 3.0
    occluded_miss: float = 0.45
    # A random outlier lies between the nearest a gross error may (at least ``outlier_min_px``)
    # and that plus ``outlier_max_px - outlier_min_px``.
    outlier_min_px: float = 18.0
    outlier_max_px: float = 90.0


@dataclass(frozen=True)
class CameraDetections:
    """One camera's detections on its own video frames.

    Attributes
    ----------
    xy
        (F_c, 2, 21, 2) float32 pixels in the distorted image; NaN where nothing was detected.
    score
        (F_c, 2, 21) float32 in [0, 1]; 0 where nothing was detected.
    outlier
        (F_c, 2, 21) bool: detections corrupted on purpose.
    occluded
        (F_c, 2, 21) bool: joints hidden by a hand or the keys.
    """

    xy: NDArray[np.float32]
    score: NDArray[np.float32]
    outlier: NDArray[np.bool_]
    occluded: NDArray[np.bool_]


def joints_at_video_frames(joints: NDArray, offset_frames: float, frame_count: int) -> NDArray:
    """(F_c, 2, 21, 3) the true joints that each frame of a camera shows.

    Video frame ``j`` shows common frame ``j - offset`` (the contract's timeline); the motion is
    interpolated linearly between common frames and held beyond its ends.
    """
    common = np.arange(frame_count) - offset_frames
    common = np.clip(common, 0, len(joints) - 1)
    lo = np.floor(common).astype(np.int64)
    hi = np.minimum(lo + 1, len(joints) - 1)
    w = (common - lo)[:, None, None, None]
    return joints[lo] * (1 - w) + joints[hi] * w


def detect(
    joints: NDArray,
    camera: Camera,
    noise: DetectorNoise,
    rng: np.random.Generator,
) -> CameraDetections:
    """Synthetic detections of ``joints`` (F_c, 2, 21, 3) as seen by ``camera``."""
    width, height = camera.size
    sigma = noise.noise_px * width / 1920.0
    true_xy = camera.project(joints)
    occluded = occlusion(joints, camera.center)
    xy = true_xy + _detector_error(joints.shape[:3], sigma, occluded, noise, rng)
    missed = _misses(occluded, noise, rng)
    xy, outlier = _plant_outliers(xy, true_xy, missed, sigma, noise, rng, width)
    outside = ~_inside(xy, width, height) | ~np.all(np.isfinite(true_xy), axis=-1)
    missed |= outside
    outlier &= ~missed
    score = _scores(xy, true_xy, sigma, occluded, outlier, rng)
    xy[missed] = np.nan
    score[missed] = 0.0
    return CameraDetections(
        xy=xy.astype(np.float32),
        score=score.astype(np.float32),
        outlier=outlier,
        occluded=occluded,
    )


def occlusion(joints: NDArray, camera_centre: NDArray) -> NDArray[np.bool_]:
    """(F, 2, 21) True where the line of sight to a joint is blocked by a hand or the keys."""
    return _hidden_by_hands(joints, camera_centre) | _hidden_by_keys(joints, camera_centre)


def _hidden_by_hands(joints, centre) -> NDArray[np.bool_]:
    frames = joints.shape[0]
    points = joints.reshape(frames, 42, 3)
    starts = joints[:, :, BONES[:, 0]].reshape(frames, -1, 3)  # (F, 2B, 3)
    ends = joints[:, :, BONES[:, 1]].reshape(frames, -1, 3)
    radius = np.tile(BONE_RADIUS, 2)
    # The line of sight stops short of the joint so that its own bones do not hide it.
    sight = points - centre
    length = np.linalg.norm(sight, axis=-1, keepdims=True)
    stop = points - sight / np.maximum(length, 1e-9) * 0.015
    dist = segment_distance(
        np.broadcast_to(centre, stop.shape)[:, :, None],
        stop[:, :, None],
        starts[:, None],
        ends[:, None],
    )  # (F, 42, 2B)
    own = _own_bones()
    blocked = (dist < radius) & ~own
    return np.any(blocked, axis=-1).reshape(frames, 2, 21)


def _own_bones() -> NDArray[np.bool_]:
    """(42, 2B) True where a bone touches the joint (it cannot hide it)."""
    own = np.zeros((42, 2 * len(BONES)), dtype=bool)
    for hand in range(2):
        for b, (parent, child) in enumerate(BONES):
            for joint in (parent, child):
                own[hand * 21 + joint, hand * len(BONES) + b] = True
    return own


def _hidden_by_keys(joints, centre) -> NDArray[np.bool_]:
    """A joint below the white keys' tops is hidden when its line of sight passes over keys."""
    below = joints[..., 2] < -0.002
    sight = joints - centre
    # Where the line of sight crosses the plane z = 0, and how far that is from the joint.
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (0.0 - centre[2]) / sight[..., 2]
    crossing = centre + s[..., None] * sight
    reach = np.linalg.norm((crossing - joints)[..., :2], axis=-1)
    on_keys = (crossing[..., 1] > 0.0) & (crossing[..., 1] < 0.15)
    return below & on_keys & (reach > 0.012)


def segment_distance(p0, p1, q0, q1) -> NDArray[np.float64]:
    """Smallest distance between segments ``p0-p1`` and ``q0-q1`` (broadcast over ``(..., 3)``)."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = np.sum(d1 * d1, axis=-1)
    e = np.sum(d2 * d2, axis=-1)
    f = np.sum(d2 * r, axis=-1)
    c = np.sum(d1 * r, axis=-1)
    b = np.sum(d1 * d2, axis=-1)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-12, np.clip((b * f - c * e) / denom, 0, 1), 0.0)
        t = np.where(e > 1e-12, (b * s + f) / e, 0.0)
        s = np.where(t < 0, np.where(a > 1e-12, np.clip(-c / a, 0, 1), 0.0), s)
        s = np.where(t > 1, np.where(a > 1e-12, np.clip((b - c) / a, 0, 1), 0.0), s)
    t = np.clip(t, 0, 1)
    closest_p = p0 + s[..., None] * d1
    closest_q = q0 + t[..., None] * d2
    return np.linalg.norm(closest_p - closest_q, axis=-1)


def _detector_error(shape, sigma, occluded, noise: DetectorNoise, rng) -> NDArray[np.float64]:
    """(F, 2, 21, 2) pixel error: per-joint noise plus a shift shared by each hand."""
    share = noise.hand_shift_share
    per_joint = rng.normal(0.0, 1.0, (*shape, 2)) * JOINT_NOISE[:, None] * np.sqrt(1 - share**2)
    per_hand = rng.normal(0.0, 1.0, (shape[0], shape[1], 1, 2)) * share
    scale = np.where(occluded, noise.occluded_noise, 1.0)[..., None]
    return sigma * scale * (per_joint + per_hand)


def _misses(occluded, noise: DetectorNoise, rng) -> NDArray[np.bool_]:
    chance = np.where(occluded, noise.occluded_miss, noise.miss_rate)
    return rng.random(occluded.shape) < chance


def _plant_outliers(xy, true_xy, missed, sigma, noise: DetectorNoise, rng, width):
    """Replace a share of the detections by gross errors of three kinds.

    A gross error lies at least :data:`GROSS_ERROR_SIGMAS` standard deviations of its joint's
    noise from the truth, counting the larger noise of an occluded view (``sigma`` is the
    unoccluded noise at the image's width, pixels). Nearer, it would be a displacement that the
    noise of a detection with the same score could have made: nothing could tell it apart.
    """
    widest_sigma = sigma * noise.occluded_noise * JOINT_NOISE
    xy = xy.copy()
    outlier = (rng.random(missed.shape) < noise.outlier_rate) & ~missed
    frames, hands, joints = np.nonzero(outlier)
    kind = rng.choice(3, size=len(frames), p=[0.4, 0.4, 0.2])
    scale = width / 1920.0
    for i, (f, h, j) in enumerate(zip(frames, hands, joints, strict=True)):
        nearest = max(noise.outlier_min_px * scale, GROSS_ERROR_SIGMAS * widest_sigma[j])
        replacement = _outlier_position(kind[i], f, h, j, true_xy, nearest, noise, scale, rng)
        xy[f, h, j] = replacement
    return xy, outlier


def _outlier_position(kind, f, h, j, true_xy, nearest, noise: DetectorNoise, scale, rng):
    """A gross error at least ``nearest`` pixels from the truth: another joint's place
    (neighbouring finger, other hand) or a random one."""
    truth = true_xy[f, h, j]
    candidates = []
    if kind == 0 and j > 0:
        finger, phalanx = divmod(j - 1, 4)
        candidates = [1 + 4 * n + phalanx for n in NEIGHBOUR_FINGER[finger]]
        candidates = [true_xy[f, h, c] for c in candidates]
    elif kind == 2:
        candidates = [true_xy[f, 1 - h, j]]
    far = [c for c in candidates if np.linalg.norm(c - truth) > nearest]
    if far:
        # The other joint as a detector would place it: with the unoccluded noise.
        return far[rng.integers(len(far))] + rng.normal(0.0, noise.noise_px * scale, 2)
    angle = rng.uniform(0, 2 * np.pi)
    span = (noise.outlier_max_px - noise.outlier_min_px) * scale
    radius = rng.uniform(nearest, nearest + span)
    return truth + radius * np.array([np.cos(angle), np.sin(angle)])


def _inside(xy, width, height) -> NDArray[np.bool_]:
    x, y = xy[..., 0], xy[..., 1]
    with np.errstate(invalid="ignore"):
        return (x >= 0) & (x < width) & (y >= 0) & (y < height)


def _scores(xy, true_xy, sigma, occluded, outlier, rng) -> NDArray[np.float64]:
    """Confidence that falls with the error; occluded joints score low, outliers often high."""
    error = np.linalg.norm(xy - true_xy, axis=-1) / max(sigma, 1e-6)
    score = 0.97 - 0.045 * np.minimum(error, 12.0) + rng.normal(0.0, 0.03, error.shape)
    score = np.where(occluded, rng.uniform(0.15, 0.6, error.shape), score)
    confident = rng.random(error.shape) < 0.5
    outlier_score = np.where(
        confident, rng.uniform(0.75, 0.97, error.shape), rng.uniform(0.1, 0.6, error.shape)
    )
    score = np.where(outlier, outlier_score, score)
    return np.clip(score, 0.01, 1.0)
