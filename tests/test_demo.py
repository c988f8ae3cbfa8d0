"""``main.py demo``: the synthetic session follows the contract, and bad input is refused."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.core.midi import Notes, read_midi, write_midi
from pipeline.data.calibration import load_calibration
from pipeline.data.capture import load_capture
from pipeline.data.video import VideoReader
from tests.test_cli import assert_one_line_error, run_main


@pytest.fixture(scope="module")
def keypoint_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "session"
    result = run_main("demo", str(out), "--no-video", "--seconds", "3", "--seed", "4")
    assert result.returncode == 0, result.stderr
    return out


def test_keypoint_session_follows_the_contract(keypoint_session):
    capture = load_capture(keypoint_session)
    session = capture.session
    assert session.cameras == ["cam0", "cam1", "cam2", "cam3", "cam4"]
    assert session.videos == {}
    truth = json.loads((keypoint_session / "ground_truth" / "sync.json").read_text())
    # Without audio the session starts from the true offsets.
    assert session.sync.camera_offsets == pytest.approx(truth["camera_offsets"])
    assert truth["camera_offsets"]["cam0"] == 0.0
    assert 0.2 < truth["midi_offset_s"] < 0.8
    joints = np.load(keypoint_session / "ground_truth" / "joints3d.npz")["xyz"]
    frames = joints.shape[0]
    assert joints.shape == (frames, 2, 21, 3) and joints.dtype == np.float32
    keypoints = np.load(keypoint_session / "keypoints2d.npz")
    outliers = np.load(keypoint_session / "ground_truth" / "outliers.npz")
    for camera in session.cameras:
        xy, score = keypoints[f"{camera}/xy"], keypoints[f"{camera}/score"]
        expected = frames + int(np.ceil(truth["camera_offsets"][camera]))
        assert xy.shape == (expected, 2, 21, 2) and score.shape == (expected, 2, 21)
        assert xy.dtype == np.float32 and score.dtype == np.float32
        assert np.all(np.isnan(xy[score == 0]))
        assert outliers[camera].shape == score.shape and outliers[camera].dtype == bool


def test_non_outlier_detections_match_the_projected_truth(keypoint_session):
    capture = load_capture(keypoint_session)
    truth = json.loads((keypoint_session / "ground_truth" / "sync.json").read_text())
    joints = np.load(keypoint_session / "ground_truth" / "joints3d.npz")["xyz"].astype(float)
    keypoints = np.load(keypoint_session / "keypoints2d.npz")
    outliers = np.load(keypoint_session / "ground_truth" / "outliers.npz")
    from pipeline.synthetic.detections import joints_at_video_frames

    for camera in capture.calibration.cameras:
        seen = joints_at_video_frames(
            joints, truth["camera_offsets"][camera.name], keypoints[f"{camera.name}/xy"].shape[0]
        )
        error = np.linalg.norm(keypoints[f"{camera.name}/xy"] - camera.project(seen), axis=-1)
        good = np.isfinite(error) & ~outliers[camera.name]
        sigma = 2.0 * camera.size[0] / 1920
        assert np.median(error[good]) < 3 * sigma
        assert np.median(error[outliers[camera.name]]) > 6 * sigma


def test_midi_is_the_performance_on_its_own_clock(keypoint_session):
    capture = load_capture(keypoint_session)
    notes = capture.performance.notes
    truth = json.loads((keypoint_session / "ground_truth" / "sync.json").read_text())
    # The first note comes one second into the timeline.
    assert notes.onset_s.min() + truth["midi_offset_s"] == pytest.approx(1.0, abs=0.03)
    assert len(notes) > 5


def test_a_session_with_videos_decodes_to_its_keypoints(tmp_path):
    out = tmp_path / "video_session"
    result = run_main("demo", str(out), "--seconds", "1", "--cameras", "2", "--size", "160x90")
    assert result.returncode == 0, result.stderr
    keypoints = np.load(out / "keypoints2d.npz")
    calibration = load_calibration(out / "calibration.toml")
    for camera in ("cam0", "cam1"):
        with VideoReader(out / "videos" / f"{camera}.mp4") as video:
            assert video.frame_count == keypoints[f"{camera}/xy"].shape[0]
            assert video.fps == pytest.approx(59.94, abs=1e-3)
            assert video.size == calibration[camera].size == (160, 90)
            assert video.has_audio
            audio, rate = video.audio()
            assert rate == 48000 and np.abs(audio).max() > 0.01
            frame = video.frame(video.frame_count // 2)
            assert frame.std() > 10  # something drawn, not a blank frame
    session = json.loads((out / "session.json").read_text())
    assert session["sync"]["camera_offsets"]["cam1"] == 0.0  # to be found from the audio


def test_an_existing_folder_is_not_overwritten(tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    assert_one_line_error(run_main("demo", str(out), "--no-video"), "not empty")
    assert (out / "thesis.tex").read_text() == "precious"


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (None, "no such file"),
        (b"MThd\x00\x00\x00\x06\x00\x01\x00\x02\x01", "truncated"),
        ("empty", "no notes"),
    ],
)
def test_a_bad_piece_is_refused_in_one_line(tmp_path, content, fragment):
    piece = tmp_path / "piece.mid"
    if content == "empty":
        write_midi(piece, Notes([], [], []))
    elif content is not None:
        piece.write_bytes(content)
    result = run_main("demo", str(tmp_path / "out"), "--no-video", "--piece", str(piece))
    assert_one_line_error(result, str(piece))
    assert fragment in result.stderr.lower()
    assert not (tmp_path / "out").exists()


def test_a_recording_with_silence_and_the_pedal_down_before_its_first_note(tmp_path):
    # 12.6 s of silence; the pedal goes down 1.5 s before the first note.
    piece = tmp_path / "folk.mid"
    write_midi(
        piece,
        Notes([12.6, 12.9, 13.2], [12.85, 13.15, 13.6], [67, 69, 71], 70),
        sustain=[(11.1, 13.4)],
    )
    out = tmp_path / "out"
    result = run_main("demo", str(out), "--no-video", "--piece", str(piece), "--seconds", "2")
    assert result.returncode == 0, result.stderr
    written = read_midi(out / "performance.mid")
    truth = json.loads((out / "ground_truth" / "sync.json").read_text())
    first = written.notes.onset_s.min()
    assert len(written.notes) == 3
    assert first + truth["midi_offset_s"] == pytest.approx(1.0, abs=1e-3)
    # The press is down from the cut at the first note to its own release, 0.8 s later.
    ((onset, offset, _),) = written.sustain
    assert (onset, offset) == (pytest.approx(first, abs=1e-3), pytest.approx(first + 0.8, abs=1e-3))


@st.composite
def random_pieces(draw):
    """Random notes (some off the keyboard), chords, tempi, pedals, silence before the music,
    and a random window of it to perform."""
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    count = draw(st.integers(1, 12))
    beat = draw(st.sampled_from([0.06, 0.12, 0.25, 0.5]))
    silence = draw(st.sampled_from([0.0, 0.4, 12.6]))
    onset = silence + np.sort(rng.integers(0, 8, count)) * beat
    pitch = rng.integers(12, 120, count)
    notes = Notes(onset, onset + rng.uniform(0.01, 1.0, count), pitch, rng.integers(1, 128, count))
    starts = silence + rng.uniform(-2.0, 2.0, draw(st.integers(0, 3)))
    pedals = [(max(t, 0.0), max(t, 0.0) + rng.uniform(0.0, 3.0)) for t in starts]
    seconds = draw(st.sampled_from([0.05, 0.4, 1.2]))
    return notes, pedals, seconds


def _write_random_piece(path, piece) -> tuple[Notes, float]:
    notes, pedals, seconds = piece
    write_midi(path, notes[np.argsort(notes.onset_s, kind="stable")], sustain=pedals)
    return notes, seconds


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(random_pieces(), st.floats(0.25, 0.75))
def test_any_piece_and_window_is_cut_and_planned_cleanly(tmp_path, piece, midi_offset_s):
    # Everything the demo does before solving poses, on many random pieces: cut the window
    # (notes and pedals), plan, write the performance's MIDI on its own clock.
    from pipeline.core.errors import InputError
    from pipeline.core.midi import clip_pedals
    from pipeline.synthetic.demo import FPS, DemoOptions, _performance
    from pipeline.synthetic.pianist.performer import plan_performance

    path = tmp_path / "random.mid"
    notes, seconds = _write_random_piece(path, piece)
    options = DemoOptions(piece=str(path), seconds=seconds, video=False)
    try:
        cut, hands, sustain, _ = _performance(options, np.random.default_rng(0))
    except InputError as error:
        assert str(path) in str(error) and "\n" not in str(error)
        assert not ((notes.pitch >= 21) & (notes.pitch <= 108)).any()
        return
    times = np.arange(int((cut.end_s + 1.0) * FPS)) / FPS
    plan = plan_performance(cut, times, hands=hands)
    performed = plan.notes
    assert len(performed) == len(cut) and np.all((plan.fingers > 0) == plan.articulation.played)
    pedal = clip_pedals(sustain, midi_offset_s, times[-1], shift_s=-midi_offset_s)
    write_midi(tmp_path / "performance.mid", performed.shifted(-midi_offset_s), sustain=pedal)
    assert len(read_midi(tmp_path / "performance.mid").notes) == len(cut)


@settings(
    max_examples=2, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(random_pieces())
def test_any_piece_and_window_is_performed_or_refused_in_one_line(tmp_path, capsys, piece):
    from main import main as cli

    path = tmp_path / "random.mid"
    notes, seconds = _write_random_piece(path, piece)
    out = tmp_path / "out"
    code = cli(["demo", str(out), "--no-video", "--piece", str(path), "--seconds", str(seconds)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    on_keys = (notes.pitch >= 21) & (notes.pitch <= 108)
    if not on_keys.any():
        assert code == 2 and len(err.strip().splitlines()) == 1 and str(path) in err
        return
    assert code == 0, err
    written = read_midi(out / "performance.mid").notes
    first = notes.onset_s[on_keys].min()
    kept = on_keys & (notes.onset_s < first + seconds)
    # Every note of the window is in the performance, played or reported as a miss.
    assert len(written) == int(kept.sum())
    assert "key-press F1 of the true motion" in err.strip().splitlines()[-1]


@pytest.mark.parametrize("flag", [("--size", "641x360"), ("--cameras", "1"), ("--seconds", "0")])
def test_bad_options_are_refused_in_one_line(tmp_path, flag):
    assert_one_line_error(run_main("demo", str(tmp_path / "out"), "--no-video", *flag))


def test_the_reported_f1_is_the_one_evaluate_finds(tmp_path):
    from pipeline.reconstruction.evaluation import evaluate_session
    from pipeline.synthetic.demo import DemoOptions, write_demo_session

    report = write_demo_session(tmp_path / "s", DemoOptions(seconds=3.0, video=False, seed=0))
    assert report.f1_ground_truth == evaluate_session(tmp_path / "s")["f1_ground_truth"]


def test_an_unprocessed_copy_is_the_session_as_the_demo_wrote_it(
    small_video_session, keypoint_session, tmp_path
):
    from pipeline.data.session import load_session
    from pipeline.synthetic.demo import copy_unprocessed

    (tmp_path / "synced").mkdir()
    edited = tmp_path / "synced" / "session"
    shutil.copytree(small_video_session, edited)
    data = json.loads((edited / "session.json").read_text())
    data["sync"]["camera_offsets"]["cam1"] = 3.25  # as after a sync
    (edited / "session.json").write_text(json.dumps(data))
    (edited / "results").mkdir(exist_ok=True)
    copy = load_session(copy_unprocessed(edited, tmp_path / "video"))
    assert set(copy.sync.camera_offsets.values()) == {0.0} and copy.sync.midi_offset_s == 0.0
    assert not (tmp_path / "video" / "results").exists()
    # Without videos the demo writes the true offsets: they stay.
    kept = load_session(copy_unprocessed(keypoint_session, tmp_path / "keypoints"))
    assert kept.sync.camera_offsets == load_session(keypoint_session).sync.camera_offsets
