"""The filter stage: zero-phase Butterworth low-pass per joint coordinate, gaps, spikes, the
stage's reading and writing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.progress import Cancelled, Progress
from pipeline.reconstruction.filtering import (
    DEFAULT_CUTOFF_HZ,
    FilterResult,
    filter_joints,
    filter_parameters,
    lowpass_runs,
    read_joints_npz,
    run_filter,
    write_filtered,
)
from pipeline.stages import STAGES

FPS = 59.94


def _joints_from(signal: np.ndarray) -> np.ndarray:
    """(F, 2, 21, 3) joints that all follow ``signal`` (F,), each offset by its index."""
    offsets = np.arange(2 * 21 * 3, dtype=float).reshape(2, 21, 3) * 0.01
    return signal[:, None, None, None] + offsets


def _sine(frequency_hz: float, frames: int = 600, amplitude: float = 0.02) -> np.ndarray:
    t = np.arange(frames) / FPS
    return amplitude * np.sin(2 * np.pi * frequency_hz * t)


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean(np.square(a))))


def test_noise_on_a_sine_is_reduced():
    rng = np.random.default_rng(0)
    clean = _joints_from(_sine(1.5))
    noisy = clean + rng.normal(0.0, 0.002, clean.shape)
    filtered = filter_joints(noisy, FPS, cutoff_hz=5.0)
    assert filtered.shape == clean.shape and filtered.dtype == np.float32
    # White noise keeps about sqrt(5 / 30) of its RMS below a 5 Hz cutoff at 60 fps.
    assert _rms(filtered - clean) < 0.55 * _rms(noisy - clean)


def test_noise_on_a_random_walk_is_reduced():
    rng = np.random.default_rng(1)
    walk = np.cumsum(rng.normal(0.0, 0.0005, (900, 2, 21, 3)), axis=0)
    # A smooth random motion: the walk low-passed well below the cutoff.
    smooth = filter_joints(walk, FPS, cutoff_hz=2.0, spike_factor=None).astype(float)
    noisy = smooth + rng.normal(0.0, 0.002, smooth.shape)
    filtered = filter_joints(noisy, FPS, cutoff_hz=5.0)
    assert _rms(filtered - smooth) < 0.6 * _rms(noisy - smooth)


def test_zero_phase_no_lag():
    signal = _sine(2.0)
    filtered = filter_joints(_joints_from(signal), FPS, cutoff_hz=8.0)[:, 0, 0, 0]
    inner = slice(60, -60)
    # A causal 4th-order filter would lag a 2 Hz sine by several frames; this one does not.
    assert np.max(np.abs(filtered[inner] - signal[inner])) < 0.01 * 0.02
    lags = np.arange(-5, 6)
    correlation = [np.dot(np.roll(filtered, -lag)[inner], signal[inner]) for lag in lags]
    assert lags[int(np.argmax(correlation))] == 0


def test_symmetric_pulse_stays_centred():
    frames = np.arange(301)
    pulse = 0.03 * np.exp(-0.5 * ((frames - 150) / 4.0) ** 2)
    filtered = filter_joints(_joints_from(pulse), FPS, cutoff_hz=5.0, spike_factor=None)
    out = filtered[:, 1, 7, 2] - filtered[0, 1, 7, 2]
    centroid = np.sum(frames * out) / np.sum(out)
    assert abs(centroid - 150) < 0.05
    assert out.max() < pulse.max()  # it did smooth


@pytest.mark.parametrize("order", [2, 4])
def test_cutoff_passes_below_and_stops_above(order):
    cutoff = 8.0

    def gain(frequency: float) -> float:
        signal = _sine(frequency, frames=1200)
        out = filter_joints(
            _joints_from(signal), FPS, cutoff_hz=cutoff, order=order, spike_factor=None
        )
        inner = slice(200, -200)
        return _rms(out[inner, 0, 0, 0]) / _rms(signal[inner])

    assert gain(cutoff / 4) > 0.97
    # Forward and backward: the magnitude response is squared, -6 dB at the cutoff.
    assert gain(cutoff) == pytest.approx(0.5, abs=0.03)
    assert gain(2.5 * cutoff) < 0.02
    assert gain(cutoff / 4) > gain(cutoff) > gain(2 * cutoff)


def test_higher_cutoff_keeps_more_of_a_fast_motion():
    signal = _joints_from(_sine(9.0))
    low = filter_joints(signal, FPS, cutoff_hz=6.0)
    high = filter_joints(signal, FPS, cutoff_hz=18.0)
    assert _rms(high - signal) < 0.3 * _rms(low - signal)


def test_short_gaps_are_bridged_and_long_ones_left_empty():
    rng = np.random.default_rng(2)
    clean = _joints_from(_sine(1.0))
    noisy = clean + rng.normal(0.0, 0.001, clean.shape)
    noisy[100:106, 0, 3] = np.nan  # 6 frames: bridged
    noisy[300:360, 1, 8] = np.nan  # 60 frames: too long
    noisy[:4, 1, 2] = np.nan  # before the first sample: never extrapolated
    noisy[-3:, 0, 20] = np.nan
    out = filter_joints(noisy, FPS, max_gap_frames=12)
    assert np.isfinite(out[100:106, 0, 3]).all()
    assert np.abs(out[100:106, 0, 3] - clean[100:106, 0, 3]).max() < 0.003
    assert np.isnan(out[300:360, 1, 8]).all()
    assert np.isfinite(out[299, 1, 8]).all() and np.isfinite(out[360, 1, 8]).all()
    assert np.isnan(out[:4, 1, 2]).all() and np.isfinite(out[4:, 1, 2]).all()
    assert np.isnan(out[-3:, 0, 20]).all()
    # Nothing else became NaN.
    expected_nan = np.isnan(noisy).any(axis=-1)
    expected_nan[100:106, 0, 3] = False
    assert np.array_equal(np.isnan(out).any(axis=-1), expected_nan)
    bridged = run_filter(noisy, fps=FPS, max_gap_frames=12).bridged
    assert np.array_equal(
        np.flatnonzero(bridged.reshape(len(bridged), -1).any(axis=1)), range(100, 106)
    )
    assert bridged[100:106, 0, 3].all() and bridged.sum() == 6


def test_the_two_sides_of_a_long_gap_are_filtered_apart():
    signal = np.zeros(400)
    signal[200:] = 0.05  # a jump hidden in a long gap
    xyz = _joints_from(signal)
    xyz[180:220] = np.nan
    out = filter_joints(xyz, FPS, max_gap_frames=12, spike_factor=None)
    # Filtering across the gap would blur the step into the frames next to it.
    assert np.abs(out[:180, 0, 0, 0] - xyz[:180, 0, 0, 0]).max() < 1e-6
    assert np.abs(out[220:, 0, 0, 0] - xyz[220:, 0, 0, 0]).max() < 1e-6


def test_max_gap_zero_bridges_nothing():
    xyz = _joints_from(_sine(1.0))
    xyz[50:52, 0, 0] = np.nan
    out = filter_joints(xyz, FPS, max_gap_frames=0)
    assert np.isnan(out[50:52, 0, 0]).all()


def test_a_partly_missing_joint_counts_as_missing():
    xyz = _joints_from(_sine(1.0))
    xyz[50:70, 0, 0, 1] = np.nan  # only y
    out = filter_joints(xyz, FPS, max_gap_frames=5)
    assert np.isnan(out[50:70, 0, 0]).all()


@pytest.mark.parametrize("length", [1, 2, 3, 5, 10, 20])
def test_runs_too_short_for_full_padding(length):
    rng = np.random.default_rng(length)
    xyz = np.full((200, 2, 21, 3), np.nan)
    xyz[50 : 50 + length] = 0.1 + rng.normal(0.0, 0.001, (length, 2, 21, 3))
    out = filter_joints(xyz, FPS, max_gap_frames=0)
    run = out[50 : 50 + length]
    assert np.isfinite(run).all()
    assert np.isnan(out[:50]).all() and np.isnan(out[50 + length :]).all()
    assert np.abs(run - 0.1).max() < 0.01
    if length == 1:
        assert np.allclose(run, xyz[50:51])


def test_lowpass_runs_filters_each_run_alone():
    from scipy.signal import butter, sosfiltfilt

    sos = butter(4, 8.0, fs=FPS, output="sos")
    rng = np.random.default_rng(3)
    series = rng.normal(size=(120, 3))
    valid = np.ones(120, dtype=bool)
    valid[40:60] = False
    out = lowpass_runs(series, valid, sos)
    assert np.isnan(out[40:60]).all()
    assert np.allclose(out[60:], sosfiltfilt(sos, series[60:], axis=0))
    assert np.allclose(out[:40], sosfiltfilt(sos, series[:40], axis=0))


def test_spikes_are_dropped_before_filtering():
    rng = np.random.default_rng(4)
    clean = _joints_from(_sine(1.0))
    noisy = clean + rng.normal(0.0, 0.001, clean.shape)
    spikes = rng.random(noisy.shape[:3]) < 0.005
    noisy[spikes] += rng.choice([-1.0, 1.0], (spikes.sum(), 3)) * 0.05
    kept = filter_joints(noisy, FPS, spike_factor=None)
    result = run_filter(noisy, fps=FPS)
    assert _rms(result.xyz - clean) < 0.5 * _rms(kept - clean)
    assert np.isfinite(result.xyz).all()  # the dropped samples were bridged
    assert result.spikes[spikes].all()  # every planted spike found
    assert (result.spikes & ~spikes).mean() < 0.002  # and few good samples lost
    assert np.array_equal(result.bridged, result.spikes)


def test_clean_data_loses_no_samples_to_spike_removal():
    clean = _joints_from(_sine(1.0))
    result = run_filter(clean, fps=FPS)
    assert not result.spikes.any() and not result.bridged.any()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"cutoff_hz": FPS / 2},
        {"cutoff_hz": -1.0},
        {"order": 0},
        {"max_gap_frames": -1},
        {"spike_factor": 0.5},
    ],
)
def test_bad_parameters_are_refused(kwargs):
    with pytest.raises(ValueError):
        filter_joints(np.zeros((10, 2, 21, 3)), FPS, **kwargs)


def test_bad_shape_is_refused():
    with pytest.raises(ValueError, match=r"\(F, 2, 21, 3\)"):
        filter_joints(np.zeros((10, 21, 3)), FPS)


def test_parameters_resolve_defaults():
    params = filter_parameters(FPS)
    assert params["cutoff_hz"] == DEFAULT_CUTOFF_HZ
    assert params["max_gap_frames"] == 6
    assert filter_parameters(30.0)["max_gap_frames"] == 3
    assert filter_parameters(30.0)["cutoff_hz"] == pytest.approx(12.0)


# ------------------------------------------------------------------------------ the stage


def _session(tmp_path, fps=FPS):
    root = tmp_path / "session"
    root.mkdir()
    data = {
        "format": "furelise-session",
        "version": 1,
        "fps": fps,
        "cameras": ["cam0", "cam1"],
        "videos": {},
        "midi": "performance.mid",
        "calibration": "calibration.toml",
        "sync": {"camera_offsets": {"cam0": 0.0, "cam1": 0.0}, "midi_offset_s": 0.0},
    }
    (root / "session.json").write_text(json.dumps(data), encoding="utf-8")
    return root


def _write_keypoints3d(root, xyz):
    path = STAGES["triangulate"].result_path(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, xyz=xyz.astype(np.float32))
    return path


def test_stage_reads_the_session_and_writes_filtered(tmp_path):
    root = _session(tmp_path, fps=30.0)
    rng = np.random.default_rng(5)
    xyz = _joints_from(_sine(0.5, frames=200)) + rng.normal(0.0, 0.001, (200, 2, 21, 3))
    _write_keypoints3d(root, xyz)
    result = run_filter(root)
    assert isinstance(result, FilterResult)
    assert result.fps == 30.0 and result.max_gap_frames == 3
    assert np.allclose(result.xyz, filter_joints(xyz, 30.0), atol=1e-7)
    assert result.parameters == filter_parameters(30.0)
    assert result.summary_lines()
    assert not STAGES["filter"].result_path(root).exists()  # computing writes nothing
    written = write_filtered(root, result)
    assert written == STAGES["filter"].result_path(root)
    with np.load(written) as data:
        assert sorted(data.files) == ["bridged", "spikes", "xyz"]
        assert data["xyz"].dtype == np.float32
        assert np.array_equal(data["xyz"], result.xyz, equal_nan=True)
        assert np.array_equal(data["bridged"], result.bridged)
        assert np.array_equal(data["spikes"], result.spikes)
    assert np.array_equal(read_joints_npz(written), result.xyz, equal_nan=True)


def test_missing_or_bad_keypoints3d_is_an_input_error(tmp_path):
    root = _session(tmp_path)
    with pytest.raises(InputError, match=r"keypoints3d\.npz: does not exist"):
        run_filter(root)
    path = _write_keypoints3d(root, np.zeros((10, 21, 3)))
    with pytest.raises(InputError, match=r"keypoints3d\.npz: 'xyz' must be"):
        run_filter(root)
    np.savez(path, other=np.zeros(3))
    with pytest.raises(InputError, match="has no array 'xyz'"):
        run_filter(root)
    path.write_bytes(b"not a zip")
    with pytest.raises(InputError, match=r"is not an \.npz file"):
        run_filter(root)


def test_array_source_needs_fps():
    with pytest.raises(ValueError, match="fps"):
        run_filter(np.zeros((10, 2, 21, 3)))


def test_progress_is_reported_and_cancellation_raises():
    reports = []
    xyz = _joints_from(_sine(1.0, frames=100))
    run_filter(xyz, fps=FPS, progress=Progress(lambda f, m: reports.append(f)))
    assert reports and reports[-1] == 1.0 and reports == sorted(reports)

    progress = Progress(lambda f, m: progress.cancel())
    with pytest.raises(Cancelled):
        run_filter(xyz, fps=FPS, progress=progress)
