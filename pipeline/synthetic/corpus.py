"""Corpus mode: motion and MIDI for training, no video, written in the FürElise dataset layout.

Sources are :class:`Score` objects: MIDI files (:func:`score_from_midi`), generated exercises
(:func:`exercise_scores`, see :mod:`pipeline.synthetic.exercises`) and Bach chorales from
music21's corpus (:func:`bach_chorales`). :func:`write_corpus` performs each of them once per
tempo factor and hand scale with the virtual pianist (:mod:`pipeline.synthetic.pianist`) and writes
one
piece folder each (:func:`pipeline.data.dataset.write_piece`) plus ``metadata.json``, so that the
dataset reader reads the corpus like the published data.

How a piece is made:

1. The score is stretched by the tempo factor; a quantized score (exercises, chorales) is
   humanized (onsets jitter by 6 ms, notes end a little early, velocities vary); notes of one key
   that overlap are resolved the way a piano resolves them (a re-strike ends the sounding note).
2. The first note is moved to :data:`LEAD_IN_S`; the motion runs to :data:`TAIL_S` after the last
   note, at :data:`~pipeline.data.dataset.FPS`; frame 0 is MIDI time 0. Every onset and offset is
   kept :data:`FRAME_MARGIN_S` from the frame times (:func:`_clear_of_frames`).
3. Hands (from the score, or :func:`~pipeline.synthetic.pianist.hands.split_hands`), fingering and
   fingertip targets are planned over the whole piece, exactly as
   :func:`~pipeline.synthetic.pianist.performer.perform` does.
4. The poses are solved in windows of about ``CorpusSolver.window_s`` seconds that overlap by
   ``overlap_s`` (the solver's memory and time grow with its frame count, and one line search
   over a whole piece serves its hardest frames worst); the windows' DoFs are cross-faded in the
   middle of each overlap. Windows run in ``workers`` processes (one torch thread each), with
   fewer iterations than the demo's; a window whose key presses come out wrong is solved again
   with the demo's settings.
5. The piece's key-press F1 (the contract's figure, as ``main.py demo`` computes its
   ``f1_ground_truth``) is measured on the motion and stored in the report, in
   ``metadata.json`` and in ``motion.pkl``.

Everything is written into a folder beside ``root`` (``.<name>.partial``) and moved into place at
the end, so that ``root`` is never half written. Each piece goes into that folder atomically, and a
record there lists the pieces written and the settings: a run that was cancelled, failed or killed
after some pieces goes on from them with ``resume=True`` and the same settings, and writes the
files an uninterrupted run writes.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.atomic import atomic_path, process_alive, replace_folder
from pipeline.core.errors import InputError
from pipeline.core.hand_dofs import clamp_to_limits, dofs_to_rotations
from pipeline.core.hand_model import HandModel
from pipeline.core.metrics import key_press_scores_during_notes, motion_pressed_keys
from pipeline.core.midi import Notes, Pedal, cut_window, piano_roll, read_midi, write_midi
from pipeline.core.progress import Progress, no_progress
from pipeline.core.rotations import matrix_to_axis_angle
from pipeline.core.skeleton import SIDES
from pipeline.core.torch_threads import one_torch_thread
from pipeline.data.dataset import (
    FPS,
    METADATA_FILE,
    MIDI_FILE,
    MOTION_FILE,
    STUDIO_KEY,
    ManoParams,
    PieceInfo,
    read_metadata,
    write_metadata,
    write_piece,
)
from pipeline.synthetic.exercises import Exercise, exercise_program
from pipeline.synthetic.pianist.performer import Plan, plan_performance
from pipeline.synthetic.pianist.pose_solver import SolverWeights, solve_poses

__all__ = [
    "CORPUS_SOLVER",
    "LEAD_IN_S",
    "MIN_F1",
    "TAIL_S",
    "CorpusReport",
    "CorpusSolver",
    "PieceReport",
    "Score",
    "ScorePerformance",
    "bach_chorales",
    "exercise_scores",
    "perform_score",
    "score_from_exercise",
    "score_from_midi",
    "write_corpus",
]

LEAD_IN_S = 1.0
"""Seconds of motion before the first note (the hands come to the keys)."""
TAIL_S = 1.0
"""Seconds of motion after the last note ends."""
MIN_F1 = 0.97
"""Key-press F1 below which a piece is reported in :attr:`CorpusReport.warnings`."""


@dataclass(frozen=True)
class CorpusSolver:
    """How the corpus solves poses: fast first, then further where needed.

    Attributes
    ----------
    first
        The pose solver's settings for every window: the demo's loss with 120 iterations
        instead of 300.
    retry
        Settings for a window whose own key-press F1 falls below ``retry_below_f1`` after the
        first solve: the solve goes on from the first one's poses for ``retry.iterations``
        more (180: 300 in all, the demo's count); the better of the two is kept. ``None``:
        never.
    retry_below_f1
        See ``retry``. 0.99, the median the repertoire asks for: 120 iterations leave some
        windows unconverged (a fingertip a millimetre short of its key's press depth), and
        those are the windows whose F1 falls below it.
    fallback
        Settings for a window still below ``retry_below_f1`` after the retry: solved afresh
        with the wrist's position in units of 5 cm instead of metres (see
        :func:`~pipeline.synthetic.pianist.pose_solver.solve_poses`), which settles fingers
        on neighbouring black and white keys that the solve in metres leaves beside their
        keys (close block chords at hand 0.9); the best of the solves is kept. ``None``:
        never.
    window_s, overlap_s
        Length of the windows and of their overlaps, seconds.
    """

    first: SolverWeights = field(default_factory=lambda: SolverWeights(iterations=120))
    retry: SolverWeights | None = field(default_factory=lambda: SolverWeights(iterations=180))
    retry_below_f1: float = 0.99
    fallback: SolverWeights | None = field(
        default_factory=lambda: SolverWeights(iterations=300, translation_unit_m=0.05)
    )
    window_s: float = 12.0
    overlap_s: float = 1.5

    def check(self) -> None:
        """Raise :class:`InputError` for windows that cannot work."""
        if not (self.window_s >= 4.0 and 0.5 <= self.overlap_s <= self.window_s / 3):
            raise InputError(
                None, "windows must be at least 4 s long and overlap by 0.5 s to a third of one"
            )


CORPUS_SOLVER = CorpusSolver()
"""The corpus's default: windows of 12 s, 120 iterations, 180 more where a window's key-press F1
is below 0.99, and a fresh solve in other units where it still is (``docs/synthetic.md`` has the
figures)."""

FRAME_MARGIN_S = 0.004
"""Every onset and offset is kept this far from the frame times (see :func:`_clear_of_frames`)."""

HAND_SCALE_RANGE = (0.85, 1.15)
_WRITE_FRACTION = 0.02  # of the progress bar kept for the metadata and the final move


# ----------------------------------------------------------------------------------------------
# Sources


@dataclass(frozen=True, eq=False)
class Score:
    """Something for the virtual pianist to play.

    Attributes
    ----------
    name, composer
        For ``metadata.json``.
    notes
        Seconds (any start; the corpus moves the first onset to :data:`LEAD_IN_S`); notes off
        the 88 keys are dropped when it is played.
    hands
        (n,) int8 hand of each note (0 left, 1 right), or ``None`` to let the pianist choose.
    sustain
        Sustain pedal presses on the notes' clock.
    humanize
        Whether the timing is a quantized score to be played like a person (not a recording).
    source
        Where it came from (``"exercise"``, ``"music21:bach/bwv269"``, a MIDI file's path).
    """

    name: str
    composer: str
    notes: Notes
    hands: NDArray[np.int8] | None = None
    sustain: tuple[Pedal, ...] = ()
    humanize: bool = True
    source: str = ""

    def __post_init__(self) -> None:
        if self.hands is not None:
            hands = np.asarray(self.hands)
            if hands.shape != (len(self.notes),) or not np.isin(hands, (0, 1)).all():
                raise ValueError(f"{self.name}: hands must hold 0 or 1 for each of the notes")

    @property
    def duration_s(self) -> float:
        """Seconds from the first onset to the last offset."""
        if not len(self.notes):
            return 0.0
        return self.notes.end_s - float(self.notes.onset_s.min())


def score_from_midi(
    path: str | os.PathLike[str], *, max_seconds: float | None = None, humanize: bool = False
) -> Score:
    """A MIDI file as a source (hands chosen by the pianist; no humanizing by default, since a
    file is often a recorded performance already).

    Parameters
    ----------
    path
        Type 0 or 1 MIDI file.
    max_seconds
        Keep only the notes starting within this many seconds of the first one (cut there).

    Raises
    ------
    InputError
        The file is not readable MIDI or has no notes on the 88 keys (in the kept part).
    """
    performance = read_midi(path)
    notes = performance.notes[performance.notes.on_keyboard]
    if not len(notes):
        raise InputError(path, "has no notes on the 88 keys to perform")
    sustain = performance.sustain
    if max_seconds is not None:
        start = float(notes.onset_s.min())
        _, notes, sustain = cut_window(notes, sustain, start, start + max_seconds)
    if not len(notes):
        raise InputError(path, f"has no notes in its first {max_seconds:g} s")
    return Score(
        name=Path(path).stem,
        composer="unknown",
        notes=notes.sorted(),
        hands=None,
        sustain=sustain,
        humanize=humanize,
        source=os.fspath(path),
    )


def score_from_exercise(exercise: Exercise) -> Score:
    """A generated exercise as a source (its hands, humanized)."""
    return Score(
        name=exercise.name,
        composer="exercise",
        notes=exercise.notes,
        hands=exercise.hands,
        humanize=True,
        source=f"exercise:{exercise.kind}",
    )


def exercise_scores(minutes: float, *, seed: int = 0) -> list[Score]:
    """:func:`~pipeline.synthetic.exercises.exercise_program` as sources: practice sessions of
    every kind of exercise filling at least ``minutes`` minutes."""
    return [score_from_exercise(e) for e in exercise_program(minutes, seed=seed)]


ChoraleHands = Literal["voices", "pianist"]


def bach_chorales(
    count: int,
    *,
    tempo_bpm: float = 72.0,
    first: int = 0,
    hands: ChoraleHands = "voices",
    fermata_beats: float = 1.0,
) -> list[Score]:
    """Bach's four-part chorales from music21's corpus (shipped in its wheel; no network).

    Parameters
    ----------
    count
        How many, in Riemenschneider's order from number ``first + 1``.
    tempo_bpm
        Quarter notes per minute.
    first
        How many to skip.
    hands
        ``"voices"``: soprano and alto in the right hand, tenor and bass in the left, but a
        tenor (alto) note more than an octave from the bass (soprano) goes to the other hand;
        ``"pianist"``: let the virtual pianist split every chord between the hands.
    fermata_beats
        Beats added after every fermata (a held phrase end).

    Raises
    ------
    InputError
        music21 is not installed, or the corpus holds fewer chorales.
    """
    try:
        from music21 import corpus as music21_corpus
    except ImportError:
        raise InputError(None, "Bach chorales need music21 (pip install music21)") from None
    names = list(
        music21_corpus.chorales.Iterator(numberingSystem="riemenschneider", returnType="filename")
    )
    scores: list[Score] = []
    for number, name in enumerate(names[first:], start=first + 1):
        if len(scores) == count:
            break
        voices = _chorale_voices(music21_corpus.parse(name))
        if voices is None:
            continue
        notes, voice = _voices_to_notes(voices, 60.0 / tempo_bpm, fermata_beats)
        hand = _hands_for_voices(notes, voice)
        keep = _playable(notes, voice, hand) if hands == "voices" else np.ones(len(notes), bool)
        notes, voice, hand = notes[keep], voice[keep], hand[keep]
        scores.append(
            Score(
                name=f"Chorale {name.split('/')[-1].upper()} (Riemenschneider {number})",
                composer="Johann Sebastian Bach",
                notes=notes,
                hands=hand if hands == "voices" else None,
                humanize=True,
                source=f"music21:{name}",
            )
        )
    if len(scores) < count:
        raise InputError(None, f"music21's corpus has only {len(scores)} four-part chorales here")
    return scores


_VOICES = ("soprano", "alto", "tenor", "bass")
_OCTAVE = 12


def _chorale_voices(score: Any) -> list[list[tuple[float, float, int, bool]]] | None:
    """Each voice's notes ``(offset, length, pitch, fermata)`` in quarter notes, or ``None``
    when the score does not have the four voices by name."""
    by_name = {str(part.partName or "").strip().lower(): part for part in score.parts}
    if not all(v in by_name for v in _VOICES):
        return None
    voices = []
    for v in _VOICES:
        part = by_name[v].stripTies()
        rows = []
        for element in part.flatten().notes:
            fermata = any(type(e).__name__ == "Fermata" for e in element.expressions)
            for pitch in element.pitches:
                rows.append(
                    (float(element.offset), float(element.quarterLength), int(pitch.midi), fermata)
                )
        voices.append(rows)
    return voices


def _voices_to_notes(voices, beat_s: float, fermata_beats: float):
    """Notes (sorted) and the voice (0 soprano .. 3 bass) of each, fermatas held longer."""
    ends = sorted({o + q for rows in voices for o, q, _, f in rows if f})

    def seconds(quarters: float) -> float:
        extra = fermata_beats * sum(1 for e in ends if e <= quarters + 1e-9)
        return (quarters + extra) * beat_s

    onset, offset, pitch, voice = [], [], [], []
    for index, rows in enumerate(voices):
        for o, q, p, _ in rows:
            onset.append(seconds(o))
            offset.append(seconds(o + q))  # a note ending at a fermata lasts through the hold
            pitch.append(p)
            voice.append(index)
    notes = Notes(onset, offset, pitch, 64 + 8 * (np.array(voice) == 0))
    order = np.lexsort((notes.pitch, notes.onset_s))
    return notes[order], np.array(voice)[order]


def _hands_for_voices(notes: Notes, voice: NDArray[np.int64]) -> NDArray[np.int8]:
    """Soprano and alto in the right hand, tenor and bass in the left, except where a hand would
    span more than an octave: a tenor note goes to the right hand when it is more than an octave
    above the bass sounding with it (and within an octave of the upper voices), an alto note to
    the left hand in the mirror case, as a pianist playing from open score would."""
    hands = np.where(voice < 2, 1, 0).astype(np.int8)
    for i in np.flatnonzero((voice == 1) | (voice == 2)):
        during = (notes.onset_s < notes.offset_s[i]) & (notes.offset_s > notes.onset_s[i])
        pitch = int(notes.pitch[i])
        below = notes.pitch[during & (voice == 3)]
        above = notes.pitch[during & (voice == 0)]
        low_gap = pitch - int(below.min()) if len(below) else 0
        high_gap = int(above.max()) - pitch if len(above) else 0
        if voice[i] == 2 and low_gap > _OCTAVE and high_gap <= _OCTAVE:
            hands[i] = 1
        elif voice[i] == 1 and high_gap > _OCTAVE and low_gap <= _OCTAVE:
            hands[i] = 0
    return hands


def _playable(notes: Notes, voice: NDArray[np.int64], hands: NDArray[np.int8]) -> NDArray[np.bool_]:
    """(n,) False for inner-voice notes that would leave their hand spanning more than an octave
    with the notes sounding at their onset (a pianist leaves such a doubling out)."""
    keep = np.ones(len(notes), dtype=bool)
    for i in np.flatnonzero((voice == 1) | (voice == 2)):
        t = notes.onset_s[i]
        sounding = (notes.onset_s <= t + 1e-6) & (notes.offset_s > t) & (hands == hands[i])
        pitches = notes.pitch[sounding].astype(int)
        if pitches.max() - pitches.min() > _OCTAVE:
            keep[i] = False
    return keep


# ----------------------------------------------------------------------------------------------
# Reports


@dataclass(frozen=True)
class PieceReport:
    """One written piece.

    Attributes
    ----------
    piece_id, name, source
        Its folder, its name in ``metadata.json`` (with the variant), where it came from.
    seconds, notes
        Motion written (lead-in and tail included) and notes played.
    f1
        The contract's key-press F1 of the motion against the piece's MIDI (``None`` without
        notes).
    tempo_factor, hand_scale, subject_id
        The variant: tempo, hand size and the virtual pianist (one per hand scale).
    windows, windows_retried
        Solver windows, and how many of them were solved again with ``CorpusSolver.retry``.
    """

    piece_id: str
    name: str
    source: str
    seconds: float
    notes: int
    f1: float | None
    tempo_factor: float
    hand_scale: float
    subject_id: int
    windows: int = 1
    windows_retried: int = 0


@dataclass(frozen=True)
class CorpusReport:
    """What :func:`write_corpus` wrote.

    Attributes
    ----------
    root
        The corpus folder.
    pieces
        One report per piece, in piece-id order.
    motion_s
        Seconds of motion written, all pieces together.
    wall_s
        Seconds the whole run took.
    workers
        Processes that solved the poses.
    warnings
        One line each: pieces below :data:`MIN_F1`, notes dropped from sources.
    resumed
        Pieces an earlier run had written (``resume``); ``motion_s`` counts them, ``wall_s``
        does not.
    """

    root: Path
    pieces: tuple[PieceReport, ...]
    motion_s: float
    wall_s: float
    workers: int
    warnings: tuple[str, ...] = field(default=())
    resumed: int = 0

    @property
    def realtime_factor(self) -> float:
        """Seconds of motion made per second of wall time."""
        return self.motion_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def min_f1(self) -> float | None:
        values = [p.f1 for p in self.pieces if p.f1 is not None]
        return min(values) if values else None


# ----------------------------------------------------------------------------------------------
# Planning a piece


@dataclass(frozen=True, eq=False)
class _Job:
    """One piece to perform: the notes on the motion clock and everything fixed before solving."""

    index: int
    piece_id: str
    score: Score
    tempo_factor: float
    hand_scale: float
    subject_id: int
    betas: NDArray[np.float64]
    notes: Notes
    hands: NDArray[np.int8] | None
    sustain: tuple[Pedal, ...]
    frames: int


def _plan(notes: Notes, hands: NDArray[np.int8] | None, frames: int, hand_scale: float) -> Plan:
    """Hands, fingering and fingertip targets over the whole piece, exactly as ``perform``."""
    return plan_performance(notes, np.arange(frames) / FPS, hands=hands, hand_scale=hand_scale)


def _windows(frames: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """``(start, end)`` frame ranges covering ``frames``, neighbours sharing ``overlap`` frames.

    One window when the piece is at most 1.5 windows long; otherwise equal windows of about
    ``window`` frames.
    """
    if frames <= window * 3 // 2:
        return [(0, frames)]
    count = math.ceil((frames - overlap) / (window - overlap))
    length = math.ceil((frames + (count - 1) * overlap) / count)
    starts = [k * (length - overlap) for k in range(count)]
    return [(s, min(s + length, frames)) for s in starts[:-1]] + [(starts[-1], frames)]


def _read_back_order(notes: Notes, scratch: Path) -> NDArray[np.int64]:
    """Index into ``notes`` of each note read back from them written as MIDI, in read order.

    Writing rounds times to MIDI ticks and reading sorts the notes; chord notes whose onsets
    differ by less than a tick come back in another order than they were planned in.
    """
    with tempfile.TemporaryDirectory(dir=scratch) as folder:
        path = Path(folder) / "notes.mid"
        write_midi(path, notes)  # as write_piece writes midi.mid
        back = read_midi(path).notes
    order = np.empty(len(back), dtype=np.int64)
    taken = np.zeros(len(notes), dtype=bool)
    for i in range(len(back)):
        same = np.flatnonzero((notes.pitch == back.pitch[i]) & ~taken)
        best = same[np.argmin(np.abs(notes.onset_s[same] - back.onset_s[i]))]
        order[i], taken[best] = best, True
    return order


def _blend(
    parts: list[NDArray[np.float64]], windows: list[tuple[int, int]], frames: int
) -> NDArray[np.float64]:
    """(F, 2, 27) DoFs of the whole piece from each window's: in every overlap, a smoothstep
    cross-fade over its middle half (the outer quarters belong to the window they lie inside)."""
    result = np.zeros((frames, *parts[0].shape[1:]))
    weight = np.zeros(frames)
    for k, ((start, end), dofs) in enumerate(zip(windows, parts, strict=True)):
        w = np.ones(end - start)
        if k > 0:
            w *= _ramp(windows[k - 1][1] - start, end - start)
        if k + 1 < len(windows):
            w *= _ramp(end - windows[k + 1][0], end - start)[::-1]
        result[start:end] += w[:, None, None] * dofs
        weight[start:end] += w
    return result / weight[:, None, None]


def _ramp(overlap: int, length: int) -> NDArray[np.float64]:
    """(length,) 0 over the overlap's first quarter, smoothstep to 1 by its third quarter."""
    f = np.arange(length, dtype=np.float64)
    x = np.clip((f - overlap / 4) / max(overlap / 2, 1.0), 0.0, 1.0)
    ramp = x * x * (3 - 2 * x)
    # Neighbours' weights must not both vanish: keep a floor that the other side's ramp lifts.
    return np.maximum(ramp, 1e-9)


# ----------------------------------------------------------------------------------------------
# Solving windows (in worker processes or here)

_MODELS: dict[str, tuple[HandModel, HandModel]] = {}


def _models(device: str = "cpu") -> tuple[HandModel, HandModel]:
    """Both float64 hand models on ``device``, made once per process."""
    if device not in _MODELS:
        _MODELS[device] = (
            HandModel(SIDES[0], device=device, dtype=torch.float64),
            HandModel(SIDES[1], device=device, dtype=torch.float64),
        )
    return _MODELS[device]


def _init_worker() -> None:
    torch.set_num_threads(1)


@dataclass(frozen=True, eq=False)
class _Window:
    """One window's solver input (a slice of a :class:`Plan`) and the keys its notes hold."""

    tips: NDArray[np.float64]
    weights: NDArray[np.float64]
    pressing: NDArray[np.bool_]
    centre: NDArray[np.float64]
    betas: NDArray[np.float64]
    held: NDArray[np.bool_]  # (W, 88)
    press_z: NDArray[np.float64]  # (W, 2, 5)
    down: NDArray[np.bool_]  # (W, 2, 5)


def _window(plan: Plan, part: slice, betas: NDArray[np.float64], held) -> _Window:
    """The frames ``part`` of ``plan`` as a solver's window; ``held`` is the piece's (F, 88)
    piano roll."""
    return _Window(
        plan.tips[part],
        plan.weights[part],
        plan.pressing[part],
        plan.centre[part],
        betas,
        held[part],
        plan.press_z[part],
        plan.down[part],
    )


@dataclass(frozen=True, eq=False)
class _Solved:
    dofs: NDArray[np.float64]  # (W, 2, 27)
    f1: float | None
    retried: bool


def _solve_window(window: _Window, solver: CorpusSolver, device: str = "cpu") -> _Solved:
    """Solve a window; go on solving it with ``solver.retry`` if its key presses are off, and
    solve it afresh with ``solver.fallback`` if they still are; keep the best."""
    first = _solve_once(window, solver.first, device)
    if solver.retry is None or first.f1 is None or first.f1 >= solver.retry_below_f1:
        return first
    # From the first solve's poses: a fresh start would redo its iterations.
    tries = [first, _solve_once(window, solver.retry, device, initial=first.dofs)]
    if solver.fallback is not None and (tries[1].f1 or 0.0) < solver.retry_below_f1:
        tries.append(_solve_once(window, solver.fallback, device))
    best = max(reversed(tries), key=lambda t: t.f1 or 0.0)
    return _Solved(best.dofs, best.f1, retried=True)


def _solve_once(
    window: _Window, weights: SolverWeights, device: str, initial: NDArray | None = None
) -> _Solved:
    """One solve of ``window`` (from ``initial`` (W, 2, 27) DoFs where given)."""
    w = window
    models = _models(device)
    poses = solve_poses(
        w.tips,
        w.weights,
        w.pressing,
        w.centre,
        models,
        w.betas,
        press_z=w.press_z,
        down=w.down,
        solver=weights,
        initial=initial,
    )
    f1 = key_press_scores_during_notes(motion_pressed_keys(poses.joints), w.held).f1
    return _Solved(poses.dofs, f1, retried=False)


def _joints_and_params(dofs: NDArray[np.float64], betas: NDArray[np.float64]):
    """(F, 2, 21, 3) joints and (left, right) MANO parameters of the built-in template."""
    models = _models()
    joints, params = [], []
    with torch.no_grad():
        for h, model in enumerate(models):
            d = clamp_to_limits(torch.as_tensor(dofs[:, h], dtype=torch.float64))
            beta = torch.as_tensor(betas[h], dtype=torch.float64)
            joints.append(model.forward_dofs(d, beta).joints21.numpy())
            rotation, local, transl = dofs_to_rotations(d, model.dof_frames)
            params.append(
                ManoParams(
                    global_translation=transl.numpy().astype(np.float32),
                    global_rotation=rotation.numpy().astype(np.float32),
                    pose=matrix_to_axis_angle(local).flatten(-2).numpy().astype(np.float32),
                    shape=betas[h].astype(np.float32),
                )
            )
    return np.stack(joints, axis=1), (params[0], params[1])


def _f1(joints: NDArray, notes: Notes) -> float | None:
    held = piano_roll(notes, FPS, len(joints))
    return key_press_scores_during_notes(motion_pressed_keys(joints), held).f1


# ----------------------------------------------------------------------------------------------
# Preparing the jobs


def _humanized(notes: Notes, rng: np.random.Generator) -> Notes:
    """A quantized score played by a person: onsets jitter, notes end a little early."""
    onset = np.maximum(notes.onset_s + rng.normal(0.0, 0.006, len(notes)), 0.0)
    length = notes.offset_s - notes.onset_s
    articulated = np.maximum(0.82 * length, length - 0.035)
    velocity = np.clip(notes.velocity + rng.normal(0.0, 4.0, len(notes)), 20, 120).round()
    return Notes(onset, onset + articulated, notes.pitch, velocity)


def _resolve_same_key(notes: Notes, hands: NDArray[np.int8] | None, gap_s: float = 0.005):
    """Drop a note struck with another of its key (within 30 ms), end a sounding note ``gap_s``
    before its key's next onset (a piano's re-strike); sort by onset then pitch."""
    order = np.lexsort((notes.onset_s, notes.pitch))
    onset, offset, pitch = notes.onset_s[order], notes.offset_s[order].copy(), notes.pitch[order]
    keep = np.ones(len(order), dtype=bool)
    last = -1
    for i in range(len(order)):
        if last >= 0 and pitch[i] == pitch[last]:
            if onset[i] - onset[last] < 0.03:
                keep[i] = False
                offset[last] = max(offset[last], offset[i])
                continue
            offset[last] = min(offset[last], onset[i] - gap_s)
            offset[last] = max(offset[last], onset[last])
        last = i
    chosen = order[keep]
    result = Notes(onset[keep], offset[keep], pitch[keep], notes.velocity[chosen])
    final = np.lexsort((result.pitch, result.onset_s))
    return result[final], None if hands is None else np.asarray(hands)[chosen][final]


def _clear_of_frames(times_s: NDArray[np.float64], margin_s: float) -> NDArray[np.float64]:
    """Times moved (by at most ``margin_s``) to lie at least ``margin_s`` from every frame time.

    A key counts as pressed at a frame when its fingertip is below the press depth then. The
    fingertip crosses that depth at the note's onset and offset; one within a few milliseconds
    of a frame time would be on either side of it for a fraction of a millimetre of solver
    error, and the motion and the MIDI would disagree at that frame.
    """
    frames = times_s * FPS
    base = np.floor(frames)
    phase = frames - base
    margin = margin_s * FPS
    phase = np.clip(phase, margin, 1.0 - margin)
    return (base + phase) / FPS


def _subject_betas(hand_scale: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """(2, 10) one person's hands whose size gives ``hand_scale`` (the demo's relation,
    ``1 + 0.05 beta0 + 0.02 beta1``)."""
    beta = np.clip(rng.normal(0.0, 0.7, 10), -2.0, 2.0)
    beta[0] = (hand_scale - 1.0 - 0.02 * beta[1]) / 0.05
    return np.stack([beta, beta])


def _jobs(
    sources: Sequence[Score],
    tempi: Sequence[float],
    hand_scales: Sequence[float],
    max_minutes: float | None,
    seed: int,
) -> tuple[list[_Job], list[str]]:
    subject_rng = np.random.default_rng([seed, 1])
    subjects = [_subject_betas(s, subject_rng) for s in hand_scales]
    jobs: list[_Job] = []
    warnings: list[str] = []
    total_s = 0.0
    for score in sources:
        for factor in tempi:
            for subject, hand_scale in enumerate(hand_scales):
                if max_minutes is not None and total_s >= 60.0 * max_minutes:
                    return jobs, warnings
                rng = np.random.default_rng([seed, len(jobs), 2])
                job, dropped = _job(len(jobs), score, factor, hand_scale, subject, subjects, rng)
                if dropped:
                    warnings.append(f"{score.source or score.name}: {dropped}")
                jobs.append(job)
                total_s += job.frames / FPS
    return jobs, warnings


def _job(
    index, score: Score, factor: float, hand_scale, subject, subjects, rng
) -> tuple[_Job, str]:
    keep = score.notes.on_keyboard
    dropped = "" if keep.all() else f"left out {int((~keep).sum())} notes off the 88 keys"
    notes = score.notes[keep]
    hands = None if score.hands is None else np.asarray(score.hands)[keep]
    if not len(notes):
        raise InputError(score.source or None, f"{score.name}: no notes on the 88 keys to play")
    start = float(notes.onset_s.min())
    # Stretch about the first onset: tempo factor 2 plays twice as fast.
    notes = Notes(
        (notes.onset_s - start) / factor,
        (notes.offset_s - start) / factor,
        notes.pitch,
        np.maximum(notes.velocity, 1),
    )
    if score.humanize:
        notes = _humanized(notes, rng)
    shift = LEAD_IN_S - float(notes.onset_s.min())
    notes = notes.shifted(shift)
    notes, hands = _resolve_same_key(notes, hands, gap_s=2 * FRAME_MARGIN_S + 0.001)
    onset = _clear_of_frames(notes.onset_s, FRAME_MARGIN_S)
    offset = np.maximum(_clear_of_frames(notes.offset_s, FRAME_MARGIN_S), onset)
    notes = Notes(onset, offset, notes.pitch, notes.velocity)
    sustain = tuple(
        Pedal(
            (p.onset_s - start) / factor + shift, (p.offset_s - start) / factor + shift, p.channel
        )
        for p in score.sustain
        if (p.offset_s - start) / factor + shift > 0
    )
    sustain = tuple(Pedal(max(p.onset_s, 0.0), p.offset_s, p.channel) for p in sustain)
    frames = math.ceil((notes.end_s + TAIL_S) * FPS)
    job = _Job(
        index=index,
        piece_id=f"{index + 1:03d}",
        score=score,
        tempo_factor=float(factor),
        hand_scale=float(hand_scale),
        subject_id=subject,
        betas=subjects[subject],
        notes=notes,
        hands=hands,
        sustain=sustain,
        frames=frames,
    )
    return job, dropped


@dataclass(frozen=True, eq=False)
class ScorePerformance:
    """One source performed as the corpus performs it, in this process, nothing written.

    Attributes
    ----------
    notes
        The notes as performed (``plan.notes``: rolls and early releases), on the motion clock
        (frame ``i`` at ``i / FPS`` seconds).
    sustain
        The pedal presses on that clock.
    plan
        Hands, fingering and fingertip targets.
    dofs, joints
        (F, 2, 27) degrees of freedom and (F, 2, 21, 3) joints (metres) of both hands.
    betas
        (2, 10) hand shapes.
    f1
        The key-press F1 of ``joints`` against ``notes`` (``None`` without notes).
    """

    notes: Notes
    sustain: tuple[Pedal, ...]
    plan: Plan
    dofs: NDArray[np.float64]
    joints: NDArray[np.float64]
    betas: NDArray[np.float64]
    f1: float | None


def perform_score(
    score: Score,
    *,
    hand_scale: float = 1.0,
    tempo_factor: float = 1.0,
    seed: int = 0,
    solver: CorpusSolver = CORPUS_SOLVER,
    device: str = "cpu",
) -> ScorePerformance:
    """Perform one source exactly as :func:`write_corpus` would (its first piece, one subject of
    ``hand_scale``), solving its windows one after the other here; for benchmarks and tests."""
    jobs, _ = _jobs([score], [tempo_factor], [hand_scale], None, seed)
    job = jobs[0]
    plan = _plan(job.notes, job.hands, job.frames, job.hand_scale)
    windows = _windows(job.frames, round(solver.window_s * FPS), round(solver.overlap_s * FPS))
    held = piano_roll(plan.notes, FPS, job.frames)
    parts = []
    with one_torch_thread():
        for start, end in windows:
            part = slice(start, end)
            window = _window(plan, part, job.betas, held)
            parts.append(_solve_window(window, solver, device).dofs)
        dofs = _blend(parts, windows, job.frames)
        joints, _ = _joints_and_params(dofs, job.betas)
    return ScorePerformance(
        notes=plan.notes,
        sustain=job.sustain,
        plan=plan,
        dofs=dofs,
        joints=joints,
        betas=job.betas,
        f1=_f1(joints, plan.notes),
    )


# ----------------------------------------------------------------------------------------------
# The corpus


def write_corpus(
    root: str | os.PathLike[str],
    sources: Sequence[Score],
    *,
    seed: int = 0,
    hand_scales: Sequence[float] = (1.0,),
    tempi: Sequence[float] = (1.0,),
    max_minutes: float | None = None,
    workers: int = 2,
    solver: CorpusSolver = CORPUS_SOLVER,
    device: str | torch.device | None = None,
    progress: Progress | None = None,
    resume: bool = False,
    note: Callable[[str], None] | None = None,
) -> CorpusReport:
    """Perform every source and write the corpus in the FürElise dataset layout at ``root``.

    Parameters
    ----------
    root
        The corpus folder: new, empty, or an earlier corpus (replaced). Its parent must exist.
    sources
        What to play, in order; each is played once per tempo factor and per hand scale.
    seed
        Fixes the hands' shapes, the humanizing, everything: the same seed gives the same corpus.
    hand_scales
        Hand sizes relative to an average adult's, each in [0.85, 1.15]; each is one virtual
        pianist (``subject_id`` its index) with hand shapes of that size.
    tempi
        Tempo factors (2 plays twice as fast).
    max_minutes
        Stop taking pieces once this many minutes of motion are planned (whole pieces).
    workers
        Processes solving poses, one torch thread each (started with ``spawn``: a script that
        calls this must guard its top level with ``if __name__ == "__main__"``); 1 solves in
        this process. This process also uses one torch thread while it runs.
    solver
        Iterations, the retry rule and the windows (:data:`CORPUS_SOLVER` by default).
    device
        Where to solve: ``"cuda"`` solves every window in this process on the GPU (``workers``
        is then ignored); default the GPU when torch sees one, else the CPU.
    progress
        Reports and cancellation. A cancelled run leaves ``root`` as it was; the pieces it
        finished stay in the unfinished corpus beside it (``.<name>.partial``), for ``resume``.
    resume
        Go on with the unfinished corpus beside ``root`` (a cancelled, failed or killed run's),
        skipping the pieces it holds; it must have been started with the same sources, seed,
        hand scales, tempi, ``max_minutes`` and solver (``workers`` and ``device`` may differ).
        A finished corpus at ``root`` with the same pieces is returned as it is. Without an
        unfinished corpus, a run like any other.
    note
        ``note(line)`` hears what a resumed run found.

    Returns
    -------
    CorpusReport

    Raises
    ------
    InputError
        ``root`` cannot be written, a value is out of range, there is nothing to play, more
        than 999 pieces would be made, an unfinished corpus is there without ``resume`` (or
        another process is writing it), or ``resume`` finds one of other settings.
    """
    started = time.perf_counter()
    progress = progress or no_progress()
    root = Path(root)
    _check_arguments(root, sources, hand_scales, tempi, workers)
    solver.check()
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if device.type != "cpu":
        workers = 1
    jobs, warnings = _jobs(sources, tempi, hand_scales, max_minutes, seed)
    if len(jobs) > 999:
        raise InputError(root, f"{len(jobs)} pieces: the dataset layout holds at most 999")
    record = _Record.of(jobs, seed, hand_scales, tempi, max_minutes, solver)
    partial = _partial_folder(root)
    finished = _finished_corpus(root, partial, jobs, resume)
    if finished is not None:
        (note or (lambda line: None))(f"{root}: finished already, {len(jobs)} pieces")
        reports, resumed = finished, len(finished)
    else:
        reports, resumed = _perform_into(
            partial, root, jobs, record, resume, workers, solver, device, progress, note
        )
    warnings += [
        f"piece {r.piece_id} ({r.name}): key-press F1 {r.f1:.3f} is below {MIN_F1}"
        for r in reports
        if r.f1 is not None and r.f1 < MIN_F1
    ]
    progress(1.0, "done")
    return CorpusReport(
        root=root,
        pieces=tuple(reports),
        motion_s=sum(r.seconds for r in reports),
        wall_s=time.perf_counter() - started,
        workers=workers,
        warnings=tuple(warnings),
        resumed=resumed,
    )


def _perform_into(
    partial: Path, root: Path, jobs, record, resume, workers, solver, device, progress, note
) -> tuple[list[PieceReport], int]:
    """Write the pieces not yet in ``partial``, then the metadata; move ``partial`` to ``root``.

    Returns every piece's report and how many of them an earlier run had written.
    """
    done = _open_partial(partial, root, record, resume)
    if done and note is not None:
        note(f"resuming {root}: {len(done)} of {len(jobs)} pieces written before")
    try:
        with one_torch_thread():
            performer = _Performer(partial, jobs, workers, solver, str(device), progress)
            reports = performer.run(done, lambda written: record.save(partial, written))
        progress(1.0 - _WRITE_FRACTION, "writing metadata")
        infos = [_piece_info(job, report) for job, report in zip(jobs, reports, strict=True)]
        write_metadata(partial, infos)
        (partial / _RECORD_FILE).unlink()
        replace_folder(partial, root)
    except BaseException:
        # What was finished stays for a resumed run; a run that finished nothing leaves nothing.
        if not _written_pieces(partial):
            shutil.rmtree(partial, ignore_errors=True)
        else:
            record.save(partial, _saved_pieces(partial), pid=None)
        raise
    return reports, len(done)


# ----------------------------------------------------------------------------------------------
# Resuming


_RECORD_FILE = ".corpus_progress.json"
"""In the unfinished corpus: the settings, the pieces written and the process writing them."""


def _partial_folder(root: Path) -> Path:
    """Where the corpus for ``root`` is written until it is finished."""
    return root.with_name(f".{root.name}.partial")


@dataclass(frozen=True)
class _Record:
    """What an unfinished corpus was started with: its settings and the pieces they make."""

    settings: dict[str, Any]
    fingerprint: str

    @classmethod
    def of(cls, jobs, seed, hand_scales, tempi, max_minutes, solver) -> _Record:
        settings = {
            "seed": int(seed),
            "hand scales": [float(s) for s in hand_scales],
            "tempi": [float(t) for t in tempi],
            "max minutes": None if max_minutes is None else float(max_minutes),
            "pieces": len(jobs),
            "solver": repr(solver),
        }
        return cls(settings, _fingerprint(jobs))

    def save(self, partial: Path, pieces: dict[str, PieceReport], pid: int | None = -1) -> None:
        """Write the record with ``pieces`` written (``pid`` -1: this process writes on)."""
        data = {
            "settings": self.settings,
            "fingerprint": self.fingerprint,
            "pid": os.getpid() if pid == -1 else pid,
            "pieces": [asdict(pieces[k]) for k in sorted(pieces)],
        }
        with atomic_path(partial / _RECORD_FILE) as tmp:
            tmp.write_text(json.dumps(data, indent=1), encoding="utf-8")

    def difference(self, saved: dict[str, Any]) -> str:
        """What differs from a saved record, in words; empty when nothing does."""
        theirs = saved.get("settings", {})
        for key, mine in self.settings.items():
            if theirs.get(key) != mine:
                return f"{key} {_shown(theirs.get(key))}, not {_shown(mine)}"
        if saved.get("fingerprint") != self.fingerprint:
            return "the same settings, other notes: the sources or the code that reads them changed"
        return ""


def _shown(value: Any) -> str:
    if isinstance(value, list):
        return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    return str(value)


def _fingerprint(jobs: Sequence[_Job]) -> str:
    """A digest of every piece to make: names, variants, notes, hands, pedal, shapes, length."""
    digest = hashlib.sha256()
    for job in jobs:
        head = (job.piece_id, job.score.name, job.score.source, job.tempo_factor, job.hand_scale)
        digest.update(repr((head, job.subject_id, job.frames, job.sustain)).encode())
        notes = job.notes
        for array in (notes.onset_s, notes.offset_s, notes.pitch, notes.velocity, job.betas):
            digest.update(np.ascontiguousarray(array).tobytes())
        if job.hands is not None:
            digest.update(np.ascontiguousarray(job.hands).tobytes())
    return digest.hexdigest()


def _read_record(partial: Path) -> dict[str, Any]:
    try:
        data = json.loads((partial / _RECORD_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _open_partial(partial: Path, root: Path, record: _Record, resume: bool):
    """Make or reopen the unfinished corpus; the pieces it holds, by piece id.

    Raises
    ------
    InputError
        Another process writes it, it is there without ``resume``, or of other settings.
    """
    if not partial.exists():
        partial.mkdir()
        record.save(partial, {})
        return {}
    saved = _read_record(partial)
    pid = saved.get("pid")
    if isinstance(pid, int) and pid != os.getpid() and process_alive(pid):
        raise InputError(partial, f"process {pid} is writing this corpus now")
    count = len(_written_pieces(partial))
    if count == 0:
        # A run killed before its first piece: nothing to keep.
        shutil.rmtree(partial)
        return _open_partial(partial, root, record, resume)
    if not resume:
        raise InputError(
            root,
            f"an unfinished corpus of {count} pieces is in {partial}: resume it (--resume) "
            "or remove that folder to start again",
        )
    problem = record.difference(saved)
    if problem:
        raise InputError(
            partial,
            f"cannot resume: this unfinished corpus has other settings ({problem}); "
            "give its settings, or remove the folder to start again",
        )
    _remove_leftovers(partial)
    done = _saved_pieces(partial)
    record.save(partial, done)
    return done


def _written_pieces(partial: Path) -> list[str]:
    """Piece folders holding both files (a piece is moved in whole, so it is complete)."""
    if not partial.is_dir():
        return []
    return sorted(
        p.name
        for p in partial.iterdir()
        if p.is_dir()
        and p.name.isdigit()
        and (p / MOTION_FILE).is_file()
        and (p / MIDI_FILE).is_file()
    )


def _saved_pieces(partial: Path) -> dict[str, PieceReport]:
    """The recorded reports of the pieces whose folders are there (others are made again)."""
    written = set(_written_pieces(partial))
    pieces = {}
    for entry in _read_record(partial).get("pieces", []):
        try:
            report = PieceReport(**entry)
        except TypeError:
            continue
        if report.piece_id in written:
            pieces[report.piece_id] = report
    return pieces


def _remove_leftovers(partial: Path) -> None:
    """Remove what a killed run left half made: pieces being built, unrecorded piece folders."""
    recorded = {e.get("piece_id") for e in _read_record(partial).get("pieces", [])}
    for path in partial.iterdir():
        leftover = path.name.startswith(".") and path.name != _RECORD_FILE
        unrecorded = path.is_dir() and path.name.isdigit() and path.name not in recorded
        if path.is_dir() and (leftover or unrecorded):
            shutil.rmtree(path, ignore_errors=True)


def _finished_corpus(root: Path, partial: Path, jobs, resume: bool) -> list[PieceReport] | None:
    """With ``resume``, the reports of a finished corpus at ``root`` that holds ``jobs``' pieces.

    ``None`` when there is none to keep (no ``resume``, an unfinished corpus beside it, or no
    corpus at ``root``).

    Raises
    ------
    InputError
        The finished corpus holds other pieces.
    """
    if not resume or partial.exists() or not _is_corpus(root):
        return None
    entries = read_metadata(root)
    if len(entries) != len(jobs):
        entries = []
    reports = [_report_of(entry, job) for entry, job in zip(entries, jobs, strict=False)]
    made = [(r.piece_id, r.name, r.source, r.tempo_factor, r.hand_scale) for r in reports]
    wanted = [
        (j.piece_id, _variant_name(j), j.score.source, j.tempo_factor, j.hand_scale) for j in jobs
    ]
    if made != wanted:
        raise InputError(
            root,
            "cannot resume: it is a finished corpus of other pieces "
            "(leave out --resume to replace it)",
        )
    return reports


def _report_of(entry: PieceInfo, job: _Job) -> PieceReport:
    """The report of a written piece, from its metadata (its length, unrounded, from ``job``)."""
    studio = entry.extra[STUDIO_KEY]
    return PieceReport(
        piece_id=entry.piece_id,
        name=entry.name,
        source=studio["source"],
        seconds=job.frames / FPS,
        notes=studio["notes"],
        f1=studio["f1_ground_truth"],
        tempo_factor=studio["tempo_factor"],
        hand_scale=studio["hand_scale"],
        subject_id=entry.subject_id,
        windows=studio["windows"],
        windows_retried=studio["windows_retried"],
    )


def _check_arguments(root: Path, sources, hand_scales, tempi, workers) -> None:
    low, high = HAND_SCALE_RANGE
    problems = [
        (len(sources) > 0, "nothing to play: give MIDI files, exercises or chorales"),
        (
            len(hand_scales) > 0 and all(low <= s <= high for s in hand_scales),
            f"hand scales must lie in [{low}, {high}] (got {list(hand_scales)})",
        ),
        (
            len(tempi) > 0 and all(0.25 <= t <= 4.0 for t in tempi),
            f"tempo factors must lie in [0.25, 4] (got {list(tempi)})",
        ),
        (workers >= 1, f"workers must be at least 1 (got {workers})"),
    ]
    for ok, problem in problems:
        if not ok:
            raise InputError(None, problem)
    if not root.parent.is_dir():
        raise InputError(root, f"cannot write the corpus: folder {root.parent} does not exist")
    if root.exists() and not root.is_dir():
        raise InputError(root, "exists and is not a folder")
    if root.is_dir() and any(root.iterdir()) and not _is_corpus(root):
        raise InputError(root, "exists and is not empty (and is not a corpus to replace)")


def _is_corpus(root: Path) -> bool:
    """Whether ``root`` holds a corpus this module wrote (its metadata says so)."""
    try:
        entries = json.loads((root / METADATA_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(entries, list) and all(
        isinstance(e, dict) and STUDIO_KEY in e for e in entries
    )


def _piece_info(job: _Job, report: PieceReport) -> PieceInfo:
    return PieceInfo(
        name=report.name,
        composer=job.score.composer,
        piece_id=job.piece_id,
        subject_id=job.subject_id,
        extra={
            STUDIO_KEY: {
                "source": job.score.source,
                "seconds": round(report.seconds, 3),
                "notes": report.notes,
                "f1_ground_truth": report.f1,
                "tempo_factor": job.tempo_factor,
                "hand_scale": job.hand_scale,
                "windows": report.windows,
                "windows_retried": report.windows_retried,
            }
        },
    )


class _Performer:
    """Plans the pieces, solves their windows (in a pool), blends, measures and writes them."""

    def __init__(self, folder: Path, jobs: list[_Job], workers: int, solver, device, progress):
        self.folder = folder
        self.device = device
        self.jobs = jobs
        self.workers = workers
        self.solver = solver
        self.window = round(solver.window_s * FPS)
        self.overlap = round(solver.overlap_s * FPS)
        self.progress = progress
        self.total_frames = sum(job.frames for job in jobs)
        self.done_frames = 0
        self.plans: dict[int, tuple[Plan, list[tuple[int, int]]]] = {}
        self.solved: dict[int, dict[int, _Solved]] = {}
        self.reports: dict[int, PieceReport] = {}

    def run(self, done: dict[str, PieceReport], written) -> list[PieceReport]:
        """Perform the pieces not in ``done`` (by piece id); ``written(reports)`` after each.

        Returns every piece's report, ``done``'s included, in piece order.
        """
        self.reports = {job.index: done[job.piece_id] for job in self.jobs if job.piece_id in done}
        self.todo = [job for job in self.jobs if job.index not in self.reports]
        self.written = written
        self.total_frames = sum(job.frames for job in self.todo)
        self.progress(0.0, f"performing {len(self.todo)} pieces")
        if self.workers == 1:
            for index, w, window in self._tasks():
                self._finished(index, w, _solve_window(window, self.solver, self.device))
        else:
            self._run_pool()
        return [self.reports[job.index] for job in self.jobs]

    def _tasks(self) -> Iterator[tuple[int, int, _Window]]:
        """Each piece's windows, planning the piece when its first window is due."""
        for job in self.todo:
            plan = _plan(job.notes, job.hands, job.frames, job.hand_scale)
            windows = _windows(job.frames, self.window, self.overlap)
            held = piano_roll(plan.notes, FPS, job.frames)
            self.plans[job.index] = (plan, windows)
            self.solved[job.index] = {}
            for w, (start, end) in enumerate(windows):
                part = slice(start, end)
                window = _window(plan, part, job.betas, held)
                yield job.index, w, window

    def _run_pool(self) -> None:
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(self.workers, mp_context=context, initializer=_init_worker)
        try:
            pending: dict[Future, tuple[int, int]] = {}
            tasks = self._tasks()
            exhausted = False
            while True:
                # Keep every worker busy and one window queued for each.
                while not exhausted and len(pending) < 2 * self.workers:
                    task = next(tasks, None)
                    if task is None:
                        exhausted = True
                        break
                    index, w, window = task
                    pending[pool.submit(_solve_window, window, self.solver)] = (index, w)
                if not pending:
                    break
                done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                self._report()
                for future in done:
                    index, w = pending.pop(future)
                    self._finished(index, w, future.result())
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def _report(self) -> None:
        fraction = (1.0 - _WRITE_FRACTION) * self.done_frames / max(self.total_frames, 1)
        self.progress(fraction, f"{len(self.reports)}/{len(self.jobs)} pieces written")

    def _finished(self, index: int, w: int, solved: _Solved) -> None:
        plan, windows = self.plans[index]
        self.solved[index][w] = solved
        start, end = windows[w]
        self.done_frames += end - start - (self.overlap if w > 0 else 0)
        self._report()
        if len(self.solved[index]) == len(windows):
            job = self.jobs[index]
            parts = [self.solved[index][k] for k in range(len(windows))]
            dofs = _blend([p.dofs for p in parts], windows, job.frames)
            retried = sum(p.retried for p in parts)
            self.reports[index] = self._write(job, plan, dofs, len(windows), retried)
            del self.plans[index], self.solved[index]
            self.written({r.piece_id: r for r in self.reports.values()})
            self._report()

    def _write(self, job: _Job, plan: Plan, dofs, windows: int, retried: int) -> PieceReport:
        joints, params = _joints_and_params(dofs, job.betas)
        # The notes as performed (rolled chords, early releases) are the piece's MIDI.
        notes = plan.notes
        f1 = _f1(joints, notes)
        # Per-note labels in the order a reader gets midi.mid's notes back.
        order = _read_back_order(notes, self.folder)
        extra = {
            STUDIO_KEY: {
                "world_frame": "piano",
                "fps": FPS,
                "hand_model": "built-in template (rest wrist at the model origin)",
                "dofs": dofs.astype(np.float32),
                "betas": job.betas.astype(np.float32),
                "hands": np.asarray(plan.hands)[order],
                "fingers": np.asarray(plan.fingers)[order],
                "f1_ground_truth": f1,
                "source": job.score.source,
            }
        }
        write_piece(
            self.folder, job.piece_id, joints, params, notes, sustain=job.sustain, extra=extra
        )
        return PieceReport(
            piece_id=job.piece_id,
            name=_variant_name(job),
            source=job.score.source,
            seconds=job.frames / FPS,
            notes=len(notes),
            f1=f1,
            tempo_factor=job.tempo_factor,
            hand_scale=job.hand_scale,
            subject_id=job.subject_id,
            windows=windows,
            windows_retried=retried,
        )


def _variant_name(job: _Job) -> str:
    parts = [job.score.name]
    if job.tempo_factor != 1.0:
        parts.append(f"tempo x{job.tempo_factor:g}")
    if job.hand_scale != 1.0:
        parts.append(f"hand {job.hand_scale:g}")
    return parts[0] if len(parts) == 1 else f"{parts[0]} ({', '.join(parts[1:])})"
