"""The hand model fitted to generated joints with a fixed shape, so that bone lengths hold.

The denoiser (:mod:`.diffusion`) outputs free joint positions; its bones stretch and shrink from
frame to frame. As the paper does (section 4.1), the hand model (:class:`HandModel`, the built-in
template) with one fixed shape per hand is fitted to them: per frame the wrist orientation
(axis-angle), the 15 joint rotations and the translation, by Adam on the squared joint distances,
starting from the rotation that best aligns the palm (wrist and the five digits' base joints,
Kabsch) and a flat hand. A small pull towards the flat pose and towards the neighbouring frames'
poses keeps joints the fit cannot see (a finger's twist) from wandering.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.hand_model import HandModel
from pipeline.core.rotations import matrix_to_axis_angle
from pipeline.core.skeleton import BONES, PALM_JOINTS, SIDES
from pipeline.core.torch_threads import one_torch_thread
from pipeline.data.dataset import ManoParams

__all__ = ["HandFit", "bone_length_spread_mm", "fit_hands"]


@dataclass(frozen=True, eq=False)
class HandFit:
    """The fit: joints (F, 2, 21, 3) metres, both hands' parameters, the mean residual (mm)."""

    joints: NDArray[np.float32]
    mano: tuple[ManoParams, ManoParams]
    residual_mm: float


def _kabsch(source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) rotations ``R`` with ``R (p - mean p) ~ q - mean q`` for (P, 3) ``source`` and
    (B, P, 3) ``target``."""
    p = source - source.mean(0)
    q = target - target.mean(1, keepdim=True)
    u, _, vh = torch.linalg.svd(torch.einsum("bpi,pj->bij", q, p))
    d = torch.ones_like(u[..., 0])
    d[:, 2] = torch.where(torch.linalg.det(u @ vh) < 0, -1.0, 1.0)  # no reflection
    return u @ torch.diag_embed(d) @ vh


def _fit_hand(
    model: HandModel, target: torch.Tensor, shape: torch.Tensor, iterations: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Fit one hand to (F, 21, 3) joints: orient (F, 3), pose (F, 45), transl (F, 3), joints."""
    frames = len(target)
    with torch.no_grad():
        rest = model(torch.zeros(3), torch.zeros(45), shape).joints21
        rotation = _kabsch(rest[list(PALM_JOINTS)], target[:, list(PALM_JOINTS)])
        orient0 = matrix_to_axis_angle(rotation)
        # The model turns about its rest wrist, which lands at J0 + transl.
        transl0 = target[:, 0] - rest[0]
    orient = orient0.clone().requires_grad_(True)
    pose = torch.zeros(frames, 45, requires_grad=True)
    transl = transl0.clone().requires_grad_(True)
    optimiser = torch.optim.Adam([orient, pose, transl], lr=0.03)
    for k in range(iterations):
        if k == iterations * 2 // 3:
            for group in optimiser.param_groups:
                group["lr"] = 0.01
        joints = model(orient, pose, shape, transl).joints21
        error = ((joints - target) ** 2).sum(-1).mean()
        smooth = ((pose[1:] - pose[:-1]) ** 2).mean() if frames > 1 else pose.sum() * 0
        loss = error + 1e-6 * (pose**2).mean() + 1e-5 * smooth
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        joints = model(orient, pose, shape, transl).joints21
    return orient.detach(), pose.detach(), transl.detach(), joints


def fit_hands(
    joints: NDArray | torch.Tensor, shape: NDArray | torch.Tensor, *, iterations: int = 100
) -> HandFit:
    """Fit both hands (built-in hand model, fixed shapes) to free joint positions.

    Parameters
    ----------
    joints
        (F, 2, 21, 3) metres, piano frame (left hand first).
    shape
        (2, 10) each hand's shape coefficients, held fixed.
    iterations
        Adam steps (all frames at once).
    """
    target_all = torch.tensor(np.array(joints, dtype=np.float32))
    shape = torch.tensor(np.array(shape, dtype=np.float32))
    fitted, params = [], []
    for h, side in enumerate(SIDES):
        model = HandModel(side)
        with one_torch_thread():  # many small operations: threads would wait on each other
            orient, pose, transl, out = _fit_hand(model, target_all[:, h], shape[h], iterations)
        fitted.append(out)
        rotation = model(orient, pose, shape[h], transl).rotations16[:, 0]
        params.append(
            ManoParams(
                global_translation=transl.numpy().astype(np.float32),
                global_rotation=rotation.detach().numpy().astype(np.float32),
                pose=pose.numpy().astype(np.float32),
                shape=shape[h].numpy().astype(np.float32),
            )
        )
    result = torch.stack(fitted, dim=1)
    residual = float(torch.linalg.vector_norm(result - target_all, dim=-1).mean()) * 1000
    return HandFit(
        joints=result.numpy().astype(np.float32), mano=tuple(params), residual_mm=residual
    )


def bone_length_spread_mm(joints: NDArray) -> float:
    """Mean over both hands' 20 bones of each bone's length's standard deviation over the
    frames of (F, 2, 21, 3) joints, millimetres (0 for a rigid skeleton)."""
    joints = np.asarray(joints, dtype=np.float64)
    parent, child = np.array(BONES).T
    lengths = np.linalg.norm(joints[:, :, child] - joints[:, :, parent], axis=-1)
    return float(lengths.std(axis=0).mean() * 1000)
