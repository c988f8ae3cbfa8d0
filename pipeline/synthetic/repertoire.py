"""Real piano music and stress cases for the virtual pianist's repertoire benchmark.

- :func:`keyboard_pieces`: every keyboard piece of music21's corpus (shipped in its wheel, no
  network), and the piano part of its songs and chamber music, at a tempo set per piece (the
  files rarely carry one), hands left to the pianist (as for a MIDI file a user brings).
- :func:`stress_cases`: generated passages that are hard for a hand: stride bass, wide
  arpeggios, leaps of two octaves at speed, five-note chords in each hand, trills, fast repeated
  notes, hands crossing, hand-over-hand arpeggios.

Each is a :class:`~pipeline.synthetic.corpus.Score` (quantized, so the corpus humanizes it).
``held_out`` marks the pieces kept out of all tuning: they are measured and reported apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import InputError
from pipeline.core.midi import Notes
from pipeline.data.pieces import parse_pitch
from pipeline.synthetic.corpus import Score

LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class KeyboardPiece:
    """A piece of music21's corpus: its path there, a tempo and whether it is held out."""

    path: str
    name: str
    composer: str
    tempo_bpm: float
    held_out: bool = False


KEYBOARD_PIECES: tuple[KeyboardPiece, ...] = (
    KeyboardPiece("bach/bwv846", "Prelude in C major BWV 846", "J. S. Bach", 66),
    KeyboardPiece("mozart/k545", "Sonata K. 545, first movement", "W. A. Mozart", 132),
    KeyboardPiece("joplin/maple_leaf_rag", "Maple Leaf Rag", "Scott Joplin", 84),
    KeyboardPiece("schumann_clara/polonaise_op1n1", "Polonaise op. 1 no. 1", "Clara Schumann", 96),
    KeyboardPiece("schumann_clara/polonaise_op1n2", "Polonaise op. 1 no. 2", "Clara Schumann", 96),
    KeyboardPiece(
        "schumann_clara/polonaise_op1n3",
        "Polonaise op. 1 no. 3",
        "Clara Schumann",
        96,
        held_out=True,
    ),
    KeyboardPiece("schumann_clara/polonaise_op1n4", "Polonaise op. 1 no. 4", "Clara Schumann", 96),
    KeyboardPiece(
        "schumann_clara/opus17/movement3", "Trio op. 17, III (piano)", "Clara Schumann", 72
    ),
    KeyboardPiece(
        "schoenberg/opus19/movement2", "Six Little Pieces op. 19, II", "Arnold Schoenberg", 60
    ),
    KeyboardPiece(
        "schoenberg/opus19/movement6",
        "Six Little Pieces op. 19, VI",
        "Arnold Schoenberg",
        50,
        held_out=True,
    ),
    KeyboardPiece(
        "chopin/mazurka06-2", "Mazurka op. 6 no. 2", "Frédéric Chopin", 132, held_out=True
    ),
    KeyboardPiece("cpebach/h186", "Sonata H. 186", "C. P. E. Bach", 100, held_out=True),
    KeyboardPiece(
        "beach/prayer_of_a_tired_child", "A Prayer of a Tired Child (piano)", "Amy Beach", 66
    ),
    KeyboardPiece(
        "schubert/Lindenbaum", "Der Lindenbaum (piano)", "Franz Schubert", 84, held_out=True
    ),
    KeyboardPiece(
        "schumann_robert/dichterliebe_no2", "Dichterliebe no. 2 (piano)", "Robert Schumann", 66
    ),
    KeyboardPiece("liliuokalani/aloha_oe", "Aloha ʻOe (piano)", "Liliʻuokalani", 80),
)
"""The keyboard music of music21's corpus (its other pieces are chorales, quartets, songs
without piano and monophonic folk tunes)."""


def keyboard_pieces(
    pieces: Sequence[KeyboardPiece] = KEYBOARD_PIECES, *, max_seconds: float | None = None
) -> list[tuple[KeyboardPiece, Score]]:
    """The pieces as sources: the notes of their piano staves, hands chosen by the pianist.

    Parameters
    ----------
    max_seconds
        Keep the notes struck in the first this many seconds (cut there), or all.

    Raises
    ------
    InputError
        music21 is not installed or a piece is not in its corpus.
    """
    try:
        from music21 import corpus as music21_corpus
    except ImportError:
        raise InputError(None, "the repertoire needs music21 (pip install music21)") from None
    out = []
    for piece in pieces:
        try:
            score = music21_corpus.parse(piece.path)
        except Exception as error:  # music21 raises its own many kinds
            raise InputError(None, f"music21 corpus: cannot read {piece.path}: {error}") from None
        notes = _piano_notes(score, 60.0 / piece.tempo_bpm)
        if max_seconds is not None:
            notes = notes.between(0.0, max_seconds, clip=True)
            notes = notes[notes.onset_s < max_seconds]
        source = f"music21:{piece.path}"
        out.append((piece, Score(piece.name, piece.composer, notes, source=source)))
    return out


def _piano_notes(score, beat_s: float) -> Notes:
    """The notes of the piano staves (all parts when none is named or typed a piano)."""
    parts = [p for p in score.parts if _is_piano(p)] or list(score.parts)
    onset, offset, pitch = [], [], []
    for part in parts:
        for element in part.stripTies().flatten().notes:
            for p in element.pitches:
                start = float(element.offset) * beat_s
                onset.append(start)
                offset.append(start + max(float(element.quarterLength), 0.125) * beat_s)
                pitch.append(int(p.midi))
    notes = Notes(onset, offset, pitch, 68)
    return notes.sorted()


def _is_piano(part) -> bool:
    names = (str(part.partName or ""), type(part.getInstrument()).__name__)
    return any("piano" in n.lower() for n in names)


# ----------------------------------------------------------------------------------------------
# Stress cases


@dataclass(frozen=True)
class StressCase:
    """A generated passage: what it tests, and whether it is held out."""

    name: str
    score: Score
    held_out: bool = False


def _score(name: str, rows: list[tuple[float, float, str | int, int]], beat_s: float) -> Score:
    """``rows`` of ``(start beat, length in beats, pitch, hand)`` as a quantized score."""
    onset = np.array([r[0] for r in rows]) * beat_s
    length = np.array([r[1] for r in rows]) * beat_s
    pitch = [parse_pitch(r[2]) if isinstance(r[2], str) else r[2] for r in rows]
    notes = Notes(onset, onset + length, pitch, 68)
    hands = np.array([r[3] for r in rows], dtype=np.int8)
    order = np.lexsort((notes.pitch, notes.onset_s))
    return Score(name, "stress case", notes[order], hands=hands[order], source=f"stress:{name}")


def _chord(beat: float, length: float, pitches: str, hand: int):
    return [(beat, length, p, hand) for p in pitches.split()]


def stride_bass(bars: int = 6, tempo_bpm: float = 100) -> Score:
    """Left-hand stride: a bass note on beats 1 and 3, a chord an octave and more above on 2 and 4;
    a right-hand melody in eighths."""
    rows = []
    basses = ("C2", "G1", "F2", "G2")
    chords = ("E3 G3 C4", "D3 F3 B3", "F3 A3 C4", "D3 F3 B3")
    melody = ("E5", "G5", "C6", "G5", "D5", "F5", "B5", "F5")
    for bar in range(bars):
        for beat in range(4):
            t = bar * 4 + beat
            if beat % 2 == 0:
                rows.append((t, 0.9, basses[bar % 4], LEFT))
            else:
                rows += _chord(t, 0.9, chords[bar % 4], LEFT)
        for k in range(8):
            rows.append((bar * 4 + k / 2, 0.45, melody[(bar + k) % 8], RIGHT))
    return _score(f"stride bass, {tempo_bpm:g} bpm", rows, 60.0 / tempo_bpm)


def wide_arpeggios(bars: int = 6, tempo_bpm: float = 72) -> Score:
    """Left-hand arpeggios over two octaves in sixteenths (a nocturne's accompaniment), a melody
    above in the right hand."""
    figures = (
        ("C2", "G2", "E3", "C4"),
        ("A1", "E2", "C3", "A3"),
        ("F1", "C2", "A2", "F3"),
        ("G1", "D2", "B2", "G3"),
    )
    rows = []
    for bar in range(bars):
        up = figures[bar % 4]
        pattern = [*up, up[2], up[1]] * 2 + [up[0], up[1], up[2], up[3]]
        for k, p in enumerate(pattern[:16]):
            rows.append((bar * 4 + k / 4, 0.25, p, LEFT))
        rows.append((bar * 4, 2.0, ("E5", "C5", "A4", "B4")[bar % 4], RIGHT))
        rows.append((bar * 4 + 2, 2.0, ("G5", "E5", "C5", "D5")[bar % 4], RIGHT))
    return _score(f"wide arpeggios, {tempo_bpm:g} bpm", rows, 60.0 / tempo_bpm)


def two_octave_leaps(bars: int = 6, tempo_bpm: float = 112) -> Score:
    """Each hand leaps two octaves every eighth note (a chord, then a single note)."""
    rows = []
    for bar in range(bars):
        for k in range(8):
            t = bar * 4 + k / 2
            if k % 2 == 0:
                rows += _chord(t, 0.4, "C4 E4 G4", RIGHT)
                rows.append((t, 0.4, "C2", LEFT))
            else:
                rows.append((t, 0.4, "C6", RIGHT))
                rows += (
                    _chord(t, 0.4, "C3 E3 G3", LEFT) if bar % 2 else _chord(t, 0.4, "G1 D2", LEFT)
                )
    return _score(f"two-octave leaps, {tempo_bpm:g} bpm", rows, 60.0 / tempo_bpm)


def five_note_chords(bars: int = 6, tempo_bpm: float = 80) -> Score:
    """Five-note chords in each hand, on every beat."""
    right = ("C4 E4 G4 A4 C5", "D4 F4 A4 B4 D5", "E4 G4 A4 C5 E5", "B3 D4 F4 G4 B4")
    left = ("C3 E3 G3 A3 C4", "D3 F3 G3 A3 D4", "A2 C3 E3 F3 A3", "G2 B2 D3 E3 G3")
    rows = []
    for bar in range(bars):
        for beat in range(4):
            rows += _chord(bar * 4 + beat, 0.9, right[(bar + beat) % 4], RIGHT)
            rows += _chord(bar * 4 + beat, 0.9, left[(bar + beat) % 4], LEFT)
    return _score(f"five-note chords, {tempo_bpm:g} bpm", rows, 60.0 / tempo_bpm)


def trills(bars: int = 4, tempo_bpm: float = 80) -> Score:
    """Trills in thirty-seconds, the right hand on a whole tone, the left on a semitone."""
    rows = []
    for bar in range(bars):
        for k in range(32):
            t = bar * 4 + k / 8
            rows.append((t, 0.12, ("D5", "E5")[k % 2], RIGHT))
            if bar % 2:
                rows.append((t, 0.12, ("B2", "C3")[k % 2], LEFT))
        if not bar % 2:
            rows += _chord(bar * 4, 3.8, "C3 G3", LEFT)
    return _score(f"trills, {tempo_bpm:g} bpm", rows, 60.0 / tempo_bpm)


def repeated_notes(bars: int = 4, tempo_bpm: float = 120) -> Score:
    """One key struck every sixteenth (a toccata's repeated note), and a left-hand line."""
    rows = []
    for bar in range(bars):
        for k in range(16):
            rows.append((bar * 4 + k / 4, 0.2, ("A4", "A4", "G4", "A4")[bar % 4], RIGHT))
        for beat in range(4):
            rows.append((bar * 4 + beat, 0.9, ("A2", "E3", "A3", "E3")[beat], LEFT))
    return _score(f"repeated notes, {tempo_bpm:g} bpm", rows, 60.0 / tempo_bpm)


def hands_crossing(bars: int = 6, tempo_bpm: float = 88) -> Score:
    """The right hand keeps a figure in the middle; the left hand crosses over it to play a note
    high above on every other beat, and back to the bass."""
    rows = []
    figure = ("C4", "E4", "G4", "E4")
    for bar in range(bars):
        for k in range(8):
            rows.append((bar * 4 + k / 2, 0.45, figure[k % 4], RIGHT))
        for beat in range(4):
            pitch = ("C2", "D5", "G2", "E5")[beat] if bar % 2 else ("C2", "G5", "G2", "A5")[beat]
            rows.append((bar * 4 + beat, 0.8, pitch, LEFT))
    return _score(f"hands crossing, {tempo_bpm:g} bpm", rows, 60.0 / tempo_bpm)


def hand_over_hand(bars: int = 4, tempo_bpm: float = 76) -> Score:
    """A C major arpeggio over four octaves in sixteenths, three notes a hand, the left hand
    passing over the right on the way up, the right over the left on the way down."""
    rows = []
    up = [
        ("C2", LEFT),
        ("E2", LEFT),
        ("G2", LEFT),
        ("C3", RIGHT),
        ("E3", RIGHT),
        ("G3", RIGHT),
        ("C4", LEFT),
        ("E4", LEFT),
        ("G4", LEFT),
        ("C5", RIGHT),
        ("E5", RIGHT),
        ("G5", RIGHT),
    ]
    down = [
        ("C6", RIGHT),
        ("G5", RIGHT),
        ("E5", RIGHT),
        ("C5", LEFT),
        ("G4", LEFT),
        ("E4", LEFT),
        ("C4", RIGHT),
        ("G3", RIGHT),
        ("E3", RIGHT),
        ("C3", LEFT),
        ("G2", LEFT),
        ("E2", LEFT),
    ]
    sequence = (up + down) * bars
    for k, (pitch, hand) in enumerate(sequence):
        rows.append((k / 4, 0.25, pitch, hand))
    return _score(f"hand-over-hand arpeggios, {tempo_bpm:g} bpm", rows, 60.0 / tempo_bpm)


def scales_in_contrary_motion(octaves: int = 2, tempo_bpm: float = 116) -> Score:
    """C major in sixteenths, hands two octaves apart moving apart and back (thumb under)."""
    up_steps, down_steps = (0, 2, 4, 5, 7, 9, 11), (0, 1, 3, 5, 7, 8, 10)
    up = [60 + 12 * (k // 7) + up_steps[k % 7] for k in range(7 * octaves + 1)]
    down = [48 - 12 * (k // 7) - down_steps[k % 7] for k in range(7 * octaves + 1)]
    rows = []
    for k, (right, left) in enumerate(zip(up + up[-2::-1], down + down[-2::-1], strict=True)):
        rows.append((k / 4, 0.25, right, RIGHT))
        rows.append((k / 4, 0.25, left, LEFT))
    return _score(f"contrary scales, {tempo_bpm:g} bpm", rows, 60.0 / tempo_bpm)


def stress_cases() -> list[StressCase]:
    """The generated stress cases (two held out: a faster stride and a faster leap)."""
    return [
        StressCase("stride bass", stride_bass()),
        StressCase("wide arpeggios", wide_arpeggios()),
        StressCase("two-octave leaps", two_octave_leaps()),
        StressCase("five-note chords", five_note_chords()),
        StressCase("trills", trills()),
        StressCase("repeated notes", repeated_notes()),
        StressCase("hands crossing", hands_crossing()),
        StressCase("hand-over-hand arpeggios", hand_over_hand()),
        StressCase("contrary scales", scales_in_contrary_motion()),
        StressCase("stride bass, fast", stride_bass(tempo_bpm=132), held_out=True),
        StressCase("two-octave leaps, fast", two_octave_leaps(tempo_bpm=138), held_out=True),
    ]
