"""The diffusion prior (paper section 4.1): an EDGE-style transformer denoiser of two-hand motion.

Motion representation (:func:`joints_to_features`, :func:`features_to_joints`)
----------------------------------------------------------------------------
A window is 120 frames (2 s at 59.94 fps) of both hands' 21 joints. Per frame and hand, the
wrist's position in the piano frame (metres; the keyboard's own axes, so "which keys" is in the
wrist's x) and the other 20 joints relative to the wrist (metres, piano axes, not turned into the
hand's frame, so fingertip heights over the keys stay heights): 2 x 21 x 3 = 126 numbers, each
standardised by the training data's mean and standard deviation (stored in the model).

Condition
---------
The section's eq.-3 roll (:func:`pipeline.core.midi.duration_weighted_roll`), (120, 88) per
window, embedded frame by frame, given positions and one transformer encoder layer; the denoiser
reads it by cross-attention. For classifier-free guidance the condition is replaced by a learnt
null token sequence in a share of the training windows, and sampling mixes the two predictions:
``x0 = x0_null + w (x0_cond - x0_null)``.

Denoiser
--------
Pre-norm transformer decoder layers (self-attention over the window's frames, cross-attention to
the condition, feed-forward), each normalised input modulated by the noise level (FiLM, as EDGE
does); the output is the clean window ``x0`` (x0 prediction), with a cosine noise schedule
(Nichol and Dhariwal) over 1000 training levels.

Sampling (:func:`sample_features`)
----------------------------------
DDIM (deterministic, eta 0) over a few evenly spaced levels. A long section is a batch of
windows that overlap by half (window ``i`` starts at frame ``60 i``); after every denoising step
the first half of window ``i + 1`` is set to the second half of window ``i`` (EDGE's long-form
method), so the windows agree where they overlap and the motion is window 0 followed by every
later window's second half.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

__all__ = [
    "FEATURES",
    "HALF",
    "KEYS",
    "WINDOW",
    "Denoiser",
    "PriorConfig",
    "Schedule",
    "features_to_joints",
    "join_windows",
    "joints_to_features",
    "parameter_count",
    "roll_windows",
    "sample_features",
    "tie_overlaps",
    "window_count",
]

WINDOW = 120
"""Frames per window (2 s at 59.94 fps)."""
HALF = WINDOW // 2
"""Frames two neighbouring windows share in long-form sampling."""
FEATURES = 2 * 21 * 3
"""Numbers per frame: both hands' wrist position and 20 joints relative to it."""
KEYS = 88


@dataclass(frozen=True)
class PriorConfig:
    """The denoiser's size and the diffusion's constants (saved in every checkpoint)."""

    width: int = 96
    layers: int = 3
    heads: int = 4
    feedforward: int = 192
    condition_layers: int = 1
    dropout: float = 0.1
    levels: int = 1000
    """Training noise levels of the cosine schedule."""
    condition_drop: float = 0.25
    """Share of training windows whose condition is replaced by the null condition."""

    def as_dict(self) -> dict[str, int | float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> PriorConfig:
        """The config of a checkpoint; ``KeyError``/``TypeError`` when it has other fields."""
        names = set(cls.__dataclass_fields__)
        if set(values) != names:
            raise KeyError(f"fields {sorted(set(values) ^ names)} differ")
        return cls(**values)


# ----------------------------------------------------------------------------------------------
# Representation


def joints_to_features(joints: NDArray | torch.Tensor) -> torch.Tensor:
    """(..., 2, 21, 3) joints (metres, piano frame) to (..., 126) unstandardised features:
    per hand the wrist and the 20 other joints relative to it."""
    if not torch.is_tensor(joints):
        joints = torch.tensor(np.array(joints, dtype=np.float32))  # a copy: stores are read-only
    joints = joints.to(torch.float32)
    wrist = joints[..., :1, :]
    local = torch.cat([wrist, joints[..., 1:, :] - wrist], dim=-2)
    return local.flatten(-3)


def features_to_joints(features: torch.Tensor) -> torch.Tensor:
    """(..., 126) unstandardised features back to (..., 2, 21, 3) joints (metres)."""
    local = features.unflatten(-1, (2, 21, 3))
    wrist = local[..., :1, :]
    return torch.cat([wrist, local[..., 1:, :] + wrist], dim=-2)


def window_count(frames: int) -> int:
    """Half-overlapping windows that cover ``frames`` frames: ``n`` windows cover ``60 (n + 1)``."""
    return max(1, math.ceil((frames - HALF) / HALF))


# ----------------------------------------------------------------------------------------------
# Noise schedule


class Schedule:
    """The cosine schedule: ``alpha_bar(t) = cos^2(((t / L) + s) / (1 + s) pi / 2)``, s = 0.008,
    for levels ``t = 1..L`` (index ``t - 1``), clipped so that no step removes more than 0.999."""

    def __init__(self, levels: int) -> None:
        s = 0.008
        t = torch.arange(levels + 1, dtype=torch.float64) / levels
        f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
        betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
        self.levels = levels
        #: (L,) float64: the share of signal variance left at each level.
        self.alpha_bar = torch.cumprod(1 - betas, dim=0)

    def noised(self, x0: torch.Tensor, level: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``x_t`` for (B, N, C) clean windows at (B,) level indices, with (B, N, C) noise."""
        a = self.alpha_bar.to(x0.device)[level].to(x0.dtype)[:, None, None]
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def ddim_levels(self, steps: int) -> list[int]:
        """``steps`` level indices from the noisiest down to the cleanest, evenly spaced."""
        steps = max(1, min(int(steps), self.levels))
        return [round(float(v)) for v in np.linspace(self.levels - 1, 0, steps)]


# ----------------------------------------------------------------------------------------------
# The network


def sinusoid(positions: torch.Tensor, width: int) -> torch.Tensor:
    """(..., width) sinusoidal embedding of (...,) positions or noise levels."""
    half = width // 2
    frequency = torch.exp(
        -math.log(10000.0) * torch.arange(half, device=positions.device, dtype=torch.float32) / half
    )
    angle = positions.to(torch.float32)[..., None] * frequency
    return torch.cat([angle.sin(), angle.cos()], dim=-1)


class _Block(nn.Module):
    """Self-attention, cross-attention, feed-forward; each normalised input FiLM-modulated."""

    def __init__(self, config: PriorConfig) -> None:
        super().__init__()
        w = config.width
        self.norms = nn.ModuleList([nn.LayerNorm(w, elementwise_affine=False) for _ in range(3)])
        self.film = nn.Linear(w, 6 * w)
        self.self_attention = nn.MultiheadAttention(
            w, config.heads, dropout=config.dropout, batch_first=True
        )
        self.cross_attention = nn.MultiheadAttention(
            w, config.heads, dropout=config.dropout, batch_first=True
        )
        self.feedforward = nn.Sequential(
            nn.Linear(w, config.feedforward),
            nn.GELU(),
            nn.Dropout(config.dropout),
            nn.Linear(config.feedforward, w),
        )
        self.dropout = nn.Dropout(config.dropout)

    def forward(
        self, x: torch.Tensor, level: torch.Tensor, condition: torch.Tensor
    ) -> torch.Tensor:
        """(B, N, W) frames, (B, W) level embedding, (B, N, W) condition tokens."""
        film = self.film(level)[:, None, :].chunk(6, dim=-1)

        def modulated(k: int) -> torch.Tensor:
            return self.norms[k](x) * (1 + film[2 * k]) + film[2 * k + 1]

        h = modulated(0)
        x = x + self.dropout(self.self_attention(h, h, h, need_weights=False)[0])
        h = modulated(1)
        x = x + self.dropout(self.cross_attention(h, condition, condition, need_weights=False)[0])
        return x + self.dropout(self.feedforward(modulated(2)))


class Denoiser(nn.Module):
    """x0 prediction: ``model(x_t, level, roll, keep)`` -> (B, 120, 126) clean windows.

    The buffers ``feature_mean``, ``feature_std`` (126,) standardise the features and ``shape``
    (2, 10) holds the hand shapes the motion is fitted with (the training data's mean).
    """

    def __init__(self, config: PriorConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or PriorConfig()
        w = config.width
        self.motion_in = nn.Linear(FEATURES, w)
        self.roll_in = nn.Linear(KEYS, w)
        self.null_condition = nn.Parameter(torch.zeros(WINDOW, w))
        self.level_mlp = nn.Sequential(nn.Linear(w, w), nn.SiLU(), nn.Linear(w, w))
        layer = nn.TransformerEncoderLayer(
            w, config.heads, config.feedforward, config.dropout, batch_first=True, norm_first=True
        )
        self.condition_encoder = nn.TransformerEncoder(
            layer, config.condition_layers, enable_nested_tensor=False
        )
        self.blocks = nn.ModuleList([_Block(config) for _ in range(config.layers)])
        self.out_norm = nn.LayerNorm(w)
        self.motion_out = nn.Linear(w, FEATURES)
        self.register_buffer("positions", sinusoid(torch.arange(WINDOW), w))
        self.register_buffer("feature_mean", torch.zeros(FEATURES))
        self.register_buffer("feature_std", torch.ones(FEATURES))
        self.register_buffer("shape", torch.zeros(2, 10))

    def forward(
        self, x: torch.Tensor, level: torch.Tensor, roll: torch.Tensor, keep: torch.Tensor
    ) -> torch.Tensor:
        """Predict clean windows.

        Parameters
        ----------
        x
            (B, 120, 126) noised standardised windows.
        level
            (B,) noise level indices (0 cleanest).
        roll
            (B, 120, 88) eq.-3 rolls.
        keep
            (B,) bool: use the condition (False: the null condition, for guidance).
        """
        condition = self.condition_encoder(self.roll_in(roll) + self.positions)
        condition = torch.where(keep[:, None, None], condition, self.null_condition)
        embedded = self.level_mlp(sinusoid(level, self.config.width))
        h = self.motion_in(x) + self.positions
        for block in self.blocks:
            h = block(h, embedded, condition)
        return self.motion_out(self.out_norm(h))

    def standardise(self, features: torch.Tensor) -> torch.Tensor:
        return (features - self.feature_mean) / self.feature_std

    def unstandardise(self, features: torch.Tensor) -> torch.Tensor:
        return features * self.feature_std + self.feature_mean


def parameter_count(model: nn.Module) -> int:
    """Trainable and fixed parameters of ``model`` (buffers not counted)."""
    return sum(p.numel() for p in model.parameters())


# ----------------------------------------------------------------------------------------------
# Sampling


def roll_windows(roll: NDArray | torch.Tensor, count: int) -> torch.Tensor:
    """(count, 120, 88) half-overlapping windows of an (F, 88) roll, padded with silence."""
    roll = torch.as_tensor(np.asarray(roll, dtype=np.float32))
    padded = torch.zeros(HALF * (count + 1), KEYS)
    padded[: min(len(roll), len(padded))] = roll[: len(padded)]
    return padded.unfold(0, WINDOW, HALF)[:count].transpose(1, 2).contiguous()


def join_windows(windows: torch.Tensor, frames: int) -> torch.Tensor:
    """(n, 120, C) half-overlapping windows to (frames, C): window 0, then each second half."""
    parts = [windows[0]] + [w[HALF:] for w in windows[1:]]
    return torch.cat(parts, dim=0)[:frames]


def tie_overlaps(windows: torch.Tensor) -> torch.Tensor:
    """Set each window's first half to the previous window's second half (in place)."""
    if len(windows) > 1:
        windows[1:, :HALF] = windows[:-1, HALF:].clone()
    return windows


@torch.no_grad()
def sample_features(
    model: Denoiser,
    roll: NDArray | torch.Tensor,
    frames: int,
    *,
    steps: int = 12,
    guidance: float = 2.0,
    seed: int = 0,
    windows_out: list | None = None,
) -> torch.Tensor:
    """Long-form DDIM sampling of a section's motion features.

    Parameters
    ----------
    model
        The denoiser (its device is used; put it in eval mode first).
    roll
        (F, 88) eq.-3 roll of the section, frame 0 at its time 0.
    frames
        Frames of motion wanted.
    steps
        DDIM steps.
    guidance
        Classifier-free guidance weight ``w`` (1: the conditional prediction alone).
    seed
        The initial noise's seed.
    windows_out
        When a list, the final (n, 120, 126) standardised windows are appended (for tests).

    Returns
    -------
    torch.Tensor
        (frames, 126) unstandardised features on the CPU.
    """
    device = model.feature_mean.device
    count = window_count(frames)
    rolls = roll_windows(roll, count).to(device)
    schedule = Schedule(model.config.levels)
    alpha_bar = schedule.alpha_bar.to(device=device, dtype=torch.float32)
    generator = torch.Generator().manual_seed(int(seed))
    x = torch.randn(count, WINDOW, FEATURES, generator=generator).to(device)
    tie_overlaps(x)
    keep = torch.cat([torch.ones(count, dtype=torch.bool), torch.zeros(count, dtype=torch.bool)])
    keep = keep.to(device)
    both_rolls = torch.cat([rolls, rolls])
    levels = schedule.ddim_levels(steps)
    x0 = x
    for k, level in enumerate(levels):
        batch_level = torch.full((2 * count,), level, device=device)
        predicted = model(torch.cat([x, x]), batch_level, both_rolls, keep)
        conditional, unconditional = predicted[:count], predicted[count:]
        x0 = unconditional + guidance * (conditional - unconditional)
        a = alpha_bar[level]
        if k + 1 == len(levels):
            x = x0
        else:
            noise = (x - a.sqrt() * x0) / (1 - a).sqrt()
            a_next = alpha_bar[levels[k + 1]]
            x = a_next.sqrt() * x0 + (1 - a_next).sqrt() * noise
        tie_overlaps(x)
    if windows_out is not None:
        windows_out.append(x.cpu())
    return model.unstandardise(join_windows(x, frames)).cpu()
