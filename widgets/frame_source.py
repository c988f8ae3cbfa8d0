"""Video frames for the camera views, decoded off the GUI thread.

:class:`FrameSource` serves the frames of several cameras' videos to the GUI. Each camera has
one worker thread with its own :class:`~pipeline.data.video.VideoReader`; the GUI thread asks with
:meth:`FrameSource.request` and receives :attr:`FrameSource.frameReady` on the GUI thread.

Behaviour, and why:

- **Newest request wins.** Each camera keeps at most one waiting request: a new one replaces
  the one the worker has not started yet, so dragging the timeline never builds a queue, and
  the frame that shows up last is the one asked for last (as SLEAP's loader thread does).
- **Cache hits answer at once.** Decoded frames are kept in a least-recently-used cache per
  camera, on the GUI thread. A request for a cached frame emits :attr:`~FrameSource.frameReady`
  *synchronously*, inside :meth:`~FrameSource.request`, so stepping back and forth over recent
  frames costs no round trip to a worker.
- **Prefetch when idle.** :meth:`~FrameSource.prefetch` hands a worker frames to decode into the
  cache (the next frames during playback), and every request fetches a few frames in the
  direction the requests move (``prefetch_around``; stepping back decodes the frames before
  the requested one on the way to it, with the one seek it needs anyway). Requests always go
  first: prefetching waits until no camera has a request waiting or being decoded, and uses
  one core fewer than the machine has, leaving one to the GUI thread. A new prefetch list
  replaces the previous.
- **No frame is an answer too.** A frame outside the video, of a camera without video, or of a
  video that cannot be read is answered with :attr:`~FrameSource.frameMissing`.
- **Errors are one line.** A video that cannot be opened (missing, truncated, not a video) or a
  frame that cannot be decoded is reported once through :attr:`~FrameSource.failed` with the
  reader's one-line message; nothing is raised to the GUI and no traceback is printed.

Threads: workers only decode and convert the frame to a :class:`QImage` (which is safe outside
the GUI thread); they hand results to a small relay object whose queued signals reach the
source on the GUI thread, where the cache lives and every public signal is emitted.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Protocol

import numpy as np
from PySide6.QtCore import QObject, Signal, Slot
from PySide6.QtGui import QImage

from pipeline.data.video import VideoReader

__all__ = [
    "DEFAULT_CACHE_FRAMES",
    "DEFAULT_CACHE_MB",
    "DEFAULT_PREFETCH_AROUND",
    "FrameReader",
    "FrameSource",
    "rgb_to_qimage",
]

#: Frames kept per camera: 1.5 s at 59.94 fps (83 MB per camera at 640x360, 4 bytes a pixel) ...
DEFAULT_CACHE_FRAMES = 90
#: ... but no more than this many megabytes per camera (32 frames at 1920x1080).
DEFAULT_CACHE_MB = 270
#: Frames prefetched after a request when moving forward, and before it when moving back.
DEFAULT_PREFETCH_AROUND = (8, 4)
#: A request at most this many frames before the previous one is a step back (not a jump).
STEP_BACK_FRAMES = 2
#: How long :meth:`FrameSource.close` waits for a worker that is decoding (s).
_JOIN_TIMEOUT_S = 5.0


class FrameReader(Protocol):
    """What the source needs of a video reader (:class:`~pipeline.data.video.VideoReader` is
    one)."""

    def __len__(self) -> int: ...

    def frame(self, i: int) -> np.ndarray: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------------------------
# Frames


def rgb_to_qimage(rgb: np.ndarray) -> QImage:
    """Convert an RGB frame to a :class:`QImage` that owns its pixels.

    Parameters
    ----------
    rgb
        ``(H, W, 3)`` uint8 RGB.

    Returns
    -------
    QImage
        ``Format_RGB32`` (what the raster paint engine draws without converting), independent
        of ``rgb``'s memory. Safe to call outside the GUI thread.
    """
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"frame must be (H, W, 3) uint8, got {rgb.shape}")
    height, width = rgb.shape[:2]
    view = QImage(rgb.data, width, height, 3 * width, QImage.Format.Format_RGB888)
    # convertToFormat copies into a new buffer, so the image outlives ``rgb``.
    return view.convertToFormat(QImage.Format.Format_RGB32)


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return text or type(error).__name__


class _Relay(QObject):
    """Carries results from the workers to the GUI thread (queued connections)."""

    opened = Signal(str, int)
    openFailed = Signal(str, str)
    decoded = Signal(str, int, QImage, bool)
    missing = Signal(str, int)
    frameFailed = Signal(str, int, str)


class _FrameCache:
    """A least-recently-used map of video frame -> image, for one camera (GUI thread only)."""

    def __init__(self, capacity: int, max_bytes: float) -> None:
        self.capacity = capacity
        self.max_bytes = max_bytes
        self._images: OrderedDict[int, QImage] = OrderedDict()
        self._bytes = 0

    def __len__(self) -> int:
        return len(self._images)

    def __contains__(self, frame: int) -> bool:
        return frame in self._images

    def peek(self, frame: int) -> QImage | None:
        return self._images.get(frame)

    def get(self, frame: int) -> QImage | None:
        image = self._images.get(frame)
        if image is not None:
            self._images.move_to_end(frame)
        return image

    def put(self, frame: int, image: QImage) -> None:
        if self.capacity <= 0:
            return
        old = self._images.pop(frame, None)
        if old is not None:
            self._bytes -= old.sizeInBytes()
        self._images[frame] = image
        self._bytes += image.sizeInBytes()
        while len(self._images) > 1 and (
            len(self._images) > self.capacity or self._bytes > self.max_bytes
        ):
            _, evicted = self._images.popitem(last=False)
            self._bytes -= evicted.sizeInBytes()

    def clear(self) -> None:
        self._images.clear()
        self._bytes = 0


class _Schedule:
    """What the workers of one source share: a condition to wait on, and counts of jobs.

    Prefetching waits until no camera has a request waiting or being decoded, so that filling
    one camera's cache never takes a core from another camera's request; and it runs on one
    core fewer than the machine has, so that the GUI thread can paint meanwhile.
    """

    def __init__(self) -> None:
        self.condition = threading.Condition()
        self.requests = 0  # requests waiting or being decoded, over all cameras
        self.prefetching = 0  # workers decoding a prefetched frame
        self.prefetch_slots = max(1, (os.cpu_count() or 2) - 1)


class _DecodeWorker(threading.Thread):
    """One camera's decoding thread: the newest request first, then prefetch, then sleep."""

    def __init__(
        self,
        camera: str,
        path: Path,
        reader_factory: Callable[[Path], FrameReader],
        relay: _Relay,
        schedule: _Schedule,
    ) -> None:
        super().__init__(name=f"FrameSource[{camera}]", daemon=True)
        self.camera = camera
        self.path = path
        self._reader_factory = reader_factory
        self._relay = relay
        self._schedule = schedule
        self._wakeup = schedule.condition
        self._wanted: int | None = None
        self._lead_in: tuple[int, ...] = ()  # frames to decode on the way to the request
        self._ahead: deque[int] = deque()
        self._stopping = False
        self.decoded_count = 0  # frames decoded so far (read on the GUI thread for figures)

    # -- called from the GUI thread ----------------------------------------------------------

    def want(self, frame: int | None, lead_in: Iterable[int] = ()) -> None:
        """Make ``frame`` the waiting request (replacing any not yet started); ``None`` drops it.

        ``lead_in``: frames to decode (into the cache) just before ``frame``, in order, while no
        newer request comes: frames just before a frame cost little more once seeking there.
        """
        with self._wakeup:
            self._schedule.requests += (frame is not None) - (self._wanted is not None)
            self._wanted = frame
            self._lead_in = tuple(lead_in) if frame is not None else ()
            self._wakeup.notify_all()

    def drop(self, frame: int) -> None:
        """Forget the waiting request if it is for ``frame`` (answered otherwise)."""
        with self._wakeup:
            if self._wanted == frame:
                self._wanted = None
                self._schedule.requests -= 1
                self._wakeup.notify_all()

    def set_ahead(self, frames: Iterable[int]) -> None:
        with self._wakeup:
            self._ahead = deque(frames)
            if self._ahead:
                self._wakeup.notify_all()

    def stop(self) -> None:
        with self._wakeup:
            self._stopping = True
            self._wakeup.notify_all()

    # -- the thread --------------------------------------------------------------------------

    def run(self) -> None:
        try:
            self._decode_until_stopped()
        except RuntimeError:
            # The relay was deleted with its owner (the application is going away without
            # stopping the source): there is nobody left to tell.
            return

    def _decode_until_stopped(self) -> None:
        reader = self._open()
        try:
            while (job := self._next_job()) is not None:
                frame, requested, lead_in = job
                try:
                    for early in lead_in:
                        if self._wanted is not None:  # a newer request: this one is stale
                            break
                        self._serve(reader, early, requested=False)
                    else:
                        self._serve(reader, frame, requested)
                finally:
                    self._done(requested)
        finally:
            if reader is not None:
                reader.close()

    def _open(self) -> FrameReader | None:
        try:
            reader = self._reader_factory(self.path)
        except Exception as error:  # any reader failure becomes one line, never a traceback
            self._relay.openFailed.emit(self.camera, _one_line(error))
            return None
        self._relay.opened.emit(self.camera, len(reader))
        return reader

    def _next_job(self) -> tuple[int, bool, tuple[int, ...]] | None:
        """Wait for work; ``(frame, requested, lead_in)``, or ``None`` when stopping."""
        with self._wakeup:
            while not (self._stopping or self._wanted is not None or self._may_prefetch()):
                self._wakeup.wait()
            if self._stopping:
                return None
            if self._wanted is not None:
                frame, self._wanted = self._wanted, None  # still counted until decoded
                return frame, True, self._lead_in
            self._schedule.prefetching += 1
            return self._ahead.popleft(), False, ()

    def _may_prefetch(self) -> bool:
        schedule = self._schedule
        return (
            bool(self._ahead)
            and schedule.requests == 0
            and schedule.prefetching < schedule.prefetch_slots
        )

    def _done(self, requested: bool) -> None:
        with self._wakeup:
            if requested:
                self._schedule.requests -= 1
            else:
                self._schedule.prefetching -= 1
            self._wakeup.notify_all()

    def _serve(self, reader: FrameReader | None, frame: int, requested: bool) -> None:
        if reader is None or not 0 <= frame < len(reader):
            if requested:
                self._relay.missing.emit(self.camera, frame)
            return
        try:
            image = rgb_to_qimage(reader.frame(frame))
        except Exception as error:  # a broken packet: report it, keep serving other frames
            self._relay.frameFailed.emit(self.camera, frame, _one_line(error))
            return
        self.decoded_count += 1
        self._relay.decoded.emit(self.camera, frame, image, requested)


class FrameSource(QObject):
    """Decodes the frames of each camera's video in its own thread, newest request first.

    Parameters
    ----------
    videos
        ``{camera: video path}``; a camera mapped to ``None`` has no video (its requests are
        answered with :attr:`frameMissing`). The order is kept (:attr:`cameras`).
    cache_frames
        Decoded frames kept per camera (least recently used go first); 0 keeps none.
    cache_mb
        At most this many megabytes of frames per camera, whatever ``cache_frames`` says.
    prefetch_around
        ``(after, before)``: each request also fetches, in the direction the requests move,
        the ``after`` frames that follow it (moving forward: prefetched, cheap, decoding goes
        on where it stopped) or the ``before`` frames that precede it (moving back: decoded on
        the way to a requested frame that is one or two frames back and not cached, with the
        one seek it needs anyway; prefetched after a jump back). Stepping back one frame
        costs a seek and a decode from the previous keyframe otherwise. An explicit
        :meth:`prefetch` after the request replaces the prefetched part.
    reader_factory
        Opens a video: ``reader_factory(path)`` returns a reader with ``len()``, ``frame(i) ->
        (H, W, 3) uint8 RGB`` and ``close()``. :class:`~pipeline.data.video.VideoReader` by default;
        it is called on the camera's worker thread and may raise (reported through
        :attr:`failed`).
    parent
        The Qt parent.

    Signals
    -------
    frameReady(str camera, int video_frame, QImage image)
        A requested frame (``Format_RGB32``). Emitted on the GUI thread: synchronously inside
        :meth:`request` for a cache hit, later for a frame a worker decodes.
    frameMissing(str camera, int video_frame)
        There is no such frame: outside the video, no video for the camera, or a video that
        cannot be read. Synchronous where that is known at request time.
    failed(str camera, str message)
        The camera's video cannot be opened, or a frame cannot be decoded: one line, once per
        distinct message.
    videoOpened(str camera, int frame_count)
        A worker opened the camera's video.

    Notes
    -----
    Call :meth:`close` when done (it stops and joins the workers); the source is also a
    context manager.
    """

    frameReady = Signal(str, int, QImage)
    frameMissing = Signal(str, int)
    failed = Signal(str, str)
    videoOpened = Signal(str, int)

    def __init__(
        self,
        videos: Mapping[str, str | os.PathLike[str] | None],
        *,
        cache_frames: int = DEFAULT_CACHE_FRAMES,
        cache_mb: float = DEFAULT_CACHE_MB,
        prefetch_around: tuple[int, int] = DEFAULT_PREFETCH_AROUND,
        reader_factory: Callable[[Path], FrameReader] = VideoReader,
        parent: QObject | None = None,
    ) -> None:
        super().__init__(parent)
        if cache_frames < 0:
            raise ValueError(f"cache_frames must be 0 or more, got {cache_frames}")
        after, before = (int(n) for n in prefetch_around)
        if after < 0 or before < 0:
            raise ValueError(f"prefetch_around must be two counts >= 0, got {prefetch_around}")
        self._around = (after, before)
        self._last_request: dict[str, int] = {}
        self._planned: dict[str, set[int]] = {}  # the last prefetch list of each camera
        self._cameras = tuple(videos)
        self._caches = {
            camera: _FrameCache(int(cache_frames), cache_mb * 1e6) for camera in self._cameras
        }
        self._frame_counts: dict[str, int] = {}
        self._unreadable: set[str] = set()
        self._reported: dict[str, set[str]] = {camera: set() for camera in self._cameras}
        self._outstanding: dict[str, int] = {}  # the request of each camera not answered yet
        self._closed = False
        # No parent: workers may still hold it for a moment while the source is deleted.
        self._relay = _Relay()
        self._relay.opened.connect(self._on_opened)
        self._relay.openFailed.connect(self._on_open_failed)
        self._relay.decoded.connect(self._on_decoded)
        self._relay.missing.connect(self._on_missing)
        self._relay.frameFailed.connect(self._on_frame_failed)
        self._workers: dict[str, _DecodeWorker] = {}
        schedule = _Schedule()
        for camera, path in videos.items():
            if path is not None:
                worker = _DecodeWorker(camera, Path(path), reader_factory, self._relay, schedule)
                self._workers[camera] = worker
                worker.start()

    # -- facts -------------------------------------------------------------------------------

    @property
    def cameras(self) -> tuple[str, ...]:
        """The cameras, in the order given."""
        return self._cameras

    def has_video(self, camera: str) -> bool:
        """Whether ``camera`` has a video that has not (yet) failed to open."""
        return camera in self._workers and camera not in self._unreadable

    def video_failed(self, camera: str) -> bool:
        """Whether ``camera``'s video could not be opened (reported through :attr:`failed`)."""
        return camera in self._unreadable

    def frame_count(self, camera: str) -> int | None:
        """Frames in ``camera``'s video; ``None`` without video or until its worker opened it."""
        return self._frame_counts.get(camera)

    def cached(self, camera: str, video_frame: int) -> QImage | None:
        """The cached image of a frame, or ``None`` (does not count as a use for the LRU order)."""
        return self._caches[camera].peek(int(video_frame))

    def cache_size(self, camera: str) -> int:
        """Frames of ``camera`` in the cache."""
        return len(self._caches[camera])

    def decoded_count(self, camera: str) -> int:
        """Frames ``camera``'s worker has decoded so far (requests and prefetch)."""
        worker = self._workers.get(camera)
        return 0 if worker is None else worker.decoded_count

    @property
    def is_closed(self) -> bool:
        return self._closed

    # -- asking for frames -------------------------------------------------------------------

    def request(self, camera: str, video_frame: int) -> bool:
        """Ask for frame ``video_frame`` of ``camera``'s video (newest request wins).

        Returns
        -------
        bool
            ``True`` when the answer was given synchronously (a cache hit emitted
            :attr:`frameReady`, or a known-missing frame emitted :attr:`frameMissing`);
            ``False`` when a worker will answer. Any request of the camera a worker has not
            started yet is dropped either way.
        """
        frame = int(video_frame)
        if camera not in self._caches:
            raise KeyError(f"unknown camera {camera!r}; cameras are {list(self._cameras)}")
        worker = self._workers.get(camera)
        if self._closed or worker is None or not self._inside(camera, frame):
            self._outstanding.pop(camera, None)
            if worker is not None:
                worker.want(None)
            self.frameMissing.emit(camera, frame)
            return True
        image = self._caches[camera].get(frame)
        lead_in = self._prefetch_around(camera, frame, cached=image is not None)
        if image is not None:
            self._outstanding.pop(camera, None)
            worker.want(None)
            self.frameReady.emit(camera, frame, image)
            return True
        self._outstanding[camera] = frame
        worker.want(frame, lead_in)
        return False

    def _prefetch_around(self, camera: str, frame: int, cached: bool) -> list[int]:
        """Plan the prefetch a request implies; returns the frames to decode on the way to it."""
        after, before = self._around
        previous = self._last_request.get(camera)
        self._last_request[camera] = frame
        if previous is None or frame >= previous:  # moving forward
            if after:
                self.prefetch(camera, range(frame + 1, frame + 1 + after))
            return []
        cache, planned = self._caches[camera], self._planned.get(camera, set())
        behind = [f for f in range(max(frame - before, 0), frame) if f not in cache]
        if not cached and previous - frame <= STEP_BACK_FRAMES:
            # Stepping back onto a frame not cached: decode the frames before it on the way
            # (one seek for all of them) rather than seeking again for each step back.
            self.prefetch(camera, [])
            return behind
        # Keep a backward plan under way (re-planning would seek again) until half of the
        # frames behind are neither cached nor planned.
        uncovered = sum(f not in planned for f in behind)
        if before and uncovered > before // 2:
            self.prefetch(camera, behind)
        return []

    def prefetch(self, camera: str, frames: Iterable[int]) -> None:
        """Decode ``frames`` of ``camera`` into the cache when its worker has nothing requested.

        Replaces the camera's previous prefetch list. Frames already cached or outside the video
        are skipped; prefetched frames are not announced (a later :meth:`request` finds them).
        """
        worker = self._workers.get(camera)
        if self._closed or worker is None or camera in self._unreadable:
            return
        cache = self._caches[camera]
        wanted = [f for f in map(int, frames) if f not in cache and self._inside(camera, f)]
        self._planned[camera] = set(wanted)
        worker.set_ahead(wanted)

    def clear_cache(self, camera: str | None = None) -> None:
        """Forget the decoded frames of ``camera`` (or of every camera)."""
        for name in self._cameras if camera is None else (camera,):
            self._caches[name].clear()

    def _inside(self, camera: str, frame: int) -> bool:
        if camera in self._unreadable or frame < 0:
            return False
        count = self._frame_counts.get(camera)
        return count is None or frame < count

    # -- life --------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop and join every worker and release the videos; later requests answer missing."""
        if self._closed:
            return
        self._closed = True
        for worker in self._workers.values():
            worker.stop()
        for worker in self._workers.values():
            worker.join(_JOIN_TIMEOUT_S)
        self.clear_cache()
        self._outstanding.clear()

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- results, on the GUI thread ----------------------------------------------------------

    @Slot(str, int)
    def _on_opened(self, camera: str, frame_count: int) -> None:
        self._frame_counts[camera] = frame_count
        outstanding = self._outstanding.get(camera)
        if outstanding is not None and outstanding >= frame_count:
            self._outstanding.pop(camera)
        if not self._closed:
            self.videoOpened.emit(camera, frame_count)

    @Slot(str, str)
    def _on_open_failed(self, camera: str, message: str) -> None:
        self._unreadable.add(camera)
        self._report(camera, message)

    @Slot(str, int, QImage, bool)
    def _on_decoded(self, camera: str, frame: int, image: QImage, requested: bool) -> None:
        if self._closed:
            return
        self._caches[camera].put(frame, image)
        answers = self._outstanding.get(camera) == frame
        if answers:
            self._outstanding.pop(camera)
            if not requested:  # a prefetched frame answers the request that came meanwhile
                self._workers[camera].drop(frame)
        if requested or answers:
            self.frameReady.emit(camera, frame, image)

    @Slot(str, int)
    def _on_missing(self, camera: str, frame: int) -> None:
        if self._closed:
            return
        if self._outstanding.get(camera) == frame:
            self._outstanding.pop(camera)
        self.frameMissing.emit(camera, frame)

    @Slot(str, int, str)
    def _on_frame_failed(self, camera: str, frame: int, message: str) -> None:
        self._report(camera, message)
        self._on_missing(camera, frame)

    def _report(self, camera: str, message: str) -> None:
        if self._closed or message in self._reported[camera]:
            return
        self._reported[camera].add(message)
        self.failed.emit(camera, message)
