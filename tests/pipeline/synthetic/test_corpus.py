"""Corpus mode: the exercises are the music they claim to be; a corpus reads back and plays."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest
import torch

from pipeline.core.errors import InputError
from pipeline.core.metrics import key_press_scores_during_notes, motion_pressed_keys
from pipeline.core.midi import Notes, piano_roll
from pipeline.core.progress import Cancelled, Progress
from pipeline.data.dataset import read_dataset
from pipeline.synthetic import corpus
from pipeline.synthetic.corpus import Score, score_from_exercise, write_corpus
from pipeline.synthetic.exercises import (
    KINDS,
    arpeggio,
    block_chords,
    broken_chords,
    chain,
    exercise_program,
    hanon,
    octave_scale,
    scale,
)
from pipeline.synthetic.pianist.performer import perform
from pipeline.synthetic.pianist.pose_solver import SolverWeights

MAJOR = {0, 2, 4, 5, 7, 9, 11}


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """The solver's small operations run far faster on one thread of a busy machine."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


HARMONIC_MINOR = {0, 2, 3, 5, 7, 8, 11}


def _part(exercise, hand):
    mine = exercise.hands == hand
    return exercise.notes.onset_s[mine], exercise.notes.pitch[mine].astype(int)


# ----------------------------------------------------------------------------------------------
# Exercises


def test_a_c_major_scale_has_its_pitches_in_both_hands_an_octave_apart():
    exercise = scale("C4", "major", octaves=1, tempo_bpm=60, per_beat=2)
    _, right = _part(exercise, 1)
    left_onsets, left = _part(exercise, 0)
    assert right.tolist() == [60, 62, 64, 65, 67, 69, 71, 72, 71, 69, 67, 65, 64, 62, 60]
    assert left.tolist() == (right - 12).tolist()
    np.testing.assert_allclose(np.diff(left_onsets), 0.5)  # eighths at 60 bpm


@pytest.mark.parametrize(("tonic", "mode"), [("D4", "major"), ("Bb3", "major"), ("F#4", "minor")])
def test_scales_stay_in_their_key_and_span_their_octaves(tonic, mode):
    from pipeline.data.pieces import parse_pitch

    root = parse_pitch(tonic)
    exercise = scale(tonic, mode, octaves=2, hands="right")
    pitches = exercise.notes.pitch.astype(int)
    allowed = MAJOR if mode == "major" else HARMONIC_MINOR
    assert {(p - root) % 12 for p in pitches} == allowed
    assert pitches.min() == root and pitches.max() == root + 24
    assert np.all(exercise.hands == 1)


def test_two_octaves_apart_and_one_hand_alone():
    apart = scale("G4", gap_octaves=2)
    assert (_part(apart, 1)[1] - _part(apart, 0)[1] == 24).all()
    alone = scale("G4", hands="left")
    assert np.all(alone.hands == 0) and alone.notes.pitch.min() == 67 - 12


def test_an_arpeggio_plays_the_tonic_triad():
    exercise = arpeggio("A3", "minor", octaves=2, hands="right")
    pitches = exercise.notes.pitch.astype(int)
    assert {(p - 57) % 12 for p in pitches} == {0, 3, 7}
    assert pitches[0] == 57 and pitches.max() == 57 + 24


def test_octaves_sound_together_an_octave_apart_in_each_hand():
    exercise = octave_scale("D4", hands="both", gap_octaves=2)
    notes = exercise.notes
    for hand in (0, 1):
        onsets, pitches = _part(exercise, hand)
        for t in np.unique(onsets):
            chord = np.sort(pitches[onsets == t])
            assert chord[1] - chord[0] == 12
    assert len(np.unique(notes.onset_s)) == 15


def test_block_chords_are_i_iv_v_i_with_the_left_hand_below():
    exercise = block_chords("C4", "major", repeats=1)
    notes = exercise.notes
    expected = [{0, 4, 7}, {5, 9, 0}, {7, 11, 2}, {0, 4, 7}]
    onsets = np.unique(notes.onset_s)
    assert len(onsets) == 4
    for t, triad in zip(onsets, expected, strict=True):
        at = notes.onset_s == t
        right = notes.pitch[at & (exercise.hands == 1)].astype(int)
        left = notes.pitch[at & (exercise.hands == 0)].astype(int)
        assert {p % 12 for p in right} == triad and len(right) == 3
        assert left.max() < right.min()
        assert (left[0] - [0, 5, 7, 0][list(onsets).index(t)]) % 12 == 0  # the bass is the root


def test_broken_chords_use_only_chord_tones():
    exercise = broken_chords("E4", "minor", repeats=1)
    right_onsets, right = _part(exercise, 1)
    first_beat = right[right_onsets < 60 / 80 * 1.99]
    assert {p % 12 for p in first_beat} == {4, 7, 11}  # E minor


def test_hanon_one_begins_as_written():
    exercise = hanon(1, "C4", hands="right", octaves=1)
    pitches = exercise.notes.pitch.astype(int).tolist()
    assert pitches[:16] == [60, 64, 65, 67, 69, 67, 65, 64, 62, 65, 67, 69, 71, 69, 67, 65]
    assert pitches[-1] == 60
    np.testing.assert_allclose(np.diff(exercise.notes.onset_s[:5]), 60 / 80 / 4)


def test_a_program_fills_its_minutes_with_every_kind_on_the_keyboard():
    program = exercise_program(6.0, seed=3)
    assert sum(e.duration_s for e in program) >= 360
    assert {e.kind for e in program} == set(KINDS)
    for exercise in program:
        assert exercise.notes.on_keyboard.all()
        assert len(exercise.hands) == len(exercise.notes)
        assert np.all(np.diff(exercise.notes.onset_s) >= 0)
    again = exercise_program(6.0, seed=3)
    assert [e.name for e in again] == [e.name for e in program]
    assert [e.name for e in exercise_program(6.0, seed=4)] != [e.name for e in program]


def test_chain_plays_one_after_the_other():
    a, b = scale("C4", octaves=1), arpeggio("C4", octaves=1)
    both = chain([a, b], gap_beats=1.0)
    assert len(both.notes) == len(a.notes) + len(b.notes)
    second = both.notes.onset_s[len(a.notes) :]
    assert second.min() == pytest.approx(a.duration_s + 60 / a.tempo_bpm)
    assert both.kind == "mixed"


# ----------------------------------------------------------------------------------------------
# Planning and windows


def test_windows_cover_the_piece_and_overlap():
    assert corpus._windows(90, 60, 10) == [(0, 90)]  # up to one and a half windows: one
    windows = corpus._windows(1000, 240, 60)
    assert windows[0][0] == 0 and windows[-1][1] == 1000
    for (_, end), (start, _) in itertools.pairwise(windows):
        assert end - start == 60
    assert max(e - s for s, e in windows) <= 240


def test_blending_keeps_agreeing_windows_and_fades_between_others():
    windows = corpus._windows(1000, 240, 60)
    same = [np.full((e - s, 2, 27), 0.5) for s, e in windows]
    np.testing.assert_allclose(corpus._blend(same, windows, 1000), 0.5)
    ramps = [np.full((e - s, 2, 27), float(k)) for k, (s, e) in enumerate(windows)]
    blended = corpus._blend(ramps, windows, 1000)[:, 0, 0]
    assert np.all(np.diff(blended) >= -1e-12)  # monotone: no jump back across a seam
    assert blended[0] == 0 and blended[-1] == len(windows) - 1
    assert np.max(np.abs(np.diff(blended))) < 0.1  # no step at a seam


def test_the_corpus_plans_and_solves_as_perform_does():
    notes = Notes([0.5, 0.8, 1.1, 1.1], [0.75, 1.05, 1.5, 1.5], [60, 62, 64, 48], 70)
    hands = np.array([1, 1, 1, 0], dtype=np.int8)
    frames = 100
    betas = np.zeros((2, 10))
    solver = SolverWeights(iterations=15)
    reference = perform(notes, np.arange(frames) / 59.94, hands=hands, betas=betas, solver=solver)
    plan = corpus._plan(notes, hands, frames, 1.0)
    window = corpus._window(plan, slice(0, frames), betas, piano_roll(notes, 59.94, frames))
    solved = corpus._solve_window(window, corpus.CorpusSolver(first=solver, retry=None))
    np.testing.assert_array_equal(plan.fingers, reference.fingers)
    np.testing.assert_allclose(solved.dofs, reference.poses.dofs, atol=1e-9)
    assert not solved.retried


def test_notes_of_one_key_never_overlap_after_resolving():
    notes = Notes([0.0, 0.01, 0.5, 0.7], [1.0, 0.4, 0.9, 1.2], [60, 60, 62, 62], 70)
    hands = np.array([1, 0, 1, 0], dtype=np.int8)
    resolved, kept_hands = corpus._resolve_same_key(notes, hands)
    assert len(resolved) == 3  # the second C, struck with the first, is dropped
    assert kept_hands.tolist() == [1, 1, 0]
    d = resolved[resolved.pitch == 62]
    assert d.offset_s[0] <= d.onset_s[1]


# ----------------------------------------------------------------------------------------------
# Writing a corpus


def _tiny_sources() -> list[Score]:
    """Two exercises of about three seconds."""
    return [
        score_from_exercise(scale("C4", octaves=1, tempo_bpm=132, per_beat=2)),
        score_from_exercise(block_chords("G4", tempo_bpm=150, beats_per_chord=1, repeats=1)),
    ]


@pytest.fixture(scope="module")
def tiny_corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus") / "tiny"
    report = write_corpus(root, _tiny_sources(), seed=1, workers=1)
    return root, report


def test_a_tiny_corpus_reads_back_and_plays_its_notes(tiny_corpus):
    root, report = tiny_corpus
    pieces = list(read_dataset(root))
    assert [p.piece_id for p in pieces] == ["001", "002"]
    assert [p.piece_id for p in report.pieces] == ["001", "002"]
    for piece, written in zip(pieces, report.pieces, strict=True):
        assert "piano frame" in piece.frame_note
        assert 3.0 < piece.duration_s < 7.0
        held = piano_roll(piece.notes, piece.fps, piece.frames)
        f1 = key_press_scores_during_notes(motion_pressed_keys(piece.joints), held).f1
        assert f1 >= 0.97
        assert written.f1 == pytest.approx(f1, abs=0.01)
        studio = piece.metadata.extra["furelise_studio"]
        assert studio["f1_ground_truth"] == pytest.approx(written.f1)
        extra = piece.extra["furelise_studio"]
        assert extra["dofs"].shape == (piece.frames, 2, 27)
        assert set(np.unique(extra["hands"])) <= {0, 1}
        assert len(extra["fingers"]) == len(piece.notes)
        # The first note comes after the lead-in; frame 0 is MIDI time 0.
        assert piece.notes.onset_s.min() == pytest.approx(corpus.LEAD_IN_S, abs=0.05)
    assert report.motion_s == pytest.approx(sum(p.duration_s for p in pieces), abs=0.05)
    assert report.wall_s > 0 and report.warnings == ()


def test_the_tiny_corpus_keeps_the_scores_hands(tiny_corpus):
    root, _ = tiny_corpus
    piece = next(iter(read_dataset(root)))
    hands = piece.extra["furelise_studio"]["hands"]
    pitch = piece.notes.pitch.astype(int)
    # The scale in both hands an octave apart: each hand's line in time order is the other's.
    assert (pitch[hands == 1] - pitch[hands == 0] == 12).all()
    assert pitch[hands == 1].min() == 60


def test_the_labels_of_each_note_are_those_the_motion_plays(tiny_corpus):
    from pipeline.reconstruction.fingering import fingering_from_motion

    root, _ = tiny_corpus
    for piece in read_dataset(root):
        extra = piece.extra["furelise_studio"]
        played = fingering_from_motion(piece.joints, piece.notes, piece.fps)
        # In midi.mid's order as read back: chord notes struck together included.
        assert played.agreement(extra["hands"], extra["fingers"]) >= 0.97


def test_worker_processes_write_what_this_process_writes(tmp_path):
    source = [score_from_exercise(scale("E4", octaves=1, tempo_bpm=200, per_beat=2, hands="right"))]
    solver = corpus.CorpusSolver(first=SolverWeights(iterations=5), retry=None)
    here = write_corpus(tmp_path / "here", source, workers=1, solver=solver)
    pool = write_corpus(tmp_path / "pool", source, workers=2, solver=solver)
    assert pool.workers == 2 and here.pieces == pool.pieces
    (a,), (b,) = read_dataset(tmp_path / "here"), read_dataset(tmp_path / "pool")
    np.testing.assert_array_equal(a.joints, b.joints)


def test_a_cancelled_corpus_writes_nothing(tmp_path):
    progress = Progress()
    progress.cancel()
    with pytest.raises(Cancelled):
        write_corpus(tmp_path / "c", _tiny_sources()[:1], workers=1, progress=progress)
    assert list(tmp_path.iterdir()) == []


def _files(root):
    """Every file under ``root`` by its relative path, with its bytes."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _interrupted_after_one_piece(root, **kwargs):
    """Start the two tiny pieces at ``root``, cancelling once the first is written."""
    progress = Progress(lambda _, message: message.startswith("1/2") and progress.cancel())
    with pytest.raises(Cancelled):
        write_corpus(root, _tiny_sources(), workers=1, progress=progress, **kwargs)


def test_an_interrupted_corpus_resumed_writes_what_an_uninterrupted_one_writes(tmp_path):
    solver = corpus.CorpusSolver(first=SolverWeights(iterations=5), retry=None)
    whole = write_corpus(tmp_path / "whole", _tiny_sources(), seed=1, workers=1, solver=solver)
    _interrupted_after_one_piece(tmp_path / "cut", seed=1, solver=solver)
    partial = tmp_path / ".cut.partial"
    assert not (tmp_path / "cut").exists()
    assert [p.name for p in partial.iterdir() if not p.name.startswith(".")] == ["001"]
    # Without resume an unfinished corpus is not thrown away.
    with pytest.raises(InputError, match=r"unfinished corpus of 1 pieces.*--resume"):
        write_corpus(tmp_path / "cut", _tiny_sources(), seed=1, workers=1, solver=solver)
    heard = []
    resumed = write_corpus(
        tmp_path / "cut",
        _tiny_sources(),
        seed=1,
        workers=1,
        solver=solver,
        resume=True,
        note=heard.append,
    )
    assert resumed.resumed == 1 and "1 of 2 pieces" in heard[0]
    assert resumed.pieces == whole.pieces
    assert _files(tmp_path / "cut") == _files(tmp_path / "whole")
    assert not partial.exists()
    # A finished corpus of the same settings is left as it is.
    again = write_corpus(
        tmp_path / "cut", _tiny_sources(), seed=1, workers=1, solver=solver, resume=True
    )
    assert again.resumed == 2 and again.pieces == whole.pieces


@pytest.mark.parametrize(
    ("kwargs", "expected"),
    [
        ({"seed": 2}, "seed 1, not 2"),
        ({"seed": 1, "hand_scales": (0.9,)}, "hand scales 1, not 0.9"),
        ({"seed": 1, "max_minutes": 1.0}, "max minutes None, not 1.0"),
    ],
)
def test_an_unfinished_corpus_of_other_settings_is_not_resumed(tmp_path, kwargs, expected):
    solver = corpus.CorpusSolver(first=SolverWeights(iterations=5), retry=None)
    _interrupted_after_one_piece(tmp_path / "c", seed=1, solver=solver)
    with pytest.raises(
        InputError,
        match=rf"^{re.escape(str(tmp_path / '.c.partial'))}: cannot resume.*{re.escape(expected)}",
    ):
        write_corpus(tmp_path / "c", _tiny_sources(), solver=solver, resume=True, **kwargs)
    assert len(list((tmp_path / ".c.partial").glob("00*"))) == 1


@pytest.mark.parametrize(
    ("kwargs", "expected"),
    [
        ({"hand_scales": (2.0,)}, "hand scales"),
        ({"tempi": (0.0,)}, "tempo factors"),
        ({"workers": 0}, "workers"),
    ],
)
def test_bad_settings_are_refused(tmp_path, kwargs, expected):
    with pytest.raises(InputError, match=expected):
        write_corpus(tmp_path / "c", _tiny_sources(), **kwargs)


def test_a_folder_that_is_not_a_corpus_is_not_replaced(tmp_path):
    (tmp_path / "mine.txt").write_text("keep")
    with pytest.raises(InputError, match="not empty"):
        write_corpus(tmp_path, _tiny_sources())
    assert (tmp_path / "mine.txt").read_text() == "keep"


def test_variants_multiply_and_max_minutes_stops_early():
    sources = _tiny_sources()
    jobs, _ = corpus._jobs(sources, (1.0, 2.0), (0.9, 1.1), None, seed=0)
    assert len(jobs) == 8
    assert {j.subject_id for j in jobs} == {0, 1}
    fast = next(j for j in jobs if j.tempo_factor == 2.0 and j.score is sources[0])
    slow = next(j for j in jobs if j.tempo_factor == 1.0 and j.score is sources[0])
    assert fast.notes.end_s - corpus.LEAD_IN_S < 0.6 * (slow.notes.end_s - corpus.LEAD_IN_S)
    few, _ = corpus._jobs(sources, (1.0,), (1.0,), 0.01, seed=0)
    assert len(few) == 1


def test_bach_chorales_give_each_hand_at_most_an_octave():
    pytest.importorskip("music21")
    (chorale,) = corpus.bach_chorales(1)
    notes, hands = chorale.notes, chorale.hands
    assert chorale.composer == "Johann Sebastian Bach" and len(notes) > 100
    assert notes.on_keyboard.all() and set(np.unique(hands)) == {0, 1}
    for t in np.unique(notes.onset_s):
        sounding = (notes.onset_s <= t) & (notes.offset_s > t)
        for hand in (0, 1):
            pitches = notes.pitch[sounding & (hands == hand)].astype(int)
            if len(pitches):
                assert pitches.max() - pitches.min() <= 12
        top, bottom = (
            np.argmax(np.where(sounding, notes.pitch, -1)),
            np.argmin(np.where(sounding, notes.pitch, 999)),
        )
        assert hands[top] == 1 and hands[bottom] == 0  # soprano right, bass left


def test_chorale_voices_go_to_the_other_hand_beyond_an_octave():
    # Soprano 67, alto 62, tenor 59, bass 43: the tenor is a tenth above the bass.
    notes = Notes([0, 0, 0, 0], [1, 1, 1, 1], [67, 62, 59, 43], 64)
    hands = corpus._hands_for_voices(notes, np.array([0, 1, 2, 3]))
    assert hands.tolist() == [1, 1, 1, 0]
    close = Notes([0, 0, 0, 0], [1, 1, 1, 1], [67, 62, 55, 48], 64)
    assert corpus._hands_for_voices(close, np.array([0, 1, 2, 3])).tolist() == [1, 1, 0, 0]
