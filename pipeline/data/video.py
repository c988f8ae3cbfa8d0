"""Video and audio files: H.264 + AAC in MP4, written and read with PyAV.

The synthetic capture generator writes one MP4 per camera with :class:`VideoWriter`, frame by
frame (memory stays bounded whatever the length or size). The reconstruction pipeline reads each
camera's audio track for sync and checks frame counts with :func:`probe_video`; the application
scrubs with :class:`VideoReader`, frame-accurately, off the GUI thread.

Choices, and why (docs/video.md says more):

- Frame ``i`` carries presentation time ``i / fps`` exactly: 59.94 fps is the rational
  60000/1001, and the MP4 track's time base is 1/60000, so frame ``i`` has pts ``1001 * i``.
- No B-frames: decode order equals display order, the decoder returns each frame as soon as it
  is fed, and a seek by pts lands on the keyframe at or before the frame we want.
- A keyframe every ``gop`` frames (30 by default, half a second at 59.94 fps): a random access
  decodes at most ``gop`` frames. Smaller is faster to seek and larger on disk.
- ``+faststart``: the index (moov atom) goes at the front of the file. A file cut short still
  opens, and the reader compares the packets present with the index to refuse it with a clear
  message. Without faststart the index is written last and a cut file does not open at all.
- AAC: the encoder's 1024 priming samples are skipped by the demuxer through the MP4 edit list,
  so decoded sample ``k`` is written sample ``k`` (measured: no offset at all). The movie time
  scale is chosen so that the edit list holds the exact number of samples, and
  :meth:`VideoReader.audio` returns exactly what was written, without the encoder's padding.
"""

from __future__ import annotations

import contextlib
import math
import operator
import os
import threading
from bisect import bisect_right
from collections import deque
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType

import av
import numpy as np

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError

#: Frames between keyframes unless asked otherwise (0.5 s at 59.94 fps).
DEFAULT_GOP = 30
#: x264 preset: 'veryfast' compresses well enough for synthetic footage at several hundred fps.
DEFAULT_PRESET = "veryfast"
#: x264 constant rate factor: 23 is x264's own default (lower is better and bigger).
DEFAULT_CRF = 23
#: AAC bit rate per channel (bits per second).
AUDIO_BITRATE_PER_CHANNEL = 128_000

_NTSC_TOLERANCE = 1e-3


def frame_rate_fraction(fps: float | Fraction) -> Fraction:
    """The exact frame rate that ``fps`` stands for.

    Parameters
    ----------
    fps
        Frames per second. Values within 0.001 of an NTSC rate ``k * 1000 / 1001`` (23.976,
        29.97, 59.94, ...) become that rational; integers stay integers; anything else is
        approximated with a denominator of at most 1001.

    Returns
    -------
    Fraction
        Frames per second.
    """
    if isinstance(fps, Fraction):
        rate = fps
    else:
        value = float(fps)
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"frame rate must be a positive number, got {fps!r}")
        nominal = round(value * 1.001)
        if abs(value - round(value)) < 1e-9:
            rate = Fraction(round(value))
        elif nominal >= 1 and abs(value - nominal * 1000 / 1001) < _NTSC_TOLERANCE:
            rate = Fraction(nominal * 1000, 1001)
        else:
            rate = Fraction(value).limit_denominator(1001)
    if rate <= 0:
        raise ValueError(f"frame rate must be positive, got {fps!r}")
    return rate


@dataclass(frozen=True)
class VideoInfo:
    """What :func:`probe_video` finds in a video file.

    Attributes
    ----------
    frame_count
        Number of video frames (from the file's index, checked against its size).
    frame_rate
        Frames per second, exact.
    size
        ``(width, height)`` in pixels.
    has_audio
        Whether the file has an audio stream.
    audio_rate
        Audio sample rate (Hz), ``None`` without audio.
    audio_channels
        Number of audio channels, 0 without audio.
    """

    frame_count: int
    frame_rate: Fraction
    size: tuple[int, int]
    has_audio: bool
    audio_rate: int | None
    audio_channels: int

    @property
    def fps(self) -> float:
        """Frames per second as a float."""
        return float(self.frame_rate)

    @property
    def duration_s(self) -> float:
        """Duration of the video stream (s): ``frame_count / fps``."""
        return float(self.frame_count / self.frame_rate)


# --------------------------------------------------------------------------------------------
# Writing


class VideoWriter:
    """Write an MP4 (H.264 yuv420p + optional AAC) atomically, one frame at a time.

    Parameters
    ----------
    path
        The file to create or replace. It appears only when :meth:`close` succeeds; an exception
        inside the ``with`` block leaves no file (and the previous one, if any, untouched).
    fps
        Frames per second; 59.94 is stored as exactly 60000/1001 (:func:`frame_rate_fraction`).
    size
        ``(width, height)`` in pixels; both must be even (yuv420p halves the colour planes).
    audio_rate
        Audio sample rate (Hz), or ``None`` for a file without audio.
    audio_channels
        1 (mono) or 2 (stereo).
    crf
        x264 constant rate factor, 0 (lossless) to 51; 23 is a good default.
    preset
        x264 speed preset ('ultrafast' ... 'veryslow').
    gop
        Frames between keyframes: the most a random access has to decode.
    faststart
        Put the MP4 index at the front of the file (see the module's notes).

    Notes
    -----
    Audio given with :meth:`write_audio` is buffered and encoded just ahead of the video as the
    frames come, so the two streams interleave in the file. Give the whole track (or its first
    chunk) before the first frame for the best interleaving; audio given after the frames is
    still written correctly, only stored after them.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        fps: float | Fraction,
        size: tuple[int, int],
        *,
        audio_rate: int | None = 48000,
        audio_channels: int = 1,
        crf: int = DEFAULT_CRF,
        preset: str = DEFAULT_PRESET,
        gop: int = DEFAULT_GOP,
        faststart: bool = True,
    ) -> None:
        self.path = Path(path)
        self.frame_rate = frame_rate_fraction(fps)
        self.size = _check_size(size)
        self.audio_rate, self.audio_channels = _check_audio(audio_rate, audio_channels)
        if not 0 <= int(crf) <= 51:
            raise ValueError(f"crf must be in 0..51, got {crf}")
        if int(gop) < 1:
            raise ValueError(f"gop must be at least 1 frame, got {gop}")
        self.frames_written = 0
        self.samples_written = 0
        self._closed = False
        self._pending = _SampleQueue(self.audio_channels)
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_path(self.path))
        try:
            self._container = av.open(
                str(tmp), "w", format="mp4", options=self._muxer_options(faststart)
            )
            self._stack.callback(self._container.close)
            self._video = self._add_video_stream(int(crf), preset, int(gop))
            self._audio = self._add_audio_stream() if self.audio_rate else None
        except BaseException as error:
            self._stack.__exit__(type(error), error, error.__traceback__)
            raise

    # -- set-up ------------------------------------------------------------------------------

    def _muxer_options(self, faststart: bool) -> dict[str, str]:
        options = {"movflags": "+faststart"} if faststart else {}
        if self.audio_rate:
            # The edit list that trims the AAC priming and padding is written in the movie time
            # scale (1/1000 s by default): make it a multiple of both the sample rate and the
            # frame rate's numerator so that both tracks' durations are exact in it.
            timescale = math.lcm(self.audio_rate, self.frame_rate.numerator)
            options["movie_timescale"] = str(timescale)
        return options

    def _add_video_stream(self, crf: int, preset: str, gop: int) -> av.VideoStream:
        stream = self._container.add_stream("libx264", rate=self.frame_rate)
        stream.width, stream.height = self.size
        stream.pix_fmt = "yuv420p"
        stream.time_base = 1 / self.frame_rate
        stream.codec_context.time_base = 1 / self.frame_rate
        stream.codec_context.gop_size = gop
        # bf=0: no B-frames (see the module's notes); keyint_min=gop keeps the spacing regular
        # (scene cuts may still add keyframes, which only helps seeking).
        stream.options = {"preset": preset, "crf": str(crf), "bf": "0", "keyint_min": str(gop)}
        return stream

    def _add_audio_stream(self) -> av.AudioStream:
        layout = "mono" if self.audio_channels == 1 else "stereo"
        stream = self._container.add_stream("aac", rate=self.audio_rate, layout=layout)
        stream.bit_rate = AUDIO_BITRATE_PER_CHANNEL * self.audio_channels
        return stream

    # -- writing -----------------------------------------------------------------------------

    def write_frame(self, rgb: np.ndarray) -> None:
        """Append one frame.

        Parameters
        ----------
        rgb
            ``(H, W, 3)`` uint8 RGB image of the writer's size.
        """
        self._check_open()
        rgb = np.asarray(rgb)
        width, height = self.size
        if rgb.shape != (height, width, 3) or rgb.dtype != np.uint8:
            raise ValueError(
                f"frame must be ({height}, {width}, 3) uint8, got {rgb.shape} {rgb.dtype}"
            )
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = self.frames_written
        self._mux(self._video.encode(frame))
        self.frames_written += 1
        self._pump_audio(final=False)

    def write_audio(self, samples: np.ndarray) -> None:
        """Append audio samples; call once with the whole track or several times with chunks.

        Parameters
        ----------
        samples
            ``(n,)`` or ``(n, channels)`` float in [-1, 1] (values beyond are clipped). A
            ``(n,)`` array on a stereo writer goes to both channels.
        """
        self._check_open()
        if self._audio is None:
            raise ValueError("this writer has no audio stream (audio_rate=None)")
        samples = np.asarray(samples, dtype=np.float32)
        if samples.ndim == 1:
            samples = samples[:, None]
        if samples.ndim != 2 or samples.shape[1] not in (1, self.audio_channels):
            raise ValueError(
                f"audio must be (n,) or (n, {self.audio_channels}), got {samples.shape}"
            )
        if not np.all(np.isfinite(samples)):
            raise ValueError("audio samples must be finite")
        # Planar (channels, n): what the AAC encoder takes.
        planar = np.broadcast_to(samples.T, (self.audio_channels, samples.shape[0]))
        self._pending.push(np.clip(planar, -1.0, 1.0).astype(np.float32))
        self._pump_audio(final=False)

    def _pump_audio(self, *, final: bool) -> None:
        # Encode the pending audio up to one frame ahead of the video written so far (or all of
        # it at the end) in whole AAC frames; a shorter frame is allowed only as the last one.
        if self._audio is None:
            return
        frame_size = self._audio.codec_context.frame_size or 1024
        video_end_s = (self.frames_written + 1) / self.frame_rate
        horizon = math.inf if final else math.ceil(video_end_s * self.audio_rate)
        while self.samples_written < horizon:
            count = min(frame_size, len(self._pending))
            if count == 0 or (count < frame_size and not final):
                break
            self._encode_audio(self._pending.take(count))

    def _encode_audio(self, planar: np.ndarray) -> None:
        layout = "mono" if self.audio_channels == 1 else "stereo"
        frame = av.AudioFrame.from_ndarray(planar, format="fltp", layout=layout)
        frame.sample_rate = self.audio_rate
        frame.time_base = Fraction(1, self.audio_rate)
        frame.pts = self.samples_written
        self._mux(self._audio.encode(frame))
        self.samples_written += planar.shape[1]

    def _mux(self, packets: list[av.Packet]) -> None:
        for packet in packets:
            self._container.mux(packet)

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the writer is closed")

    # -- finishing ---------------------------------------------------------------------------

    def close(self) -> None:
        """Flush the encoders, finish the file and move it into place."""
        if self._closed:
            return
        try:
            if self.frames_written == 0:
                raise ValueError(f"{self.path}: no frame was written")
            self._mux(self._video.encode(None))
            if self._audio is not None:
                self._pump_audio(final=True)
                self._mux(self._audio.encode(None))
        except BaseException as error:
            self.abort(error)
            raise
        self._closed = True
        self._stack.close()  # closes the container (writes the index), then renames

    def abort(self, error: BaseException | None = None) -> None:
        """Give up: close everything and remove the temporary file; ``path`` is not touched."""
        if self._closed:
            return
        self._closed = True
        error = error if error is not None else RuntimeError("aborted")
        # The container's close may fail too when the encoder is what failed; the first error
        # is the one that matters.
        with contextlib.suppress(Exception):
            self._stack.__exit__(type(error), error, error.__traceback__)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
        else:
            self.abort(exc)


class _SampleQueue:
    """Planar float32 audio chunks waiting to be encoded, consumed from the front."""

    def __init__(self, channels: int) -> None:
        self._channels = channels
        self._chunks: deque[np.ndarray] = deque()
        self._offset = 0  # samples of the first chunk already taken
        self._length = 0

    def __len__(self) -> int:
        return self._length

    def push(self, planar: np.ndarray) -> None:
        if planar.shape[1]:
            self._chunks.append(planar)
            self._length += planar.shape[1]

    def take(self, count: int) -> np.ndarray:
        """Remove and return ``(channels, count)`` samples; ``count <= len(self)``."""
        parts = []
        while count > 0:
            chunk = self._chunks[0]
            part = chunk[:, self._offset : self._offset + count]
            parts.append(part)
            count -= part.shape[1]
            self._offset += part.shape[1]
            self._length -= part.shape[1]
            if self._offset == chunk.shape[1]:
                self._chunks.popleft()
                self._offset = 0
        out = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
        return np.ascontiguousarray(out)


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    width, height = (int(v) for v in size)
    if width <= 0 or height <= 0 or width % 2 or height % 2:
        raise ValueError(f"video size must be positive and even (yuv420p), got {width}x{height}")
    return width, height


def _check_audio(rate: int | None, channels: int) -> tuple[int | None, int]:
    if rate is None:
        return None, 0
    if int(rate) <= 0:
        raise ValueError(f"audio rate must be positive, got {rate}")
    if channels not in (1, 2):
        raise ValueError(f"audio_channels must be 1 or 2, got {channels}")
    return int(rate), int(channels)


# --------------------------------------------------------------------------------------------
# Reading


def probe_video(path: str | os.PathLike[str]) -> VideoInfo:
    """Read a video's facts cheaply, from its index, without decoding.

    The frame count comes from the container's index (the MP4 sample table: one entry per
    frame, exact) and every indexed packet must lie inside the file, so a file cut short is
    refused. Formats without an index are counted packet by packet.

    Raises
    ------
    InputError
        Missing, unreadable, without a video stream, without frames, or truncated.
    """
    path = Path(path)
    with _open_input(path) as container:
        video = _video_stream(path, container)
        audio = container.streams.audio[0] if container.streams.audio else None
        entries = [e for e in video.index_entries if not e.is_discard]
        if entries:
            count = len(entries)
            _check_index_inside_file(path, container)
        else:
            count = len(_scan_packets(path, container, video, audio).pts)
        if count == 0:
            raise InputError(path, "the video stream has no frames")
        return VideoInfo(
            frame_count=count,
            frame_rate=_stream_rate(path, video),
            size=(video.codec_context.width, video.codec_context.height),
            has_audio=audio is not None,
            audio_rate=None if audio is None else audio.codec_context.sample_rate,
            audio_channels=0 if audio is None else audio.codec_context.channels,
        )


class VideoReader:
    """Frame-accurate random access to a video, and its whole audio track.

    Parameters
    ----------
    path
        The video file. Opening reads every packet (without decoding it) to count the
        frames exactly and find the keyframes: about 10 ms for 20 s at 640x360.

    Notes
    -----
    One reader serves one thread at a time; calls from several threads are serialised by a lock,
    so a reader made on the GUI thread may be handed to a worker. Sequential access (``i``,
    ``i + 1``, ...) decodes forward without seeking; a jump seeks to the keyframe at or before
    the frame and decodes forward from there.

    Raises
    ------
    InputError
        Missing, unreadable, without a video stream, without frames, or truncated (fewer packets
        in the file than its index lists, or a packet cut short).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._container = _open_input(self.path)
        try:
            self._stream = _video_stream(self.path, self._container)
            self._init_index()
        except BaseException:
            self._container.close()
            raise
        self._decoder = None  # generator of decoded frames, positioned after self._last_pts
        self._last_pts: int | None = None
        self._last_rgb: np.ndarray | None = None

    def _init_index(self) -> None:
        stream = self._stream
        audio = self._container.streams.audio[0] if self._container.streams.audio else None
        scan = _scan_packets(self.path, self._container, stream, audio)
        expected = sum(1 for e in stream.index_entries if not e.is_discard)
        if expected and len(scan.pts) < expected:
            raise InputError(
                self.path,
                f"truncated: {len(scan.pts)} of {expected} video frames are in the file",
            )
        if not scan.pts:
            raise InputError(self.path, "the video stream has no frames")
        # Display order is pts order (the same as decode order for our files, which have no
        # B-frames, but not for every file).
        self._pts = np.array(sorted(scan.pts), dtype=np.int64)
        self._keyframes = sorted(scan.keyframe_pts) or [int(self._pts[0])]
        self.frame_count = len(self._pts)
        self.frame_rate = _stream_rate(self.path, stream)
        self.fps = float(self.frame_rate)
        self.size = (stream.codec_context.width, stream.codec_context.height)
        self.has_audio = audio is not None
        self.audio_rate = None if audio is None else audio.codec_context.sample_rate
        self._audio_channels = 0 if audio is None else audio.codec_context.channels
        self.duration_s = float(self.frame_count / self.frame_rate)

    @property
    def info(self) -> VideoInfo:
        """The same facts as :func:`probe_video` gives."""
        return VideoInfo(
            self.frame_count,
            self.frame_rate,
            self.size,
            self.has_audio,
            self.audio_rate,
            self._audio_channels,
        )

    def __len__(self) -> int:
        return self.frame_count

    # -- frames ------------------------------------------------------------------------------

    def frame(self, i: int) -> np.ndarray:
        """Decode frame ``i`` (0-based, display order).

        Returns
        -------
        numpy.ndarray
            ``(H, W, 3)`` uint8 RGB, a fresh array the caller may keep or modify.

        Raises
        ------
        IndexError
            ``i`` is not in ``0 .. frame_count - 1``.
        """
        i = operator.index(i)
        if not 0 <= i < self.frame_count:
            raise IndexError(
                f"frame {i} out of range: {self.path.name} has {self.frame_count} frames "
                f"(0..{self.frame_count - 1})"
            )
        with self._lock:
            if self._container is None:
                raise ValueError(f"{self.path}: the reader is closed")
            target = int(self._pts[i])
            if self._last_pts == target and self._last_rgb is not None:
                return self._last_rgb.copy()
            rgb = self._decode_to(target, i)
            self._last_rgb = rgb
            return rgb.copy()

    def _decode_to(self, target: int, index: int) -> np.ndarray:
        keyframe = self._keyframe_at_or_before(target)
        # Decode forward when that costs no more frames than a seek would: the last frame
        # decoded is at or after the frame just before the target's keyframe.
        forward = (
            self._last_pts is not None
            and self._index_of(keyframe) - 1 <= self._index_of(self._last_pts) < index
        )
        # Seek targets, best first: the frame's keyframe; if the demuxer lands past the frame
        # (possible in files with B-frames), an earlier keyframe; finally the very start.
        starts = [keyframe, self._keyframe_at_or_before(keyframe - 1), int(self._pts[0])]
        if forward:
            starts.insert(0, None)
        for start in dict.fromkeys(starts):
            if start is not None:
                self._seek(start)
            frame = self._decode_forward(target)
            if frame is not None:
                return frame.to_ndarray(format="rgb24")
        raise InputError(self.path, f"frame {index} (pts {target}) cannot be decoded")

    def _index_of(self, pts: int) -> int:
        return int(np.searchsorted(self._pts, pts))

    def _keyframe_at_or_before(self, pts: int) -> int:
        k = bisect_right(self._keyframes, pts) - 1
        return self._keyframes[max(k, 0)]

    def _seek(self, pts: int) -> None:
        self._container.seek(pts, backward=True, any_frame=False, stream=self._stream)
        self._decoder = self._container.decode(self._stream)
        self._last_pts = None

    def _decode_forward(self, target: int) -> av.VideoFrame | None:
        """Decode up to the frame with pts ``target``; ``None`` if it is passed or never comes."""
        if self._decoder is None:
            self._decoder = self._container.decode(self._stream)
        for frame in self._decoder:
            if frame.pts is None:
                continue
            self._last_pts = frame.pts
            if frame.pts >= target:
                # Past the target: the seek landed after it, or a frame failed to decode.
                return frame if frame.pts == target else None
        self._decoder = None  # end of the stream: the next request seeks
        self._last_pts = None
        return None

    # -- audio -------------------------------------------------------------------------------

    def audio(self, mono: bool = True) -> tuple[np.ndarray, int]:
        """Decode the whole audio track.

        Decoded sample ``k`` is the sample written at ``k`` (the AAC priming is removed), so
        sample ``k`` plays at ``k / rate`` s on the video's clock (frame ``i`` at ``i / fps``).

        Parameters
        ----------
        mono
            Average the channels into one.

        Returns
        -------
        samples
            ``(n,)`` float32 if ``mono``, else ``(n, channels)``.
        rate
            Sample rate (Hz).

        Raises
        ------
        InputError
            The file has no audio track, or it cannot be decoded.
        """
        return read_audio(self.path, mono=mono)

    # -- life --------------------------------------------------------------------------------

    def close(self) -> None:
        """Release the file; further :meth:`frame` calls raise."""
        with self._lock:
            if self._container is not None:
                self._decoder = None
                self._container.close()
                self._container = None
                self._last_rgb = None

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def read_audio(path: str | os.PathLike[str], *, mono: bool = True) -> tuple[np.ndarray, int]:
    """Decode the whole audio track of a video file (see :meth:`VideoReader.audio`)."""
    path = Path(path)
    with _open_input(path) as container:
        if not container.streams.audio:
            raise InputError(path, "has no audio track")
        stream = container.streams.audio[0]
        rate = stream.codec_context.sample_rate
        channels = max(stream.codec_context.channels, 1)
        # Whatever the decoder's sample format, convert to planar float32 (no rate change,
        # so no delay).
        resampler = av.AudioResampler(format="fltp", layout=stream.codec_context.layout, rate=rate)
        chunks = []
        try:
            for frame in container.decode(stream):
                chunks.extend(c.to_ndarray() for c in resampler.resample(frame))
            chunks.extend(c.to_ndarray() for c in resampler.resample(None))
        except av.FFmpegError as error:
            raise InputError(path, f"audio cannot be decoded ({_reason(error)})") from None
        planar = np.concatenate(chunks, axis=1) if chunks else np.zeros((channels, 0), np.float32)
        planar = _trim_to_duration(planar, stream)
    samples = planar.mean(axis=0) if mono else planar.T
    return np.ascontiguousarray(samples, dtype=np.float32), rate


def _trim_to_duration(planar: np.ndarray, stream: av.AudioStream) -> np.ndarray:
    # The decoder returns whole AAC frames, so up to 1023 samples of encoder padding follow the
    # track's end; the stream's duration (from the MP4 edit list) says where it really ends.
    if stream.duration is None or stream.time_base is None:
        return planar
    samples = round(stream.duration * stream.time_base * stream.codec_context.sample_rate)
    return planar[:, :samples] if 0 < samples < planar.shape[1] else planar


# --------------------------------------------------------------------------------------------
# Shared helpers


@dataclass
class _PacketScan:
    pts: list[int]
    keyframe_pts: list[int]


def _open_input(path: Path) -> av.container.InputContainer:
    """Open a media file for reading, turning every failure into an :class:`InputError`."""
    if not path.exists():
        raise InputError(path, "no such file")
    if path.is_dir():
        raise InputError(path, "is a folder, not a video file")
    try:
        return av.open(str(path), "r")
    except av.FFmpegError as error:
        raise InputError(path, f"not a readable video file ({_reason(error)})") from None
    except OSError as error:
        raise InputError(path, f"cannot be read ({error.strerror or error})") from None


def _video_stream(path: Path, container: av.container.InputContainer) -> av.VideoStream:
    if not container.streams.video:
        raise InputError(path, "has no video stream")
    stream = container.streams.video[0]
    if not stream.codec_context.width or not stream.codec_context.height:
        raise InputError(path, "the video stream has no picture size")
    return stream


def _stream_rate(path: Path, stream: av.VideoStream) -> Fraction:
    for rate in (stream.average_rate, stream.guessed_rate, stream.base_rate):
        if rate:
            return Fraction(rate)
    raise InputError(path, "the video stream has no frame rate")


def _scan_packets(
    path: Path,
    container: av.container.InputContainer,
    video: av.VideoStream,
    audio: av.AudioStream | None,
) -> _PacketScan:
    """Demux every packet (without decoding) and check that none is cut short."""
    scan = _PacketScan([], [])
    streams = [video] if audio is None else [video, audio]
    audio_count = 0
    try:
        for packet in container.demux(streams):
            if packet.size == 0 or packet.is_discard:
                continue  # the demuxer's end-of-stream marker, or an edit-list cut
            if packet.is_corrupt:
                raise InputError(path, "truncated or corrupt: a packet is cut short")
            if packet.stream.index != video.index:
                audio_count += 1
                continue
            if packet.pts is None:
                raise InputError(path, "a video packet has no timestamp")
            scan.pts.append(packet.pts)
            if packet.is_keyframe:
                scan.keyframe_pts.append(packet.pts)
    except av.FFmpegError as error:
        raise InputError(path, f"cannot be read to the end ({_reason(error)})") from None
    if audio is not None:
        expected = sum(1 for e in audio.index_entries if not e.is_discard)
        if expected and audio_count < expected:
            raise InputError(
                path, f"truncated: {audio_count} of {expected} audio packets are in the file"
            )
    return scan


def _check_index_inside_file(path: Path, container: av.container.InputContainer) -> None:
    size = path.stat().st_size
    for stream in container.streams:
        if stream.type not in ("video", "audio"):
            continue
        end = max((e.pos + e.size for e in stream.index_entries if e.pos >= 0), default=0)
        if end > size:
            raise InputError(
                path, f"truncated: the {stream.type} data ends at byte {end}, file has {size}"
            )


def _reason(error: BaseException) -> str:
    """One line saying why PyAV failed, without the file name it appends."""
    text = getattr(error, "strerror", None) or str(error)
    return " ".join(str(text).split())
