"""Built-in pieces, written in a small text format in ``resources/pieces/``.

A piece file has one statement per line (``#`` at the start of a line or after a space begins a
comment); times are in sixteenth notes from the start, and a tempo line holds until the next one:

```
tempo  START  SIXTEENTHS_PER_MINUTE
pedal  START  END
note   START  LENGTH  PITCH  VELOCITY  HAND     (PITCH like C4, F#5, Bb3; HAND L or R)
```
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipeline.core.errors import InputError
from pipeline.core.midi import Notes, Pedal

PIECES_DIR = Path(__file__).resolve().parents[2] / "resources" / "pieces"
BUILTIN_PIECE = "fur_elise"

_PITCH = re.compile(r"^([A-Ga-g])([#b]*)(-?\d+)$")
_COMMENT = re.compile(r"(?:^|\s)#")
_STEPS = {"C": 0, "D": 2, "E": 4, "F": 5, "G": 7, "A": 9, "B": 11}


@dataclass(frozen=True)
class Piece:
    """A piece with the hand that plays each note.

    Attributes
    ----------
    notes
        The notes, times in seconds from the first note.
    hands
        (n,) int8, 0 left and 1 right, in the order of ``notes``.
    sustain
        Sustain pedal presses in seconds.
    """

    name: str
    notes: Notes
    hands: NDArray[np.int8]
    sustain: tuple[Pedal, ...]


def parse_pitch(name: str) -> int:
    """MIDI pitch of a name such as ``"C4"`` (60), ``"F#5"`` or ``"Bb3"``."""
    match = _PITCH.match(name.strip())
    if not match:
        raise ValueError(f"not a pitch name: {name!r}")
    letter, accidentals, octave = match.groups()
    shift = accidentals.count("#") - accidentals.count("b")
    return 12 * (int(octave) + 1) + _STEPS[letter.upper()] + shift


def load_piece(name: str = BUILTIN_PIECE) -> Piece:
    """Read ``resources/pieces/<name>.txt``."""
    path = PIECES_DIR / f"{name}.txt"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in PIECES_DIR.glob("*.txt")))
        raise InputError(path, f"no built-in piece named {name!r} (there are: {known})")
    return parse_piece(path.read_text(encoding="utf-8"), name=name, source=path)


def parse_piece(text: str, *, name: str, source: Path | None = None) -> Piece:
    tempos, pedals, notes = [], [], []
    for number, raw in enumerate(text.splitlines(), start=1):
        fields = _COMMENT.split(raw, maxsplit=1)[0].split()
        if not fields:
            continue
        try:
            _statement(fields, tempos, pedals, notes)
        except (ValueError, IndexError) as error:
            raise InputError(source, f"line {number}: {error}") from None
    if not tempos or not notes:
        raise InputError(source, "a piece needs at least one tempo line and one note")
    to_s = _sixteenths_to_seconds(sorted(tempos))
    start, length, pitch, velocity, hand = (np.array(c) for c in zip(*notes, strict=True))
    onset = to_s(start)
    order = np.lexsort((pitch, onset))
    offset = to_s(start + length)
    result = Notes(onset[order], offset[order], pitch[order], velocity[order])
    sustain = tuple(Pedal(float(to_s(a)), float(to_s(b))) for a, b in pedals)
    return Piece(name=name, notes=result, hands=hand[order].astype(np.int8), sustain=sustain)


def _statement(fields, tempos, pedals, notes) -> None:
    kind = fields[0]
    if kind == "tempo":
        tempos.append((float(fields[1]), float(fields[2])))
    elif kind == "pedal":
        pedals.append((float(fields[1]), float(fields[2])))
    elif kind == "note":
        hand = {"L": 0, "R": 1}[fields[5]] if fields[5] in ("L", "R") else None
        if hand is None:
            raise ValueError(f"hand must be L or R (got {fields[5]!r})")
        notes.append(
            (float(fields[1]), float(fields[2]), parse_pitch(fields[3]), int(fields[4]), hand)
        )
    else:
        raise ValueError(f"unknown statement {kind!r}")


def _sixteenths_to_seconds(tempos):
    """A function from sixteenths to seconds through the piecewise-constant tempo."""
    starts = np.array([t for t, _ in tempos])
    seconds_per = np.array([60.0 / rate for _, rate in tempos])
    # Seconds at the start of each tempo segment.
    origin = np.concatenate([[0.0], np.cumsum(np.diff(starts) * seconds_per[:-1])])

    def to_seconds(sixteenths):
        sixteenths = np.asarray(sixteenths, dtype=np.float64)
        segment = np.clip(np.searchsorted(starts, sixteenths, side="right") - 1, 0, None)
        return origin[segment] + (sixteenths - starts[segment]) * seconds_per[segment]

    return to_seconds
