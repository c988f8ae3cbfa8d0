"""The virtual pianist's motion: it plays the notes, within the hand's limits, smoothly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.core.hand_dofs import dof_limits
from pipeline.core.hand_model import HandModel
from pipeline.core.metrics import key_press_scores_during_notes, motion_pressed_keys
from pipeline.core.midi import Notes, piano_roll
from pipeline.core.skeleton import SIDES
from pipeline.synthetic.corpus import Score, perform_score, score_from_exercise
from pipeline.synthetic.exercises import block_chords
from pipeline.synthetic.pianist.performer import perform, plan_performance
from pipeline.synthetic.pianist.pose_solver import SolverWeights, solve_poses
from pipeline.synthetic.repertoire import two_octave_leaps

FPS = 59.94


def passage() -> tuple[Notes, np.ndarray]:
    """Two seconds: a right-hand run over a left-hand chord and a bass line, hands close."""
    run = [72, 74, 76, 77, 79, 77, 76, 74, 72, 71, 72]
    onset_r = 0.5 + np.arange(len(run)) * 0.12
    left = [[48, 52, 55], [47, 50, 55], [48, 52, 55]]
    onset_l = [0.5, 1.0, 1.5]
    onset, offset, pitch, hands = [], [], [], []
    for t, p in zip(onset_r, run, strict=True):
        onset.append(t), offset.append(t + 0.1), pitch.append(p), hands.append(1)
    for t, chord in zip(onset_l, left, strict=True):
        for p in chord:
            onset.append(t), offset.append(t + 0.45), pitch.append(p), hands.append(0)
    notes = Notes(onset, offset, pitch, 70)
    order = np.lexsort((notes.pitch, notes.onset_s))
    return notes[order], np.array(hands, dtype=np.int8)[order]


@pytest.fixture(scope="module")
def played():
    notes, hands = passage()
    times = np.arange(int(2.6 * FPS)) / FPS
    return notes, perform(notes, times, hands=hands)


def test_it_presses_the_keys_the_notes_hold(played):
    notes, motion = played
    held = piano_roll(notes, FPS, len(motion.times_s))
    scores = key_press_scores_during_notes(motion_pressed_keys(motion.poses.joints), held)
    assert scores.f1 >= 0.97


def test_poses_stay_within_the_joint_limits(played):
    _, motion = played
    lo, hi = (x.numpy() for x in dof_limits(torch.float64, "cpu"))
    dofs = motion.poses.dofs
    assert np.all(dofs >= lo - 1e-9) and np.all(dofs <= hi + 1e-9)


def test_motion_is_smooth(played):
    _, motion = played
    joints = motion.poses.joints
    speed = np.linalg.norm(np.diff(joints, axis=0), axis=-1) * FPS  # m/s
    # Pianists' fingertips rarely exceed about 1 m/s; wrists reach that only in leaps.
    assert np.percentile(speed, 99) < 1.2
    assert np.max(speed[:, :, 0]) < 1.5


def test_the_hands_never_touch(played):
    _, motion = played
    joints = motion.poses.joints
    gaps = np.linalg.norm(joints[:, 0, :, None] - joints[:, 1, None, :], axis=-1)
    assert gaps.min() > 0.015


def test_each_note_has_a_finger_of_its_hand(played):
    notes, motion = played
    assert set(np.unique(motion.fingers)) <= {1, 2, 3, 4, 5}
    assert len(motion.fingers) == len(notes)


def test_both_hands_leap_two_octaves_every_eighth_and_press_every_key():
    # 112 bpm: each hand crosses two octaves in about 0.13 s between notes; the largest hand
    # is the hardest (its wrist has the farthest to go from one chord's reach to the next).
    score = two_octave_leaps(bars=2)
    played = perform_score(Score("leaps", "test", score.notes, hands=score.hands), hand_scale=1.1)
    assert played.f1 >= 0.97
    notes = played.notes
    pressed = motion_pressed_keys(played.joints)
    # No note is missed whole: each has its key down in most of its frames.
    for onset, offset, key in zip(notes.onset_s, notes.offset_s, notes.key, strict=True):
        frames = pressed[int(np.ceil(onset * FPS)) : int(np.ceil(offset * FPS)), int(key)]
        assert frames.mean() >= 0.7


def test_the_first_and_last_frame_of_every_note_press_its_key(played):
    # The frames nearest a note's onset and offset (4 ms or more away) are where a fingertip a
    # millimetre short of its key's press depth loses the frame: they are held to it too.
    _, motion = played
    times, notes = motion.times_s, motion.notes
    pressed = motion_pressed_keys(motion.poses.joints)
    for onset, offset, key in zip(notes.onset_s, notes.offset_s, notes.key, strict=True):
        first, last = np.searchsorted(times, onset), np.searchsorted(times, offset) - 1
        assert pressed[first, int(key)] and pressed[last, int(key)]


def test_a_small_hand_holds_every_note_of_close_block_chords():
    # Close triads with a black key in the middle (A, D and E major) at hand 0.9: with the
    # wrist's position in metres among the solver's variables, 120 iterations left a ring or
    # index finger beside its black key for the whole chord (F1 0.96).
    played = perform_score(score_from_exercise(block_chords("A3", tempo_bpm=108)), hand_scale=0.9)
    assert played.f1 >= 0.99
    pressed = motion_pressed_keys(played.joints)
    notes = played.notes
    for onset, offset, key in zip(notes.onset_s, notes.offset_s, notes.key, strict=True):
        frames = pressed[int(np.ceil(onset * FPS)) : int(np.ceil(offset * FPS)), int(key)]
        assert frames.mean() >= 0.8


def test_a_solve_goes_on_from_the_poses_it_is_given():
    # The corpus's retry goes on from its first solve's poses.
    notes, hands = passage()
    times = np.arange(int(2.6 * FPS)) / FPS
    plan = plan_performance(notes, times, hands=hands)
    models = tuple(HandModel(side, dtype=torch.float64) for side in SIDES)
    args = (plan.tips, plan.weights, plan.pressing, plan.centre, models, np.zeros((2, 10)))
    depth = {"press_z": plan.press_z, "down": plan.down}
    first = solve_poses(*args, **depth, solver=SolverWeights(iterations=15))
    again = solve_poses(*args, **depth, solver=SolverWeights(iterations=15), initial=first.dofs)
    pressing = plan.pressing
    assert np.mean(again.tip_error_mm[pressing]) < 0.95 * np.mean(first.tip_error_mm[pressing])
