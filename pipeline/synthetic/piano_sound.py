"""A piano-like synthesizer: what the cameras of a synthetic capture session hear.

Each note is a handful of slightly inharmonic partials with a two-stage exponential decay, a
fast attack and a short broadband hammer noise (so that an onset-strength detector finds the
onsets), damped at the note-off or at the pedal's release. It is not a realistic piano; it is
a signal with a piano's timing and spectral features, for testing audio sync and onset detection.

Loudness follows velocity through one fixed gain (no per-file normalisation), chosen so that
fortissimo chords stay below full scale; a soft clipper above :data:`KNEE` is only a safety.

Speed: every strike of a key sounds the same up to gain and brightness, so each key's waveform
is computed once per piece (two spectral tilts, mixed per note by velocity) and every note is a
scaled copy of it, cut by its damper. Rendering costs about the length of the sounding notes,
not their number times the partials.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.fft
import scipy.signal

#: Fixed output gain: a 10-note fortissimo chord peaks near 0.5 (docs/video.md).
GAIN = 0.15
#: Above this magnitude the output is soft-clipped with tanh (below it, the output is linear).
KNEE = 0.8
#: Partials per note at most (fewer where they would pass :data:`MAX_PARTIAL_HZ`).
MAX_PARTIALS = 16
MAX_PARTIAL_HZ = 12_000.0
#: Hammer strike position as a fraction of the string: partials near multiples of 1/x are weak.
HAMMER_POSITION = 1 / 8
#: Damper: time (s) for a released note to fall by 60 dB.
RELEASE_S = 0.1
#: Attack time (s), from fortissimo to pianissimo.
ATTACK_S = (0.002, 0.005)
#: Hammer noise: decay time constant (s), burst length (s), level relative to the tone.
HAMMER_TAU_S = 0.0015
HAMMER_LENGTH_S = 0.012
HAMMER_LEVEL = 0.5
#: A note is rendered until it has decayed by this much (dB below its start), at most MAX_NOTE_S.
FLOOR_DB = -60.0
MAX_NOTE_S = 30.0
#: Silence (s) after the last note's end when ``duration_s`` is not given.
TAIL_S = 0.1

_LN_1000 = np.log(1000.0)  # -60 dB, as a number of time constants


def synthesize(
    onset_s: Sequence[float] | np.ndarray,
    offset_s: Sequence[float] | np.ndarray,
    pitch: Sequence[int] | np.ndarray,
    velocity: Sequence[int] | np.ndarray,
    *,
    rate: int = 48000,
    duration_s: float | None = None,
    sustain: Sequence[tuple[float, float]] | None = None,
    seed: int = 0,
) -> np.ndarray:
    """Render notes as a piano-like mono signal.

    Parameters
    ----------
    onset_s, offset_s
        ``(N,)`` note-on and note-off times (s); ``offset_s >= onset_s``. Onsets before 0 are
        cut at 0.
    pitch
        ``(N,)`` MIDI pitch, 0..127 (the piano's 21..108; A4 = 69 sounds at 440 Hz).
    velocity
        ``(N,)`` MIDI velocity, 0..127 (0 is silent). Amplitude goes as ``(v / 127) ** 2`` and
        louder notes are brighter.
    rate
        Sample rate (Hz).
    duration_s
        Length of the output (s); by default until the last note has died away.
    sustain
        Sustain-pedal intervals ``(start_s, end_s)``: a note whose note-off falls inside one is
        damped at that interval's end instead. Overlapping intervals are merged.
    seed
        Seeds the partials' phases and the hammer noise. A note's sound depends only on the
        seed, its pitch, onset, velocity and release, so a chord is exactly the sum of its notes
        (below the soft-clip knee).

    Returns
    -------
    numpy.ndarray
        ``(n,)`` float32 in (-1, 1), ``n = round(duration_s * rate)``.
    """
    onset, offset, pitch_, velocity_ = _check_notes(onset_s, offset_s, pitch, velocity)
    release = _release_times(onset, offset, pitch_, _merge_intervals(sustain))
    start = np.round(onset * rate).astype(np.int64)
    note_len = _note_lengths(start, release, pitch_, rate)
    if duration_s is None:
        end = int((start + note_len).max(initial=0))
        n = max(end, 0) + round(TAIL_S * rate) if len(onset) else 0
    else:
        if not np.isfinite(duration_s) or duration_s < 0:
            raise ValueError(f"duration_s must be a non-negative number, got {duration_s}")
        n = round(duration_s * rate)
    out = np.zeros(n, np.float32)
    for key in np.unique(pitch_):
        notes = np.flatnonzero((pitch_ == key) & (start < n) & (start + note_len > 0))
        if len(notes) == 0:
            continue
        length = int(note_len[notes].max())
        soft, bright = _key_templates(int(key), length, rate, seed)
        for j in notes:
            _add_note(
                out,
                soft,
                bright,
                int(key),
                int(start[j]),
                int(note_len[j]),
                release[j] - onset[j],
                int(velocity_[j]),
                rate,
                seed,
            )
    return soft_clip(GAIN * out) if n else out


def soft_clip(x: np.ndarray, knee: float = KNEE) -> np.ndarray:
    """Identity below ``knee``; above it, tanh approaches 1 with a continuous slope.

    Parameters
    ----------
    x
        ``(...)`` float signal.

    Returns
    -------
    numpy.ndarray
        ``(...)`` float32 with ``|y| < 1``.
    """
    x = np.asarray(x, dtype=np.float32)
    magnitude = np.abs(x)
    over = magnitude > knee
    if not over.any():
        return x
    y = x.copy()
    squashed = knee + (1 - knee) * np.tanh((magnitude[over] - knee) / (1 - knee))
    y[over] = np.sign(x[over]) * squashed
    return y


def add_room(
    signal: np.ndarray,
    rate: int,
    *,
    delay_s: float = 0.0,
    noise_db: float | None = -60.0,
    seed: int = 0,
) -> np.ndarray:
    """Delay a signal by any fraction of a sample and add background noise.

    Parameters
    ----------
    signal
        ``(n,)`` float signal.
    rate
        Sample rate (Hz).
    delay_s
        Delay (s), any real number; negative advances. The output keeps length ``n``: what is
        pushed past either end is dropped, and zeros come in.
    noise_db
        RMS of the added noise in dB relative to full scale (``None``: no noise). The noise is
        pink above 50 Hz (like a room's), flat below.
    seed
        Seeds the noise.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` float32.

    Notes
    -----
    The delay is a phase shift in the frequency domain (an ideal band-limited delay, exact for
    a band-limited signal), on a zero-padded copy so that nothing wraps around.
    """
    signal = np.asarray(signal, dtype=np.float64)
    if signal.ndim != 1:
        raise ValueError(f"signal must be (n,), got {signal.shape}")
    n = len(signal)
    out = _fractional_delay(signal, delay_s * rate) if delay_s else signal.copy()
    if noise_db is not None and n:
        out += _room_noise(n, rate, noise_db, seed)
    return out.astype(np.float32)


def reverberate(
    signal: np.ndarray,
    rate: int,
    *,
    t60_s: float = 0.7,
    direct_to_reverberant_db: float = 0.0,
    lowpass_hz: float | None = None,
    seed: int = 0,
) -> np.ndarray:
    """A room and a microphone of their own: the direct sound, a diffuse tail, a tone colour.

    Parameters
    ----------
    signal
        ``(n,)`` the direct sound at the microphone.
    rate
        Sample rate (Hz).
    t60_s
        Time (s) for the tail to fall by 60 dB.
    direct_to_reverberant_db
        Energy of the direct sound over the tail's (dB): about 0 a metre or two from a piano in
        a studio, negative farther away.
    lowpass_hz
        A first-order low-pass on half of the output (a duller microphone), or ``None``.
    seed
        Seeds the tail: two microphones in one room hear different tails.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` float32: the direct sound (unit gain, no delay) plus the tail, which starts
        3 ms after it (the first reflections) as exponentially decaying noise.
    """
    x = np.asarray(signal, dtype=np.float64)
    rng = np.random.default_rng([seed, 0x2E7B])
    length = max(int(t60_s * rate), 1)
    t = np.arange(length) / rate
    tail = rng.standard_normal(length) * np.exp(-3 * np.log(10) * t / t60_s)
    tail[: int(0.003 * rate)] = 0.0
    energy = float(np.sum(tail**2))
    if energy > 0:
        tail *= np.sqrt(10 ** (-direct_to_reverberant_db / 10) / energy)
    tail[0] = 1.0
    out = scipy.signal.fftconvolve(x, tail)[: len(x)]
    if lowpass_hz is not None:
        sos = scipy.signal.butter(1, lowpass_hz, "lowpass", fs=rate, output="sos")
        out = 0.5 * out + 0.5 * scipy.signal.sosfilt(sos, out)
    return out.astype(np.float32)


# --------------------------------------------------------------------------------------------
# Notes and their timing


def _check_notes(
    onset_s: Sequence[float] | np.ndarray,
    offset_s: Sequence[float] | np.ndarray,
    pitch: Sequence[int] | np.ndarray,
    velocity: Sequence[int] | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    onset = np.asarray(onset_s, dtype=np.float64).ravel()
    offset = np.asarray(offset_s, dtype=np.float64).ravel()
    pitch_ = np.asarray(pitch).ravel()
    velocity_ = np.asarray(velocity).ravel()
    if not len(onset) == len(offset) == len(pitch_) == len(velocity_):
        raise ValueError(
            "onset_s, offset_s, pitch and velocity must have the same length, got "
            f"{len(onset)}, {len(offset)}, {len(pitch_)}, {len(velocity_)}"
        )
    if not (np.all(np.isfinite(onset)) and np.all(np.isfinite(offset))):
        raise ValueError("note times must be finite")
    if np.any(offset < onset):
        raise ValueError(f"{int(np.sum(offset < onset))} notes end before they start")
    if np.any((pitch_ < 0) | (pitch_ > 127)) or np.any((velocity_ < 0) | (velocity_ > 127)):
        raise ValueError("pitch and velocity must be in 0..127")
    return onset, offset, pitch_.astype(np.int64), velocity_.astype(np.int64)


def _merge_intervals(sustain: Sequence[tuple[float, float]] | None) -> np.ndarray:
    """``(M, 2)`` sorted, disjoint pedal intervals (s)."""
    if sustain is None or len(sustain) == 0:
        return np.zeros((0, 2))
    intervals = np.asarray(sustain, dtype=np.float64).reshape(-1, 2)
    if np.any(intervals[:, 1] < intervals[:, 0]):
        raise ValueError("a sustain interval ends before it starts")
    intervals = intervals[np.argsort(intervals[:, 0])]
    merged = [list(intervals[0])]
    for start, end in intervals[1:]:
        if start <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], end)
        else:
            merged.append([start, end])
    return np.array(merged)


def _release_times(
    onset: np.ndarray, offset: np.ndarray, pitch: np.ndarray, pedal: np.ndarray
) -> np.ndarray:
    """``(N,)`` time (s) the damper falls on each note."""
    release = offset.copy()
    if len(pedal):
        k = np.searchsorted(pedal[:, 0], offset, side="right") - 1
        held = (k >= 0) & (offset < pedal[np.maximum(k, 0), 1])
        release[held] = pedal[k[held], 1]
    # Striking a key again stops its string's previous note (the hammer meets the string) before
    # the new one sounds; without this a pedalled repeated note would pile up copies.
    order = np.lexsort((onset, pitch))
    same_key = pitch[order][1:] == pitch[order][:-1]
    following = order[1:][same_key]
    previous = order[:-1][same_key]
    release[previous] = np.maximum(np.minimum(release[previous], onset[following]), onset[previous])
    return release


def _note_lengths(
    start: np.ndarray, release: np.ndarray, pitch: np.ndarray, rate: int
) -> np.ndarray:
    """``(N,)`` samples to render from each onset: to the damper's -60 dB or the natural one."""
    onset = start / rate
    damped = release - onset + RELEASE_S
    natural = np.minimum(_slow_tau(pitch) * np.log(10 ** (-FLOOR_DB / 20)), MAX_NOTE_S)
    return np.ceil(np.minimum(damped, natural) * rate).astype(np.int64) + 1


# --------------------------------------------------------------------------------------------
# One key's sound


def _fundamental_hz(key: int | np.ndarray) -> np.ndarray:
    return 440.0 * 2.0 ** ((np.asarray(key, dtype=np.float64) - 69) / 12)


def _inharmonicity(key: int) -> float:
    """Stiffness coefficient ``B``: 4e-4 at A0 down to 1e-4 at C8 (simplified)."""
    return 1e-4 + 3e-4 * float(np.clip((108 - key) / 87, 0, 1))


def _slow_tau(key: int | np.ndarray) -> np.ndarray:
    """Time constant (s) of the slow (aftersound) decay: ~10 s at A0, ~1.6 s at A4."""
    return 10.0 * 2.0 ** (-(np.asarray(key, dtype=np.float64) - 21) / 18)


def _partials(key: int, rate: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frequencies (Hz), soft and bright amplitudes, and decay scales of a key's partials.

    ``f_n = n f sqrt(1 + B n^2) / sqrt(1 + B)``: stretched like a stiff string's, with the
    fundamental kept exactly at the tempered pitch. Each tilt's amplitudes sum to 1, so a note
    never peaks above its gain.
    """
    f0 = float(_fundamental_hz(key))
    b = _inharmonicity(key)
    n = np.arange(1, MAX_PARTIALS + 1, dtype=np.float64)
    freq = n * f0 * np.sqrt(1 + b * n**2) / np.sqrt(1 + b)
    keep = freq < min(MAX_PARTIAL_HZ, 0.45 * rate)
    keep[0] = True
    n, freq = n[keep], freq[keep]
    # Where the hammer strikes, partials with a node there are barely excited.
    comb = 0.2 + 0.8 * np.abs(np.sin(np.pi * n * HAMMER_POSITION))
    soft = comb * n**-2.5
    bright = comb * n**-1.0
    decay_scale = 1.0 / (1.0 + 0.12 * (n - 1))  # higher partials die sooner
    return freq, soft / soft.sum(), bright / bright.sum(), decay_scale


def _key_templates(key: int, length: int, rate: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A key's free-ringing sound at the two spectral tilts, ``(length,)`` float32 each.

    Two-stage decay: 70 % of each partial dies with the prompt time constant (a sixth of the
    slow one), the rest with the slow one, as in a real piano's double decay.
    """
    freq, soft_amp, bright_amp, decay_scale = _partials(key, rate)
    phase = np.random.default_rng([seed, key]).uniform(0, 2 * np.pi, len(freq))
    slow = float(_slow_tau(key))
    soft = np.zeros(length, np.float32)
    bright = np.zeros(length, np.float32)
    for f, a_soft, a_bright, scale, phi in zip(
        freq, soft_amp, bright_amp, decay_scale, phase, strict=True
    ):
        for weight, tau in ((0.7, slow * scale / 6), (0.3, slow * scale)):
            # Stop where this component is 100 dB below the note's start: it adds nothing.
            level = weight * max(a_soft, a_bright)
            count = min(length, int(np.ceil(tau * np.log(max(level, 1e-12) / 1e-5) * rate)))
            if count <= 0:
                continue
            wave = _damped_sine(f, tau, phi, count, rate)
            soft[:count] += (weight * a_soft) * wave
            bright[:count] += (weight * a_bright) * wave
    return soft, bright


def _damped_sine(freq: float, tau: float, phase: float, n: int, rate: int) -> np.ndarray:
    """``exp(-t / tau) * sin(2 pi freq t + phase)`` at ``t = k / rate``, ``k < n``; float32.

    Computed as the imaginary part of ``z**k``, one block of powers times each block's start
    (both from ``exp``, so no error accumulates): one complex multiply per sample instead of a
    ``sin`` and an ``exp``.
    """
    block = 2048
    s = complex(-1.0 / (tau * rate), 2 * np.pi * freq / rate)
    inner = np.exp(s * np.arange(block)).astype(np.complex64)
    starts = np.exp(s * np.arange(0, n, block) + 1j * phase).astype(np.complex64)
    return (starts[:, None] * inner[None, :]).imag.ravel()[:n]


# --------------------------------------------------------------------------------------------
# One note


def _add_note(
    out: np.ndarray,
    soft: np.ndarray,
    bright: np.ndarray,
    key: int,
    start: int,
    length: int,
    release_after_s: float,
    velocity: int,
    rate: int,
    seed: int,
) -> None:
    """Add one note, ``length`` samples from sample ``start`` (may be negative), to ``out``."""
    loud = velocity / 127.0
    gain = loud**2
    if gain == 0:
        return
    seg = (gain * (1 - loud)) * soft[:length] + (gain * loud) * bright[:length]
    attack = round((ATTACK_S[1] + (ATTACK_S[0] - ATTACK_S[1]) * loud) * rate)
    seg[:attack] *= 0.5 - 0.5 * np.cos(np.pi * np.arange(min(attack, length)) / attack)
    # The noise depends on the note alone (not on the other notes), so chords add up exactly.
    rng = np.random.default_rng([seed, key, start % 2**63])
    _add_hammer(seg, gain * (0.5 + 0.5 * loud), rate, rng)
    _apply_damper(seg, round(release_after_s * rate), rate)
    lo, hi = max(start, 0), min(start + length, len(out))
    out[lo:hi] += seg[lo - start : hi - start]


def _add_hammer(seg: np.ndarray, level: float, rate: int, rng: np.random.Generator) -> None:
    # White noise, differentiated (the felt's thump is mostly high frequencies), fast decay:
    # a broadband click at the onset.
    count = min(len(seg), round(HAMMER_LENGTH_S * rate))
    noise = np.diff(rng.standard_normal(count + 1)) / np.sqrt(2)
    noise *= np.exp(-np.arange(count) / (HAMMER_TAU_S * rate))
    seg[:count] += (HAMMER_LEVEL * level) * noise.astype(np.float32)


def _apply_damper(seg: np.ndarray, release: int, rate: int) -> None:
    if release >= len(seg):
        return
    release = max(release, 0)
    tau = RELEASE_S / _LN_1000 * rate
    seg[release:] *= np.exp(-np.arange(len(seg) - release) / tau).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Room


def _fractional_delay(signal: np.ndarray, delay: float) -> np.ndarray:
    """Delay ``(n,)`` by ``delay`` samples (any real), keeping length ``n``."""
    n = len(signal)
    if n == 0:
        return signal.copy()
    size = scipy.fft.next_fast_len(n + int(np.ceil(abs(delay))) + 64, real=True)
    spectrum = scipy.fft.rfft(signal, size)
    spectrum *= np.exp(-2j * np.pi * np.fft.rfftfreq(size) * delay)
    if size % 2 == 0:
        spectrum[-1] = 0  # the Nyquist bin cannot carry a fractional phase in a real signal
    return scipy.fft.irfft(spectrum, size)[:n]


def _room_noise(n: int, rate: int, noise_db: float, seed: int) -> np.ndarray:
    """``(n,)`` noise, pink above 50 Hz, with RMS ``noise_db`` dBFS."""
    rng = np.random.default_rng([seed, 0x7007])
    spectrum = scipy.fft.rfft(rng.standard_normal(n))
    freq = np.fft.rfftfreq(n, 1 / rate)
    spectrum /= np.sqrt(np.maximum(freq, 50.0))
    noise = scipy.fft.irfft(spectrum, n)
    rms = np.sqrt(np.mean(noise**2))
    return noise * (10 ** (noise_db / 20) / rms) if rms > 0 else noise
