"""Time the sync stage and measure its error on a synthetic session.

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_sync.py SESSION [--repeat N]
    .venv/bin/python benchmarks/bench_sync.py --minutes M

With a session (a demo session with video, ``python main.py demo OUT``) it runs
:func:`pipeline.reconstruction.sync.sync_session` ``N`` times and prints the best runtime and, when
the session
has ``ground_truth/sync.json``, each camera's offset error (frames) and the MIDI offset's (ms).
With ``--minutes`` it times the envelope, the cross-correlation and the MIDI match on a synthetic
piano track of that length (no files), to show how the stage scales with a recording's length.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.midi import Notes
from pipeline.data.capture import load_capture
from pipeline.reconstruction.sync import (
    detect_onsets,
    envelope_delay,
    estimate_pitches,
    match_midi,
    onset_envelope,
    refine_onset_times,
    sync_session,
)
from pipeline.synthetic.piano_sound import add_room, synthesize


def bench_session(folder: Path, repeat: int) -> None:
    capture = load_capture(folder)
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        result = sync_session(capture)
        times.append(time.perf_counter() - start)
    cameras = len(capture.session.cameras)
    print(f"session {folder}: {cameras} cameras, best of {repeat}: {min(times):.2f} s")
    truth_path = folder / "ground_truth" / "sync.json"
    truth = json.loads(truth_path.read_text(encoding="utf-8")) if truth_path.exists() else None
    for name, camera in result.cameras.items():
        line = f"  {name}: {camera.offset_frames:+9.4f} frames, confidence {camera.confidence:.2f}"
        line += f", {camera.method}" + (f" ({camera.reason})" if camera.reason else "")
        if truth is not None:
            line += f", error {camera.offset_frames - truth['camera_offsets'][name]:+.4f} frames"
        print(line)
    midi = result.midi
    line = f"  midi: {midi.offset_s:.5f} s, {midi.method}, {midi.matched_notes}/{midi.midi_notes}"
    line += f" notes, {midi.matched_fraction:.0%} of the onsets matched"
    if truth is not None:
        line += f", error {(midi.offset_s - truth['midi_offset_s']) * 1000:+.3f} ms"
    print(line)


def bench_long_track(minutes: float) -> None:
    rate = 48000
    rng = np.random.default_rng(0)
    seconds = minutes * 60
    count = int(seconds * 6)  # six notes a second
    onset = np.sort(rng.uniform(0.5, seconds - 1, count))
    pitch = rng.integers(36, 96, count)
    notes = Notes(onset, onset + 0.2, pitch, 70)
    audio = synthesize(
        onset, onset + 0.2, pitch, rng.integers(40, 110, count), rate=rate, duration_s=seconds
    )
    tracks = [
        add_room(audio, rate, noise_db=-58, seed=1),
        add_room(audio, rate, delay_s=1.2345, noise_db=-58, seed=2),
    ]
    start = time.perf_counter()
    envelopes = [onset_envelope(track, rate) for track in tracks]
    t_env = (time.perf_counter() - start) / 2
    start = time.perf_counter()
    delay = envelope_delay(*envelopes, max_lag_s=5.0)
    t_corr = time.perf_counter() - start
    start = time.perf_counter()
    onsets = refine_onset_times(tracks[0], rate, detect_onsets(envelopes[0]))
    t_onsets = time.perf_counter() - start
    start = time.perf_counter()
    pitches = estimate_pitches(tracks[0], rate, onsets.time_s)
    t_pitch = time.perf_counter() - start
    start = time.perf_counter()
    match = match_midi(type(onsets)(onsets.time_s, onsets.strength, pitches), notes)
    t_match = time.perf_counter() - start
    print(f"{minutes:g} min synthetic track, {count} notes, {os.cpu_count()} CPU threads")
    print(
        f"  envelope {t_env:.2f} s per track; cross-correlation {t_corr:.2f} s "
        f"(lag error {(delay.lag_s - 1.2345) * 1e6:+.0f} us)"
    )
    print(
        f"  onsets {t_onsets:.2f} s ({len(onsets)} found), pitches {t_pitch:.2f} s, "
        f"MIDI match {t_match:.2f} s (offset error {match.offset_s * 1000:+.3f} ms, "
        f"{match.matched_fraction:.0%} matched)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", nargs="?", type=Path)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--minutes", type=float)
    args = parser.parse_args()
    if args.session is None and args.minutes is None:
        parser.error("give a session folder or --minutes")
    if args.session is not None:
        bench_session(args.session, args.repeat)
    if args.minutes is not None:
        bench_long_track(args.minutes)


if __name__ == "__main__":
    main()
