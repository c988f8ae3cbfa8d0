"""Tests for pipeline.core.midi: reading, writing and the 88-key rolls."""

from __future__ import annotations

import math
import os
from fractions import Fraction
from pathlib import Path

import mido
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.errors import InputError
from pipeline.core.midi import (
    SOFT,
    Note,
    Notes,
    Pedal,
    TempoMap,
    clip_pedals,
    cut_window,
    duration_weighted_roll,
    piano_roll,
    read_midi,
    resolve_overlaps,
    roll_to_notes,
    write_midi,
)
from tests.pipeline import midi_files as mf

REPO = Path(__file__).resolve().parents[3]


def write(folder: Path, data: bytes, name: str = "piece.mid") -> Path:
    path = folder / name
    path.write_bytes(data)
    return path


def records(notes: Notes) -> list[tuple[float, float, int, int, int, int]]:
    """Notes as rounded tuples, for exact comparisons of small examples."""
    return [
        (round(n.onset_s, 9), round(n.offset_s, 9), n.pitch, n.velocity, n.channel, n.track)
        for n in notes
    ]


def only_warning(perf, text: str) -> str:
    hits = [w for w in perf.warnings if text in w]
    assert len(hits) == 1, perf.warnings
    return hits[0]


# ----------------------------------------------------------------------------------------------
# Reading: timing


def test_type0_notes_in_seconds_at_the_default_tempo(tmp_path: Path) -> None:
    # 480 ticks per beat, no tempo event: 120 bpm, so 480 ticks = 0.5 s.
    events = [(0, mf.on(60, 90)), (480, mf.off(60)), (240, mf.on(64, 70)), (240, mf.on(64, 0))]
    perf = read_midi(write(tmp_path, mf.smf(0, [mf.track(events)])))
    assert perf.midi_type == 0
    assert records(perf.notes) == [(0.0, 0.5, 60, 90, 0, 0), (0.75, 1.0, 64, 70, 0, 0)]
    assert perf.duration_s == pytest.approx(1.0)
    assert perf.warnings == ()
    assert perf.tempo_map.as_list() == [(0, 0.0, 500000)]


def test_tempo_change_mid_piece_gives_the_right_seconds(tmp_path: Path) -> None:
    # 120 bpm for two beats (1 s), then 60 bpm: tick 1440 is 1 s + 1 beat of 1 s = 2 s.
    events = [
        (0, mf.tempo(500_000)),
        (0, mf.on(60)),
        (960, mf.off(60)),
        (0, mf.tempo(1_000_000)),
        (480, mf.on(62)),
        (480, mf.off(62)),
    ]
    perf = read_midi(write(tmp_path, mf.smf(0, [mf.track(events)])))
    assert records(perf.notes) == [(0.0, 1.0, 60, 64, 0, 0), (2.0, 3.0, 62, 64, 0, 0)]
    assert perf.tempo_map.as_list() == [(0, 0.0, 500000), (960, 1.0, 1000000)]
    assert perf.tempo_map.to_seconds([0, 480, 960, 1440]).tolist() == [0.0, 0.5, 1.0, 2.0]
    assert perf.tempo_map.seconds_per_tick.tolist() == [0.5 / 480, 1 / 480]
    assert perf.tempo_map.to_ticks([0.5, 2.0]).tolist() == [480.0, 1440.0]


def test_type1_tempo_in_track_0_notes_in_tracks_1_and_2(tmp_path: Path) -> None:
    conductor = mf.track(
        [
            (0, mf.track_name("tempo")),
            (0, mf.tempo(250_000)),
            (0, mf.time_signature(3, 4)),
            (960, mf.tempo(1_000_000)),
            (960, mf.time_signature(6, 8)),
        ]
    )
    right = mf.track([(0, mf.track_name("right")), (480, mf.on(72)), (960, mf.off(72))])
    left = mf.track([(1440, mf.on(48, 50, channel=1)), (480, mf.off(48, channel=1))])
    perf = read_midi(write(tmp_path, mf.smf(1, [conductor, right, left])))
    # 240 bpm: 480 ticks = 0.25 s up to tick 960 (0.5 s), then 60 bpm: 480 ticks = 1 s.
    assert records(perf.notes) == [(0.25, 1.5, 72, 64, 0, 1), (1.5, 2.5, 48, 50, 1, 2)]
    assert perf.track_names == ("tempo", "right", "")
    assert [(s.tick, s.seconds, s.numerator, s.denominator) for s in perf.time_signatures] == [
        (0, 0.0, 3, 4),
        (1920, 2.5, 6, 8),
    ]


def test_a_tempo_event_in_any_track_applies_to_all(tmp_path: Path) -> None:
    notes = mf.track([(0, mf.on(60)), (960, mf.off(60)), (0, mf.on(61)), (480, mf.off(61))])
    tempo = mf.track([(960, mf.tempo(1_000_000))])
    perf = read_midi(write(tmp_path, mf.smf(1, [notes, tempo])))
    assert records(perf.notes) == [(0.0, 1.0, 60, 64, 0, 0), (1.0, 2.0, 61, 64, 0, 0)]


def test_smpte_division_is_absolute_time(tmp_path: Path) -> None:
    # 25 fps x 40 ticks = 1000 ticks per second; tempo events do not apply to SMPTE time.
    events = [(0, mf.tempo(1_000_000)), (500, mf.on(60)), (250, mf.off(60))]
    data = mf.smf(0, [mf.track(events)], division=mf.smpte_division(25, 40))
    perf = read_midi(write(tmp_path, data))
    assert records(perf.notes) == [(0.5, 0.75, 60, 64, 0, 0)]
    assert perf.tempo_map.ticks_per_beat is None
    assert perf.tempo_map.smpte == (25.0, 40)


def test_tempo_map_keeps_the_last_of_events_at_one_tick() -> None:
    tempo_map = TempoMap.from_tempos(100, [(0, 1_000_000), (100, 2_000_000), (100, 500_000)])
    assert tempo_map.as_list() == [(0, 0.0, 1000000), (100, 1.0, 500000)]
    assert tempo_map.to_seconds(300).item() == pytest.approx(2.0)


# ----------------------------------------------------------------------------------------------
# Reading: the byte stream and odd content


def test_running_status(tmp_path: Path) -> None:
    # One status byte, then data pairs only; note-on velocity 0 ends the notes.
    events = [
        (0, b"\x90\x3c\x50"),  # note-on C4 80
        (0, b"\x40\x46"),  # (running) note-on E4 70
        (480, b"\x3c\x00"),  # (running) note-on C4 0 = note-off
        (0, b"\x40\x00"),  # (running) E4 off
        (0, b"\xb0\x40\x7f"),  # control change: new status
        (480, b"\x40\x00"),  # (running) sustain up
    ]
    perf = read_midi(write(tmp_path, mf.smf(0, [mf.track(events)])))
    assert records(perf.notes) == [(0.0, 0.5, 60, 80, 0, 0), (0.0, 0.5, 64, 70, 0, 0)]
    assert perf.sustain == (Pedal(0.5, 1.0, 0),)
    assert perf.warnings == ()


def test_restrike_ends_the_sounding_note(tmp_path: Path) -> None:
    events = [(0, mf.on(60, 80)), (480, mf.on(60, 90)), (480, mf.off(60)), (480, mf.off(60))]
    perf = read_midi(write(tmp_path, mf.smf(0, [mf.track(events)])))
    assert records(perf.notes) == [(0.0, 0.5, 60, 80, 0, 0), (0.5, 1.0, 60, 90, 0, 0)]
    assert "1 note struck again while sounding" in only_warning(perf, "struck again")
    assert "pitch 60 at 0.500 s" in only_warning(perf, "struck again")
    assert "1 note-off with no sounding note ignored" in only_warning(perf, "note-off")


@pytest.mark.parametrize("on_first", [True, False])
def test_repeated_note_at_one_tick_in_either_order(tmp_path: Path, on_first: bool) -> None:
    # Writers put a repeated note's note-off and next note-on at one tick, in either order.
    at_tick = [mf.on(60, 90), mf.off(60)] if on_first else [mf.off(60), mf.on(60, 90)]
    events = [(0, mf.on(60, 80)), (480, at_tick[0]), (0, at_tick[1]), (480, mf.off(60))]
    perf = read_midi(write(tmp_path, mf.smf(0, [mf.track(events)])))
    assert records(perf.notes) == [(0.0, 0.5, 60, 80, 0, 0), (0.5, 1.0, 60, 90, 0, 0)]
    assert perf.warnings == ()


def test_same_pitch_pairs_per_channel_and_per_track(tmp_path: Path) -> None:
    one = mf.track([(0, mf.on(60)), (0, mf.on(60, channel=1)), (960, mf.off(60))])
    two = mf.track([(240, mf.on(60)), (240, mf.off(60)), (480, mf.off(60, channel=0))])
    data = mf.smf(1, [one, mf.track([(960, mf.off(60, channel=1))]), two])
    perf = read_midi(write(tmp_path, data))
    # Notes pair within their track: channel 1's note-off sits in track 1, so channel 1's note
    # runs to the end of track 0, and both that note-off and track 2's second one are orphans.
    assert records(perf.notes) == [
        (0.0, 1.0, 60, 64, 0, 0),
        (0.0, 1.0, 60, 64, 1, 0),
        (0.25, 0.5, 60, 64, 0, 2),
    ]
    assert "1 note without a note-off" in only_warning(perf, "without a note-off")
    assert "2 note-offs with no sounding note" in only_warning(perf, "no sounding note")


def test_zero_length_note_is_kept_and_reported(tmp_path: Path) -> None:
    events = [(240, mf.on(60)), (0, mf.off(60)), (240, mf.on(62)), (0, mf.on(62, 0))]
    perf = read_midi(write(tmp_path, mf.smf(0, [mf.track(events)])))
    assert records(perf.notes) == [(0.25, 0.25, 60, 64, 0, 0), (0.5, 0.5, 62, 64, 0, 0)]
    assert "2 zero-length notes" in only_warning(perf, "zero-length")
    roll = piano_roll(perf.notes, fps=10)
    assert np.flatnonzero(roll[:, 60 - 21]).tolist() == [3]  # 2.5 frames: nearest, tie to later
    assert np.flatnonzero(roll[:, 62 - 21]).tolist() == [5]


def test_note_left_open_is_closed_at_the_end_of_its_track(tmp_path: Path) -> None:
    events = [(0, mf.on(60)), (960, mf.cc(1, 3))]
    perf = read_midi(write(tmp_path, mf.smf(0, [mf.track(events)])))
    assert records(perf.notes) == [(0.0, 1.0, 60, 64, 0, 0)]
    assert "pitch 60 at 0.000 s" in only_warning(perf, "1 note without a note-off")


def test_pitches_outside_the_keyboard_are_kept_reported_and_left_out_of_the_roll(
    tmp_path: Path,
) -> None:
    events = [(0, mf.on(12)), (0, mf.on(21)), (0, mf.on(110)), (0, mf.on(127)), (480, mf.off(12))]
    events += [(0, mf.off(21)), (0, mf.off(110)), (0, mf.off(127))]
    perf = read_midi(write(tmp_path, mf.smf(0, [mf.track(events)])))
    assert perf.notes.pitch.tolist() == [12, 21, 110, 127]
    assert perf.notes.on_keyboard.tolist() == [False, True, False, False]
    warning = only_warning(perf, "outside A0..C8")
    assert warning.startswith("3 notes outside A0..C8 (pitch 12, 110, 127)")
    roll = piano_roll(perf.notes, fps=10)
    assert roll.sum() == 5 and roll[:, 0].all()


def test_sustain_pedal_intervals_per_channel(tmp_path: Path) -> None:
    # The pedal on its own track: Disklavier-style continuous values around the threshold.
    pedal = mf.track(
        [
            (0, mf.cc(64, 127)),
            (240, mf.cc(64, 100)),  # still down: not a new press
            (240, mf.cc(64, 0)),
            (480, mf.cc(64, 64)),  # 64 is down
            (0, mf.cc(64, 90, channel=1)),
            (240, mf.cc(64, 63)),  # 63 is up
            (0, mf.cc(67, 127)),  # soft pedal
            (240, mf.cc(67, 0)),
        ]
    )
    notes = mf.track([(0, mf.on(60)), (1920, mf.off(60))])
    perf = read_midi(write(tmp_path, mf.smf(1, [notes, pedal])))
    assert perf.sustain == (Pedal(0.0, 0.5, 0), Pedal(1.0, 1.25, 0), Pedal(1.0, 2.0, 1))
    assert perf.pedal_intervals(SOFT) == (Pedal(1.25, 1.5, 0),)
    assert "sustain pedal still down at the end on 1 channel" in perf.warnings[0]
    assert len(perf.controls) == 8
    assert perf.controls.select(64).value.tolist() == [127, 100, 0, 64, 90, 63]
    assert perf.controls.track.tolist() == [1] * 8


def test_pedal_presses_straddling_a_cut_are_clipped_to_it() -> None:
    presses = [Pedal(-1.0, 0.5), Pedal(1.0, 3.0, 2), Pedal(4.0, 5.0), Pedal(0.2, 0.4)]
    # Window [0, 2] moved to start at 10 s: the first press starts at the cut, the second ends
    # at it, the third lies outside.
    clipped = clip_pedals(presses, 0.0, 2.0, shift_s=10.0)
    assert clipped == (Pedal(10.0, 10.5, 0), Pedal(11.0, 12.0, 2), Pedal(10.2, 10.4, 0))
    with pytest.raises(ValueError, match="start_s <= end_s"):
        clip_pedals(presses, 2.0, 1.0)


def test_a_window_keeps_the_notes_struck_in_it_and_writes_as_midi(tmp_path: Path) -> None:
    notes = Notes([12.6, 13.0, 14.5, 16.0], [13.5, 15.0, 14.9, 16.5], [60, 64, 67, 72])
    # The pedal goes down 1.5 s before the first note (a recording with silence before it).
    keep, part, pedal = cut_window(notes, [Pedal(11.1, 13.2)], 12.6, 14.6, shift_s=-12.6 + 0.25)
    assert keep.tolist() == [True, True, True, False]
    assert part.onset_s == pytest.approx([0.25, 0.65, 2.15])
    assert part.offset_s == pytest.approx([1.15, 2.25, 2.25])  # the second is cut at the end
    assert pedal == (Pedal(pytest.approx(0.25), pytest.approx(0.85), 0),)
    write_midi(tmp_path / "window.mid", part, sustain=pedal)
    back = read_midi(tmp_path / "window.mid")
    assert len(back.notes) == 3 and back.sustain[0].onset_s == pytest.approx(0.25, abs=1e-3)


def test_file_without_notes_reads_and_can_be_required_to_have_notes(tmp_path: Path) -> None:
    path = write(tmp_path, mf.smf(1, [mf.track([(0, mf.tempo(600_000))])]))
    perf = read_midi(path)
    assert not perf.has_notes and len(perf.notes) == 0
    with pytest.raises(InputError, match="holds no notes"):
        read_midi(path, require_notes=True)


def test_foreign_chunks_and_trailing_bytes_are_skipped_and_reported(tmp_path: Path) -> None:
    data = (
        mf.header(0, 1)
        + mf.chunk(b"XFIH", b"\x01\x02\x03")
        + mf.track([(0, mf.on(60)), (480, mf.off(60))])
        + b"\x00\x00"
    )
    perf = read_midi(write(tmp_path, data))
    assert records(perf.notes) == [(0.0, 0.5, 60, 64, 0, 0)]
    assert "1 chunk of unknown type skipped" in perf.warnings
    assert "2 bytes after the last track ignored" in perf.warnings


# ----------------------------------------------------------------------------------------------
# Reading: bad files


def _good_file() -> bytes:
    events = [(0, mf.tempo(500_000))] + [(120, mf.on(60 + i % 12)) for i in range(40)]
    return mf.smf(1, [mf.track([(0, mf.track_name("conductor"))]), mf.track(events)])


BAD_FILES = {
    "empty": (b"", "not a MIDI file: the file is empty"),
    "random bytes": (bytes(range(7, 250, 3)), "not a MIDI file"),
    "text": (b"hello, this is not music\n", "not a MIDI file"),
    "short header chunk": (b"MThd\x00\x00\x00\x02\x00\x01" + b"\x00" * 8, "not a MIDI file"),
    "unknown format": (mf.header(5, 1) + mf.track([]), "unknown format 5"),
    "type 2": (mf.header(2, 1) + mf.track([]), "type 2"),
    "zero division": (mf.header(0, 1, division=0) + mf.track([]), "0 ticks per beat"),
    "bad smpte rate": (mf.header(0, 1, division=mf.smpte_division(23, 4)), "SMPTE"),
    "header cut": (_good_file()[:9], "truncated: the header"),
    "cut in a track": (_good_file()[: len(_good_file()) - 50], "truncated: track 1"),
    "missing track": (mf.header(1, 3) + mf.track([]), "announces 3 tracks"),
    "garbage chunk": (mf.header(0, 1) + b"\x00\xff\x13\x37" + b"\x00" * 12, "corrupt"),
    "data byte over 127": (mf.smf(0, [mf.track([(0, b"\x90\x3c\xc0")])]), "corrupt: track 0"),
    "undefined status": (mf.smf(0, [mf.track([(0, b"\xf4\x00")])]), "undefined status"),
    "running status first": (mf.smf(0, [mf.track([(0, b"\x3c\x40")])]), "running status"),
    "message past chunk": (mf.header(0, 1) + mf.chunk(b"MTrk", b"\x00\x90\x3c"), "middle"),
    "bad meta": (mf.smf(0, [mf.track([(0, b"\xff\x51\x01\x07")])]), "corrupt: track 0"),
    "zero tempo": (mf.smf(0, [mf.track([(0, mf.tempo(0))])]), "tempo of 0"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_file_is_refused_with_one_line_naming_it(tmp_path: Path, case: str) -> None:
    data, expected = BAD_FILES[case]
    path = write(tmp_path, data)
    with pytest.raises(InputError) as caught:
        read_midi(path)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    assert expected in message


def test_missing_file_and_folder_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file") as caught:
        read_midi(tmp_path / "nothing.mid")
    assert str(caught.value) == f"{tmp_path / 'nothing.mid'}: no such file"
    with pytest.raises(InputError, match="folder"):
        read_midi(tmp_path)


def test_write_then_read_keeps_notes_tracks_channels_and_pedal(tmp_path: Path) -> None:
    notes = Notes.from_records(
        [
            Note(0.0, 0.5, 60, 80, 0, 1),
            Note(0.5, 1.0, 60, 81, 0, 1),  # repeated key, note-off and note-on at one tick
            Note(0.25, 0.25, 64, 50, 0, 1),  # zero-length
            Note(0.1, 2.0, 36, 40, 3, 2),
            Note(1.0, 1.5, 12, 30, 0, 0),  # off the keyboard
        ]
    )
    path = tmp_path / "out.mid"
    write_midi(path, notes, sustain=[(0.0, 0.5), Pedal(0.5, 1.25, 0), (0.2, 0.3, 3)])
    perf = read_midi(path)
    assert records(perf.notes) == records(notes.sorted())
    assert perf.sustain == (Pedal(0.0, 0.5, 0), Pedal(0.2, 0.3, 3), Pedal(0.5, 1.25, 0))
    assert perf.midi_type == 1 and len(perf.track_names) == 3
    assert sorted(perf.warnings) == sorted(
        [
            "1 note outside A0..C8 (pitch 12): kept in the notes, left out of the 88-key roll",
            "1 zero-length note (note-off at the note-on's tick) kept: pitch 64 at 0.250 s",
        ]
    )


def test_write_puts_note_off_before_note_on_at_one_tick(tmp_path: Path) -> None:
    notes = Notes([0.0, 0.5], [0.5, 1.0], [60, 60], [80, 81])
    path = tmp_path / "out.mid"
    write_midi(path, notes, ticks_per_beat=480)
    events = [(m.type, m.note, m.time) for m in mido.MidiFile(path).tracks[0] if not m.is_meta]
    assert events == [
        ("note_on", 60, 0),
        ("note_off", 60, 480),
        ("note_on", 60, 0),
        ("note_off", 60, 480),
    ]


def test_write_resolves_overlaps_of_one_key_as_the_reader_would(tmp_path: Path) -> None:
    notes = Notes([0.0, 0.5, 0.5], [2.0, 1.0, 0.7], [60, 60, 62])
    resolved = resolve_overlaps(notes)
    assert resolved.offset_s.tolist() == [0.5, 1.0, 0.7]
    path = tmp_path / "out.mid"
    write_midi(path, notes)
    assert records(read_midi(path).notes) == records(resolved.sorted())


def test_write_replaces_atomically_and_leaves_the_old_file_on_failure(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "out.mid"
    write_midi(path, Notes([0.0], [1.0], [60]))
    before = path.read_bytes()

    def fail(self, filename=None, file=None):
        file.write(b"MThd half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mido.MidiFile, "save", fail)
    with pytest.raises(InputError, match="cannot write: No space left on device"):
        write_midi(path, Notes([0.0], [2.0], [62]))
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["out.mid"]


def test_write_refuses_what_a_midi_file_cannot_hold(tmp_path: Path) -> None:
    path = tmp_path / "out.mid"
    with pytest.raises(ValueError, match="negative"):
        write_midi(path, Notes([-0.1], [1.0], [60]))
    with pytest.raises(ValueError, match="velocit"):
        write_midi(path, Notes([0.0], [1.0], [60], velocity=0))
    with pytest.raises(ValueError, match="pedal"):
        write_midi(path, Notes.empty(), sustain=[(1.0, 0.5)])
    with pytest.raises(InputError, match="cannot write"):
        write_midi(tmp_path / "no" / "such" / "folder.mid", Notes.empty())
    assert not path.exists()


@st.composite
def note_sets(draw, max_notes: int = 25) -> Notes:
    n = draw(st.integers(0, max_notes))
    times = st.floats(0.0, 30.0, allow_nan=False, allow_infinity=False)
    durations = st.one_of(st.just(0.0), st.floats(0.0, 3.0), st.floats(0.0, 1e-3))
    # A few pitches often, so that notes of one key overlap, repeat and coincide.
    pitches = st.one_of(st.sampled_from([20, 21, 60, 108, 109]), st.integers(0, 127))
    onset = np.array(draw(st.lists(times, min_size=n, max_size=n)))
    duration = np.array(draw(st.lists(durations, min_size=n, max_size=n)))
    return Notes(
        onset,
        onset + duration,
        draw(st.lists(pitches, min_size=n, max_size=n)),
        draw(st.lists(st.integers(1, 127), min_size=n, max_size=n)),
        draw(st.lists(st.integers(0, 2), min_size=n, max_size=n)),
        draw(st.lists(st.integers(0, 2), min_size=n, max_size=n)),
    )


def _by_key(notes: Notes, ticks_per_second: float) -> np.ndarray:
    on = np.rint(notes.onset_s * ticks_per_second)
    off = np.rint(notes.offset_s * ticks_per_second)
    table = np.stack([notes.track, notes.channel, notes.pitch, on, off, notes.velocity], axis=1)
    return table[np.lexsort(table.T[::-1])]


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("midi_round_trip")


@settings(max_examples=80, deadline=None)
@given(notes=note_sets(), ticks_per_beat=st.sampled_from([96, 480, 960]))
def test_notes_to_midi_file_to_notes_round_trip(
    scratch: Path, notes: Notes, ticks_per_beat: int
) -> None:
    path = scratch / "round_trip.mid"
    write_midi(path, notes, ticks_per_beat=ticks_per_beat, tempo_us=600_000)
    perf = read_midi(path)
    ticks_per_second = 1e6 * ticks_per_beat / 600_000
    expected = resolve_overlaps(notes)
    got = _by_key(perf.notes, ticks_per_second)
    np.testing.assert_array_equal(got, _by_key(expected, ticks_per_second))
    # Times come back within half a tick.
    error = np.abs(np.sort(perf.notes.onset_s) - np.sort(expected.onset_s))
    assert np.all(error <= 0.5 / ticks_per_second + 1e-9)
    odd = [w for w in perf.warnings if "zero-length" not in w and "outside A0..C8" not in w]
    assert odd == []


# ----------------------------------------------------------------------------------------------
# Rolls


def test_piano_roll_hand_worked_example() -> None:
    # fps 10: frame i is sampled at t = i / 10.
    notes = Notes.from_records(
        [
            (0.0, 0.3, 21),  # t = 0, 0.1, 0.2 -> frames 0..2 (0.3 is its offset: not held)
            (0.25, 0.5, 22),  # t = 0.3, 0.4 -> frames 3, 4
            (0.12, 0.12, 23),  # zero-length: nearest frame 1
            (0.56, 0.58, 24),  # no timestamp inside: nearest frame 6
            (0.1, 0.2, 108),  # frame 1 only
            (0.0, 1.0, 20),  # off the keyboard
        ]
    )
    expected = np.zeros((7, 88), dtype=bool)
    expected[0:3, 0] = True
    expected[3:5, 1] = True
    expected[1, 2] = True
    expected[6, 3] = True
    expected[1, 87] = True
    np.testing.assert_array_equal(piano_roll(notes, 10), expected)
    np.testing.assert_array_equal(piano_roll(notes, 10, 3), expected[:3])
    np.testing.assert_array_equal(piano_roll(notes, 10, 9)[7:], np.zeros((2, 88), dtype=bool))
    # A window: frame 0 at 0.2 s.
    np.testing.assert_array_equal(piano_roll(notes, 10, 4, start_s=0.2), expected[2:6])


def test_duration_weighted_roll_follows_eq_3() -> None:
    notes = Notes.from_records(
        [
            (0.0, 0.4, 60),  # frames 0..3: 1, 1/2, 1/3, 1/4
            (0.1, 0.3, 62),  # frames 1, 2: 1, 1/2
            (0.3, 0.5, 62),  # re-strike right after: 1, 1/2 again
            (0.0, 0.0, 64),  # zero-length: one frame, weight 1
        ]
    )
    weights = duration_weighted_roll(notes, 10)
    assert weights.dtype == np.float32 and weights.shape == (5, 88)
    expected = np.zeros((5, 88), dtype=np.float32)
    expected[0:4, 60 - 21] = [1, 1 / 2, 1 / 3, 1 / 4]
    expected[1:5, 62 - 21] = [1, 1 / 2, 1, 1 / 2]
    expected[0, 64 - 21] = 1
    np.testing.assert_array_equal(weights, expected)
    np.testing.assert_array_equal(weights > 0, piano_roll(notes, 10))
    # A window that starts inside a note keeps counting from the note's first frame.
    np.testing.assert_array_equal(duration_weighted_roll(notes, 10, 3, start_s=0.2), expected[2:5])


def test_rolls_on_the_common_timeline_through_shifted() -> None:
    notes = Notes([0.0], [0.2], [60])
    common = notes.shifted(0.5)  # contract: t = tau + midi_offset_s
    roll = piano_roll(common, 10, 10)
    assert np.flatnonzero(roll[:, 39]).tolist() == [5, 6]


def test_roll_to_notes_binary_and_weighted() -> None:
    roll = np.zeros((6, 88), dtype=bool)
    roll[1:4, 0] = True
    roll[5, 87] = True
    notes = roll_to_notes(roll, 10, start_s=1.0)
    assert records(notes) == [(1.1, 1.4, 21, 64, 0, 0), (1.5, 1.6, 108, 64, 0, 0)]
    repeated = Notes([0.0, 0.2], [0.2, 0.3], [60, 60])
    merged = roll_to_notes(piano_roll(repeated, 10), 10)
    assert records(merged) == [(0.0, 0.3, 60, 64, 0, 0)]
    apart = roll_to_notes(duration_weighted_roll(repeated, 10), 10, weighted=True)
    assert records(apart) == records(repeated)


def _naive_frames(onset: Fraction, offset: Fraction, fps: Fraction, start: Fraction) -> range:
    """Frames of one note by the definition, in exact arithmetic."""
    x_on, x_off = (onset - start) * fps, (offset - start) * fps
    held = [
        i
        for i in range(math.floor(x_on), math.ceil(x_off) + 1)
        if onset <= start + i / fps < offset
    ]
    if held:
        return range(held[0], held[-1] + 1)
    nearest = math.floor(x_on + Fraction(1, 2))
    return range(nearest, nearest + 1)


def _naive_rolls(ms: list[tuple[int, int, int]], fps: Fraction, n: int, k: int):
    start = k / fps
    binary = np.zeros((n, 88), dtype=bool)
    firsts: dict[int, list[int]] = {}
    for on_ms, off_ms, key in ms:
        frames = _naive_frames(Fraction(on_ms, 1000), Fraction(off_ms, 1000), fps, start)
        firsts.setdefault(key, []).append(frames.start)
        for i in frames:
            if 0 <= i < n:
                binary[i, key] = True
    weights = np.zeros((n, 88), dtype=np.float32)
    for i, key in zip(*np.nonzero(binary), strict=True):
        s = max(f for f in firsts[key] if f <= i)
        weights[i, key] = 1 / (i - s + 1)
    return binary, weights


@st.composite
def ms_notes(draw) -> list[tuple[int, int, int]]:
    n = draw(st.integers(0, 12))
    out = []
    for _ in range(n):
        on = draw(st.integers(0, 3000))
        out.append((on, on + draw(st.integers(0, 400)), draw(st.integers(0, 5))))
    return out


@settings(max_examples=150, deadline=None)
@given(
    ms=ms_notes(),
    fps=st.sampled_from([Fraction(5994, 100), Fraction(30), Fraction(24)]),
    k=st.integers(0, 60),
    n=st.integers(0, 150),
)
def test_rolls_match_the_definition_in_exact_arithmetic(ms, fps: Fraction, k: int, n: int) -> None:
    notes = Notes(
        [on / 1000 for on, _, _ in ms],
        [off / 1000 for _, off, _ in ms],
        [21 + key for *_, key in ms],
    )
    binary, weights = _naive_rolls(ms, fps, n, k)
    start_s = float(k / fps)
    np.testing.assert_array_equal(piano_roll(notes, float(fps), n, start_s=start_s), binary)
    np.testing.assert_allclose(
        duration_weighted_roll(notes, float(fps), n, start_s=start_s), weights, rtol=1e-6
    )


@settings(max_examples=100, deadline=None)
@given(
    bits=st.lists(st.lists(st.booleans(), min_size=6, max_size=6), min_size=0, max_size=40),
    fps=st.sampled_from([59.94, 30.0, 7.0]),
    start_s=st.floats(-5.0, 5.0),
)
def test_binary_roll_to_notes_to_roll_round_trip(bits, fps: float, start_s: float) -> None:
    roll = np.zeros((len(bits), 88), dtype=bool)
    roll[:, [0, 1, 40, 41, 86, 87]] = np.array(bits, dtype=bool).reshape(len(bits), 6)
    notes = roll_to_notes(roll, fps, start_s=start_s)
    np.testing.assert_array_equal(piano_roll(notes, fps, len(bits), start_s=start_s), roll)


@settings(max_examples=100, deadline=None)
@given(notes=note_sets(), fps=st.sampled_from([59.94, 30.0]))
def test_notes_to_roll_to_notes_at_frame_resolution(notes: Notes, fps: float) -> None:
    # Through the binary roll, notes come back as the frames they hold; through the eq. 3 roll,
    # re-strikes of one key stay apart too.
    roll = piano_roll(notes, fps)
    again = roll_to_notes(roll, fps)
    np.testing.assert_array_equal(piano_roll(again, fps, len(roll)), roll)
    assert np.all(again.on_keyboard)
    weights = duration_weighted_roll(notes, fps)
    np.testing.assert_array_equal(
        duration_weighted_roll(roll_to_notes(weights, fps, weighted=True), fps, len(weights)),
        weights,
    )
    # Every on-keyboard note holds the frame of its onset or the next: none vanishes.
    for note in notes:
        if LOWEST <= note.pitch <= HIGHEST:
            first = math.ceil(note.onset_s * fps - 1e-6)
            nearest = math.floor(note.onset_s * fps + 0.5 + 1e-6)
            assert roll[nearest, note.pitch - 21] or roll[first, note.pitch - 21]


LOWEST, HIGHEST = 21, 108


# ----------------------------------------------------------------------------------------------
# The Notes container


def test_notes_container_basics() -> None:
    notes = Notes([1.0, 0.0, 2.0], [1.5, 3.0, 2.0], [60, 20, 64], [10, 20, 30], 2, [0, 1, 1])
    assert len(notes) == 3
    assert notes[0] == Note(1.0, 1.5, 60, 10, 2, 0)
    assert [n.pitch for n in notes] == [60, 20, 64]
    assert notes.pitch.dtype == np.int16 and notes.velocity.dtype == np.uint8
    assert notes.key.tolist() == [39, -1, 43]
    assert notes.duration_s.tolist() == [0.5, 3.0, 0.0]
    assert notes.end_s == 3.0
    assert notes[1:].pitch.tolist() == [20, 64]
    assert notes[notes.on_keyboard].pitch.tolist() == [60, 64]
    assert notes.sorted().pitch.tolist() == [20, 60, 64]
    assert notes.shifted(-1.0).onset_s.tolist() == [0.0, -1.0, 1.0]
    assert Notes.concatenate([notes, notes[:1]]).pitch.tolist() == [60, 20, 64, 60]
    assert records(Notes.from_records(notes)) == records(notes)
    assert "3 notes" in repr(notes)
    with pytest.raises(AttributeError):
        notes.pitch = notes.pitch  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        notes.onset_s[0] = 5.0


def test_notes_between_slices_by_time() -> None:
    notes = Notes([0.0, 1.0, 2.0, 2.5, 4.0], [1.0, 3.0, 2.0, 5.0, 4.5], [60, 61, 62, 63, 64])
    assert notes.between(1.0, 2.5).pitch.tolist() == [61, 62]
    cut = notes.between(0.0, 3.0, clip=True)
    assert records(cut) == [
        (0.0, 1.0, 60, 64, 0, 0),
        (1.0, 3.0, 61, 64, 0, 0),
        (2.0, 2.0, 62, 64, 0, 0),
        (2.5, 3.0, 63, 64, 0, 0),
    ]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"onset_s": [1.0], "offset_s": [0.5], "pitch": [60]}, "offset_s >= onset_s"),
        ({"onset_s": [0.0], "offset_s": [1.0], "pitch": [128]}, "pitch"),
        ({"onset_s": [0.0], "offset_s": [1.0], "pitch": [60], "channel": 16}, "channel"),
        ({"onset_s": [0.0, 1.0], "offset_s": [1.0], "pitch": [60, 61]}, "length 2"),
        ({"onset_s": [math.nan], "offset_s": [1.0], "pitch": [60]}, "finite"),
        ({"onset_s": [0.0], "offset_s": [1.0], "pitch": [60.5]}, "integers"),
    ],
)
def test_notes_refuse_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Notes(**kwargs)


def test_the_module_command_summarises_files_and_refuses_a_missing_one(tmp_path):
    import subprocess
    import sys

    from tests.test_cli import ROOT

    path = tmp_path / "a.mid"
    write_midi(path, Notes([0.0, 0.5], [0.4, 1.0], [60, 64], [80, 80]))
    command = [sys.executable, "-m", "pipeline.core.midi"]
    good = subprocess.run([*command, str(path)], cwd=ROOT, capture_output=True, text=True)
    assert good.returncode == 0 and "2 notes (2 on the keyboard), pitches 60-64" in good.stdout
    bad = subprocess.run(
        [*command, str(tmp_path / "missing.mid")], cwd=ROOT, capture_output=True, text=True
    )
    assert bad.returncode == 2 and bad.stderr.strip().endswith("missing.mid: no such file")
    assert len(bad.stderr.strip().splitlines()) == 1
