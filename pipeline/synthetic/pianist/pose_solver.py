"""From fingertip targets to hand poses: inverse kinematics over all frames at once.

The unknowns are the simulated hand's 27 degrees of freedom per frame
(:mod:`pipeline.core.hand_dofs`),
so every pose the virtual pianist produces is one a physics controller can follow. The loss, in
millimetres and radians:

- fingertip error to its target, weighted by how much the finger is playing (pressing fingers
  count most, resting fingers a little);
- a barrier that keeps fingertips that are not pressing from going lower than their targets
  (which never press a key), and one that keeps the hands' wrists apart;
- a barrier on the side of the press depth a pressing fingertip must be: below it while its
  note sounds, above it in the frames just before the onset and after the offset (the target
  there lies a millimetre or so beyond the depth, less than the fingertip's error in a quick
  stroke);
- a prior toward a relaxed, curved hand and toward the wrist placement a pianist's forearm gives
  (height over the keys, the yaw of a forearm coming from the player's elbow);
- joint limits (a barrier inside the optimisation, an exact clamp after it);
- smoothness: squared accelerations of every degree of freedom.

Solved with L-BFGS on all frames of both hands together, in float64 on the CPU (or the GPU).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.hand_dofs import DOF_NAMES, NUM_DOFS, clamp_to_limits, dof_limits
from pipeline.core.hand_model import HandModel
from pipeline.core.progress import Progress, no_progress
from pipeline.core.skeleton import FINGERTIPS

LEFT, RIGHT = 0, 1

RELAXED = {
    "thumb_cmc_abd": 0.30,
    "thumb_cmc_flex": 0.30,
    "thumb_cmc_rot": -0.40,
    "thumb_mcp_flex": 0.20,
    "thumb_ip_flex": 0.20,
    **{f"{finger}_mcp_flex": 0.45 for finger in ("index", "middle", "ring", "pinky")},
    **{f"{finger}_pip_flex": 0.75 for finger in ("index", "middle", "ring", "pinky")},
    **{f"{finger}_dip_flex": 0.35 for finger in ("index", "middle", "ring", "pinky")},
}
"""A relaxed playing hand: fingers curved, thumb turned toward them (radians)."""


@dataclass(frozen=True)
class SolverWeights:
    """Weights of the loss terms (per frame, per unit in millimetres or radians)."""

    pressing_tip: float = 300.0
    active_tip: float = 4.0
    resting_tip: float = 0.15
    clearance: float = 200.0
    clearance_z: float = 0.0135
    clearance_margin: float = 0.001
    wrist_height: float = 0.02
    wrist_height_m: float = 0.065
    wrist_yaw: float = 2.0
    wrist_tilt: float = 5.0
    relaxed: float = 1.0
    limits: float = 1e4
    acceleration: float = 100.0
    wrist_acceleration: float = 5.0
    wrist_turn_acceleration: float = 3000.0
    hands_apart: float = 50.0
    hands_apart_m: float = 0.07
    key_depth: float = 5000.0
    key_depth_margin: float = 0.0005
    key_depth_reach_mm: float = 1.0
    # The wrist position's unit in the optimiser's variables (see solve_poses).
    translation_unit_m: float = 1.0
    iterations: int = 300


@dataclass(frozen=True)
class HandPoses:
    """Solved motion of both hands on the frame times.

    Attributes
    ----------
    dofs
        (F, 2, 27) the simulated hand's degrees of freedom (metres, radians), left then right.
    joints
        (F, 2, 21, 3) joints in the contract's order, metres.
    tip_error_mm
        (F, 2, 5) distance of each fingertip from its target.
    """

    dofs: NDArray[np.float64]
    joints: NDArray[np.float64]
    tip_error_mm: NDArray[np.float64]


def relaxed_dofs() -> torch.Tensor:
    """(27,) the relaxed hand at the origin, palm down, fingers along +y."""
    dofs = torch.zeros(NUM_DOFS, dtype=torch.float64)
    for name, value in RELAXED.items():
        dofs[DOF_NAMES.index(name)] = value
    return dofs


def solve_poses(
    tips: NDArray[np.float64],
    weights: NDArray[np.float64],
    pressing: NDArray[np.bool_],
    centre: NDArray[np.float64],
    models: tuple[HandModel, HandModel],
    betas: NDArray[np.float64],
    *,
    press_z: NDArray[np.float64] | None = None,
    down: NDArray[np.bool_] | None = None,
    solver: SolverWeights | None = None,
    initial: NDArray[np.float64] | None = None,
    progress: Progress | None = None,
) -> HandPoses:
    """Poses of both hands that put the fingertips on their targets.

    Parameters
    ----------
    tips
        (F, 2, 5, 3) fingertip targets, metres (thumb to little finger).
    weights
        (F, 2, 5) in [0, 1]: how much each target matters (1 while playing, 0 at rest).
    pressing
        (F, 2, 5) bool: the fingertip holds a key down or is about to press or release one;
        these targets are met closely and the clearance barrier does not apply to them.
    centre
        (F, 2, 3) each hand's reference point (lateral position of its middle finger).
    models
        The left and the right hand model, float64.
    betas
        (2, 10) shape coefficients of each hand.
    press_z, down
        (F, 2, 5) the height (m) of the press depth of the key under each pressing fingertip
        (NaN where none) and whether the key must be down there (else up); ``None``: no
        barrier.
    initial
        (F, 2, 27) DoFs to start from (an earlier solve of the same targets); ``None``: relaxed
        hands placed on the targets.
    """
    solver = solver or SolverWeights()
    progress = progress or no_progress()
    device = next(iter(models[0].buffers())).device
    target = torch.as_tensor(tips, dtype=torch.float64, device=device)
    weight = _tip_weights(weights, pressing, solver, device)
    press = torch.as_tensor(pressing, device=device)
    beta = torch.as_tensor(betas, dtype=torch.float64, device=device)
    depth = _key_depth(press_z, down, target.shape[:3], device)
    if initial is None:
        dofs = _initial_dofs(models, beta, target, centre, device)
    else:
        dofs = torch.as_tensor(initial, dtype=torch.float64, device=device).clone()
    yaw = _forearm_yaw(torch.as_tensor(centre, dtype=torch.float64, device=device))
    lo, hi = dof_limits(torch.float64, device)
    relaxed = relaxed_dofs().to(device)
    # The optimiser's variables: angles in radians, the wrist's position in units of
    # ``translation_unit_m``. In metres its curvature is hundreds of times the angles' (a
    # joint's lever is a few centimetres), which L-BFGS corrects only slowly; in units of a few
    # centimetres the fingers settle sooner, the wrist's long moves later. Neither converges
    # first on every passage, so the corpus tries the other where one falls short.
    unit = torch.ones(NUM_DOFS, dtype=torch.float64, device=device)
    unit[:3] = solver.translation_unit_m
    scaled = (dofs / unit).requires_grad_(True)
    optimiser = torch.optim.LBFGS(
        [scaled],
        lr=1.0,
        max_iter=solver.iterations,
        history_size=20,
        line_search_fn="strong_wolfe",
        tolerance_grad=1e-9,
        tolerance_change=1e-12,
    )
    state = {"evaluations": 0}

    def closure() -> torch.Tensor:
        optimiser.zero_grad()
        dofs = scaled * unit
        joints = _forward(models, dofs, beta)
        loss = _loss(dofs, joints, target, weight, press, yaw, relaxed, lo, hi, solver)
        loss = loss + _key_depth_loss(joints, depth, solver) / dofs.shape[0]
        loss.backward()
        state["evaluations"] += 1
        progress(min(state["evaluations"] / (1.3 * solver.iterations), 1.0), "solving poses")
        return loss

    # One thread: on two cores torch's thread pool costs more than it gains for this problem
    # size, and many times more when other processes compete for the cores.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        optimiser.step(closure)
    finally:
        torch.set_num_threads(threads)
    with torch.no_grad():
        final = clamp_to_limits(scaled.detach() * unit)
        joints = _forward(models, final, beta)
        error = torch.linalg.norm(joints[:, :, FINGERTIPS] - target, dim=-1) * 1000
    return HandPoses(
        dofs=final.cpu().numpy(), joints=joints.cpu().numpy(), tip_error_mm=error.cpu().numpy()
    )


def _tip_weights(weights, pressing, solver: SolverWeights, device) -> torch.Tensor:
    active = torch.as_tensor(weights, dtype=torch.float64, device=device)
    press = torch.as_tensor(pressing, dtype=torch.float64, device=device)
    weight = solver.resting_tip + (solver.active_tip - solver.resting_tip) * active
    return torch.where(press > 0, torch.full_like(weight, solver.pressing_tip), weight)


def _key_depth(press_z, down, shape, device):
    """``(press_z, sign)`` tensors of shape (F, 2, 5): the press depth's height (0 where none)
    and +1 where the fingertip must be below it, -1 above, 0 free; ``None`` without depths."""
    if press_z is None or down is None:
        return None
    z = np.asarray(press_z, dtype=np.float64).reshape(shape)
    below = np.asarray(down, dtype=bool).reshape(shape)
    known = np.isfinite(z)
    sign = np.where(known, np.where(below, 1.0, -1.0), 0.0)
    return (
        torch.as_tensor(np.where(known, z, 0.0), dtype=torch.float64, device=device),
        torch.as_tensor(sign, dtype=torch.float64, device=device),
    )


def _key_depth_loss(joints, depth, solver: SolverWeights) -> torch.Tensor | float:
    """Squared millimetres by which pressing fingertips lie on the wrong side of the press
    depth, ``key_depth_margin`` counted in (the key must be clearly down or up)."""
    if depth is None:
        return 0.0
    press_z, sign = depth
    z = joints[:, :, FINGERTIPS, 2]
    wrong = torch.relu(sign * (z - press_z) * 1000.0 + solver.key_depth_margin * 1000.0)
    wrong = torch.where(sign != 0, wrong, 0.0)
    # Quadratic over the last millimetre, linear beyond: far from its key a fingertip is led by
    # its target (the barrier is for the boundary frames' millimetre), so a stretched hand's
    # first iterations are not dominated by it.
    cap = solver.key_depth_reach_mm
    huber = torch.where(wrong < cap, wrong**2, 2 * cap * wrong - cap**2)
    return solver.key_depth * torch.sum(huber)


def _forward(models, dofs: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
    """(F, 2, 21, 3) joints of both hands."""
    joints = [models[h].forward_dofs(dofs[:, h], betas[h]).joints21 for h in (LEFT, RIGHT)]
    return torch.stack(joints, dim=1)


def _initial_dofs(models, betas, target, centre, device) -> torch.Tensor:
    """Relaxed hands placed so that their mean fingertip lies on the targets' mean."""
    relaxed = relaxed_dofs().to(device)
    frames = target.shape[0]
    dofs = relaxed.repeat(frames, 2, 1)
    for h in (LEFT, RIGHT):
        rest_tips = models[h].forward_dofs(relaxed, betas[h]).joints21[list(FINGERTIPS)]
        offset = rest_tips.mean(dim=0)
        mean_target = target[:, h].mean(dim=1)
        dofs[:, h, 0:3] = mean_target - offset
    return dofs.detach()


def _forearm_yaw(centre: torch.Tensor) -> torch.Tensor:
    """(F, 2) the wrist yaw a forearm from the player's elbow gives (radians about z)."""
    elbow = torch.tensor([[-0.22, -0.32], [0.22, -0.32]], dtype=centre.dtype, device=centre.device)
    reach = centre[..., :2] - elbow
    # Fingers point along +y at zero yaw; a hand to the right of its elbow turns clockwise.
    return -torch.atan2(reach[..., 0], reach[..., 1]) * 0.6


def _loss(dofs, joints, target, weight, press, yaw, relaxed, lo, hi, solver: SolverWeights):
    frames = dofs.shape[0]
    tips = joints[:, :, FINGERTIPS]
    error_mm = (tips - target) * 1000.0
    loss = torch.sum(weight * torch.sum(error_mm**2, dim=-1))
    # Fingertips that are not pressing may go as low as their targets (which never press) but
    # no lower, up to the black keys' tops.
    floor = torch.minimum(target[..., 2], torch.full_like(target[..., 2], solver.clearance_z))
    clear_mm = torch.relu((floor - solver.clearance_margin - tips[..., 2]) * 1000.0)
    loss = loss + solver.clearance * torch.sum(torch.where(press, 0.0, clear_mm**2))
    wrist = joints[:, :, 0]
    loss = loss + solver.wrist_height * torch.sum(
        ((wrist[..., 2] - solver.wrist_height_m) * 1e3) ** 2
    )
    loss = loss + solver.wrist_yaw * torch.sum((dofs[..., 5] - yaw) ** 2)
    loss = loss + solver.wrist_tilt * torch.sum(dofs[..., 3:5] ** 2)
    loss = loss + solver.relaxed * torch.sum((dofs[..., 6:] - relaxed[6:]) ** 2)
    loss = loss + solver.limits * torch.sum(torch.relu(lo - dofs) ** 2 + torch.relu(dofs - hi) ** 2)
    gap = wrist[:, RIGHT, 0] - wrist[:, LEFT, 0]
    loss = loss + solver.hands_apart * torch.sum(
        torch.relu((solver.hands_apart_m - gap) * 1e3) ** 2
    )
    if frames > 2:
        accel = dofs[2:] - 2 * dofs[1:-1] + dofs[:-2]
        loss = loss + solver.wrist_acceleration * torch.sum((accel[..., :3] * 1e3) ** 2)
        loss = loss + solver.wrist_turn_acceleration * torch.sum(accel[..., 3:6] ** 2)
        loss = loss + solver.acceleration * torch.sum(accel[..., 6:] ** 2)
    return loss / frames
