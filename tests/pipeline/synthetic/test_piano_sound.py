"""The piano-like synthesizer and the room (delay + noise)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.synthetic import piano_sound
from pipeline.synthetic.piano_sound import KNEE, add_room, soft_clip, synthesize

RATE = 48000


def note(pitch=69, velocity=80, onset=0.0, offset=1.0, **kw) -> np.ndarray:
    return synthesize([onset], [offset], [pitch], [velocity], **kw)


def rms(x: np.ndarray, t0: float, t1: float) -> float:
    return float(np.sqrt(np.mean(x[round(t0 * RATE) : round(t1 * RATE)].astype(float) ** 2)))


def peak_hz(x: np.ndarray, lo: float, hi: float) -> float:
    """Frequency (Hz) of the largest spectral peak in [lo, hi], to a small fraction of a bin."""
    size = 1 << 21
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x)), size))
    freq = np.fft.rfftfreq(size, 1 / RATE)
    band = np.flatnonzero((freq >= lo) & (freq <= hi))
    k = band[np.argmax(spectrum[band])]
    a, b, c = np.log(spectrum[k - 1 : k + 2])
    return float(freq[k] + 0.5 * (a - c) / (a - 2 * b + c) * RATE / size)


def centroid_hz(x: np.ndarray) -> float:
    spectrum = np.abs(np.fft.rfft(x))
    freq = np.fft.rfftfreq(len(x), 1 / RATE)
    return float(np.sum(freq * spectrum) / np.sum(spectrum))


# -- pitch --------------------------------------------------------------------------------------


def test_a4_sounds_at_440_hz():
    x = note(69, 80, 0.0, 2.0, duration_s=2.0)
    assert peak_hz(x, 20, 20000) == pytest.approx(440.0, abs=1.0)
    assert peak_hz(x, 430, 450) == pytest.approx(440.0, abs=0.05)


def test_partials_are_slightly_sharp():
    # f_n = n f sqrt(1 + B n^2) / sqrt(1 + B): the second partial is a little above 880 Hz.
    x = note(69, 120, 0.0, 2.0, duration_s=2.0)
    second = peak_hz(x, 870, 895)
    assert 880.05 < second < 882.0


@pytest.mark.parametrize("pitch", [21, 45, 60, 84, 108])
def test_every_key_sounds_at_its_pitch(pitch):
    x = note(pitch, 100, 0.0, 1.0, duration_s=1.0)
    f0 = 440.0 * 2 ** ((pitch - 69) / 12)
    assert peak_hz(x, f0 * 0.97, f0 * 1.03) == pytest.approx(f0, rel=1e-3)


# -- loudness, brightness, envelope -------------------------------------------------------------


def test_louder_and_brighter_with_velocity():
    levels = [note(60, v, 0.0, 1.0, duration_s=1.0) for v in (20, 50, 90, 127)]
    loudness = [rms(x, 0.0, 0.5) for x in levels]
    assert loudness == sorted(loudness) and loudness[-1] > 10 * loudness[0]
    brightness = [centroid_hz(x[: RATE // 2]) for x in levels]
    assert brightness == sorted(brightness)
    assert note(60, 0, 0.0, 1.0, duration_s=1.0).max() == 0


def test_silence_before_the_onset_and_a_click_at_it():
    x = note(60, 90, 0.25, 1.0, duration_s=1.0)
    start = round(0.25 * RATE)
    assert np.all(x[:start] == 0)
    assert np.abs(x[start : start + RATE // 200]).max() > 0.01
    # The hammer noise: high frequencies at the onset, far more than in the ringing tone after.
    highs = np.diff(x)  # a crude high-pass
    onset_energy = np.sum(highs[start : start + RATE // 100] ** 2)
    later_energy = np.sum(highs[start + RATE // 10 : start + RATE // 10 + RATE // 100] ** 2)
    assert onset_energy > 20 * later_energy


def test_two_stage_decay_faster_for_higher_keys():
    def decay_db_per_s(x, t0, t1):
        return 20 * np.log10(rms(x, t0, t0 + 0.05) / rms(x, t1, t1 + 0.05)) / (t1 - t0)

    low = note(48, 100, 0.0, 4.0, duration_s=4.0)
    high = note(84, 100, 0.0, 4.0, duration_s=4.0)
    # Prompt sound first, slower aftersound later.
    assert decay_db_per_s(low, 0.05, 0.5) > 1.5 * decay_db_per_s(low, 2.5, 3.5)
    assert decay_db_per_s(high, 0.05, 0.5) > decay_db_per_s(low, 0.05, 0.5)
    assert decay_db_per_s(high, 1.0, 2.0) > decay_db_per_s(low, 1.0, 2.0)


def test_damper_silences_the_note_after_its_offset():
    x = note(60, 100, 0.0, 0.5, duration_s=2.0)
    held = rms(x, 0.4, 0.5)
    assert rms(x, 0.5 + piano_sound.RELEASE_S * 0.7, 0.5 + piano_sound.RELEASE_S) < 1e-2 * held
    assert np.all(x[round((0.5 + piano_sound.RELEASE_S) * RATE) + 2 :] == 0)


def test_sustain_pedal_holds_the_note_until_it_is_released():
    free = note(60, 100, 0.0, 0.5, duration_s=2.0)
    pedal = note(60, 100, 0.0, 0.5, duration_s=2.0, sustain=[(0.2, 1.2)])
    np.testing.assert_array_equal(free[: RATE // 2], pedal[: RATE // 2])
    assert rms(pedal, 1.0, 1.2) > 0.2 * rms(pedal, 0.4, 0.5)
    assert np.all(pedal[round((1.2 + piano_sound.RELEASE_S) * RATE) + 2 :] == 0)
    # A pedal pressed after the key was let go does not catch the note.
    late = note(60, 100, 0.0, 0.5, duration_s=2.0, sustain=[(0.7, 1.5)])
    np.testing.assert_array_equal(late, free)


def test_release_times_follow_pedal_and_repeated_keys():
    onset = np.array([0.0, 0.1, 1.0, 3.0])
    offset = np.array([0.5, 0.3, 1.2, 3.5])
    pitch = np.array([60, 62, 60, 60])
    pedal = piano_sound._merge_intervals([(1.1, 2.0), (0.2, 0.4), (1.5, 2.5)])
    np.testing.assert_array_equal(pedal, [[0.2, 0.4], [1.1, 2.5]])
    release = piano_sound._release_times(onset, offset, pitch, pedal)
    # 0: let go at 0.5, no pedal then. 1: let go at 0.3, the pedal is down until 0.4.
    # 2: the pedal holds it until 2.5, before its key is struck again at 3.0.
    np.testing.assert_allclose(release, [0.5, 0.4, 2.5, 3.5])
    # Pedal down throughout: a note rings until its key is struck again.
    restruck = piano_sound._release_times(onset, offset, pitch, np.array([[0.0, 5.0]]))
    np.testing.assert_allclose(restruck, [1.0, 5.0, 3.0, 5.0])


# -- mixing, level, determinism -----------------------------------------------------------------


def test_a_chord_is_the_sum_of_its_notes():
    pitches = [48, 55, 64, 67, 72]
    velocities = [70, 60, 90, 80, 100]
    chord = synthesize([0.1] * 5, [1.0] * 5, pitches, velocities, duration_s=1.5)
    notes = [note(p, v, 0.1, 1.0, duration_s=1.5) for p, v in zip(pitches, velocities, strict=True)]
    np.testing.assert_allclose(chord, np.sum(notes, axis=0), atol=1e-6)


def test_fortissimo_chord_does_not_clip():
    pitches = [36, 48, 55, 60, 64, 67, 72, 76, 79, 84]
    chord = synthesize(np.zeros(10), np.ones(10), pitches, np.full(10, 127))
    assert 0.2 < np.abs(chord).max() < KNEE  # loud, and still in the linear range
    assert chord.dtype == np.float32


def test_a_piece_renders_within_range_and_follows_velocity():
    rng = np.random.default_rng(3)
    onset = np.sort(rng.uniform(0, 20, 300))
    offset = onset + rng.uniform(0.1, 1.0, 300)
    pitch = rng.integers(30, 96, 300)
    pedal = [(t, t + 1.8) for t in np.arange(0, 20, 2.0)]
    loud = synthesize(onset, offset, pitch, np.full(300, 110), sustain=pedal, duration_s=20)
    soft = synthesize(onset, offset, pitch, np.full(300, 40), sustain=pedal, duration_s=20)
    assert loud.shape == (20 * RATE,) and np.abs(loud).max() < 1
    assert np.sqrt(np.mean(loud**2)) > 4 * np.sqrt(np.mean(soft**2))  # no per-file normalising


def test_deterministic_for_a_seed():
    args = ([0.0, 0.2], [0.5, 0.9], [60, 67], [90, 70])
    a = synthesize(*args, seed=4)
    np.testing.assert_array_equal(a, synthesize(*args, seed=4))
    assert not np.array_equal(a, synthesize(*args, seed=5))


def test_default_duration_covers_the_last_note():
    x = synthesize([0.0, 1.0], [0.5, 1.5], [60, 64], [80, 80])
    end = 1.5 + piano_sound.RELEASE_S + piano_sound.TAIL_S
    assert len(x) == pytest.approx(end * RATE, abs=3)
    assert synthesize([], [], [], []).shape == (0,)
    assert synthesize([], [], [], [], duration_s=0.5).shape == (RATE // 2,)


def test_notes_starting_before_zero_are_cut():
    whole = note(60, 90, 0.0, 1.0, duration_s=1.5)
    early = note(60, 90, -0.5, 0.5, duration_s=1.0)
    np.testing.assert_allclose(early, whole[RATE // 2 :], atol=1e-6)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([0.0], [0.5, 1.0], [60], [80]), "same length"),
        (([1.0], [0.5], [60], [80]), "end before they start"),
        (([0.0], [0.5], [128], [80]), "0..127"),
        (([np.nan], [0.5], [60], [80]), "finite"),
    ],
)
def test_bad_notes_are_refused(args, match):
    with pytest.raises(ValueError, match=match):
        synthesize(*args)


def test_soft_clip_is_linear_below_the_knee():
    x = np.linspace(-1.5, 1.5, 1001, dtype=np.float32)
    y = soft_clip(x)
    inside = np.abs(x) <= KNEE
    np.testing.assert_array_equal(y[inside], x[inside])
    assert np.all(np.abs(y) < 1) and np.all(np.diff(y) > 0)
    assert np.abs(soft_clip(np.array([-50.0, 50.0]))).max() <= 1


# -- room ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("delay_s", [0.0123456, 0.5 / RATE, -0.0031234, 0.0])
def test_fractional_delay_moves_a_click(delay_s):
    k = 20_000
    click = np.zeros(RATE, np.float32)
    click[k] = 1.0
    moved = add_room(click, RATE, delay_s=delay_s, noise_db=None)
    assert moved.shape == click.shape and moved.dtype == np.float32
    # Peak position, refined on the band-limited pulse with a parabola.
    i = int(np.argmax(moved))
    a, b, c = moved[i - 1 : i + 2].astype(float)
    position = i + 0.5 * (a - c) / (a - 2 * b + c)
    assert abs(position / RATE - (k / RATE + delay_s)) < 1e-4  # within 0.1 ms
    # Exactly where asked: the band-limited pulse is a sinc centred at k + delay.
    centre = k + round(delay_s * RATE)
    n = np.arange(centre - 50, centre + 51)
    np.testing.assert_allclose(moved[n], np.sinc(n - k - delay_s * RATE), atol=2e-3)


def test_delay_preserves_a_band_limited_signal():
    def windowed_tone(n: np.ndarray) -> np.ndarray:  # n: sample positions, any real
        window = np.where(
            (n >= 0) & (n <= RATE - 1), 0.5 - 0.5 * np.cos(2 * np.pi * n / (RATE - 1)), 0
        )
        return np.sin(2 * np.pi * 1000 * n / RATE) * window

    n = np.arange(RATE, dtype=float)
    shift = 0.01 * RATE + 0.3  # samples
    moved = add_room(windowed_tone(n), RATE, delay_s=shift / RATE, noise_db=None)
    assert np.max(np.abs(moved - windowed_tone(n - shift))) < 1e-4


def test_room_noise_level_and_seed():
    silence = np.zeros(RATE, np.float32)
    noise = add_room(silence, RATE, noise_db=-40, seed=1)
    assert 20 * np.log10(np.sqrt(np.mean(noise.astype(float) ** 2))) == pytest.approx(-40, abs=0.1)
    np.testing.assert_array_equal(noise, add_room(silence, RATE, noise_db=-40, seed=1))
    assert not np.array_equal(noise, add_room(silence, RATE, noise_db=-40, seed=2))
    # Pink: more energy per hertz low than high.
    spectrum = np.abs(np.fft.rfft(noise)) ** 2
    assert spectrum[100:200].mean() > 10 * spectrum[10_000:20_000].mean()
