"""The PIG fingering format: spelling, writing, reading, refusing."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.midi import Notes
from pipeline.reconstruction.fingering import NoteFingering
from pipeline.reconstruction.pig import (
    PIG_HEADER,
    UNKNOWN_OFFSET_VELOCITY,
    KeySignature,
    midi_key_signatures,
    parse_spelled_pitch,
    read_pig,
    spell_pitch,
    write_pig,
)
from tests.pipeline import midi_files as smf

# ----------------------------------------------------------------------------------------------
# Spelling


@pytest.mark.parametrize(
    ("pitch", "fifths", "name"),
    [
        (60, 0, "C4"),
        (21, 0, "A0"),
        (108, 0, "C8"),
        (61, 0, "C#4"),
        (61, -1, "Db4"),
        (70, -1, "Bb4"),  # F major
        (70, 1, "A#4"),  # G major: an accidental, as a sharp
        (66, 1, "F#4"),
        (58, -2, "Bb3"),
        (63, -3, "Eb4"),
        (68, 4, "G#4"),  # E major
        (65, 6, "E#4"),  # F# major writes F as E#
        (59, -6, "Cb4"),  # Gb major writes B as Cb, an octave number up
        (60, 7, "B#3"),  # C# major writes C as B#, an octave number down
        (0, 0, "C-1"),
    ],
)
def test_pitches_are_spelled_from_the_key(pitch, fifths, name):
    assert spell_pitch(pitch, fifths) == name
    assert parse_spelled_pitch(name) == pitch


def test_every_pitch_in_every_key_spells_and_parses_back():
    for fifths in range(-7, 8):
        for pitch in range(128):
            name = spell_pitch(pitch, fifths)
            assert parse_spelled_pitch(name) == pitch, (pitch, fifths, name)
            assert ("b" in name[1:]) <= (fifths < 0) and ("#" in name) <= (fifths >= 0)


def test_double_accidentals_parse_and_nonsense_does_not():
    assert parse_spelled_pitch("C##4") == 62
    assert parse_spelled_pitch("Dbb4") == 60
    for bad in ("H4", "C", "c4", "C#", "C4.5", "C#b4", "G#9", ""):
        with pytest.raises(ValueError):
            parse_spelled_pitch(bad)
    with pytest.raises(ValueError, match=r"-7\.\.7"):
        spell_pitch(60, 8)


# ----------------------------------------------------------------------------------------------
# Writing and reading back


def _notes_and_fingering():
    # Given out of order: the writer sorts by onset, then pitch.
    notes = Notes(
        [1.0, 0.0, 0.5, 0.5, 1.0, 2.0],
        [1.5, 0.4, 0.9, 1.25, 1.5, 2.1],
        [64, 45, 70, 61, 52, 66],
        [90, 40, 64, 70, 71, 80],
    )
    fingering = NoteFingering(
        np.array([1, 0, 1, 1, 0, -1]),
        np.array([5, 5, 4, 1, 2, 0]),
        np.array([0.9, 1.0, 0.7, 1.0, 0.8, 0.0]),
    )
    return notes, fingering


def test_a_written_file_reads_back(tmp_path):
    notes, fingering = _notes_and_fingering()
    path = tmp_path / "take_fingering.txt"
    write_pig(path, notes, fingering)
    back = read_pig(path)
    order = np.lexsort((notes.pitch, notes.onset_s))
    np.testing.assert_array_equal(back.ids, np.arange(len(notes)))
    np.testing.assert_allclose(back.notes.onset_s, notes.onset_s[order], atol=5e-7)
    np.testing.assert_allclose(back.notes.offset_s, notes.offset_s[order], atol=5e-7)
    np.testing.assert_array_equal(back.notes.pitch, notes.pitch[order])
    np.testing.assert_array_equal(back.notes.velocity, notes.velocity[order])
    np.testing.assert_array_equal(back.pig_finger, fingering.pig_finger[order])
    np.testing.assert_array_equal(back.release_finger, fingering.pig_finger[order])
    np.testing.assert_array_equal(back.offset_velocity, UNKNOWN_OFFSET_VELOCITY)
    # Channel 0 right, 1 left; the unknown F#4 goes to the right hand (middle C and up).
    np.testing.assert_array_equal(back.notes.channel, [1, 0, 0, 1, 0, 0])
    assert back.spelled == ("A2", "C#4", "A#4", "E3", "E4", "F#4")


def test_the_lines_are_pig_s_own(tmp_path):
    notes, fingering = _notes_and_fingering()
    path = tmp_path / "take_fingering.txt"
    write_pig(path, notes, fingering, key_signatures=-1)
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[0] == PIG_HEADER == "//Version: PianoFingering_v170101"
    assert lines[1].split("\t") == ["0", "0.000000", "0.400000", "A2", "40", "80", "1", "-5"]
    assert lines[2] == "1\t0.500000\t1.250000\tDb4\t70\t80\t0\t1"
    assert lines[3].split("\t")[3] == "Bb4"
    assert lines[6].split("\t")[6:] == ["0", "0"]  # unknown finger
    assert len(lines) == 1 + len(notes)


def test_key_signatures_change_the_spelling_from_their_time_on(tmp_path):
    notes = Notes([0.0, 1.0, 2.0], [0.5, 1.5, 2.5], [61, 61, 61])
    path = tmp_path / "f.txt"
    signatures = [KeySignature(0.0, 2), KeySignature(1.0, -3)]
    write_pig(path, notes, NoteFingering.from_pig_finger([2, 2, 2]), key_signatures=signatures)
    assert read_pig(path).spelled == ("C#4", "Db4", "Db4")


def test_key_signatures_are_read_from_a_midi_file(tmp_path):
    # 480 ticks per beat at 120 bpm: a beat is 0.5 s. E-flat major, then A major at beat 4.
    eb_major = b"\xff\x59\x02" + bytes([256 - 3, 0])
    a_major = b"\xff\x59\x02" + bytes([3, 0])
    track = smf.track(
        [(0, smf.tempo(500_000)), (0, eb_major), (0, smf.on(63)), (480, smf.off(63))]
        + [(1440, a_major), (0, smf.on(61)), (480, smf.off(61))]
    )
    path = tmp_path / "keys.mid"
    path.write_bytes(smf.smf(0, [track]))
    assert midi_key_signatures(path) == (KeySignature(0.0, -3), KeySignature(2.0, 3))


def test_writing_is_atomic_and_refuses_a_fingering_of_other_notes(tmp_path):
    notes, fingering = _notes_and_fingering()
    path = tmp_path / "f.txt"
    path.write_text("old", encoding="utf-8")
    with pytest.raises(ValueError, match="5 fingers for 6 notes"):
        write_pig(path, notes, NoteFingering.unknown(5))
    assert path.read_text(encoding="utf-8") == "old"
    write_pig(path, notes, fingering)
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]


# ----------------------------------------------------------------------------------------------
# Reading files written by hand, as the dataset's are

SNIPPET = """//Version: PianoFingering_v170101
//Piece: example
# a comment
0\t0.000000\t0.237500\tE5\t64\t80\t0\t5
1\t0.237500\t0.475000\tD#5\t64\t80\t0\t4
2\t0.475000\t1.187500\tA2\t64\t80\t1\t-5

3\t0.712500\t1.425000\tBb3\t70\t80\t1\t-2_-1
4\t0.712500\t1.425000\tC4\t70\t80\t0\t3_1
5\t1.425000\t1.500000\tF##4\t50\t80\t1\t-3_2
"""


def test_a_hand_written_snippet_is_parsed(tmp_path):
    path = tmp_path / "001-1_fingering.txt"
    path.write_text(SNIPPET, encoding="utf-8")
    pig = read_pig(path)
    np.testing.assert_array_equal(pig.ids, [0, 1, 2, 3, 4, 5])
    np.testing.assert_array_equal(pig.notes.pitch, [76, 75, 45, 58, 60, 67])
    np.testing.assert_allclose(pig.notes.onset_s, [0, 0.2375, 0.475, 0.7125, 0.7125, 1.425])
    np.testing.assert_allclose(pig.notes.offset_s[2], 1.1875)
    np.testing.assert_array_equal(pig.notes.velocity, [64, 64, 64, 70, 70, 50])
    np.testing.assert_array_equal(pig.notes.channel, [0, 0, 1, 1, 0, 1])
    np.testing.assert_array_equal(pig.pig_finger, [5, 4, -5, -2, 3, -3])
    np.testing.assert_array_equal(pig.release_finger, [5, 4, -5, -1, 1, -2])
    np.testing.assert_array_equal(pig.fingering.hand, [1, 1, 0, 0, 1, 0])
    np.testing.assert_array_equal(pig.fingering.finger, [5, 4, 5, 2, 3, 3])
    assert pig.spelled[1] == "D#5" and pig.spelled[3] == "Bb3"


def test_a_file_of_only_the_header_has_no_notes(tmp_path):
    path = tmp_path / "f.txt"
    path.write_text(PIG_HEADER + "\n", encoding="utf-8")
    pig = read_pig(path)
    assert len(pig.notes) == 0 and len(pig.fingering) == 0


@pytest.mark.parametrize(
    ("line", "problem"),
    [
        ("0\t0.0\t0.5\tC4\t64\t80\t0", "line 3: 7 fields, a PIG note line has 8"),
        ("0\t0.0\t0.5\tC4\t64\t80\t0\t1\t9", "line 3: 9 fields"),
        ("x\t0.0\t0.5\tC4\t64\t80\t0\t1", "line 3: note ID 'x' is not an integer"),
        ("0\tsoon\t0.5\tC4\t64\t80\t0\t1", "line 3: onset time 'soon' is not a number"),
        ("0\t0.0\tnan\tC4\t64\t80\t0\t1", "line 3: offset time 'nan' is not finite"),
        ("0\t1.0\t0.5\tC4\t64\t80\t0\t1", "line 3: offset 0.5 s before onset 1 s"),
        ("0\t0.0\t0.5\tH4\t64\t80\t0\t1", "line 3: not a spelled pitch: 'H4'"),
        ("0\t0.0\t0.5\tC4\t128\t80\t0\t1", "line 3: onset velocity 128 is not 0..127"),
        ("0\t0.0\t0.5\tC4\t64\t80\t2\t1", "line 3: channel 2 is not 0..1"),
        ("0\t0.0\t0.5\tC4\t64\t80\t0\t6", "line 3: finger '6' is not -5..5"),
        ("0\t0.0\t0.5\tC4\t64\t80\t0\t1_x", "line 3: finger '1_x'"),
    ],
)
def test_a_malformed_line_is_refused_naming_the_file_and_line(tmp_path, line, problem):
    path = tmp_path / "bad.txt"
    path.write_text(f"{PIG_HEADER}\n1\t0.0\t0.1\tA4\t64\t80\t0\t2\n{line}\n", encoding="utf-8")
    with pytest.raises(InputError) as caught:
        read_pig(path)
    assert str(caught.value).startswith(f"{path}: {problem}")
    assert "\n" not in str(caught.value)


def test_files_that_are_not_pig_files_are_refused(tmp_path):
    empty = tmp_path / "empty.txt"
    empty.write_text("", encoding="utf-8")
    binary = tmp_path / "binary.txt"
    binary.write_bytes(b"\xff\xfe\x00\x01garbage")
    for path, problem in (
        (empty, "the file is empty"),
        (binary, "not UTF-8 text"),
        (tmp_path / "missing.txt", "no such file"),
        (tmp_path, "is a folder"),
    ):
        with pytest.raises(InputError, match=problem) as caught:
            read_pig(path)
        assert caught.value.path == str(path)
