"""Sync over a repertoire: every camera within half a frame, or refused, never silently wrong.

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_sync_repertoire.py [--set held-out|tuning|all]
        [--lengths 3,8,20,60] [--seeds 1,2] [--rooms demo,studio] [--cameras 5]
        [--pieces mazurka,h186]

For every piece of the virtual pianist's repertoire (music21's keyboard music and the built-in
piece; ``pipeline/synthetic/repertoire.py``), length and seed, the demo writes a session without
video (``main.py demo --piece P --seconds S --seed N --no-video``: the pianist's keypoints, the
calibration, the MIDI and the true offsets), and each camera's audio is made as the demo makes
it for its videos (the piano synthesized from the performance, delayed by the camera's start
offset and its distance to the keys, in room noise). ``--rooms studio`` gives each camera a room
and a microphone of its own besides (``piano_sound.reverberate``: T60 0.4-1.0 s, direct to
reverberant -6..+3 dB, a duller microphone on some), which the demo does not model. The sync
stage then runs on those recordings as ``process`` runs it (session offsets at 0) and is scored
against the truth:

- a camera is **synced** when the stage used an estimate, and **right** when that is within
  0.5 frame of the truth; a synced camera farther off is **silently wrong** (must be none);
- a camera the stage left unsynced makes ``process`` refuse (exit 2) with its line;
- the MIDI offset's error (ms, target 8) where it was measured.

It prints one line per case and a summary per room; ``docs/sync.md`` has the figures. The
held-out pieces of the repertoire (``held_out``) and the seeds 1 and 2 were never used to tune.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.midi import write_midi
from pipeline.data.capture import load_capture
from pipeline.data.session import SyncOffsets
from pipeline.reconstruction.sync import SyncInputs, session_keypoints, sync_recordings
from pipeline.synthetic.demo import AUDIO_RATE, FPS, SPEED_OF_SOUND, DemoOptions, write_demo_session
from pipeline.synthetic.piano_sound import add_room, reverberate, synthesize

#: The demo's microphones hear the piano from the front of middle C (docs/synthetic.md).
SOUND_SOURCE_M = np.array([0.0, 0.07, 0.0])
#: A camera within this of the truth (frames) is right.
RIGHT_FRAMES = 0.5


@dataclass
class Tally:
    """Counts over the cases of one room."""

    cameras: int = 0
    right: int = 0
    refused: int = 0
    wrong: list[str] = field(default_factory=list)
    worst_frames: float = 0.0
    midi_errors_ms: list[float] = field(default_factory=list)
    midi_kept: int = 0
    methods: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0


def pieces(which: str, names: list[str] | None = None) -> list[tuple[str, object]]:
    """(name, Score) of the repertoire: ``held-out``, ``tuning`` or ``all``; with ``names``,
    only the pieces whose music21 path contains one of them."""
    from pipeline.synthetic.repertoire import keyboard_pieces

    chosen = []
    for piece, score in keyboard_pieces():
        if names and not any(name in piece.path for name in names):
            continue
        if which == "all" or (which == "held-out") == piece.held_out:
            chosen.append((piece.path, score))
    return chosen


def write_session(folder: Path, score, seconds: float, seed: int, cameras: int) -> Path:
    midi = folder / "piece.mid"
    write_midi(midi, score.notes, sustain=list(score.sustain))
    session = folder / "session"
    options = DemoOptions(piece=str(midi), seconds=seconds, seed=seed, cameras=cameras, video=False)
    write_demo_session(session, options)
    return session


def camera_audio(session: Path, room: str, seed: int) -> dict[str, tuple[np.ndarray, int]]:
    """Each camera's recording as the demo's videos carry it (plus a room for ``studio``)."""
    capture = load_capture(session)
    truth = json.loads((session / "ground_truth" / "sync.json").read_text(encoding="utf-8"))
    notes = capture.performance.notes.shifted(truth["midi_offset_s"])
    sustain = [
        (p.onset_s + truth["midi_offset_s"], p.offset_s + truth["midi_offset_s"])
        for p in capture.performance.sustain
    ]
    frames = len(np.load(session / "ground_truth" / "joints3d.npz")["xyz"])
    audio = synthesize(
        notes.onset_s,
        notes.offset_s,
        notes.pitch,
        notes.velocity,
        rate=AUDIO_RATE,
        duration_s=frames / FPS + 1.0,
        sustain=sustain,
        seed=seed,
    )
    rng = np.random.default_rng([seed, 0x5EED])
    out = {}
    for index, camera in enumerate(capture.calibration):
        offset = truth["camera_offsets"][camera.name]
        distance = float(np.linalg.norm(camera.center - SOUND_SOURCE_M))
        heard = audio
        if room == "studio":
            heard = reverberate(
                audio,
                AUDIO_RATE,
                t60_s=rng.uniform(0.4, 1.0),
                direct_to_reverberant_db=rng.uniform(-6, 3),
                lowpass_hz=rng.choice([None, 3000.0, 6000.0]),
                seed=seed * 31 + index,
            )
        track = add_room(
            heard,
            AUDIO_RATE,
            delay_s=offset / FPS + distance / SPEED_OF_SOUND,
            noise_db=-58.0,
            seed=seed + 1 + index,
        )
        count = frames + int(np.ceil(offset))
        out[camera.name] = (track[: round(count / FPS * AUDIO_RATE)], AUDIO_RATE)
    return out


def run_case(session: Path, room: str, seed: int, tally: Tally) -> str:
    capture = load_capture(session)
    truth = json.loads((session / "ground_truth" / "sync.json").read_text(encoding="utf-8"))
    audio = camera_audio(session, room, seed)
    zero = SyncOffsets({name: 0.0 for name in capture.session.cameras}, 0.0)
    inputs = SyncInputs.of(capture, session_keypoints(capture))
    inputs = SyncInputs(
        inputs.cameras, inputs.fps, inputs.calibration, inputs.notes, zero, inputs.keypoints
    )
    start = time.perf_counter()
    result = sync_recordings(inputs, audio)
    tally.seconds += time.perf_counter() - start
    parts = []
    for name, camera in list(result.cameras.items())[1:]:
        tally.cameras += 1
        tally.methods[camera.method] = tally.methods.get(camera.method, 0) + 1
        if not camera.synced:
            tally.refused += 1
            parts.append(f"{name} refused")
            continue
        error = camera.offset_frames - truth["camera_offsets"][name]
        tally.worst_frames = max(tally.worst_frames, abs(error))
        if abs(error) <= RIGHT_FRAMES:
            tally.right += 1
        else:
            tally.wrong.append(f"{session.parent.name} {name} {error:+.2f}")
        parts.append(f"{name} {camera.method} {error:+.3f}")
    midi = result.midi
    if midi.method == "kept":
        tally.midi_kept += 1
        parts.append("MIDI kept")
    else:
        error_ms = (midi.offset_s - truth["midi_offset_s"]) * 1000
        tally.midi_errors_ms.append(error_ms)
        parts.append(f"MIDI {error_ms:+.2f} ms")
    return ", ".join(parts)


def summary(room: str, tally: Tally) -> list[str]:
    midi = np.abs(tally.midi_errors_ms) if tally.midi_errors_ms else np.zeros(1)
    methods = ", ".join(f"{k} {v}" for k, v in sorted(tally.methods.items()))
    return [
        f"room {room}: {tally.cameras} cameras; within {RIGHT_FRAMES} frame "
        f"{tally.right / max(tally.cameras, 1):.1%}, refused {tally.refused}, silently wrong "
        f"{len(tally.wrong)}; worst synced error {tally.worst_frames:.3f} frames",
        f"  methods used: {methods}",
        f"  MIDI: {len(tally.midi_errors_ms)} measured, worst {midi.max():.2f} ms, median "
        f"{np.median(midi):.2f} ms; {tally.midi_kept} kept",
        f"  sync stage: {tally.seconds:.1f} s in all",
        *(f"  WRONG: {w}" for w in tally.wrong),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", choices=("held-out", "tuning", "all"), default="all")
    parser.add_argument("--lengths", default="3,8,20,60")
    parser.add_argument("--seeds", default="1,2")
    parser.add_argument("--rooms", default="demo,studio")
    parser.add_argument("--cameras", type=int, default=5)
    parser.add_argument("--pieces", help="comma-separated parts of music21 paths to keep")
    args = parser.parse_args()
    lengths = [float(x) for x in args.lengths.split(",")]
    seeds = [int(x) for x in args.seeds.split(",")]
    rooms = args.rooms.split(",")
    tallies = {room: Tally() for room in rooms}
    with tempfile.TemporaryDirectory() as scratch:
        names = args.pieces.split(",") if args.pieces else None
        for name, score in pieces(args.set, names):
            for seconds in lengths:
                if seconds > score.duration_s + 1:
                    continue
                for seed in seeds:
                    folder = Path(scratch) / f"{name.replace('/', '_')}_{seconds:g}s_{seed}"
                    folder.mkdir()
                    session = write_session(folder, score, seconds, seed, args.cameras)
                    for room in rooms:
                        line = run_case(session, room, seed, tallies[room])
                        print(f"{name} {seconds:g}s seed {seed} {room}: {line}", flush=True)
    for room in rooms:
        for line in summary(room, tallies[room]):
            print(line)


if __name__ == "__main__":
    main()
