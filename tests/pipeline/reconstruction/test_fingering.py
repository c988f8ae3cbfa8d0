"""Which finger played each note: against the virtual pianist's plan and on hand-made motions."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pipeline.core.midi import Notes, read_midi
from pipeline.core.piano import GRAND, key_target_point
from pipeline.core.skeleton import FINGERTIPS
from pipeline.data.pieces import load_piece
from pipeline.reconstruction.fingering import (
    LEFT,
    RIGHT,
    FingeringParams,
    NoteFingering,
    fingering_from_motion,
    fingering_statistics,
)
from pipeline.synthetic.pianist.performer import perform
from pipeline.synthetic.pianist.pose_solver import SolverWeights

FPS = 59.94
MIDI_DIR = "resources/midi"


# ----------------------------------------------------------------------------------------------
# Against the virtual pianist, which plans a fingering and plays it


def _excerpt(notes: Notes, hands, seconds: float):
    keep = notes.onset_s < notes.onset_s.min() + seconds
    return notes[keep], None if hands is None else hands[keep]


def _played(notes: Notes, hands):
    times = np.arange(int((notes.end_s + 0.2) * FPS)) / FPS
    # Fewer solver iterations than the demo's 300 keep the test quick; the presses still land.
    return perform(notes, times, hands=hands, solver=SolverWeights(iterations=60))


@pytest.fixture(scope="module", params=["built-in piece", "runs.mid", "chords.mid"])
def played(request):
    if request.param == "built-in piece":
        piece = load_piece()
        notes, hands = _excerpt(piece.notes, piece.hands, 5.0)
    else:
        seconds = 3.0 if request.param == "runs.mid" else 5.0
        notes, hands = _excerpt(read_midi(f"{MIDI_DIR}/{request.param}").notes, None, seconds)
    return notes, _played(notes, hands)


def test_the_fingering_found_is_the_one_the_pianist_planned(played):
    notes, motion = played
    found = fingering_from_motion(motion.poses.joints, notes, FPS)
    assert len(notes) >= 12
    assert found.agreement(motion.hands, motion.fingers) >= 0.97
    assert np.mean(found.confidence) > 0.8


def test_notes_on_the_midi_clock_are_moved_by_the_offset(played):
    notes, motion = played
    offset = 0.37
    on_common = fingering_from_motion(motion.poses.joints, notes, FPS)
    on_midi = fingering_from_motion(motion.poses.joints, notes.shifted(-offset), FPS, offset)
    np.testing.assert_array_equal(on_midi.finger, on_common.finger)
    np.testing.assert_array_equal(on_midi.hand, on_common.hand)
    # A wrong offset of a whole second finds other fingers or none.
    wrong = fingering_from_motion(motion.poses.joints, notes, FPS, 1.0)
    assert wrong.agreement(motion.hands, motion.fingers) < 0.8


# ----------------------------------------------------------------------------------------------
# Hand-made motions: every fingertip hovers away from the keys except those placed


def _hovering(frames: int) -> np.ndarray:
    joints = np.zeros((frames, 2, 21, 3))
    joints[:, LEFT, :, 0], joints[:, RIGHT, :, 0] = -0.6, 0.6  # far outside the keys used
    joints[..., 1], joints[..., 2] = 0.05, 0.06
    return joints


def _press(joints, hand, finger, pitch, frames, depth=0.008, dx=0.0) -> None:
    """Put a fingertip on the key's target point, ``depth`` below its top, over ``frames``."""
    point = key_target_point(pitch - 21) + np.array([dx, 0.0, -depth])
    joints[frames, hand, FINGERTIPS[finger - 1]] = point


def _frames_of(onset_s: float, offset_s: float) -> slice:
    return slice(int(np.ceil(onset_s * FPS)), int(np.ceil(offset_s * FPS)))


def test_the_fingertip_pressed_into_the_key_is_chosen():
    notes = Notes([0.5, 0.5, 1.0], [0.9, 0.9, 1.3], [60, 64, 43])
    joints = _hovering(120)
    _press(joints, RIGHT, 1, 60, _frames_of(0.5, 0.9))
    _press(joints, RIGHT, 3, 64, _frames_of(0.5, 0.9))
    _press(joints, LEFT, 5, 43, _frames_of(1.0, 1.3))
    found = fingering_from_motion(joints, notes, FPS)
    np.testing.assert_array_equal(found.hand, [RIGHT, RIGHT, LEFT])
    np.testing.assert_array_equal(found.finger, [1, 3, 5])
    np.testing.assert_array_equal(found.pig_finger, [1, 3, -5])
    np.testing.assert_allclose(found.confidence, 1.0)


def test_a_note_no_fingertip_comes_near_is_unknown():
    notes = Notes([0.5, 0.5], [0.9, 0.9], [60, 72])
    joints = _hovering(120)
    _press(joints, RIGHT, 2, 60, _frames_of(0.5, 0.9))
    found = fingering_from_motion(joints, notes, FPS)
    assert (found.hand[1], found.finger[1], found.confidence[1]) == (-1, 0, 0.0)
    assert found.finger[0] == 2 and not found.known[1]


def test_notes_off_the_keyboard_or_outside_the_motion_are_unknown():
    notes = Notes([0.5, 0.5, 5.0, -3.0], [0.9, 0.9, 5.5, -2.0], [60, 110, 60, 60])
    joints = _hovering(120)
    _press(joints, RIGHT, 2, 60, slice(0, 120))
    found = fingering_from_motion(joints, notes, FPS)
    np.testing.assert_array_equal(found.finger, [2, 0, 0, 0])


def test_the_finger_pressing_in_more_frames_wins_over_one_leaving_the_key():
    # Finger 3 is still down on the key for the first two frames; finger 2 strikes it.
    notes = Notes([0.5], [1.0], [62])
    joints = _hovering(120)
    start = _frames_of(0.5, 1.0).start
    _press(joints, RIGHT, 3, 62, slice(start, start + 2), dx=-0.004)
    _press(joints, RIGHT, 2, 62, slice(start + 1, start + 12), dx=0.004)
    found = fingering_from_motion(joints, notes, FPS)
    assert found.finger[0] == 2
    window = FingeringParams().max_window_s * FPS
    assert found.confidence[0] == pytest.approx((11 - 2) / np.floor(window + 1), abs=0.02)


def test_of_two_fingertips_pressed_all_through_the_deeper_wins_with_low_confidence():
    notes = Notes([0.5], [1.0], [62])
    joints = _hovering(120)
    frames = _frames_of(0.5, 1.0)
    _press(joints, RIGHT, 3, 62, frames, depth=0.006, dx=-0.004)
    _press(joints, RIGHT, 4, 62, frames, depth=0.009, dx=0.004)
    found = fingering_from_motion(joints, notes, FPS)
    assert found.finger[0] == 4
    assert found.confidence[0] < 0.1


def test_a_fingertip_near_the_key_but_not_pressing_it_is_taken_with_low_confidence():
    notes = Notes([0.5], [1.0], [62])
    joints = _hovering(120)
    _press(joints, RIGHT, 2, 62, _frames_of(0.5, 1.0), depth=-0.003)  # 3 mm above the top
    found = fingering_from_motion(joints, notes, FPS)
    assert found.finger[0] == 2
    assert 0 < found.confidence[0] < 0.3


def test_a_repeated_key_is_not_credited_to_the_next_strike():
    # A very short note by finger 3, the same key struck again at once by finger 2: the first
    # note's window (at least three frames) must stop at the second onset.
    first, second = 0.5, 0.5 + 1.5 / FPS
    notes = Notes([first, second], [first + 0.5 / FPS, second + 0.3], [60, 60])
    joints = _hovering(120)
    start = _frames_of(first, second).start
    _press(joints, RIGHT, 3, 60, slice(start, start + 1))  # lifted after one frame
    _press(joints, RIGHT, 2, 60, _frames_of(second, second + 0.3))
    found = fingering_from_motion(joints, notes, FPS)
    np.testing.assert_array_equal(found.finger, [3, 2])


def test_a_short_note_is_examined_over_the_first_frames_after_its_onset():
    notes = Notes([0.5], [0.5], [67])  # zero length
    joints = _hovering(120)
    start = _frames_of(0.5, 0.5).start
    _press(joints, LEFT, 4, 67, slice(start + 2, start + 3))  # pressed in the third frame only
    found = fingering_from_motion(joints, notes, FPS)
    assert (found.hand[0], found.finger[0]) == (LEFT, 4)
    late = _hovering(120)
    _press(late, LEFT, 4, 67, slice(start + 3, start + 4))  # the fourth frame is not examined
    assert fingering_from_motion(late, notes, FPS).finger[0] == 0


def test_missing_joints_press_nothing_and_raise_no_warning():
    notes = Notes([0.5, 0.5], [0.9, 0.9], [60, 43])
    joints = _hovering(120)
    _press(joints, RIGHT, 1, 60, _frames_of(0.5, 0.9))
    _press(joints, LEFT, 2, 43, _frames_of(0.5, 0.9))
    joints[:, LEFT] = np.nan
    found = fingering_from_motion(joints, notes, FPS)
    np.testing.assert_array_equal(found.finger, [1, 0])


def test_no_notes_and_bad_shapes():
    assert len(fingering_from_motion(_hovering(10), Notes.empty(), FPS)) == 0
    with pytest.raises(ValueError, match=r"\(F, 2, 21, 3\)"):
        fingering_from_motion(np.zeros((10, 21, 3)), Notes([0.0], [0.1], [60]), FPS)


def test_it_matches_a_naive_loop_over_notes_frames_and_fingertips():
    rng = np.random.default_rng(3)
    frames = 90
    joints = _hovering(frames)
    # Fingertips wander over a few keys, sometimes pressing.
    tips = list(FINGERTIPS)
    joints[:, :, tips, 0] = rng.uniform(-0.05, 0.05, (frames, 2, 5))
    joints[:, :, tips, 1] = rng.uniform(0.0, 0.15, (frames, 2, 5))
    joints[:, :, tips, 2] = rng.uniform(-0.009, 0.02, (frames, 2, 5))
    onset = rng.uniform(0, 1.4, 40)
    notes = Notes(onset, onset + rng.uniform(0, 0.3, 40), rng.integers(55, 66, 40))
    found = fingering_from_motion(joints, notes, FPS)
    expected = _naive_fingers(joints, notes, FingeringParams())
    np.testing.assert_array_equal(found.pig_finger, expected)


def _first_frame(time_s: float) -> int:
    return int(np.ceil(time_s * FPS - 1e-6))


def _naive_fingers(joints, notes: Notes, params: FingeringParams) -> list[int]:
    """One note, one frame and one fingertip at a time: most frames pressed, then nearest."""
    from pipeline.core.piano import key_under_point, press_depth, project_to_key_top

    result = []
    max_frames = int(np.floor(params.max_window_s * FPS)) + 1
    for i in range(len(notes)):
        key = int(notes.pitch[i]) - 21
        first = _first_frame(notes.onset_s[i])
        last = max(int(np.ceil(notes.offset_s[i] * FPS - 1e-6)) - 1, first + params.min_frames - 1)
        last = min(last, first + max_frames - 1)
        later = [
            _first_frame(notes.onset_s[j])
            for j in range(len(notes))
            if j != i
            and notes.pitch[j] == notes.pitch[i]
            and (_first_frame(notes.onset_s[j]), j) > (first, i)
        ]
        if later:
            last = max(min(last, min(later) - 1), first)
        best, best_score = 0, 0.0
        for hand, finger in itertools.product((0, 1), range(1, 6)):
            pressed, closeness = 0, 0.0
            for frame in range(max(first, 0), min(last, len(joints) - 1) + 1):
                tip = joints[frame, hand, FINGERTIPS[finger - 1]]
                depth = float(press_depth(tip, key))
                if key_under_point(tip) == key and depth > GRAND.press_threshold:
                    pressed += 1
                nearest = project_to_key_top(tip, key)
                distance = float(np.hypot(*(tip[:2] - nearest[:2])))
                close = max(0.0, 1 - distance / params.near_m)
                down = (depth + params.near_above_m) / (GRAND.key_travel + params.near_above_m)
                closeness = max(closeness, close * min(max(down, 0.0), 1.0) * 0.999)
            score = pressed + closeness
            if score > best_score:
                best, best_score = (finger if hand == 1 else -finger), score
        result.append(best)
    return result


# ----------------------------------------------------------------------------------------------
# The NoteFingering record


def test_pig_fingers_and_back():
    fingering = NoteFingering.from_pig_finger([1, -5, 0, 3])
    np.testing.assert_array_equal(fingering.hand, [1, 0, -1, 1])
    np.testing.assert_array_equal(fingering.finger, [1, 5, 0, 3])
    np.testing.assert_array_equal(fingering.confidence, [1, 1, 0, 1])
    np.testing.assert_array_equal(fingering.pig_finger, [1, -5, 0, 3])
    assert not fingering.hand.flags.writeable


def test_a_fingering_refuses_inconsistent_arrays():
    with pytest.raises(ValueError, match="known or unknown together"):
        NoteFingering(np.array([1]), np.array([0]), np.array([0.0]))
    with pytest.raises(ValueError, match="one length"):
        NoteFingering(np.array([1, 1]), np.array([2]), np.array([1.0]))
    with pytest.raises(ValueError, match=r"finger 0\.\.5"):
        NoteFingering(np.array([1]), np.array([6]), np.array([1.0]))


# ----------------------------------------------------------------------------------------------
# Statistics


def _scales() -> tuple[Notes, NoteFingering]:
    """C major up one octave in the right hand (1 2 3 1 2 3 4 5) and down from C4 in the left
    (1 2 3 1 2 3 4 5), then one unknown note."""
    up = [60, 62, 64, 65, 67, 69, 71, 72]
    down = [60, 59, 57, 55, 53, 52, 50, 48]
    fingers = [1, 2, 3, 1, 2, 3, 4, 5]
    onset = np.arange(8) * 0.25
    notes = Notes(
        np.concatenate([onset, onset + 0.01, [3.0]]),
        np.concatenate([onset + 0.2, onset + 0.21, [3.2]]),
        up + down + [80],
    )
    pig = fingers + [-f for f in fingers] + [0]
    return notes, NoteFingering.from_pig_finger(pig)


def test_statistics_of_two_scales():
    notes, fingering = _scales()
    stats = fingering_statistics(fingering, notes)
    assert (stats.total, stats.unknown) == (17, 1)
    for hand in (stats.right, stats.left):
        assert hand.notes == 8
        np.testing.assert_array_equal(hand.finger_counts, [2, 2, 2, 1, 1])
        np.testing.assert_allclose(hand.finger_share, [0.25, 0.25, 0.25, 0.125, 0.125])
        assert hand.crossings == 1  # the thumb passing under the middle finger
        assert hand.mean_confidence == 1.0
    right = stats.hand(RIGHT)
    assert right.pair_counts[0, 1] == right.pair_counts[1, 0] == 2  # C-D and F-G
    assert right.mean_span_semitones[0, 1] == 2.0
    assert right.pair_counts[0, 2] == 1 and right.max_span_semitones[2, 0] == 1.0  # E-F
    assert right.pair_counts[3, 4] == 1 and right.max_span_semitones[3, 4] == 1.0  # B-C
    assert np.isnan(right.mean_span_semitones[0, 4])
    left = stats.hand(LEFT)
    assert left.max_span_semitones[0, 2] == 2.0  # A3 (3) to G3 (1)


def test_a_crossing_is_counted_only_against_the_hand_s_own_order():
    # Right hand going up with fingers 1 then 2 is natural; with 2 then 1 the thumb passes under,
    # and coming down from 3 to 4 crosses back over it.
    notes = Notes([0.0, 0.3, 0.6, 0.9], [0.2, 0.5, 0.8, 1.1], [60, 62, 64, 62])
    natural = NoteFingering.from_pig_finger([1, 2, 3, 2])
    crossed = NoteFingering.from_pig_finger([2, 1, 3, 4])
    left_natural = NoteFingering.from_pig_finger([-3, -2, -1, -2])
    assert fingering_statistics(natural, notes).right.crossings == 0
    assert fingering_statistics(crossed, notes).right.crossings == 2
    assert fingering_statistics(left_natural, notes).left.crossings == 0


def test_statistics_of_nothing():
    stats = fingering_statistics(NoteFingering.unknown(3), Notes([0, 1, 2], [1, 2, 3], 60))
    assert stats.unknown == 3 and stats.right.notes == 0 and stats.left.mean_confidence is None
    np.testing.assert_array_equal(stats.left.finger_share, np.zeros(5))
    with pytest.raises(ValueError, match="2 fingers for 3 notes"):
        fingering_statistics(NoteFingering.unknown(2), Notes([0, 1, 2], [1, 2, 3], 60))


def test_pair_spans_match_a_naive_loop():
    rng = np.random.default_rng(5)
    n = 60
    notes = Notes(np.arange(n) * 0.1, np.arange(n) * 0.1 + 0.05, rng.integers(50, 80, n))
    fingering = NoteFingering.from_pig_finger(rng.integers(1, 6, n))
    right = fingering_statistics(fingering, notes).right
    spans: dict[tuple[int, int], list[int]] = {}
    for a, b in itertools.pairwise(range(n)):
        pair = tuple(sorted((int(fingering.finger[a]), int(fingering.finger[b]))))
        spans.setdefault(pair, []).append(abs(int(notes.pitch[b]) - int(notes.pitch[a])))
    for (low, high), values in spans.items():
        for a, b in ((low, high), (high, low)):
            assert right.pair_counts[a - 1, b - 1] == len(values)
            assert right.mean_span_semitones[a - 1, b - 1] == pytest.approx(np.mean(values))
            assert right.max_span_semitones[a - 1, b - 1] == max(values)
    assert right.pair_counts.sum() - np.trace(right.pair_counts) == 2 * sum(
        len(v) for (a, b), v in spans.items() if a != b
    )
