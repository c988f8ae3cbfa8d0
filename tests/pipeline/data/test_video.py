"""Video and audio I/O: frame-accurate access, exact timestamps, audio timing, bad files."""

from __future__ import annotations

import threading
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.data import video
from pipeline.data.video import (
    VideoReader,
    VideoWriter,
    frame_rate_fraction,
    probe_video,
    read_audio,
)

W, H = 160, 90
FPS = 59.94
RATE = 48000
FRAMES = 120  # 2 s
SECONDS = FRAMES / float(Fraction(60000, 1001))
BITS, COLS, ROWS = 12, 4, 3


def index_image(i: int, width: int = W, height: int = H) -> np.ndarray:
    """A frame that shows its index as 12 big black or white blocks on a moving gradient."""
    yy, xx = np.mgrid[0:height, 0:width]
    img = np.empty((height, width, 3), np.uint8)
    img[..., 0] = xx * 255 // width
    img[..., 1] = 128
    img[..., 2] = (yy + 3 * i) % height * 255 // height
    bw, bh = width // COLS, height // ROWS
    for b in range(BITS):
        r, c = divmod(b, COLS)
        img[r * bh + bh // 4 : r * bh + 3 * bh // 4, c * bw + bw // 4 : c * bw + 3 * bw // 4] = (
            255 if (i >> b) & 1 else 0
        )
    return img


def image_index(img: np.ndarray) -> int:
    """Read back the index that :func:`index_image` drew (block centres only)."""
    height, width = img.shape[:2]
    bw, bh = width // COLS, height // ROWS
    value = 0
    for b in range(BITS):
        r, c = divmod(b, COLS)
        block = img[
            r * bh + 3 * bh // 8 : r * bh + 5 * bh // 8, c * bw + 3 * bw // 8 : c * bw + 5 * bw // 8
        ]
        value |= int(block.mean() > 128) << b
    return value


def sine(freq: float, n: int, amplitude: float = 0.5) -> np.ndarray:
    return (amplitude * np.sin(2 * np.pi * freq * np.arange(n) / RATE)).astype(np.float32)


def write_clip(path: Path, *, frames: int = FRAMES, audio: np.ndarray | None = None, **kw) -> Path:
    with VideoWriter(path, FPS, (W, H), **kw) as writer:
        if audio is not None:
            writer.write_audio(audio)
        for i in range(frames):
            writer.write_frame(index_image(i))
    return path


def audio_lag(written: np.ndarray, decoded: np.ndarray) -> int:
    """Samples by which ``decoded`` lags ``written`` (cross-correlation peak)."""
    n = 1 << int(np.ceil(np.log2(len(written) + len(decoded))))
    xc = np.fft.irfft(np.fft.rfft(decoded, n) * np.conj(np.fft.rfft(written, n)), n)
    lag = int(np.argmax(xc))
    return lag if lag < n // 2 else lag - n


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    """2 s of index frames with a 440 Hz tone."""
    path = tmp_path_factory.mktemp("video") / "clip.mp4"
    return write_clip(path, audio=sine(440.0, round(SECONDS * RATE)))


# -- frame rate ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("fps", "exact"),
    [
        (59.94, Fraction(60000, 1001)),
        (29.97, Fraction(30000, 1001)),
        (23.976, Fraction(24000, 1001)),
        (60000 / 1001, Fraction(60000, 1001)),
        (60.0, Fraction(60)),
        (25, Fraction(25)),
        (12.5, Fraction(25, 2)),
        (Fraction(60000, 1001), Fraction(60000, 1001)),
    ],
)
def test_frame_rate_fraction(fps, exact):
    assert frame_rate_fraction(fps) == exact


@pytest.mark.parametrize("fps", [0, -30, float("nan"), float("inf")])
def test_frame_rate_fraction_refuses_nonsense(fps):
    with pytest.raises(ValueError, match="frame rate"):
        frame_rate_fraction(fps)


# -- facts --------------------------------------------------------------------------------------


def test_reader_and_probe_give_the_written_facts(clip):
    info = probe_video(clip)
    with VideoReader(clip) as reader:
        assert reader.info == info
        assert reader.frame_count == len(reader) == FRAMES
        assert reader.frame_rate == Fraction(60000, 1001)
        assert reader.fps == pytest.approx(59.94, abs=1e-4)
        assert reader.size == (W, H)
        assert reader.has_audio and reader.audio_rate == RATE
        assert reader.duration_s == pytest.approx(FRAMES * 1001 / 60000)
    assert info.audio_channels == 1 and info.duration_s == pytest.approx(SECONDS)


def test_frame_i_has_pts_i_in_time_base_1001_over_60000(clip):
    with av.open(str(clip)) as container:
        stream = container.streams.video[0]
        packets = [p for p in container.demux(stream) if p.size]
        times = [p.pts * stream.time_base for p in packets]
        keyframes = [i for i, p in enumerate(packets) if p.is_keyframe]
    assert times == [i * Fraction(1001, 60000) for i in range(FRAMES)]
    assert keyframes == list(range(0, FRAMES, video.DEFAULT_GOP))


# -- frame access -------------------------------------------------------------------------------


def test_random_order_access_is_frame_accurate(clip):
    order = np.random.default_rng(0).permutation(FRAMES)
    with VideoReader(clip) as reader:
        got = [image_index(reader.frame(int(i))) for i in order]
        assert got == [int(i) for i in order]
        # Going back to a frame decoded before, and asking twice in a row, still work.
        assert image_index(reader.frame(int(order[0]))) == order[0]
        assert image_index(reader.frame(int(order[0]))) == order[0]


def test_pictures_survive_compression(tmp_path):
    yy, xx = np.mgrid[0:H, 0:W]
    smooth = [
        np.stack(
            [xx * 255 // W, yy * 255 // H, 128 + 100 * np.sin((xx + yy + 4 * i) / 20)], -1
        ).astype(np.uint8)
        for i in range(10)
    ]
    path = tmp_path / "smooth.mp4"
    with VideoWriter(path, FPS, (W, H), audio_rate=None) as writer:
        for image in smooth:
            writer.write_frame(image)
    with VideoReader(path) as reader:
        frame = reader.frame(7)
    assert frame.shape == (H, W, 3) and frame.dtype == np.uint8
    mse = np.mean((frame.astype(float) - smooth[7]) ** 2)
    assert 10 * np.log10(255**2 / mse) > 32  # PSNR (dB) at CRF 23 (34.5 measured)


def test_sequential_access_does_not_seek(clip, monkeypatch):
    seeks = []
    real_seek = VideoReader._seek
    monkeypatch.setattr(
        VideoReader, "_seek", lambda self, pts: (seeks.append(pts), real_seek(self, pts))
    )
    with VideoReader(clip) as reader:
        assert [image_index(reader.frame(i)) for i in range(FRAMES)] == list(range(FRAMES))
        assert len(seeks) == 1  # the first frame only
        reader.frame(95)  # forward within reach of the decoder: still no seek
        reader.frame(100)
        assert len(seeks) == 2  # after the end of the stream the reader must seek again


def test_forward_jump_past_a_keyframe_seeks_but_a_short_one_does_not(clip, monkeypatch):
    seeks = []
    real_seek = VideoReader._seek
    monkeypatch.setattr(
        VideoReader, "_seek", lambda self, pts: (seeks.append(pts), real_seek(self, pts))
    )
    with VideoReader(clip) as reader:
        reader.frame(2)
        reader.frame(20)  # same keyframe interval: decode forward
        assert len(seeks) == 1
        assert image_index(reader.frame(95)) == 95  # past keyframe 90: seek to it
        assert seeks[-1] == 90 * 1001


@pytest.mark.parametrize("i", [-1, FRAMES, FRAMES + 10])
def test_frame_out_of_range(clip, i):
    with VideoReader(clip) as reader, pytest.raises(IndexError, match="out of range"):
        reader.frame(i)


def test_reader_works_from_a_worker_thread(clip):
    reader = VideoReader(clip)  # made here, used there, as the application does
    got = []
    worker = threading.Thread(
        target=lambda: got.extend(image_index(reader.frame(i)) for i in (5, 77, 6))
    )
    worker.start()
    worker.join()
    reader.close()
    assert got == [5, 77, 6]
    with pytest.raises(ValueError, match="closed"):
        reader.frame(0)


# -- audio --------------------------------------------------------------------------------------


def test_audio_round_trip_keeps_frequency_and_length(clip):
    samples, rate = VideoReader(clip).audio()
    assert rate == RATE and samples.dtype == np.float32
    assert len(samples) == round(SECONDS * RATE)  # the encoder's padding is trimmed
    spectrum = np.abs(np.fft.rfft(samples * np.hanning(len(samples))))
    peak_hz = np.argmax(spectrum) * rate / len(samples)
    assert peak_hz == pytest.approx(440.0, abs=1.0)
    assert np.sqrt(np.mean(samples[RATE // 10 : -RATE // 10] ** 2)) == pytest.approx(
        0.5 / np.sqrt(2), rel=0.05
    )


@pytest.mark.parametrize("k", [0, 1000, 31_337, 70_001])
def test_click_comes_back_at_its_sample(tmp_path, k):
    # The sync stage cross-correlates audio tracks: the decoded track must not be shifted by
    # the AAC priming samples (measured: 0 samples of delay, the demuxer trims the priming).
    written = np.zeros(round(SECONDS * RATE), np.float32)
    written[k : k + 3] = [0.9, -0.9, 0.5]
    path = write_clip(tmp_path / "click.mp4", frames=30, audio=written)
    decoded, _ = read_audio(path)
    assert abs(audio_lag(written, decoded)) <= RATE // 1000  # +-1 ms
    assert abs(int(np.argmax(np.abs(decoded))) - k) <= 2  # in fact within a sample or two


def test_noise_track_is_not_shifted(tmp_path):
    written = (0.2 * np.random.default_rng(1).standard_normal(RATE)).astype(np.float32)
    decoded, _ = read_audio(write_clip(tmp_path / "noise.mp4", frames=10, audio=written))
    assert audio_lag(written, decoded) == 0
    assert len(decoded) == len(written)


def test_audio_in_chunks_or_after_the_frames_equals_audio_at_once(tmp_path):
    track = sine(1000.0, 50_000)
    whole = write_clip(tmp_path / "whole.mp4", frames=40, audio=track)
    chunked = tmp_path / "chunked.mp4"
    with VideoWriter(chunked, FPS, (W, H)) as writer:
        for i in range(40):
            writer.write_frame(index_image(i))
        for start in range(0, len(track), 777):  # odd chunk sizes, after the video
            writer.write_audio(track[start : start + 777])
    a, _ = read_audio(whole)
    b, _ = read_audio(chunked)
    np.testing.assert_array_equal(a, b)


def test_stereo_keeps_channels_apart(tmp_path):
    n = RATE // 2
    track = np.stack([sine(440.0, n), sine(1500.0, n)], axis=1)
    path = write_clip(tmp_path / "stereo.mp4", frames=30, audio=track, audio_channels=2)
    samples, rate = read_audio(path, mono=False)
    assert samples.shape == (n, 2)
    peaks = np.argmax(np.abs(np.fft.rfft(samples, axis=0)), axis=0) * rate / n
    np.testing.assert_allclose(peaks, [440.0, 1500.0], atol=2.0)
    assert read_audio(path)[0].shape == (n,)
    assert probe_video(path).audio_channels == 2


def test_video_without_audio(tmp_path):
    path = write_clip(tmp_path / "silent.mp4", frames=10, audio_rate=None)
    info = probe_video(path)
    assert not info.has_audio and info.audio_rate is None and info.frame_count == 10
    with pytest.raises(InputError, match="no audio track"):
        read_audio(path)


# -- writing ------------------------------------------------------------------------------------


def test_exception_inside_the_block_leaves_no_file(tmp_path):
    target = tmp_path / "cam0.mp4"
    with pytest.raises(RuntimeError, match="boom"), VideoWriter(target, FPS, (W, H)) as writer:
        writer.write_frame(index_image(0))
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_the_previous_file(tmp_path):
    target = write_clip(tmp_path / "cam0.mp4", frames=5)
    before = target.read_bytes()
    with pytest.raises(ValueError, match="uint8"), VideoWriter(target, FPS, (W, H)) as writer:
        writer.write_frame(np.zeros((H, W, 3), np.float32))
    assert target.read_bytes() == before
    assert list(tmp_path.iterdir()) == [target]


def test_writer_checks_its_input(tmp_path):
    with pytest.raises(ValueError, match="even"):
        VideoWriter(tmp_path / "odd.mp4", FPS, (161, 90))
    with (
        pytest.raises(ValueError, match="no frame"),
        VideoWriter(tmp_path / "empty.mp4", FPS, (W, H)),
    ):
        pass
    with VideoWriter(tmp_path / "x.mp4", FPS, (W, H)) as writer:
        writer.write_frame(index_image(0))
        with pytest.raises(ValueError, match=r"\(90, 160, 3\)"):
            writer.write_frame(np.zeros((H, W + 2, 3), np.uint8))
        with pytest.raises(ValueError, match="audio must be"):
            writer.write_audio(np.zeros((100, 3), np.float32))
        with pytest.raises(ValueError, match="finite"):
            writer.write_audio(np.array([0.0, np.nan], np.float32))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.mp4"]


# -- bad files ----------------------------------------------------------------------------------


def assert_one_line_input_error(path: Path, match: str) -> None:
    for open_it in (probe_video, VideoReader):
        with pytest.raises(InputError, match=match) as caught:
            open_it(path)
        message = str(caught.value)
        assert "\n" not in message and message.startswith(str(path))


def test_truncated_file_is_refused(clip, tmp_path):
    cut = tmp_path / "cut.mp4"
    data = clip.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert_one_line_input_error(cut, "truncated")


def test_truncated_file_without_faststart_is_refused(tmp_path):
    whole = write_clip(tmp_path / "whole.mp4", frames=30, faststart=False)
    cut = tmp_path / "cut.mp4"
    data = whole.read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # the index, written last, is gone
    assert_one_line_input_error(cut, "not a readable video")


def test_garbage_file_is_refused(tmp_path):
    garbage = tmp_path / "garbage.mp4"
    garbage.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    assert_one_line_input_error(garbage, "not a readable video")


def test_missing_file_folder_and_text_are_refused(tmp_path):
    assert_one_line_input_error(tmp_path / "nope.mp4", "no such file")
    assert_one_line_input_error(tmp_path, "folder")
    text = tmp_path / "notes.mp4"
    text.write_text("not a video\n" * 50)
    with pytest.raises(InputError):
        probe_video(text)


def test_audio_only_file_has_no_video_stream(tmp_path):
    path = tmp_path / "audio.m4a"
    with av.open(str(path), "w", format="mp4") as container:
        stream = container.add_stream("aac", rate=RATE, layout="mono")
        frame = av.AudioFrame.from_ndarray(sine(440, 1024)[None], format="fltp", layout="mono")
        frame.sample_rate, frame.pts = RATE, 0
        for packet in [*stream.encode(frame), *stream.encode(None)]:
            container.mux(packet)
    assert_one_line_input_error(path, "no video stream")


def test_bad_files_print_nothing(tmp_path, capfd):
    garbage = tmp_path / "garbage.mp4"
    garbage.write_bytes(b"\x00\x01" * 3000)
    with pytest.raises(InputError):
        VideoReader(garbage)
    out, err = capfd.readouterr()
    assert out == "" and err == ""
