"""The score a synthesis plays: read from MIDI or MusicXML, and the section chosen of it.

MIDI files (``.mid``, ``.midi``) are read by :func:`pipeline.core.midi.read_midi`. MusicXML
(``.musicxml``, ``.xml``, ``.mxl``) and MuseScore 2/3 files (``.mscx``; music21 reads those but
not the zipped ``.mscz``) go through music21, which performs the score at its written tempi into a
MIDI file that is then read the same way. Repeats are not expanded.

:func:`score_section` cuts ``[start_s, start_s + seconds)`` out of it with
:func:`pipeline.core.midi.cut_window` (notes struck in the section, ending at its end at the
latest) and moves it to time 0. Without ``seconds`` the section runs to the last note.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from pipeline.core.errors import InputError
from pipeline.core.midi import Notes, Pedal, cut_window, read_midi

__all__ = ["MIDI_SUFFIXES", "MUSIC21_SUFFIXES", "Section", "read_score", "score_section"]

MIDI_SUFFIXES = (".mid", ".midi")
MUSIC21_SUFFIXES = (".musicxml", ".xml", ".mxl", ".mscx")


@dataclass(frozen=True)
class Section:
    """The notes to play, time 0 at the section's start.

    Attributes
    ----------
    notes, sustain
        Seconds from the section's start.
    start_s
        Where the section starts in the score, seconds.
    seconds
        Its length: the one asked for, or up to the last note-off.
    warnings
        The score reader's lines about odd content.
    """

    notes: Notes
    sustain: tuple[Pedal, ...]
    start_s: float
    seconds: float
    warnings: tuple[str, ...]


def read_score(path: str | os.PathLike[str]) -> tuple[Notes, tuple[Pedal, ...], tuple[str, ...]]:
    """Every note and sustain press of a score file, and the reader's warnings.

    Raises
    ------
    InputError
        The file is missing, of a kind not read, or not readable as its kind.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    suffix = path.suffix.lower()
    if suffix in MIDI_SUFFIXES:
        performance = read_midi(path)
    elif suffix in MUSIC21_SUFFIXES:
        performance = _read_with_music21(path)
    else:
        kinds = ", ".join(MIDI_SUFFIXES + MUSIC21_SUFFIXES)
        raise InputError(path, f"not a score this program reads (it reads {kinds})")
    return performance.notes, tuple(performance.sustain), tuple(performance.warnings)


def _read_with_music21(path: Path):
    try:
        from music21 import converter
    except ImportError:
        raise InputError(path, "reading MusicXML needs music21 (pip install music21)") from None
    try:
        score = converter.parse(str(path))
    except Exception as error:  # music21 raises many kinds on a bad file
        text = " ".join(str(error).split())[:160]
        raise InputError(path, f"music21 cannot read it ({type(error).__name__}: {text})") from None
    with tempfile.TemporaryDirectory() as folder:
        midi = Path(folder) / "score.mid"
        try:
            score.write("midi", fp=str(midi))
        except Exception as error:
            text = " ".join(str(error).split())[:160]
            raise InputError(path, f"music21 cannot perform it ({text})") from None
        return read_midi(midi)


def score_section(
    path: str | os.PathLike[str], *, start_s: float = 0.0, seconds: float | None = None
) -> Section:
    """The section ``[start_s, start_s + seconds)`` of a score, moved to time 0.

    Raises
    ------
    InputError
        The file cannot be read, ``start_s`` or ``seconds`` is out of range, or the section
        holds no note on the piano's 88 keys.
    """
    if not (math.isfinite(start_s) and start_s >= 0):
        raise InputError(None, f"--start must be a number of seconds >= 0, got {start_s}")
    if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
        raise InputError(None, f"--seconds must be a number of seconds > 0, got {seconds}")
    notes, sustain, warnings = read_score(path)
    notes = notes[notes.on_keyboard]
    end_s = start_s + seconds if seconds is not None else max(notes.end_s, start_s) + 1.0
    _, part, pedals = cut_window(notes, sustain, start_s, end_s, shift_s=-start_s)
    if not len(part):
        where = f"from {start_s:g} s" + (f" for {seconds:g} s" if seconds is not None else "")
        raise InputError(path, f"holds no note on the piano's 88 keys {where}")
    length = seconds if seconds is not None else part.end_s
    return Section(part, pedals, float(start_s), float(length), warnings)
