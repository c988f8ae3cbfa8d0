"""The fit stage: the hand model fitted to the filtered joints, as the paper does (section 3.1).

Two steps, for both hands at once:

1. **Shape.** One set of shape coefficients for the session, from segment lengths: the median
   over *confident* frames (all 21 joints of the hand present, and a confidence above a threshold
   when one is given) of the 20 bones and of five rigid palm distances (between the thumb base and
   the knuckles), then the betas whose rest joints (:meth:`HandModel.rest_joints`, tips included)
   have those lengths, by L-BFGS with a small prior on the betas. Both hands share one shape by
   default (one person, twice the data, and a hand seen badly borrows the other's); ``shared_shape
   =False`` fits each hand alone.
2. **Pose.** Per frame and hand, the simulated hand's 27 DoFs (:mod:`pipeline.core.hand_dofs`):
   minimise the squared joint error (present joints only, weighted by a confidence when given,
   bridged joints weighted :data:`BRIDGED_WEIGHT`), plus a small first-difference term between
   consecutive frames, plus a stiff quadratic penalty outside the joint limits. Levenberg-Marquardt
   with a closed-form Jacobian (:func:`dof_jacobian`), batched over all frames of a hand, each
   frame damped on its own; the temporal term is handled red-black (even frames with the odd ones
   fixed, then the odd ones), so every step lowers the whole sequence's cost. Fitting in DoF space
   keeps every pose simulatable and makes the limits plain bounds; MANO's ``(global_orient, pose,
   transl)`` follow from :func:`~pipeline.core.hand_dofs.dofs_to_pose`, the output joints from the
   model.

The warm start is computed per frame without optimisation: the wrist's rotation and translation by
Kabsch on the six joints that are rigid with it (wrist, thumb base, four knuckles), then each
digit joint's rotation as the swing that points its rest bone along the measured one, level by
level down the chain, projected onto the 27 DoFs by
:func:`~pipeline.core.hand_dofs.rotations_to_dofs`.
A DoF whose bones are not all seen in a frame is interpolated in time from the frames where they
are.

Missing data: a hand-frame with fewer than :data:`MIN_JOINTS` present joints (or fewer than three
palm joints) is not fitted. Inside a gap of at most ``max_gap_frames`` such frames, the DoFs are
interpolated linearly from the fitted neighbours; longer gaps, and frames before the first or
after the last fitted one, are NaN in every output array.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.hand_dofs import (
    DOFS,
    NUM_DOFS,
    clamp_to_limits,
    dof_limits,
    dofs_to_pose,
    rotations_to_dofs,
)
from pipeline.core.hand_model import MANO_PARENTS, MANO_TO_MEDIAPIPE, NUM_BETAS, HandModel
from pipeline.core.hand_template import builtin_hand_params
from pipeline.core.npz_io import read_npz
from pipeline.core.progress import Progress, no_progress
from pipeline.core.rotations import axis_angle_to_matrix
from pipeline.core.skeleton import BONES, FINGER_BASES, PALM_JOINTS, SIDES
from pipeline.data.layout import FILTERED_FILE, FIT_FILE, results_file
from pipeline.data.session import load_session
from pipeline.reconstruction.filtering import read_joints_npz

__all__ = [
    "BRIDGED_WEIGHT",
    "FIT_ARRAYS",
    "SEGMENTS",
    "FitOptions",
    "FitResult",
    "confident_frames",
    "dof_jacobian",
    "fit_shape",
    "initial_dofs",
    "measured_segment_lengths",
    "model_segment_lengths",
    "run_fit",
    "write_fit",
]

#: Segments whose length does not depend on the pose: the 20 bones, then palm distances.
SEGMENTS: tuple[tuple[int, int], ...] = BONES + (
    (1, 5),
    (5, 9),
    (9, 13),
    (13, 17),
    (5, 17),
)
#: A hand-frame with fewer present joints is not fitted.
MIN_JOINTS = 8
#: Relative weight of a joint the filter bridged: the model fills a joint missing among seen
#: ones better than an interpolation in time does (docs/filter_fit.md), but a hand bridged
#: whole still follows the bridge.
BRIDGED_WEIGHT = 0.05
#: The temporal term measures translations in units of this many metres (like radians).
_SLIDE_UNIT_M = 0.1
#: DoFs that are angles on the whole circle (the wrist's x and z hinges).
_PERIODIC = np.zeros(NUM_DOFS, dtype=bool)
_PERIODIC[[3, 5]] = True


@dataclass(frozen=True)
class FitOptions:
    """Weights and iteration counts of the fit (the defaults are measured in the docs).

    Attributes
    ----------
    temporal_weight
        Weight of ``sum ||d_t - d_{t-1}||^2`` (radians, and translations in units of 0.1 m)
        against the per-frame mean squared joint error in mm^2.
    limit_weight
        Weight of the squared violation of the joint limits (radians), same units.
    iterations
        L-BFGS iterations of the pose fit (over the whole sequence).
    shape_prior
        Weight of ``sum betas^2`` against the squared segment-length errors in mm^2.
    shared_shape
        One shape for both hands (``True``) or one per hand.
    min_confidence
        With a confidence, a frame is used for the shape only when all its joints reach this.
    max_gap_frames
        Longest run of unfitted hand-frames whose DoFs are interpolated from the neighbours.
    cpu_threads
        Torch's CPU threads during the fit (restored afterwards); ``None`` leaves torch's
        setting. One by default: the fit's tensors are small, and on a busy 2-core machine two
        threads made it 25 times slower (threads waiting on each other), see the docs.
    """

    temporal_weight: float = 10.0
    limit_weight: float = 1.0e4
    iterations: int = 10
    shape_prior: float = 0.05
    shared_shape: bool = True
    min_confidence: float = 0.5
    max_gap_frames: int = 12
    cpu_threads: int | None = 1

    def as_dict(self) -> dict[str, Any]:
        return {
            "temporal_weight": self.temporal_weight,
            "limit_weight": self.limit_weight,
            "iterations": self.iterations,
            "shape_prior": self.shape_prior,
            "shared_shape": self.shared_shape,
            "min_confidence": self.min_confidence,
            "max_gap_frames": self.max_gap_frames,
        }  # cpu_threads changes only the speed: not part of the record


@dataclass(frozen=True)
class FitResult:
    """What :func:`run_fit` returns (NaN where a hand-frame has no fit).

    Attributes
    ----------
    joints
        ``(F, 2, 21, 3)`` float32 the model's joints, metres.
    global_orient
        ``(F, 2, 3)`` float32 axis-angle of the wrist (MANO's ``global_orient``).
    pose
        ``(F, 2, 45)`` float32 axis-angle of MANO's joints 1-15.
    transl
        ``(F, 2, 3)`` float32 metres (MANO's ``transl``).
    betas
        ``(2, 10)`` float32 shape coefficients (equal rows when the shape is shared).
    dofs
        ``(F, 2, 27)`` float32 the simulated hand's DoFs, metres and radians.
    fitted
        ``(F, 2)`` bool: the hand-frame was fitted to data (not interpolated, not NaN).
    residual_mm
        ``(F, 2)`` float32 mean distance of the input's present joints from the model's, mm.
    shape_frames
        ``(2,)`` how many confident frames of each hand measured the shape.
    parameters
        The options used, for the stage record.
    """

    joints: NDArray[np.float32]
    global_orient: NDArray[np.float32]
    pose: NDArray[np.float32]
    transl: NDArray[np.float32]
    betas: NDArray[np.float32]
    dofs: NDArray[np.float32]
    fitted: NDArray[np.bool_]
    residual_mm: NDArray[np.float32]
    shape_frames: tuple[int, int] = (0, 0)
    parameters: dict[str, Any] = field(default_factory=dict)

    def summary_lines(self) -> list[str]:
        """What the stage did, for a terminal."""
        frames = self.fitted.shape[0]
        shown = np.isfinite(self.dofs).all(axis=-1)
        lines = [
            f"shape from {self.shape_frames[0]} + {self.shape_frames[1]} confident frames "
            f"(left + right), betas {np.array2string(self.betas[1], precision=2)}",
        ]
        for hand, name in enumerate(SIDES):
            fitted = int(self.fitted[:, hand].sum())
            interpolated = int(shown[:, hand].sum()) - fitted
            residual = self.residual_mm[self.fitted[:, hand], hand]
            median = f"{np.median(residual):.2f} mm" if len(residual) else "-"
            lines.append(
                f"{name}: {fitted} of {frames} frames fitted, {interpolated} interpolated, "
                f"median residual {median}"
            )
        return lines


# ------------------------------------------------------------------------------ shape


def confident_frames(
    xyz: NDArray, confidence: NDArray | None = None, min_confidence: float = 0.5
) -> NDArray[np.bool_]:
    """``(F, 2)`` bool: every joint of the hand present (and confident, when given).

    Parameters
    ----------
    xyz
        ``(F, 2, 21, 3)`` metres, NaN where missing.
    confidence
        ``(F, 2, 21)`` in [0, 1], or ``None``.
    min_confidence
        Threshold on ``confidence``.
    """
    confident = np.isfinite(xyz).all(axis=(-1, -2))
    if confidence is not None:
        confident &= (np.nan_to_num(confidence) >= min_confidence).all(axis=-1)
    return confident


def measured_segment_lengths(xyz: NDArray, confident: NDArray) -> NDArray[np.float64]:
    """``(2, S)`` median length of each of :data:`SEGMENTS` over the confident frames, metres
    (NaN for a hand without confident frames)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    pairs = np.array(SEGMENTS)
    lengths = np.full((2, len(SEGMENTS)), np.nan)
    for hand in range(2):
        frames = xyz[confident[:, hand], hand]
        if len(frames):
            d = frames[:, pairs[:, 1]] - frames[:, pairs[:, 0]]
            lengths[hand] = np.median(np.linalg.norm(d, axis=-1), axis=0)
    return lengths


def model_segment_lengths(model: HandModel, betas: torch.Tensor) -> torch.Tensor:
    """``(..., S)`` lengths of :data:`SEGMENTS` of the rest hand for ``betas`` ``(..., 10)``,
    metres (differentiable)."""
    batch = betas.shape[:-1]
    zeros = torch.zeros(*batch, 48, dtype=model.dtype, device=model.device)
    joints = model.forward(zeros[..., :3], zeros[..., 3:], betas).joints21
    pairs = torch.tensor(SEGMENTS, device=model.device)
    return torch.linalg.vector_norm(
        joints[..., pairs[:, 1], :] - joints[..., pairs[:, 0], :], dim=-1
    )


def fit_shape(
    lengths: NDArray,
    models: tuple[HandModel, HandModel],
    *,
    shared: bool = True,
    prior: float = 0.05,
    iterations: int = 100,
) -> NDArray[np.float64]:
    """Shape coefficients whose rest segment lengths match measured ones.

    Minimises ``sum_s ((L_s(betas) - L_s) / 1 mm)^2 + prior * |betas|^2`` with L-BFGS.

    Parameters
    ----------
    lengths
        ``(2, S)`` measured lengths of :data:`SEGMENTS` per hand, metres; a NaN row (a hand never
        seen whole) does not count.
    models
        The left and right hand models.
    shared
        One shape for both hands, or one per hand.
    prior
        Weight of the prior that pulls the betas to 0 (it fixes the coefficients that move no
        joint and keeps the others plausible).
    iterations
        L-BFGS iterations.

    Returns
    -------
    numpy.ndarray
        ``(2, 10)`` betas; rows equal when ``shared``; zeros for a hand without data.
    """
    lengths_t = torch.as_tensor(np.nan_to_num(lengths), dtype=torch.float64)
    seen = torch.as_tensor(np.isfinite(lengths).all(axis=1))
    doubles = [HandModel(m.side, m.params, dtype=torch.float64) for m in models]
    rows = 1 if shared else 2
    betas = torch.zeros(rows, NUM_BETAS, dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.LBFGS(
        [betas],
        lr=1.0,
        max_iter=iterations,
        line_search_fn="strong_wolfe",
        tolerance_grad=1e-10,
        tolerance_change=1e-14,
    )

    def closure() -> torch.Tensor:
        optimizer.zero_grad()
        loss = prior * betas.square().sum()
        for hand in range(2):
            if seen[hand]:
                model_lengths = model_segment_lengths(doubles[hand], betas[hand % rows])
                loss = loss + ((model_lengths - lengths_t[hand]) * 1000.0).square().sum()
        loss.backward()
        return loss

    with _torch_threads(1):  # ten unknowns: threads only wait on each other
        optimizer.step(closure)
    result = (
        betas.detach().expand(2, NUM_BETAS).numpy().copy() if shared else betas.detach().numpy()
    )
    if not shared:
        result[~seen.numpy()] = 0.0
    return result


# ------------------------------------------------------------------------------ warm start


def _kabsch(
    model_points: torch.Tensor, points: torch.Tensor, weights: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation ``(B, 3, 3)`` and offset ``(B, 3)`` with ``R @ p + c ~ q``.

    ``model_points`` ``(P, 3)``, ``points`` ``(B, P, 3)`` (finite where ``weights`` > 0),
    ``weights`` ``(B, P)``; a frame with all weights 0 gets the identity."""
    w = weights / weights.sum(-1, keepdim=True).clamp_min(1e-12)
    p_mean = (w[..., None] * model_points).sum(-2)
    q_mean = (w[..., None] * points).sum(-2)
    cov = torch.einsum(
        "bp,bpi,bpj->bij", w, points - q_mean[:, None], model_points - p_mean[:, None]
    )
    u, _, vh = torch.linalg.svd(cov)
    sign = torch.sign(torch.linalg.det(u @ vh))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    d = torch.ones_like(u[..., 0])
    d[:, 2] = sign
    rotation = u @ torch.diag_embed(d) @ vh
    return rotation, q_mean - (rotation @ p_mean[..., None])[..., 0]


def _swing(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` the smallest rotation taking direction ``a`` to direction ``b``."""
    a = a / torch.linalg.vector_norm(a, dim=-1, keepdim=True).clamp_min(1e-12)
    b = b / torch.linalg.vector_norm(b, dim=-1, keepdim=True).clamp_min(1e-12)
    axis = torch.cross(a, b, dim=-1)
    sin = torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    angle = torch.atan2(sin, (a * b).sum(-1, keepdim=True))
    return axis_angle_to_matrix(axis / sin.clamp_min(1e-12) * angle)


def _interpolate_columns(values: NDArray, known: NDArray, periodic: NDArray) -> NDArray:
    """Fill ``values`` ``(F, D)`` where ``known`` ``(F, D)`` is False by linear interpolation in
    time (constant beyond the ends); columns with ``periodic`` are unwrapped first."""
    out = values.copy()
    frames = np.arange(len(values))
    for column in range(values.shape[1]):
        mask = known[:, column]
        if mask.all() or not mask.any():
            continue
        series = values[mask, column]
        if periodic[column]:
            series = np.unwrap(series)
        out[~mask, column] = np.interp(frames[~mask], frames[mask], series)
    return out


def _dof_chains() -> list[tuple[int, ...]]:
    """For each finger DoF 6..26: the 21-order joints whose positions determine it."""
    mano_to_21 = {mano: i for i, mano in enumerate(MANO_TO_MEDIAPIPE)}
    chains = []
    for dof in DOFS[6:]:
        joint21 = mano_to_21[dof.joint]
        base = 1 + 4 * ((joint21 - 1) // 4)
        chains.append(tuple(range(base, joint21 + 2)))
    return chains


def initial_dofs(
    xyz: NDArray, model: HandModel, betas: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Warm start for one hand: DoFs per frame, without optimisation.

    Parameters
    ----------
    xyz
        ``(F, 21, 3)`` one hand's joints, metres, NaN where missing.
    model
        That hand's model.
    betas
        ``(10,)`` its shape.

    Returns
    -------
    dofs
        ``(F, 27)``: wrist by Kabsch on :data:`PALM_JOINTS`, digits by swing rotations;
        DoFs not determined in a frame are interpolated in time from the frames where they are.
    palm_seen
        ``(F,)`` bool: at least three palm joints present (the wrist is determined).
    """
    dtype = torch.float64
    present = np.isfinite(xyz).all(axis=-1)
    points = torch.as_tensor(np.nan_to_num(xyz), dtype=dtype)
    weights = torch.as_tensor(present, dtype=dtype)
    rest = _rest_joints21(model, betas, dtype)
    palm = list(PALM_JOINTS)
    palm_seen = present[:, palm].sum(axis=1) >= 3
    rotation, offset = _kabsch(rest[palm], points[:, palm], weights[:, palm])
    # The layer turns about the rest wrist J0: x = R (p - J0) + J0 + t.
    wrist0 = rest[0]
    transl = offset + (rotation @ wrist0) - wrist0
    frames = len(xyz)
    local = torch.eye(3, dtype=dtype).repeat(frames, 15, 1, 1)
    for base in FINGER_BASES:
        parent = rotation
        for joint in range(base, base + 3):
            mano = MANO_TO_MEDIAPIPE[joint]
            observed = (
                parent.transpose(-1, -2) @ (points[:, joint + 1] - points[:, joint])[..., None]
            )
            swing = _swing((rest[joint + 1] - rest[joint]).expand(frames, 3), observed[..., 0])
            seen = torch.as_tensor(present[:, joint] & present[:, joint + 1])
            swing = torch.where(seen[:, None, None], swing, torch.eye(3, dtype=dtype))
            local[:, mano - 1] = swing
            parent = parent @ swing
    dofs = rotations_to_dofs(rotation, local, transl, model.dof_frames).numpy()
    known = np.zeros_like(dofs, dtype=bool)
    known[:, :6] = palm_seen[:, None]
    for column, chain in enumerate(_dof_chains(), start=6):
        known[:, column] = palm_seen & present[:, list(chain)].all(axis=1)
    dofs = _interpolate_columns(dofs, known, _PERIODIC)
    lower, upper = (limit.numpy() for limit in dof_limits(torch.float64))
    return np.clip(dofs, lower, upper), palm_seen


def _rest_joints21(model: HandModel, betas: NDArray, dtype: torch.dtype) -> torch.Tensor:
    """``(21, 3)`` the rest hand's joints (tips included), model frame."""
    double = HandModel(model.side, model.params, dtype=dtype)
    zeros = torch.zeros(48, dtype=dtype)
    return double.forward(zeros[:3], zeros[3:], torch.as_tensor(betas, dtype=dtype)).joints21


# ------------------------------------------------------------------------------ pose


def _dof_tables() -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """Index tables for the analytic Jacobian.

    Returns ``slot_to_dof`` ``(15, 3)`` (the DoF of each MANO joint's abduction, flexion and
    twist, :data:`NUM_DOFS` for none), ``pivot`` ``(27,)`` (the 21-order joint each DoF turns
    about; the wrist for the wrist DoFs) and ``moves`` ``(27, 21)`` (which joints each DoF moves).
    """
    mano_to_21 = {mano: i for i, mano in enumerate(MANO_TO_MEDIAPIPE)}
    slot_to_dof = np.full((15, 3), NUM_DOFS, dtype=np.int64)
    pivot = np.zeros(NUM_DOFS, dtype=np.int64)
    moves = np.zeros((NUM_DOFS, 21), dtype=bool)
    moves[:6] = True
    for index, dof in enumerate(DOFS[6:], start=6):
        slot_to_dof[dof.joint - 1, dof.slot] = index
        joint21 = mano_to_21[dof.joint]
        tip = 4 + 4 * ((joint21 - 1) // 4)
        pivot[index] = joint21
        moves[index, joint21 + 1 : tip + 1] = True
    return slot_to_dof, pivot, moves


_SLOT_TO_DOF, _PIVOT, _MOVES = _dof_tables()


def dof_jacobian(
    model: HandModel, dofs: torch.Tensor, joints: torch.Tensor, rotations16: torch.Tensor
) -> torch.Tensor:
    """``(B, 21, 3, 27)`` derivatives of the 21 joints (metres) with respect to the DoFs.

    Closed form for a kinematic chain: a slide moves every joint along its axis; a hinge turns the
    joints below it about its world axis through its joint, ``d x / d q = axis x (x - pivot)``.
    The world axes follow MuJoCo's composition (:mod:`pipeline.core.hand_dofs`). Exact for a model
    whose fingertips move rigidly with their distal joint (the built-in template); for the
    official MANO files the tips' pose correctives are left out (the fit's gradient stays exact,
    only its curvature is approximate).

    Parameters
    ----------
    model
        The hand model.
    dofs
        ``(B, 27)``.
    joints, rotations16
        ``(B, 21, 3)`` and ``(B, 16, 3, 3)`` the model's output at ``dofs``.
    """
    batch = dofs.shape[0]
    kwargs = {"dtype": dofs.dtype, "device": dofs.device}
    joint_frames, _ = model.dof_frames.tensors(dofs)
    padded = torch.cat([dofs, torch.zeros_like(dofs[:, :1])], dim=1)
    angles = padded[:, torch.as_tensor(_SLOT_TO_DOF, device=dofs.device)]  # (B, 15, 3)
    parents = torch.as_tensor(MANO_PARENTS[1:], device=dofs.device)
    base = rotations16[:, parents] @ joint_frames  # (B, 15, 3, 3): W_parent F_j
    after_abd = base @ _rotation_about(1, angles[..., 0])  # W_parent F_j Ry(abd)
    after_flex = after_abd @ _rotation_about(0, angles[..., 1])  # ... Rx(flex)
    joint_axes = torch.stack(
        [base[..., :, 1], after_abd[..., :, 0], after_flex[..., :, 2]], dim=2
    )  # (B, 15, 3 slots, 3): the abduction, flexion and twist axes in the world
    axes = torch.zeros(batch, NUM_DOFS, 3, **kwargs)
    rx = _rotation_about(0, dofs[:, 3])
    rxy = rx @ _rotation_about(1, dofs[:, 4])
    axes[:, 3, 0] = 1.0
    axes[:, 4] = rx[..., :, 1]
    axes[:, 5] = rxy[..., :, 2]
    finger = torch.as_tensor([(d.joint - 1) * 3 + d.slot for d in DOFS[6:]], device=dofs.device)
    axes[:, 6:] = joint_axes.reshape(batch, 45, 3)[:, finger]
    pivots = joints[:, torch.as_tensor(_PIVOT, device=dofs.device)]  # (B, 27, 3)
    lever = joints[:, None, :, :] - pivots[:, :, None, :]  # (B, 27, 21, 3)
    jac = torch.cross(axes[:, :, None, :].expand_as(lever), lever, dim=-1)
    jac = jac * torch.as_tensor(_MOVES, **kwargs)[None, :, :, None]
    eye = torch.eye(3, **kwargs)
    jac[:, :3] = eye[None, :, None, :].expand(batch, 3, 21, 3)
    return jac.permute(0, 2, 3, 1)


def _rotation_about(axis: int, angle: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotations by ``angle`` ``(...)`` about coordinate axis 0, 1 or 2."""
    vector = torch.zeros(*angle.shape, 3, dtype=angle.dtype, device=angle.device)
    vector[..., axis] = angle
    return axis_angle_to_matrix(vector)


@dataclass
class _HandProblem:
    """One hand's part of the sequence fit (only its fitted frames)."""

    model: HandModel
    betas: torch.Tensor  # (10,)
    frames: NDArray[np.int64]  # (n,) frame indices
    target: torch.Tensor  # (n, 21, 3) mm, 0 where missing
    weight: torch.Tensor  # (n, 21) per-joint weights, each frame's summing to 1
    init: torch.Tensor  # (n, 27)
    consecutive: torch.Tensor  # (n - 1,) bool: frames[k + 1] == frames[k] + 1


def _temporal_scale(like: torch.Tensor) -> torch.Tensor:
    """``(27,)`` 1 / unit of each DoF in the temporal term (slides in 0.1 m, hinges in rad)."""
    scale = torch.ones(NUM_DOFS, dtype=like.dtype, device=like.device)
    scale[:3] = 1.0 / _SLIDE_UNIT_M
    return scale


class _Cost:
    """Per-frame cost of a subset of a problem's frames, the others held fixed."""

    def __init__(
        self, problem: _HandProblem, dofs: torch.Tensor, subset: torch.Tensor, options: FitOptions
    ) -> None:
        self.problem = problem
        self.subset = subset
        self.options = options
        n = len(problem.frames)
        kwargs = {"dtype": dofs.dtype, "device": dofs.device}
        has_prev = torch.zeros(n, dtype=torch.bool, device=dofs.device)
        has_next = torch.zeros_like(has_prev)
        has_prev[1:] = problem.consecutive
        has_next[:-1] = problem.consecutive
        self.has_prev = has_prev[subset].to(**kwargs)
        self.has_next = has_next[subset].to(**kwargs)
        self.prev = dofs[(subset - 1).clamp_min(0)]
        self.next = dofs[(subset + 1).clamp_max(n - 1)]
        self.target = problem.target[subset]
        self.weight = problem.weight[subset]
        self.scale = _temporal_scale(dofs)
        self.lower, self.upper = dof_limits(**kwargs)
        self.lower[:3], self.upper[:3] = -math.inf, math.inf

    def __call__(self, dofs: torch.Tensor) -> tuple[torch.Tensor, Any]:
        """``(m,)`` cost of each frame of the subset (mm^2) and the model's output."""
        out = self.problem.model.forward_dofs(dofs, self.problem.betas)
        error = (out.joints21 * 1000.0 - self.target).square().sum(-1)
        cost = (error * self.weight).sum(-1)
        violation = torch.relu(self.lower - dofs) + torch.relu(dofs - self.upper)
        cost = cost + self.options.limit_weight * violation.square().sum(-1)
        to_prev = ((dofs - self.prev) * self.scale).square().sum(-1) * self.has_prev
        to_next = ((dofs - self.next) * self.scale).square().sum(-1) * self.has_next
        return cost + self.options.temporal_weight * (to_prev + to_next), out

    def hessian(self, dofs: torch.Tensor, out: Any) -> torch.Tensor:
        """``(m, 27, 27)`` Gauss-Newton approximation of the Hessian of each frame's cost."""
        jac = dof_jacobian(self.problem.model, dofs, out.joints21, out.rotations16) * 1000.0
        weighted = jac * self.weight[:, :, None, None]
        h = 2.0 * torch.einsum("bjci,bjck->bik", weighted, jac)
        outside = ((dofs < self.lower) | (dofs > self.upper)).to(dofs.dtype)
        neighbours = (self.has_prev + self.has_next)[:, None]
        diagonal = 2.0 * self.options.limit_weight * outside
        diagonal = diagonal + 2.0 * self.options.temporal_weight * neighbours * self.scale**2
        return h + torch.diag_embed(diagonal)


def _levenberg_marquardt_step(
    problem: _HandProblem,
    dofs: torch.Tensor,
    damping: torch.Tensor,
    subset: torch.Tensor,
    options: FitOptions,
) -> None:
    """One damped Gauss-Newton step on the frames of ``subset`` (neighbours fixed), in place;
    each frame keeps its step only where it lowers that frame's cost."""
    cost_fn = _Cost(problem, dofs, subset, options)
    current = dofs[subset].clone().requires_grad_(True)
    cost, out = cost_fn(current)
    (grad,) = torch.autograd.grad(cost.sum(), current)
    with torch.no_grad():
        h = cost_fn.hessian(current, out)
        lam = damping[subset]
        diag = torch.diagonal(h, dim1=-2, dim2=-1)
        regular = h + torch.diag_embed(lam[:, None] * diag + 1e-6)
        step = torch.linalg.solve(regular, -grad[..., None])[..., 0]
        candidate = current.detach() + step
        new_cost, _ = cost_fn(candidate)
        better = new_cost < cost.detach()
        dofs[subset] = torch.where(better[:, None], candidate, current.detach())
        damping[subset] = torch.where(better, lam / 3.0, lam * 4.0).clamp(1e-7, 1e7)


def _fit_poses(
    problems: list[_HandProblem], options: FitOptions, progress: Progress
) -> list[torch.Tensor]:
    """Levenberg-Marquardt over every hand-frame at once; ``(n, 27)`` DoFs per problem.

    Each iteration updates the even-numbered frames with the odd ones fixed, then the odd ones
    (red-black Gauss-Seidel on the temporal term), so that every frame's step is an exact descent
    step of the whole sequence's cost. Returns the DoFs clamped to the limits.
    """
    states = []
    for problem in problems:
        n = len(problem.frames)
        dofs = problem.init.clone()
        damping = torch.full((n,), 1e-3, dtype=dofs.dtype, device=dofs.device)
        order = torch.arange(n, device=dofs.device)
        states.append((problem, dofs, damping, [order[0::2], order[1::2]]))
    for iteration in range(options.iterations):
        progress(0.1 + 0.85 * iteration / options.iterations, "fitting hand poses")
        for problem, dofs, damping, halves in states:
            if len(problem.frames) == 0:
                continue
            for subset in halves:
                if len(subset):
                    _levenberg_marquardt_step(problem, dofs, damping, subset, options)
    return [clamp_to_limits(dofs) for _, dofs, _, _ in states]


# ------------------------------------------------------------------------------ the stage


def _check_xyz(xyz: NDArray) -> NDArray[np.float64]:
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 4 or xyz.shape[1:] != (2, 21, 3):
        raise ValueError(f"xyz must have shape (F, 2, 21, 3), got {xyz.shape}")
    if np.isinf(xyz).any():
        raise ValueError("xyz holds infinite values (missing must be NaN)")
    return np.where(np.isfinite(xyz).all(axis=-1, keepdims=True), xyz, np.nan)


def _default_device(device: torch.device | str | None) -> torch.device:
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def _joint_weights(present: NDArray, confidence: NDArray | None) -> NDArray[np.float64]:
    """``(F, 21)`` per-joint weights of one hand, each frame's summing to 1 (or 0)."""
    weight = present.astype(np.float64)
    if confidence is not None:
        weight *= np.clip(np.nan_to_num(confidence), 0.0, 1.0)
    total = weight.sum(axis=1, keepdims=True)
    return np.divide(weight, total, out=np.zeros_like(weight), where=total > 0)


def _fill_gaps(dofs: NDArray, fitted: NDArray, max_gap_frames: int) -> NDArray[np.float64]:
    """``(F, 27)`` with unfitted frames interpolated inside gaps of at most ``max_gap_frames``
    between fitted frames (the wrist's angles the short way round), NaN elsewhere."""
    out = np.full_like(dofs, np.nan)
    out[fitted] = dofs[fitted]
    index = np.flatnonzero(fitted)
    for k in np.flatnonzero(np.diff(index) > 1):
        start, stop = index[k], index[k + 1]
        if stop - start - 1 <= max_gap_frames:
            change = dofs[stop] - dofs[start]
            change[_PERIODIC] = (change[_PERIODIC] + np.pi) % (2 * np.pi) - np.pi
            t = (np.arange(start + 1, stop) - start) / (stop - start)
            out[start + 1 : stop] = dofs[start] + t[:, None] * change
    return out


def _outputs(
    models: tuple[HandModel, HandModel], dofs: NDArray, betas: NDArray
) -> dict[str, NDArray[np.float32]]:
    """Joints and MANO parameters from ``dofs`` ``(F, 2, 27)`` (NaN rows stay NaN)."""
    frames = dofs.shape[0]
    out = {
        "joints": np.full((frames, 2, 21, 3), np.nan, np.float32),
        "global_orient": np.full((frames, 2, 3), np.nan, np.float32),
        "pose": np.full((frames, 2, 45), np.nan, np.float32),
        "transl": np.full((frames, 2, 3), np.nan, np.float32),
    }
    for hand, model in enumerate(models):
        rows = np.isfinite(dofs[:, hand]).all(axis=1)
        if not rows.any():
            continue
        d = torch.as_tensor(dofs[rows, hand], dtype=model.dtype, device=model.device)
        with torch.no_grad():
            out["joints"][rows, hand] = model.forward_dofs(d, betas[hand]).joints21.cpu().numpy()
            orient, pose, transl = dofs_to_pose(d, model.dof_frames)
        out["global_orient"][rows, hand] = orient.cpu().numpy()
        out["pose"][rows, hand] = pose.cpu().numpy()
        out["transl"][rows, hand] = transl.cpu().numpy()
    return out


def run_fit(
    source: str | os.PathLike[str] | NDArray,
    *,
    confidence: NDArray | None = None,
    bridged: NDArray | None = None,
    options: FitOptions | None = None,
    models: tuple[HandModel, HandModel] | None = None,
    progress: Progress | None = None,
    device: torch.device | str | None = None,
) -> FitResult:
    """The fit stage: computes, writes nothing (see :func:`write_fit`).

    Parameters
    ----------
    source
        ``(F, 2, 21, 3)`` joints in metres, NaN where missing (normally the filter's output), or
        a session folder (its ``results/filtered.npz`` is read).
    confidence
        ``(F, 2, 21)`` per-joint weights in [0, 1], or ``None`` (all 1).
    bridged
        ``(F, 2, 21)`` bool: joints the filter filled in by interpolation; their weight is
        multiplied by :data:`BRIDGED_WEIGHT`. Read from ``filtered.npz`` for a session.
    options
        Weights and iteration counts; :class:`FitOptions` defaults when ``None``.
    models
        Left and right hand models; the built-in template when ``None``.
    progress
        Reports during the fit; cancellation raises :class:`~pipeline.core.progress.Cancelled`.
    device
        Torch device for the pose fit; CUDA when available when ``None``.

    Returns
    -------
    FitResult

    Raises
    ------
    InputError
        A session whose ``filtered.npz`` is missing or malformed.
    ValueError
        An array or confidence of the wrong shape.
    """
    options = FitOptions() if options is None else options
    progress = no_progress() if progress is None else progress
    if isinstance(source, (str, os.PathLike)):
        path = results_file(load_session(source).root, FILTERED_FILE)
        source = read_joints_npz(path)
        bridged = _read_bridged(path, source.shape[:3]) if bridged is None else bridged
    xyz = _check_xyz(source)
    for name, value in (("confidence", confidence), ("bridged", bridged)):
        if value is not None and np.shape(value) != xyz.shape[:3]:
            raise ValueError(f"{name} must have shape {xyz.shape[:3]}, got {np.shape(value)}")
    if bridged is not None:
        weight = np.where(np.asarray(bridged, dtype=bool), BRIDGED_WEIGHT, 1.0)
        confidence = weight if confidence is None else weight * np.asarray(confidence)
    device = _default_device(device)
    threads = options.cpu_threads if device.type == "cpu" else None
    with _torch_threads(threads):
        return _run_fit(xyz, confidence, options, models, progress, device)


@contextlib.contextmanager
def _torch_threads(threads: int | None) -> Iterator[None]:
    """Run the block with ``threads`` torch CPU threads (``None``: as they are)."""
    if threads is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _run_fit(
    xyz: NDArray[np.float64],
    confidence: NDArray | None,
    options: FitOptions,
    models: tuple[HandModel, HandModel] | None,
    progress: Progress,
    device: torch.device,
) -> FitResult:
    params = (
        [builtin_hand_params(side) for side in SIDES]
        if models is None
        else [m.params for m in models]
    )
    hands = tuple(HandModel(p.side, p, device=device) for p in params)
    progress(0.0, "fitting the hand shape")
    confident = confident_frames(xyz, confidence, options.min_confidence)
    lengths = measured_segment_lengths(xyz, confident)
    betas = fit_shape(lengths, hands, shared=options.shared_shape, prior=options.shape_prior)
    progress(0.05, "warm start")
    problems = [
        _hand_problem(
            xyz[:, h], None if confidence is None else confidence[:, h], hands[h], betas[h]
        )
        for h in range(2)
    ]
    solved = _fit_poses(problems, options, progress)
    progress(0.95, "the model's joints")
    frames = len(xyz)
    dofs = np.full((frames, 2, NUM_DOFS), np.nan)
    fitted = np.zeros((frames, 2), dtype=bool)
    for hand, (problem, hand_dofs) in enumerate(zip(problems, solved, strict=True)):
        full = np.zeros((frames, NUM_DOFS))
        full[problem.frames] = hand_dofs.detach().cpu().numpy()
        fitted[problem.frames, hand] = True
        dofs[:, hand] = _fill_gaps(full, fitted[:, hand], options.max_gap_frames)
    out = _outputs(hands, dofs, betas)
    residual = np.linalg.norm(out["joints"] - xyz, axis=-1) * 1000.0
    progress(1.0, "fitted")
    return FitResult(
        **out,
        betas=betas.astype(np.float32),
        dofs=dofs.astype(np.float32),
        fitted=fitted,
        residual_mm=_mean_residual(residual, fitted),
        shape_frames=(int(confident[:, 0].sum()), int(confident[:, 1].sum())),
        parameters=options.as_dict(),
    )


def _read_bridged(path: Path, shape: tuple[int, ...]) -> NDArray[np.bool_] | None:
    """The ``bridged`` mask of ``filtered.npz``, or ``None`` when the file has none."""
    arrays = read_npz(path)
    if "bridged" not in arrays:
        return None
    bridged = np.asarray(arrays["bridged"], dtype=bool)
    if bridged.shape != shape:
        raise InputError(path, f"'bridged' must have shape {shape}, got {bridged.shape}")
    return bridged


def _mean_residual(residual: NDArray, fitted: NDArray) -> NDArray[np.float32]:
    """``(F, 2)`` mean over the finite entries of ``residual`` ``(F, 2, 21)``, NaN where not
    ``fitted``."""
    finite = np.isfinite(residual)
    count = finite.sum(axis=-1)
    total = np.where(finite, residual, 0.0).sum(axis=-1)
    mean = np.divide(total, count, out=np.full(count.shape, np.nan), where=count > 0)
    return np.where(fitted, mean, np.nan).astype(np.float32)


def _hand_problem(
    xyz: NDArray, confidence: NDArray | None, model: HandModel, betas: NDArray
) -> _HandProblem:
    """One hand's fit problem: its warm start and the frames with enough joints."""
    present = np.isfinite(xyz).all(axis=-1)
    if confidence is not None:  # a joint of confidence 0 does not count, in the warm start too
        present &= np.nan_to_num(confidence) > 0
    init, palm_seen = initial_dofs(np.where(present[..., None], xyz, np.nan), model, betas)
    frames = np.flatnonzero(palm_seen & (present.sum(axis=1) >= MIN_JOINTS))
    weight = _joint_weights(present[frames], None if confidence is None else confidence[frames])
    kwargs = {"dtype": model.dtype, "device": model.device}
    return _HandProblem(
        model=model,
        betas=torch.as_tensor(betas, **kwargs),
        frames=frames,
        target=torch.as_tensor(np.nan_to_num(xyz[frames]) * 1000.0, **kwargs),
        weight=torch.as_tensor(weight, **kwargs),
        init=torch.as_tensor(init[frames], **kwargs),
        consecutive=torch.as_tensor(np.diff(frames) == 1, device=model.device),
    )


#: The arrays of ``fit.npz`` (all float32), as the IK stage reads them.
FIT_ARRAYS = ("joints", "global_orient", "pose", "transl", "betas", "dofs")


def write_fit(session_root: str | os.PathLike[str], result: FitResult) -> Path:
    """Write ``results/fit.npz`` atomically.

    Keys (float32, NaN where a hand-frame has no fit): ``joints`` (F, 2, 21, 3),
    ``global_orient`` (F, 2, 3), ``pose`` (F, 2, 45), ``transl`` (F, 2, 3), ``betas`` (2, 10),
    ``dofs`` (F, 2, 27); and ``fitted`` (F, 2) bool. The stage record
    (:func:`pipeline.data.results.write_record`) is the caller's; :attr:`FitResult.parameters` gives
    the parameters to record.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    target = results_file(Path(session_root), FIT_FILE)
    target.parent.mkdir(parents=True, exist_ok=True)
    arrays = {key: np.asarray(getattr(result, key), dtype=np.float32) for key in FIT_ARRAYS}
    with atomic_path(target) as tmp:
        np.savez(tmp, **arrays, fitted=np.asarray(result.fitted, dtype=bool))
    return target
