"""The PIG piano-fingering format: writing and reading fingering files.

PIG is the format of the Piano Fingering Dataset (Nakamura, Saito and Yoshii, "Statistical
learning and estimation of piano fingering", Information Sciences 2020; files of version
``PianoFingering_v170101``). A file is plain text: lines that begin with ``//`` (or ``#``) are
comments, the first one ``//Version: PianoFingering_v170101``; every other line is one note of
eight fields separated by tabs::

    ID  onset_s  offset_s  spelled_pitch  onset_velocity  offset_velocity  channel  finger

- ``ID`` counts the notes from 0, in order of onset and then pitch;
- times are seconds with six decimals;
- the pitch is spelled with its letter, accidentals (``#``, ``b``) and octave, middle C being
  ``C4`` (MIDI 60);
- ``channel`` is 0 for the right hand and 1 for the left;
- ``finger`` is 1 (thumb) .. 5 (little finger) for the right hand and -1 .. -5 for the left; a
  finger substitution on a held key is written ``3_1`` (right) or ``-3_-1`` (left).

This writer spells black keys from the key signature (flats in keys with flats, sharps
otherwise, and the key's own scale degrees such as E# in F# major as the key writes them), writes
the MIDI onset velocity, 80 as the offset velocity (the value PIG's own files hold, since a note's
release velocity is not recorded) and a single finger per note. A note whose finger is unknown
gets finger ``0`` (PIG has no mark for it; PIG's evaluation tools would read it as a 5) and the
channel of the hand its pitch suggests (right from middle C up). See ``docs/fingering.md``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import mido
import numpy as np
from numpy.typing import NDArray

from pipeline.core.atomic import atomic_write_text
from pipeline.core.errors import InputError
from pipeline.core.midi import Notes, read_midi
from pipeline.reconstruction.fingering import LEFT, RIGHT, NoteFingering

__all__ = [
    "PIG_HEADER",
    "PIG_VERSION",
    "UNKNOWN_OFFSET_VELOCITY",
    "KeySignature",
    "PigFingering",
    "midi_key_signatures",
    "parse_spelled_pitch",
    "read_pig",
    "spell_pitch",
    "write_pig",
]

PIG_VERSION = "PianoFingering_v170101"
PIG_HEADER = f"//Version: {PIG_VERSION}"
UNKNOWN_OFFSET_VELOCITY = 80
"""The offset velocity written for every note (PIG's files hold 80 there)."""

_RIGHT_CHANNEL, _LEFT_CHANNEL = 0, 1
_SPLIT_PITCH = 60  # a note of unknown hand goes to the right hand from middle C up
_LETTERS = "CDEFGAB"
_LETTER_STEPS = (0, 2, 4, 5, 7, 9, 11)
_SHARP_ORDER = "FCGDAEB"  # letters sharpened by 1..7 sharps; flats go the other way
_SHARP_NAMES = ("C", "C#", "D", "D#", "E", "F", "F#", "G", "G#", "A", "A#", "B")
_FLAT_NAMES = ("C", "Db", "D", "Eb", "E", "F", "Gb", "G", "Ab", "A", "Bb", "B")
_PITCH_NAME = re.compile(r"^([A-G])(#{1,2}|b{1,2})?(-?\d+)$")
_FINGER = re.compile(r"^-?[0-5]$")

# Key names as MIDI files' key-signature events give them (and mido spells them).
_KEY_FIFTHS = {
    **{key: fifths for fifths, key in enumerate(("Cb", "Gb", "Db", "Ab", "Eb", "Bb", "F"), -7)},
    **{key: fifths for fifths, key in enumerate(("C", "G", "D", "A", "E", "B", "F#", "C#"))},
    **{key: fifths for fifths, key in enumerate(("Abm", "Ebm", "Bbm", "Fm", "Cm", "Gm", "Dm"), -7)},
    **{key: fifths for fifths, key in enumerate(("Am", "Em", "Bm", "F#m", "C#m", "G#m"))},
    "D#m": 6,
    "A#m": 7,
}


class KeySignature(NamedTuple):
    """A key signature from ``time_s`` on: ``fifths`` sharps (> 0) or flats (< 0), -7..7."""

    time_s: float
    fifths: int


# ----------------------------------------------------------------------------------------------
# Spelling


def spell_pitch(pitch: int, fifths: int = 0) -> str:
    """The PIG spelling of a MIDI pitch in a key of ``fifths`` sharps (> 0) or flats (< 0).

    The key's own scale notes are spelled as the key writes them (F# in G major, Bb in F major,
    E# in F# major, Cb in Gb major); any other black key takes a flat in a key with flats and a
    sharp otherwise. The octave follows the letter: B#3 and C4 are both MIDI 60, Cb4 is 59.

    Parameters
    ----------
    pitch
        MIDI pitch 0..127.
    fifths
        -7..7.

    Returns
    -------
    str such as ``"C4"``, ``"F#4"``, ``"Bb3"``.
    """
    pitch, fifths = int(pitch), int(fifths)
    if not 0 <= pitch <= 127:
        raise ValueError(f"pitch must be in 0..127, got {pitch}")
    letter, accidental = _spelling_table(fifths)[pitch % 12]
    shift = accidental.count("#") - accidental.count("b")
    octave = (pitch - shift - _LETTER_STEPS[_LETTERS.index(letter)]) // 12 - 1
    return f"{letter}{accidental}{octave}"


def _spelling_table(fifths: int) -> list[tuple[str, str]]:
    """(12,) (letter, accidental) for each pitch class in the key of ``fifths``."""
    if not -7 <= fifths <= 7:
        raise ValueError(f"a key signature has -7..7 fifths, got {fifths}")
    names = _FLAT_NAMES if fifths < 0 else _SHARP_NAMES
    table = [(name[0], name[1:]) for name in names]
    altered = _SHARP_ORDER[:fifths] if fifths > 0 else _SHARP_ORDER[::-1][:-fifths]
    mark = "#" if fifths > 0 else "b"
    for letter in altered:
        step = _LETTER_STEPS[_LETTERS.index(letter)]
        pitch_class = (step + (1 if fifths > 0 else -1)) % 12
        table[pitch_class] = (letter, mark)
    return table


def parse_spelled_pitch(name: str) -> int:
    """MIDI pitch of a PIG spelling: ``"C4"`` -> 60, ``"F#4"`` -> 66, ``"Bb3"`` -> 58,
    ``"B#3"`` -> 60, ``"C##4"`` -> 62.

    Raises
    ------
    ValueError
        Not a spelled pitch, or outside MIDI's 0..127.
    """
    match = _PITCH_NAME.match(name)
    if not match:
        raise ValueError(f"not a spelled pitch: {name!r}")
    letter, accidental, octave = match.groups()
    accidental = accidental or ""
    shift = accidental.count("#") - accidental.count("b")
    pitch = 12 * (int(octave) + 1) + _LETTER_STEPS[_LETTERS.index(letter)] + shift
    if not 0 <= pitch <= 127:
        raise ValueError(f"pitch {name!r} is outside MIDI's range")
    return pitch


def midi_key_signatures(path: str | os.PathLike[str]) -> tuple[KeySignature, ...]:
    """The key-signature events of a MIDI file, in time order (seconds on the file's clock).

    Raises
    ------
    InputError
        The file cannot be read as MIDI.
    """
    tempo_map = read_midi(path).tempo_map
    try:
        midi = mido.MidiFile(path)
    except (OSError, EOFError, ValueError, TypeError, IndexError, KeyError) as error:
        raise InputError(path, f"cannot read its key signatures: {error}") from None
    events: list[tuple[int, int]] = []
    for track in midi.tracks:
        tick = 0
        for message in track:
            tick += message.time
            if message.type == "key_signature" and message.key in _KEY_FIFTHS:
                events.append((tick, _KEY_FIFTHS[message.key]))
    events.sort(key=lambda event: event[0])
    return tuple(KeySignature(float(tempo_map.to_seconds(tick)), fifths) for tick, fifths in events)


def _fifths_at(onset_s: NDArray[np.float64], signatures: Sequence[KeySignature]) -> NDArray:
    """(n,) fifths of the key signature in force at each onset (0 before the first)."""
    if not signatures:
        return np.zeros(len(onset_s), dtype=np.int64)
    ordered = sorted(signatures, key=lambda s: s.time_s)
    times = np.array([s.time_s for s in ordered])
    fifths = np.array([0] + [int(s.fifths) for s in ordered])
    # A signature at the very time of a note applies to it (1 us of rounding allowed).
    index = np.searchsorted(times, onset_s + 1e-6, side="right")
    return fifths[index]


# ----------------------------------------------------------------------------------------------
# Writing


def write_pig(
    path: str | os.PathLike[str],
    notes: Notes,
    fingering: NoteFingering,
    *,
    key_signatures: Sequence[KeySignature] | int | None = None,
) -> None:
    """Write ``notes`` with their fingers as a PIG file, atomically.

    Parameters
    ----------
    path
        The file to write (its folder must exist).
    notes
        The notes; their times are written as they are (pass the MIDI file's notes for times
        from its start, as PIG has them).
    fingering
        One entry per note, in the order of ``notes``.
    key_signatures
        For spelling: the key signatures in force (on the notes' clock; see
        :func:`midi_key_signatures`), one number of fifths for the whole piece, or ``None``
        (sharps).

    Notes are written in order of onset, then pitch, numbered from 0.
    """
    if len(fingering) != len(notes):
        raise ValueError(f"{len(fingering)} fingers for {len(notes)} notes")
    if isinstance(key_signatures, int | np.integer):
        key_signatures = [KeySignature(-math.inf, int(key_signatures))]
    order = np.lexsort((notes.pitch, notes.onset_s))
    fifths = _fifths_at(notes.onset_s, key_signatures or ())
    lines = [PIG_HEADER]
    for number, index in enumerate(order.tolist()):
        lines.append(_pig_line(number, notes, fingering, index, int(fifths[index])))
    atomic_write_text(path, "\n".join(lines) + "\n")


def _pig_line(number: int, notes: Notes, fingering: NoteFingering, index: int, fifths: int) -> str:
    pitch = int(notes.pitch[index])
    hand = int(fingering.hand[index])
    if hand == RIGHT or (hand != LEFT and pitch >= _SPLIT_PITCH):
        channel = _RIGHT_CHANNEL
    else:
        channel = _LEFT_CHANNEL
    fields = (
        str(number),
        f"{notes.onset_s[index]:.6f}",
        f"{notes.offset_s[index]:.6f}",
        spell_pitch(pitch, fifths),
        str(int(notes.velocity[index])),
        str(UNKNOWN_OFFSET_VELOCITY),
        str(channel),
        str(int(fingering.pig_finger[index])),
    )
    return "\t".join(fields)


# ----------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True, eq=False)
class PigFingering:
    """What :func:`read_pig` found.

    Attributes
    ----------
    notes
        The notes in the file's order: times in seconds as written, ``velocity`` the onset
        velocity, ``channel`` PIG's channel (0 right hand, 1 left hand).
    fingering
        The finger that strikes each note (the first of a substitution), confidence 1 where
        known; the hand from the finger's sign (a finger of 0 leaves both unknown).
    release_finger
        (n,) int8 signed finger holding the key at its end: the last finger of a substitution
        (``3_1`` gives 1), the striking finger otherwise.
    ids
        (n,) int64 note IDs as written.
    spelled
        The pitches as spelled in the file.
    offset_velocity
        (n,) int64 offset velocities as written.
    """

    notes: Notes
    fingering: NoteFingering
    release_finger: NDArray[np.int8]
    ids: NDArray[np.int64]
    spelled: tuple[str, ...]
    offset_velocity: NDArray[np.int64]

    @property
    def pig_finger(self) -> NDArray[np.int8]:
        """(n,) signed striking finger: right +1..+5, left -1..-5, 0 unknown."""
        return self.fingering.pig_finger


class _Row(NamedTuple):
    note_id: int
    onset_s: float
    offset_s: float
    spelled: str
    pitch: int
    onset_velocity: int
    offset_velocity: int
    channel: int
    strike: int
    release: int


def read_pig(path: str | os.PathLike[str]) -> PigFingering:
    """Read a PIG fingering file.

    Lines starting with ``//`` or ``#`` and blank lines are skipped; every other line must hold
    the eight fields of a note.

    Raises
    ------
    InputError
        The file cannot be read, is empty, or a line is malformed; the message names the file
        and the line.
    """
    text = _read_text(path)
    if not text.strip():
        raise InputError(path, "not a PIG fingering file: the file is empty")
    rows = [
        _parse_row(path, number, line)
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith(("//", "#"))
    ]
    return _fingering_of(rows)


def _read_text(path: str | os.PathLike[str]) -> str:
    try:
        with open(path, encoding="utf-8") as handle:
            return handle.read()
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, "is a folder, not a PIG fingering file") from None
    except UnicodeDecodeError:
        raise InputError(path, "not a PIG fingering file: not UTF-8 text") from None
    except OSError as error:
        raise InputError(path, f"cannot read: {error.strerror or error}") from None


def _parse_row(path: str | os.PathLike[str], number: int, line: str) -> _Row:
    fields = line.split()
    if len(fields) != 8:
        raise InputError(path, f"line {number}: {len(fields)} fields, a PIG note line has 8")
    try:
        return _row_of(fields)
    except ValueError as error:
        raise InputError(path, f"line {number}: {error}") from None


def _row_of(fields: list[str]) -> _Row:
    note_id = _integer(fields[0], "note ID", 0, None)
    onset, offset = _seconds(fields[1], "onset"), _seconds(fields[2], "offset")
    if offset < onset:
        raise ValueError(f"offset {offset:g} s before onset {onset:g} s")
    pitch = parse_spelled_pitch(fields[3])
    on_velocity = _integer(fields[4], "onset velocity", 0, 127)
    off_velocity = _integer(fields[5], "offset velocity", 0, 127)
    channel = _integer(fields[6], "channel", 0, 1)
    strike, release = _fingers(fields[7])
    return _Row(
        note_id,
        onset,
        offset,
        fields[3],
        pitch,
        on_velocity,
        off_velocity,
        channel,
        strike,
        release,
    )


def _integer(text: str, name: str, low: int, high: int | None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{name} {text!r} is not an integer") from None
    if value < low or (high is not None and value > high):
        limit = f"{low}..{high}" if high is not None else f">= {low}"
        raise ValueError(f"{name} {value} is not {limit}")
    return value


def _seconds(text: str, name: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{name} time {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} time {text!r} is not finite")
    return value


def _fingers(text: str) -> tuple[int, int]:
    """Striking and releasing finger of a finger field: ``-2``, ``3_1``, ``-3_-1`` or ``-3_1``."""
    parts = text.split("_")
    if not all(_FINGER.match(part) for part in parts):
        raise ValueError(f"finger {text!r} is not -5..5 or a substitution such as 3_1")
    strike = int(parts[0])
    # In a left-hand substitution the later fingers may be written without their sign.
    sign = -1 if parts[0].startswith("-") else 1
    release = sign * abs(int(parts[-1]))
    if (strike == 0) != (release == 0):
        raise ValueError(f"finger {text!r} mixes an unknown finger into a substitution")
    return strike, release


def _fingering_of(rows: list[_Row]) -> PigFingering:
    column = list(zip(*rows, strict=True)) if rows else [()] * len(_Row._fields)
    values = dict(zip(_Row._fields, column, strict=True))
    notes = Notes(
        np.array(values["onset_s"], dtype=np.float64),
        np.array(values["offset_s"], dtype=np.float64),
        np.array(values["pitch"], dtype=np.int64),
        np.array(values["onset_velocity"], dtype=np.int64),
        np.array(values["channel"], dtype=np.int64),
    )
    fingering = NoteFingering.from_pig_finger(np.array(values["strike"], dtype=np.int64))
    return PigFingering(
        notes=notes,
        fingering=fingering,
        release_finger=np.array(values["release"], dtype=np.int8),
        ids=np.array(values["note_id"], dtype=np.int64),
        spelled=tuple(values["spelled"]),
        offset_velocity=np.array(values["offset_velocity"], dtype=np.int64),
    )
