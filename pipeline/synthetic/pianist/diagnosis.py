"""Why the virtual pianist's motion misses notes: key-press errors grouped by cause.

The contract's key-press figures count frames: a key the MIDI holds and the motion does not press
is a miss (it lowers the recall), a key the motion presses and the MIDI does not hold is a false
press (it lowers the precision). :func:`diagnose` gives every note with misses one cause, read
from the plan (hands, fingers, timing) and the motion, checked in this order:

- ``no finger``: the note has no finger (no hand can reach it in time), or another note of the
  same hand has the same finger while this one sounds;
- ``span``: a note held with this one by the same hand lies beyond the reach of the two fingers
  (the fingering's span limits at the hand's size), or on the wrong side of it;
- ``repeat``: the same finger struck the same key less than ``REPEAT_S`` earlier;
- ``leap``: the hand (or the finger) had to move faster than ``LEAP_SPEED_M_S`` to get here;
- ``collision``: the two wrists came within ``COLLISION_M`` of each other;
- ``other``: none of these (usually a frame at a note's boundary).

False presses are given the cause of the note that the pressing finger plays nearest in time.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from pipeline.core.metrics import KeyPressScores, key_press_scores_during_notes
from pipeline.core.midi import Notes, note_frames, piano_roll
from pipeline.core.piano import GRAND, PianoGeometry, pressed_keys
from pipeline.core.skeleton import FINGERTIPS
from pipeline.data.dataset import FPS
from pipeline.synthetic.pianist.articulation import reachable
from pipeline.synthetic.pianist.fingering_plan import CHORD_WINDOW_S, FingeringCosts

REPEAT_S = 0.12
LEAP_SPEED_M_S = 1.2
LEAP_MIN_M = 0.05
COLLISION_M = 0.075


class Cause(StrEnum):
    """Why a note was missed."""

    NO_FINGER = "no finger"
    SPAN = "span"
    REPEAT = "repeat"
    LEAP = "leap"
    COLLISION = "collision"
    OTHER = "other"


@dataclass(frozen=True)
class Diagnosis:
    """Key-press errors of one performance, note by note.

    Attributes
    ----------
    scores
        The contract's key-press figures (precision, recall, F1).
    held_frames, missed_frames
        (n,) int64: frames each note holds, and how many of them its key is not pressed.
    cause
        (n,) the :class:`Cause` of each note (also for notes without misses: what would explain
        an error there).
    false_frames
        False presses (frame, key) per cause.
    """

    scores: KeyPressScores
    held_frames: NDArray[np.int64]
    missed_frames: NDArray[np.int64]
    cause: NDArray[np.object_]
    false_frames: dict[Cause, int]

    def missed_by_cause(self) -> dict[Cause, tuple[int, int]]:
        """``cause -> (notes with misses, missed frames)``."""
        out = {}
        for cause in Cause:
            mine = (self.cause == cause) & (self.missed_frames > 0)
            out[cause] = (int(mine.sum()), int(self.missed_frames[mine].sum()))
        return out

    def summary(self) -> str:
        """One line: the missed notes and frames, and the false presses, per cause."""
        parts = []
        missed = self.missed_by_cause()
        for cause in Cause:
            notes, frames = missed[cause]
            false = self.false_frames.get(cause, 0)
            if notes or false:
                parts.append(f"{cause}: {notes} notes/{frames} fr missed, {false} fr false")
        return "; ".join(parts) or "no errors"


def diagnose(
    notes: Notes,
    hands: NDArray[np.int8],
    fingers: NDArray[np.int8],
    joints: NDArray[np.float64],
    *,
    hand_scale: float = 1.0,
    fps: float = FPS,
    geometry: PianoGeometry = GRAND,
) -> Diagnosis:
    """Group the key-press errors of ``joints`` against ``notes`` by cause.

    Parameters
    ----------
    notes
        (n,) the notes on the motion's clock (frame ``i`` at ``i / fps`` seconds), on the keys.
    hands, fingers
        (n,) 0 left / 1 right and 1..5 for each note (the plan's).
    joints
        (F, 2, 21, 3) the motion, metres.
    hand_scale
        The hand size the plan was made for.
    """
    frames = len(joints)
    held = piano_roll(notes, fps, frames)
    tips = joints[:, :, list(FINGERTIPS)]  # (F, 2, 5, 3)
    per_tip = pressed_keys(tips.reshape(frames, 10, 1, 3), geometry=geometry)  # (F, 10, 88)
    pressed = per_tip.any(axis=1)
    first, end = note_frames(notes, fps)
    first, end = np.clip(first, 0, frames), np.clip(end, 0, frames)
    key = notes.key.astype(np.int64)
    held_frames = end - first
    missed = np.array(
        [np.count_nonzero(~pressed[a:b, k]) for a, b, k in zip(first, end, key, strict=True)],
        dtype=np.int64,
    )
    gap = joints[:, 1, 0, 0] - joints[:, 0, 0, 0]
    cause = note_causes(
        notes, hands, fingers, hand_scale=hand_scale, wrist_gap_m=gap, fps=fps, geometry=geometry
    )
    false = _false_by_cause(per_tip, held, notes, hands, fingers, cause, fps)
    return Diagnosis(
        scores=key_press_scores_during_notes(pressed, held),
        held_frames=held_frames,
        missed_frames=missed,
        cause=cause,
        false_frames=false,
    )


def note_causes(
    notes: Notes,
    hands: NDArray[np.int8],
    fingers: NDArray[np.int8],
    *,
    hand_scale: float = 1.0,
    wrist_gap_m: NDArray[np.float64] | None = None,
    fps: float = FPS,
    geometry: PianoGeometry = GRAND,
) -> NDArray[np.object_]:
    """(n,) the :class:`Cause` that would explain an error at each note, from the plan alone
    (and the wrists' lateral gap, right minus left, (F,) metres, where a motion is given)."""
    x = geometry.key_center_x[notes.key.astype(np.int64)]
    mirror = np.where(hands == 1, 1.0, -1.0)
    mx = x * mirror  # the left hand is the right hand on the mirrored keyboard
    costs = FingeringCosts()
    pitch = costs.white_pitch_m * hand_scale
    natural = np.array([0.0, -2, -1, 0, 1, 2]) * pitch
    onset, offset = notes.onset_s, notes.offset_s
    cause = np.full(len(notes), Cause.OTHER, dtype=object)
    for i in range(len(notes)):
        same_hand = hands == hands[i]
        during = same_hand & (onset < offset[i] - 1e-3) & (offset > onset[i] + 1e-3)
        during &= fingers > 0
        during[i] = False
        if fingers[i] == 0 or np.any(during & (fingers == fingers[i])):
            cause[i] = Cause.NO_FINGER
        elif _out_of_reach(i, np.flatnonzero(during), mx, onset, fingers, costs, hand_scale):
            cause[i] = Cause.SPAN
        elif _repeated_fast(i, same_hand, notes, fingers):
            cause[i] = Cause.REPEAT
        elif _leap(i, same_hand, notes, fingers, mx, natural):
            cause[i] = Cause.LEAP
        elif wrist_gap_m is not None:
            gap = wrist_gap_m
            a = int(np.clip(np.ceil(onset[i] * fps), 0, len(gap) - 1))
            b = int(np.clip(np.ceil(offset[i] * fps), a + 1, len(gap)))
            if np.min(gap[a:b]) < COLLISION_M:
                cause[i] = Cause.COLLISION
    return cause


def _out_of_reach(i, others, mx, onset, fingers, costs: FingeringCosts, scale: float) -> bool:
    for j in others:
        low, high = (i, j) if mx[i] < mx[j] else (j, i)
        # Between a held note and a later one the thumb may pass under; within a chord not.
        crossing = abs(onset[i] - onset[j]) > CHORD_WINDOW_S
        if not reachable(
            mx[low],
            int(fingers[low]),
            mx[high],
            int(fingers[high]),
            scale,
            costs=costs,
            crossing=crossing,
        ):
            return True
    return False


def _repeated_fast(i, same_hand, notes: Notes, fingers) -> bool:
    earlier = same_hand & (fingers == fingers[i]) & (notes.key == notes.key[i])
    earlier &= (notes.onset_s < notes.onset_s[i]) & (notes.onset_s > notes.onset_s[i] - REPEAT_S)
    return bool(np.any(earlier))


def _leap(i, same_hand, notes: Notes, fingers, mx, natural) -> bool:
    onset = notes.onset_s
    before = np.flatnonzero(same_hand & (onset < onset[i] - 0.03))
    if not len(before):
        return False
    last = onset[before].max()
    previous = before[onset[before] > last - 0.03]
    dt = max(onset[i] - last, 1e-3)
    was = np.mean(mx[previous] - natural[fingers[previous]])
    hand_move = abs(was - (mx[i] - natural[fingers[i]]))
    mine = before[fingers[before] == fingers[i]]
    finger_move = 0.0
    finger_dt = np.inf
    if len(mine):
        j = mine[np.argmax(onset[mine])]
        finger_move, finger_dt = abs(mx[j] - mx[i]), max(onset[i] - notes.offset_s[j], 1e-3)
    hand_fast = hand_move > LEAP_MIN_M and hand_move / dt > LEAP_SPEED_M_S
    finger_fast = finger_move > LEAP_MIN_M and finger_move / finger_dt > LEAP_SPEED_M_S
    return bool(hand_fast or finger_fast)


def _false_by_cause(per_tip, held, notes, hands, fingers, cause, fps) -> dict[Cause, int]:
    false = per_tip & ~held[:, None, :]
    counts = dict.fromkeys(Cause, 0)
    frame, tip, _ = np.nonzero(false)
    if not len(frame):
        return counts
    mid = (notes.onset_s + notes.offset_s) / 2 * fps
    for t in np.unique(tip):
        hand, finger = divmod(int(t), 5)
        mine = np.flatnonzero((hands == hand) & (fingers == finger + 1))
        at = frame[tip == t]
        if not len(mine):
            counts[Cause.OTHER] += len(at)
            continue
        nearest = mine[np.abs(mid[mine][None, :] - at[:, None]).argmin(axis=1)]
        for c in cause[nearest]:
            counts[c] += 1
    return counts
