"""What the pianist changes in the score's timing to play it with two hands: rolls and releases.

A score's durations and chords are written for the sound, not for one hand's reach. Between the
fingering and the key strokes the pianist:

- **rolls** a chord that one hand cannot span (or that has more than five notes for it): its
  notes are played in groups from the bottom up, each group ``ROLL_STEP_S`` after the last
  note of the one before (two frames at 59.94 fps, inside the chord's first frames); as a group
  is struck, the notes the hand cannot keep down with it are let go (the pedal holds them), the
  others stay down;
- **releases** a held note early when the same hand must press a key out of the held finger's
  reach (the pedal, not the finger, holds such a note in a real performance): it ends
  ``RELEASE_LEAD_S`` before that key is struck, or halfway to it for a short note;
- **leaps ahead**: a hand's notes end early enough (by at most half their length) for it to
  reach its next chord when that lies beyond half its reach;
- holds every note over at least one frame time (a note cut to a millisecond by a window's
  end falls between two frames, where no key is down);
- leaves unplayed a note that no hand can reach in time even rolled (for example the upper note
  of two that one hand must strike four octaves apart): it stays in the performance's notes, is
  counted as a miss, and is reported in one line.

The changed onsets and offsets are what the pianist played, so they are the performance's MIDI.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipeline.core.midi import Notes
from pipeline.core.piano import pitch_name
from pipeline.synthetic.pianist.fingering_plan import CHORD_WINDOW_S, FingeringCosts

ROLL_STEP_S = 0.035
"""Delay between the groups of a rolled chord (more than the fingering's chord window)."""
MAX_ROLL_GROUPS = 3
ROLL_REACH = 1.6
RELEASE_LEAD_S = 0.05
LEAP_BASE_S = 0.04
LEAP_SPEED_M_S = 2.0
MIN_HOLD_S = 0.02
FULL_HAND = 4
FULL_HAND_SPAN = 0.92
"""A hand holding ``FULL_HAND`` or more notes opens each pair of its fingers to at most this
fraction of the pair's own limit: the fingers between share the spread (the hand model at hand
scale 0.9 holds no five-note octave, whose spans are 96-97 % of the limits; at 1.0, 86-88 %)."""


@dataclass(frozen=True)
class Articulation:
    """The notes as performed, and what was changed.

    Attributes
    ----------
    notes
        (n,) the performed notes, in the order of the score's notes.
    played
        (n,) bool: False for notes no hand can reach (they stay in ``notes``, unplayed).
    rolled, released
        (n,) bool: notes delayed in a roll, notes ended early.
    """

    notes: Notes
    played: NDArray[np.bool_]
    rolled: NDArray[np.bool_]
    released: NDArray[np.bool_]

    def warnings(self) -> list[str]:
        """One line per note no hand can play: its time and pitch."""
        return [
            f"{pitch_name(int(self.notes.pitch[i]))} at {self.notes.onset_s[i]:.2f} s: no hand "
            "can reach it in time (counted as a miss)"
            for i in np.flatnonzero(~self.played)
        ]


def reachable(
    x_low: float,
    f_low: int,
    x_high: float,
    f_high: int,
    scale: float,
    *,
    costs: FingeringCosts,
    crossing: bool = False,
) -> bool:
    """Whether finger ``f_low`` on ``x_low`` and ``f_high`` on ``x_high`` (metres, mirrored for
    the left hand, ``x_low <= x_high``) can be down together; ``crossing`` allows the thumb
    under (or a finger over it) within reach, as between a held note and the next."""
    span = (x_high - x_low) / (costs.white_pitch_m * scale)
    if f_low < f_high:
        return span <= costs.max_span[(f_low, f_high)] + 1e-6
    if crossing and f_low != f_high and 1 in (f_low, f_high):
        return span <= costs.max_crossing.get(max(f_low, f_high), 0.0)
    return f_low == f_high and span < 1e-6


def as_played(notes: Notes) -> Articulation:
    """The score's notes, nothing changed yet."""
    none = np.zeros(len(notes), dtype=bool)
    return Articulation(notes, ~none, none, none.copy())


def roll_chords(
    articulation: Articulation,
    hands: NDArray[np.int8],
    fingers: NDArray[np.int8],
    key_x: NDArray[np.float64],
    *,
    hand_scale: float = 1.0,
    costs: FingeringCosts | None = None,
) -> Articulation:
    """Roll every chord that its hand cannot play as fingered (see the module docstring).

    Parameters
    ----------
    articulation
        The notes so far (:func:`as_played` for a score's).
    hands, fingers
        (n,) 0 left / 1 right, and the fingers 1..5 chosen for the notes.
    key_x
        (88,) key centres, metres.
    """
    costs = costs or FingeringCosts()
    notes = articulation.notes
    onset, offset = notes.onset_s.copy(), notes.offset_s.copy()
    played = articulation.played.copy()
    rolled = articulation.rolled.copy()
    x = key_x[notes.key.astype(np.int64)]
    mx = x * np.where(hands == 1, 1.0, -1.0)
    for chord in _chords(notes.onset_s, np.where(played, hands, -1)):
        # A chord rolled in an earlier round is left as it is (its groups are chords of their
        # own now, each playable), so a roll never grows beyond MAX_ROLL_GROUPS.
        if np.any(rolled[chord]) or _fits(
            chord[np.argsort(mx[chord], kind="stable")], mx, fingers, hand_scale, costs
        ):
            continue
        # Rolled from the bottom up in either hand.
        groups = _groups(chord[np.argsort(x[chord], kind="stable")], mx, fingers, hand_scale, costs)
        for k, group in enumerate(groups):
            if k > 0 and (
                k >= MAX_ROLL_GROUPS or _too_far(groups[k - 1], group, x, hand_scale, costs)
            ):
                played[np.concatenate(groups[k:])] = False
                break
            # Never earlier than the score has a note (a chord's notes may start a little apart),
            # and a step after the last note of the group before: a humanized note struck late
            # in it is still held for two frames before it is let go.
            start = onset[chord].min() if k == 0 else onset[groups[k - 1]].max() + ROLL_STEP_S
            onset[group] = np.maximum(notes.onset_s[group], start)
            rolled[group] = k > 0
            offset[group] = np.maximum(offset[group], onset[group] + MIN_HOLD_S)
            if k > 0:
                # What the hand cannot hold with this group is let go as it is struck (the
                # pedal holds the sound); the rest stays down, as the score has it.
                held = np.concatenate(groups[:k])
                held = held[offset[held] > onset[group].min()]
                kept = _kept_with(group, held, x, mx, fingers, hand_scale, costs)
                let_go = np.setdiff1d(held, kept)
                offset[let_go] = np.minimum(offset[let_go], onset[group].min() - 1e-3)
    performed = Notes._trusted(onset, np.maximum(offset, onset), *notes._arrays()[2:])
    return Articulation(performed, played, rolled, articulation.released)


def release_held(
    articulation: Articulation,
    hands: NDArray[np.int8],
    fingers: NDArray[np.int8],
    key_x: NDArray[np.float64],
    *,
    hand_scale: float = 1.0,
    costs: FingeringCosts | None = None,
) -> Articulation:
    """End early every held note whose finger cannot stay down while its hand plays the next
    notes (as fingered)."""
    costs = costs or FingeringCosts()
    notes = articulation.notes
    onset, offset = notes.onset_s, notes.offset_s.copy()
    mx = key_x[notes.key.astype(np.int64)] * np.where(hands == 1, 1.0, -1.0)
    released = articulation.released.copy()
    play = articulation.played
    for i in np.flatnonzero(play):
        later = np.flatnonzero(
            play & (hands == hands[i]) & (onset > onset[i] + CHORD_WINDOW_S) & (onset < offset[i])
        )
        for j in later[np.argsort(onset[later], kind="stable")]:
            low, high = (i, j) if mx[i] <= mx[j] else (j, i)
            same = notes.key[i] == notes.key[j]
            if same or not reachable(
                mx[low],
                int(fingers[low]),
                mx[high],
                int(fingers[high]),
                hand_scale,
                costs=costs,
                crossing=True,
            ):
                end = max(onset[j] - RELEASE_LEAD_S, (onset[i] + onset[j]) / 2)
                shortest = onset[i] + min(MIN_HOLD_S, onset[j] - onset[i])
                offset[i] = max(min(offset[i], end), shortest)
                released[i] = True
                break
    performed = Notes._trusted(onset, np.maximum(offset, onset), *notes._arrays()[2:])
    return Articulation(performed, play, articulation.rolled, released)


def leap_ahead(
    articulation: Articulation,
    hands: NDArray[np.int8],
    key_x: NDArray[np.float64],
    *,
    hand_scale: float = 1.0,
    costs: FingeringCosts | None = None,
) -> Articulation:
    """End a hand's notes early enough for it to leap to its next chord in time.

    A move of ``d`` metres beyond half the hand's reach takes ``LEAP_BASE_S + d / LEAP_SPEED_M_S``
    (the wrist leaves ahead of time, as a pianist's does); the notes before it are shortened to
    make that gap, by at most half their length. The groups of a rolled chord are one gesture,
    not leaps: the roll's step is the hand's time to go from one to the next, and its groups are
    let go as the next is struck already (:func:`roll_chords`).
    """
    costs = costs or FingeringCosts()
    notes = articulation.notes
    onset, offset = notes.onset_s, notes.offset_s.copy()
    x = key_x[notes.key.astype(np.int64)]
    released = articulation.released.copy()
    reach = max(costs.max_span.values()) * costs.white_pitch_m * hand_scale
    for chord, following in _successive_events(onset, np.where(articulation.played, hands, -1)):
        move = abs(float(np.mean(x[following]) - np.mean(x[chord]))) - reach / 2
        if move <= 0 or np.all(articulation.rolled[following]):
            continue
        leave = onset[following].min() - (LEAP_BASE_S + move / LEAP_SPEED_M_S)
        length = offset[chord] - onset[chord]
        end = np.maximum(leave, onset[chord] + length / 2)
        early = end < offset[chord]
        offset[chord] = np.where(early, end, offset[chord])
        released[chord] |= early
    performed = Notes._trusted(onset, np.maximum(offset, onset), *notes._arrays()[2:])
    return Articulation(performed, articulation.played, articulation.rolled, released)


def _successive_events(onset_s, hands):
    """``(chord, next chord)`` index pairs of each hand's consecutive chord events."""
    for hand in (0, 1):
        events = [c for c in _chords(onset_s, hands, singles=True) if hands[c[0]] == hand]
        events.sort(key=lambda c: float(onset_s[c].min()))
        yield from itertools.pairwise(events)


def _chords(onset_s, hands, *, singles: bool = False) -> list[NDArray[np.int64]]:
    """Indices of each hand's chord events (notes starting within ``CHORD_WINDOW_S``), single
    notes too with ``singles``."""
    chords = []
    for hand in (0, 1):
        mine = np.flatnonzero(hands == hand)
        mine = mine[np.argsort(onset_s[mine], kind="stable")]
        start = 0
        for k in range(1, len(mine) + 1):
            if k == len(mine) or onset_s[mine[k]] - onset_s[mine[start]] > CHORD_WINDOW_S:
                if k - start > 1 or singles:
                    chords.append(mine[start:k])
                start = k
    return chords


def _fits(chord, mx, fingers, scale, costs) -> bool:
    """Whether the chord (sorted by mirrored x) can be held as fingered."""
    f = fingers[chord].astype(int)
    if len(set(f)) < len(f):
        return False
    if len(chord) >= FULL_HAND:
        scale = scale * FULL_HAND_SPAN
    for a in range(len(chord)):
        for b in range(a + 1, len(chord)):
            if not reachable(mx[chord[a]], f[a], mx[chord[b]], f[b], scale, costs=costs):
                return False
    return True


def _groups(chord, mx, fingers, scale, costs) -> list[NDArray[np.int64]]:
    """The chord (sorted by pitch) cut from the bottom into groups that its hand can hold as
    fingered (and at most five notes each)."""
    groups, start = [], 0
    for k in range(1, len(chord) + 1):
        if k == len(chord) or k - start == 5:
            fits = False
        else:
            part = chord[start : k + 1]
            fits = _fits(part[np.argsort(mx[part], kind="stable")], mx, fingers, scale, costs)
        if not fits:
            groups.append(chord[start:k])
            start = k
    return groups


def _kept_with(group, held, x, mx, fingers, scale, costs) -> NDArray[np.int64]:
    """The notes of ``held`` (a roll's earlier groups) that the hand can keep down with
    ``group``: taken from the nearest to the group outwards while all of them together still
    fit as fingered."""
    order = held[np.argsort(np.abs(x[held] - np.mean(x[group])), kind="stable")]
    kept = np.array([], dtype=np.int64)
    for i in order:
        trial = np.concatenate([kept, [i], group])
        if _fits(trial[np.argsort(mx[trial], kind="stable")], mx, fingers, scale, costs):
            kept = np.append(kept, i)
    return kept


def _too_far(before, group, x, scale, costs) -> bool:
    """Whether the hand cannot get from one group of a roll to the next in ``ROLL_STEP_S``: it
    may move by at most ``ROLL_REACH`` of its widest span."""
    reach = max(costs.max_span.values()) * costs.white_pitch_m * scale
    return bool(abs(np.mean(x[group]) - np.mean(x[before])) > ROLL_REACH * reach)


def hold_a_frame(articulation: Articulation, fps: float) -> Articulation:
    """Hold every played note over at least one frame time ``i / fps``.

    A note shorter than a frame may fall between two frame times (a window cut just after a
    chord is struck, a hurried roll): the piano roll gives it the frame nearest its onset,
    which a key struck and let go between the two never is down at. No key is struck and let
    go in a millisecond; such a note is held to halfway between the first frame time at or
    after its onset and the next (never into the next strike of its key).
    """
    notes = articulation.notes
    onset, offset = notes.onset_s, notes.offset_s.copy()
    first = np.ceil(onset * fps - 1e-9)
    short = articulation.played & (offset * fps <= first + 1e-9)
    for i in np.flatnonzero(short):
        again = onset[(notes.key == notes.key[i]) & (onset > onset[i])]
        end = (first[i] + 0.5) / fps
        if not len(again) or end < again.min() - 1e-3:
            offset[i] = end
    if np.array_equal(offset, notes.offset_s):
        return articulation
    performed = Notes._trusted(onset, offset, *notes._arrays()[2:])
    return Articulation(performed, articulation.played, articulation.rolled, articulation.released)


def clear_of_frames(
    articulation: Articulation, score: Notes, fps: float, margin_s: float = 0.004
) -> Articulation:
    """The changed onsets and offsets moved (by at most ``margin_s``) to lie ``margin_s`` from
    every frame time ``i / fps``: a fingertip crosses the press depth at those times, and a
    crossing within a millisecond of a frame falls on either side of it for a hair of solver
    error. Times the score gave are left as they are, and an offset is never moved past the
    score's (a note ended early stays no longer than written: it goes to the margin before the
    frame instead)."""
    notes = articulation.notes
    margin = margin_s * fps

    def cleared(times, original):
        frames = times * fps
        base = np.floor(frames)
        moved = (base + np.clip(frames - base, margin, 1.0 - margin)) / fps
        return np.where(times != original, moved, times)

    onset = cleared(notes.onset_s, score.onset_s)
    offset = cleared(notes.offset_s, score.offset_s)
    late = offset > np.maximum(score.offset_s, notes.offset_s)
    before = (np.floor(notes.offset_s * fps) - margin) / fps
    offset = np.maximum(np.where(late, before, offset), onset)
    performed = Notes._trusted(onset, offset, *notes._arrays()[2:])
    return Articulation(performed, articulation.played, articulation.rolled, articulation.released)
