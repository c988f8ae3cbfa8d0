"""Sync from the audio: camera offsets, the MIDI offset, and the cases that keep manual offsets."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.midi import Notes
from pipeline.core.progress import Cancelled, Progress
from pipeline.data.capture import load_capture
from pipeline.data.session import SyncOffsets
from pipeline.data.video import probe_video, read_audio
from pipeline.reconstruction.sync import (
    AudioOnsets,
    Method,
    OffsetEstimate,
    SyncOptions,
    choose_estimate,
    detect_onsets,
    envelope_delay,
    estimate_pitches,
    match_midi,
    onset_envelope,
    onset_lag,
    read_sync_result,
    refine_onset_times,
    sync_session,
    synced_offsets,
    waveform_delay,
    write_sync_result,
)
from pipeline.synthetic.piano_sound import add_room, reverberate, synthesize
from tests.sessions import RATE, rewrite_video, room_noise, write_minimal_session

# --------------------------------------------------------------------------------------------
# Sessions


@pytest.fixture(scope="module")
def demo_session(tmp_path_factory):
    """A 4 s, 3-camera demo session with video and audio (about 20 s to write)."""
    from app.offscreen import CameraViewRenderer
    from pipeline.synthetic.demo import DemoOptions, write_demo_session

    out = tmp_path_factory.mktemp("sync") / "demo"
    options = DemoOptions(seconds=4, cameras=3, size=(160, 90), seed=3)
    write_demo_session(out, options, make_renderer=CameraViewRenderer)
    return out


@pytest.fixture(scope="module")
def demo_result(demo_session):
    return sync_session(load_capture(demo_session))


def truth(session_dir) -> dict:
    return json.loads((session_dir / "ground_truth" / "sync.json").read_text(encoding="utf-8"))


def copy_session(source, target):
    shutil.copytree(source, target)
    return target


# --------------------------------------------------------------------------------------------
# Demo sessions: the offsets against the ground truth


def test_camera_offsets_match_the_ground_truth(demo_session, demo_result):
    expected = truth(demo_session)["camera_offsets"]
    assert list(demo_result.camera_offsets) == list(expected)
    for name, frames in expected.items():
        camera = demo_result.cameras[name]
        expected_method = "reference" if name == demo_result.reference else "audio"
        assert camera.method == expected_method, camera.reason
        assert camera.offset_frames == pytest.approx(frames, abs=0.1)
        assert camera.confidence > 0.5
        if name != demo_result.reference:
            # Every estimate was made, trusted, and agrees with the truth.
            for source in ("audio", "midi", "keypoints"):
                estimate = camera.estimate(source)
                assert estimate is not None and estimate.trusted, (source, estimate)
                assert estimate.offset_frames == pytest.approx(frames, abs=0.3), source
    assert demo_result.camera_offsets[demo_result.reference] == 0.0


def test_midi_offset_matches_the_ground_truth(demo_session, demo_result):
    midi = demo_result.midi
    assert midi.method == "audio", midi.reason
    assert midi.offset_s == pytest.approx(truth(demo_session)["midi_offset_s"], abs=0.002)
    assert midi.matched_fraction > 0.6
    notes = load_capture(demo_session).performance.notes
    assert midi.matched_notes >= 0.6 * len(notes)
    assert set(midi.cameras) <= set(demo_result.cameras)


def test_the_acoustic_correction_removes_each_cameras_distance(demo_session, demo_result):
    uncorrected = sync_session(
        load_capture(demo_session), options=SyncOptions(acoustic_correction=False)
    )
    fps = demo_result.fps
    reference = demo_result.cameras[demo_result.reference]
    for name, camera in demo_result.cameras.items():
        relative = camera.acoustic_delay_s - reference.acoustic_delay_s
        shift = uncorrected.cameras[name].offset_frames - camera.offset_frames
        assert shift == pytest.approx(relative * fps, abs=1e-6)
        assert 0.0005 < camera.acoustic_delay_s < 0.01  # the rig is about a metre away
    midi_shift = uncorrected.midi.offset_s - demo_result.midi.offset_s
    assert midi_shift == pytest.approx(reference.acoustic_delay_s, abs=0.0005)


def test_large_start_offsets_and_different_gains(demo_session, tmp_path):
    """cam1 starts 1.5 s earlier and records at a fifth of the level in room noise (about 10 dB
    below the piano); cam2 starts 2 s later: the offsets move by exactly those times."""
    session = copy_session(demo_session, tmp_path / "shifted")
    cam1, cam2 = session / "videos" / "cam1.mp4", session / "videos" / "cam2.mp4"
    audio1, _ = read_audio(cam1)
    audio2, _ = read_audio(cam2)
    early = np.concatenate([np.zeros(round(1.5 * RATE)), 0.2 * audio1])
    rewrite_video(cam1, early + room_noise(len(early) / RATE, seed=9, level_db=-65.0))
    rewrite_video(cam2, audio2[2 * RATE :])
    result = sync_session(load_capture(session))
    expected = truth(demo_session)["camera_offsets"]
    fps = result.fps
    assert result.cameras["cam1"].offset_frames == pytest.approx(
        expected["cam1"] + 1.5 * fps, abs=0.1
    )
    assert result.cameras["cam2"].offset_frames == pytest.approx(
        expected["cam2"] - 2.0 * fps, abs=0.1
    )
    assert result.midi.offset_s == pytest.approx(truth(demo_session)["midi_offset_s"], abs=0.002)


def test_write_and_read_back(demo_session, demo_result, tmp_path):
    session = tmp_path / "written"
    session.mkdir()
    path = write_sync_result(session, demo_result)
    assert path == session / "results" / "sync.json"
    assert sorted(p.name for p in path.parent.iterdir()) == ["sync.json"]  # no temporary left
    data = json.loads(path.read_text(encoding="utf-8"))
    assert data["camera_offsets"] == pytest.approx(demo_result.camera_offsets)
    assert data["midi_offset_s"] == pytest.approx(demo_result.midi_offset_s)
    for camera in data["cameras"].values():
        assert len(camera["envelope"]) <= 24_000
        assert len(camera["onset_times_s"]) == len(camera["onset_pitches"])
    back = read_sync_result(session)
    assert back.camera_offsets == pytest.approx(demo_result.camera_offsets)
    assert back.method == demo_result.method
    assert back.midi.matched_notes == demo_result.midi.matched_notes
    reference = back.cameras[back.reference]
    original = demo_result.cameras[demo_result.reference]
    assert len(reference.envelope) == len(original.envelope)
    assert reference.onsets.time_s == pytest.approx(original.onsets.time_s, abs=1e-5)


def test_read_refuses_a_file_that_is_not_a_sync_result(tmp_path):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "sync.json").write_text('{"format": "other"}', encoding="utf-8")
    with pytest.raises(InputError, match=r"sync\.json"):
        read_sync_result(tmp_path)
    with pytest.raises(InputError, match="no sync result"):
        read_sync_result(tmp_path / "nowhere")


def test_synced_offsets_take_the_results_values_and_keep_other_keys(demo_result):
    current = SyncOffsets({name: 0.0 for name in demo_result.cameras}, 0.0, {"note": "by hand"})
    offsets = synced_offsets(demo_result, current)
    assert offsets.camera_offsets == demo_result.camera_offsets
    assert offsets.midi_offset_s == demo_result.midi_offset_s
    assert offsets.extra == {"note": "by hand"}


# --------------------------------------------------------------------------------------------
# What keeps the manual offsets


def test_session_without_videos_keeps_its_offsets(tmp_path):
    manual = {"camera_offsets": {"cam0": 0.0, "cam1": 4.5, "cam2": -2.25}, "midi_offset_s": 0.3}
    folder = write_minimal_session(tmp_path / "keypoints", sync=manual)
    capture = load_capture(folder)
    result = sync_session(capture)
    assert result.camera_offsets == manual["camera_offsets"]
    assert set(result.method.values()) == {"reference", "kept"}
    others = [c for name, c in result.cameras.items() if name != result.reference]
    assert all("no video" in c.reason for c in others)
    assert all(c.confidence == 0.0 for c in result.cameras.values())
    assert result.midi.method == "kept" and result.midi.reason
    assert result.midi_offset_s == 0.3


@pytest.fixture()
def deaf_session(demo_session, tmp_path):
    """cam1's video has no audio track, cam2 hears only room noise; hand-set offsets."""
    session = copy_session(demo_session, tmp_path / "deaf")
    seconds = probe_video(session / "videos" / "cam2.mp4").duration_s
    rewrite_video(session / "videos" / "cam1.mp4", None)
    rewrite_video(session / "videos" / "cam2.mp4", room_noise(seconds, seed=5))
    data = json.loads((session / "session.json").read_text(encoding="utf-8"))
    data["sync"]["camera_offsets"] = {"cam0": 0.0, "cam1": 3.25, "cam2": -7.5}
    (session / "session.json").write_text(json.dumps(data), encoding="utf-8")
    return session


def test_camera_without_usable_audio_keeps_its_offset_without_keypoints(deaf_session):
    result = sync_session(load_capture(deaf_session), options=SyncOptions(use_keypoints=False))
    cam1, cam2 = result.cameras["cam1"], result.cameras["cam2"]
    assert cam1.method == "kept" and "no audio track" in cam1.reason
    assert cam1.confidence == 0.0 and cam1.offset_frames == 3.25
    assert cam2.method == "kept" and "confidence" in cam2.reason
    assert cam2.estimate("audio").confidence < SyncOptions().min_confidence
    assert cam2.offset_frames == -7.5
    assert result.cameras["cam0"].method == "reference"
    assert result.midi.method == "audio"
    assert result.midi.cameras == ("cam0",)
    assert result.midi.offset_s == pytest.approx(truth(deaf_session)["midi_offset_s"], abs=0.002)


def test_camera_without_usable_audio_takes_the_keypoints_offset(deaf_session):
    result = sync_session(load_capture(deaf_session))
    expected = truth(deaf_session)["camera_offsets"]
    for name in ("cam1", "cam2"):
        camera = result.cameras[name]
        assert camera.method == "keypoints", camera.reason
        assert camera.offset_frames == pytest.approx(expected[name], abs=0.3)
        assert not camera.estimate("audio").trusted and not camera.estimate("midi").trusted
    assert "no audio track" in result.cameras["cam1"].estimate("audio").detail
    assert result.midi.method == "audio"
    assert result.midi.offset_s == pytest.approx(truth(deaf_session)["midi_offset_s"], abs=0.002)


def test_silent_reference_keeps_every_offset_without_keypoints(demo_session, tmp_path):
    session = copy_session(demo_session, tmp_path / "silent")
    seconds = probe_video(session / "videos" / "cam0.mp4").duration_s
    rewrite_video(session / "videos" / "cam0.mp4", np.zeros(round(seconds * RATE)))
    capture = load_capture(session)
    result = sync_session(capture, options=SyncOptions(use_keypoints=False))
    assert result.camera_offsets == capture.session.sync.camera_offsets
    for name in ("cam1", "cam2"):
        assert result.cameras[name].method == "kept"
        assert "reference camera cam0" in result.cameras[name].reason
        assert "silent" in result.cameras[name].reason
    assert result.midi.method == "kept"

    # With the keypoints, the cameras are synced without the reference's audio, and the MIDI
    # offset follows from their own audio.
    result = sync_session(capture)
    for name, frames in truth(session)["camera_offsets"].items():
        assert result.camera_offsets[name] == pytest.approx(frames, abs=0.3)
    assert result.midi.method == "audio"
    assert result.midi.offset_s == pytest.approx(truth(session)["midi_offset_s"], abs=0.008)


def test_corrupt_video_is_an_input_error_naming_it(demo_session, tmp_path):
    session = copy_session(demo_session, tmp_path / "corrupt")
    video = session / "videos" / "cam1.mp4"
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    with pytest.raises(InputError, match=r"cam1\.mp4"):
        sync_session(load_capture(session))
    video.write_bytes(b"not a video at all")
    with pytest.raises(InputError, match=r"cam1\.mp4"):
        sync_session(load_capture(session))


def test_cancelling_stops_the_stage(demo_session):
    progress = Progress()
    progress.cancel()
    with pytest.raises(Cancelled):
        sync_session(load_capture(demo_session), progress=progress)


def test_progress_is_reported_in_order(demo_session):
    reports = []
    sync_session(load_capture(demo_session), progress=Progress(lambda f, m: reports.append(f)))
    assert reports == sorted(reports) and reports[-1] == 1.0 and len(reports) >= 4


# --------------------------------------------------------------------------------------------
# Envelope and cross-correlation on synthetic signals


def click_train(seconds: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros(round(seconds * RATE))
    times = np.cumsum(rng.uniform(0.08, 0.35, int(seconds / 0.1)))
    times = times[times < seconds - 0.1] + 0.05
    x[np.round(times * RATE).astype(int)] = rng.uniform(0.2, 1.0, len(times))
    return x


@pytest.mark.parametrize("delay_s", [0.0, 0.000_37, 0.012_345, -0.000_61, -1.234_567, 2.500_5])
def test_envelope_delay_of_a_click_train_to_a_small_fraction_of_a_sample(delay_s):
    clicks = click_train(6.0, seed=1)
    reference = add_room(clicks, RATE, noise_db=-60, seed=1)
    delayed = 0.3 * add_room(clicks, RATE, delay_s=delay_s, noise_db=-60, seed=2)
    delay = envelope_delay(
        onset_envelope(reference, RATE), onset_envelope(delayed, RATE), max_lag_s=3.0
    )
    assert delay.lag_s == pytest.approx(delay_s, abs=0.0001)  # 0.1 envelope sample
    assert delay.confidence > 0.5


def test_lag_of_piano_notes_in_noise_refined_on_the_onsets():
    """Noise delays the envelope's rise in the noisier track (up to a millisecond); the onsets,
    refined on the audio, pin the lag down."""
    rng = np.random.default_rng(3)
    onset = np.sort(rng.uniform(0.3, 5.5, 40))
    audio = synthesize(
        onset,
        onset + 0.3,
        rng.integers(40, 90, 40),
        rng.integers(30, 110, 40),
        rate=RATE,
        duration_s=6.0,
    )
    tracks = [
        add_room(audio, RATE, noise_db=-55, seed=1),
        0.1 * add_room(audio, RATE, delay_s=0.123_456_7, noise_db=-40, seed=2),
    ]
    envelopes = [onset_envelope(track, RATE) for track in tracks]
    delay = envelope_delay(*envelopes, max_lag_s=1.0)
    assert delay.lag_s == pytest.approx(0.123_456_7, abs=0.0015)
    onsets = [
        refine_onset_times(t, RATE, detect_onsets(e))
        for t, e in zip(tracks, envelopes, strict=True)
    ]
    lag, matched = onset_lag(*onsets, delay.lag_s)
    assert matched >= 10
    assert lag == pytest.approx(0.123_456_7, abs=0.000_05)


def test_unrelated_tracks_get_a_low_confidence():
    a = onset_envelope(add_room(click_train(6.0, seed=1), RATE, noise_db=-60), RATE)
    b = onset_envelope(add_room(click_train(6.0, seed=2), RATE, noise_db=-60), RATE)
    noise = onset_envelope(room_noise(6.0, seed=3), RATE)
    assert envelope_delay(a, b, max_lag_s=2.0).confidence < 0.3
    assert envelope_delay(a, noise, max_lag_s=2.0).confidence < 0.3
    assert envelope_delay(a, np.zeros_like(a), max_lag_s=2.0).confidence == 0.0


def alberti_bass(seconds: float, beat_s: float = 0.125) -> Notes:
    """A quantized Alberti bass (C-G-E-G ...) under a slower melody: a rhythm as regular as can
    be, whose onset envelope repeats every note."""
    onsets = np.arange(0.3, seconds - 0.3, beat_s)
    bass = np.resize([48, 55, 52, 55, 48, 57, 53, 57], len(onsets))
    melody_t = onsets[::4]
    melody = np.resize([72, 76, 79, 77, 76, 74, 72, 71], len(melody_t))
    onset = np.concatenate([onsets, melody_t])
    pitch = np.concatenate([bass, melody])
    order = np.argsort(onset, kind="stable")
    return Notes(onset[order], onset[order] + beat_s, pitch[order], 80)


def test_waveform_delay_tells_the_beats_of_a_regular_rhythm_apart():
    """The onset envelopes a beat apart agree almost as well as at the true lag (the old test
    read 0.1); the whitened waveforms do not, in another room with another microphone too."""
    notes = alberti_bass(6.0)
    audio = synthesize(notes.onset_s, notes.offset_s, notes.pitch, notes.velocity, rate=RATE)
    delay_s = 0.2137
    a = add_room(audio, RATE, noise_db=-58, seed=1)
    roomy = reverberate(
        audio, RATE, t60_s=0.8, direct_to_reverberant_db=-3, lowpass_hz=3000, seed=2
    )
    b = add_room(roomy, RATE, delay_s=delay_s, noise_db=-50, seed=2)
    envelope = envelope_delay(onset_envelope(a, RATE), onset_envelope(b, RATE), max_lag_s=2.0)
    assert envelope.confidence < 0.3
    found = waveform_delay(a, b, RATE, max_lag_s=2.0)
    assert found.confidence > 0.6
    assert found.lag_s == pytest.approx(delay_s, abs=2e-4)
    # Blocks shorter than the track give the same lag.
    blocks = waveform_delay(a, b, RATE, max_lag_s=2.0, block_s=1.5)
    assert blocks.lag_s == pytest.approx(found.lag_s, abs=1e-5)


def test_waveform_delay_of_unrelated_audio_is_unsure():
    a = synthesize(*alberti_bass(5.0)[:4], rate=RATE)
    other = alberti_bass(5.0, beat_s=0.15)
    b = synthesize(other.onset_s, other.offset_s, other.pitch + 3, other.velocity, rate=RATE)
    assert waveform_delay(a, add_room(b, RATE, seed=4), RATE, max_lag_s=2.0).confidence < 0.3
    assert waveform_delay(a, room_noise(5.0, seed=5), RATE, max_lag_s=2.0).confidence < 0.3
    assert waveform_delay(a, np.zeros_like(a), RATE, max_lag_s=2.0).confidence == 0.0


def estimate(source: str, frames: float | None, trusted: bool = True) -> OffsetEstimate:
    return OffsetEstimate(Method(source), frames, 0.8 if trusted else 0.1, trusted, "because")


def test_the_largest_agreeing_group_of_trusted_estimates_gives_the_offset():
    agree = [estimate("audio", 10.02), estimate("midi", 10.1), estimate("keypoints", 9.8)]
    chosen, note = choose_estimate(agree, 0.5)
    assert chosen is agree[0] and note == ""
    # An unsure audio estimate is not used; the MIDI is the most precise of the rest.
    unsure = [estimate("audio", 3.0, False), estimate("midi", 10.1), estimate("keypoints", 9.8)]
    chosen, note = choose_estimate(unsure, 0.5)
    assert chosen is unsure[1] and note == ""
    # Two against one: the pair wins, and the odd one is named.
    outvoted = [estimate("audio", 3.0), estimate("midi", 10.1), estimate("keypoints", 9.8)]
    chosen, note = choose_estimate(outvoted, 0.5)
    assert chosen is outvoted[1] and "audio says +3.00" in note
    # One against one: a conflict, nothing is used.
    chosen, note = choose_estimate([estimate("audio", 3.0), estimate("keypoints", 9.8)], 0.5)
    assert chosen is None and "disagree" in note and "+3.00" in note and "+9.80" in note
    # Nothing trusted: nothing used, every reason given.
    chosen, note = choose_estimate(
        [estimate("audio", 3.0, False), estimate("keypoints", None, False)], 0.5
    )
    assert chosen is None and note.count("because") == 2


def test_keypoints_find_an_offset_on_their_own(small_synthetic_session):
    from pipeline.data.keypoints2d import load_keypoints2d
    from pipeline.reconstruction.sync_keypoints import keypoint_offsets

    capture = load_capture(small_synthetic_session)
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    found = keypoint_offsets(
        keypoints, capture.calibration, capture.session.cameras, max_offset_frames=300
    )
    for name, frames in truth(small_synthetic_session)["camera_offsets"].items():
        if name == capture.session.cameras[0]:
            continue
        assert found[name].trusted, found[name].problem()
        assert found[name].offset_frames == pytest.approx(frames, abs=0.3)
        assert found[name].second_px > 1.5 * found[name].error_px


def test_envelope_has_one_sample_per_millisecond_at_any_rate():
    for rate in (48000, 44100, 16000):
        x = np.zeros(rate * 2)
        x[rate] = 1.0  # a click at 1 s
        env = onset_envelope(x, rate)
        assert len(env) == 2001
        assert abs(int(np.argmax(env)) - 1000) <= 5


# --------------------------------------------------------------------------------------------
# Onsets, pitches and the MIDI match


def piano(onset, pitch, velocity, seconds, delay_s=0.0, noise_db=-55.0):
    audio = synthesize(onset, onset + 0.25, pitch, velocity, rate=RATE, duration_s=seconds)
    return add_room(audio, RATE, delay_s=delay_s, noise_db=noise_db, seed=4)


def test_onsets_are_found_and_refined_to_a_fraction_of_a_millisecond():
    rng = np.random.default_rng(5)
    onset = 0.4 + 0.23 * np.arange(20) + rng.uniform(0, 0.05, 20)
    audio = piano(onset, rng.integers(36, 96, 20), rng.integers(40, 110, 20), 5.5, 0.000_21)
    found = refine_onset_times(audio, RATE, detect_onsets(onset_envelope(audio, RATE)))
    assert len(found) == len(onset)
    error = found.time_s - (onset + 0.000_21)
    assert np.median(np.abs(error)) < 0.0003
    assert np.max(np.abs(error)) < 0.005


def test_pitches_of_single_notes():
    pitches = np.array([33, 45, 52, 57, 60, 64, 69, 72, 76, 81, 88, 95])
    onset = 0.3 + 0.4 * np.arange(len(pitches))
    audio = piano(onset, pitches, np.full(len(pitches), 80), 5.5)
    estimated = estimate_pitches(audio, RATE, onset)
    assert estimated.shape == (len(pitches), 3)
    first = estimated[:, 0]
    assert np.mean(first == pitches) >= 0.75
    assert np.mean([p in row for p, row in zip(pitches, estimated, strict=True)]) >= 0.9


def isochronous_melody(count: int, period: float, seed: int) -> Notes:
    """A melody in strict time: shifting it by whole beats fits every onset but no pitch."""
    rng = np.random.default_rng(seed)
    onset = 1.0 + period * np.arange(count)
    return Notes(onset, onset + 0.8 * period, rng.integers(55, 85, count), 80)


def onsets_of(notes: Notes, dt: float, jitter: float, seed: int) -> AudioOnsets:
    rng = np.random.default_rng(seed)
    times = notes.onset_s + dt + rng.normal(0, jitter, len(notes))
    pitches = np.asarray(notes.pitch, np.int16)[:, None]
    return AudioOnsets(times, np.ones(len(times)), pitches)


def test_match_midi_uses_the_pitches_to_tell_beats_apart():
    notes = isochronous_melody(60, 0.125, seed=1)
    onsets = onsets_of(notes[5:55], dt=0.4321, jitter=0.001, seed=2)  # audio starts later
    match = match_midi(onsets, notes)
    assert match.offset_s == pytest.approx(0.4321, abs=0.0005)
    assert match.matched_notes == 50 and match.matched_fraction == 1.0
    assert match.confidence > 0.5
    # Without pitches every whole-beat shift fits as well: no confidence.
    blind = AudioOnsets(onsets.time_s, onsets.strength, np.full((50, 1), -1, np.int16))
    assert match_midi(blind, notes).confidence < 0.1


def test_match_midi_with_wrong_pitches_spurious_and_missing_onsets():
    rng = np.random.default_rng(7)
    onset = np.sort(rng.uniform(0.0, 30.0, 150))
    notes = Notes(onset, onset + 0.2, rng.integers(40, 90, 150), 70)
    keep = np.sort(rng.choice(150, 120, replace=False))  # a fifth of the notes unheard
    heard = onsets_of(notes[keep], dt=-2.718, jitter=0.002, seed=8)
    pitches = heard.pitches.copy()
    wrong = rng.random(len(pitches)) < 0.3
    pitches[wrong, 0] += rng.choice([-12, 7, 12], int(wrong.sum())).astype(np.int16)
    spurious = rng.uniform(-3.0, 28.0, 30)
    times = np.concatenate([heard.time_s, spurious])
    pitches = np.concatenate([pitches, rng.integers(40, 90, (30, 1)).astype(np.int16)])
    order = np.argsort(times)
    onsets = AudioOnsets(times[order], np.ones(len(times)), pitches[order])
    match = match_midi(onsets, notes)
    assert match.offset_s == pytest.approx(-2.718, abs=0.001)
    assert 0.5 < match.matched_fraction < 0.85
    assert match.residual_ms < 5.0


def test_match_midi_respects_the_offset_range():
    notes = isochronous_melody(40, 0.2, seed=3)
    onsets = onsets_of(notes, dt=12.0, jitter=0.001, seed=4)
    assert match_midi(onsets, notes).offset_s == pytest.approx(12.0, abs=0.001)
    limited = match_midi(onsets, notes, SyncOptions(max_midi_offset_s=5.0))
    assert math.isnan(limited.offset_s) or abs(limited.offset_s - 12.0) > 1.0
