"""Speed of sampling the diffusion prior for 20 s of music, and of the hand fit after it.

Run ``python benchmarks/bench_diffusion.py [--checkpoint CKPT] [--score MIDI] [--seconds 20]
[--steps 12] [--threads 2] [--repeats 3] [--device cpu|cuda]``.

The condition is the eq.-3 roll of the first ``--seconds`` of ``--score`` from its start (default
``resources/midi/chords.mid``, 20 s: 1,199 frames, 20 half-overlapping windows of 120 frames, each
denoised with and without its condition for the guidance: batches of 40). Printed, one line each:
the model (parameters, the checkpoint's bytes), the sampling wall time (best and median of
``--repeats``; :func:`pipeline.synthesis.diffusion.sample_features`) on ``--threads`` torch
threads with its CPU time (what the work costs when other jobs share the cores), and the hand
fit's time (:func:`pipeline.synthesis.handfit.fit_hands`, once).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.midi import duration_weighted_roll, read_midi
from pipeline.data.dataset import FPS
from pipeline.synthesis.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from pipeline.synthesis.diffusion import (
    features_to_joints,
    parameter_count,
    sample_features,
    window_count,
)
from pipeline.synthesis.handfit import bone_length_spread_mm, fit_hands
from pipeline.synthesis.prior import DEFAULT_STEPS

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    parser.add_argument("--score", default=str(ROOT / "resources" / "midi" / "chords.mid"))
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    checkpoint = load_checkpoint(args.checkpoint)
    model = checkpoint.model.to(args.device).eval()
    notes = read_midi(args.score).notes
    frames = int(np.ceil(args.seconds * FPS))
    roll = duration_weighted_roll(notes, FPS, frames)
    print(
        f"model: {parameter_count(model):,} parameters, checkpoint "
        f"{Path(args.checkpoint).stat().st_size / 1e6:.1f} MB (step {checkpoint.step})"
    )
    print(
        f"score: {Path(args.score).name}, {args.seconds:g} s = {frames} frames, "
        f"{window_count(frames)} windows, {args.steps} DDIM steps, guidance batch "
        f"{2 * window_count(frames)}, {args.device}, {args.threads} torch threads"
    )
    times, cpu = [], []
    for _ in range(args.repeats):
        began, began_cpu = time.perf_counter(), time.process_time()
        features = sample_features(model, roll, frames, steps=args.steps, seed=0)
        if args.device == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - began)
        cpu.append(time.process_time() - began_cpu)
    # CPU seconds say what the work costs when other jobs share the cores (wall time does not).
    print(
        f"sampling: best {min(times):.2f} s, median {float(np.median(times)):.2f} s "
        f"({min(times) / args.seconds:.2f} s per second of music); CPU time best "
        f"{min(cpu):.2f} s"
    )
    raw = features_to_joints(features).numpy()
    began, began_cpu = time.perf_counter(), time.process_time()
    fit = fit_hands(raw, model.shape.cpu().numpy())
    print(
        f"hand fit: {time.perf_counter() - began:.2f} s (CPU {time.process_time() - began_cpu:.2f}"
        f" s), {fit.residual_mm:.1f} mm from the "
        f"samples; bone length spread {bone_length_spread_mm(raw):.2f} mm sampled, "
        f"{bone_length_spread_mm(fit.joints):.3f} mm fitted"
    )


if __name__ == "__main__":
    main()
