"""The pianist's articulation: wide chords rolled, held notes released, unreachable notes
reported, and every plan of a random score either playing or reporting each note."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.midi import Notes
from pipeline.core.piano import GRAND
from pipeline.synthetic.pianist.articulation import MAX_ROLL_GROUPS, ROLL_STEP_S
from pipeline.synthetic.pianist.diagnosis import Cause, note_causes
from pipeline.synthetic.pianist.hands import split_hands
from pipeline.synthetic.pianist.performer import plan_performance

FPS = 59.94


def plan(onset, length, pitch, hands=None, *, hand_scale=1.0, seconds=None):
    onset = np.asarray(onset, float)
    notes = Notes(onset, onset + np.asarray(length, float), pitch, 70)
    end = seconds or float(notes.end_s + 1.0)
    times = np.arange(int(end * FPS)) / FPS
    hands = None if hands is None else np.asarray(hands, np.int8)
    return notes, plan_performance(notes, times, hands=hands, hand_scale=hand_scale)


def test_a_tenth_in_one_hand_is_rolled_from_the_bottom_within_the_first_frames():
    # C3-E4 (a tenth) in the left hand, the right hand busy with its own chord.
    notes, p = plan([1.0] * 4, [0.8] * 4, [48, 64, 72, 76], hands=[0, 0, 1, 1])
    performed, art = p.notes, p.articulation
    assert art.played.all() and art.rolled.tolist() == [False, True, False, False]
    delay = performed.onset_s[1] - notes.onset_s[1]
    assert 0.03 < delay <= 3 / FPS
    # The bass is let go as the hand turns to the tenth (the pedal holds a real one).
    assert performed.offset_s[0] < performed.onset_s[1]
    assert np.array_equal(performed.onset_s[2:], notes.onset_s[2:])
    assert np.all(p.fingers > 0)


def test_a_smaller_hand_rolls_more_chords_and_misses_none():
    # Ninths (E2-F#3) on every beat in the left hand, a melody in the right.
    onset = np.repeat(np.arange(6) * 0.5, 3)
    pitch = np.tile([40, 54, 76], 6)
    rolled = {}
    for scale in (0.9, 1.1):
        _, p = plan(onset, np.full(18, 0.45), pitch, hands=np.tile([0, 0, 1], 6), hand_scale=scale)
        assert p.articulation.played.all() and np.all(p.fingers > 0)
        rolled[scale] = int(p.articulation.rolled.sum())
    assert rolled[0.9] == 6 and rolled[1.1] == 0


def test_a_smaller_hand_rolls_a_five_note_octave_and_misses_none():
    # C4 E4 G4 A4 C5 in the right hand (every finger, an octave), a bass in the left.
    pitch = [48, 60, 64, 67, 69, 72]
    rolled = {}
    for scale in (0.9, 1.1):
        _, p = plan([1.0] * 6, [0.8] * 6, pitch, hands=[0, 1, 1, 1, 1, 1], hand_scale=scale)
        art = p.articulation
        assert art.played.all() and np.all(p.fingers > 0)
        rolled[scale] = art.rolled[1:].tolist()
        assert not art.rolled[0]
    # The small hand strikes the chord in two groups from the bottom; the large one at once.
    assert 0 < sum(rolled[0.9]) < 5 and rolled[0.9] == sorted(rolled[0.9])
    assert not any(rolled[1.1])


def _frame_times_held(notes):
    """(n,) how many frame times ``i / FPS`` each note holds (``onset <= t < offset``)."""
    t = np.arange(int(notes.end_s * FPS) + 2) / FPS
    return np.array(
        [
            np.count_nonzero((t >= a) & (t < b))
            for a, b in zip(notes.onset_s, notes.offset_s, strict=True)
        ]
    )


def test_a_roll_lets_go_only_what_the_hand_cannot_keep_and_not_before_two_frames():
    # The five-note octave at hand 0.9, its notes humanized a few milliseconds apart: of the
    # group struck first, the notes the hand cannot keep with the top note are let go as it
    # comes, but not before two frames (the wrist's leap ahead does not shorten a roll's
    # groups); the others stay down as written.
    onset = 1.0 + np.array([0.0, 0.0, 0.008, 0.012, 0.004, 0.010])
    pitch = [48, 60, 64, 67, 69, 72]
    notes, p = plan(onset, [0.6] * 6, pitch, hands=[0, 1, 1, 1, 1, 1], hand_scale=0.9)
    performed, art = p.notes, p.articulation
    rolled = np.flatnonzero(art.rolled)
    first = np.setdiff1d(np.arange(1, 6), rolled)
    assert len(rolled) and len(first)
    top = performed.onset_s[rolled].min()
    assert top >= performed.onset_s[first].max() + ROLL_STEP_S - 1e-9
    let_go = first[performed.offset_s[first] < top]
    kept = np.setdiff1d(first, let_go)
    assert len(let_go) and len(kept)
    assert np.all(_frame_times_held(performed)[let_go] >= 2)
    assert np.allclose(performed.offset_s[kept], notes.offset_s[kept], atol=0.005)
    # The thumb and the little finger an octave apart with the fingers between is what the
    # small hand cannot hold; the thumb goes.
    assert 1 in let_go


def test_a_chord_cut_just_after_it_is_struck_is_held_over_a_frame():
    # A window that ends a millisecond after a chord: its notes hold no frame time as cut, and
    # the roll gives a note that holds none the frame nearest its onset, which a key struck
    # and let go between two frames is never down at.
    onset = np.array([1.006, 1.006, 1.006, 1.5])
    notes, p = plan(onset, [0.001] * 3 + [0.3], [60, 64, 67, 60], hands=[1, 1, 1, 1])
    held = _frame_times_held(p.notes)
    assert np.all(_frame_times_held(notes)[:3] == 0) and np.all(held == [1, 1, 1, 18])
    assert np.all(p.notes.offset_s[:3] < 1.5)
    assert np.array_equal(p.notes.onset_s, notes.onset_s)


def test_notes_no_hand_can_reach_stay_in_the_score_and_are_reported():
    # Three notes spanning four octaves at once: one hand must take two of them, two octaves
    # and more apart.
    notes, p = plan([1.0, 1.0, 1.0], [0.5] * 3, [36, 60, 84])
    art = p.articulation
    assert len(art.notes) == 3 and np.sum(~art.played) == 1
    (line,) = art.warnings()
    missing = int(np.flatnonzero(~art.played)[0])
    name = {36: "C2", 60: "C4", 84: "C6"}[int(notes.pitch[missing])]
    assert line.startswith(f"{name} at 1.00 s") and "miss" in line
    assert p.fingers[missing] == 0


def test_a_held_note_out_of_reach_of_the_next_is_released_before_it():
    # A bass note held under a line that climbs an octave and a half above it (one hand).
    onset = [1.0, 1.25, 1.5, 1.75]
    notes, p = plan(onset, [1.0, 0.2, 0.2, 0.2], [48, 55, 64, 72], hands=[0, 0, 0, 0])
    performed = p.notes
    assert p.articulation.released[0]
    assert performed.offset_s[0] <= 1.75 - 0.03
    # Within reach of a fifth, the same held note is kept as the score has it.
    notes, p = plan(onset, [1.0, 0.2, 0.2, 0.2], [48, 52, 55, 52], hands=[0, 0, 0, 0])
    assert not p.articulation.released.any()
    assert p.notes.offset_s[0] == pytest.approx(notes.offset_s[0])


def test_the_wrist_leaves_a_chord_early_to_leap_two_octaves():
    # A left-hand chord held to the next beat, then the bass two octaves below at once.
    notes, p = plan([1.0, 1.0, 1.0, 1.3], [0.29] * 4, [60, 64, 67, 36], hands=[0, 0, 0, 0])
    performed = p.notes
    gap = 1.3 - performed.offset_s[:3]
    assert np.all(gap > 0.15) and np.all(performed.offset_s[:3] >= 1.0 + 0.29 / 2 - 1e-6)
    assert performed.onset_s[3] == pytest.approx(1.3)
    # A step within the hand's reach keeps the score's lengths.
    notes, p = plan([1.0, 1.0, 1.3], [0.29] * 3, [60, 64, 62], hands=[0, 0, 0])
    assert np.allclose(p.notes.offset_s, notes.offset_s)


def test_held_notes_count_in_the_hand_split():
    # A broken chord with its two lowest notes held through the bar (Bach's C major prelude):
    # no hand may hold C4 and E4 and reach up to E5.
    bar = np.array([0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75])
    onset = np.concatenate([bar, bar + 2.0])
    length = np.tile([2.0, 1.75, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2], 2)
    pitch = np.tile([60, 64, 67, 72, 76, 67, 72, 76], 2) - 21
    hands = split_hands(onset, pitch, GRAND.key_center_x, offset_s=onset + length)
    assert np.all(hands[pitch + 21 == 60] == 0) and np.all(hands[pitch + 21 == 76] == 1)


@st.composite
def random_scores(draw):
    """Random notes, chords and tempi anywhere on the keyboard."""
    count = draw(st.integers(1, 40))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    beat = draw(st.sampled_from([0.08, 0.15, 0.3, 0.6]))
    onset = np.sort(rng.integers(0, 16, count)) * beat
    length = rng.uniform(0.02, 1.5, count)
    pitch = rng.integers(21, 109, count)
    return onset, length, pitch, draw(st.sampled_from([0.9, 1.0, 1.1]))


@settings(max_examples=25, deadline=None)
@given(random_scores())
def test_every_note_of_a_random_score_is_played_or_reported(score):
    onset, length, pitch, scale = score
    # Overlapping notes of one key would be one note on a piano: keep one of each.
    _, first = np.unique(np.stack([onset, pitch], axis=1), axis=0, return_index=True)
    onset, length, pitch = onset[first], length[first], pitch[first]
    notes, p = plan(onset, length, pitch, hand_scale=scale)
    art = p.articulation
    assert len(art.notes) == len(notes)
    played = art.played
    assert np.all((p.fingers > 0) == played)
    assert len(art.warnings()) == int(np.sum(~played))
    # Rolls stay inside the chord's first frames; releases only shorten.
    delay = art.notes.onset_s - notes.onset_s
    assert np.all(delay >= -0.005) and np.all(delay <= (MAX_ROLL_GROUPS - 1) * ROLL_STEP_S + 0.005)
    assert np.all(art.notes.offset_s <= np.maximum(notes.offset_s, art.notes.onset_s + 0.03))
    # No played note shares a finger with another it sounds with.
    causes = note_causes(art.notes, p.hands, p.fingers, hand_scale=scale)
    assert not np.any((causes == Cause.NO_FINGER) & played)
