"""Sync: where each camera and the MIDI sit on the common timeline, found from the audio.

Every camera records the piano's sound. The stage reads each video's audio track, computes an
onset-strength envelope (spectral flux at 1 ms steps), and

1. **cameras**: cross-correlates each camera's envelope with the reference camera's (FFT), refines
   the peak between samples (parabola), rates it by the peak's prominence over the next-best
   peak outside a small neighbourhood, and refines the lag on the two tracks' onsets, each timed
   on the audio where the high-frequency energy jumps (the median of the paired differences);
2. **MIDI** (the paper's appendix A.1): picks note onsets off the envelope, estimates their
   pitches from the new spectral energy after each onset, votes over the offsets that every
   (audio note, MIDI note) pair of the same pitch implies, takes the candidate offset with the
   most notes matched within 16 ms, and refines it on the matched notes (median, then the mean
   of the inliers).

Conventions (the contract's): common frame ``f`` is frame ``f + camera_offsets[c]`` of camera
``c``'s video, the reference camera ``cameras[0]`` has offset 0, and a MIDI event at ``tau``
seconds into the file happens at common time ``tau + midi_offset_s``. A sound made at common time
``t`` reaches camera ``c``'s microphone at ``t + a_c``, where ``a_c`` is the sound's travel time
from the piano, and is recorded at ``t + a_c + offset_c / fps`` on that camera's clock (its video
frame ``j`` plays at ``j / fps``). So, with ``lag_c`` the delay of camera ``c``'s audio behind the
reference's,

    ``offset_c = fps * (lag_c - (a_c - a_ref))``  and  ``midi_offset_s = mean(t_audio - tau)``

over the matched notes (a robust mean), with ``t_audio`` an onset mapped onto the common
timeline (``t_cam - offset_c / fps - a_c``). The travel times come from the calibration (camera
centre to :attr:`SyncOptions.sound_source_m`); without that correction the offsets carry the
differences of the cameras' distances to the piano (up to some tenths of a millisecond) and the
MIDI offset the reference camera's (2-3 ms).

Cameras whose audio is missing, silent or does not match the reference's keep the offsets the
session already has (set by hand), with the reason; so does the MIDI offset when too few notes
match. The stage is pure: :func:`sync_session` returns a :class:`SyncResult`, and
:func:`write_sync_result` writes ``results/sync.json``; applying the offsets to ``session.json``
is the caller's business (:func:`synced_offsets` builds them). See ``docs/sync.md``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import scipy.fft
import scipy.ndimage
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from pipeline.core import json_limits
from pipeline.core.atomic import atomic_write_text
from pipeline.core.errors import InputError
from pipeline.core.midi import Notes
from pipeline.core.progress import Progress, no_progress
from pipeline.data.capture import Capture
from pipeline.data.layout import SYNC_FILE, results_file
from pipeline.data.session import SyncOffsets
from pipeline.data.video import probe_video, read_audio

__all__ = [
    "ENVELOPE_RATE_HZ",
    "AudioOnsets",
    "CameraSync",
    "Delay",
    "Method",
    "MidiMatch",
    "MidiSync",
    "OffsetEstimate",
    "SyncInputs",
    "SyncOptions",
    "SyncResult",
    "UnsyncedError",
    "check_kept_offsets",
    "choose_estimate",
    "detect_onsets",
    "envelope_delay",
    "estimate_pitches",
    "match_midi",
    "onset_envelope",
    "onset_lag",
    "read_sync_result",
    "refine_onset_times",
    "session_keypoints",
    "sync_recordings",
    "sync_session",
    "synced_offsets",
    "unsynced_lines",
    "waveform_delay",
    "write_sync_result",
]

FORMAT = "furelise-sync"
VERSION = 2  # 2: per-camera estimates (audio, MIDI, keypoints); 1 reads too

#: Samples per second of the onset envelope: sample ``k`` is centred at ``k / 1000`` s.
ENVELOPE_RATE_HZ = 1000.0
#: STFT window (s), rounded up to a power of two of samples (512 at 48 kHz).
WINDOW_S = 0.01
#: Spectral flux compares each frame with the one this many envelope samples (ms) before.
FLUX_LAG = 4
#: Magnitudes are compressed as ``log(1 + |X| / (FLOOR_FACTOR * floor))`` (see onset_envelope).
FLOOR_FACTOR = 4.0
#: Frequencies (Hz) the flux sums over.
FLUX_BAND_HZ = (30.0, 16000.0)
#: A track whose RMS is below this (dB full scale) counts as silent.
SILENCE_DBFS = -80.0
#: Onset times are refined on the audio high-passed above this (Hz).
REFINE_HIGHPASS_HZ = 2000.0
#: Camera-to-camera delays are measured on the audio resampled to this rate (Hz) ...
ANALYSIS_RATE_HZ = 16_000
#: ... over the frequencies where the piano's partials and hammers are (Hz) ...
DELAY_BAND_HZ = (100.0, 7500.0)
#: ... in blocks of the reference's audio this long (s): memory stays bounded on long recordings.
DELAY_BLOCK_S = 20.0
#: The envelopes in ``results/sync.json`` are resampled to this rate (Hz) at most ...
DIAGNOSTIC_RATE_HZ = 200.0
#: ... and to at most this many samples per camera; at most this many onsets per camera.
DIAGNOSTIC_MAX_SAMPLES = 24_000
DIAGNOSTIC_MAX_ONSETS = 4_000

_FRAMES_PER_CHUNK = 4096
_PITCH_RANGE = (21, 108)
_HARMONICS = 8


@dataclass(frozen=True)
class SyncOptions:
    """The stage's parameters.

    Attributes
    ----------
    max_camera_offset_s
        The largest start offset between a camera and the reference that is searched (s).
    min_confidence
        A camera whose correlation peak is rated below this keeps its offset.
    exclusion_s
        The neighbourhood of the best correlation peak (s) that the second-best peak must lie
        outside to count (the peak's own width is a few milliseconds).
    match_tolerance_s
        An audio note matches a MIDI note of its pitch when their onsets lie this close (s).
    max_midi_offset_s
        The largest ``|midi_offset_s|`` searched (s); ``None``: whatever the notes imply.
    min_matched_notes, min_matched_fraction
        The MIDI offset is kept when fewer audio notes match, or a smaller share of them.
    min_midi_confidence
        A camera's MIDI estimate is trusted when the candidate offsets of its match and of the
        reference's are rated at least this (besides the matched notes and fraction above).
    agreement_frames
        Two estimates of a camera's offset agree when they lie this close (frames).
    use_keypoints
        Estimate the offsets from the 2D keypoints too (when the session has them).
    acoustic_correction
        Subtract each camera's sound travel time (from the calibration) from what it hears.
    sound_source_m
        Where the sound comes from, in the piano frame (m): by default the front of middle C.
    speed_of_sound_m_s
        Metres per second (343 at 20 °C).
    """

    max_camera_offset_s: float = 5.0
    min_confidence: float = 0.3
    exclusion_s: float = 0.05
    match_tolerance_s: float = 0.016
    max_midi_offset_s: float | None = None
    min_matched_notes: int = 8
    min_matched_fraction: float = 0.25
    min_midi_confidence: float = 0.1
    agreement_frames: float = 0.5
    use_keypoints: bool = True
    acoustic_correction: bool = True
    sound_source_m: tuple[float, float, float] = (0.0, 0.07, 0.0)
    speed_of_sound_m_s: float = 343.0

    def to_json_dict(self) -> dict[str, Any]:
        """The options as plain JSON values (for the stage's record)."""
        data = asdict(self)
        data["sound_source_m"] = list(self.sound_source_m)
        return data


# --------------------------------------------------------------------------------------------
# Results


class Method(StrEnum):
    """Where a camera's offset (or the MIDI offset) comes from."""

    #: The reference camera: 0 by definition.
    REFERENCE = "reference"
    #: The cameras' audio cross-correlated (GCC-PHAT), refined on the paired onsets.
    AUDIO = "audio"
    #: Each camera's audio onsets matched to the MIDI notes (for the MIDI offset: the matched
    #: notes of the synced cameras).
    MIDI = "midi"
    #: The 2D keypoints' epipolar agreement between the views
    #: (:mod:`pipeline.reconstruction.sync_keypoints`).
    KEYPOINTS = "keypoints"
    #: Not measured: the session's value stays (see the reason).
    KEPT = "kept"


#: The estimates of a camera's offset, most precise first: the one used is the first trusted one
#: of the largest group that agrees.
ESTIMATE_ORDER = (Method.AUDIO, Method.MIDI, Method.KEYPOINTS)


@dataclass(frozen=True)
class OffsetEstimate:
    """One independent estimate of a camera's offset.

    Attributes
    ----------
    source
        :attr:`Method.AUDIO`, :attr:`Method.MIDI` or :attr:`Method.KEYPOINTS`.
    offset_frames
        The offset it gives (frames); ``None`` when it could not be made.
    confidence
        In [0, 1], the estimate's own rating (its best candidate against the next best).
    trusted
        Whether it passes its test (its confidence and support).
    detail
        What it rests on, or why it is not trusted (one phrase).
    """

    source: Method
    offset_frames: float | None
    confidence: float
    trusted: bool
    detail: str = ""


@dataclass(frozen=True)
class AudioOnsets:
    """Note onsets found in one track.

    Attributes
    ----------
    time_s
        ``(n,)`` onset times (s) on the track's own clock, increasing.
    strength
        ``(n,)`` envelope height above its local baseline (arbitrary units).
    pitches
        ``(n, k)`` int16 MIDI pitches estimated for each onset, strongest first; -1 pads the rows
        of onsets with fewer pitches (a row of -1 only: pitch unknown).
    """

    time_s: NDArray[np.float64]
    strength: NDArray[np.float64]
    pitches: NDArray[np.int16]

    def __len__(self) -> int:
        return len(self.time_s)

    def shifted(self, dt_s: float) -> AudioOnsets:
        """The same onsets ``dt_s`` seconds later."""
        return AudioOnsets(self.time_s + dt_s, self.strength, self.pitches)


@dataclass(frozen=True)
class Delay:
    """What cross-correlating two envelopes found.

    Attributes
    ----------
    lag_s
        How much later (s) an event appears in the second track than in the first.
    confidence
        In [0, 1]: ``1 - second / best`` of the correlation peaks (0 when there is no peak).
    peak, second
        The best correlation and the best one outside the exclusion zone around it (normalised
        so that identical tracks give 1).
    """

    lag_s: float
    confidence: float
    peak: float
    second: float


@dataclass(frozen=True)
class CameraSync:
    """One camera's result.

    Attributes
    ----------
    offset_frames
        Its offset on the common timeline (frames): measured, or the session's when kept.
    confidence
        In [0, 1]; 1 for the reference camera when its audio is usable.
    method
        ``"audio"`` (measured) or ``"kept"`` (the session's offset, see ``reason``).
    reason
        Why the offset was kept ('' when measured).
    lag_s
        Delay of its audio behind the reference camera's (s), before the acoustic correction;
        ``None`` without a measurement.
    acoustic_delay_s
        The sound's travel time to it that was taken off (s); 0 without correction or when
        the offset was kept.
    onsets_matched
        Onsets paired with the reference camera's to refine the lag (:func:`onset_lag`); 0 when
        the envelopes' lag was used as it is.
    envelope
        ``(m,)`` float32 onset envelope for display, sample ``i`` at ``i / envelope_rate_hz``
        seconds on the camera's clock (empty without audio).
    envelope_rate_hz
        Samples per second of ``envelope``.
    onsets
        The onsets found in its audio (camera clock), with pitches.
    estimates
        Every estimate that was tried (audio, MIDI, keypoints), whether used or not.
    """

    offset_frames: float
    confidence: float
    method: str
    reason: str = ""
    lag_s: float | None = None
    acoustic_delay_s: float = 0.0
    onsets_matched: int = 0
    envelope: NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    envelope_rate_hz: float = DIAGNOSTIC_RATE_HZ
    onsets: AudioOnsets = field(default_factory=lambda: _no_onsets())
    estimates: tuple[OffsetEstimate, ...] = ()

    @property
    def synced(self) -> bool:
        """Measured (or the reference): not a kept value."""
        return self.method != Method.KEPT

    def estimate(self, source: Method) -> OffsetEstimate | None:
        """The estimate from ``source``, if it was tried."""
        return next((e for e in self.estimates if e.source == source), None)


@dataclass(frozen=True)
class MidiMatch:
    """The best MIDI offset for one track's onsets (:func:`match_midi`).

    Attributes
    ----------
    offset_s
        ``t_audio - tau`` (s): the MIDI offset when the onsets are on the common timeline.
    matched_notes
        MIDI notes matched one-to-one to an audio note (onset, estimated pitch) at that offset.
    midi_notes
        MIDI notes inside the audio's time span (widened by the tolerance).
    matched_onsets
        Audio onsets with at least one matched note.
    audio_onsets
        Audio onsets inside the MIDI's time span (widened by the tolerance).
    confidence
        ``1 - second / best`` over the candidate offsets' matched-note counts.
    residual_ms
        RMS of the matched notes' timing differences after the refinement (ms).
    residuals_s
        ``(n,)`` ``t_audio - tau - offset_s`` of each matched note (s).
    """

    offset_s: float
    matched_notes: int
    midi_notes: int
    matched_onsets: int
    audio_onsets: int
    confidence: float
    residual_ms: float
    residuals_s: NDArray[np.float64]

    @property
    def matched_fraction(self) -> float:
        """Share of the audio onsets that the MIDI explains (0 without onsets)."""
        return self.matched_onsets / self.audio_onsets if self.audio_onsets else 0.0


@dataclass(frozen=True)
class MidiSync:
    """The MIDI offset.

    Attributes
    ----------
    offset_s
        ``midi_offset_s``: measured, or the session's when kept.
    method, reason
        ``"audio"`` or ``"kept"``, and why it was kept ('' when measured).
    matched_notes, midi_notes, matched_onsets, audio_onsets, matched_fraction, confidence,
    residual_ms
        Of the camera with the most matched notes (see :class:`MidiMatch`); 0 when nothing was
        matched.
    cameras
        The cameras whose matched notes gave the offset (those that agree with the best one).
    per_camera_s
        Each audio camera's own estimate (s), the ones left out included.
    """

    offset_s: float
    method: str
    reason: str = ""
    matched_notes: int = 0
    midi_notes: int = 0
    matched_onsets: int = 0
    audio_onsets: int = 0
    matched_fraction: float = 0.0
    confidence: float = 0.0
    residual_ms: float | None = None
    cameras: tuple[str, ...] = ()
    per_camera_s: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SyncResult:
    """What :func:`sync_session` found, camera by camera in the session's order."""

    fps: float
    reference: str
    cameras: dict[str, CameraSync]
    midi: MidiSync

    @property
    def camera_offsets(self) -> dict[str, float]:
        """Frames, per camera (the contract's ``sync.camera_offsets``)."""
        return {name: camera.offset_frames for name, camera in self.cameras.items()}

    @property
    def midi_offset_s(self) -> float:
        return self.midi.offset_s

    @property
    def confidence(self) -> dict[str, float]:
        return {name: camera.confidence for name, camera in self.cameras.items()}

    @property
    def method(self) -> dict[str, str]:
        return {name: camera.method for name, camera in self.cameras.items()}

    def to_json_dict(self) -> dict[str, Any]:
        """The content of ``results/sync.json`` (plain JSON values, no NaN)."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "fps": self.fps,
            "reference": self.reference,
            "camera_offsets": self.camera_offsets,
            "midi_offset_s": self.midi.offset_s,
            "cameras": {name: _camera_to_json(c) for name, c in self.cameras.items()},
            "midi": _midi_to_json(self.midi),
        }

    def summary_lines(self) -> list[str]:
        """What sync found, for a terminal or the app's log: one line per camera, then the MIDI."""
        lines = [_camera_line(name, camera) for name, camera in self.cameras.items()]
        midi = self.midi
        text = f"MIDI offset {midi.offset_s * 1000:+.1f} ms"
        if midi.method == Method.KEPT:
            text += f", kept the session's ({midi.reason})"
        else:
            text += f", {midi.matched_notes} of {midi.midi_notes} notes matched within 16 ms"
        return [*lines, text]


def _camera_line(name: str, camera: CameraSync) -> str:
    text = f"{name}: {camera.offset_frames:+.3f} frames, {camera.method}"
    if not camera.synced:
        return text + f": NOT SYNCED, the session's offset stays ({camera.reason})"
    text += f", confidence {camera.confidence:.2f}"
    others = ", ".join(
        f"{e.source} {e.offset_frames:+.2f}" + ("" if e.trusted else " untrusted")
        for e in camera.estimates
        if e.source != camera.method and e.offset_frames is not None
    )
    text += f" ({others})" if others else ""
    return text + (f"; {camera.reason}" if camera.reason else "")


def synced_offsets(result: SyncResult, current: SyncOffsets) -> SyncOffsets:
    """The session's sync offsets with the result's values (its other keys kept).

    Parameters
    ----------
    result
        From :func:`sync_session`; kept values are the session's own already.
    current
        The session's offsets (``session.sync``).
    """
    offsets = dict(current.camera_offsets)
    offsets.update(result.camera_offsets)
    return SyncOffsets(
        camera_offsets=offsets, midi_offset_s=result.midi.offset_s, extra=dict(current.extra)
    )


class UnsyncedError(InputError):
    """Cameras whose offsets could not be trusted: one line per camera (the command prints
    each on its own line)."""

    def __init__(self, path: str | os.PathLike[str], lines: Sequence[str]) -> None:
        self.lines = tuple(lines)
        super().__init__(path, " | ".join(self.lines))

    def __str__(self) -> str:
        return "\n".join(f"{self.path}: {line}" for line in self.lines)


def unsynced_lines(result: SyncResult, session_file: str) -> list[str]:
    """One line per camera that the result left unsynced: what failed and how to set it."""
    lines = [
        f"{name} is not synced: {camera.reason}; "
        + _by_hand(name, camera.offset_frames, session_file)
        for name, camera in result.cameras.items()
        if not camera.synced
    ]
    if result.midi.method == Method.KEPT:
        lines.append(
            f"the MIDI offset is not synced: {result.midi.reason}; set sync.midi_offset_s "
            f"(s; now {result.midi.offset_s:+.3f}) in {session_file} or in the app's sync panel, "
            f"then run process with --keep-sync"
        )
    return lines


def check_kept_offsets(
    inputs: SyncInputs, options: SyncOptions | None = None
) -> tuple[list[str], list[str]]:
    """A session without audio keeps its offsets: check them against the keypoints.

    Returns
    -------
    problems
        One line per camera whose keypoints say, with confidence, another offset (farther than
        ``agreement_frames``) than the session's.
    notes
        One line per camera saying what the keypoints found (agree, or cannot tell).
    """
    options = options or SyncOptions()
    found = _keypoint_estimates(inputs, options)
    problems, notes = [], []
    for name in inputs.cameras[1:]:
        kept = inputs.offsets.camera_offsets[name]
        estimate = _keypoint_estimate(found.get(name, "the session has no keypoints"))
        if not estimate.trusted:
            notes.append(
                f"{name}: kept {kept:+.2f} frames; the keypoints cannot check it "
                f"({estimate.detail})"
            )
        elif abs(estimate.offset_frames - kept) <= options.agreement_frames:  # type: ignore[operator]
            notes.append(
                f"{name}: kept {kept:+.2f} frames; the keypoints agree "
                f"({estimate.offset_frames:+.2f}, {estimate.detail})"
            )
        else:
            problems.append(
                f"{name}: the session's offset is {kept:+.2f} frames but its keypoints say "
                f"{estimate.offset_frames:+.2f} ({estimate.detail}); "
                + _by_hand(name, estimate.offset_frames, inputs.offsets_file)  # type: ignore[arg-type]
            )
    return problems, notes


def _by_hand(name: str, frames: float, session_file: str) -> str:
    return (
        f"set sync.camera_offsets.{name} (frames; now {frames:+.2f}) in {session_file} or in the "
        f"app's sync panel, then run process with --keep-sync"
    )


# --------------------------------------------------------------------------------------------
# The stage


def sync_session(
    capture: Capture, *, options: SyncOptions | None = None, progress: Progress | None = None
) -> SyncResult:
    """Find the camera offsets and the MIDI offset of a session from its videos' audio, the MIDI
    and the 2D keypoints.

    Parameters
    ----------
    capture
        The session with its calibration (for the sound's travel times and the epipolar
        geometry), MIDI and, when it has them, its keypoints.
    options
        The parameters (defaults: :class:`SyncOptions`).
    progress
        Reports per camera; cancelling raises :class:`~pipeline.core.progress.Cancelled`.

    Returns
    -------
    SyncResult
        Offsets for every camera and the MIDI; those that could not be measured are the
        session's, with ``method == "kept"`` and the reason.

    Raises
    ------
    InputError
        Naming the video when a video file cannot be read (missing, corrupt, truncated). A video
        without an audio track is not an error: its camera keeps its offset, or takes the
        keypoints' estimate.
    """
    options = options or SyncOptions()
    progress = progress or no_progress()
    session = capture.session
    audio: dict[str, tuple[NDArray[np.float32], int]] = {}
    reasons: dict[str, str] = {}
    for i, name in enumerate(session.cameras):
        progress(0.7 * i / len(session.cameras), f"reading the audio of {name}")
        recording = _read_camera_audio(capture, name, reasons)
        if recording is not None:
            audio[name] = recording
    keypoints = session_keypoints(capture, reasons) if options.use_keypoints else None
    inputs = SyncInputs.of(capture, keypoints)
    return sync_recordings(inputs, audio, reasons, options=options, progress=progress)


@dataclass(frozen=True)
class SyncInputs:
    """What the sync stage needs besides the audio.

    Attributes
    ----------
    cameras
        The session's cameras, the reference first.
    fps
        Frames per second of the common timeline.
    calibration
        The cameras (sound travel times, epipolar geometry).
    notes
        The MIDI notes on the keyboard (MIDI time, s).
    offsets
        The session's offsets: what a camera (or the MIDI) keeps when nothing is measured.
    keypoints
        Each camera's 2D detections on its own frames, or ``None`` (no keypoint estimate).
    offsets_file
        Where the offsets are set by hand (named in the messages).
    """

    cameras: tuple[str, ...]
    fps: float
    calibration: Any
    notes: Notes
    offsets: SyncOffsets
    keypoints: Mapping[str, Any] | None = None
    offsets_file: str = "session.json"

    @classmethod
    def of(cls, capture: Capture, keypoints: Mapping[str, Any] | None) -> SyncInputs:
        """The inputs of a session (its MIDI notes on the keyboard)."""
        session = capture.session
        notes = capture.performance.notes
        return cls(
            cameras=tuple(session.cameras),
            fps=session.fps,
            calibration=capture.calibration,
            notes=notes[notes.on_keyboard],
            offsets=session.sync,
            keypoints=keypoints,
            offsets_file=str(session.json_path),
        )


def sync_recordings(
    inputs: SyncInputs,
    audio: Mapping[str, tuple[NDArray[np.float32], int]],
    reasons: Mapping[str, str] | None = None,
    *,
    options: SyncOptions | None = None,
    progress: Progress | None = None,
) -> SyncResult:
    """The sync stage on recordings in memory (what :func:`sync_session` reads from files).

    Parameters
    ----------
    inputs
        The cameras, calibration, MIDI notes, the session's offsets and keypoints.
    audio
        ``{camera: ((n,) float32 samples, rate Hz)}`` for the cameras whose audio is usable;
        each on its camera's own clock (sample ``k`` at ``k / rate`` s, frame ``j`` at
        ``j / fps``).
    reasons
        Why each camera left out of ``audio`` has none (shown in its result).
    """
    options = options or SyncOptions()
    progress = progress or no_progress()
    reasons = dict(reasons or {})
    tracks: dict[str, _Track] = {}
    for i, (name, (samples, rate)) in enumerate(audio.items()):
        progress(0.7 + 0.1 * i / max(len(audio), 1), f"finding the onsets of {name}")
        tracks[name] = _analyse_track(samples, rate)
    progress(0.8, "matching the cameras")
    cameras = _camera_results(inputs, tracks, reasons, options)
    progress(0.9, "matching the audio to the MIDI")
    midi = _midi_result(inputs, tracks, cameras, options)
    progress(1.0, "sync done")
    return SyncResult(fps=inputs.fps, reference=inputs.cameras[0], cameras=cameras, midi=midi)


@dataclass(frozen=True)
class _Track:
    """One camera's audio, analysed (the full-rate samples are not kept)."""

    envelope: NDArray[np.float32]
    onsets: AudioOnsets
    duration_s: float
    analysis: NDArray[np.float32]  # the audio at ANALYSIS_RATE_HZ, for the delays


def _read_camera_audio(
    capture: Capture, name: str, reasons: dict[str, str]
) -> tuple[NDArray[np.float32], int] | None:
    """The camera's audio and its rate, or ``None`` with ``reasons[name]`` saying why."""
    path = capture.session.video_path(name)
    if path is None:
        reasons[name] = "the session has no video for this camera"
        return None
    if not probe_video(path).has_audio:
        reasons[name] = f"{path.name} has no audio track"
        return None
    samples, rate = read_audio(path)
    if len(samples) < rate:
        reasons[name] = f"the audio of {path.name} is shorter than 1 s"
        return None
    level = _rms_dbfs(samples)
    if level < SILENCE_DBFS:
        shown = "all zeros" if math.isinf(level) else f"RMS {level:.0f} dBFS"
        reasons[name] = f"the audio of {path.name} is silent ({shown})"
        return None
    return samples, rate


def session_keypoints(
    capture: Capture, reasons: dict[str, str] | None = None
) -> Mapping[str, Any] | None:
    """The session's 2D keypoints, or ``None`` (without them, or when they cannot be read:
    the triangulation stage says why in its own line)."""
    from pipeline.data.keypoints2d import load_keypoints2d

    path = capture.session.keypoints2d_path
    if path is None:
        return None
    try:
        return load_keypoints2d(path, capture.session.cameras)
    except InputError as error:
        if reasons is not None:
            reasons["keypoints"] = str(error)
        return None


def _analyse_track(samples: NDArray[np.float32], rate: int) -> _Track:
    envelope = onset_envelope(samples, rate)
    onsets = refine_onset_times(samples, rate, detect_onsets(envelope))
    pitches = estimate_pitches(samples, rate, onsets.time_s)
    onsets = AudioOnsets(onsets.time_s, onsets.strength, pitches)
    return _Track(
        envelope=envelope,
        onsets=onsets,
        duration_s=len(samples) / rate,
        analysis=_resampled(samples, rate, ANALYSIS_RATE_HZ),
    )


def _resampled(samples: NDArray[np.float32], rate: int, to_rate: int) -> NDArray[np.float32]:
    """The audio at ``to_rate`` (polyphase, anti-aliased)."""
    common = math.gcd(int(rate), int(to_rate))
    out = scipy.signal.resample_poly(samples, to_rate // common, int(rate) // common)
    return out.astype(np.float32)


def _rms_dbfs(samples: NDArray[np.float32]) -> float:
    rms = float(np.sqrt(np.mean(np.square(samples, dtype=np.float64))))
    return 20 * math.log10(rms) if rms > 0 else -math.inf


def _camera_results(
    inputs: SyncInputs, tracks: dict[str, _Track], reasons: dict[str, str], options: SyncOptions
) -> dict[str, CameraSync]:
    """Every camera's result, in the session's order.

    The reference camera's confidence is the best of the others' (its offset is only as
    trustworthy as something else agrees with it): 0 when no other camera is synced, 1 when it
    is the only camera.
    """
    names = inputs.cameras
    reference = names[0]
    acoustic = _acoustic_delays(inputs, options)
    context = _Estimating(
        reference=tracks.get(reference),
        reference_midi=_own_clock_match(
            tracks.get(reference), acoustic[reference], inputs, options
        ),
        keypoints=_keypoint_estimates(inputs, options),
        inputs=inputs,
        options=options,
    )
    results = {
        name: _camera_result(name, tracks.get(name), acoustic, context, reasons)
        for name in names[1:]
    }
    others = [c.confidence for c in results.values() if c.synced]
    results[reference] = CameraSync(
        0.0,
        max(others, default=0.0 if results else 1.0),
        Method.REFERENCE,
        lag_s=0.0,
        acoustic_delay_s=acoustic[reference] if reference in tracks else 0.0,
        **_display(tracks.get(reference)),
    )
    return {name: results[name] for name in names}


@dataclass(frozen=True)
class _Estimating:
    """What every camera's estimates are made against."""

    reference: _Track | None
    reference_midi: MidiMatch | None
    keypoints: dict[str, Any]  # camera -> KeypointOffset, or a str: why there is none
    inputs: SyncInputs
    options: SyncOptions


def _camera_result(
    name: str,
    track: _Track | None,
    acoustic: dict[str, float],
    context: _Estimating,
    reasons: dict[str, str],
) -> CameraSync:
    """One non-reference camera: its estimates, and the offset of the ones that agree."""
    inputs, options = context.inputs, context.options
    reference = inputs.cameras[0]
    relative_s = acoustic[name] - acoustic[reference]
    estimates = [
        _audio_estimate(name, track, context, relative_s, reasons),
        _midi_estimate(name, track, acoustic[name], context, reasons),
        _keypoint_estimate(context.keypoints.get(name, "the session has no keypoints")),
    ]
    chosen, note = choose_estimate(estimates, options.agreement_frames)
    shown = _display(track)
    manual = inputs.offsets.camera_offsets[name]
    if chosen is None:
        return CameraSync(manual, 0.0, Method.KEPT, note, estimates=tuple(estimates), **shown)
    offset, lag_s, paired = _refined_offset(chosen, track, context, relative_s)
    return CameraSync(
        offset,
        chosen.confidence,
        chosen.source,
        note,
        lag_s,
        acoustic[name] if track is not None else 0.0,
        onsets_matched=paired,
        estimates=tuple(estimates),
        **shown,
    )


def choose_estimate(
    estimates: Sequence[OffsetEstimate], agreement_frames: float
) -> tuple[OffsetEstimate | None, str]:
    """The estimate to use, and a note: why none (``None``), or which trusted one disagreed.

    The trusted estimates are grouped by agreement (within ``agreement_frames`` of each other);
    the largest group wins and gives its most precise member (:data:`ESTIMATE_ORDER`). Two
    groups of the same size are a conflict: nothing is used.
    """
    trusted = [e for e in estimates if e.trusted and e.offset_frames is not None]
    if not trusted:
        tried = "; ".join(f"{e.source}: {e.detail}" for e in estimates if e.detail)
        return None, f"no estimate can be trusted ({tried})"
    groups = [
        frozenset(
            i
            for i, other in enumerate(trusted)
            if abs(other.offset_frames - e.offset_frames) <= agreement_frames  # type: ignore[operator]
        )
        for e in trusted
    ]
    size = max(len(g) for g in groups)
    winners = {g for g in groups if len(g) == size}
    if len(winners) > 1:
        shown = ", ".join(f"{e.source} {e.offset_frames:+.2f}" for e in trusted)
        return None, f"the estimates disagree ({shown} frames)"
    group = [trusted[i] for i in sorted(next(iter(winners)))]
    chosen = min(group, key=lambda e: ESTIMATE_ORDER.index(e.source))
    outside = [e for e in trusted if e not in group]
    note = ", ".join(f"{e.source} says {e.offset_frames:+.2f} frames" for e in outside)
    return chosen, (f"outvoted: {note}" if note else "")


def _refined_offset(
    chosen: OffsetEstimate, track: _Track | None, context: _Estimating, relative_s: float
) -> tuple[float, float | None, int]:
    """The chosen estimate's offset (frames), the audio lag (s) it means and the onset pairs
    behind it.

    A MIDI or keypoint estimate is refined on the two cameras' paired audio onsets when enough
    of them pair up near it (the audio's own peak may have been unsure, or another camera's);
    the audio estimate is refined already.
    """
    fps = context.inputs.fps
    offset = float(chosen.offset_frames)  # type: ignore[arg-type]
    if track is None or context.reference is None:
        return offset, None, 0
    coarse_s = offset / fps + relative_s
    lag_s, paired = onset_lag(context.reference.onsets, track.onsets, coarse_s)
    if chosen.source == Method.AUDIO:
        return offset, coarse_s, paired
    fewest = min(len(track.onsets), len(context.reference.onsets))
    refined = fps * (lag_s - relative_s)
    if paired >= max(5, 0.3 * fewest) and abs(refined - offset) <= context.options.agreement_frames:
        return refined, lag_s, paired
    return offset, coarse_s, 0


def _audio_estimate(
    name: str, track: _Track | None, context: _Estimating, relative_s: float, reasons
) -> OffsetEstimate:
    """The camera's audio cross-correlated with the reference's (GCC-PHAT)."""
    options = context.options
    missing = _missing_audio(name, track, context, reasons)
    if missing:
        return OffsetEstimate(Method.AUDIO, None, 0.0, False, missing)
    delay = waveform_delay(
        context.reference.analysis,  # type: ignore[union-attr]
        track.analysis,  # type: ignore[union-attr]
        ANALYSIS_RATE_HZ,
        max_lag_s=options.max_camera_offset_s,
        exclusion_s=options.exclusion_s,
    )
    lag_s, paired = onset_lag(context.reference.onsets, track.onsets, delay.lag_s)  # type: ignore[union-attr]
    offset = context.inputs.fps * (lag_s - relative_s)
    if delay.confidence < options.min_confidence:
        detail = (
            f"its audio does not match the reference camera's clearly enough "
            f"(confidence {delay.confidence:.2f} < {options.min_confidence:g})"
        )
        return OffsetEstimate(Method.AUDIO, offset, delay.confidence, False, detail)
    detail = f"correlation peak {delay.confidence:.2f}, refined on {paired} onset pairs"
    return OffsetEstimate(Method.AUDIO, offset, delay.confidence, True, detail)


def _missing_audio(name: str, track: _Track | None, context: _Estimating, reasons) -> str:
    """Why the camera's audio cannot be compared with the reference's ('' when it can)."""
    if track is None:
        return reasons.get(name, "no audio")
    if context.reference is None:
        reference = context.inputs.cameras[0]
        return (
            f"the reference camera {reference} has no usable audio "
            f"({reasons.get(reference, 'no audio')})"
        )
    return ""


def _own_clock_match(
    track: _Track | None, acoustic_s: float, inputs: SyncInputs, options: SyncOptions
) -> MidiMatch | None:
    """The camera's onsets (on its own clock, less the sound's travel) matched to the MIDI."""
    if track is None or len(inputs.notes) == 0 or len(track.onsets) == 0:
        return None
    return match_midi(track.onsets.shifted(-acoustic_s), inputs.notes, options)


def _midi_estimate(
    name: str, track: _Track | None, acoustic_s: float, context: _Estimating, reasons
) -> OffsetEstimate:
    """The camera's onsets and the reference's, each matched to the MIDI (the paper's A.1 per
    camera): the difference of the two MIDI offsets on their own clocks is the camera's."""
    missing = _missing_audio(name, track, context, reasons)
    if not missing and len(context.inputs.notes) == 0:
        missing = "the MIDI file has no notes on the keyboard"
    if missing:
        return OffsetEstimate(Method.MIDI, None, 0.0, False, missing)
    own = _own_clock_match(track, acoustic_s, context.inputs, context.options)
    ref = context.reference_midi
    if (
        own is None
        or ref is None
        or not math.isfinite(own.offset_s)
        or not math.isfinite(ref.offset_s)
    ):
        return OffsetEstimate(Method.MIDI, None, 0.0, False, "no audio onset matches the MIDI")
    offset = context.inputs.fps * (own.offset_s - ref.offset_s)
    confidence = min(own.confidence, ref.confidence)
    problem = _midi_match_problem(own, context.options) or _midi_match_problem(
        ref, context.options, "the reference's "
    )
    if not problem and confidence < context.options.min_midi_confidence:
        problem = (
            f"another MIDI offset matches almost as many notes (confidence {confidence:.2f} < "
            f"{context.options.min_midi_confidence:g})"
        )
    if problem:
        return OffsetEstimate(Method.MIDI, offset, confidence, False, problem)
    detail = (
        f"{own.matched_notes} of {own.midi_notes} notes matched "
        f"(the reference: {ref.matched_notes} of {ref.midi_notes})"
    )
    return OffsetEstimate(Method.MIDI, offset, confidence, True, detail)


def _midi_match_problem(match: MidiMatch, options: SyncOptions, whose: str = "") -> str:
    if match.matched_notes < options.min_matched_notes or (
        match.matched_fraction < options.min_matched_fraction
    ):
        return (
            f"too few of {whose or 'its '}audio onsets match the MIDI ({match.matched_onsets} of "
            f"{match.audio_onsets}, {match.matched_notes} notes)"
        )
    return ""


def _keypoint_estimates(inputs: SyncInputs, options: SyncOptions) -> dict[str, Any]:
    """Each non-reference camera's :class:`~pipeline.reconstruction.sync_keypoints.KeypointOffset`,
    or why
    there is none."""
    from pipeline.reconstruction.sync_keypoints import keypoint_offsets

    names = inputs.cameras
    if inputs.keypoints is None:
        return {name: "the session has no keypoints" for name in names}
    if names[0] not in inputs.keypoints:
        return {name: f"the reference camera {names[0]} has no keypoints" for name in names}
    return keypoint_offsets(
        inputs.keypoints,
        inputs.calibration,
        names,
        max_offset_frames=options.max_camera_offset_s * inputs.fps,
    )


def _keypoint_estimate(found: Any) -> OffsetEstimate:
    if isinstance(found, str):
        return OffsetEstimate(Method.KEYPOINTS, None, 0.0, False, found)
    if found.trusted:
        detail = (
            f"epipolar error {found.error_px:.1f} px, {found.second_px:.1f} px at the next-best "
            f"offset"
        )
    else:
        detail = found.problem()
    return OffsetEstimate(
        Method.KEYPOINTS, found.offset_frames, found.confidence, found.trusted, detail
    )


def onset_lag(
    reference: AudioOnsets,
    other: AudioOnsets,
    coarse_lag_s: float,
    *,
    tolerance_s: float = 0.003,
    min_matched: int = 5,
) -> tuple[float, int]:
    """Refine a lag between two tracks on their onsets: the median of the paired differences.

    Parameters
    ----------
    reference, other
        Onsets of the two tracks (each on its own clock), refined to a fraction of a
        millisecond (:func:`refine_onset_times`).
    coarse_lag_s
        The lag from the envelopes (:func:`envelope_delay`).
    tolerance_s
        An onset of ``other`` pairs with the nearest one of ``reference`` when they are this
        close (s) after the coarse lag.
    min_matched
        With fewer pairs the coarse lag is returned unchanged.

    Returns
    -------
    lag_s
        How much later (s) the events appear in ``other``.
    matched
        Pairs used (0 when the coarse lag was kept).

    Notes
    -----
    Noise raises the log-spectral floor, which delays the envelope's rise in the noisier track:
    the envelopes' lag can be off by up to a millisecond there, while the refined onsets, taken
    where the high-frequency energy jumps, agree to some 20 microseconds (docs/sync.md).
    """
    if len(reference) == 0 or len(other) == 0:
        return coarse_lag_s, 0
    shifted = other.time_s - coarse_lag_s
    nearest = _nearest(reference.time_s, shifted)
    diff = shifted - reference.time_s[nearest]
    close = np.abs(diff) <= tolerance_s
    if int(close.sum()) < min_matched:
        return coarse_lag_s, 0
    return coarse_lag_s + float(np.median(diff[close])), int(close.sum())


#: A camera of a piano rig stands within this distance (m) of the keys.
MAX_SOUND_DISTANCE_M = 20.0


def _acoustic_delays(inputs: SyncInputs, options: SyncOptions) -> dict[str, float]:
    """The sound's travel time (s) from the piano to each camera (0 without correction).

    A calibration whose cameras stand farther than :data:`MAX_SOUND_DISTANCE_M` from the
    keyboard is not in the piano frame in metres yet (a board's frame in millimetres, before the
    register stage): it gets no correction, and ``process`` syncs again once it is registered.
    """
    if not options.acoustic_correction:
        return {name: 0.0 for name in inputs.cameras}
    source = np.asarray(options.sound_source_m, dtype=np.float64)
    distances = {
        name: float(np.linalg.norm(inputs.calibration[name].center - source))
        for name in inputs.cameras
    }
    if max(distances.values(), default=0.0) > MAX_SOUND_DISTANCE_M:
        return {name: 0.0 for name in inputs.cameras}
    return {name: distance / options.speed_of_sound_m_s for name, distance in distances.items()}


def _display(track: _Track | None) -> dict[str, Any]:
    """The diagnostic fields of :class:`CameraSync` for a track (empty ones without)."""
    if track is None:
        return {}
    rate = min(DIAGNOSTIC_RATE_HZ, DIAGNOSTIC_MAX_SAMPLES / max(track.duration_s, 1e-9))
    return {
        "envelope": _downsample(track.envelope, ENVELOPE_RATE_HZ, rate),
        "envelope_rate_hz": rate,
        "onsets": _strongest(track.onsets, DIAGNOSTIC_MAX_ONSETS),
    }


def _downsample(values: NDArray[np.float32], rate_hz: float, to_hz: float) -> NDArray[np.float32]:
    """Max over each output sample's span (peaks stay visible), sample ``i`` at ``i / to_hz``."""
    count = max(int(len(values) / rate_hz * to_hz), 1)
    edges = np.round((np.arange(count + 1) - 0.5) * rate_hz / to_hz).astype(np.int64)
    edges = np.clip(edges, 0, len(values))
    starts = np.minimum(edges[:-1], max(len(values) - 1, 0))
    if len(values) == 0:
        return np.zeros(count, np.float32)
    return np.maximum.reduceat(values, starts).astype(np.float32)


def _strongest(onsets: AudioOnsets, count: int) -> AudioOnsets:
    if len(onsets) <= count:
        return onsets
    keep = np.sort(np.argsort(onsets.strength)[::-1][:count])
    return AudioOnsets(onsets.time_s[keep], onsets.strength[keep], onsets.pitches[keep])


def _no_onsets() -> AudioOnsets:
    return AudioOnsets(np.zeros(0), np.zeros(0), np.zeros((0, 1), np.int16))


# --------------------------------------------------------------------------------------------
# The MIDI offset


def _midi_result(
    inputs: SyncInputs,
    tracks: dict[str, _Track],
    cameras: dict[str, CameraSync],
    options: SyncOptions,
) -> MidiSync:
    manual = inputs.offsets.midi_offset_s
    usable = [n for n, c in cameras.items() if c.synced and n in tracks and len(tracks[n].onsets)]
    if not usable:
        return MidiSync(manual, Method.KEPT, "no synced camera has usable audio")
    if len(inputs.notes) == 0:
        return MidiSync(manual, Method.KEPT, "the MIDI file has no notes on the keyboard")
    matches = {}
    for name in usable:
        camera = cameras[name]
        to_common = -camera.offset_frames / inputs.fps - camera.acoustic_delay_s
        matches[name] = match_midi(tracks[name].onsets.shifted(to_common), inputs.notes, options)
    return _combine_midi(matches, manual, options)


def _combine_midi(matches: dict[str, MidiMatch], manual: float, options: SyncOptions) -> MidiSync:
    """One offset from the cameras that agree with the camera that matched the most notes."""
    best = max(matches.values(), key=_match_rank)
    summary = {
        "matched_notes": best.matched_notes,
        "midi_notes": best.midi_notes,
        "matched_onsets": best.matched_onsets,
        "audio_onsets": best.audio_onsets,
        "matched_fraction": best.matched_fraction,
        "confidence": best.confidence,
        "residual_ms": _finite_or_none(best.residual_ms),
        "per_camera_s": {name: m.offset_s for name, m in matches.items()},
    }
    if best.matched_notes < options.min_matched_notes or (
        best.matched_fraction < options.min_matched_fraction
    ):
        reason = (
            f"too few audio onsets match the MIDI ({best.matched_onsets} of "
            f"{best.audio_onsets}, {best.matched_notes} notes, at best; "
            f"{options.min_matched_notes} notes and {options.min_matched_fraction:.0%} needed)"
        )
        return MidiSync(manual, "kept", reason, **summary)
    agree = [
        name
        for name, m in matches.items()
        if abs(m.offset_s - best.offset_s) <= options.match_tolerance_s / 2
        and m.matched_fraction >= options.min_matched_fraction
    ]
    pooled = np.concatenate([matches[n].residuals_s + matches[n].offset_s for n in agree])
    return MidiSync(_robust_mean(pooled), "audio", cameras=tuple(agree), **summary)


def _match_rank(match: MidiMatch) -> tuple[int, float]:
    """More matched notes first, then the smaller residual."""
    residual = match.residual_ms if math.isfinite(match.residual_ms) else math.inf
    return match.matched_notes, -residual


class _AudioNotes(NamedTuple):
    """The audio's notes: one per estimated pitch of each onset (pitch -1: any)."""

    time_s: NDArray[np.float64]  # (n,)
    pitch: NDArray[np.int64]  # (n,)
    onset: NDArray[np.int64]  # (n,) index of the onset it comes from


def match_midi(onsets: AudioOnsets, notes: Notes, options: SyncOptions | None = None) -> MidiMatch:
    """The MIDI offset that matches the most audio notes (the paper's A.1).

    Parameters
    ----------
    onsets
        Audio onsets on the common timeline (s), with their estimated pitches; an onset whose
        pitch is unknown matches a MIDI note of any pitch.
    notes
        The MIDI notes (MIDI time, s).
    options
        ``match_tolerance_s`` and ``max_midi_offset_s`` are used.

    Returns
    -------
    MidiMatch
        The offset ``t_audio - tau`` (s), refined on the matched notes, and the match counts.
        Without any candidate, ``offset_s`` is NaN and nothing is matched.

    Notes
    -----
    Every (audio note, MIDI note) pair of the same pitch votes for the offset it implies; the
    8 best-voted candidates (at least twice the tolerance apart) are scored by one-to-one
    matching within the tolerance, and the best is refined on its matches: the median of the
    differences twice (re-matching each time), then the mean of those within 3 MADs.
    """
    options = options or SyncOptions()
    tol = options.match_tolerance_s
    audio = _audio_notes(onsets)
    midi_t = np.asarray(notes.onset_s, dtype=np.float64)
    midi_p = np.asarray(notes.pitch, dtype=np.int64)
    candidates = _candidate_offsets(audio, midi_t, midi_p, tol, options)
    if len(candidates) == 0:
        return MidiMatch(math.nan, 0, len(midi_t), 0, len(onsets), 0.0, math.nan, np.zeros(0))
    counts = [len(_match_notes(audio, d, midi_t, midi_p, tol)[0]) for d in candidates]
    order = np.argsort(counts, kind="stable")[::-1]
    second = counts[order[1]] if len(order) > 1 else 0
    confidence = 1.0 - second / counts[order[0]] if counts[order[0]] else 0.0
    offset, residuals, matched = _refine_offset(audio, midi_t, midi_p, candidates[order[0]], tol)
    inside_audio = _within(onsets.time_s - offset, midi_t.min(), midi_t.max(), tol)
    inside_midi = _within(midi_t + offset, onsets.time_s.min(), onsets.time_s.max(), tol)
    return MidiMatch(
        offset_s=offset,
        matched_notes=len(residuals),
        midi_notes=int(inside_midi.sum()),
        matched_onsets=len(np.unique(audio.onset[matched])),
        audio_onsets=int(inside_audio.sum()),
        confidence=float(confidence),
        residual_ms=float(np.sqrt(np.mean(residuals**2)) * 1000) if len(residuals) else math.nan,
        residuals_s=residuals,
    )


def _within(t: NDArray, lo: float, hi: float, margin: float) -> NDArray[np.bool_]:
    return (t >= lo - margin) & (t <= hi + margin)


def _audio_notes(onsets: AudioOnsets) -> _AudioNotes:
    pitches = np.asarray(onsets.pitches, dtype=np.int64)
    pitches = pitches.reshape(len(onsets), pitches.shape[-1] if pitches.ndim == 2 else 1)
    known = pitches >= 0
    unknown = np.flatnonzero(~known.any(axis=1))
    rows, cols = np.nonzero(known)
    onset = np.concatenate([rows, unknown])
    pitch = np.concatenate([pitches[rows, cols], np.full(len(unknown), -1)])
    order = np.argsort(onset, kind="stable")
    return _AudioNotes(onsets.time_s[onset[order]], pitch[order], onset[order])


def _candidate_offsets(
    audio: _AudioNotes,
    midi_t: NDArray[np.float64],
    midi_p: NDArray[np.int64],
    tol: float,
    options: SyncOptions,
    count: int = 8,
) -> NDArray[np.float64]:
    """The offsets (s) that the most (audio note, MIDI note) pairs vote for, best first.

    Every pair of compatible pitch implies ``t_audio - tau``; the votes are histogrammed in 1 ms
    bins and summed over a window of +-``tol``, and the ``count`` highest local maxima at least
    ``2 tol`` apart are returned.
    """
    diffs = _pair_differences(audio, midi_t, midi_p)
    if options.max_midi_offset_s is not None:
        diffs = diffs[np.abs(diffs) <= options.max_midi_offset_s]
    if len(diffs) == 0:
        return np.zeros(0)
    step = 0.001
    lo = math.floor(diffs.min() / step) - 1
    bins = np.bincount(np.floor(diffs / step).astype(np.int64) - lo)
    half = max(round(tol / step), 0)
    votes = np.convolve(bins, np.ones(2 * half + 1), mode="same")
    order = np.argsort(votes, kind="stable")[::-1]
    chosen: list[int] = []
    for index in order:
        if votes[index] <= 0 or len(chosen) == count:
            break
        if all(abs(index - c) > 2 * half for c in chosen):
            chosen.append(int(index))
    return (np.array(chosen, dtype=np.float64) + lo + 0.5) * step


def _pair_differences(
    audio: _AudioNotes, midi_t: NDArray[np.float64], midi_p: NDArray[np.int64]
) -> NDArray[np.float64]:
    """``t_audio - tau`` for every pair of compatible pitch (audio pitch -1 fits every note)."""
    parts = []
    for pitch in np.unique(audio.pitch):
        times = audio.time_s[audio.pitch == pitch]
        partners = midi_t if pitch < 0 else midi_t[midi_p == pitch]
        if len(partners):
            parts.append((times[:, None] - partners[None, :]).ravel())
    return np.concatenate(parts) if parts else np.zeros(0)


def _match_notes(
    audio: _AudioNotes,
    offset: float,
    midi_t: NDArray[np.float64],
    midi_p: NDArray[np.int64],
    tol: float,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """One-to-one matches within ``tol`` at ``offset``, nearest first.

    Each audio note takes its nearest MIDI note of its pitch, and a MIDI note claimed by several
    keeps the nearest claimant. Returns ``(k,)`` ``t_audio - offset - tau`` of each match and
    ``(k,)`` the matched audio notes' indices.
    """
    shifted = audio.time_s - offset
    pairs_a, pairs_m = [], []
    for pitch in np.unique(audio.pitch):
        a = np.flatnonzero(audio.pitch == pitch)
        m = np.arange(len(midi_t)) if pitch < 0 else np.flatnonzero(midi_p == pitch)
        if len(m) == 0:
            continue
        m = m[np.argsort(midi_t[m], kind="stable")]
        pairs_a.append(a)
        pairs_m.append(m[_nearest(midi_t[m], shifted[a])])
    if not pairs_a:
        return np.zeros(0), np.zeros(0, np.int64)
    a = np.concatenate(pairs_a)
    m = np.concatenate(pairs_m)
    diff = shifted[a] - midi_t[m]
    close = np.abs(diff) <= tol
    a, m, diff = a[close], m[close], diff[close]
    order = np.argsort(np.abs(diff), kind="stable")
    _, first = np.unique(m[order], return_index=True)
    keep = order[first]
    return diff[keep], a[keep]


def _nearest(sorted_t: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.int64]:
    """Index into ``sorted_t`` of the value nearest to each of ``t``."""
    right = np.clip(np.searchsorted(sorted_t, t), 0, len(sorted_t) - 1)
    left = np.clip(right - 1, 0, len(sorted_t) - 1)
    take_left = np.abs(t - sorted_t[left]) < np.abs(sorted_t[right] - t)
    return np.where(take_left, left, right)


def _refine_offset(
    audio: _AudioNotes,
    midi_t: NDArray[np.float64],
    midi_p: NDArray[np.int64],
    offset: float,
    tol: float,
) -> tuple[float, NDArray[np.float64], NDArray[np.int64]]:
    """Median of the matched differences, twice (re-matching each time), then the mean of the
    inliers. Returns the offset, the matched notes' residuals and their audio-note indices."""
    offset = float(offset)
    for _ in range(2):
        diff, _matched = _match_notes(audio, offset, midi_t, midi_p, tol)
        if len(diff) == 0:
            return offset, diff, _matched
        offset += float(np.median(diff))
    diff, matched = _match_notes(audio, offset, midi_t, midi_p, tol)
    if len(diff) == 0:
        return offset, diff, matched
    correction = _robust_mean(diff)
    return offset + correction, diff - correction, matched


def _robust_mean(values: NDArray[np.float64]) -> float:
    """Mean of the values within 3 scaled MADs (at least 1 ms) of their median."""
    median = float(np.median(values))
    spread = max(3 * 1.4826 * float(np.median(np.abs(values - median))), 0.001)
    inliers = values[np.abs(values - median) <= spread]
    return float(np.mean(inliers)) if len(inliers) else median


# --------------------------------------------------------------------------------------------
# Onset envelope and cross-correlation


def onset_envelope(samples: ArrayLike, rate: int) -> NDArray[np.float32]:
    """Spectral-flux onset strength of a track, one sample per millisecond.

    Parameters
    ----------
    samples
        ``(n,)`` mono audio, at any gain.
    rate
        Sample rate (Hz).

    Returns
    -------
    numpy.ndarray
        ``(m,)`` float32, ``m = n // round(rate / 1000) + 1``: sample ``k`` compares the
        log-magnitude spectrum of the Hann window centred at ``k`` ms with the one centred
        :data:`FLUX_LAG` ms before, summing the increases over :data:`FLUX_BAND_HZ`.

    Notes
    -----
    Each frequency bin is compressed as ``log(1 + |X| / (4 floor))``, where ``floor`` is the
    bin's 20th percentile over the track (its noise floor, or the music's quiet level): the
    envelope does not depend on the gain, and a noisier track does not get a flatter envelope.
    The frames step by ``h = round(rate / 1000)`` samples; where that is not exactly 1 ms
    (44.1 kHz) the flux is interpolated linearly onto the millisecond grid.
    """
    x = np.asarray(samples, dtype=np.float32).ravel()
    frames, window, band, hop = _stft_frames(x, rate)
    floor = FLOOR_FACTOR * _noise_floor(frames, window, band)
    count = len(frames)
    flux = np.zeros(count, np.float32)
    previous = np.zeros((0, len(band)), np.float32)  # the chunk before's last log spectra
    for start in range(0, count, _FRAMES_PER_CHUNK):
        spectra = _magnitudes(frames[start : start + _FRAMES_PER_CHUNK], window, band)
        logs = np.concatenate([previous, np.log1p(spectra / floor)])
        rise = np.maximum(logs[FLUX_LAG:] - logs[:-FLUX_LAG], 0).sum(axis=1)
        stop = start + len(spectra)
        flux[stop - len(rise) : stop] = rise
        previous = logs[-FLUX_LAG:]
    flux[:FLUX_LAG] = flux[FLUX_LAG] if count > FLUX_LAG else 0.0
    if hop * ENVELOPE_RATE_HZ == rate:
        return flux
    grid = np.arange(int(len(x) / rate * ENVELOPE_RATE_HZ) + 1) / ENVELOPE_RATE_HZ
    return np.interp(grid, np.arange(count) * hop / rate, flux).astype(np.float32)


def _stft_frames(
    x: NDArray[np.float32], rate: int
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int64], int]:
    """``(count, size)`` frames (a view) centred every ``hop`` samples, the window, the bins
    of :data:`FLUX_BAND_HZ`, and ``hop``."""
    size = _window_samples(rate)
    hop = max(round(rate / ENVELOPE_RATE_HZ), 1)
    count = len(x) // hop + 1
    # Reflected, not zero, padding: a track that starts in noise has no onset at its start.
    mode = "reflect" if len(x) > size else "constant"
    padded = np.pad(x, (size // 2, size // 2 + hop), mode=mode)
    frames = np.lib.stride_tricks.sliding_window_view(padded, size)[::hop][:count]
    window = np.hanning(size + 2)[1:-1].astype(np.float32)
    freqs = np.fft.rfftfreq(size, 1.0 / rate)
    band = np.flatnonzero((freqs >= FLUX_BAND_HZ[0]) & (freqs <= FLUX_BAND_HZ[1]))
    return frames, window, band, hop


def _magnitudes(
    frames: NDArray[np.float32], window: NDArray[np.float32], band: NDArray[np.int64]
) -> NDArray[np.float32]:
    return np.abs(scipy.fft.rfft(frames * window, axis=1)[:, band])


def _noise_floor(
    frames: NDArray[np.float32], window: NDArray[np.float32], band: NDArray[np.int64]
) -> NDArray[np.float32]:
    """``(bins,)`` 20th percentile of each bin's magnitude, over at most 1000 frames spread
    through the track; never below a millionth of the loudest bin's (digital silence)."""
    step = max(len(frames) // 1000, 1)
    sample = _magnitudes(frames[::step], window, band)
    floor = np.percentile(sample, 20, axis=0)
    lowest = 1e-6 * float(sample.max(initial=0.0)) + 1e-12
    return np.maximum(floor, lowest).astype(np.float32)


def _window_samples(rate: int) -> int:
    return 1 << max(math.ceil(math.log2(WINDOW_S * rate)), 4)


def envelope_delay(
    reference: ArrayLike,
    other: ArrayLike,
    *,
    max_lag_s: float,
    rate_hz: float = ENVELOPE_RATE_HZ,
    exclusion_s: float = 0.05,
) -> Delay:
    """How much later the events of ``other`` happen than those of ``reference``.

    Parameters
    ----------
    reference, other
        ``(n,)`` and ``(m,)`` onset envelopes at ``rate_hz`` (:func:`onset_envelope`).
    max_lag_s
        Lags (s) searched: ``-max_lag_s .. max_lag_s``.
    rate_hz
        The envelopes' sample rate (Hz).
    exclusion_s
        Half-width (s) of the zone around the best peak outside which the second-best is taken.

    Returns
    -------
    Delay
        ``other(t + lag_s) ~ reference(t)``; the lag is refined between samples by a parabola
        through the peak and its neighbours.

    Notes
    -----
    Each envelope has its running mean (over 50 ms) taken off and is clipped at 0, so that only
    the onsets correlate, not the loudness; the correlation is computed with FFTs.
    """
    a = _onsets_only(np.asarray(reference, dtype=np.float64), rate_hz)
    b = _onsets_only(np.asarray(other, dtype=np.float64), rate_hz)
    norm = float(np.linalg.norm(a) * np.linalg.norm(b))
    max_lag = min(round(max_lag_s * rate_hz), len(a) + len(b) - 2)
    if norm == 0 or max_lag < 1:
        return Delay(0.0, 0.0, 0.0, 0.0)
    size = scipy.fft.next_fast_len(len(a) + len(b) - 1, real=True)
    corr = scipy.fft.irfft(np.conj(scipy.fft.rfft(a, size)) * scipy.fft.rfft(b, size), size)
    lags = np.arange(-max_lag, max_lag + 1)
    values = corr[lags % size] / norm
    return _rated_peak(values, lags, rate_hz, exclusion_s)


def waveform_delay(
    reference: ArrayLike,
    other: ArrayLike,
    rate: int,
    *,
    max_lag_s: float,
    exclusion_s: float = 0.05,
    band_hz: tuple[float, float] = DELAY_BAND_HZ,
    block_s: float = DELAY_BLOCK_S,
) -> Delay:
    """How much later the sound of ``other`` arrives than that of ``reference``: GCC-PHAT.

    Parameters
    ----------
    reference, other
        ``(n,)`` and ``(m,)`` mono audio at ``rate`` (Hz), each on its own clock; both are the
        same piano heard from two places (any gains, rooms and noise).
    rate
        Their sample rate (Hz); :data:`ANALYSIS_RATE_HZ` is the cheapest.
    max_lag_s
        Lags (s) searched: ``-max_lag_s .. max_lag_s``.
    exclusion_s
        Half-width (s) of the zone around the best peak outside which the second-best is taken.
    band_hz
        The frequencies (Hz) that take part.
    block_s
        The reference is cut into blocks this long (s); each block's correlation with the part of
        ``other`` it can reach is computed by FFT, and the blocks' correlations are summed.

    Returns
    -------
    Delay
        ``other(t + lag_s) ~ reference(t)``, refined between samples by a parabola;
        ``confidence = 1 - second / best`` of the summed correlation.

    Notes
    -----
    The generalized cross-correlation with the phase transform whitens the cross-spectrum (each
    frequency counts by its phase alone), so the correlation is a sharp peak at the delay of the
    waveforms. An onset envelope has no pitch: on a regular rhythm (an Alberti bass, a
    quantized arpeggio), the envelopes shifted by one beat agree almost as well as at the true
    lag (0.87 against 0.98 on a Mozart sonata), while the waveforms a beat apart are other notes.
    Summing blocks bounds the FFTs' memory to a block, at any recording length.
    """
    a = np.asarray(reference, dtype=np.float32).ravel()
    b = np.asarray(other, dtype=np.float32).ravel()
    max_lag = min(round(max_lag_s * rate), len(a) + len(b) - 2)
    if max_lag < 1 or not np.any(a) or not np.any(b):
        return Delay(0.0, 0.0, 0.0, 0.0)
    block = max(min(round(block_s * rate), len(a)), 1)
    size = scipy.fft.next_fast_len(block + 2 * max_lag, real=True)
    freqs = np.fft.rfftfreq(size, 1.0 / rate)
    band = (freqs >= band_hz[0]) & (freqs <= band_hz[1])
    # other[t + lag] for t in the block and |lag| <= max_lag: zeros outside the recording.
    padded = np.concatenate(
        [np.zeros(max_lag, np.float32), b, np.zeros(max_lag + block, np.float32)]
    )
    values = np.zeros(2 * max_lag + 1)
    for start in range(0, len(a), block):
        spectrum = np.conj(scipy.fft.rfft(a[start : start + block], size))
        spectrum *= scipy.fft.rfft(padded[start : start + block + 2 * max_lag], size)
        magnitude = np.abs(spectrum)
        whitened = np.where(band & (magnitude > 0), spectrum / np.maximum(magnitude, 1e-30), 0)
        values += scipy.fft.irfft(whitened, size)[: 2 * max_lag + 1]
    lags = np.arange(-max_lag, max_lag + 1)
    return _rated_peak(values, lags, rate, exclusion_s)


def _rated_peak(
    values: NDArray[np.float64], lags: NDArray[np.int64], rate_hz: float, exclusion_s: float
) -> Delay:
    """The highest value of a correlation over ``lags`` (samples), refined and rated."""
    best = int(np.argmax(values))
    peak = float(values[best])
    far = np.abs(lags - lags[best]) > exclusion_s * rate_hz
    second = float(values[far].max()) if far.any() else 0.0
    confidence = min(max(1.0 - max(second, 0.0) / peak, 0.0), 1.0) if peak > 0 else 0.0
    lag = lags[best] + _parabolic_vertex(values, best)
    return Delay(float(lag / rate_hz), confidence, peak, second)


def _onsets_only(envelope: NDArray[np.float64], rate_hz: float) -> NDArray[np.float64]:
    width = max(round(0.05 * rate_hz) | 1, 3)
    baseline = scipy.ndimage.uniform_filter1d(envelope, width, mode="nearest")
    return np.maximum(envelope - baseline, 0.0)


def _parabolic_vertex(values: NDArray[np.float64], i: int) -> float:
    """Offset in (-0.5, 0.5) of the vertex of the parabola through ``values[i-1 : i+2]``."""
    if i == 0 or i == len(values) - 1:
        return 0.0
    left, centre, right = values[i - 1], values[i], values[i + 1]
    curvature = left - 2 * centre + right
    if curvature >= 0:
        return 0.0
    return float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5))


# --------------------------------------------------------------------------------------------
# Onsets and their pitches


def detect_onsets(
    envelope: ArrayLike,
    *,
    rate_hz: float = ENVELOPE_RATE_HZ,
    min_gap_s: float = 0.03,
    threshold: float = 0.1,
) -> AudioOnsets:
    """Note onsets: the peaks of an onset envelope that stand out from their surroundings.

    Parameters
    ----------
    envelope
        ``(m,)`` onset envelope (:func:`onset_envelope`), sample ``k`` at ``k / rate_hz`` s.
    rate_hz
        Its sample rate (Hz).
    min_gap_s
        Peaks closer than this (s) count as one (the higher); chords are one onset.
    threshold
        A peak must rise above its local baseline (running median over 0.2 s) by this share of
        the track's strong peaks (99th percentile of the rises) and by 5 times the rises'
        typical noise (their median absolute deviation).

    Returns
    -------
    AudioOnsets
        Times refined between samples (parabola) and corrected for the envelope's own latency
        on an impulsive onset; no pitches yet (one column of -1).
    """
    env = np.asarray(envelope, dtype=np.float64).ravel()
    if len(env) < 3:
        return _no_onsets()
    width = max(round(0.2 * rate_hz) | 1, 3)
    rise = env - scipy.ndimage.median_filter(env, size=width, mode="nearest")
    noise = 1.4826 * float(np.median(np.abs(rise - np.median(rise))))
    level = max(threshold * float(np.percentile(rise, 99)), 5 * noise, 1e-9)
    gap = max(round(min_gap_s * rate_hz), 1)
    local_max = scipy.ndimage.maximum_filter1d(rise, 2 * gap + 1, mode="nearest")
    peaks = np.flatnonzero((rise == local_max) & (rise > level))
    peaks = _first_of_plateaus(peaks, gap)
    offsets = np.array([_parabolic_vertex(env, int(i)) for i in peaks])
    times = (peaks + offsets) / rate_hz - _envelope_latency_s()
    return AudioOnsets(times, rise[peaks], np.full((len(peaks), 1), -1, np.int16))


def _first_of_plateaus(peaks: NDArray[np.int64], gap: int) -> NDArray[np.int64]:
    """Keep one peak of each run of equal maxima closer than ``gap`` samples."""
    if len(peaks) == 0:
        return peaks
    keep = np.concatenate([[True], np.diff(peaks) > gap])
    return peaks[keep]


def refine_onset_times(
    samples: ArrayLike,
    rate: int,
    onsets: AudioOnsets,
    *,
    search_s: tuple[float, float] = (-0.006, 0.002),
) -> AudioOnsets:
    """Onset times to a fraction of a millisecond: where the high-frequency energy jumps.

    Parameters
    ----------
    samples
        ``(n,)`` mono audio.
    rate
        Sample rate (Hz).
    onsets
        Onsets found on the envelope (:func:`detect_onsets`).
    search_s
        The window (s) around each onset that is searched.

    Returns
    -------
    AudioOnsets
        The same onsets, each moved to the sample ``i`` of its window that maximises
        ``log(E[i, i + 0.5 ms) / E[i - 2 ms, i))``, the mean energies of the audio high-passed
        at :data:`REFINE_HIGHPASS_HZ` (causally, so no energy leaks before an onset): the
        start of a hammer's broadband thump. Among values within 0.1 of the maximum the last
        is taken (a lone click gives a plateau as wide as the short window).

    Notes
    -----
    The envelope's own peak lags a piano-like onset by 1-2 ms, depending on the attack; this
    finds the start within about 0.1 ms on the synthetic piano (docs/sync.md).
    """
    x = np.asarray(samples, dtype=np.float64).ravel()
    sos = scipy.signal.butter(4, REFINE_HIGHPASS_HZ, "highpass", fs=rate, output="sos")
    short = max(round(0.0005 * rate), 1)
    long = max(round(0.002 * rate), 1)
    warm_up = round(0.01 * rate)
    lo_s, hi_s = round(search_s[0] * rate), round(search_s[1] * rate)
    times = onsets.time_s.copy()
    for k, t in enumerate(onsets.time_s):
        centre = round(t * rate)
        first = max(centre + lo_s, long)
        last = min(centre + hi_s, len(x) - short)
        if last <= first:
            continue
        start = max(first - long - warm_up, 0)
        y = scipy.signal.sosfilt(sos, x[start : last + short])
        energy = np.concatenate([[0.0], np.cumsum(y * y)])
        i = np.arange(first, last + 1) - start
        after = (energy[i + short] - energy[i]) / short
        before = (energy[i] - energy[i - long]) / long
        floor = 1e-20 + 1e-9 * float(np.max(after, initial=0.0))
        ratio = np.log(after + floor) - np.log(before + floor)
        best = np.flatnonzero(ratio >= ratio.max() - 0.1)[-1]
        times[k] = (i[best] + start) / rate
    return AudioOnsets(times, onsets.strength, onsets.pitches)


@lru_cache(maxsize=1)
def _envelope_latency_s() -> float:
    """How early (s, negative: late) the envelope peaks for a click: measured on an impulse."""
    rate = 48000
    samples = np.zeros(rate)
    click = rate // 2
    samples[click] = 1.0
    env = onset_envelope(samples, rate).astype(np.float64)
    i = int(np.argmax(env))
    return (i + _parabolic_vertex(env, i)) / ENVELOPE_RATE_HZ - click / rate


def estimate_pitches(
    samples: ArrayLike,
    rate: int,
    onset_s: ArrayLike,
    *,
    max_pitches: int = 3,
    window_s: float = 0.085,
    min_salience: float = 0.3,
) -> NDArray[np.int16]:
    """The pitches that start at each onset, from the spectral energy that appears there.

    Parameters
    ----------
    samples
        ``(n,)`` mono audio.
    rate
        Sample rate (Hz).
    onset_s
        ``(k,)`` onset times (s) in the audio.
    max_pitches
        Pitches estimated per onset at most (a chord gives several).
    window_s
        Length (s) of the spectra taken just after and just before each onset.
    min_salience
        A further pitch is kept when its salience is at least this share of the first one's.

    Returns
    -------
    numpy.ndarray
        ``(k, max_pitches)`` int16 MIDI pitches 21..108, strongest first, -1 where fewer.

    Notes
    -----
    The magnitude spectrum of the window before the onset is taken off the one after it (what is
    left is what the onset added); each pitch's salience is the sum over 8 harmonics of the
    largest of those magnitudes within half a semitone of ``h f0``, weighted ``1 / h``. After each
    pick, the picked pitch's harmonics are cleared. Chords, octave and fifth confusions make this
    approximate; the MIDI matching only needs it right often.
    """
    x = np.asarray(samples, dtype=np.float64).ravel()
    times = np.asarray(onset_s, dtype=np.float64).ravel()
    size = 1 << math.ceil(math.log2(window_s * rate))
    fft_size = 4 * size
    layout = _harmonic_layout(rate, fft_size)
    window = np.hanning(size)
    result = np.full((len(times), max_pitches), -1, np.int16)
    guard = round(0.002 * rate)
    for i, t in enumerate(times):
        centre = round(t * rate)
        after = _segment(x, centre + guard, size) * window
        before = _segment(x, centre - guard - size, size) * window
        new = np.maximum(
            np.abs(scipy.fft.rfft(after, fft_size)) - np.abs(scipy.fft.rfft(before, fft_size)), 0
        )
        result[i] = _pick_pitches(new, layout, max_pitches, min_salience)
    return result


def _segment(x: NDArray[np.float64], start: int, size: int) -> NDArray[np.float64]:
    """``x[start : start + size]``, zero outside the signal."""
    out = np.zeros(size)
    lo, hi = max(start, 0), min(start + size, len(x))
    if hi > lo:
        out[lo - start : hi - start] = x[lo:hi]
    return out


@dataclass(frozen=True)
class _HarmonicLayout:
    """Where each pitch's harmonics fall in a spectrum of a given size."""

    cell_starts: NDArray[np.int64]  # (c,) first bin of each quarter-semitone cell, increasing
    cells: NDArray[np.int64]  # (P, H, 4) cell indices of each harmonic's +-half-semitone band
    valid: NDArray[np.bool_]  # (P, H) harmonic below the cut-off
    weights: NDArray[np.float64]  # (H,) 1 / h
    pitches: NDArray[np.int64]  # (P,)


@lru_cache(maxsize=8)
def _harmonic_layout(rate: int, fft_size: int) -> _HarmonicLayout:
    pitches = np.arange(_PITCH_RANGE[0], _PITCH_RANGE[1] + 1)
    harmonics = np.arange(1, _HARMONICS + 1)
    bin_hz = rate / fft_size
    top_hz = min(0.45 * rate, 12_000.0)
    # Quarter-semitone cells on a log-frequency axis from below A0 to the cut-off.
    low = 12 * math.log2(20.0 / 440.0) + 69
    high = 12 * math.log2(top_hz / 440.0) + 69
    edges_pitch = np.arange(low, high, 0.25)
    edges_bin = np.round(440.0 * 2 ** ((edges_pitch - 69) / 12) / bin_hz).astype(np.int64)
    centre = pitches[:, None] + 12 * np.log2(harmonics)[None, :]  # (P, H) in semitones
    first = np.floor((centre - 0.5 - low) / 0.25).astype(np.int64)
    cells = first[:, :, None] + np.arange(4)[None, None, :]
    valid = (cells[..., -1] < len(edges_bin) - 1) & (cells[..., 0] >= 0)
    cells = np.clip(cells, 0, len(edges_bin) - 2)
    return _HarmonicLayout(edges_bin, cells, valid, 1.0 / harmonics, pitches)


def _pick_pitches(
    spectrum: NDArray[np.float64], layout: _HarmonicLayout, count: int, min_salience: float
) -> NDArray[np.int16]:
    starts = np.minimum(layout.cell_starts, len(spectrum) - 1)
    cell_max = np.maximum.reduceat(spectrum, starts)[: len(starts) - 1]
    picked = np.full(count, -1, np.int16)
    first = 0.0
    for k in range(count):
        bands = cell_max[layout.cells].max(axis=2) * layout.valid  # (P, H)
        salience = bands @ layout.weights
        best = int(np.argmax(salience))
        if salience[best] <= 0 or (k and salience[best] < min_salience * first):
            break
        first = first or float(salience[best])
        picked[k] = layout.pitches[best]
        cell_max[layout.cells[best][layout.valid[best]].ravel()] = 0.0
    return picked


# --------------------------------------------------------------------------------------------
# results/sync.json


def write_sync_result(session_root: str | os.PathLike[str], result: SyncResult) -> Path:
    """Write ``results/sync.json`` atomically (creating ``results/``); returns the file."""
    path = results_file(Path(session_root), SYNC_FILE)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(result.to_json_dict(), allow_nan=False, separators=(",", ":"))
    atomic_write_text(path, text + "\n")
    return path


def read_sync_result(session_root: str | os.PathLike[str]) -> SyncResult:
    """Read ``results/sync.json`` back.

    Raises
    ------
    InputError
        Naming the file when it is missing, not JSON, or not a sync result this program reads.
    """
    path = results_file(Path(session_root), SYNC_FILE)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, "no sync result (run the sync stage)") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(path, f"cannot be read ({error})") from None
    data = json_limits.loads(text, path)
    try:
        return _result_from_json(data)
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise InputError(path, f"is not a sync result this program reads ({error})") from None


def _camera_to_json(camera: CameraSync) -> dict[str, Any]:
    onsets = camera.onsets
    return {
        "offset_frames": camera.offset_frames,
        "confidence": camera.confidence,
        "method": str(camera.method),
        "reason": camera.reason,
        "lag_s": camera.lag_s,
        "acoustic_delay_s": camera.acoustic_delay_s,
        "onsets_matched": camera.onsets_matched,
        "envelope_rate_hz": camera.envelope_rate_hz,
        "envelope": _rounded(camera.envelope, 4),
        "onset_times_s": [round(float(t), 5) for t in onsets.time_s],
        "onset_strength": _rounded(onsets.strength, 4),
        "onset_pitches": [[int(p) for p in row if p >= 0] for row in onsets.pitches],
        "estimates": [
            {
                "source": str(e.source),
                "offset_frames": _finite_or_none(e.offset_frames),
                "confidence": e.confidence,
                "trusted": e.trusted,
                "detail": e.detail,
            }
            for e in camera.estimates
        ],
    }


def _midi_to_json(midi: MidiSync) -> dict[str, Any]:
    data = asdict(midi)
    data["cameras"] = list(midi.cameras)
    data["residual_ms"] = _finite_or_none(midi.residual_ms)
    data["per_camera_s"] = {k: _finite_or_none(v) for k, v in midi.per_camera_s.items()}
    return data


def _rounded(values: NDArray, digits: int) -> list[float]:
    """Values with ``digits`` significant digits (JSON stays small)."""
    out = []
    for v in np.asarray(values, dtype=np.float64):
        out.append(float(f"{v:.{digits}g}") if math.isfinite(v) else 0.0)
    return out


def _finite_or_none(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _result_from_json(data: dict[str, Any]) -> SyncResult:
    if data.get("format") != FORMAT:
        raise ValueError(f'format is not "{FORMAT}"')
    if not isinstance(data.get("version"), int) or data["version"] > VERSION:
        raise ValueError(f"version {data.get('version')!r} is newer than {VERSION}")
    cameras = {name: _camera_from_json(c) for name, c in data["cameras"].items()}
    midi_data = dict(data["midi"])
    midi_data["cameras"] = tuple(midi_data.get("cameras", ()))
    midi_data["residual_ms"] = midi_data.get("residual_ms")
    midi_data["per_camera_s"] = {
        k: math.nan if v is None else float(v) for k, v in midi_data.get("per_camera_s", {}).items()
    }
    midi = MidiSync(**midi_data)
    return SyncResult(float(data["fps"]), str(data["reference"]), cameras, midi)


def _camera_from_json(data: dict[str, Any]) -> CameraSync:
    rows: Sequence[Sequence[int]] = data.get("onset_pitches", [])
    width = max([len(r) for r in rows] + [1])
    pitches = np.full((len(rows), width), -1, np.int16)
    for i, row in enumerate(rows):
        pitches[i, : len(row)] = row
    onsets = AudioOnsets(
        np.asarray(data.get("onset_times_s", []), dtype=np.float64),
        np.asarray(data.get("onset_strength", [0.0] * len(rows)), dtype=np.float64),
        pitches,
    )
    return CameraSync(
        offset_frames=float(data["offset_frames"]),
        confidence=float(data["confidence"]),
        method=str(data["method"]),
        reason=str(data.get("reason", "")),
        lag_s=None if data.get("lag_s") is None else float(data["lag_s"]),
        acoustic_delay_s=float(data.get("acoustic_delay_s", 0.0)),
        onsets_matched=int(data.get("onsets_matched", 0)),
        envelope=np.asarray(data.get("envelope", []), dtype=np.float32),
        envelope_rate_hz=float(data.get("envelope_rate_hz", DIAGNOSTIC_RATE_HZ)),
        onsets=onsets,
        estimates=tuple(
            OffsetEstimate(
                Method(e["source"]),
                None if e.get("offset_frames") is None else float(e["offset_frames"]),
                float(e.get("confidence", 0.0)),
                bool(e.get("trusted", False)),
                str(e.get("detail", "")),
            )
            for e in data.get("estimates", [])
        ),
    )
