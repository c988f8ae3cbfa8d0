"""MIDI performances: reading and writing Standard MIDI Files, and the 88-key piano roll.

Times are seconds from the start of the file (MIDI time ``tau``), computed through the file's whole
tempo map. The session contract puts a MIDI event at common time ``t = tau + midi_offset_s``: use
:meth:`Notes.shifted` to move notes onto the common timeline before taking their roll. Keys are
numbered by key index = pitch - 21 (A0 = 0 .. C8 = 87).

Reading (:func:`read_midi`) is built on mido's parser, with the file's chunk structure checked
first so that a truncated or corrupt file is refused with one line (:class:`InputError`). Odd but
readable content is kept and reported in :attr:`Performance.warnings`:

- A note-on with velocity 0 is a note-off.
- Notes pair within one track, per channel and pitch. A note-on for a key that is still sounding
  (a re-strike) ends the sounding note at the new onset: a piano key cannot sound twice, and a
  Disklavier records a repeated key that way. A note-off at the very tick of a re-strike belongs to
  the note it cut (files write a repeated note as note-on/note-off at one tick in either order).
- A note-on and note-off at one tick make a zero-length note (offset == onset): kept, reported.
- A note still sounding at the end of its track is closed there, reported; a note-off with no
  sounding note is ignored, reported.
- Pitches outside 21..108 stay in the notes, are reported, and are left out of the 88-key roll.

The rolls sample frame ``i`` at ``t_i = start_s + i / fps``: a key is down at frame ``i`` iff
``onset <= t_i < offset``. A note that holds no frame timestamp (shorter than a frame, or
zero-length) takes the one frame nearest its onset, so no note vanishes. See ``docs/midi.md``.

``python -m pipeline.core.midi FILE...`` prints a summary of each file and exits 2, with one line on
stderr, at the first file that cannot be read.
"""

from __future__ import annotations

import io
import math
import os
import struct
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import mido
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError

__all__ = [
    "HIGHEST_PITCH",
    "LOWEST_PITCH",
    "N_KEYS",
    "SOFT",
    "SOSTENUTO",
    "SUSTAIN",
    "ControlEvents",
    "Note",
    "Notes",
    "Pedal",
    "Performance",
    "TempoMap",
    "TimeSignature",
    "clip_pedals",
    "cut_window",
    "duration_weighted_roll",
    "note_frames",
    "pedal_intervals",
    "piano_roll",
    "read_midi",
    "resolve_overlaps",
    "roll_to_notes",
    "write_midi",
]

LOWEST_PITCH = 21
"""MIDI pitch of A0, key index 0."""
HIGHEST_PITCH = 108
"""MIDI pitch of C8, key index 87."""
N_KEYS = 88

SUSTAIN = 64
"""Control number of the sustain (damper) pedal."""
SOSTENUTO = 66
SOFT = 67

DEFAULT_TEMPO_US = 500_000
"""The tempo of a file before its first tempo event: 120 quarter notes per minute."""

_FRAME_EPS = 1e-6
"""Times within this many frames of a frame timestamp count as on it.

Floating point makes ``(k / fps) * fps`` land a hair either side of ``k``; MIDI ticks are far
coarser than this (about 1e-3 frame at 960 ticks per beat and 120 bpm), so it only absorbs rounding.
"""

_SMPTE_FPS = {24: 24.0, 25: 25.0, 29: 30000.0 / 1001.0, 30: 30.0}
"""SMPTE frame rates by their header code; 29 stands for 29.97 drop-frame."""

_MAX_EXAMPLES = 5
_MAX_TRACKS = 65535


# ----------------------------------------------------------------------------------------------
# Records


class Note(NamedTuple):
    """One note.

    Attributes
    ----------
    onset_s, offset_s
        Seconds from the start of the file (or of whatever timeline the notes were moved to);
        ``offset_s >= onset_s``, equal for a zero-length note.
    pitch
        MIDI pitch 0..127; the piano's keys are 21..108.
    velocity
        Note-on velocity 0..127.
    channel
        MIDI channel 0..15.
    track
        Index of the file's track that held the note.
    """

    onset_s: float
    offset_s: float
    pitch: int
    velocity: int = 64
    channel: int = 0
    track: int = 0


class Notes:
    """Many notes as parallel numpy arrays, for pieces of tens of thousands of notes.

    Immutable: the arrays are read-only, and every method returns a new :class:`Notes`.

    Parameters
    ----------
    onset_s, offset_s
        (n,) seconds; ``offset_s >= onset_s``, both finite.
    pitch
        (n,) MIDI pitches 0..127, stored as int16 (so that ``pitch - 21`` cannot wrap).
    velocity, channel, track
        (n,) or scalars broadcast to (n,): velocity 0..127 (uint8), channel 0..15 (uint8),
        track >= 0 (int32).

    Attributes
    ----------
    onset_s, offset_s : (n,) float64
    pitch : (n,) int16
    velocity : (n,) uint8
    channel : (n,) uint8
    track : (n,) int32
    """

    __slots__ = ("channel", "offset_s", "onset_s", "pitch", "track", "velocity")

    onset_s: NDArray[np.float64]
    offset_s: NDArray[np.float64]
    pitch: NDArray[np.int16]
    velocity: NDArray[np.uint8]
    channel: NDArray[np.uint8]
    track: NDArray[np.int32]

    def __init__(
        self,
        onset_s: ArrayLike,
        offset_s: ArrayLike,
        pitch: ArrayLike,
        velocity: ArrayLike = 64,
        channel: ArrayLike = 0,
        track: ArrayLike = 0,
    ) -> None:
        onset = np.array(onset_s, dtype=np.float64, ndmin=1)
        if onset.ndim != 1:
            raise ValueError(f"onset_s must be 1-D, got shape {onset.shape}")
        n = onset.shape[0]
        offset = _column("offset_s", offset_s, np.float64, n)
        pitch_a = _column("pitch", pitch, np.int64, n)
        velocity_a = _column("velocity", velocity, np.int64, n)
        channel_a = _column("channel", channel, np.int64, n)
        track_a = _column("track", track, np.int64, n)
        if not (np.all(np.isfinite(onset)) and np.all(np.isfinite(offset))):
            raise ValueError("note times must be finite")
        if np.any(offset < onset):
            raise ValueError("every note needs offset_s >= onset_s")
        _check_range("pitch", pitch_a, 0, 127)
        _check_range("velocity", velocity_a, 0, 127)
        _check_range("channel", channel_a, 0, 15)
        _check_range("track", track_a, 0, np.iinfo(np.int32).max)
        self._set(
            onset,
            offset,
            pitch_a.astype(np.int16),
            velocity_a.astype(np.uint8),
            channel_a.astype(np.uint8),
            track_a.astype(np.int32),
        )

    def _set(self, *arrays: np.ndarray) -> None:
        for name, array in zip(
            ("onset_s", "offset_s", "pitch", "velocity", "channel", "track"), arrays, strict=True
        ):
            array = np.ascontiguousarray(array)
            array.flags.writeable = False
            object.__setattr__(self, name, array)

    @classmethod
    def _trusted(cls, *arrays: np.ndarray) -> Notes:
        # For arrays that are already checked and typed (slices, shifts): skips validation.
        notes = object.__new__(cls)
        notes._set(*arrays)
        return notes

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return (self.onset_s, self.offset_s, self.pitch, self.velocity, self.channel, self.track)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("Notes is immutable; its methods return new Notes")

    def __reduce__(self):
        # Pickled as its arrays (jobs send notes to a worker process); rebuilt unchecked.
        return (_notes_from_arrays, self._arrays())

    @classmethod
    def empty(cls) -> Notes:
        """No notes."""
        return cls(np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int16))

    @classmethod
    def from_records(cls, records: Iterable[Note | Sequence[float]]) -> Notes:
        """Build from :class:`Note` records or tuples ``(onset_s, offset_s, pitch[, velocity,
        channel, track])``."""
        rows = [Note(*record) for record in records]
        if not rows:
            return cls.empty()
        columns = list(zip(*rows, strict=True))
        return cls(*columns)

    @classmethod
    def concatenate(cls, parts: Iterable[Notes]) -> Notes:
        """All notes of ``parts``, in order."""
        parts = list(parts)
        if not parts:
            return cls.empty()
        return cls._trusted(
            *(np.concatenate(column) for column in zip(*(p._arrays() for p in parts), strict=True))
        )

    def __len__(self) -> int:
        return int(self.onset_s.shape[0])

    def __iter__(self) -> Iterator[Note]:
        columns = (array.tolist() for array in self._arrays())
        for row in zip(*columns, strict=True):
            yield Note(*row)

    def __getitem__(self, index: int | slice | ArrayLike) -> Note | Notes:
        """``notes[i]`` is a :class:`Note`; a slice, boolean mask or index array gives Notes."""
        if isinstance(index, int | np.integer):
            return Note(*(array[index].item() for array in self._arrays()))
        if not isinstance(index, slice):
            index = np.asarray(index)
            if index.dtype != bool and not np.issubdtype(index.dtype, np.integer):
                raise TypeError(
                    f"Notes indices must be int, slice, mask or int array, not {index.dtype}"
                )
        return Notes._trusted(*(array[index] for array in self._arrays()))

    def __repr__(self) -> str:
        if not len(self):
            return "Notes(0 notes)"
        return (
            f"Notes({len(self)} notes, {self.onset_s.min():.3f} s .. {self.offset_s.max():.3f} s, "
            f"pitch {self.pitch.min()}..{self.pitch.max()})"
        )

    @property
    def duration_s(self) -> NDArray[np.float64]:
        """(n,) seconds each note sounds."""
        return self.offset_s - self.onset_s

    @property
    def key(self) -> NDArray[np.int16]:
        """(n,) key index ``pitch - 21``; outside 0..87 for notes off the keyboard."""
        return self.pitch - np.int16(LOWEST_PITCH)

    @property
    def on_keyboard(self) -> NDArray[np.bool_]:
        """(n,) bool: the pitch is one of the piano's 88 keys (21..108)."""
        return (self.pitch >= LOWEST_PITCH) & (self.pitch <= HIGHEST_PITCH)

    @property
    def end_s(self) -> float:
        """Latest offset in seconds (0 when there are no notes)."""
        return float(self.offset_s.max()) if len(self) else 0.0

    def shifted(self, dt_s: float) -> Notes:
        """The notes moved by ``dt_s`` seconds.

        ``notes.shifted(session.sync.midi_offset_s)`` puts MIDI time on the common timeline
        (contract: ``t = tau + midi_offset_s``).
        """
        dt = float(dt_s)
        if not math.isfinite(dt):
            raise ValueError(f"shift must be finite, got {dt_s}")
        return Notes._trusted(self.onset_s + dt, self.offset_s + dt, *self._arrays()[2:])

    def between(self, start_s: float, end_s: float, *, clip: bool = False) -> Notes:
        """The notes that sound during ``[start_s, end_s)``.

        A note sounds there if ``onset < end_s`` and ``offset > start_s``; a zero-length note if
        its onset lies in ``[start_s, end_s)``. With ``clip``, onsets and offsets are trimmed to
        the window (for cutting a piece to its first seconds).
        """
        onset, offset = self.onset_s, self.offset_s
        zero = offset == onset
        inside = (onset < end_s) & np.where(zero, onset >= start_s, offset > start_s)
        part = self[inside]
        assert isinstance(part, Notes)
        if not clip:
            return part
        new_onset = np.clip(part.onset_s, start_s, end_s)
        new_offset = np.clip(part.offset_s, start_s, end_s)
        return Notes._trusted(new_onset, new_offset, *part._arrays()[2:])

    def sorted(self) -> Notes:
        """The notes ordered by onset, then pitch, track, channel and offset."""
        order = np.lexsort((self.offset_s, self.channel, self.track, self.pitch, self.onset_s))
        return Notes._trusted(*(array[order] for array in self._arrays()))


def _column(name: str, values: ArrayLike, dtype: type, n: int) -> np.ndarray:
    array = np.asarray(values)
    is_float = array.dtype.kind == "f" and dtype is np.int64
    if is_float and not (np.all(np.isfinite(array)) and np.all(array == np.round(array))):
        raise ValueError(f"{name} must hold integers")
    # Scalars broadcast; arrays must match exactly (a stray length-1 list is a mistake, not a fill).
    if array.ndim != 0 and array.shape != (n,):
        raise ValueError(
            f"{name} must be a scalar or have onset_s's length {n}, got shape {array.shape}"
        )
    return np.array(np.broadcast_to(array.astype(dtype), (n,)))


def _check_range(name: str, values: np.ndarray, low: int, high: int) -> None:
    if values.size and (values.min() < low or values.max() > high):
        raise ValueError(f"{name} must be in {low}..{high}")


class Pedal(NamedTuple):
    """One press of a pedal: down from ``onset_s`` to ``offset_s`` (seconds) on ``channel``."""

    onset_s: float
    offset_s: float
    channel: int = 0


def clip_pedals(
    presses: Iterable[Pedal], start_s: float, end_s: float, *, shift_s: float = 0.0
) -> tuple[Pedal, ...]:
    """The pedal presses of a piece cut to ``[start_s, end_s]``, then moved by ``shift_s``.

    A press that straddles a cut is kept down to the cut (a pedal pressed before the first note of
    a window is down at the window's start); presses wholly outside the window are left out.
    Cutting and shifting a piece with this keeps every press a MIDI file can hold once the notes
    can (``0 <= onset_s <= offset_s``).

    Parameters
    ----------
    presses
        Pedal presses, seconds.
    start_s, end_s
        The window kept, seconds on the presses' clock (``start_s <= end_s``).
    shift_s
        Added to the clipped times (``-start_s`` puts the window's start at 0).
    """
    if not (math.isfinite(start_s) and math.isfinite(end_s) and start_s <= end_s):
        raise ValueError(f"a pedal window needs finite start_s <= end_s, got {start_s}, {end_s}")
    kept = []
    for press in presses:
        if press.offset_s < start_s or press.onset_s > end_s or press.offset_s < press.onset_s:
            continue
        onset, offset = max(press.onset_s, start_s), min(press.offset_s, end_s)
        kept.append(Pedal(onset + shift_s, offset + shift_s, press.channel))
    return tuple(kept)


def cut_window(
    notes: Notes, sustain: Iterable[Pedal], start_s: float, end_s: float, *, shift_s: float = 0.0
) -> tuple[NDArray[np.bool_], Notes, tuple[Pedal, ...]]:
    """A window of a piece: the notes struck in ``[start_s, end_s)`` and the pedal, cut cleanly.

    Notes keep their onsets and end at ``end_s`` at the latest; a note struck before the window
    is not in it (its key went down before the window began). Pedal presses are clipped to the
    window (:func:`clip_pedals`). Everything is then moved by ``shift_s``.

    Returns
    -------
    keep
        (n,) bool: which of ``notes`` are in the window (to select per-note data such as hands).
    notes
        The window's notes, moved.
    sustain
        The window's pedal presses, moved.
    """
    if not (math.isfinite(start_s) and math.isfinite(end_s) and start_s <= end_s):
        raise ValueError(f"a window needs finite start_s <= end_s, got {start_s}, {end_s}")
    keep = (notes.onset_s >= start_s) & (notes.onset_s < end_s)
    part = notes[keep]
    assert isinstance(part, Notes)
    offset = np.clip(part.offset_s, part.onset_s, max(end_s, start_s))
    part = Notes._trusted(part.onset_s + shift_s, offset + shift_s, *part._arrays()[2:])
    return keep, part, clip_pedals(sustain, start_s, end_s, shift_s=shift_s)


class TimeSignature(NamedTuple):
    """A time-signature event: ``numerator / denominator`` from ``tick`` (``seconds``) on."""

    tick: int
    seconds: float
    numerator: int
    denominator: int


@dataclass(frozen=True, eq=False)
class ControlEvents:
    """Every control-change event of a file, in time order (all tracks merged).

    Attributes
    ----------
    time_s : (m,) float64
        Seconds from the start of the file.
    channel, number, value : (m,) uint8
        MIDI channel 0..15, controller number (64 sustain, 66 sostenuto, 67 soft) and value 0..127.
    track : (m,) int32
        The track that held the event.
    """

    time_s: NDArray[np.float64]
    channel: NDArray[np.uint8]
    number: NDArray[np.uint8]
    value: NDArray[np.uint8]
    track: NDArray[np.int32]

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def select(self, number: int) -> ControlEvents:
        """The events of one controller."""
        keep = self.number == number
        return ControlEvents(
            self.time_s[keep],
            self.channel[keep],
            self.number[keep],
            self.value[keep],
            self.track[keep],
        )


@dataclass(frozen=True, eq=False)
class TempoMap:
    """Piecewise-linear map between ticks and seconds.

    Segment ``k`` starts at ``tick[k]`` (``seconds[k]``) and runs at ``seconds_per_tick[k]`` until
    the next. ``tick[0] == 0`` always.

    Attributes
    ----------
    tick : (K,) int64
    seconds : (K,) float64
    tempo_us : (K,) int64
        Microseconds per quarter note of each segment; 0 for SMPTE time division (no beats).
    ticks_per_beat : int or None
        The file's division, or ``None`` for SMPTE time division.
    smpte : (float, int) or None
        Frames per second and ticks per frame of an SMPTE division.
    """

    tick: NDArray[np.int64]
    seconds: NDArray[np.float64]
    tempo_us: NDArray[np.int64]
    ticks_per_beat: int | None
    smpte: tuple[float, int] | None = None

    @classmethod
    def from_tempos(cls, ticks_per_beat: int, tempos: Sequence[tuple[int, int]]) -> TempoMap:
        """Build from ``(tick, microseconds per beat)`` events, in any order.

        Of several events at one tick, the last given wins; before the first, the tempo is
        120 bpm (500000 us per beat), as the MIDI standard says.
        """
        if ticks_per_beat < 1:
            raise ValueError(f"ticks_per_beat must be >= 1, got {ticks_per_beat}")
        changes: dict[int, int] = {0: DEFAULT_TEMPO_US}
        for tick, tempo in sorted(tempos, key=lambda event: event[0]):  # stable: last one wins
            if tempo < 1 or tick < 0:
                raise ValueError(f"tempo events need tick >= 0 and tempo >= 1, got {tick, tempo}")
            changes[int(tick)] = int(tempo)
        tick = np.array(sorted(changes), dtype=np.int64)
        tempo_us = np.array([changes[t] for t in tick.tolist()], dtype=np.int64)
        segment_s = np.diff(tick) * tempo_us[:-1] / (1e6 * ticks_per_beat)
        seconds = np.concatenate([[0.0], np.cumsum(segment_s)])
        return cls(tick, seconds, tempo_us, int(ticks_per_beat))

    @classmethod
    def from_smpte(cls, fps: float, ticks_per_frame: int) -> TempoMap:
        """Absolute time: ``1 / (fps * ticks_per_frame)`` seconds per tick, tempo events ignored."""
        zero = np.zeros(1, dtype=np.int64)
        return cls(zero, np.zeros(1), zero, None, (float(fps), int(ticks_per_frame)))

    def _rate(self) -> tuple[NDArray[np.float64], float]:
        # Seconds per tick as numerator / denominator: multiplying ticks by the integer tempo
        # before the one division keeps whole beats exact (480 ticks at 120 bpm is 0.5 s, not
        # 0.49999999999999994).
        if self.smpte is None:
            assert self.ticks_per_beat is not None
            return self.tempo_us.astype(np.float64), 1e6 * self.ticks_per_beat
        return np.ones(1), self.smpte[0] * self.smpte[1]

    @property
    def seconds_per_tick(self) -> NDArray[np.float64]:
        """(K,) seconds per tick of each segment."""
        numerator, denominator = self._rate()
        return numerator / denominator

    def to_seconds(self, ticks: ArrayLike) -> NDArray[np.float64]:
        """Seconds of ticks ``>= 0``, any shape."""
        ticks = np.asarray(ticks)
        k = np.searchsorted(self.tick, ticks, side="right") - 1
        numerator, denominator = self._rate()
        return self.seconds[k] + (ticks - self.tick[k]) * numerator[k] / denominator

    def to_ticks(self, seconds: ArrayLike) -> NDArray[np.float64]:
        """Ticks (fractional) of times ``>= 0`` seconds, any shape."""
        seconds = np.asarray(seconds, dtype=np.float64)
        k = np.searchsorted(self.seconds, seconds, side="right") - 1
        numerator, denominator = self._rate()
        return self.tick[k] + (seconds - self.seconds[k]) * denominator / numerator[k]

    def as_list(self) -> list[tuple[int, float, int]]:
        """``(tick, seconds, tempo_us_per_beat)`` of each segment."""
        return list(
            zip(self.tick.tolist(), self.seconds.tolist(), self.tempo_us.tolist(), strict=True)
        )


@dataclass(frozen=True, eq=False)
class Performance:
    """What :func:`read_midi` found in a file.

    Attributes
    ----------
    notes
        Every note, pitches outside the keyboard included, sorted by onset then pitch.
    sustain
        Sustain pedal presses (CC64 >= 64 down, < 64 up), per channel, in time order.
    controls
        All control-change events, raw (half-pedalling values, soft and sostenuto pedals).
    tempo_map
        Ticks to seconds; tempo events of every track apply to all tracks.
    time_signatures
        In time order.
    duration_s
        Seconds to the end of the longest track.
    midi_type
        0 or 1.
    track_names
        One per track, ``""`` where a track has no name.
    warnings
        One line each about odd content (see the module's docstring).
    """

    notes: Notes
    sustain: tuple[Pedal, ...]
    controls: ControlEvents
    tempo_map: TempoMap
    time_signatures: tuple[TimeSignature, ...]
    duration_s: float
    midi_type: int
    track_names: tuple[str, ...]
    warnings: tuple[str, ...] = field(default=())

    @property
    def has_notes(self) -> bool:
        """Whether the file holds at least one note."""
        return len(self.notes) > 0

    def pedal_intervals(self, number: int = SUSTAIN, *, threshold: int = 64) -> tuple[Pedal, ...]:
        """Presses of any pedal controller, e.g. ``perf.pedal_intervals(SOFT)``."""
        return pedal_intervals(self.controls, self.duration_s, number=number, threshold=threshold)


# ----------------------------------------------------------------------------------------------
# Reading


def read_midi(path: str | os.PathLike[str], *, require_notes: bool = False) -> Performance:
    """Read a type 0 or type 1 Standard MIDI File.

    Parameters
    ----------
    path
        The file.
    require_notes
        Refuse a file without notes (otherwise such a file reads fine, with no notes).

    Returns
    -------
    Performance

    Raises
    ------
    InputError
        The file is missing, unreadable, empty, not a MIDI file, truncated, corrupt, of type 2
        (independent sequences, which have no single timeline) or, with ``require_notes``, has no
        notes. Its message is one line naming the file.
    """
    data = _read_bytes(path)
    header, chunks, skipped = _split_chunks(path, data)
    tracks = [_parse_track(path, chunk, index) for index, chunk in enumerate(chunks)]
    performance = _interpret(path, header, tracks, skipped)
    if require_notes and not performance.has_notes:
        raise InputError(path, "the MIDI file holds no notes")
    return performance


class _Header(NamedTuple):
    midi_type: int
    n_tracks: int
    division: int  # the raw 16-bit field
    trailing: int  # bytes after the last track


def _read_bytes(path: str | os.PathLike[str]) -> bytes:
    try:
        with open(path, "rb") as handle:
            return handle.read()
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, "is a folder, not a MIDI file") from None
    except OSError as error:
        raise InputError(path, f"cannot read: {error.strerror or error}") from None


def _split_chunks(path: str | os.PathLike[str], data: bytes) -> tuple[_Header, list[bytes], int]:
    """Check the chunk structure; return the header, each track chunk whole, and how many foreign
    chunks were skipped.

    Done before mido sees the data because mido reads past a chunk's end into the next one, so a
    cut file would otherwise fail with a message that names no track.
    """
    if not data:
        raise InputError(path, "not a MIDI file: the file is empty")
    if data[:4] != b"MThd":
        raise InputError(path, f"not a MIDI file: it starts with {data[:4]!r}, not b'MThd'")
    if len(data) < 14:
        raise InputError(path, f"truncated: the header ends after {len(data)} of 14 bytes")
    (header_size,) = struct.unpack(">L", data[4:8])
    if header_size < 6:
        raise InputError(path, f"not a MIDI file: header chunk of {header_size} bytes, needs 6")
    midi_type, n_tracks, division = struct.unpack(">HHH", data[8:14])
    if midi_type == 2:
        raise InputError(
            path, "MIDI type 2 (independent sequences) is not supported; use type 0 or 1"
        )
    if midi_type > 2:
        raise InputError(path, f"not a MIDI file: unknown format {midi_type}")
    _check_division(path, division)
    position = 8 + header_size
    chunks: list[bytes] = []
    skipped = 0
    while len(chunks) < n_tracks:
        if position + 8 > len(data):
            raise InputError(
                path,
                f"truncated: the header announces {n_tracks} tracks, "
                f"the file ends after {len(chunks)}",
            )
        name = data[position : position + 4]
        (size,) = struct.unpack(">L", data[position + 4 : position + 8])
        end = position + 8 + size
        if name != b"MTrk" and not (name.isascii() and name.isalpha()):
            raise InputError(
                path, f"corrupt: expected track {len(chunks)} at byte {position}, found {name!r}"
            )
        if end > len(data):
            raise InputError(
                path,
                f"truncated: track {len(chunks)} needs {size} bytes from byte {position + 8}, "
                f"the file has {len(data) - position - 8}",
            )
        if name == b"MTrk":
            chunks.append(data[position:end])
        else:
            skipped += 1  # the standard asks readers to skip chunk types they do not know
        position = end
    return _Header(midi_type, n_tracks, division, len(data) - position), chunks, skipped


def _check_division(path: str | os.PathLike[str], division: int) -> None:
    if division & 0x8000:
        code, ticks_per_frame = 256 - (division >> 8), division & 0xFF
        if code not in _SMPTE_FPS or ticks_per_frame == 0:
            raise InputError(
                path,
                f"corrupt: SMPTE time division of {code} fps and {ticks_per_frame} ticks per frame",
            )
    elif division == 0:
        raise InputError(path, "corrupt: the header gives 0 ticks per beat")


# What mido raises on bad bytes: OSError for structure, EOFError for a message cut short,
# ValueError/TypeError/IndexError/KeyError from decoding a message's data, KeySignatureError.
_MIDO_ERRORS = (
    OSError,
    EOFError,
    ValueError,
    TypeError,
    IndexError,
    KeyError,
    mido.KeySignatureError,
)


def _parse_track(path: str | os.PathLike[str], chunk: bytes, index: int) -> mido.MidiTrack:
    # One track at a time, wrapped in a one-track file: mido has no public single-track reader,
    # and this way its errors can name the track. mido ignores the header's division.
    single = b"MThd" + struct.pack(">LHHH", 6, 0, 1, 480) + chunk
    try:
        return mido.MidiFile(file=io.BytesIO(single)).tracks[0]
    except EOFError:
        raise InputError(path, f"corrupt: track {index} ends in the middle of a message") from None
    except IndexError:
        # mido indexes a message's data without checking its length (a 1-byte tempo, say).
        raise InputError(
            path, f"corrupt: track {index} has a message too short for its type"
        ) from None
    except _MIDO_ERRORS as error:
        raise InputError(path, f"corrupt: track {index}: {error}") from None


@dataclass
class _Collected:
    """Everything gathered from the tracks, in ticks, before the tempo map is known."""

    on_tick: list[int] = field(default_factory=list)
    off_tick: list[int] = field(default_factory=list)
    pitch: list[int] = field(default_factory=list)
    velocity: list[int] = field(default_factory=list)
    channel: list[int] = field(default_factory=list)
    track: list[int] = field(default_factory=list)
    # (tick, channel, number, value, track), in track order; merged by a stable sort later.
    controls: list[tuple[int, int, int, int, int]] = field(default_factory=list)
    tempos: list[tuple[int, int]] = field(default_factory=list)
    time_signatures: list[tuple[int, int, int]] = field(default_factory=list)
    end_ticks: list[int] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    # (pitch, tick) examples of each odd case, for the warnings.
    restruck: list[tuple[int, int]] = field(default_factory=list)
    orphan_offs: list[tuple[int, int]] = field(default_factory=list)
    open_at_end: list[tuple[int, int]] = field(default_factory=list)


def _interpret(
    path: str | os.PathLike[str], header: _Header, tracks: list[mido.MidiTrack], skipped: int
) -> Performance:
    collected = _Collected()
    for index, track in enumerate(tracks):
        _collect_track(track, index, collected)
    stopped = [tick for tick, tempo in collected.tempos if tempo == 0]
    if stopped and not header.division & 0x8000:
        # A tempo of 0 us per beat would put everything after it at one instant.
        raise InputError(path, f"corrupt: tempo of 0 microseconds per beat at tick {stopped[0]}")
    tempo_map = _tempo_map(header.division, collected.tempos)
    notes = _notes(collected, tempo_map)
    duration_s = float(tempo_map.to_seconds(max(collected.end_ticks, default=0)))
    controls = _controls(collected, tempo_map)
    sustain, sustain_open = _pedal_intervals(controls, duration_s, SUSTAIN, 64)
    signatures = tuple(
        TimeSignature(tick, float(tempo_map.to_seconds(tick)), numerator, denominator)
        for tick, numerator, denominator in sorted(collected.time_signatures, key=lambda e: e[0])
    )
    warnings = _warnings(header, len(tracks), skipped, notes, collected, tempo_map, sustain_open)
    return Performance(
        notes=notes,
        sustain=sustain,
        controls=controls,
        tempo_map=tempo_map,
        time_signatures=signatures,
        duration_s=duration_s,
        midi_type=header.midi_type,
        track_names=tuple(collected.names),
        warnings=tuple(warnings),
    )


def _collect_track(track: mido.MidiTrack, index: int, out: _Collected) -> None:
    """Pair the track's notes (in ticks) and gather its controls, tempos and signatures."""
    # Per (channel, pitch): [onset tick or -1, velocity, tick of a re-strike cut or -1, note-offs
    # owed to notes cut at that tick]. A plain list: this loop runs once per message.
    keys: dict[int, list[int]] = {}
    tick = 0
    name = ""
    for message in track:
        tick += message.time
        kind = message.type
        if kind == "note_on" or kind == "note_off":
            velocity = message.velocity if kind == "note_on" else 0
            _note_event(keys, tick, message.channel, message.note, velocity, index, out)
        elif kind == "control_change":
            out.controls.append((tick, message.channel, message.control, message.value, index))
        elif kind == "set_tempo":
            out.tempos.append((tick, message.tempo))
        elif kind == "time_signature":
            out.time_signatures.append((tick, message.numerator, message.denominator))
        elif kind == "track_name" and not name:
            name = message.name
    for key, state in keys.items():
        pitch = key & 0x7F
        _settle_cut(state, pitch, -1, out)  # -1: no note-off can still come for a cut note
        if state[0] >= 0:
            out.open_at_end.append((pitch, state[0]))
            _close(state, tick, key >> 7, pitch, index, out)
    out.end_ticks.append(tick)
    out.names.append(name)


def _note_event(
    keys: dict[int, list[int]],
    tick: int,
    channel: int,
    pitch: int,
    velocity: int,
    track: int,
    out: _Collected,
) -> None:
    key = (channel << 7) | pitch
    state = keys.get(key)
    if state is None:
        state = keys[key] = [-1, 0, -1, 0]
    _settle_cut(state, pitch, tick, out)
    if velocity > 0:
        if state[0] >= 0:  # re-strike: the key cannot sound twice, so the sounding note ends here
            _close(state, tick, channel, pitch, track, out)
            if state[2] != tick:
                state[2], state[3] = tick, 0
            state[3] += 1
        state[0], state[1] = tick, velocity
    elif state[2] == tick and state[3] > 0:
        state[3] -= 1  # the cut note's own note-off, at the tick where it was cut
        if state[3] == 0:
            state[2] = -1
    elif state[0] >= 0:
        _close(state, tick, channel, pitch, track, out)
    else:
        out.orphan_offs.append((pitch, tick))


def _settle_cut(state: list[int], pitch: int, tick: int, out: _Collected) -> None:
    # Past the tick of a re-strike, cut notes whose note-off never came there were true overlaps.
    if state[2] >= 0 and state[2] != tick:
        out.restruck.extend([(pitch, state[2])] * state[3])
        state[2], state[3] = -1, 0


def _close(
    state: list[int], tick: int, channel: int, pitch: int, track: int, out: _Collected
) -> None:
    out.on_tick.append(state[0])
    out.off_tick.append(tick)
    out.pitch.append(pitch)
    out.velocity.append(state[1])
    out.channel.append(channel)
    out.track.append(track)
    state[0] = -1


def _tempo_map(division: int, tempos: list[tuple[int, int]]) -> TempoMap:
    if division & 0x8000:
        # SMPTE: the high byte is minus the frame rate, the low byte the ticks per frame. Time is
        # absolute, so tempo events do not change it.
        return TempoMap.from_smpte(_SMPTE_FPS[256 - (division >> 8)], division & 0xFF)
    return TempoMap.from_tempos(division, tempos)


def _notes(collected: _Collected, tempo_map: TempoMap) -> Notes:
    onset = tempo_map.to_seconds(np.array(collected.on_tick, dtype=np.int64))
    offset = tempo_map.to_seconds(np.array(collected.off_tick, dtype=np.int64))
    notes = Notes._trusted(
        onset.astype(np.float64),
        offset.astype(np.float64),
        np.array(collected.pitch, dtype=np.int16),
        np.array(collected.velocity, dtype=np.uint8),
        np.array(collected.channel, dtype=np.uint8),
        np.array(collected.track, dtype=np.int32),
    )
    return notes.sorted()


def _controls(collected: _Collected, tempo_map: TempoMap) -> ControlEvents:
    events = sorted(collected.controls, key=lambda event: event[0])  # stable: track order at a tick
    table = np.array(events, dtype=np.int64).reshape(-1, 5)
    return ControlEvents(
        tempo_map.to_seconds(table[:, 0]).astype(np.float64),
        table[:, 1].astype(np.uint8),
        table[:, 2].astype(np.uint8),
        table[:, 3].astype(np.uint8),
        table[:, 4].astype(np.int32),
    )


def pedal_intervals(
    controls: ControlEvents, end_s: float, *, number: int = SUSTAIN, threshold: int = 64
) -> tuple[Pedal, ...]:
    """Presses of a pedal from its control events.

    Parameters
    ----------
    controls
        Control events in time order (any controllers; only ``number`` is used).
    end_s
        Where a pedal still down at the last event is released (the piece's end).
    number
        Controller: :data:`SUSTAIN` (64), :data:`SOSTENUTO` (66) or :data:`SOFT` (67).
    threshold
        Values ``>= threshold`` are down (the MIDI standard's on/off switch point is 64).

    Returns
    -------
    tuple of Pedal
        Per channel, sorted by onset then channel.
    """
    return _pedal_intervals(controls, end_s, number, threshold)[0]


def _pedal_intervals(
    controls: ControlEvents, end_s: float, number: int, threshold: int
) -> tuple[tuple[Pedal, ...], int]:
    pedals: list[Pedal] = []
    left_down = 0
    events = controls.select(number)
    for channel in np.unique(events.channel).tolist():
        mine = events.channel == channel
        times = events.time_s[mine]
        down = events.value[mine] >= threshold
        before = np.concatenate([[False], down[:-1]])
        starts = times[down & ~before]
        ends = times[~down & before]
        if len(ends) < len(starts):
            ends = np.append(ends, max(end_s, float(starts[-1])))
            left_down += 1
        pedals.extend(Pedal(float(a), float(b), channel) for a, b in zip(starts, ends, strict=True))
    pedals.sort(key=lambda pedal: (pedal.onset_s, pedal.channel))
    return tuple(pedals), left_down


def _warnings(
    header: _Header,
    n_chunks: int,
    skipped: int,
    notes: Notes,
    collected: _Collected,
    tempo_map: TempoMap,
    sustain_open: int,
) -> list[str]:
    def counted(examples: list[tuple[int, int]], noun: str, what: str) -> str:
        # "3 notes ...: pitch 60 at 1.000 s, ..." with the earliest few as examples.
        shown = sorted(examples, key=lambda e: (e[1], e[0]))[:_MAX_EXAMPLES]
        text = ", ".join(f"pitch {p} at {float(tempo_map.to_seconds(t)):.3f} s" for p, t in shown)
        more = ", ..." if len(examples) > _MAX_EXAMPLES else ""
        return f"{len(examples)} {noun}{_s(examples)} {what}: {text}{more}"

    warnings: list[str] = []
    if header.midi_type == 0 and n_chunks > 1:
        warnings.append(f"type 0 file with {n_chunks} tracks, read as type 1")
    if header.trailing:
        warnings.append(f"{header.trailing} byte{_s(header.trailing)} after the last track ignored")
    if skipped:
        warnings.append(f"{skipped} chunk{_s(skipped)} of unknown type skipped")
    off = ~notes.on_keyboard
    if np.any(off):
        pitches = sorted(set(notes.pitch[off].tolist()))
        shown = ", ".join(map(str, pitches[:_MAX_EXAMPLES]))
        more = ", ..." if len(pitches) > _MAX_EXAMPLES else ""
        n = int(np.count_nonzero(off))
        warnings.append(
            f"{n} note{_s(n)} outside A0..C8 (pitch {shown}{more}): kept in the notes, "
            "left out of the 88-key roll"
        )
    ticks = zip(collected.pitch, collected.on_tick, collected.off_tick, strict=True)
    zero = [(pitch, on) for pitch, on, off_tick in ticks if on == off_tick]
    if zero:
        warnings.append(counted(zero, "zero-length note", "(note-off at the note-on's tick) kept"))
    if collected.restruck:
        what = "struck again while sounding, ended at the re-strike"
        warnings.append(counted(collected.restruck, "note", what))
    if collected.orphan_offs:
        warnings.append(counted(collected.orphan_offs, "note-off", "with no sounding note ignored"))
    if collected.open_at_end:
        what = "without a note-off, closed at the end of the track"
        warnings.append(counted(collected.open_at_end, "note", what))
    if sustain_open:
        warnings.append(
            f"sustain pedal still down at the end on {sustain_open} "
            f"channel{_s(sustain_open)}, released there"
        )
    return warnings


def _s(count: int | Sequence[object]) -> str:
    n = count if isinstance(count, int) else len(count)
    return "" if n == 1 else "s"


# ----------------------------------------------------------------------------------------------
# Writing


def resolve_overlaps(notes: Notes) -> Notes:
    """End each note no later than the next onset of the same key (track, channel and pitch).

    The reader's rule for a re-strike, applied to notes in memory: what :func:`write_midi` writes
    and :func:`read_midi` reads back. Of notes with the same onset, the earlier in ``notes`` becomes
    zero-length.

    Returns
    -------
    Notes
        In the order of ``notes``, with offsets clipped.
    """
    n = len(notes)
    if n < 2:
        return notes
    order = np.lexsort((np.arange(n), notes.onset_s, notes.pitch, notes.channel, notes.track))
    same_key = (
        (notes.track[order][1:] == notes.track[order][:-1])
        & (notes.channel[order][1:] == notes.channel[order][:-1])
        & (notes.pitch[order][1:] == notes.pitch[order][:-1])
    )
    offset = notes.offset_s.copy()
    current, following = order[:-1][same_key], order[1:][same_key]
    offset[current] = np.minimum(offset[current], notes.onset_s[following])
    return Notes._trusted(notes.onset_s, offset, *notes._arrays()[2:])


def write_midi(
    path: str | os.PathLike[str],
    notes: Notes,
    *,
    sustain: Iterable[Pedal | Sequence[float]] | None = None,
    ticks_per_beat: int = 960,
    tempo_us: int = DEFAULT_TEMPO_US,
) -> None:
    """Write notes (and sustain pedal presses) as a type 1 MIDI file, atomically.

    Track ``k`` of the file holds the notes whose ``track`` is ``k``; track 0 also holds the tempo
    and the pedal. Times are rounded to the nearest tick, so :func:`read_midi` gives them back
    within half a tick (``tempo_us / 1e6 / ticks_per_beat / 2`` seconds). Overlapping notes of one
    key are resolved first (:func:`resolve_overlaps`), so the file reads back as written.

    Parameters
    ----------
    path
        The file to create or replace; its folder must exist.
    notes
        Onsets ``>= 0`` seconds; velocities 1..127 (a velocity 0 note-on would be a note-off).
    sustain
        Pedal presses as :class:`Pedal` or ``(onset_s, offset_s[, channel])``; overlapping presses
        on one channel are merged.
    ticks_per_beat, tempo_us
        Time resolution and the one tempo (microseconds per quarter note) of the file.

    Raises
    ------
    ValueError
        Notes or pedals that a MIDI file cannot hold.
    InputError
        The file cannot be written.
    """
    if not 1 <= ticks_per_beat <= 0x7FFF:
        raise ValueError(f"ticks_per_beat must be in 1..32767, got {ticks_per_beat}")
    if not 1 <= tempo_us <= 0xFFFFFF:
        raise ValueError(f"tempo_us must be in 1..16777215, got {tempo_us}")
    if len(notes) and notes.onset_s.min() < 0:
        raise ValueError("MIDI time starts at 0: shift the notes so that no onset is negative")
    if len(notes) and notes.velocity.min() == 0:
        raise ValueError("note velocities must be 1..127 (a note-on with velocity 0 is a note-off)")
    if len(notes) and notes.track.max() >= _MAX_TRACKS:
        raise ValueError(f"a MIDI file holds at most {_MAX_TRACKS} tracks")
    pedals = _merge_pedals(sustain or ())
    ticks_per_second = 1e6 * ticks_per_beat / tempo_us
    table = _event_table(resolve_overlaps(notes), pedals, ticks_per_second)
    midi = _midi_file(
        table, int(notes.track.max()) + 1 if len(notes) else 1, ticks_per_beat, tempo_us
    )
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as handle:
            midi.save(file=handle)
    except OSError as error:
        raise InputError(path, f"cannot write: {error.strerror or error}") from None


def _merge_pedals(sustain: Iterable[Pedal | Sequence[float]]) -> list[Pedal]:
    pedals = sorted((Pedal(*press) for press in sustain), key=lambda p: (p.channel, p.onset_s))
    merged: list[Pedal] = []
    for pedal in pedals:
        if not (math.isfinite(pedal.onset_s) and math.isfinite(pedal.offset_s)):
            raise ValueError("pedal times must be finite")
        if pedal.onset_s < 0 or pedal.offset_s < pedal.onset_s:
            raise ValueError(f"pedal press needs 0 <= onset_s <= offset_s, got {pedal}")
        if not 0 <= pedal.channel <= 15:
            raise ValueError(f"pedal channel must be 0..15, got {pedal.channel}")
        last = merged[-1] if merged else None
        if last is not None and last.channel == pedal.channel and pedal.onset_s < last.offset_s:
            merged[-1] = last._replace(offset_s=max(last.offset_s, pedal.offset_s))
        else:
            merged.append(pedal)
    return merged


# Order of events at one tick: note-offs and pedal-ups of what began earlier, then note-ons and
# pedal-downs, then the ends of zero-length notes and presses. So a repeated key reads back as two
# notes, and a zero-length note as one.
_END, _START, _ZERO_END = 0, 1, 2


def _event_table(notes: Notes, pedals: list[Pedal], ticks_per_second: float) -> np.ndarray:
    """(E, 7) int64 rows ``(track, tick, order, status, channel, data1, data2)``, in file order."""

    def ticks(seconds: ArrayLike) -> NDArray[np.int64]:
        return np.rint(np.asarray(seconds, dtype=np.float64) * ticks_per_second).astype(np.int64)

    on, off = ticks(notes.onset_s), ticks(notes.offset_s)
    ped_on = ticks([p.onset_s for p in pedals])
    ped_off = ticks([p.offset_s for p in pedals])
    ped_channel = np.array([p.channel for p in pedals], dtype=np.int64)
    n, m = len(notes), len(pedals)
    track = np.concatenate([notes.track, notes.track, np.zeros(2 * m, dtype=np.int32)])
    tick = np.concatenate([on, off, ped_on, ped_off])
    order = np.concatenate(
        [
            np.full(n, _START),
            np.where(off == on, _ZERO_END, _END),
            np.full(m, _START),
            np.where(ped_off == ped_on, _ZERO_END, _END),
        ]
    )
    status = np.concatenate([np.full(n, 0x90), np.full(n, 0x80), np.full(2 * m, 0xB0)])
    channel = np.concatenate([notes.channel, notes.channel, ped_channel, ped_channel])
    data1 = np.concatenate([notes.pitch, notes.pitch, np.full(2 * m, SUSTAIN)])
    data2 = np.concatenate([notes.velocity, np.zeros(n), np.full(m, 127), np.zeros(m)])
    # Within one tick and order, note-ons follow their exact onsets (then their place in
    # ``notes``), matching resolve_overlaps, so same-tick re-strikes cut the note it cut.
    exact = np.concatenate([notes.onset_s, notes.offset_s, ped_on * 0.0, ped_off * 0.0])
    place = np.concatenate([np.arange(n), np.arange(n), np.arange(2 * m)])
    rows = np.lexsort((place, exact, order, tick, track))
    columns = (track, tick, order, status, channel, data1, data2)
    return np.stack([np.asarray(c, dtype=np.int64)[rows] for c in columns], axis=1)


def _midi_file(
    table: np.ndarray, n_tracks: int, ticks_per_beat: int, tempo_us: int
) -> mido.MidiFile:
    midi = mido.MidiFile(type=1, ticks_per_beat=ticks_per_beat)
    tracks = [mido.MidiTrack() for _ in range(n_tracks)]
    tracks[0].append(mido.MetaMessage("set_tempo", tempo=tempo_us, time=0))
    last_tick = [0] * n_tracks
    for track, tick, _, status, channel, data1, data2 in table.tolist():
        if status == 0x90:
            message = mido.Message("note_on", channel=channel, note=data1, velocity=data2)
        elif status == 0x80:
            message = mido.Message("note_off", channel=channel, note=data1, velocity=0)
        else:
            message = mido.Message("control_change", channel=channel, control=data1, value=data2)
        message.time = tick - last_tick[track]
        last_tick[track] = tick
        tracks[track].append(message)
    midi.tracks.extend(tracks)
    return midi


# ----------------------------------------------------------------------------------------------
# Piano rolls


def _check_fps(fps: float) -> float:
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps}")
    return fps


def _note_frames(
    notes: Notes, fps: float, start_s: float
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Frames ``[first, end)`` each on-keyboard note holds, unclipped, and its key index.

    Frame ``i`` is sampled at ``t_i = start_s + i / fps``; a note holds it iff
    ``onset <= t_i < offset``. A note that holds no timestamp gets the frame nearest its onset
    (ties to the later frame).
    """
    keep = notes.on_keyboard
    x_on = (notes.onset_s[keep] - start_s) * fps
    x_off = (notes.offset_s[keep] - start_s) * fps
    first = np.ceil(x_on - _FRAME_EPS).astype(np.int64)
    end = np.ceil(x_off - _FRAME_EPS).astype(np.int64)
    short = end <= first
    nearest = np.floor(x_on[short] + 0.5 + _FRAME_EPS).astype(np.int64)
    first[short] = nearest
    end[short] = nearest + 1
    return first, end, notes.key[keep].astype(np.int64)


def note_frames(notes: Notes, fps: float, start_s: float = 0.0) -> tuple[NDArray, NDArray]:
    """``(first, end)``, (n,) int64 each: the frames ``[first, end)`` each note holds in
    :func:`piano_roll` (frame ``i`` at ``start_s + i / fps``), for notes on the keyboard."""
    if not np.all(notes.on_keyboard):
        raise ValueError("note_frames needs notes on the 88 keys only")
    first, end, _ = _note_frames(notes, fps, start_s)
    return first, end


def _frame_count(n_frames: int | None, end: NDArray[np.int64]) -> int:
    if n_frames is None:
        return max(int(end.max()), 0) if end.size else 0
    if n_frames < 0:
        raise ValueError(f"n_frames must be >= 0, got {n_frames}")
    return int(n_frames)


def piano_roll(
    notes: Notes, fps: float, n_frames: int | None = None, *, start_s: float = 0.0
) -> NDArray[np.bool_]:
    """The binary 88-key roll: which keys are down at each frame.

    Parameters
    ----------
    notes
        Notes in seconds; pitches outside 21..108 are left out.
    fps
        Frames per second.
    n_frames
        Rows of the roll; by default up to the last frame any note holds.
    start_s
        Time of frame 0 (seconds, on the notes' timeline).

    Returns
    -------
    (n_frames, 88) bool
        ``roll[i, p]``: key index ``p`` is down at ``t_i = start_s + i / fps``, i.e. some note of
        pitch ``p + 21`` has ``onset <= t_i < offset``, or is a note holding no frame timestamp
        whose nearest frame to its onset is ``i``.
    """
    fps = _check_fps(fps)
    first, end, key = _note_frames(notes, fps, float(start_s))
    n = _frame_count(n_frames, end)
    # Count notes down per (frame, key) with +1 at each start and -1 at each end, then cumsum:
    # one pass over the notes and one over the roll, however long the notes are.
    lo = np.clip(first, 0, n)
    hi = np.clip(end, 0, n)
    size = (n + 1) * N_KEYS
    delta = np.bincount(lo * N_KEYS + key, minlength=size) - np.bincount(
        hi * N_KEYS + key, minlength=size
    )
    return np.cumsum(delta.reshape(n + 1, N_KEYS)[:n], axis=0) > 0


def duration_weighted_roll(
    notes: Notes, fps: float, n_frames: int | None = None, *, start_s: float = 0.0
) -> NDArray[np.float32]:
    """The paper's duration-weighted roll (section 4.1, eq. 3), the diffusion model's condition.

    Eq. 3 divides each non-zero entry of the binary roll by how long its key has been pressed:
    ``C[i, p] = 1 / (t_ip - t_ip_start + 1)`` with times in frames, ``t_ip = i`` the current frame
    and ``t_ip_start`` the frame where the note holding key ``p`` began. So an entry is 1 on a
    note's first frame, 1/2 on its second, 1/k on its k-th: the value varies along the note (the
    equation's ``t_ip`` carries the frame index), it is not one value per note. A re-strike starts
    again at 1, so the roll keeps repeated notes apart where the binary roll merges them.

    Parameters
    ----------
    notes, fps, n_frames, start_s
        As for :func:`piano_roll`.

    Returns
    -------
    (n_frames, 88) float32
        Zero where :func:`piano_roll` is False, else ``1 / (i - s + 1)`` with ``s`` the first frame
        of the latest note of that key begun at or before frame ``i`` (for notes begun before
        ``start_s``, ``s`` is negative: a window's roll is a slice of the whole piece's roll).
    """
    fps = _check_fps(fps)
    first, end, key = _note_frames(notes, fps, float(start_s))
    n = _frame_count(n_frames, end)
    held = piano_roll(notes, fps, n, start_s=start_s)
    # Latest onset frame at or before each frame, per key: scatter each note's first frame into
    # the row after it, then a running maximum down the frames. Row 0 carries notes begun earlier.
    floor = np.iinfo(np.int64).min // 2
    latest = np.full((n + 1, N_KEYS), floor, dtype=np.int64)
    early = first < 0
    np.maximum.at(latest[0], key[early], first[early])
    inside = (first >= 0) & (first < n)
    np.maximum.at(latest, (first[inside] + 1, key[inside]), first[inside])
    latest = np.maximum.accumulate(latest, axis=0)[1:]
    frame, held_key = np.nonzero(held)
    weights = np.zeros((n, N_KEYS), dtype=np.float32)
    weights[frame, held_key] = 1.0 / (frame - latest[frame, held_key] + 1)
    return weights


def roll_to_notes(
    roll: ArrayLike,
    fps: float,
    *,
    start_s: float = 0.0,
    weighted: bool = False,
    velocity: int = 64,
) -> Notes:
    """Notes from a roll: the inverse of :func:`piano_roll` at frame resolution.

    Parameters
    ----------
    roll
        (N, 88): from :func:`piano_roll` (any dtype; non-zero is held), where each run of held
        frames is one note; or, with ``weighted``, from :func:`duration_weighted_roll`.
    fps, start_s
        As for :func:`piano_roll`.
    weighted
        ``roll`` holds eq. 3 weights: within a note they fall (1, 1/2, 1/3, ...), so a held frame
        whose value is not below the previous frame's starts a new note (a re-strike).
    velocity
        Velocity given to every note.

    Returns
    -------
    Notes
        A run of frames ``[a, b)`` on key ``p`` gives onset ``start_s + a / fps``, offset
        ``start_s + b / fps``, pitch ``p + 21``; sorted by onset then pitch.
    """
    fps = _check_fps(fps)
    values = np.asarray(roll)
    if values.ndim != 2 or values.shape[1] != N_KEYS:
        raise ValueError(f"roll must be (N, 88), got shape {values.shape}")
    by_key = values.T.astype(np.float64)  # (88, N): nonzero() then lists runs key by key, in time
    pad = np.zeros((N_KEYS, 1))
    before = np.concatenate([pad, by_key[:, :-1]], axis=1)
    after = np.concatenate([by_key[:, 1:], pad], axis=1)
    held = by_key != 0
    if not weighted:
        starts = held & (before == 0)
        ends = held & (after == 0)
    else:
        starts = held & ((before == 0) | (by_key >= before))
        ends = held & ((after == 0) | (after >= by_key))
    key, a = np.nonzero(starts)
    _, b = np.nonzero(ends)
    notes = Notes(start_s + a / fps, start_s + (b + 1) / fps, key + LOWEST_PITCH, velocity)
    return notes.sorted()


def _notes_from_arrays(*arrays: np.ndarray) -> Notes:
    """Unpickle :class:`Notes` (see ``Notes.__reduce__``)."""
    return Notes._trusted(*arrays)


def _main(argv: Sequence[str] | None = None) -> int:
    """``python -m pipeline.core.midi FILE...``: a summary line per file, its warnings on stderr;
    exit 2 with one line at the first file that cannot be read."""
    import sys

    paths = list(sys.argv[1:] if argv is None else argv)
    if not paths:
        print("usage: python -m pipeline.core.midi FILE...", file=sys.stderr)
        return 2
    for path in paths:
        try:
            performance = read_midi(path)
        except InputError as error:
            print(f"pipeline.core.midi: {error}", file=sys.stderr)
            return 2
        notes = performance.notes
        keyboard = int(np.count_nonzero(notes.on_keyboard)) if len(notes) else 0
        span = f", pitches {int(notes.pitch.min())}-{int(notes.pitch.max())}" if len(notes) else ""
        print(
            f"{path}: type {performance.midi_type}, {len(performance.track_names)} tracks, "
            f"{performance.duration_s:.2f} s, {len(notes)} notes ({keyboard} on the keyboard)"
            f"{span}, {len(performance.sustain)} sustain presses"
        )
        for warning in performance.warnings:
            print(f"pipeline.core.midi: {path}: {warning}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
