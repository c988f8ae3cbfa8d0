"""2D detections as a real hand detector makes them, drawn from a measured detector profile.

Where :mod:`pipeline.synthetic.detections` adds noise to the true joints, this model reproduces
what MediaPipe Hands does on our renders (:mod:`pipeline.data.detector_profile`; the figures in
docs/synthetic.md, "Detections"):

- the landmarks are not the joints: each sits at the joint plus a measured offset in the joint's
  anatomical frame (mostly towards the wrist and out of the back of the hand);
- around that place, per joint and view angle, a Gaussian core with a heavy tail (a joint's
  error and its membership of the tail both correlated over frames), plus a shift shared by the
  hand's landmarks, correlated over frames;
- whole-hand events as two-state Markov chains over each camera's frames: a hand missed, a hand
  given the other hand's label (swapped), a hand detected under both labels (doubled: the other
  hand is then not reported);
- one score per hand (every joint of it the same, as the detector's hand presence), drawn from
  the measured distribution of correct or of wrong hands;
- a detected hand has all 21 landmarks, as the detector gives them, hidden or not.

:func:`classify_hands` sorts any detections (real or drawn) into these events against the true
hands; the profile's calibration and its tests use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr, ndtri

from pipeline.core.skeleton import HANDS, JOINTS
from pipeline.data.calibration import Camera
from pipeline.data.detector_profile import REFERENCE_WIDTH_PX, DetectorProfile, view_angles
from pipeline.synthetic.detections import CameraDetections

#: A detected hand belongs to the true hand whose projection lies nearest, if its landmarks lie
#: within this share of that hand's projected palm length (wrist to middle knuckle), median.
MATCH_PALM_SHARE = 1.0
#: The outcome of a true hand in a camera frame (:func:`classify_hands`).
OK, SWAP, DOUBLE, MISS = 0, 1, 2, 3
#: An error this many core sigmas from the biased landmark marks a joint as an outlier.
OUTLIER_SIGMAS = 6.0


@dataclass(frozen=True)
class HandEvents:
    """``(F_c, 2)`` bool per camera frame and true hand: which whole-hand event it is in."""

    swap: NDArray[np.bool_]
    miss: NDArray[np.bool_]
    double: NDArray[np.bool_]


def detect_realistic(
    joints: NDArray[np.floating],
    camera: Camera,
    profile: DetectorProfile,
    rng: np.random.Generator,
) -> CameraDetections:
    """Detections of ``joints`` ``(F_c, 2, 21, 3)`` (metres, the frames the camera shows).

    Returns the camera's :class:`CameraDetections`; its ``outlier`` marks the joints of swapped
    and doubled hands and the tail draws beyond :data:`OUTLIER_SIGMAS` core sigmas. Its
    ``occluded`` is all False: the detector places hidden joints like the others, and what
    hiding costs is in the measured figures per view angle (the geometric test of
    :func:`~pipeline.synthetic.detections.occlusion` would cost more than the rest together).
    """
    frames = len(joints)
    width, height = camera.size
    landmarks = camera.project(profile.landmarks(joints))  # (F, 2, 21, 2)
    bins = profile.angle_bin(view_angles(joints, camera.center))  # (F, 2)
    hands_xy, far = _placed(landmarks, bins, profile, width / REFERENCE_WIDTH_PX, rng)
    # A hand whose wrist is out of the picture is not found (its crop would be empty).
    outside = ~_inside(landmarks[:, :, 0], width, height)
    events = draw_events(bins, profile, rng, absent=outside)
    scores, rank = _hand_scores(events, profile, rng)
    xy, score, source = _label(hands_xy, scores, rank, events, rng)
    return CameraDetections(
        xy=xy.astype(np.float32),
        score=score.astype(np.float32),
        outlier=_outliers(source, far),
        occluded=np.zeros((frames, HANDS, JOINTS), bool),
    )


def _placed(landmarks, bins, profile: DetectorProfile, scale: float, rng):
    """Each true hand's detected landmarks ``(F, 2, 21, 2)`` pixels, and ``(F, 2, 21)`` where
    a tail draw lies beyond :data:`OUTLIER_SIGMAS` core sigmas; ``scale`` is the image width
    over :data:`REFERENCE_WIDTH_PX`."""
    frames = len(landmarks)
    sigma = profile.sigma_px[bins] * scale  # (F, 2, 21)
    core = _ar1(rng, (frames, HANDS, JOINTS, 2), profile.joint_noise_frames)
    # A joint stays in the tail for a while, as its core error stays put: the detector errs the
    # same way on similar frames (a persistent thumb misplacement, not a flicker).
    tail_level = _ar1(rng, (frames, HANDS, JOINTS), profile.joint_noise_frames)
    tail = tail_level < ndtri(np.clip(profile.tail_share[bins], 1e-12, 1 - 1e-12))
    spread = np.where(tail, profile.tail_scale[bins], 1.0) * sigma
    shift = _ar1(rng, (frames, HANDS, 1, 2), profile.hand_shift_frames)
    shift = shift * (profile.hand_shift_px[bins] * scale)[..., None, None]
    far = tail & (profile.tail_scale[bins] * np.abs(core).max(-1) > OUTLIER_SIGMAS)
    return landmarks + core * spread[..., None] + shift, far


def _outliers(source: NDArray[np.int64], far: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``(F, 2, 21)`` per label: the other hand's landmarks, or a far tail draw of its own."""
    found = source >= 0
    wrong = found & (source != np.arange(HANDS))
    kept_far = np.take_along_axis(far, np.maximum(source, 0)[..., None], axis=1)
    return wrong[..., None] | (kept_far & found[..., None])


def draw_events(
    bins: NDArray[np.int64],
    profile: DetectorProfile,
    rng: np.random.Generator,
    absent: NDArray[np.bool_] | None = None,
) -> HandEvents:
    """Each hand's swap, miss and double chains over the frames.

    ``bins`` ``(F, 2)`` the hands' view-angle bins; ``absent`` ``(F, 2)`` hands that cannot be
    found at all (missed whatever the chain says).
    """
    states = {}
    for name, chain in profile.events.items():
        enter = chain.enter[bins]
        states[name] = _markov(enter, chain.leave, rng)
    miss = states["miss"] if absent is None else states["miss"] | absent
    double = states["double"] & ~miss
    # One hand doubled at a time: both doubled would leave no hand reported under its own label.
    double[:, 1] &= ~double[:, 0]
    swap = states["swap"] & ~miss & ~double
    return HandEvents(swap=swap, miss=miss, double=double)


def _markov(enter: NDArray[np.float64], leave: float, rng) -> NDArray[np.bool_]:
    """``(F, H)`` two-state chains, each starting in its stationary distribution."""
    frames = len(enter)
    u = rng.random(enter.shape)
    state = np.zeros(enter.shape, bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        start = np.nan_to_num(enter[0] / (enter[0] + leave))
    state[0] = u[0] < start
    for f in range(1, frames):
        state[f] = np.where(state[f - 1], u[f] >= leave, u[f] < enter[f])
    return state


def _ar1(rng, shape: tuple[int, ...], frames: float) -> NDArray[np.float64]:
    """Unit-variance Gaussian noise correlated over the first axis with time constant ``frames``."""
    noise = rng.normal(0.0, 1.0, shape)
    if frames <= 0:
        return noise
    a = math.exp(-1.0 / frames)
    innovation = math.sqrt(1.0 - a * a)
    for f in range(1, shape[0]):
        noise[f] = a * noise[f - 1] + innovation * noise[f]
    return noise


def _hand_scores(events: HandEvents, profile: DetectorProfile, rng):
    """``(F, 2)`` one score per hand, slowly varying, from the profile's quantiles; and the
    ``(F, 2)`` latent level they are drawn at, which ranks two hands whatever their events."""
    latent = _ar1(rng, events.miss.shape, profile.hand_shift_frames)
    u = ndtr(latent)
    correct = np.interp(u, profile.score_levels, profile.score_quantiles["correct"])
    wrong = np.interp(u, profile.score_levels, profile.score_quantiles["wrong"])
    return np.where(events.swap | events.double, wrong, correct), latent


def _label(hands_xy, scores, rank, events: HandEvents, rng):
    """Put each true hand's landmarks under the label the events give it.

    Returns ``xy`` ``(F, 2, 21, 2)`` and ``score`` ``(F, 2, 21)`` per label, and ``source``
    ``(F, 2)``: the true hand each label holds (-1: none). Two hands that claim one label are
    both reported, as the detector does: the more confident keeps it, the other takes the other.
    Which is the more confident is decided by ``rank``, not by the scores: a swapped hand scores
    lower, and would otherwise lose most clashes, which would take its swap away.
    """
    frames = len(hands_xy)
    xy = np.full(hands_xy.shape, np.nan)
    score = np.zeros((frames, HANDS, JOINTS))
    source = np.full((frames, HANDS), -1, np.int64)
    hand = np.arange(HANDS)
    wanted = np.where(events.swap, 1 - hand, hand)  # (F, 2) the label each hand claims
    both = ~events.miss[:, 0] & ~events.miss[:, 1]
    clash = both & (wanted[:, 0] == wanted[:, 1])
    stronger = np.argmax(rank, axis=1)
    rows = np.nonzero(clash)[0]
    wanted[rows, 1 - stronger[rows]] = 1 - wanted[rows, stronger[rows]]
    for h in range(HANDS):
        for label in range(HANDS):
            rows = ~events.miss[:, h] & (wanted[:, h] == label)
            _put(xy, score, source, rows, label, h, hands_xy[:, h], scores[:, h])
    for h in range(HANDS):
        # A doubled hand is reported under the other label too, a little apart (a second track).
        jitter = rng.normal(0.0, 1.0, hands_xy[:, h].shape) * 0.5
        _put(
            xy, score, source, events.double[:, h], 1 - h, h, hands_xy[:, h] + jitter, scores[:, h]
        )
    return xy, score, source


def _put(xy, score, source, rows, label, hand, hand_xy, hand_score) -> None:
    xy[rows, label] = hand_xy[rows]
    score[rows, label] = hand_score[rows, None]
    source[rows, label] = hand


def _inside(xy, width, height) -> NDArray[np.bool_]:
    x, y = xy[..., 0], xy[..., 1]
    with np.errstate(invalid="ignore"):
        return (x >= 0) & (x < width) & (y >= 0) & (y < height)


# ----------------------------------------------------------------------------------------------
# Sorting detections into events


@dataclass(frozen=True)
class HandOutcomes:
    """What became of each true hand in each frame of one camera.

    Attributes
    ----------
    outcome
        ``(F_c, 2)`` :data:`OK`, :data:`SWAP`, :data:`DOUBLE` or :data:`MISS` per true hand.
    source
        ``(F_c, 2)`` the label whose detection is that hand (-1 where missed): the swaps undone.
    label_hand
        ``(F_c, 2)`` per label: the true hand its detection is (-1: none, or no true hand).
    visible
        ``(F_c, 2)`` the true hand's wrist projects into the image.
    """

    outcome: NDArray[np.int64]
    source: NDArray[np.int64]
    label_hand: NDArray[np.int64]
    visible: NDArray[np.bool_]


def classify_hands(
    xy: NDArray[np.floating], true_xy: NDArray[np.floating], size: tuple[int, int]
) -> HandOutcomes:
    """Match each detected hand (label) to the true hands' projections.

    Parameters
    ----------
    xy
        ``(F, 2, 21, 2)`` detections per label, pixels; NaN where none.
    true_xy
        ``(F, 2, 21, 2)`` the true hands' landmarks (or joints) projected, pixels.
    size
        The image's ``(width, height)``.
    """
    xy = np.asarray(xy, dtype=np.float64)
    true_xy = np.asarray(true_xy, dtype=np.float64)
    frames = len(xy)
    # distance[f, label, hand]: median over joints between a detection and a true hand.
    gaps = np.linalg.norm(xy[:, :, None] - true_xy[:, None, :], axis=-1)  # (F, L, H, 21)
    with np.errstate(invalid="ignore"):
        distance = np.nanmedian(np.where(np.isnan(gaps), np.inf, gaps), axis=-1)
        palm = np.linalg.norm(true_xy[:, :, 9] - true_xy[:, :, 0], axis=-1)  # (F, H)
    distance = np.where(np.isfinite(distance), distance, np.inf)
    nearest = np.argmin(distance, axis=2)  # (F, L)
    best = np.take_along_axis(distance, nearest[..., None], axis=2)[..., 0]
    matched = best < MATCH_PALM_SHARE * np.take_along_axis(palm, nearest, axis=1)
    outcome = np.full((frames, HANDS), MISS, np.int64)
    source = np.full((frames, HANDS), -1, np.int64)
    for h in range(HANDS):
        on = matched & (nearest == h)  # (F, L) labels on hand h
        own, other = on[:, h], on[:, 1 - h]
        outcome[:, h] = np.select([own & other, own, other], [DOUBLE, OK, SWAP], MISS)
        source[:, h] = np.select([own, other], [h, 1 - h], -1)
    visible = _inside(true_xy[:, :, 0], *size)
    return HandOutcomes(outcome, source, np.where(matched, nearest, -1), visible)


def undo_swaps(xy: NDArray, score: NDArray, outcomes: HandOutcomes) -> tuple[NDArray, NDArray]:
    """``xy`` ``(F, 2, 21, 2)`` and ``score`` ``(F, 2, 21)`` with each hand under its own label."""
    frames = np.arange(len(xy))[:, None]
    source = np.maximum(outcomes.source, 0)
    fixed_xy = xy[frames, source]
    fixed_score = np.where((outcomes.source >= 0)[..., None], score[frames, source], 0.0)
    fixed_xy[outcomes.source < 0] = np.nan
    return fixed_xy, fixed_score


def planted_from_outcomes(xy: NDArray, outcomes: HandOutcomes) -> NDArray[np.bool_]:
    """``(F, 2, 21)`` per label: a detection of the other hand, or of no hand at all."""
    present = np.isfinite(np.asarray(xy)[:, :, 0, 0])
    wrong = present & (outcomes.label_hand != np.arange(HANDS))
    return np.repeat(wrong[..., None], JOINTS, axis=-1)
