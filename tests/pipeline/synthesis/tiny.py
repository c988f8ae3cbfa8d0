"""A tiny dataset in the FürElise layout, made in well under a second.

Its notes are random melodies over two octaves with a silent second of lead-in (as the corpus
writes), and its motion is the built-in hand model posed over the keys each hand plays, so that the
parameters and joints agree (the MIDI-based IK recomputes joints from the parameters).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pipeline.core.hand_model import HandModel
from pipeline.core.midi import Notes, write_midi
from pipeline.core.piano import key_target_point
from pipeline.data.dataset import FPS, ManoParams, PieceInfo, write_metadata, write_piece

LEAD_IN_S = 1.0


def melody(seed: int, seconds: float, *, lead_in_s: float = LEAD_IN_S) -> Notes:
    """Random notes, 0.15-0.4 s each, two at a time now and then, keys 39-62 (C4 region)."""
    rng = np.random.default_rng(seed)
    onsets, offsets, pitches = [], [], []
    t = lead_in_s
    while t < seconds - 0.5:
        length = float(rng.uniform(0.15, 0.4))
        for pitch in rng.choice(np.arange(60, 84), size=int(rng.integers(1, 3)), replace=False):
            onsets.append(t)
            offsets.append(t + length * 0.9)
            pitches.append(int(pitch))
        t += length
    return Notes(onsets, offsets, pitches, velocity=64)


def motion(notes: Notes, frames: int, shape_scale: float = 0.0):
    """(frames, 2, 21, 3) joints and both hands' parameters: each hand's wrist follows the
    keys it plays (left: below middle C + 12, right: above), 8 cm above the keys."""
    times = np.arange(frames) / FPS
    joints, params = [], []
    split = 72
    for h, side in enumerate(("left", "right")):
        mine = notes.pitch < split if h == 0 else notes.pitch >= split
        keys = notes.key[mine] if mine.any() else np.array([30 + 30 * h])
        onsets = notes.onset_s[mine] if mine.any() else np.array([0.0])
        index = np.clip(np.searchsorted(onsets, times, side="right") - 1, 0, len(keys) - 1)
        target = key_target_point(keys[index])
        translation = target + np.array([0.0, -0.12, 0.08])
        rotation = np.repeat(np.eye(3)[None], frames, axis=0)
        pose = np.zeros((frames, 45))
        shape = np.zeros(10)
        shape[0] = shape_scale
        model = HandModel(side, dtype=torch.float64)
        with torch.no_grad():
            out = model(
                torch.from_numpy(rotation),
                torch.from_numpy(pose),
                torch.from_numpy(shape),
                torch.from_numpy(translation),
            )
        joints.append(out.joints21.numpy())
        params.append(
            ManoParams(
                global_translation=translation.astype(np.float32),
                global_rotation=rotation.astype(np.float32),
                pose=pose.astype(np.float32),
                shape=shape.astype(np.float32),
            )
        )
    return np.stack(joints, axis=1).astype(np.float32), tuple(params)


def write_tiny_dataset(root: Path, pieces: int = 3, seconds: float = 5.0, seed: int = 0) -> Path:
    """``pieces`` pieces of ``seconds`` each in ``root`` (created), with ``metadata.json``."""
    root.mkdir(parents=True, exist_ok=True)
    entries = []
    for p in range(pieces):
        notes = melody(seed * 100 + p, seconds)
        frames = int(seconds * FPS)
        joints, params = motion(notes, frames)
        write_piece(root, p + 1, joints, params, notes)
        entries.append(PieceInfo(f"melody {p}", "random", f"{p + 1:03d}", 1))
    write_metadata(root, entries)
    return root


def write_score(path: Path, seed: int = 99, seconds: float = 4.0) -> Path:
    """A score not in the tiny dataset (another seed), without lead-in."""
    write_midi(path, melody(seed, seconds, lead_in_s=0.2))
    return path
