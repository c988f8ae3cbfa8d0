"""Key-press precision, recall and F1, the pressed keys of a motion, and MPJPE."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.core import metrics, piano
from pipeline.core.piano import GRAND, KEY_COUNT

C4, E4, G4 = 39, 43, 46


def roll(*frames: set[int]) -> np.ndarray:
    """(F, 88) bool with the given keys set in each frame."""
    out = np.zeros((len(frames), KEY_COUNT), dtype=bool)
    for index, keys in enumerate(frames):
        out[index, list(keys)] = True
    return out


# ----------------------------------------------------------------------------- hand-worked


def test_hand_worked_example():
    # frame  held      pressed   TP FP FN   precision  recall  F1 = 2TP/(2TP+FP+FN)
    #   0    C4 E4     C4 E4      2  0  0   1          1       1
    #   1    C4 E4     C4         1  0  1   1          1/2     2/3
    #   2    C4        C4 G4      1  1  0   1/2        1       2/3
    #   3    E4        -          0  0  1   1 (0/0)    0       0
    #   4    -         G4         0  1  0   0          1 (0/0) 0
    #   5    -         -          0  0  0   1 (0/0)    1 (0/0) 1 (0/0)
    # means: precision 4.5/6 = 0.75, recall 4.5/6 = 0.75, F1 (10/3)/6 = 5/9.
    truth = roll({C4, E4}, {C4, E4}, {C4}, {E4}, set(), set())
    pred = roll({C4, E4}, {C4}, {C4, G4}, set(), {G4}, set())
    scores = metrics.key_press_scores(pred, truth)
    assert scores.frames == 6
    assert scores.tp.tolist() == [2, 1, 1, 0, 0, 0]
    assert scores.fp.tolist() == [0, 0, 1, 0, 1, 0]
    assert scores.fn.tolist() == [0, 1, 0, 1, 0, 0]
    assert scores.frame_precision.tolist() == pytest.approx([1, 1, 0.5, 1, 0, 1])
    assert scores.frame_recall.tolist() == pytest.approx([1, 0.5, 1, 0, 1, 1])
    assert scores.frame_f1.tolist() == pytest.approx([1, 2 / 3, 2 / 3, 0, 0, 1])
    assert scores.precision == pytest.approx(0.75)
    assert scores.recall == pytest.approx(0.75)
    assert scores.f1 == pytest.approx(5 / 9)


def test_scores_during_notes_use_first_note_on_to_last_note_off():
    # frame  held      pressed      in span
    #   0    -         G4           no (before the first note-on)
    #   1    C4 E4     C4 E4        yes: 1, 1, 1
    #   2    -         -            yes (silent, inside): 1, 1, 1
    #   3    E4        E4 G4        yes: precision 1/2, recall 1, F1 2/3
    #   4    -         C4           no (after the last note-off)
    # means over frames 1-3: precision 2.5/3 = 5/6, recall 1, F1 (8/3)/3 = 8/9.
    held = roll(set(), {C4, E4}, set(), {E4}, set())
    pred = roll({G4}, {C4, E4}, set(), {E4, G4}, {C4})
    assert metrics.note_frame_span(held) == slice(1, 4)
    scores = metrics.key_press_scores_during_notes(pred, held)
    assert scores.frames == 3
    assert scores.precision == pytest.approx(5 / 6)
    assert scores.recall == pytest.approx(1.0)
    assert scores.f1 == pytest.approx(8 / 9)


def test_no_notes_and_no_frames():
    held = roll(set(), set())
    assert metrics.note_frame_span(held) == slice(0, 0)
    scores = metrics.key_press_scores_during_notes(roll({C4}, set()), held)
    assert scores.frames == 0
    assert scores.precision is None and scores.recall is None and scores.f1 is None


def test_mismatched_shapes_are_refused():
    with pytest.raises(ValueError, match="pred and truth"):
        metrics.key_press_scores(np.zeros((3, 88), bool), np.zeros((4, 88), bool))


# ----------------------------------------------------------------------------- properties


def naive_frame_scores(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    """One frame, as scikit-learn's precision_recall_fscore_support(zero_division=1) scores it."""
    tp = int(np.sum(pred & truth))
    fp = int(np.sum(pred & ~truth))
    fn = int(np.sum(~pred & truth))
    precision = tp / (tp + fp) if tp + fp else 1.0
    recall = tp / (tp + fn) if tp + fn else 1.0
    if tp + fp + fn == 0:
        f1 = 1.0
    elif precision + recall == 0:
        f1 = 0.0
    else:
        f1 = 2 * precision * recall / (precision + recall)
    return precision, recall, f1


rolls = st.integers(1, 6).flatmap(
    lambda frames: st.tuples(
        arrays(np.bool_, (frames, 6)),
        arrays(np.bool_, (frames, 6)),
    )
)


@settings(max_examples=200, deadline=None)
@given(pair=rolls)
def test_scores_match_naive_twin_and_lie_in_unit_interval(pair: tuple[np.ndarray, np.ndarray]):
    pred, truth = pair
    scores = metrics.key_press_scores(pred, truth)
    naive = np.array([naive_frame_scores(p, t) for p, t in zip(pred, truth, strict=True)])
    assert scores.frame_precision == pytest.approx(naive[:, 0])
    assert scores.frame_recall == pytest.approx(naive[:, 1])
    assert scores.frame_f1 == pytest.approx(naive[:, 2])
    for value in (scores.precision, scores.recall, scores.f1):
        assert 0.0 <= value <= 1.0


@settings(max_examples=200, deadline=None)
@given(pair=rolls)
def test_f1_is_one_exactly_when_prediction_equals_truth(pair: tuple[np.ndarray, np.ndarray]):
    pred, truth = pair
    scores = metrics.key_press_scores(pred, truth)
    assert (scores.f1 == 1.0) == np.array_equal(pred, truth)
    assert metrics.key_press_scores(truth, truth).f1 == 1.0


@settings(max_examples=200, deadline=None)
@given(pair=rolls)
def test_swapping_prediction_and_truth_swaps_precision_and_recall(
    pair: tuple[np.ndarray, np.ndarray],
):
    pred, truth = pair
    forward = metrics.key_press_scores(pred, truth)
    backward = metrics.key_press_scores(truth, pred)
    assert backward.precision == pytest.approx(forward.recall)
    assert backward.recall == pytest.approx(forward.precision)
    assert backward.f1 == pytest.approx(forward.f1)


# ----------------------------------------------------------------------------- motions


def empty_motion(frames: int) -> np.ndarray:
    return np.full((frames, 2, 21, 3), np.nan)


def test_motion_pressed_keys_uses_the_ten_fingertips():
    joints = empty_motion(3)
    c4 = piano.key_target_point(C4)
    cs4 = piano.key_target_point(C4 + 1)
    down = np.array([0.0, 0.0, -0.008])
    # Frame 0: right index tip (joint 8) presses C4, left thumb tip (joint 4) presses C#4.
    joints[0, 1, 8] = c4 + down
    joints[0, 0, 4] = cs4 + down
    # Frame 1: only a non-tip joint (right index DIP, 7) is low over C4: no press.
    joints[1, 1, 7] = c4 + down
    joints[1, 1, 8] = c4 + np.array([0.0, 0.0, 0.02])
    # Frame 2: right little fingertip (20) presses E4; everything else stays NaN.
    joints[2, 1, 20] = piano.key_target_point(E4) + down
    pressed = metrics.motion_pressed_keys(joints)
    assert pressed.shape == (3, KEY_COUNT)
    assert np.flatnonzero(pressed[0]).tolist() == [C4, C4 + 1]
    assert not pressed[1].any()
    assert np.flatnonzero(pressed[2]).tolist() == [E4]


def test_motion_pressed_keys_threshold_and_geometry():
    joints = empty_motion(2)
    target = piano.key_target_point(C4)
    joints[0, 1, 12] = target - np.array([0.0, 0.0, GRAND.press_threshold - 1e-4])
    joints[1, 1, 12] = target - np.array([0.0, 0.0, GRAND.press_threshold + 1e-4])
    pressed = metrics.motion_pressed_keys(joints)
    assert pressed[:, C4].tolist() == [False, True]
    deep = piano.PianoGeometry(press_fraction=0.9)
    assert not metrics.motion_pressed_keys(joints, geometry=deep).any()


def test_motion_pressed_keys_rejects_bad_shapes():
    with pytest.raises(ValueError, match="joints"):
        metrics.motion_pressed_keys(np.zeros((3, 21, 3)))


# ----------------------------------------------------------------------------- MPJPE


def test_mpjpe_hand_worked():
    truth = np.zeros((2, 2, 21, 3))
    pred = truth.copy()
    # Every joint off by (3, 4, 0) mm = 5 mm except one frame's left hand, off by 12 mm in z.
    pred[..., 0] += 0.003
    pred[..., 1] += 0.004
    pred[1, 0] = [0.0, 0.0, 0.012]
    # 63 joints at 5 mm and 21 at 12 mm: (63 * 5 + 21 * 12) / 84 = 6.75 mm.
    assert metrics.mpjpe_mm(pred, truth) == pytest.approx(6.75)


def test_mpjpe_skips_joints_missing_on_either_side():
    truth = np.zeros((1, 2, 21, 3))
    pred = truth + np.array([0.0, 0.0, 0.002])
    pred[0, 0] = np.nan  # the whole left hand missing in the prediction
    truth[0, 1, :20, 1] = np.nan  # only the right little fingertip left in the truth
    assert metrics.mpjpe_mm(pred, truth) == pytest.approx(2.0)
    truth[0, 1, 20, 0] = np.nan
    assert metrics.mpjpe_mm(pred, truth) is None
