"""Measures of a two-hand motion's quality beside key-press F1 (``main.py evaluate`` prints them).

All take joints (F, 2, 21, 3) in metres in the piano frame at :data:`~pipeline.data.dataset.FPS`,
and, where said, the hands' MANO parameters or the notes held:

- ``joint_limits``: the share of hand-frames with a finger joint beyond the limits of the
  simulated hand (:mod:`pipeline.core.hand_dofs`, the pose mapped to its 27 DoFs), by more than
  :data:`LIMIT_TOLERANCE_RAD`, and the largest excess in degrees;
- ``tips_in_unheld_keys``: the share of fingertip-frames in which a fingertip is inside a key
  (over it and more than :data:`INSIDE_M` below its rest top) that the score does not hold;
- ``jerk``: the mean magnitude of the joints' third time derivative, m/s^3 (finite differences);
- ``hands_intersect``: the share of frames in which the two hands come closer than
  :data:`CONTACT_M` (points along every bone, both hands; two fingers' surfaces touch at about
  twice a finger's radius, so closer means the volumes overlap).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.hand_dofs import dof_limits, pose_to_dofs
from pipeline.core.hand_model import HandModel
from pipeline.core.piano import key_top_z, key_under_point
from pipeline.core.skeleton import BONES, FINGERTIPS, SIDES
from pipeline.data.dataset import FPS, ManoParams

__all__ = [
    "CONTACT_M",
    "INSIDE_M",
    "LIMIT_TOLERANCE_RAD",
    "hands_intersect",
    "jerk",
    "joint_limits",
    "motion_quality",
    "tips_in_unheld_keys",
]

LIMIT_TOLERANCE_RAD = 0.05
"""Excess over a joint limit that counts (the pose-to-DoF mapping is a projection)."""
INSIDE_M = 0.002
"""Depth below a key's rest top at which a fingertip counts as inside the key."""
CONTACT_M = 0.016
"""Closest approach of the two hands' bones that counts as an intersection (two 8 mm fingers)."""

_BONE_SAMPLES = 5
_FINGER_DOFS = slice(6, 27)  # the wrist's six are the hand's placement, not a joint


def joint_limits(mano: tuple[ManoParams, ManoParams]) -> dict[str, float]:
    """Share of hand-frames beyond a finger joint limit, and the largest excess (degrees)."""
    lower, upper = (limit.double()[_FINGER_DOFS] for limit in dof_limits())
    beyond, worst = [], 0.0
    for side, params in zip(SIDES, mano, strict=True):
        frames = HandModel(side, dtype=torch.float64).dof_frames
        dofs = pose_to_dofs(
            torch.from_numpy(params.global_rotation.astype(np.float64)),
            torch.from_numpy(params.pose.astype(np.float64)),
            torch.from_numpy(params.global_translation.astype(np.float64)),
            frames,
        )[..., _FINGER_DOFS]
        excess = torch.clamp(torch.maximum(lower - dofs, dofs - upper), min=0.0)
        beyond.append((excess > LIMIT_TOLERANCE_RAD).any(dim=-1).numpy())
        worst = max(worst, float(excess.max()) if excess.numel() else 0.0)
    return {
        "share": float(np.concatenate(beyond).mean()),
        "max_excess_deg": float(np.degrees(worst)),
    }


def tips_in_unheld_keys(joints: NDArray, held: NDArray[np.bool_]) -> float:
    """Share of fingertip-frames inside a key that ``held`` (F, 88) does not hold."""
    tips = np.asarray(joints, dtype=np.float64)[:, :, list(FINGERTIPS)].reshape(len(joints), -1, 3)
    key = key_under_point(tips)
    over = key >= 0
    inside = over & (tips[..., 2] < key_top_z(np.where(over, key, 0)) - INSIDE_M)
    frame = np.broadcast_to(np.arange(len(joints))[:, None], key.shape)
    unheld = inside & ~held[frame, np.where(over, key, 0)]
    return float(unheld.mean()) if unheld.size else 0.0


def jerk(joints: NDArray) -> float | None:
    """Mean magnitude of the third derivative of every joint's position, m/s^3."""
    joints = np.asarray(joints, dtype=np.float64)
    if len(joints) < 4:
        return None
    third = np.diff(joints, n=3, axis=0) * FPS**3
    return float(np.linalg.norm(third, axis=-1).mean())


def hands_intersect(joints: NDArray) -> float:
    """Share of frames whose hands come closer than :data:`CONTACT_M` anywhere along a bone."""
    joints = np.asarray(joints, dtype=np.float64)
    parents, children = (np.array(index) for index in zip(*BONES, strict=True))
    t = np.linspace(0.0, 1.0, _BONE_SAMPLES)[:, None, None]
    points = (
        joints[:, :, None, parents] * (1 - t[None, None]) + joints[:, :, None, children] * t
    ).reshape(len(joints), 2, -1, 3)  # (F, 2, samples x bones, 3)
    close = np.zeros(len(joints), dtype=bool)
    for start in range(0, len(joints), 256):  # (256, P, P) distances at a time
        left, right = points[start : start + 256, 0], points[start : start + 256, 1]
        distance = np.linalg.norm(left[:, :, None] - right[:, None, :], axis=-1)
        close[start : start + 256] = distance.min(axis=(1, 2)) < CONTACT_M
    return float(close.mean()) if len(close) else 0.0


def motion_quality(
    joints: NDArray, mano: tuple[ManoParams, ManoParams], held: NDArray[np.bool_]
) -> dict[str, Any]:
    """Every measure of this module, as plain numbers for ``evaluate --json``."""
    return {
        "joint_limits": joint_limits(mano),
        "tips_in_unheld_keys": tips_in_unheld_keys(joints, held),
        "jerk_m_per_s3": jerk(joints),
        "hands_intersect": hands_intersect(joints),
    }
