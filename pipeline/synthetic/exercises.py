"""Generated piano exercises for the training corpus, with the hand that plays each note.

Scales, arpeggios, block and broken chords, scales in octaves and Hanon's first exercises, in any
major or (harmonic) minor key, at any tempo, hands together (the left hand one or two octaves below
the right) or one hand alone. Every exercise is a quantized score: times in seconds from its first
note at a steady tempo, legato, accented on the beat. The corpus mode humanizes them before the
virtual pianist plays them.

:func:`exercise_program` chains them into practice sessions of several keys each (about half a
minute to a minute), cycling through the kinds, keys and tempi, until a number of minutes is
filled.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from pipeline.core.midi import Notes
from pipeline.data.pieces import parse_pitch

__all__ = [
    "KINDS",
    "Exercise",
    "arpeggio",
    "block_chords",
    "broken_chords",
    "chain",
    "exercise_program",
    "hanon",
    "octave_scale",
    "scale",
]

Mode = Literal["major", "minor"]
Hands = Literal["both", "left", "right"]

LEFT, RIGHT = 0, 1
KINDS = ("scale", "arpeggio", "block chords", "broken chords", "octaves", "hanon")

_STEPS: dict[str, tuple[int, ...]] = {
    "major": (0, 2, 4, 5, 7, 9, 11),
    "minor": (0, 2, 3, 5, 7, 8, 11),  # harmonic minor, as scales are practised
}
_ACCENT = 12
_VELOCITY = 68
# Chord roots of the progressions, as scale degrees (I IV V I and i iv V i).
_PROGRESSION = (0, 3, 4, 0)
_HANON = {
    1: (0, 2, 3, 4, 5, 4, 3, 2),
    2: (0, 2, 5, 4, 3, 4, 3, 2),
    3: (0, 2, 5, 4, 3, 2, 3, 4),
}


@dataclass(frozen=True, eq=False)
class Exercise:
    """A generated score.

    Attributes
    ----------
    name
        Says what it is, e.g. ``"scale, D major, 2 octaves, 96 bpm"``.
    kind
        One of :data:`KINDS`, or ``"mixed"`` for a chain of several.
    notes
        Onsets from 0 s, sorted by onset then pitch; velocities 1..127.
    hands
        (n,) int8 in the order of ``notes``: 0 left, 1 right.
    tempo_bpm
        Beats (quarter notes) per minute.
    """

    name: str
    kind: str
    notes: Notes
    hands: NDArray[np.int8]
    tempo_bpm: float

    @property
    def duration_s(self) -> float:
        """Seconds from the first onset to the last offset."""
        return self.notes.end_s


class _Score:
    """Notes collected in beats, then timed at a tempo."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, int, int, int]] = []

    def add(self, beat: float, beats: float, pitch: int, hand: int, accent: bool) -> None:
        if not 21 <= pitch <= 108:
            raise ValueError(f"the exercise leaves the keyboard (pitch {pitch})")
        velocity = _VELOCITY + (_ACCENT if accent else 0)
        self.rows.append((beat, beats, int(pitch), velocity, hand))

    def exercise(self, name: str, kind: str, tempo_bpm: float) -> Exercise:
        if tempo_bpm <= 0 or not math.isfinite(tempo_bpm):
            raise ValueError(f"tempo must be positive, got {tempo_bpm}")
        beat_s = 60.0 / tempo_bpm
        beat, beats, pitch, velocity, hand = (np.array(c) for c in zip(*self.rows, strict=True))
        order = np.lexsort((pitch, beat))
        onset = beat[order] * beat_s
        notes = Notes(onset, onset + beats[order] * beat_s, pitch[order], velocity[order])
        return Exercise(name, kind, notes, hand[order].astype(np.int8), float(tempo_bpm))


def _tonic_pitch(tonic: int | str) -> int:
    return parse_pitch(tonic) if isinstance(tonic, str) else int(tonic)


def _degree_pitch(tonic: int, mode: Mode, degree: int) -> int:
    """MIDI pitch of scale degree ``degree`` (0 = the tonic; negative goes down)."""
    steps = _STEPS[mode]
    return tonic + 12 * (degree // 7) + steps[degree % 7]


def _key_name(tonic: int, mode: Mode) -> str:
    names = ("C", "C#", "D", "Eb", "E", "F", "F#", "G", "Ab", "A", "Bb", "B")
    return f"{names[tonic % 12]} {mode}"


def _hand_offsets(hands: Hands, gap_octaves: int) -> list[tuple[int, int]]:
    """(hand, semitones from the right hand's part) of each hand that plays."""
    if gap_octaves < 1:
        raise ValueError("the hands play at least one octave apart")
    parts = {"left": [(LEFT, -12 * gap_octaves)], "right": [(RIGHT, 0)]}
    parts["both"] = parts["left"] + parts["right"]
    if hands not in parts:
        raise ValueError(f"hands must be 'both', 'left' or 'right', got {hands!r}")
    return parts[hands]


def _hands_text(hands: Hands, gap_octaves: int) -> str:
    if hands == "both":
        return f"hands {gap_octaves} octave{'s' * (gap_octaves > 1)} apart"
    return f"{hands} hand"


def _line(
    score: _Score,
    degrees: Sequence[int],
    tonic: int,
    mode: Mode,
    per_beat: int,
    parts: list[tuple[int, int]],
    start_beat: float = 0.0,
) -> float:
    """A single line of scale degrees in every hand of ``parts``; the last note lasts a beat.

    Returns the beat after the line.
    """
    step = 1.0 / per_beat
    for i, degree in enumerate(degrees):
        last = i == len(degrees) - 1
        beat = start_beat + i * step
        for hand, shift in parts:
            pitch = _degree_pitch(tonic, mode, degree) + shift
            score.add(beat, 1.0 if last else step, pitch, hand, accent=i % per_beat == 0)
    return start_beat + (len(degrees) - 1) * step + 1.0


def _up_and_down(top: int) -> list[int]:
    return [*range(top + 1), *range(top - 1, -1, -1)]


def scale(
    tonic: int | str = "C4",
    mode: Mode = "major",
    *,
    tempo_bpm: float = 96.0,
    octaves: int = 2,
    per_beat: int = 4,
    hands: Hands = "both",
    gap_octaves: int = 1,
) -> Exercise:
    """A scale up and down ``octaves`` octaves, ``per_beat`` notes to the beat.

    ``tonic`` is where the right hand starts (a pitch name or MIDI number); the left hand plays
    ``gap_octaves`` octaves lower.
    """
    root = _tonic_pitch(tonic)
    score = _Score()
    parts = _hand_offsets(hands, gap_octaves)
    _line(score, _up_and_down(7 * octaves), root, mode, per_beat, parts)
    name = (
        f"scale, {_key_name(root, mode)}, {octaves} octave{'s' * (octaves > 1)}, "
        f"{_hands_text(hands, gap_octaves)}, {tempo_bpm:g} bpm"
    )
    return score.exercise(name, "scale", tempo_bpm)


def arpeggio(
    tonic: int | str = "C4",
    mode: Mode = "major",
    *,
    tempo_bpm: float = 80.0,
    octaves: int = 2,
    per_beat: int = 4,
    hands: Hands = "both",
    gap_octaves: int = 1,
) -> Exercise:
    """The tonic triad's arpeggio (root position) up and down ``octaves`` octaves."""
    root = _tonic_pitch(tonic)
    chord = [d + 7 * octave for octave in range(octaves) for d in (0, 2, 4)] + [7 * octaves]
    degrees = chord + chord[-2::-1]
    score = _Score()
    _line(score, degrees, root, mode, per_beat, _hand_offsets(hands, gap_octaves))
    name = (
        f"arpeggio, {_key_name(root, mode)}, {octaves} octave{'s' * (octaves > 1)}, "
        f"{_hands_text(hands, gap_octaves)}, {tempo_bpm:g} bpm"
    )
    return score.exercise(name, "arpeggio", tempo_bpm)


def octave_scale(
    tonic: int | str = "C4",
    mode: Mode = "major",
    *,
    tempo_bpm: float = 72.0,
    octaves: int = 1,
    per_beat: int = 2,
    hands: Hands = "both",
    gap_octaves: int = 2,
) -> Exercise:
    """A scale in octaves: each hand plays every degree with thumb and little finger at once.

    The right hand's octaves start at ``tonic``; the left hand's ``gap_octaves`` lower.
    """
    root = _tonic_pitch(tonic)
    score = _Score()
    parts = _hand_offsets(hands, gap_octaves)
    doubled = [(hand, shift + extra) for hand, shift in parts for extra in (0, 12)]
    _line(score, _up_and_down(7 * octaves), root, mode, per_beat, doubled)
    name = (
        f"octaves, {_key_name(root, mode)}, {octaves} octave{'s' * (octaves > 1)}, "
        f"{_hands_text(hands, gap_octaves)}, {tempo_bpm:g} bpm"
    )
    return score.exercise(name, "octaves", tempo_bpm)


def _triad(tonic: int, mode: Mode, root_degree: int) -> list[int]:
    """(3,) pitches of the diatonic triad on ``root_degree``, root position."""
    return [_degree_pitch(tonic, mode, root_degree + step) for step in (0, 2, 4)]


def _closest_voicing(triad: list[int], previous: list[int] | None, around: int) -> list[int]:
    """The inversion of ``triad`` (close position) nearest to ``previous`` (or to ``around``)."""
    candidates = []
    for inversion in range(3):
        notes = sorted(triad[inversion:] + [p + 12 for p in triad[:inversion]])
        for shift in (-24, -12, 0, 12):
            candidates.append([p + shift for p in notes])
    reference = np.array(previous) if previous is not None else np.full(3, around)
    return min(candidates, key=lambda v: float(np.abs(np.array(v) - reference).sum()))


def _progression_voicings(tonic: int, mode: Mode) -> list[tuple[list[int], list[int]]]:
    """(right-hand triad, left-hand triad) of each chord of I IV V I: the right hand in close
    position with smooth voice leading, the left hand in root position below it."""
    voicings, previous = [], None
    for degree in _PROGRESSION:
        triad = _triad(tonic, mode, degree)
        right = _closest_voicing(triad, previous, tonic + 7)
        previous = right
        left = list(triad)
        while left[-1] > min(right) - 3:  # the left hand stays below the right hand
            left = [p - 12 for p in left]
        voicings.append((right, left))
    return voicings


def block_chords(
    tonic: int | str = "C4",
    mode: Mode = "major",
    *,
    tempo_bpm: float = 72.0,
    beats_per_chord: int = 2,
    repeats: int = 2,
) -> Exercise:
    """I-IV-V-I (i-iv-V-i in minor) as block chords: right-hand close triads with smooth voice
    leading, left-hand root-position triads below; ``repeats`` times."""
    root = _tonic_pitch(tonic)
    score = _Score()
    beat = 0.0
    chords = _progression_voicings(root, mode) * repeats
    for i, (right, left) in enumerate(chords):
        length = beats_per_chord * (2 if i == len(chords) - 1 else 1)
        for pitch in right:
            score.add(beat, length, pitch, RIGHT, accent=True)
        for pitch in left:
            score.add(beat, length, pitch, LEFT, accent=True)
        beat += length
    name = f"block chords, {_key_name(root, mode)}, I-IV-V-I, {tempo_bpm:g} bpm"
    return score.exercise(name, "block chords", tempo_bpm)


def broken_chords(
    tonic: int | str = "C4",
    mode: Mode = "major",
    *,
    tempo_bpm: float = 80.0,
    per_beat: int = 4,
    repeats: int = 2,
) -> Exercise:
    """I-IV-V-I broken: each hand's triad as 1-3-5-3 figures (the left hand's in root position
    below the right hand's), one chord to two beats of ``per_beat`` notes."""
    root = _tonic_pitch(tonic)
    score = _Score()
    figure = (0, 1, 2, 1)
    step = 1.0 / per_beat
    beat = 0.0
    chords = _progression_voicings(root, mode) * repeats
    for right, left in chords:
        for i in range(2 * per_beat):
            index = figure[i % len(figure)]
            score.add(beat, step, right[index], RIGHT, accent=i % per_beat == 0)
            score.add(beat, step, left[index], LEFT, accent=i % per_beat == 0)
            beat += step
    right, left = chords[-1]
    for pitch in right:
        score.add(beat, 1.0, pitch, RIGHT, accent=True)
    score.add(beat, 1.0, left[0], LEFT, accent=True)
    name = f"broken chords, {_key_name(root, mode)}, I-IV-V-I, {tempo_bpm:g} bpm"
    return score.exercise(name, "broken chords", tempo_bpm)


def hanon(
    number: int = 1,
    tonic: int | str = "C4",
    mode: Mode = "major",
    *,
    tempo_bpm: float = 80.0,
    octaves: int = 2,
    hands: Hands = "both",
    gap_octaves: int = 1,
) -> Exercise:
    """Hanon's exercise ``number`` (1-3), sixteenths: its eight-note figure climbs the scale
    degree by degree for ``octaves`` octaves and comes down mirrored, ending on the tonic."""
    if number not in _HANON:
        raise ValueError(f"Hanon exercises 1-{len(_HANON)} are available, not {number}")
    root = _tonic_pitch(tonic)
    figure = _HANON[number]
    top = 7 * octaves
    # Up: the figure on every degree of the range; down: the mirrored figure from the peak.
    degrees = [start + d for start in range(top) for d in figure]
    degrees += [start - d for start in range(top + 4, 4, -1) for d in figure]
    degrees.append(0)
    score = _Score()
    _line(score, degrees, root, mode, 4, _hand_offsets(hands, gap_octaves))
    name = (
        f"Hanon {number}, {_key_name(root, mode)}, {octaves} octave{'s' * (octaves > 1)}, "
        f"{_hands_text(hands, gap_octaves)}, {tempo_bpm:g} bpm"
    )
    return score.exercise(name, "hanon", tempo_bpm)


def chain(
    exercises: Sequence[Exercise], *, name: str | None = None, gap_beats: float = 1.0
) -> Exercise:
    """Play ``exercises`` one after the other, ``gap_beats`` beats (of each one's tempo) apart."""
    if not exercises:
        raise ValueError("chain needs at least one exercise")
    parts, hands, start = [], [], 0.0
    for exercise in exercises:
        parts.append(exercise.notes.shifted(start))
        hands.append(exercise.hands)
        start += exercise.duration_s + gap_beats * 60.0 / exercise.tempo_bpm
    notes = Notes.concatenate(parts)
    kinds = {e.kind for e in exercises}
    return Exercise(
        name=name or "; ".join(e.name for e in exercises),
        kind=kinds.pop() if len(kinds) == 1 else "mixed",
        notes=notes,
        hands=np.concatenate(hands).astype(np.int8),
        tempo_bpm=exercises[0].tempo_bpm,
    )


# ----------------------------------------------------------------------------------------------
# Practice sessions

_MAJOR_KEYS = ("C", "G", "D", "A", "E", "B", "F", "Bb", "Eb", "Ab")
_MINOR_KEYS = ("A", "E", "D", "G", "C", "B", "F#", "F")
_TEMPI: dict[str, tuple[float, ...]] = {
    "scale": (60.0, 76.0, 92.0, 108.0),
    "arpeggio": (56.0, 68.0, 80.0, 92.0),
    "block chords": (60.0, 84.0, 108.0),
    "broken chords": (56.0, 72.0, 88.0),
    "octaves": (60.0, 80.0, 100.0),
    "hanon": (60.0, 76.0, 92.0),
}
_HANDS_CHOICES: tuple[tuple[Hands, int], ...] = (
    ("both", 1),
    ("both", 1),
    ("both", 2),
    ("right", 1),
    ("left", 1),
)


def _tonic_near_middle_c(name: str) -> int:
    """The pitch of key ``name`` from F#3 to F4, where the right hand starts."""
    pitch = parse_pitch(f"{name}4")
    return pitch - 12 if pitch > parse_pitch("F4") else pitch


def _one_exercise(kind: str, tonic: int, mode: Mode, tempo: float, rng: np.random.Generator):
    hands, gap = _HANDS_CHOICES[int(rng.integers(len(_HANDS_CHOICES)))]
    if kind == "scale":
        return scale(tonic, mode, tempo_bpm=tempo, hands=hands, gap_octaves=gap)
    if kind == "arpeggio":
        return arpeggio(tonic, mode, tempo_bpm=tempo, hands=hands, gap_octaves=gap)
    if kind == "octaves":
        return octave_scale(
            tonic, mode, tempo_bpm=tempo, hands=hands if hands != "both" else "both"
        )
    if kind == "block chords":
        return block_chords(tonic, mode, tempo_bpm=tempo)
    if kind == "broken chords":
        return broken_chords(tonic, mode, tempo_bpm=tempo)
    number = int(rng.integers(1, len(_HANON) + 1))
    return hanon(number, tonic, "major", tempo_bpm=tempo, hands=hands, gap_octaves=gap)


def exercise_program(minutes: float, *, seed: int = 0, keys_per_session: int = 3) -> list[Exercise]:
    """Practice sessions filling at least ``minutes`` minutes of playing.

    Each session is one kind of exercise (cycling through :data:`KINDS`) in
    ``keys_per_session`` keys (10 major and 8 minor keys, taken in turn from a random start) at
    one tempo of that kind's range, chained one beat apart; the hands
    (together one or two octaves apart, or one alone) are drawn at random per key.

    Parameters
    ----------
    minutes
        Total duration of the sessions' scores (without the corpus's lead-in and tail).
    seed
        The same seed gives the same program.
    keys_per_session
        Exercises chained into one session.
    """
    if not minutes > 0:
        raise ValueError(f"minutes must be positive, got {minutes}")
    rng = np.random.default_rng(seed)
    keys = [(k, "major") for k in _MAJOR_KEYS] + [(k, "minor") for k in _MINOR_KEYS]
    cursor = int(rng.integers(len(keys)))
    program: list[Exercise] = []
    total_s = 0.0
    while total_s < 60.0 * minutes:
        kind = KINDS[len(program) % len(KINDS)]
        tempi = _TEMPI[kind]
        tempo = tempi[int(rng.integers(len(tempi)))]
        parts = []
        for _ in range(keys_per_session):
            key, mode = keys[cursor % len(keys)]
            cursor += 1
            parts.append(_one_exercise(kind, _tonic_near_middle_c(key), mode, tempo, rng))
        keys_text = ", ".join(p.name.split(", ")[1] for p in parts)
        session = chain(parts, name=f"{kind}: {keys_text}, {tempo:g} bpm")
        program.append(session)
        total_s += session.duration_s
    return program
