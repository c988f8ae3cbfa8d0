"""The virtual pianist's planning: hand split, fingering, fingertip targets."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.metrics import key_press_scores
from pipeline.core.midi import Notes, piano_roll
from pipeline.core.piano import GRAND, pressed_keys
from pipeline.synthetic.pianist.fingering_plan import plan_fingering
from pipeline.synthetic.pianist.hands import split_hands
from pipeline.synthetic.pianist.trajectory import hand_targets

C_MAJOR = [60, 62, 64, 65, 67, 69, 71, 72, 74, 76, 77, 79, 81, 83, 84]


def finger(pitches, *, right=True, step=0.2, length=0.18, chords=None):
    onset = np.arange(len(pitches)) * step if chords is None else np.asarray(chords, float)
    key = np.asarray(pitches) - 21
    return plan_fingering(
        onset, onset + length, key, GRAND.key_center_x, GRAND.is_black, right_hand=right
    )


def test_a_right_hand_scale_passes_the_thumb_under():
    fingers = finger(C_MAJOR)
    assert fingers[0] == 1 and fingers[-1] == 5
    # The thumb comes back on a new key after a longer finger, and never two fingers in a row
    # are the same on different keys.
    assert np.sum((fingers[1:] == 1) & (fingers[:-1] > 1)) >= 3
    assert np.all(fingers[1:] != fingers[:-1])


def test_the_left_hand_mirrors_the_right():
    right_up = finger(C_MAJOR)
    left_down = finger([p - 24 for p in C_MAJOR][::-1], right=False)
    assert np.array_equal(right_up, left_down)


def test_chord_fingers_rise_with_pitch_in_the_right_hand_and_fall_in_the_left():
    chord = [60, 64, 67, 72]
    onsets = [0.0, 0.0, 0.0, 0.0]
    right = finger(chord, chords=onsets)
    left = finger([p - 24 for p in chord], right=False, chords=onsets)
    assert np.all(np.diff(right) > 0)
    assert np.all(np.diff(left) < 0)
    assert right[0] == 1 and right[-1] == 5 and left[0] == 5 and left[-1] == 1


def test_a_held_note_keeps_its_finger():
    # A long C held under a moving line: the C's finger is never reused while it sounds.
    onset = np.array([0.0, 0.1, 0.3, 0.5, 0.7])
    offset = np.array([0.9, 0.28, 0.48, 0.68, 0.88])
    key = np.array([60, 64, 65, 67, 65]) - 21
    fingers = plan_fingering(
        onset, offset, key, GRAND.key_center_x, GRAND.is_black, right_hand=True
    )
    assert fingers[0] not in fingers[1:]


def test_long_fingers_take_black_keys_in_a_passage():
    fingers = finger([61, 63, 66, 68, 70, 73])  # black keys only
    assert np.sum(fingers == 1) <= 2


def test_split_puts_a_bass_line_in_the_left_hand_and_a_melody_in_the_right():
    rng = np.random.default_rng(1)
    onset = np.repeat(np.arange(20) * 0.25, 2)
    bass = rng.integers(36, 50, 20)
    melody = rng.integers(67, 84, 20)
    pitch = np.stack([bass, melody], axis=1).ravel()
    hands = split_hands(onset, pitch - 21, GRAND.key_center_x)
    assert np.array_equal(hands, np.tile([0, 1], 20))


def test_split_keeps_at_most_five_notes_per_hand_in_a_wide_chord():
    pitch = np.array([36, 43, 48, 52, 55, 60, 64, 67, 72, 76])
    hands = split_hands(np.zeros(10), pitch - 21, GRAND.key_center_x)
    assert np.sum(hands == 0) == 5 and np.all(hands[:5] == 0)


def random_passage(seed: int, count: int = 40):
    rng = np.random.default_rng(seed)
    onset = np.cumsum(rng.uniform(0.08, 0.4, count))
    length = rng.uniform(0.05, 0.6, count)
    pitch = np.clip(64 + np.cumsum(rng.integers(-4, 5, count)), 55, 88)
    return Notes(onset, onset + length, pitch, rng.integers(30, 110, count))


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_fingertip_targets_press_exactly_the_midi_keys(seed):
    notes = random_passage(seed)
    key = notes.key.astype(np.int64)
    fingers = plan_fingering(
        notes.onset_s, notes.offset_s, key, GRAND.key_center_x, GRAND.is_black, right_hand=True
    )
    fps = 59.94
    times = np.arange(int((notes.end_s + 0.5) * fps)) / fps
    targets = hand_targets(
        times,
        notes.onset_s,
        notes.offset_s,
        key,
        notes.velocity.astype(float),
        fingers.astype(np.int64),
        hand=1,
    )
    pred = pressed_keys(targets.tips)
    truth = piano_roll(notes, fps, len(times))
    scores = key_press_scores(pred, truth)
    assert scores.f1 > 0.97
    # Fingertips that are not pressing (or about to) press nothing.
    idle = np.where(targets.pressing[..., None], np.nan, targets.tips)
    assert not pressed_keys(idle).any()


def test_targets_cross_the_press_depth_at_onset_and_offset():
    notes = Notes([0.5], [0.9], [64], [80])
    fps = 1000.0
    times = np.arange(1500) / fps
    targets = hand_targets(
        times,
        notes.onset_s,
        notes.offset_s,
        notes.key.astype(np.int64),
        np.array([80.0]),
        np.array([3]),
        hand=1,
    )
    pressed = pressed_keys(targets.tips)[:, 64 - 21]
    down = np.flatnonzero(pressed)
    assert down[0] == 500 and down[-1] == 899


@pytest.mark.parametrize("hand", [0, 1])
def test_resting_fingers_sit_beside_the_playing_one(hand):
    notes = Notes([0.5], [2.5], [60 if hand else 48], [64])
    times = np.arange(200) / 59.94
    targets = hand_targets(
        times,
        notes.onset_s,
        notes.offset_s,
        notes.key.astype(np.int64),
        np.array([64.0]),
        np.array([3]),
        hand=hand,
    )
    x = targets.tips[150, :, 0]
    order = np.argsort(x)
    expected = np.arange(5) if hand == 1 else np.arange(5)[::-1]
    assert np.array_equal(order, expected)


@pytest.mark.parametrize("hand_scale", [0.9, 1.0, 1.1])
@pytest.mark.parametrize("triad", [(62, 66, 69), (64, 68, 71), (59, 63, 66)])  # D, E, B major
def test_a_major_triad_with_its_third_on_a_black_key_takes_thumb_middle_little(triad, hand_scale):
    onset = np.zeros(3)
    key = np.asarray(triad) - 21
    fingers = plan_fingering(
        onset, onset + 1.0, key, GRAND.key_center_x, GRAND.is_black, right_hand=True,
        hand_scale=hand_scale,
    )  # fmt: skip
    assert fingers.tolist() == [1, 3, 5]


def _leap_targets(pitches, fingers, onsets, length=0.08):
    """Right-hand targets at 59.94 fps for single notes (MIDI pitches) with the given fingers."""
    notes = Notes(onsets, np.asarray(onsets) + length, pitches, [80] * len(pitches))
    times = np.arange(120) / 59.94
    return notes, hand_targets(
        times,
        notes.onset_s,
        notes.offset_s,
        notes.key.astype(np.int64),
        notes.velocity.astype(np.float64),
        np.asarray(fingers),
        hand=1,
    )


def test_an_idle_finger_travels_with_its_hand_in_a_leap():
    # The thumb plays C4, the little finger C6 two octaves up, the thumb C4 again: in between,
    # the thumb goes with the hand instead of reaching back for C4 from two octaves away.
    _, targets = _leap_targets([60, 84, 60], [1, 5, 1], [0.5, 0.72, 0.94])
    c4, c6 = GRAND.key_center_x[[60 - 21, 84 - 21]]
    thumb = targets.tips[round(0.76 * 59.94), 0, 0]
    assert thumb - c4 > 0.1  # before, it stayed over C4, 0.33 m from the little finger's C6
    assert c6 - thumb < 0.23
    # It goes no faster than the hand and never presses a key on the way.
    speed = np.abs(np.diff(targets.tips[:, 0, 0])) * 59.94
    assert speed.max() < 2.5
    gap = slice(round(0.62 * 59.94), round(0.9 * 59.94))
    assert not pressed_keys(targets.tips[gap, :1]).any()


def test_a_finger_keeps_to_its_keys_when_the_hand_stays():
    # The thumb's C4 and D4 with the index finger's E4 between: the hand does not leave, so
    # the thumb's target stays between its two keys.
    _, targets = _leap_targets([60, 64, 62], [1, 2, 1], [0.5, 0.72, 0.94])
    x = GRAND.key_center_x[[60 - 21, 62 - 21]]
    gap = targets.tips[round(0.62 * 59.94) : round(0.9 * 59.94), 0, 0]
    assert np.all((gap >= x[0] - 1e-6) & (gap <= x[1] + 1e-6))
