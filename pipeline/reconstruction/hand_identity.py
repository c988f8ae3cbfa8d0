"""Which hand each camera's hand detection shows, decided from all views before triangulation.

A real detector labels each hand it finds left or right per view and per frame, and gets it wrong
(MediaPipe Hands on our renders: 4-14 % of the hands per camera), finds one hand twice under
both labels, or misses a hand for a stretch. Judged one joint at a time, a swapped view is only
an outlier (its joints are thrown away) and where two swapped views agree they make a point of
the wrong hand. So the hands are first found as wholes, frame by frame:

1. **Hand centres.** Each detection's centre is the median of its palm landmarks (the wrist and
   the five finger bases), robust to a few bad joints.
2. **Two hands in space.** Every pair of detections from two cameras gives a candidate centre
   (two-view linear triangulation), kept where a hand can be (:data:`PLAYING_SPACE_M`) and
   where the pair's palm is a hand's size (:data:`PALM_LENGTH_M`, :data:`PALM_WIDTH_M`); a
   candidate is scored by the cameras that have a detection within
   :data:`CENTRE_GATE_PX_AT_1920` of its projection. Two cameras whose epipolar lines run
   along the keys (:data:`MIN_EPIPOLAR_ANGLE_DEG`) agree as well on the left hand in one and
   the right in the other: their candidates need a third camera. The best is one hand; the best of
   the candidates made of the remaining detections, at least :data:`MIN_HAND_GAP_M` away, the
   other. A hand needs two cameras.
   A camera's two detections whose joints lie on each other are one hand found twice: the
   weaker is set aside first.
3. **Each camera's detections** are matched to the hands found (the assignment of least
   distance, at most one detection per hand).
4. **Which hand is left** comes from the detector's labels of the matched detections, a vote
   weighted by their scores; where the vote is weak (less than :data:`CLEAR_VOTE`), from the
   track: the assignment that keeps each hand nearer where it was last seen (within
   :data:`TRACK_FRAMES`).

Detections that match no hand keep their label (a hand seen by one camera alone, or nothing
triangulation could use). Camera-frames holding a person's verdicts keep theirs.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipeline.core.piano import GRAND
from pipeline.core.skeleton import HANDS, PALM_JOINTS
from pipeline.data.calibration import Calibration

#: A detection belongs to a hand when its centre lies within this of the hand's projected centre
#: (pixels at 1920 px width): MediaPipe's palm centres err by 10-25 px there, the two hands'
#: centres lie 100 px or more apart in these views.
CENTRE_GATE_PX_AT_1920 = 45.0
#: The two hands' centres are at least this far apart (metres): a second candidate nearer the
#: first is the same hand.
MIN_HAND_GAP_M = 0.05
#: A detection's centre needs this many palm landmarks.
MIN_PALM_LANDMARKS = 3
#: A vote margin (summed scores of the labels for minus against) at least this settles which
#: hand is left without the track.
CLEAR_VOTE = 1.5
#: The landmarks whose distances give a candidate's palm size: the wrist, the index, middle and
#: little fingers' knuckles.
_PALM_SIZE_JOINTS = (0, 5, 9, 17)
#: A candidate hand's palm, wrist to middle knuckle and index to little knuckle (metres): a hand
#: scaled 0.8-1.25 about MediaPipe's landmarks of an average adult's (9.5 and 7.5 cm), with room
#: for their error. Two detections of different hands, or a stray one, seldom make a palm of
#: this size.
PALM_LENGTH_M = (0.06, 0.13)
PALM_WIDTH_M = (0.04, 0.11)
#: A detection matched to no hand that lies within this many gates of the found hand its label
#: names is that hand, only noisier (a few joints off move its centre); beyond, it is not.
OWN_HAND_GATES = 3.0
#: A camera pair whose epipolar lines cross the keyboard's axis at less than this (degrees) over
#: the keys cannot tell a hand from the other one displaced along the keys (two cameras side by
#: side at one end of the piano): its candidates need a third camera.
MIN_EPIPOLAR_ANGLE_DEG = 25.0
#: Where the epipolar angle is measured (piano frame, metres): over the keys' left, middle and
#: right, 5 cm up.
_ANGLE_POINTS_M = ((-0.4, 0.05, 0.05), (0.0, 0.05, 0.05), (0.4, 0.05, 0.05))
#: The track remembers a hand's centre for this many frames.
TRACK_FRAMES = 15
#: Where a playing hand's palm centre can be (piano frame, metres): over the keyboard and up to
#: 15 cm beyond its ends, from 25 cm in front of the keys to 20 cm behind their front edge,
#: from just below the white keys' tops to 25 cm above. Two detections of different hands in
#: two cameras make a candidate that fits those two views perfectly: most of them lie far
#: outside this space.
PLAYING_SPACE_M = (
    (GRAND.x_range[0] - 0.15, GRAND.x_range[1] + 0.15),
    (-0.25, GRAND.white_key_length + 0.20),
    (-0.05, 0.25),
)


@dataclass(frozen=True)
class HandIdentities:
    """What :func:`settle_hand_identities` decided.

    Attributes
    ----------
    order
        ``(C, F, 2)`` int8: for each hand (0 left, 1 right) the detected hand of that camera and
        frame that shows it, -1 for none.
    """

    order: NDArray[np.int8]


def settle_hand_identities(
    xy: NDArray, score: NDArray, calibration: Calibration, frozen: NDArray[np.bool_] | None = None
) -> HandIdentities:
    """Decide which hand every camera's hand detections show (module docstring).

    Parameters
    ----------
    xy
        ``(C, F, 2, 21, 2)`` distorted pixels on the common timeline; NaN where not detected.
    score
        ``(C, F, 2, 21)`` confidence; 0 where not detected.
    calibration
        The C cameras, in the piano frame.
    frozen
        ``(C, F)`` camera-frames whose labels stay (a person's verdicts); ``None``: none.
    """
    cameras, frames = score.shape[:2]
    gates = np.array([CENTRE_GATE_PX_AT_1920 * camera.size[0] / 1920.0 for camera in calibration])
    presence = np.asarray(score).max(axis=-1)  # (C, F, 2)
    twins = _twins(xy, score, gates)
    weaker = np.stack(
        [presence[..., 0] < presence[..., 1], presence[..., 0] >= presence[..., 1]], -1
    )
    aside = twins[..., None] & weaker  # (C, F, 2): the weaker of a hand found twice
    centres = _detection_centres(xy, score)  # (C, F, 2, 2)
    centres[aside] = np.nan
    flicker = _label_flickers(centres, presence, gates)  # (C, F): labels swapped against the track
    centres[flicker] = centres[flicker][:, ::-1]
    score = np.where(flicker[..., None, None], np.asarray(score)[:, :, ::-1], score)
    aside = np.where(flicker[..., None], aside[..., ::-1], aside)
    points, agree = _labelled_hands(centres, calibration, gates)
    easy = agree & ~aside.any(axis=(0, 2))
    matched = np.where(np.isfinite(centres).all(axis=-1), np.arange(HANDS), -1)  # (C, F, 2)
    gaps = np.where(np.eye(HANDS, dtype=bool), 0.0, np.nan)  # each near its own, apart
    gaps = np.broadcast_to(gaps, (cameras, frames, HANDS, HANDS)).copy()
    gaps[np.broadcast_to(~np.isfinite(points).all(axis=-1)[None, :, None, :], gaps.shape)] = np.nan
    hard = np.flatnonzero(~easy)
    for start in range(0, hard.size, _BLOCK_FRAMES):
        block = hard[start : start + _BLOCK_FRAMES]
        palms = np.asarray(xy, dtype=np.float64)[:, block][..., list(_PALM_SIZE_JOINTS), :]
        found = _found_hands(centres[:, block], palms, calibration, gates)
        points[block], matched[:, block], gaps[:, block] = found
    margin = _label_vote(matched, score)
    left_first = _left_first(margin, points)
    detected = np.asarray(score).max(axis=-1) > 0  # (C, F, 2)
    sides = np.where(left_first[None, :, None, None], gaps, gaps[..., ::-1])  # to left, right
    order = _order(matched, aside, left_first, detected & ~aside, sides)
    # Back to the detected slots: where a flicker was undone, slot s was detected as 1 - s.
    order = np.where(flicker[..., None] & (order >= 0), 1 - order, order)
    if frozen is not None:
        order[frozen] = np.arange(HANDS)
    return HandIdentities(order=order.astype(np.int8))


#: Frames per block: a block's candidate distances take about 30 MB.
_BLOCK_FRAMES = 8192


def _labelled_hands(centres, calibration: Calibration, gates):
    """The hands as the detector labelled them: ``(F, 2, 3)`` each label's centre triangulated
    from every camera's detection of that label, and ``(F,)`` whether the labels need no
    second look: every labelled hand seen reprojects within the gate in all its views (at least
    two, not only a pair whose epipolar lines run along the keys) and the two lie apart."""
    normalized = np.stack(
        [camera.undistort_points(centres[c]) for c, camera in enumerate(calibration)]
    )  # (C, F, 2, 2)
    seen = np.isfinite(normalized).all(axis=-1)  # (C, F, 2)
    points = _multi_view_points(normalized, seen, calibration)  # (F, 2, 3)
    projected = np.stack([camera.project(points) for camera in calibration])  # (C, F, 2, 2)
    with np.errstate(invalid="ignore"):
        error = np.linalg.norm(projected - centres, axis=-1) / gates[:, None, None]
        fits = np.where(seen, error < 1.0, True).all(axis=0)  # (F, 2)
        apart = np.linalg.norm(points[:, 0] - points[:, 1], axis=-1) >= MIN_HAND_GAP_M
    views = seen.sum(axis=0)  # (F, 2)
    ambiguous = _only_ambiguous_pairs(seen, calibration)
    settled = (views == 0) | ((views >= 2) & fits & ~ambiguous)
    points[views < 2] = np.nan
    return points, settled.all(axis=1) & (apart | (views < 2).any(axis=1))


def _multi_view_points(normalized, seen, calibration: Calibration) -> NDArray[np.float64]:
    """``(F, 2, 3)`` least-squares points of each hand's views ``normalized`` (C, F, 2, 2)."""
    normal = np.zeros(normalized.shape[1:3] + (3, 3))
    right = np.zeros(normalized.shape[1:3] + (3,))
    for c, camera in enumerate(calibration):
        rotation, translation = camera.rotation_matrix, camera.tvec
        weight = seen[c][..., None]
        point = np.where(seen[c][..., None], normalized[c], 0.0)
        for axis in range(2):
            a = point[..., axis : axis + 1] * rotation[2] - rotation[axis]  # (F, 2, 3)
            b = point[..., axis] * translation[2] - translation[axis]
            a = a * weight
            normal += a[..., :, None] * a[..., None, :]
            right -= a * (b[..., None] * weight)
    return _solve3(normal, right)


def _only_ambiguous_pairs(seen, calibration: Calibration) -> NDArray[np.bool_]:
    """``(F, 2)`` whether a hand's views are two cameras whose epipolar lines run along the
    keys (and no others)."""
    views = seen.sum(axis=0)
    result = np.zeros(views.shape, dtype=bool)
    angles = epipolar_angles_deg(calibration)
    pairs = itertools.combinations(range(len(calibration)), 2)
    for (a, b), angle in zip(pairs, angles, strict=True):
        if angle < MIN_EPIPOLAR_ANGLE_DEG:
            result |= (views == 2) & seen[a] & seen[b]
    return result


def _solve3(normal, right) -> NDArray[np.float64]:
    """Solutions of the 3x3 systems ``normal @ x = right`` (..., 3, 3) and (..., 3) by the
    adjugate; NaN where a system is singular (relative determinant under 1e-9)."""
    m = normal
    c00 = m[..., 1, 1] * m[..., 2, 2] - m[..., 1, 2] * m[..., 2, 1]
    c01 = m[..., 0, 2] * m[..., 2, 1] - m[..., 0, 1] * m[..., 2, 2]
    c02 = m[..., 0, 1] * m[..., 1, 2] - m[..., 0, 2] * m[..., 1, 1]
    c11 = m[..., 0, 0] * m[..., 2, 2] - m[..., 0, 2] * m[..., 2, 0]
    c12 = m[..., 0, 2] * m[..., 1, 0] - m[..., 0, 0] * m[..., 1, 2]
    c22 = m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
    det = m[..., 0, 0] * c00 + m[..., 1, 0] * c01 + m[..., 2, 0] * c02
    size = np.trace(m, axis1=-2, axis2=-1) ** 3
    with np.errstate(invalid="ignore", divide="ignore"):
        inverse = np.where(np.abs(det) > 1e-9 * size, 1.0 / det, np.nan)
    r0, r1, r2 = right[..., 0], right[..., 1], right[..., 2]
    # normal is symmetric: the adjugate's rows are its cofactors' columns.
    return np.stack(
        [
            (c00 * r0 + c01 * r1 + c02 * r2) * inverse,
            (c01 * r0 + c11 * r1 + c12 * r2) * inverse,
            (c02 * r0 + c12 * r1 + c22 * r2) * inverse,
        ],
        axis=-1,
    )


def _found_hands(centres, palms, calibration: Calibration, gates):
    """For a block of frames: the two hands' centres ``(F, 2, 3)``, the found hand each
    detection is matched to ``(C, F, 2)`` (-1: none) and its distances to them (C, F, 2, 2)."""
    candidates = _candidate_centres(centres, palms, calibration)  # (F, P, 3)
    distances = _distances(candidates, centres, calibration)  # (F, P, C, 2)
    ambiguous = epipolar_angles_deg(calibration) < MIN_EPIPOLAR_ANGLE_DEG
    least = np.repeat(np.where(ambiguous, 3, 2), HANDS * HANDS)  # (P,) cameras a candidate needs
    first, taken = _best_hand(distances, gates, least, None)
    second, _ = _best_hand(distances, gates, least, taken, candidates, first)
    found = np.stack([first, second], axis=1)  # (F, 2) candidate indices, -1: none
    return (_points_of(candidates, found), *_match(distances, found, gates))


def _label_flickers(centres, presence, gates) -> NDArray[np.bool_]:
    """``(C, F)`` camera-frames whose two labels go against the camera's own 2D tracks.

    In each camera, the detections are linked from frame to frame by the nearer centre (a
    link crosses where the crossed pairing is clearly the nearer: under half the straight
    one's distance and a gate shorter); a track is a run of linked detections, broken where the
    camera loses both hands for more than :data:`_TRACK_GAP_FRAMES`. Each track takes the label
    its detections vote for (their scores summed); a camera-frame whose detections carry the
    other labels than their tracks' is a flicker of the detector's handedness (MediaPipe Hands
    flips it for a few frames at a time). Tracks voting alike decide nothing.
    """
    cameras, frames = centres.shape[:2]
    flicker = np.zeros((cameras, frames), dtype=bool)
    for c in range(cameras):
        flicker[c] = _camera_flickers(centres[c], presence[c], gates[c])
    return flicker


def _camera_flickers(centres, presence, gate) -> NDArray[np.bool_]:
    """:func:`_label_flickers` for one camera: ``centres`` (F, 2, 2), ``presence`` (F, 2).

    A frame links to the one before when both show the same number of hands: two to two by the
    nearer pairing (crossed where that is under half the straight one's distance and a gate
    shorter), one to one where it is the same hand (within :data:`OWN_HAND_GATES` gates; crossed
    where its label changed). Elsewhere the tracks start again.
    """
    seen = np.isfinite(centres).all(axis=-1)  # (F, 2)
    count = seen.sum(axis=1)
    before = np.roll(centres, 1, axis=0)
    with np.errstate(invalid="ignore"):
        straight = np.linalg.norm(centres - before, axis=-1).sum(axis=1)  # (F,) two to two
        crossed = np.linalg.norm(centres - before[:, ::-1], axis=-1).sum(axis=1)
        one = np.where(seen[:, :1], centres[:, 0], centres[:, 1])  # the lone centre
    pairs = (count == 2) & (np.roll(count, 1) == 2)
    lone = (count == 1) & (np.roll(count, 1) == 1)
    with np.errstate(invalid="ignore"):
        same_hand = np.linalg.norm(one - np.roll(one, 1, axis=0), axis=-1) < OWN_HAND_GATES * gate
    relabelled = np.argmax(seen, axis=1) != np.roll(np.argmax(seen, axis=1), 1)
    cross = pairs & (crossed < 0.5 * straight) & (straight - crossed > gate)
    cross |= lone & same_hand & relabelled
    linked = pairs | (lone & same_hand)
    linked[0] = False
    segment = np.cumsum(~linked) - 1
    crossings = np.cumsum(cross & linked)
    first = np.flatnonzero(~linked)  # each segment's first frame
    parity = (crossings - crossings[first][segment]) % 2  # 0 at each segment's start
    # Track k holds slot k ^ parity; it votes +score for "left" (slot 0), -score for "right".
    track_of = np.arange(HANDS)[None, :] ^ parity[:, None]  # (F, 2)
    ballot = np.where(seen, presence, 0.0) * np.array([1.0, -1.0])
    vote = np.zeros((segment.max() + 1, HANDS))
    np.add.at(vote, (np.repeat(segment, HANDS), track_of.ravel()), ballot.ravel())
    # Two tracks must vote for different labels; a lone hand's track for one label, clearly.
    decided = np.where(
        np.abs(vote).min(axis=1) > 0, vote[:, 0] * vote[:, 1] < 0, np.abs(vote).max(axis=1) > 0
    )
    left_track = np.where(vote[:, 0] != 0, vote[:, 0] > 0, vote[:, 1] < 0)  # track 0 is left
    slot0_track = track_of[:, 0]
    slot0_left = np.where(slot0_track == 0, left_track[segment], ~left_track[segment])
    slot1_left = ~slot0_left
    wrong = np.where(seen[:, 0], ~slot0_left, slot1_left)  # the seen detections' labels wrong
    return decided[segment] & wrong & seen.any(axis=1)


def _detection_centres(xy, score) -> NDArray[np.float64]:
    """``(C, F, 2, 2)`` median of each detection's palm landmarks; NaN with too few."""
    palm = np.asarray(xy, dtype=np.float64)[..., list(PALM_JOINTS), :]  # (C, F, 2, 6, 2)
    seen = (np.asarray(score)[..., list(PALM_JOINTS)] > 0) & np.isfinite(palm).all(axis=-1)
    palm = np.where(seen[..., None], palm, np.nan)
    count = seen.sum(axis=-1)
    ordered = np.sort(palm, axis=-2)  # NaN last
    last = len(PALM_JOINTS) - 1
    low = np.take_along_axis(ordered, ((count - 1) // 2).clip(0, last)[..., None, None], -2)
    high = np.take_along_axis(ordered, (count // 2).clip(0, last)[..., None, None], -2)
    centre = 0.5 * (low + high)[..., 0, :]
    centre[count < MIN_PALM_LANDMARKS] = np.nan
    return centre


def epipolar_angles_deg(calibration: Calibration) -> NDArray[np.float64]:
    """``(pairs,)`` for each camera pair (``itertools.combinations`` order) the smallest angle,
    over :data:`_ANGLE_POINTS_M`, between the second camera's epipolar line of a point seen by
    the first and the keyboard's axis (x) there, degrees."""
    cameras = list(calibration)
    angles = []
    for a, b in itertools.combinations(cameras, 2):
        worst = 90.0
        for point in np.array(_ANGLE_POINTS_M):
            ray = (point - a.center) / np.linalg.norm(point - a.center)
            line = np.diff(b.project(np.stack([point - 0.05 * ray, point + 0.05 * ray])), axis=0)
            axis = np.diff(b.project(np.stack([point, point + [0.05, 0.0, 0.0]])), axis=0)
            cosine = abs(float(np.sum(line * axis))) / (
                float(np.linalg.norm(line) * np.linalg.norm(axis)) + 1e-12
            )
            worst = min(worst, float(np.degrees(np.arccos(min(cosine, 1.0)))))
        angles.append(worst)
    return np.array(angles)


def _candidate_centres(centres, palms, calibration: Calibration) -> NDArray[np.float64]:
    """``(F, P, 3)`` a centre from every pair of detections in two cameras (P = 4 per camera
    pair: both detections of each); NaN where either is missing, the pair is degenerate, the
    point lies outside :data:`PLAYING_SPACE_M` or the pair's palm (``palms`` (C, F, 2, 4, 2)
    pixels of :data:`_PALM_SIZE_JOINTS`) is not a hand's size (:data:`PALM_LENGTH_M`,
    :data:`PALM_WIDTH_M`)."""
    cameras, frames = centres.shape[:2]
    points = np.concatenate([centres[..., None, :], palms], axis=-2)  # (C, F, 2, 5, 2)
    normalized = np.stack(
        [camera.undistort_points(points[c]) for c, camera in enumerate(calibration)]
    )
    rotations = np.stack([camera.rotation_matrix for camera in calibration])
    translations = np.stack([camera.tvec for camera in calibration])
    rows = []
    for a, b in itertools.combinations(range(cameras), 2):
        for sa, sb in itertools.product(range(HANDS), repeat=2):
            rows.append(
                _two_view_point(
                    (normalized[a, :, sa], rotations[a], translations[a]),
                    (normalized[b, :, sb], rotations[b], translations[b]),
                )
            )
    if not rows:
        return np.full((frames, 0, 3), np.nan)
    solved = np.stack(rows, axis=1)  # (F, P, 5, 3): the centre, then the palm's joints
    candidates = solved[:, :, 0]
    low, high = np.array(PLAYING_SPACE_M).T
    with np.errstate(invalid="ignore"):
        inside = np.all((candidates >= low) & (candidates <= high), axis=-1)
        wrist, index, middle, little = (solved[:, :, 1 + k] for k in range(4))
        length = np.linalg.norm(middle - wrist, axis=-1)
        width = np.linalg.norm(index - little, axis=-1)
        # A palm with a joint missing is not judged on its size.
        sized = ~(length < PALM_LENGTH_M[0]) & ~(length > PALM_LENGTH_M[1])
        sized &= ~(width < PALM_WIDTH_M[0]) & ~(width > PALM_WIDTH_M[1])
    candidates[~(inside & sized)] = np.nan
    return candidates


def _two_view_point(view_a, view_b) -> NDArray[np.float64]:
    """``(..., 3)`` least-squares points of two views' normalized points ``(..., 2)``."""
    shape = view_a[0].shape[:-1]
    normal = np.zeros((*shape, 3, 3))
    right = np.zeros((*shape, 3))
    for point, rotation, translation in (view_a, view_b):
        for axis in range(2):
            a = point[..., axis : axis + 1] * rotation[2] - rotation[axis]  # (..., 3)
            b = point[..., axis] * translation[2] - translation[axis]  # (...,)
            normal += a[..., :, None] * a[..., None, :]
            right -= a * b[..., None]
    return _solve3(normal, right)


def _distances(candidates, centres, calibration: Calibration) -> NDArray[np.float64]:
    """``(F, P, C, 2)`` pixels from every candidate's projection to every detection's centre;
    NaN where either is missing or the candidate is behind the camera."""
    frames, count = candidates.shape[:2]
    result = np.empty((frames, count, len(calibration), HANDS))
    for c, camera in enumerate(calibration):
        projected = camera.project(candidates)  # (F, P, 2)
        with np.errstate(invalid="ignore"):
            result[:, :, c] = np.linalg.norm(
                projected[:, :, None, :] - centres[c][:, None, :, :], axis=-1
            )
    return result


def _best_hand(distances, gates, least, taken, candidates=None, first=None):
    """The best candidate per frame (-1: none with ``least`` (P,) cameras) among the detections
    not ``taken`` ``(F, C, 2)``, at least :data:`MIN_HAND_GAP_M` from ``first``'s candidate; and
    the detections it takes ``(F, C, 2)``."""
    frames, _, cameras, _ = distances.shape
    within = distances < gates[None, None, :, None]  # NaN: False
    if taken is not None:
        within &= ~taken[:, None]
    near = np.where(within, distances / gates[None, None, :, None], np.inf)
    best_slot = near.argmin(axis=-1)  # (F, P, C)
    best = near.min(axis=-1)
    inlier = np.isfinite(best)
    support = inlier.sum(axis=-1)  # cameras, (F, P)
    cost = np.where(inlier, best, 0.0).sum(axis=-1)
    merit = support * (cameras + 1.0) - cost
    merit[support < least] = -np.inf
    if first is not None:
        reference = candidates[np.arange(frames), first.clip(0)]  # (F, 3)
        with np.errstate(invalid="ignore"):
            gap = np.linalg.norm(candidates - reference[:, None], axis=-1)
        merit[(first >= 0)[:, None] & ~(gap >= MIN_HAND_GAP_M)] = -np.inf
    chosen = merit.argmax(axis=1)
    ok = np.isfinite(merit[np.arange(frames), chosen])
    chosen = np.where(ok, chosen, -1)
    uses = np.zeros((frames, cameras, 2), dtype=bool)
    rows = np.flatnonzero(ok)
    for c in range(cameras):
        hit = inlier[rows, chosen[rows], c]
        uses[rows[hit], c, best_slot[rows[hit], chosen[rows[hit]], c]] = True
    if taken is not None:
        uses |= taken
    return chosen, uses


def _points_of(candidates, found) -> NDArray[np.float64]:
    """``(F, 2, 3)`` the centres of the found candidates (NaN for -1)."""
    frames = len(found)
    points = candidates[np.arange(frames)[:, None], found.clip(0)]
    points[found < 0] = np.nan
    return points


#: The ways a camera's two detections can go to the two found hands: (hand of detection 0,
#: hand of detection 1), -1 for none.
_ASSIGNMENTS = np.array([(0, 1), (1, 0), (0, -1), (1, -1), (-1, 0), (-1, 1), (-1, -1)])


def _match(distances, found, gates):
    """``(C, F, 2)`` the found hand (0 or 1, -1: none) each detection is matched to, and
    ``(C, F, 2, 2)`` each detection's distance to each found hand in gates (NaN: not found)."""
    frames, _, cameras, _ = distances.shape
    rows = np.arange(frames)
    near = np.stack(
        [distances[rows, found[:, k].clip(0)] for k in range(HANDS)], axis=-1
    )  # (F, C, slot, hand)
    near = np.where((found >= 0)[:, None, None, :], near, np.nan)
    relative = near / gates[None, :, None, None]
    fits = relative < 1.0
    score = np.zeros((frames, cameras, len(_ASSIGNMENTS)))
    for i, assignment in enumerate(_ASSIGNMENTS):
        for slot, hand in enumerate(assignment):
            if hand < 0:
                continue
            ok = fits[:, :, slot, hand]
            score[:, :, i] += np.where(ok, 10.0 - relative[:, :, slot, hand], -np.inf)
    best = _ASSIGNMENTS[score.argmax(axis=-1)]  # (F, C, 2)
    return best.transpose(1, 0, 2), relative.transpose(1, 0, 2, 3)


def _label_vote(matched, score) -> NDArray[np.float64]:
    """``(F,)`` how much more the detector labelled the first found hand left than the
    second: summed hand scores, +1 each for "left", -1 for "right"."""
    presence = np.asarray(score).max(axis=-1)  # (C, F, 2)
    label_sign = np.array([1.0, -1.0])  # the detection in slot 0 was labelled left
    votes = [
        np.sum(np.where(matched == k, presence * label_sign, 0.0), axis=(0, 2))
        for k in range(HANDS)
    ]
    return votes[0] - votes[1]


def _left_first(margin, points) -> NDArray[np.bool_]:
    """``(F,)`` whether the first found hand is the left one: a clear vote decides; a weak one
    defers to the track, the hands' centres in the last clearly voted frame (within
    :data:`TRACK_FRAMES`)."""
    frames = len(margin)
    left_first = margin >= 0
    clear = np.abs(margin) >= CLEAR_VOTE
    hands = np.where(left_first[:, None, None], points, points[:, ::-1])  # (F, 2, 3) L, R
    index = np.where(clear, np.arange(frames), -1)
    last = np.maximum.accumulate(index)  # the last clear frame at or before each frame
    weak = np.flatnonzero(~clear & (last >= 0) & (np.arange(frames) - last <= TRACK_FRAMES))
    if weak.size == 0:
        return left_first
    before = hands[last[weak]]  # (w, 2, 3) left, right
    here = points[weak]  # (w, 2, 3) first, second found
    with np.errstate(invalid="ignore"):
        keep = np.linalg.norm(here - before, axis=-1)  # first -> left, second -> right
        turn = np.linalg.norm(here[:, ::-1] - before, axis=-1)
    both = np.isfinite(keep) & np.isfinite(turn)  # (w, 2) per hand comparable
    keep_cost = np.where(both, keep, 0.0).sum(axis=1)
    turn_cost = np.where(both, turn, 0.0).sum(axis=1)
    decided = both.any(axis=1) & (keep_cost != turn_cost)
    left_first[weak[decided]] = keep_cost[decided] < turn_cost[decided]
    return left_first


def _order(matched, aside, left_first, detected, gaps) -> NDArray[np.int64]:
    """``(C, F, 2)`` for each hand the detection that shows it (-1: none).

    A matched detection goes to its found hand's side; one set ``aside`` (C, F, 2) to none.
    One that matched nothing is judged by its distances ``gaps`` (C, F, 2, 2) to the found left
    and right hands (gates; NaN: not found): within :data:`OWN_HAND_GATES` of its label's hand
    it is that hand, noisy, and keeps its label; within the gate of the other it is the other
    hand found twice and is set aside; far from its label's found hand it is not that hand and
    takes the other side if that hand was not found; where its label's hand was not found it
    keeps its label. A detection whose side is taken is set aside.
    """
    cameras, frames, _ = matched.shape
    side = np.where(matched >= 0, np.where(left_first[None, :, None], matched, 1 - matched), -1)
    order = np.full((cameras, frames, HANDS), -1, dtype=np.int64)
    for slot in range(HANDS):
        c, f = np.nonzero(side[..., slot] >= 0)
        order[c, f, side[c, f, slot]] = slot
    for slot in range(HANDS):
        other = 1 - slot
        loose = (side[..., slot] < 0) & detected[..., slot]
        to_own, to_other = gaps[..., slot, slot], gaps[..., slot, other]
        with np.errstate(invalid="ignore"):
            twice = to_other < 1.0
            keeps = ~twice & ~(to_own >= OWN_HAND_GATES)  # near its own, or it was not found
            moves = ~twice & (to_own >= OWN_HAND_GATES) & np.isnan(to_other)
        stays = loose & keeps & (order[..., slot] < 0)
        order[..., slot] = np.where(stays, slot, order[..., slot])
        goes = loose & moves & (order[..., other] < 0)
        order[..., other] = np.where(goes, slot, order[..., other])
    # Where no hand was found the detector's labels stand.
    untouched = np.all(np.isnan(gaps), axis=(-2, -1)) & ~aside.any(axis=-1)
    order[untouched] = np.arange(HANDS)
    return order


def _twins(xy, score, gates) -> NDArray[np.bool_]:
    """``(C, F)`` whether the camera's two detections are one hand found twice: their joints
    lie within the gate of each other (median over the joints both have)."""
    both = (np.asarray(score)[:, :, 0] > 0) & (np.asarray(score)[:, :, 1] > 0)  # (C, F, 21)
    with np.errstate(invalid="ignore"):
        gap = np.linalg.norm(xy[:, :, 0] - xy[:, :, 1], axis=-1)  # (C, F, 21)
    gap = np.where(both, gap, np.inf)
    median = np.median(gap, axis=-1)  # inf where fewer than half are shared
    return median < gates[:, None]
