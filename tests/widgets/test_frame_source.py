"""FrameSource: the right frame, newest request first, cache, missing frames, errors, close."""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from pipeline.data.video import VideoReader, VideoWriter
from widgets.frame_source import FrameSource, rgb_to_qimage

SIZE = (64, 48)
FRAMES = 30


def gray_level(frame: int) -> int:
    """The gray level of frame ``frame`` of the test video (8 apart: unambiguous after H.264)."""
    return 4 + 8 * frame


def write_gray_video(path, frames: int = FRAMES, size=SIZE):
    width, height = size
    with VideoWriter(path, 30, size, audio_rate=None, gop=10) as writer:
        for i in range(frames):
            writer.write_frame(np.full((height, width, 3), gray_level(i), np.uint8))
    return path


def frame_of(image) -> int:
    """Which test frame an image shows, from its gray level."""
    return round((image.pixelColor(SIZE[0] // 2, SIZE[1] // 2).red() - 4) / 8)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return write_gray_video(tmp_path_factory.mktemp("video") / "cam.mp4")


@pytest.fixture
def make_source(qtbot):
    """Makes sources and checks, after the test, that closing them left no worker running."""
    made = []

    def make(*args, **kwargs) -> FrameSource:
        source = FrameSource(*args, **kwargs)
        made.append(source)
        return source

    yield make
    for source in made:
        source.close()
    leaked = [t.name for t in threading.enumerate() if t.name.startswith("FrameSource[")]
    assert leaked == []


class Recorder:
    """Collects a source's signals in order."""

    def __init__(self, source: FrameSource) -> None:
        self.ready: list[tuple[str, int, int]] = []
        self.missing: list[tuple[str, int]] = []
        self.failed: list[tuple[str, str]] = []
        source.frameReady.connect(lambda c, f, image: self.ready.append((c, f, frame_of(image))))
        source.frameMissing.connect(lambda c, f: self.missing.append((c, f)))
        source.failed.connect(lambda c, message: self.failed.append((c, message)))


def test_a_request_delivers_that_frame_on_the_gui_thread(qtbot, make_source, video):
    source = make_source({"cam": video})
    threads = []
    source.frameReady.connect(lambda *args: threads.append(threading.current_thread()))
    for frame in (17, 3, 29):
        with qtbot.waitSignal(source.frameReady, timeout=5000) as blocker:
            assert source.request("cam", frame) is False
        camera, delivered, image = blocker.args
        assert (camera, delivered) == ("cam", frame)
        assert (image.width(), image.height()) == SIZE
        assert abs(image.pixelColor(5, 5).red() - gray_level(frame)) <= 3
    assert threads == [threading.main_thread()] * 3
    assert source.frame_count("cam") == FRAMES


class GatedReader:
    """A real reader whose first decode waits until the test opens the gate."""

    def __init__(self, path) -> None:
        self.reader = VideoReader(path)
        self.decoded: list[int] = []
        self.entered = threading.Event()
        self.gate = threading.Event()

    def __len__(self) -> int:
        return len(self.reader)

    def frame(self, i: int) -> np.ndarray:
        self.entered.set()
        self.gate.wait(10)
        self.decoded.append(i)
        return self.reader.frame(i)

    def close(self) -> None:
        self.reader.close()


def test_the_newest_request_wins_and_nothing_queues(qtbot, make_source, video):
    readers = []

    def factory(path):
        readers.append(GatedReader(path))
        return readers[-1]

    source = make_source({"cam": video}, prefetch_around=(0, 0), reader_factory=factory)
    got = Recorder(source)
    source.request("cam", 0)
    qtbot.waitUntil(lambda: bool(readers) and readers[0].entered.is_set(), timeout=5000)
    for frame in range(1, FRAMES):  # the worker is busy with frame 0 meanwhile
        source.request("cam", frame)
    with qtbot.waitSignal(
        source.frameReady, timeout=5000, check_params_cb=lambda c, f, image: f == FRAMES - 1
    ):
        readers[0].gate.set()
    assert readers[0].decoded == [0, FRAMES - 1]
    assert got.ready == [("cam", 0, 0), ("cam", FRAMES - 1, FRAMES - 1)]
    assert source.decoded_count("cam") == 2


def test_cache_hits_answer_synchronously_and_the_oldest_frames_go_first(qtbot, make_source, video):
    source = make_source({"cam": video}, cache_frames=2, prefetch_around=(0, 0))
    got = Recorder(source)
    for frame in (4, 5, 6):
        with qtbot.waitSignal(source.frameReady, timeout=5000):
            source.request("cam", frame)
    decoded = source.decoded_count("cam")
    assert source.request("cam", 6) is True  # answered before this returns, without decoding
    assert got.ready[-1] == ("cam", 6, 6)
    assert source.decoded_count("cam") == decoded
    assert source.cache_size("cam") == 2
    assert source.cached("cam", 4) is None
    assert frame_of(source.cached("cam", 5)) == 5


def test_prefetched_frames_fill_the_cache_silently(qtbot, make_source, video):
    source = make_source({"cam": video})
    got = Recorder(source)
    source.prefetch("cam", [10, 11, 12])
    qtbot.waitUntil(lambda: source.cache_size("cam") == 3, timeout=5000)
    assert got.ready == []
    assert source.request("cam", 11) is True
    assert got.ready == [("cam", 11, 11)]


def cached_frames(source: FrameSource, camera: str = "cam") -> list[int]:
    return [f for f in range(FRAMES) if source.cached(camera, f) is not None]


def test_requests_prefetch_in_the_direction_they_move(qtbot, make_source, video):
    readers = []

    def factory(path):
        readers.append(GatedReader(path))
        readers[-1].gate.set()  # never waits: it only records what is decoded
        return readers[-1]

    source = make_source({"cam": video}, prefetch_around=(2, 4), reader_factory=factory)
    got = Recorder(source)
    with qtbot.waitSignal(source.frameReady, timeout=5000):
        source.request("cam", 20)
    qtbot.waitUntil(lambda: cached_frames(source) == [20, 21, 22], timeout=5000)
    with qtbot.waitSignal(source.frameReady, timeout=5000):
        source.request("cam", 19)  # a step back: the four frames before come on the way
    assert readers[0].decoded == [20, 21, 22, 15, 16, 17, 18, 19]
    assert cached_frames(source) == [15, 16, 17, 18, 19, 20, 21, 22]
    assert got.ready == [("cam", 20, 20), ("cam", 19, 19)]
    for frame in (18, 17, 16):
        assert source.request("cam", frame) is True and got.ready[-1] == ("cam", frame, frame)


def test_prefetching_waits_while_another_camera_decodes_a_request(
    qtbot, make_source, video, tmp_path
):
    other_video = write_gray_video(tmp_path / "b.mp4")
    gated = []

    def factory(path):
        if path == video:
            gated.append(GatedReader(path))
            return gated[-1]
        return VideoReader(path)

    source = make_source({"a": video, "b": other_video}, reader_factory=factory)
    qtbot.waitUntil(lambda: source.frame_count("b") is not None and bool(gated), timeout=5000)
    source.request("a", 0)
    qtbot.waitUntil(gated[0].entered.is_set, timeout=5000)
    source.prefetch("b", [3, 4, 5])
    qtbot.wait(50)  # room for b's worker to start, which it must not while a decodes
    assert source.cache_size("b") == 0
    gated[0].gate.set()
    qtbot.waitUntil(lambda: source.cache_size("b") == 3, timeout=5000)


def test_frames_that_do_not_exist_are_answered_missing(qtbot, make_source, video):
    source = make_source({"cam": video, "keypoints_only": None})
    got = Recorder(source)
    with qtbot.waitSignal(source.frameMissing, timeout=5000) as blocker:
        source.request("cam", FRAMES)  # one past the end, before the video is even open
    assert blocker.args == ["cam", FRAMES]
    assert source.request("cam", -1) is True
    assert source.request("cam", 10_000) is True
    assert source.request("keypoints_only", 0) is True
    assert not source.has_video("keypoints_only")
    assert got.missing == [("cam", FRAMES), ("cam", -1), ("cam", 10_000), ("keypoints_only", 0)]
    assert got.ready == [] and got.failed == []
    with pytest.raises(KeyError, match="unknown camera"):
        source.request("cam9", 0)


@pytest.mark.parametrize("damage", ["truncated", "not a video"])
def test_an_unreadable_video_is_one_line_and_never_a_traceback(
    qtbot, make_source, tmp_path, capfd, damage
):
    path = write_gray_video(tmp_path / "cam.mp4")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3] if damage == "truncated" else b"hello" * 100)
    source = make_source({"cam": path})
    got = Recorder(source)
    with qtbot.waitSignal(source.failed, timeout=5000):
        source.request("cam", 1)
    qtbot.waitUntil(lambda: got.missing == [("cam", 1)], timeout=5000)
    ((camera, message),) = got.failed
    assert camera == "cam" and "\n" not in message and str(path) in message
    if damage == "truncated":
        assert "truncated" in message
    assert not source.has_video("cam")
    assert source.request("cam", 2) is True  # known unreadable: answered at once
    assert got.missing[-1] == ("cam", 2) and got.ready == []
    assert "Traceback" not in capfd.readouterr().err


def test_close_joins_the_workers_and_later_requests_are_missing(qtbot, video):
    source = FrameSource({"a": video, "b": video})
    with qtbot.waitSignal(source.frameReady, timeout=5000):
        source.request("a", 2)
    workers = [t for t in threading.enumerate() if t.name.startswith("FrameSource[")]
    assert sorted(t.name for t in workers) == ["FrameSource[a]", "FrameSource[b]"]
    source.close()
    assert not any(t.is_alive() for t in workers)
    got = Recorder(source)
    assert source.request("a", 2) is True
    assert got.missing == [("a", 2)] and got.ready == []
    source.close()  # twice is fine


def test_rgb_to_qimage_copies_pixels_in_order():
    rgb = np.zeros((3, 4, 3), np.uint8)
    rgb[0, 0] = (255, 0, 0)
    rgb[2, 3] = (0, 128, 255)
    image = rgb_to_qimage(rgb)
    rgb[:] = 7  # the image owns its pixels
    assert (image.width(), image.height()) == (4, 3)
    assert image.pixelColor(0, 0).getRgb()[:3] == (255, 0, 0)
    assert image.pixelColor(3, 2).getRgb()[:3] == (0, 128, 255)
    assert image.pixelColor(1, 1).getRgb()[:3] == (0, 0, 0)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        rgb_to_qimage(np.zeros((3, 4), np.uint8))
