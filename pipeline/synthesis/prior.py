"""The diffusion reference of a section: sample the prior (:mod:`.diffusion`), fit the hands.

:func:`diffusion_reference` runs the checkpoint's denoiser on the section's eq.-3 roll (long-form
DDIM, on CUDA when available), turns the features into joints and fits the hand model with the
checkpoint's fixed hand shapes (:mod:`.handfit`), whose joints are the reference.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.midi import Notes, duration_weighted_roll
from pipeline.core.progress import Progress, no_progress
from pipeline.data.dataset import FPS
from pipeline.synthesis.checkpoint import Checkpoint
from pipeline.synthesis.diffusion import features_to_joints, sample_features, window_count
from pipeline.synthesis.handfit import HandFit, fit_hands

__all__ = ["DEFAULT_GUIDANCE", "DEFAULT_STEPS", "DiffusionReference", "diffusion_reference"]

DEFAULT_STEPS = 12
"""DDIM steps: few, for a CPU (see docs/synthesis.md for the time they take)."""
DEFAULT_GUIDANCE = 2.0
"""Classifier-free guidance weight (EDGE's)."""


@dataclass(frozen=True, eq=False)
class DiffusionReference:
    """The sampled joints (F, 2, 21, 3) before the fit, the fit, and each part's seconds."""

    raw_joints: NDArray[np.float32]
    fit: HandFit
    windows: int
    steps: int
    guidance: float
    device: str
    sample_s: float
    fit_s: float


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def diffusion_reference(
    checkpoint: Checkpoint,
    notes: Notes,
    frames: int,
    *,
    seed: int = 0,
    steps: int = DEFAULT_STEPS,
    guidance: float = DEFAULT_GUIDANCE,
    device: torch.device | str | None = None,
    progress: Progress | None = None,
) -> DiffusionReference:
    """Sample ``frames`` frames of motion for ``notes`` (time 0 at frame 0) and fit the hands."""
    progress = progress or no_progress()
    device = torch.device(device) if device is not None else default_device()
    model = checkpoint.model.to(device).eval()
    roll = duration_weighted_roll(notes, FPS, frames)
    progress(0.0, f"sampling {window_count(frames)} windows, {steps} steps")
    began = time.perf_counter()
    features = sample_features(model, roll, frames, steps=steps, guidance=guidance, seed=seed)
    raw = features_to_joints(features).numpy().astype(np.float32)
    sampled = time.perf_counter()
    progress(0.5, "fitting the hand model")
    fit = fit_hands(raw, model.shape.cpu().numpy())
    model.to("cpu")
    return DiffusionReference(
        raw_joints=raw,
        fit=fit,
        windows=window_count(frames),
        steps=steps,
        guidance=guidance,
        device=str(device),
        sample_s=sampled - began,
        fit_s=time.perf_counter() - sampled,
    )
