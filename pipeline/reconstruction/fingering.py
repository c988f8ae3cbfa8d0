"""Which finger played each note, read from the motion of the hands.

For every note the ten fingertips (joints 4, 8, 12, 16, 20 of both hands) are examined over a
short window of frames from the note's onset: from the first frame at or after the onset to the
last frame before its offset, but at least ``FingeringParams.min_frames`` frames and at most
``max_window_s`` seconds, and never into the next note of the same key. A fingertip *presses* the
note's key in a frame when it lies over that key seen from above (:func:`pipeline.core.piano.
key_under_point`) and deeper than the press threshold below the key's rest top, exactly as the
contract's key-press figures count a press. The finger chosen is the one pressing the key in the
most frames of the window; ties (and notes that no fingertip quite presses, as in noisy
reconstructions) go to the fingertip nearest the key and deepest into it. A note with no fingertip
within ``near_m`` of its key's outline and ``near_above_m`` of its top is left unknown.

The confidence is the chosen finger's lead over the runner-up, in frames pressed, as a share of
the window: 1 when it alone presses the key all through, near 0 when another fingertip has as
good a claim or when no fingertip presses it at all. See ``docs/fingering.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.midi import Notes
from pipeline.core.piano import (
    GRAND,
    KEY_COUNT,
    PianoGeometry,
    key_under_point,
    press_depth,
    project_to_key_top,
)
from pipeline.core.skeleton import FINGERTIPS

__all__ = [
    "LEFT",
    "RIGHT",
    "UNKNOWN_FINGER",
    "UNKNOWN_HAND",
    "FingeringParams",
    "FingeringStatistics",
    "HandStatistics",
    "NoteFingering",
    "fingering_from_motion",
    "fingering_statistics",
]

LEFT, RIGHT = 0, 1
UNKNOWN_HAND = -1
UNKNOWN_FINGER = 0
"""Names of fingers 1..5."""

_FRAME_EPS = 1e-6  # frames: absorbs rounding in (k / fps) * fps
_SOFT_SCALE = 0.999  # keeps the closeness tie-break below one frame pressed


@dataclass(frozen=True)
class FingeringParams:
    """How the window of a note is chosen and how near a fingertip must be to count.

    Attributes
    ----------
    min_frames
        Frames examined at least, from the onset on, however short the note.
    max_window_s
        Seconds examined at most from the onset: the finger that struck the key is wanted, not
        one that takes it over later.
    near_m
        A fingertip further than this (metres, horizontally) from the key's outline has no claim.
    near_above_m
        A fingertip higher than this (metres) above the key's rest top has no claim.
    """

    min_frames: int = 3
    max_window_s: float = 0.2
    near_m: float = 0.012
    near_above_m: float = 0.012

    def __post_init__(self) -> None:
        if self.min_frames < 1:
            raise ValueError("fingering params: min_frames must be at least 1")
        for name in ("max_window_s", "near_m", "near_above_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"fingering params: {name} must be positive")


@dataclass(frozen=True, eq=False)
class NoteFingering:
    """The hand and finger of every note, in the order of the notes they were found for.

    Attributes
    ----------
    hand
        (n,) int8: 0 left, 1 right, -1 unknown.
    finger
        (n,) int8: 1 thumb .. 5 little finger, 0 unknown.
    confidence
        (n,) float64 in [0, 1]; 0 where unknown.
    """

    hand: NDArray[np.int8]
    finger: NDArray[np.int8]
    confidence: NDArray[np.float64]

    def __post_init__(self) -> None:
        hand = np.asarray(self.hand, dtype=np.int8)
        finger = np.asarray(self.finger, dtype=np.int8)
        confidence = np.asarray(self.confidence, dtype=np.float64)
        if hand.ndim != 1 or finger.shape != hand.shape or confidence.shape != hand.shape:
            raise ValueError(
                "hand, finger and confidence must be 1-D of one length, got "
                f"{hand.shape}, {finger.shape} and {confidence.shape}"
            )
        if np.any((hand < -1) | (hand > 1)) or np.any((finger < 0) | (finger > 5)):
            raise ValueError("hand must be -1, 0 or 1 and finger 0..5")
        if np.any((hand == UNKNOWN_HAND) != (finger == UNKNOWN_FINGER)):
            raise ValueError("a note's hand and finger must be known or unknown together")
        for name, array in (("hand", hand), ("finger", finger), ("confidence", confidence)):
            array.flags.writeable = False
            object.__setattr__(self, name, array)

    @classmethod
    def unknown(cls, n: int) -> NoteFingering:
        """``n`` notes of which nothing is known."""
        return cls(np.full(n, UNKNOWN_HAND, np.int8), np.zeros(n, np.int8), np.zeros(n, np.float64))

    @classmethod
    def from_pig_finger(
        cls, pig_finger: ArrayLike, confidence: ArrayLike | None = None
    ) -> NoteFingering:
        """From signed fingers (right +1..+5, left -1..-5, 0 unknown); confidence 1 if not given."""
        pig = np.asarray(pig_finger, dtype=np.int64)
        if pig.ndim != 1 or np.any(np.abs(pig) > 5):
            raise ValueError("pig_finger must be 1-D with values in -5..5")
        hand = np.where(pig > 0, RIGHT, np.where(pig < 0, LEFT, UNKNOWN_HAND))
        known = pig != 0
        if confidence is None:
            confidence = known.astype(np.float64)
        return cls(hand.astype(np.int8), np.abs(pig).astype(np.int8), np.asarray(confidence))

    def __len__(self) -> int:
        return int(self.hand.shape[0])

    @property
    def known(self) -> NDArray[np.bool_]:
        """(n,) bool: the note's finger was found."""
        return self.finger != UNKNOWN_FINGER

    @property
    def pig_finger(self) -> NDArray[np.int8]:
        """(n,) int8 in the PIG dataset's convention: right +1..+5, left -1..-5, 0 unknown."""
        sign = np.where(self.hand == LEFT, -1, 1).astype(np.int8)
        return (sign * self.finger).astype(np.int8)

    def agreement(self, hand: ArrayLike, finger: ArrayLike) -> float | None:
        """Share of the notes whose hand and finger both equal the given ones (``None`` if none)."""
        hand = np.asarray(hand)
        finger = np.asarray(finger)
        if hand.shape != self.hand.shape or finger.shape != self.finger.shape:
            raise ValueError("hand and finger must have one value per note")
        if len(self) == 0:
            return None
        return float(np.mean((self.hand == hand) & (self.finger == finger)))


def fingering_from_motion(
    joints: ArrayLike,
    notes: Notes,
    fps: float,
    midi_offset_s: float = 0.0,
    *,
    geometry: PianoGeometry = GRAND,
    params: FingeringParams | None = None,
) -> NoteFingering:
    """Find the finger that pressed each note's key.

    Parameters
    ----------
    joints
        (F, 2, 21, 3) joints of both hands (0 left, 1 right) on the common timeline, metres in
        the piano frame, MediaPipe order; NaN where missing. Frame ``i`` is at ``i / fps`` s.
    notes
        The notes, on the MIDI clock.
    fps
        Frames per second of the common timeline.
    midi_offset_s
        Common time of MIDI time 0 (the contract: ``t = tau + midi_offset_s``).
    geometry
        The keyboard.
    params
        Window and proximity settings.

    Returns
    -------
    NoteFingering
        One entry per note, in the order of ``notes``. Notes off the 88 keys, outside the motion's
        frames or with no fingertip near their key are unknown.
    """
    params = params or FingeringParams()
    tips = _fingertips(joints)
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    n = len(notes)
    if n == 0:
        return NoteFingering.unknown(0)
    key = notes.key.astype(np.int64)
    on_board = (key >= 0) & (key < KEY_COUNT)
    key = np.where(on_board, key, -1)
    frames, valid = _note_windows(notes, key, fps, midi_offset_s, tips.shape[0], params)
    pressed, closeness = _evidence(tips, frames, valid, key, geometry, params)
    return _choose(pressed, closeness, valid, on_board)


def _fingertips(joints: ArrayLike) -> NDArray[np.float64]:
    """(F, 10, 3): left thumb .. little finger, then right thumb .. little finger."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 4 or joints.shape[1:] != (2, 21, 3):
        raise ValueError(f"joints must have shape (F, 2, 21, 3), got {joints.shape}")
    return joints[:, :, list(FINGERTIPS), :].reshape(joints.shape[0], 10, 3)


def _note_windows(
    notes: Notes,
    key: NDArray[np.int64],
    fps: float,
    midi_offset_s: float,
    n_frames: int,
    params: FingeringParams,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """The frames examined for each note: (n, W) frame indices and (n, W) which are used."""
    onset = (notes.onset_s + midi_offset_s) * fps
    offset = (notes.offset_s + midi_offset_s) * fps
    first = np.ceil(onset - _FRAME_EPS).astype(np.int64)
    sounding_last = np.ceil(offset - _FRAME_EPS).astype(np.int64) - 1  # last frame before offset
    max_frames = max(params.min_frames, int(np.floor(params.max_window_s * fps)) + 1)
    last = np.maximum(sounding_last, first + params.min_frames - 1)
    last = np.minimum(last, first + max_frames - 1)
    last = np.maximum(np.minimum(last, _next_strike_of_key(first, key) - 1), first)
    width = int(np.max(last - first)) + 1
    frames = first[:, None] + np.arange(width)[None, :]
    valid = (frames <= last[:, None]) & (frames >= 0) & (frames < n_frames)
    valid &= (key >= 0)[:, None]
    return np.clip(frames, 0, max(n_frames - 1, 0)), valid


def _next_strike_of_key(first: NDArray[np.int64], key: NDArray[np.int64]) -> NDArray[np.int64]:
    """(n,) first frame of the next note of the same key (a large number where there is none)."""
    order = np.lexsort((first, key))
    following = np.full(len(key), np.iinfo(np.int64).max // 2)
    same = key[order][1:] == key[order][:-1]
    following[order[:-1][same]] = first[order[1:][same]]
    return following


def _evidence(
    tips: NDArray[np.float64],
    frames: NDArray[np.int64],
    valid: NDArray[np.bool_],
    key: NDArray[np.int64],
    geometry: PianoGeometry,
    params: FingeringParams,
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Per note and fingertip: frames pressing the key (n, 10) and best closeness (n, 10).

    Closeness is in [0, 1): 1 - distance / ``near_m`` from the key's outline, times how far down
    the fingertip is, from ``near_above_m`` above the key's top (0) to the full key travel (1).
    """
    n = frames.shape[0]
    if tips.shape[0] == 0:
        return np.zeros((n, 10), np.int64), np.zeros((n, 10))
    seen = tips[frames]  # (n, W, 10, 3)
    note_key = np.broadcast_to(key[:, None, None], seen.shape[:-1])
    with np.errstate(invalid="ignore"):
        depth = press_depth(seen, note_key, geometry=geometry)
        over = key_under_point(seen, geometry=geometry) == note_key
        pressing = valid[:, :, None] & over & (depth > geometry.press_threshold)
        nearest = project_to_key_top(seen, note_key, geometry=geometry)
        distance = np.hypot(*np.moveaxis(seen[..., :2] - nearest[..., :2], -1, 0))
        close = np.clip(1.0 - distance / params.near_m, 0.0, 1.0)
        span = geometry.key_travel + params.near_above_m
        down = np.clip((depth + params.near_above_m) / span, 0.0, 1.0)
    closeness = np.where(valid[:, :, None], np.nan_to_num(close * down), 0.0)
    return pressing.sum(axis=1), closeness.max(axis=1) * _SOFT_SCALE


def _choose(
    pressed: NDArray[np.int64],
    closeness: NDArray[np.float64],
    valid: NDArray[np.bool_],
    on_board: NDArray[np.bool_],
) -> NoteFingering:
    """Pick the fingertip with the most frames pressed, closeness breaking ties."""
    score = pressed + closeness  # closeness < 1: it never outweighs one frame pressed
    ranked = np.argsort(-score, axis=1, kind="stable")
    rows = np.arange(score.shape[0])
    best, second = score[rows, ranked[:, 0]], score[rows, ranked[:, 1]]
    window = np.maximum(valid.sum(axis=1), 1)
    known = (best > 0) & on_board & valid.any(axis=1)
    tip = ranked[:, 0]
    hand = np.where(known, tip // 5, UNKNOWN_HAND).astype(np.int8)
    finger = np.where(known, tip % 5 + 1, UNKNOWN_FINGER).astype(np.int8)
    confidence = np.where(known, np.clip((best - second) / window, 0.0, 1.0), 0.0)
    return NoteFingering(hand, finger, confidence)


# ----------------------------------------------------------------------------------------------
# Statistics


@dataclass(frozen=True, eq=False)
class HandStatistics:
    """Figures of one hand's fingering.

    Consecutive notes are the hand's notes with a known finger in order of onset, then pitch.

    Attributes
    ----------
    notes
        Notes the hand played (finger known).
    finger_counts
        (5,) int: notes per finger, thumb first.
    finger_share
        (5,) float: ``finger_counts / notes`` (zeros when the hand played nothing).
    crossings
        Consecutive pairs in which the finger order goes against the pitch order: the thumb
        passing under or a finger crossing over it (for the right hand, going up in pitch while
        the finger number goes down or the reverse; mirrored for the left hand).
    pair_counts
        (5, 5) int: consecutive pairs played by fingers ``(a, b)`` (row ``a - 1``, column
        ``b - 1``), in either order; symmetric, the diagonal holds the same finger twice.
    mean_span_semitones, max_span_semitones
        (5, 5) float: mean and largest pitch distance of those pairs; NaN where there is none.
    mean_confidence
        Mean confidence of the hand's notes; ``None`` when it played none.
    """

    notes: int
    finger_counts: NDArray[np.int64]
    finger_share: NDArray[np.float64]
    crossings: int
    pair_counts: NDArray[np.int64]
    mean_span_semitones: NDArray[np.float64]
    max_span_semitones: NDArray[np.float64]
    mean_confidence: float | None


@dataclass(frozen=True, eq=False)
class FingeringStatistics:
    """Figures of a whole fingering.

    Attributes
    ----------
    left, right
        Each hand's figures.
    unknown
        Notes whose finger (and so hand) is unknown.
    total
        All notes.
    """

    left: HandStatistics
    right: HandStatistics
    unknown: int
    total: int

    def hand(self, hand: int) -> HandStatistics:
        """The figures of hand 0 (left) or 1 (right)."""
        return (self.left, self.right)[hand]


def fingering_statistics(fingering: NoteFingering, notes: Notes) -> FingeringStatistics:
    """Per-hand figures of a fingering of ``notes`` (the same notes, in the same order)."""
    if len(fingering) != len(notes):
        raise ValueError(f"{len(fingering)} fingers for {len(notes)} notes")
    hands = tuple(_hand_statistics(fingering, notes, hand) for hand in (LEFT, RIGHT))
    unknown = int(np.count_nonzero(~fingering.known))
    return FingeringStatistics(hands[0], hands[1], unknown, len(notes))


def _hand_statistics(fingering: NoteFingering, notes: Notes, hand: int) -> HandStatistics:
    mine = np.flatnonzero((fingering.hand == hand) & fingering.known)
    mine = mine[np.lexsort((notes.pitch[mine], notes.onset_s[mine]))]
    finger = fingering.finger[mine].astype(np.int64)
    pitch = notes.pitch[mine].astype(np.int64)
    counts = np.bincount(finger - 1, minlength=5) if len(mine) else np.zeros(5, np.int64)
    share = counts / len(mine) if len(mine) else np.zeros(5)
    # Finger numbers rise with pitch in the right hand and fall with it in the left.
    direction = 1 if hand == RIGHT else -1
    d_pitch, d_finger = np.diff(pitch), np.diff(finger) * direction
    crossings = int(np.count_nonzero(np.sign(d_pitch) * np.sign(d_finger) < 0))
    pairs, mean_span, max_span = _pair_spans(finger, np.abs(d_pitch))
    confidence = fingering.confidence[mine]
    return HandStatistics(
        notes=len(mine),
        finger_counts=counts.astype(np.int64),
        finger_share=share,
        crossings=crossings,
        pair_counts=pairs,
        mean_span_semitones=mean_span,
        max_span_semitones=max_span,
        mean_confidence=float(confidence.mean()) if len(mine) else None,
    )


def _pair_spans(finger: NDArray[np.int64], span: NDArray[np.int64]):
    """(5, 5) counts, mean and max of ``span`` over consecutive finger pairs, symmetric."""
    low = np.minimum(finger[:-1], finger[1:]) - 1
    high = np.maximum(finger[:-1], finger[1:]) - 1
    flat = low * 5 + high
    counts = np.bincount(flat, minlength=25)
    total = np.bincount(flat, weights=span, minlength=25)
    largest = np.full(25, -np.inf)
    np.maximum.at(largest, flat, span)
    counts = counts.reshape(5, 5)
    counts = counts + np.triu(counts, 1).T
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (total.reshape(5, 5) + np.triu(total.reshape(5, 5), 1).T) / counts
    largest = largest.reshape(5, 5)
    largest = np.maximum(largest, largest.T)
    mean = np.where(counts > 0, mean, np.nan)
    largest = np.where(counts > 0, largest, np.nan)
    return counts.astype(np.int64), mean, largest
