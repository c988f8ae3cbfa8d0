"""Small session folders for tests, written with the project's own writers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from pipeline.core.midi import Notes, write_midi
from pipeline.data.calibration import (
    Calibration,
    Camera,
    intrinsic_matrix,
    look_at,
    save_calibration,
)
from pipeline.data.video import VideoWriter, probe_video
from pipeline.synthetic.piano_sound import add_room

RATE = 48000


def make_calibration(cameras, size=(640, 360)) -> Calibration:
    """Cameras on a circle above the keyboard, all looking at middle C."""
    result = []
    for i, name in enumerate(cameras):
        angle = 2 * math.pi * i / len(cameras)
        centre = (0.8 * math.cos(angle), -0.6 + 0.3 * i / len(cameras), 0.7)
        rvec, tvec = look_at(centre, (0.0, 0.07, 0.0))
        matrix = intrinsic_matrix(500.0, 500.0, size[0] / 2, size[1] / 2)
        result.append(Camera(name, size, matrix, [-0.02, 0.0, 0.0, 0.0, 0.0], rvec, tvec))
    return Calibration(tuple(result))


def write_minimal_session(folder: Path, cameras=("cam0", "cam1", "cam2"), **extra) -> Path:
    """A session with a real calibration and a four-note MIDI file; returns the folder."""
    folder.mkdir(parents=True, exist_ok=True)
    data = {
        "format": "furelise-session",
        "version": 1,
        "fps": 59.94,
        "cameras": list(cameras),
        "videos": {},
        "midi": "performance.mid",
        "calibration": "calibration.toml",
        "sync": {"camera_offsets": {cameras[0]: 0.0}, "midi_offset_s": 0.0},
    }
    data.update(extra)
    (folder / "session.json").write_text(json.dumps(data), encoding="utf-8")
    notes = Notes([0.5, 1.0, 1.5, 2.0], [0.9, 1.4, 1.9, 2.6], [60, 64, 67, 72], [70, 64, 64, 80])
    write_midi(folder / "performance.mid", notes)
    save_calibration(folder / "calibration.toml", make_calibration(cameras))
    return folder


def rewrite_video(path, audio: np.ndarray | None, rate: int = RATE) -> None:
    """Replace a video by one of the same frame count and size (black frames) with ``audio``."""
    info = probe_video(path)
    width, height = info.size
    black = np.zeros((height, width, 3), np.uint8)
    frames = info.frame_count
    audio_rate = None if audio is None else rate
    with VideoWriter(path, 59.94, (width, height), audio_rate=audio_rate) as writer:
        if audio is not None:
            writer.write_audio(audio)
        for _ in range(frames):
            writer.write_frame(black)


def room_noise(seconds: float, seed: int, level_db: float = -50.0) -> np.ndarray:
    return add_room(np.zeros(round(seconds * RATE)), RATE, noise_db=level_db, seed=seed)
