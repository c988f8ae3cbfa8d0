"""The 27 degrees of freedom of the simulated hand (paper, section 4.3) and the hand pose.

The physics hand the synthesis work drives has, per hand, a 6-DoF wrist (3 slides, 3 hinges), a
3-DoF thumb base (CMC), 2-DoF MCPs on the four fingers, and 1-DoF hinges elsewhere: 27 in all.
This module maps between that joint space and the hand layer's MANO-style pose
``(global_orient, pose, transl)``, both ways, and holds the joint limits.

DoF order (also the order of the joints in a MuJoCo model of the hand)
----------------------------------------------------------------------
=====  ==================  ======  ===========  ==========================================
index  name                kind    MANO joint   axis
=====  ==================  ======  ===========  ==========================================
0-2    wrist_tx/ty/tz      slide   0 (wrist)    world x, y, z; equal to ``transl``
3-5    wrist_rx/ry/rz      hinge   0 (wrist)    world x, then y, then z (see below)
6      thumb_cmc_abd       hinge   13           thumb frame "abd" axis (pad normal)
7      thumb_cmc_flex      hinge   13           thumb frame "flex" axis
8      thumb_cmc_rot       hinge   13           along the thumb metacarpal
9      thumb_mcp_flex      hinge   14           flex
10     thumb_ip_flex       hinge   15           flex
11-14  index_mcp_abd, index_mcp_flex, index_pip_flex, index_dip_flex    (MANO 1, 1, 2, 3)
15-18  middle_...          same four                                     (MANO 4, 4, 5, 6)
19-22  ring_...            same four                                     (MANO 10, 10, 11, 12)
23-26  pinky_...           same four                                     (MANO 7, 7, 8, 9)
=====  ==================  ======  ===========  ==========================================

Axes and signs
--------------
Each MANO joint ``j`` gets a frame ``F_j`` (3x3, columns ``flex``, ``abd``, ``twist``) from the
model's rest pose, in the model frame: ``twist`` along the bone from the joint to its child,
``flex`` perpendicular to the bone and to the pad (palmar) direction, ``abd`` along the pad
normal. Signs are anatomical and the same for both hands: **positive flexion curls the digit
towards the palm** (the thumb towards its pad); **positive abduction turns a finger towards
the thumb**. (For the left hand the axes are the mirror images, so the same DoF values give
mirrored finger motion.) A joint's local rotation is

    R_j = F_j @ Ry(abd) @ Rx(flex) @ Rz(twist) @ F_j.T

i.e. hinges applied in table order, each about an axis already moved by the ones before it:
exactly MuJoCo's composition of several hinge joints in one body, with axes ``F_j[:, 1]``,
``F_j[:, 0]``, ``F_j[:, 2]`` in the body frame. One-DoF joints keep only ``Rx(flex)``.

The wrist: ``global_orient = Rx(rx) @ Ry(ry) @ Rz(rz) @ R0`` with hinges about the world x, y
and z axes in that order, applied to the rest orientation ``R0`` (:func:`wrist_rest_rotation`):
palm down, fingers along world +y (away from the player, into the keys), thumb towards the
middle of the keyboard. A MuJoCo root body with ``quat = R0`` and slide and hinge axes
``R0.T @ e_x``, ``R0.T @ e_y``, ``R0.T @ e_z`` reproduces this. ``R0`` keeps playing postures
far from the gimbal lock at ``ry = +-90 deg`` (a hand rolled onto its side).

Translation: the slides are MANO's ``transl``. The layer puts the wrist at
``J0(betas) + transl``, so a MuJoCo root body placed at the shaped rest wrist ``J0(betas)``
with slide joints ``(tx, ty, tz)`` lands in the same place.

From pose to DoFs
-----------------
:func:`pose_to_dofs` inverts the map exactly for poses inside the 27-DoF subspace. For a general
MANO pose it drops what the hinges cannot express, choosing the in-subspace rotation that
points the joint's bone the same way (the child joint lands where the full rotation puts it):
the MCPs drop the twist about their own bone; the 1-DoF hinges keep the flexion angle of the
bone's projection onto their plane. The map is a projection: applying it twice changes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from pipeline.core.hand_template import DIGIT_JOINTS, DIGIT_NAMES
from pipeline.core.rotations import (
    axis_angle_to_matrix,
    euler_angles_to_matrix,
    matrix_to_axis_angle,
    matrix_to_euler_angles,
)
from pipeline.core.skeleton import SIDES, Side

__all__ = [
    "DOFS",
    "DOF_NAMES",
    "NUM_DOFS",
    "Dof",
    "DofFrames",
    "clamp_to_limits",
    "dof_limits",
    "dofs_to_pose",
    "dofs_to_rotations",
    "mirror_dofs",
    "pose_to_dofs",
    "rotations_to_dofs",
    "within_limits",
    "wrist_rest_rotation",
]

NUM_DOFS = 27

# Slots of a joint's three angles, in composition order: abduction (frame y), flexion (frame
# x), twist (frame z).
_ABD, _FLEX, _TWIST = 0, 1, 2
_EULER = "yxz"


@dataclass(frozen=True)
class Dof:
    """One degree of freedom of the simulated hand.

    Parameters
    ----------
    name
        Joint name, also the MuJoCo joint name (prefix it with the side there).
    kind
        ``"slide"`` (metres) or ``"hinge"`` (radians).
    joint
        The MANO joint it moves (0 = wrist).
    slot
        For hinges of joints 1-15: which angle of the joint, 0 abduction, 1 flexion, 2 twist;
        for the wrist, the world axis (0 x, 1 y, 2 z).
    lower, upper
        Joint limits; ``+-inf`` for the wrist slides.
    """

    name: str
    kind: Literal["slide", "hinge"]
    joint: int
    slot: int
    lower: float
    upper: float


def _deg(lower: float, upper: float) -> tuple[float, float]:
    return math.radians(lower), math.radians(upper)


# Limits for piano playing, in degrees. Flexion: MCP from 30 deg hyperextension (wide
# stretches) to 85 deg (short of the 90 deg where the MCP's abduction axis lines up with the
# bone and the decomposition degenerates); PIP to 110; DIP and thumb IP allow the
# hyperextension pianists show when a joint gives way under a forte press. Abduction
# (positive towards the thumb): the index and pinky spread furthest, the pinky away from the
# hand for octaves. Thumb CMC: the wide opposition range of thumb passing-under.
_FINGER_LIMITS = {
    "index": {
        "mcp_abd": (-20, 25),
        "mcp_flex": (-30, 85),
        "pip_flex": (-5, 110),
        "dip_flex": (-20, 80),
    },
    "middle": {
        "mcp_abd": (-20, 20),
        "mcp_flex": (-30, 85),
        "pip_flex": (-5, 110),
        "dip_flex": (-20, 80),
    },
    "ring": {
        "mcp_abd": (-25, 15),
        "mcp_flex": (-30, 85),
        "pip_flex": (-5, 110),
        "dip_flex": (-20, 80),
    },
    "pinky": {
        "mcp_abd": (-40, 15),
        "mcp_flex": (-30, 85),
        "pip_flex": (-5, 110),
        "dip_flex": (-20, 80),
    },
}
_THUMB_LIMITS = {
    "cmc_abd": (-30, 45),
    "cmc_flex": (-35, 60),
    "cmc_rot": (-40, 40),
    "mcp_flex": (-20, 65),
    "ip_flex": (-30, 85),
}


def _dof_table() -> tuple[Dof, ...]:
    inf = math.inf
    table = [Dof(f"wrist_t{a}", "slide", 0, i, -inf, inf) for i, a in enumerate("xyz")]
    table += [
        Dof("wrist_rx", "hinge", 0, 0, *_deg(-180, 180)),
        Dof("wrist_ry", "hinge", 0, 1, *_deg(-85, 85)),
        Dof("wrist_rz", "hinge", 0, 2, *_deg(-180, 180)),
    ]
    cmc, mcp, ip = DIGIT_JOINTS[0]
    thumb = [
        ("cmc_abd", cmc, _ABD),
        ("cmc_flex", cmc, _FLEX),
        ("cmc_rot", cmc, _TWIST),
        ("mcp_flex", mcp, _FLEX),
        ("ip_flex", ip, _FLEX),
    ]
    table += [Dof(f"thumb_{n}", "hinge", j, s, *_deg(*_THUMB_LIMITS[n])) for n, j, s in thumb]
    for digit in range(1, 5):
        name = DIGIT_NAMES[digit]
        base, middle, distal = DIGIT_JOINTS[digit]
        joints = [
            ("mcp_abd", base, _ABD),
            ("mcp_flex", base, _FLEX),
            ("pip_flex", middle, _FLEX),
            ("dip_flex", distal, _FLEX),
        ]
        table += [
            Dof(f"{name}_{n}", "hinge", j, s, *_deg(*_FINGER_LIMITS[name][n])) for n, j, s in joints
        ]
    assert len(table) == NUM_DOFS
    return tuple(table)


#: The 27 DoFs in order; see the module docstring.
DOFS: tuple[Dof, ...] = _dof_table()
DOF_NAMES: tuple[str, ...] = tuple(d.name for d in DOFS)

# For each MANO joint 1..15 and slot (abd, flex, twist): the DoF index, or NUM_DOFS (a zero).
_SLOT_TO_DOF = np.full((15, 3), NUM_DOFS, dtype=np.int64)
for _i, _d in enumerate(DOFS):
    if _d.joint > 0:
        _SLOT_TO_DOF[_d.joint - 1, _d.slot] = _i
# For each finger DoF (6..26): its position in the flattened (15, 3) angle array.
_DOF_TO_SLOT = np.array([(d.joint - 1) * 3 + d.slot for d in DOFS[6:]], dtype=np.int64)
# Joints with a single hinge (flexion only).
_HINGE_ONLY = np.array([(_SLOT_TO_DOF[j] < NUM_DOFS).sum() == 1 for j in range(15)])

_MIRROR_SIGN = np.ones(NUM_DOFS)
# Mirroring through the world y-z plane (the keyboard's middle): x translation and the
# rotations about y and z change sign; the anatomical finger angles do not.
_MIRROR_SIGN[[0, 4, 5]] = -1.0


def wrist_rest_rotation(side: Side) -> np.ndarray:
    """``R0``: the sim hand's orientation at zero wrist DoFs (model frame to world).

    Palm down (world -z), fingers along world +y, thumb towards the keyboard's middle (world -x
    for the right hand, +x for the left).

    Returns
    -------
    numpy.ndarray
        ``(3, 3)`` rotation matrix.
    """
    if side == "right":
        # Model -x (fingers) -> world +y, model -y (palm) -> world -z, model +z (thumb) -> -x.
        return np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    if side == "left":
        # Model +x (fingers) -> world +y, model -y (palm) -> world -z, model +z (thumb) -> +x.
        return np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    raise ValueError(f"side must be 'left' or 'right', got {side!r}")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _frame(bone: np.ndarray, pad: np.ndarray, sign: float) -> np.ndarray:
    """Columns ``(flex, abd, twist)``: a rotation matrix, mirror-equivariant through ``sign``."""
    d = _unit(bone)
    p = _unit(pad - np.dot(pad, d) * d)
    # flex = d x p rotates the bone towards the pad; abd = -sign * p rotates it towards the
    # thumb; twist = sign * d. Both hands give det = +1.
    return np.stack([np.cross(d, p), -sign * p, sign * d], axis=1)


@dataclass(frozen=True, eq=False)
class DofFrames:
    """Per-joint hinge frames and the wrist's rest orientation for one hand model.

    Parameters
    ----------
    side
        ``"left"`` or ``"right"``.
    joint_frames
        ``(15, 3, 3)`` frames of MANO joints 1..15 in the model frame, columns
        ``(flex, abd, twist)`` axes.
    wrist_rest
        ``(3, 3)`` ``R0`` of :func:`wrist_rest_rotation`.
    """

    side: Side
    joint_frames: np.ndarray
    wrist_rest: np.ndarray

    @classmethod
    def from_rest_pose(cls, joints: np.ndarray, tips: np.ndarray, side: Side) -> DofFrames:
        """Frames from a model's rest pose.

        Parameters
        ----------
        joints
            ``(16, 3)`` rest joints, MANO order, model frame.
        tips
            ``(5, 3)`` rest fingertips, thumb to pinky.
        side
            ``"left"`` or ``"right"``.
        """
        if side not in SIDES:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        sign = 1.0 if side == "right" else -1.0
        joints = np.asarray(joints, dtype=np.float64)
        tips = np.asarray(tips, dtype=np.float64)
        wrist = joints[0]
        index_mcp, middle_mcp, pinky_mcp = joints[1], joints[4], joints[7]
        # Palm normal pointing out of the palm; the cross product flips with handedness.
        palmar = sign * _unit(np.cross(index_mcp - wrist, pinky_mcp - wrist))
        thumb_side = sign * _unit(np.cross(middle_mcp - wrist, palmar))
        # The thumb pad faces between the palm normal and the fingers.
        thumb_pad = _unit(palmar - thumb_side)
        frames = np.zeros((15, 3, 3))
        for digit, chain in enumerate(DIGIT_JOINTS):
            points = [*(joints[j] for j in chain), tips[digit]]
            pad = thumb_pad if digit == 0 else palmar
            for k, joint in enumerate(chain):
                frames[joint - 1] = _frame(points[k + 1] - points[k], pad, sign)
        return cls(side=side, joint_frames=frames, wrist_rest=wrist_rest_rotation(side))

    def hinge_axes(self) -> np.ndarray:
        """``(27, 3)`` each DoF's axis in its body's rest frame (model frame for the fingers,
        world for the wrist); for a MuJoCo model."""
        axes = np.zeros((NUM_DOFS, 3))
        column = {_ABD: 1, _FLEX: 0, _TWIST: 2}
        for i, dof in enumerate(DOFS):
            if dof.joint == 0:
                axes[i, dof.slot] = 1.0
            else:
                axes[i] = self.joint_frames[dof.joint - 1][:, column[dof.slot]]
        return axes

    def tensors(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(joint_frames, wrist_rest)`` as tensors of ``like``'s dtype and device."""
        return (
            torch.as_tensor(self.joint_frames, dtype=like.dtype, device=like.device),
            torch.as_tensor(self.wrist_rest, dtype=like.dtype, device=like.device),
        )


def _check_dofs(dofs: torch.Tensor) -> None:
    if dofs.shape[-1:] != (NUM_DOFS,):
        raise ValueError(f"dofs must have shape (..., {NUM_DOFS}), got {tuple(dofs.shape)}")


def dofs_to_rotations(
    dofs: torch.Tensor, frames: DofFrames
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """DoFs to the layer's rotations, as matrices (no axis-angle round trip).

    Parameters
    ----------
    dofs
        ``(..., 27)`` in :data:`DOFS` order; metres and radians.
    frames
        The hand model's :class:`DofFrames`.

    Returns
    -------
    global_rotation
        ``(..., 3, 3)`` ``Rx(rx) @ Ry(ry) @ Rz(rz) @ R0``.
    local_rotations
        ``(..., 15, 3, 3)`` rotations of MANO joints 1..15 relative to their parents.
    transl
        ``(..., 3)`` metres.
    """
    _check_dofs(dofs)
    joint_frames, wrist_rest = frames.tensors(dofs)
    padded = torch.cat([dofs, torch.zeros_like(dofs[..., :1])], dim=-1)
    angles = padded[..., torch.as_tensor(_SLOT_TO_DOF, device=dofs.device)]  # (..., 15, 3)
    inner = euler_angles_to_matrix(angles, _EULER)
    local = joint_frames @ inner @ joint_frames.transpose(-1, -2)
    global_rotation = euler_angles_to_matrix(dofs[..., 3:6], "xyz") @ wrist_rest
    return global_rotation, local, dofs[..., :3]


def dofs_to_pose(
    dofs: torch.Tensor, frames: DofFrames
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """DoFs to ``(global_orient, pose, transl)`` in axis-angle, as the layer and MANO take them.

    Parameters
    ----------
    dofs
        ``(..., 27)``.
    frames
        The hand model's :class:`DofFrames`.

    Returns
    -------
    global_orient
        ``(..., 3)`` rotation vector.
    pose
        ``(..., 45)`` rotation vectors of MANO joints 1..15.
    transl
        ``(..., 3)`` metres.
    """
    global_rotation, local, transl = dofs_to_rotations(dofs, frames)
    pose = matrix_to_axis_angle(local).flatten(-2)
    return matrix_to_axis_angle(global_rotation), pose, transl


def rotations_to_dofs(
    global_rotation: torch.Tensor,
    local_rotations: torch.Tensor,
    transl: torch.Tensor,
    frames: DofFrames,
) -> torch.Tensor:
    """The DoFs closest to a pose given as rotation matrices (exact inside the subspace).

    Parameters
    ----------
    global_rotation
        ``(..., 3, 3)``.
    local_rotations
        ``(..., 15, 3, 3)`` MANO joints 1..15.
    transl
        ``(..., 3)`` metres.
    frames
        The hand model's :class:`DofFrames`.

    Returns
    -------
    torch.Tensor
        ``(..., 27)``; wrist and MCP angles in the ranges of
        :func:`~pipeline.core.rotations.matrix_to_euler_angles`, hinges in ``(-pi, pi]``.
    """
    batch = tuple(local_rotations.shape[:-3])
    if local_rotations.shape[-3:] != (15, 3, 3):
        raise ValueError(
            f"local_rotations must have shape (..., 15, 3, 3), got {tuple(local_rotations.shape)}"
        )
    if global_rotation.shape != (*batch, 3, 3) or transl.shape != (*batch, 3):
        raise ValueError(
            f"global_rotation and transl must have shapes {(*batch, 3, 3)} and {(*batch, 3)}, "
            f"got {tuple(global_rotation.shape)} and {tuple(transl.shape)}"
        )
    joint_frames, wrist_rest = frames.tensors(local_rotations)
    inner = joint_frames.transpose(-1, -2) @ local_rotations @ joint_frames
    euler = matrix_to_euler_angles(inner, _EULER)  # (..., 15, 3): abd, flex, twist
    # One-hinge joints: the flexion that points the bone (frame z after rotation) the same way
    # projected onto the hinge plane; unlike the Euler middle angle it covers the whole circle.
    bone = inner[..., :, 2]
    hinge_flex = torch.atan2(-bone[..., 1], bone[..., 2])
    hinge_only = torch.as_tensor(_HINGE_ONLY, device=inner.device)
    flex = torch.where(hinge_only, hinge_flex, euler[..., _FLEX])
    angles = torch.stack([euler[..., _ABD], flex, euler[..., _TWIST]], dim=-1).flatten(-2)
    fingers = angles[..., torch.as_tensor(_DOF_TO_SLOT, device=inner.device)]
    wrist = matrix_to_euler_angles(global_rotation @ wrist_rest.transpose(-1, -2), "xyz")
    return torch.cat([transl, wrist, fingers], dim=-1)


def pose_to_dofs(
    global_orient: torch.Tensor,
    pose: torch.Tensor,
    transl: torch.Tensor,
    frames: DofFrames,
) -> torch.Tensor:
    """The DoFs closest to a MANO-style pose (exact inside the subspace).

    Parameters
    ----------
    global_orient
        ``(..., 3)`` rotation vector, or ``(..., 3, 3)`` matrix (as in FürElise's
        ``global_rotation``).
    pose
        ``(..., 45)`` rotation vectors of MANO joints 1..15.
    transl
        ``(..., 3)`` metres.
    frames
        The hand model's :class:`DofFrames`.

    Returns
    -------
    torch.Tensor
        ``(..., 27)``.
    """
    if pose.shape[-1:] != (45,):
        raise ValueError(f"pose must have shape (..., 45), got {tuple(pose.shape)}")
    batch = pose.shape[:-1]
    if global_orient.shape == (*batch, 3, 3):
        global_rotation = global_orient
    elif global_orient.shape == (*batch, 3):
        global_rotation = axis_angle_to_matrix(global_orient)
    else:
        raise ValueError(
            f"global_orient must have shape {(*batch, 3)} or {(*batch, 3, 3)}, "
            f"got {tuple(global_orient.shape)}"
        )
    local = axis_angle_to_matrix(pose.unflatten(-1, (15, 3)))
    return rotations_to_dofs(global_rotation, local, transl, frames)


_LOWER = tuple(d.lower for d in DOFS)
_UPPER = tuple(d.upper for d in DOFS)


def dof_limits(
    dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(lower, upper)``, each ``(27,)``: the joint limits (metres, radians; slides infinite)."""
    return (
        torch.tensor(_LOWER, dtype=dtype, device=device),
        torch.tensor(_UPPER, dtype=dtype, device=device),
    )


def clamp_to_limits(dofs: torch.Tensor) -> torch.Tensor:
    """Each DoF clamped into its limits, ``(..., 27) -> (..., 27)`` (differentiable inside)."""
    _check_dofs(dofs)
    lower, upper = dof_limits(dofs.dtype, dofs.device)
    return torch.clamp(dofs, min=lower, max=upper)


def within_limits(dofs: torch.Tensor, atol: float = 1e-6) -> torch.Tensor:
    """``(..., 27) -> (...)`` bool: every DoF within its limits (to ``atol``), none NaN."""
    _check_dofs(dofs)
    lower, upper = dof_limits(dofs.dtype, dofs.device)
    return ((dofs >= lower - atol) & (dofs <= upper + atol)).all(dim=-1)


def mirror_dofs(dofs: torch.Tensor) -> torch.Tensor:
    """DoFs of the other hand that make the mirror image of this hand's motion.

    Mirrors through the world y-z plane: ``left(mirror_dofs(d))`` is ``right(d)`` with world x
    negated (and the other way round). The finger angles are anatomical and carry over as they
    are; ``wrist_tx``, ``wrist_ry`` and ``wrist_rz`` change sign.
    """
    _check_dofs(dofs)
    return dofs * torch.as_tensor(_MIRROR_SIGN, dtype=dofs.dtype, device=dofs.device)
