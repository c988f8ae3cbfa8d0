"""A differentiable, batched, MANO-compatible hand layer in torch.

:class:`HandModel` takes MANO's parameters, a global orientation, 15 joint rotations
(axis-angle, each relative to its parent), 10 shape coefficients and a translation, and gives
the contract's 21 joints (MediaPipe order, metres), MANO's 16 joints, their world rotations and,
on request, a skinned surface mesh. It runs the built-in template of
:mod:`pipeline.core.hand_template` by default, or the official ``MANO_RIGHT.pkl`` /
``MANO_LEFT.pkl`` when a user has them (:meth:`HandModel.from_mano_pkl`).

Semantics (the same as MANO / smplx)
------------------------------------
- Rest joints ``J(betas) = J_template + joint_shapedirs @ betas``, in the model frame of
  :mod:`pipeline.core.hand_template` (right hand: fingers -x, back of the hand +y, thumb +z).
- Joint ``j``'s world transform is its parent's times ``[R_j | J_j - J_parent(j)]``; the root's
  is ``[R_global | J_0]``. So the global rotation turns the hand **about the shaped rest wrist**
  ``J_0(betas)``, and ``transl`` is added afterwards: the wrist lands at ``J_0(betas) + transl``.
  For the built-in template ``J_0`` is the origin for every shape; for the official MANO files
  it is not, so the same ``transl`` puts the two models' wrists in different places
  (:meth:`HandModel.rest_joints` gives ``J_0`` to convert).
- Fingertips are skin vertices (MANO's 745, 317, 444, 556, 673 for the official model), skinned
  like the rest of the mesh.
- Same rotation vector, same rotation in the model frame, for both hands (MANO's convention): a
  right-hand pose on the left model does not give mirrored motion. :func:`mirror_pose` does.
- ``hands_mean`` is never added (MANO's ``flat_hand_mean=True``).

Forward kinematics is vectorised over the batch and done level by level (wrist; the five
digits' base joints at once; then their middle joints; then their distal joints), after one
Rodrigues call for all 16 rotations.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pipeline.core import hand_dofs
from pipeline.core.errors import InputError
from pipeline.core.hand_template import (
    DIGIT_JOINTS,
    DIGIT_NAMES,
    MANO21_TO_MEDIAPIPE,
    MANO_JOINT_NAMES,
    MANO_PARENTS,
    MANO_TIP_VERTEX_IDS,
    NUM_BETAS,
    HandParams,
    builtin_hand_params,
)
from pipeline.core.rotations import axis_angle_to_matrix
from pipeline.core.safe_pickle import safe_load
from pipeline.core.skeleton import SIDES, Side

__all__ = [
    "DIGIT_JOINTS",
    "DIGIT_NAMES",
    "MANO21_TO_MEDIAPIPE",
    "MANO_JOINT_NAMES",
    "MANO_PARENTS",
    "MANO_TIP_VERTEX_IDS",
    "MANO_TO_MEDIAPIPE",
    "NUM_BETAS",
    "HandModel",
    "HandOutput",
    "HandParams",
    "load_mano_pkl",
    "mirror_pose",
]

#: ``joints21 = mano21[..., MANO_TO_MEDIAPIPE, :]`` (MANO's 16 joints, then the 5 tips).
MANO_TO_MEDIAPIPE = MANO21_TO_MEDIAPIPE

# MANO numbers joints digit by digit, three per digit (index, middle, pinky, ring, thumb), so
# the k-th joint of every digit (one kinematic level) is the strided slice 1 + k :: 3, and a
# level's parents are the previous level's slice (the wrist for the first).
assert all(
    MANO_PARENTS[1 + 3 * d + k] == (0 if k == 0 else 3 * d + k) for d in range(5) for k in range(3)
)


@dataclass(frozen=True)
class HandOutput:
    """What :meth:`HandModel.forward` returns; batch shape ``...`` as the inputs'.

    Attributes
    ----------
    joints21
        ``(..., 21, 3)`` the contract's joints (MediaPipe order), metres, world frame.
    joints16
        ``(..., 16, 3)`` MANO's joints in MANO's order.
    rotations16
        ``(..., 16, 3, 3)`` world rotation of each MANO joint's frame (the root's is the global
        orientation); a joint's rest frame is aligned with the model frame.
    verts
        ``(..., V, 3)`` skinned mesh, or ``None`` unless asked for.
    """

    joints21: torch.Tensor
    joints16: torch.Tensor
    rotations16: torch.Tensor
    verts: torch.Tensor | None = None


def mirror_pose(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rotation vectors for the other hand that give the mirror-image motion.

    Mirroring through the model's y-z plane maps a rotation vector ``(x, y, z)`` to
    ``(x, -y, -z)``. Works on ``(..., 3)`` global orientations and ``(..., 45)`` poses alike.
    With translations mirrored too (``transl * (-1, 1, 1)``), the left model at the mirrored
    parameters is the right model's output with x negated.
    """
    if axis_angle.shape[-1] % 3:
        raise ValueError(f"expected rotation vectors (..., 3k), got {tuple(axis_angle.shape)}")
    sign = torch.tensor([1.0, -1.0, -1.0], dtype=axis_angle.dtype, device=axis_angle.device)
    return (axis_angle.unflatten(-1, (-1, 3)) * sign).flatten(-2)


def _matvec(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3) @ (..., 3) -> (..., 3)``."""
    return (m @ v[..., None])[..., 0]


def _forward_kinematics(
    rotations: torch.Tensor, rest_joints: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """World rotations ``(B, 16, 3, 3)`` and positions ``(B, 16, 3)`` from local rotations
    ``(B, 16, 3, 3)`` (index 0 = global) and rest joints ``(B or 1, 16, 3)``, level by level."""
    batch = rotations.shape[0]
    root_r = rotations[:, 0]
    root_p = rest_joints[:, 0].expand(batch, 3)
    parent_r = root_r[:, None]  # (B, 1, 3, 3), broadcast over the five digits
    parent_p = root_p[:, None]
    parent_rest = rest_joints[:, :1]
    levels_r, levels_p = [], []
    for k in range(3):
        rest = rest_joints[:, 1 + k :: 3]
        p = parent_p + _matvec(parent_r, rest - parent_rest)
        r = parent_r @ rotations[:, 1 + k :: 3]
        levels_r.append(r)
        levels_p.append(p)
        parent_r, parent_p, parent_rest = r, p, rest
    # (B, 5 digits, 3 levels, ...) flattens to MANO joints 1..15.
    world_r = torch.stack(levels_r, dim=2).reshape(batch, 15, 3, 3)
    world_p = torch.stack(levels_p, dim=2).reshape(batch, 15, 3)
    return (
        torch.cat([root_r[:, None], world_r], dim=1),
        torch.cat([root_p[:, None], world_p], dim=1),
    )


def _skin(points: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning: rest ``points`` ``(B or 1, N, 3)``, ``weights`` ``(N, 16)``,
    per-joint ``transforms`` ``(B, 16, 12)`` (row-major 3x3 then translation)."""
    blended = torch.matmul(weights, transforms)  # (B, N, 12)
    rot = blended[..., :9].unflatten(-1, (3, 3))
    return _matvec(rot, points) + blended[..., 9:]


class HandModel(torch.nn.Module):
    """The hand layer for one hand.

    Parameters
    ----------
    side
        ``"left"`` or ``"right"``.
    params
        The model data; ``None`` for the built-in template. Its side must match ``side``.
    device
        Where to compute (``"cuda"`` when available is fastest); default CPU.
    dtype
        ``torch.float32`` (default) or ``torch.float64``; inputs are cast to it.
    """

    def __init__(
        self,
        side: Side = "right",
        params: HandParams | None = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        if side not in SIDES:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        params = builtin_hand_params(side) if params is None else params
        if params.side != side:
            raise ValueError(f"the model data is for the {params.side} hand, not the {side}")
        self.side: Side = side
        self.params = params
        tips = params.tip_vertex_ids
        buffers: dict[str, np.ndarray | None] = {
            "joint_template": params.joints,
            "joint_shapedirs": params.joint_shapedirs,
            "v_template": params.v_template,
            "shapedirs": params.shapedirs,
            "weights": params.weights,
            "posedirs": None if params.posedirs is None else params.posedirs.reshape(-1, 135).T,
            "tip_template": params.v_template[tips],
            "tip_shapedirs": params.shapedirs[tips],
            "tip_weights": params.weights[tips],
            "tip_posedirs": None
            if params.posedirs is None
            else params.posedirs[tips].reshape(-1, 135).T,
        }
        for name, value in buffers.items():
            tensor = None if value is None else torch.as_tensor(np.array(value), dtype=dtype)
            self.register_buffer(name, tensor, persistent=False)
        self.to(device=device)
        #: ``(T, 3)`` int64 triangles of the mesh (counter-clockwise from outside).
        self.faces: np.ndarray = np.array(params.faces, dtype=np.int64)
        #: Hinge frames for the 27-DoF mapping (:mod:`pipeline.core.hand_dofs`), from the rest pose.
        self.dof_frames = hand_dofs.DofFrames.from_rest_pose(
            params.joints, params.v_template[tips], side
        )

    @classmethod
    def from_mano_pkl(
        cls,
        path: str | os.PathLike[str],
        side: Side | None = None,
        *,
        fix_left_shapedirs: bool = True,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> HandModel:
        """The layer running an official MANO model file; see :func:`load_mano_pkl`."""
        params = load_mano_pkl(path, side, fix_left_shapedirs=fix_left_shapedirs)
        return cls(params.side, params, device=device, dtype=dtype)

    @property
    def dtype(self) -> torch.dtype:
        return self.joint_template.dtype

    @property
    def device(self) -> torch.device:
        return self.joint_template.device

    @property
    def num_verts(self) -> int:
        return self.params.num_verts

    # ---------------------------------------------------------------------------- inputs

    def _tensor(self, value: Any, name: str) -> torch.Tensor:
        if isinstance(value, torch.Tensor):
            tensor = value.to(dtype=self.dtype, device=self.device)
        else:
            tensor = torch.as_tensor(
                np.asarray(value, dtype=np.float64), dtype=self.dtype, device=self.device
            )
        if not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"{name} contains NaN or infinite values")
        return tensor

    def _rotations(self, global_orient: Any, pose: Any) -> tuple[tuple[int, ...], torch.Tensor]:
        """Batch shape and ``(B, 16, 3, 3)`` local rotations (index 0 the global one)."""
        pose = self._tensor(pose, "pose")
        global_orient = self._tensor(global_orient, "global_orient")
        if pose.shape[-1:] == (45,):
            batch, pose_is_matrix = tuple(pose.shape[:-1]), False
        elif pose.ndim >= 3 and pose.shape[-3:] == (15, 3, 3):
            batch, pose_is_matrix = tuple(pose.shape[:-3]), True
        else:
            raise ValueError(
                "pose must have shape (..., 45) (axis-angle of MANO joints 1-15) or "
                f"(..., 15, 3, 3) (rotation matrices), got {tuple(pose.shape)}"
            )
        if global_orient.shape == (*batch, 3):
            orient_is_matrix = False
        elif global_orient.shape == (*batch, 3, 3):
            orient_is_matrix = True
        else:
            raise ValueError(
                f"global_orient must have shape {(*batch, 3)} (axis-angle) or {(*batch, 3, 3)} "
                f"(rotation matrix) to match pose {tuple(pose.shape)}, "
                f"got {tuple(global_orient.shape)}"
            )
        b = int(np.prod(batch, dtype=np.int64))
        if not orient_is_matrix and not pose_is_matrix:
            # One Rodrigues call for all 16 rotations.
            vectors = torch.cat([global_orient.reshape(b, 1, 3), pose.reshape(b, 15, 3)], dim=1)
            return batch, axis_angle_to_matrix(vectors)
        root = (
            global_orient.reshape(b, 1, 3, 3)
            if orient_is_matrix
            else axis_angle_to_matrix(global_orient.reshape(b, 1, 3))
        )
        local = (
            pose.reshape(b, 15, 3, 3)
            if pose_is_matrix
            else axis_angle_to_matrix(pose.reshape(b, 15, 3))
        )
        return batch, torch.cat([root, local], dim=1)

    def _per_frame(
        self, value: Any, name: str, width: int, batch: tuple[int, ...]
    ) -> torch.Tensor | None:
        """``None``, a shared ``(1, width)`` row, or ``(B, width)`` per frame."""
        if value is None:
            return None
        tensor = self._tensor(value, name)
        if tensor.shape == (width,):
            return tensor[None]
        if tensor.shape == (*batch, width):
            return tensor.reshape(-1, width)
        raise ValueError(
            f"{name} must have shape ({width},) or {(*batch, width)}, got {tuple(tensor.shape)}"
        )

    # ---------------------------------------------------------------------------- outputs

    def rest_joints(self, betas: Any = None) -> torch.Tensor:
        """Shaped rest joints ``J(betas)``, ``(..., 16, 3)`` for betas ``(..., 10)`` (or
        ``(16, 3)`` for ``None``), model frame, metres."""
        if betas is None:
            return self.joint_template.clone()
        betas = self._tensor(betas, "betas")
        if betas.shape[-1:] != (NUM_BETAS,):
            raise ValueError(f"betas must have shape (..., {NUM_BETAS}), got {tuple(betas.shape)}")
        return self.joint_template + torch.einsum("jck,...k->...jc", self.joint_shapedirs, betas)

    def forward(
        self,
        global_orient: Any,
        pose: Any,
        betas: Any = None,
        transl: Any = None,
        *,
        return_verts: bool = False,
    ) -> HandOutput:
        """Pose the hand.

        Parameters
        ----------
        global_orient
            ``(..., 3)`` rotation vector or ``(..., 3, 3)`` rotation matrix (FürElise's
            ``global_rotation``): the wrist's orientation, turning about ``J_0(betas)``.
        pose
            ``(..., 45)`` rotation vectors of MANO joints 1-15, each relative to its parent, or
            ``(..., 15, 3, 3)`` rotation matrices.
        betas
            ``(10,)`` shared by all frames, ``(..., 10)`` per frame, or ``None`` (zeros).
        transl
            ``(3,)``, ``(..., 3)`` metres, or ``None`` (zeros): added to every output point.
        return_verts
            Also skin the mesh (``verts``), at several times the cost of the joints.

        Returns
        -------
        HandOutput
            Batch shape ``...`` of ``pose``. Tensors and arrays are cast to the model's dtype
            and device; gradients flow to every tensor input.

        Raises
        ------
        ValueError
            An input has the wrong shape or contains NaN or infinity.
        """
        batch, rotations = self._rotations(global_orient, pose)
        b = rotations.shape[0]
        betas_t = self._per_frame(betas, "betas", NUM_BETAS, batch)
        transl_t = self._per_frame(transl, "transl", 3, batch)

        rest = self._shaped(self.joint_template, self.joint_shapedirs, betas_t)
        world_r, world_p = _forward_kinematics(rotations, rest)
        # Skinning transforms: x -> R x + (p - R J_rest), i.e. relative to each joint's rest.
        transforms = torch.cat([world_r.flatten(-2), world_p - _matvec(world_r, rest)], dim=-1)
        pose_feature = None
        if self.posedirs is not None:
            eye = torch.eye(3, dtype=self.dtype, device=self.device)
            pose_feature = (rotations[:, 1:] - eye).reshape(b, 135)
        tip_rest = self._posed(
            self.tip_template, self.tip_shapedirs, self.tip_posedirs, betas_t, pose_feature
        )
        tips = _skin(tip_rest, self.tip_weights, transforms)
        joints16 = world_p
        verts = None
        if return_verts:
            verts_rest = self._posed(
                self.v_template, self.shapedirs, self.posedirs, betas_t, pose_feature
            )
            verts = _skin(verts_rest, self.weights, transforms)
        if transl_t is not None:
            offset = transl_t[:, None, :]
            joints16, tips = joints16 + offset, tips + offset
            verts = None if verts is None else verts + offset
        joints21 = torch.cat([joints16, tips], dim=1)[
            :, torch.tensor(MANO21_TO_MEDIAPIPE, device=self.device)
        ]
        return HandOutput(
            joints21=joints21.reshape(*batch, 21, 3),
            joints16=joints16.reshape(*batch, 16, 3),
            rotations16=world_r.reshape(*batch, 16, 3, 3),
            verts=None if verts is None else verts.reshape(*batch, -1, 3),
        )

    def forward_dofs(
        self, dofs: Any, betas: Any = None, *, return_verts: bool = False
    ) -> HandOutput:
        """Pose the hand from the simulated hand's 27 DoFs (:mod:`pipeline.core.hand_dofs`).

        Parameters
        ----------
        dofs
            ``(..., 27)`` metres and radians.
        betas
            As in :meth:`forward`.
        return_verts
            As in :meth:`forward`.
        """
        dofs = self._tensor(dofs, "dofs")
        global_rotation, local, transl = hand_dofs.dofs_to_rotations(dofs, self.dof_frames)
        return self.forward(global_rotation, local, betas, transl, return_verts=return_verts)

    @staticmethod
    def _shaped(
        template: torch.Tensor, shapedirs: torch.Tensor, betas: torch.Tensor | None
    ) -> torch.Tensor:
        """``(1 or B, N, 3)`` rest points for the betas."""
        if betas is None:
            return template[None]
        return template + torch.einsum("nck,bk->bnc", shapedirs, betas)

    def _posed(
        self,
        template: torch.Tensor,
        shapedirs: torch.Tensor,
        posedirs: torch.Tensor | None,
        betas: torch.Tensor | None,
        pose_feature: torch.Tensor | None,
    ) -> torch.Tensor:
        points = self._shaped(template, shapedirs, betas)
        if posedirs is None or pose_feature is None:
            return points
        return points + (pose_feature @ posedirs).unflatten(-1, (-1, 3))


# -------------------------------------------------------------------------------------------
# Official MANO files.
# -------------------------------------------------------------------------------------------


class _ChumpyStandIn:
    """Takes the place of ``chumpy.ch.Ch`` while unpickling: keeps only its value ``x``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.x = args[0] if args else kwargs.get("x")

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict state, slot state)
            state = state[0]
        if not isinstance(state, dict):
            raise ValueError("a chumpy object without a state dict")
        self.x = state.get("x")


class _SparseStandIn:
    """Takes the place of a scipy sparse matrix class: keeps its CSC/CSR arrays."""

    layout = "csc"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.state: dict[str, Any] = {}

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, dict):
            raise ValueError("a sparse matrix without a state dict")
        self.state = state

    def dense(self) -> np.ndarray:
        shape = self.state.get("_shape", self.state.get("shape"))
        data = np.asarray(self.state.get("data"), dtype=np.float64)
        indices = np.asarray(self.state.get("indices"), dtype=np.int64)
        indptr = np.asarray(self.state.get("indptr"), dtype=np.int64)
        rows, cols = (int(n) for n in shape)
        lines = cols if self.layout == "csc" else rows
        other = rows if self.layout == "csc" else cols
        if (
            indptr.shape != (lines + 1,)
            or indptr[0] != 0
            or np.any(np.diff(indptr) < 0)
            or indptr[-1] != data.size
            or indices.shape != data.shape
            or (indices.size and (indices.min() < 0 or indices.max() >= other))
        ):
            raise ValueError("an inconsistent sparse matrix")
        line = np.repeat(np.arange(lines), np.diff(indptr))
        dense = np.zeros((rows, cols))
        index = (indices, line) if self.layout == "csc" else (line, indices)
        np.add.at(dense, index, data)
        return dense


class _CsrStandIn(_SparseStandIn):
    layout = "csr"


def _safe_reconstructor(cls: Any, base: Any, state: Any = None) -> Any:
    """``copyreg._reconstructor`` (protocols 0-1) for the stand-ins only."""
    if cls not in (_ChumpyStandIn, _SparseStandIn, _CsrStandIn) or base is not object:
        raise ValueError("copyreg._reconstructor of a type that is not allowed")
    return cls.__new__(cls)


def _mano_allow() -> dict[tuple[str, str], Any]:
    table: dict[tuple[str, str], Any] = {("chumpy.ch", "Ch"): _ChumpyStandIn}
    for module in ("scipy.sparse.csc", "scipy.sparse._csc"):
        table[(module, "csc_matrix")] = _SparseStandIn
    for module in ("scipy.sparse.csr", "scipy.sparse._csr"):
        table[(module, "csr_matrix")] = _CsrStandIn
    for module in ("copy_reg", "copyreg"):
        table[(module, "_reconstructor")] = _safe_reconstructor
    for module in ("__builtin__", "builtins"):
        table[(module, "object")] = object
    return table


def _plain(value: Any) -> Any:
    """Stand-ins to numpy arrays (recursively for chumpy values)."""
    if isinstance(value, _ChumpyStandIn):
        return _plain(value.x)
    if isinstance(value, _SparseStandIn):
        return value.dense()
    return value


_MANO_SHAPES: Mapping[str, tuple[int, ...]] = {
    "v_template": (778, 3),
    "f": (1538, 3),
    "J_regressor": (16, 778),
    "weights": (778, 16),
    "kintree_table": (2, 16),
    "posedirs": (778, 3, 135),
}


def _mano_array(data: dict[str, Any], key: str, path: str) -> np.ndarray:
    if key not in data:
        raise InputError(path, f"not a MANO model file: it has no {key!r}")
    try:
        array = np.asarray(_plain(data[key]), dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InputError(path, f"{key!r} is not a numeric array ({error})") from None
    expected = _MANO_SHAPES.get(key)
    if key == "shapedirs":
        if array.ndim != 3 or array.shape[:2] != (778, 3) or array.shape[2] < NUM_BETAS:
            raise InputError(path, f"'shapedirs' must have shape (778, 3, >=10), got {array.shape}")
        array = array[:, :, :NUM_BETAS]
    elif key == "hands_mean":
        if array.shape != (45,):
            raise InputError(path, f"'hands_mean' must have shape (45,), got {array.shape}")
    elif expected is not None and array.shape != expected:
        raise InputError(path, f"{key!r} must have shape {expected}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InputError(path, f"{key!r} contains NaN or infinite values")
    return array


def _side_from_name(path: str) -> Side:
    name = os.path.basename(path).upper()
    left, right = "LEFT" in name, "RIGHT" in name
    if left == right:
        raise InputError(
            path, "cannot tell the hand from the file name; pass side='left' or 'right'"
        )
    return "left" if left else "right"


def load_mano_pkl(
    path: str | os.PathLike[str],
    side: Side | None = None,
    *,
    fix_left_shapedirs: bool = True,
) -> HandParams:
    """Read an official MANO model (``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``) without chumpy.

    The file is a Python 2 pickle holding chumpy ``Ch`` objects and a scipy sparse matrix. It is
    read with :func:`pipeline.core.safe_pickle.safe_load`, mapping ``chumpy.ch.Ch`` and scipy's
    CSC/CSR classes to inert stand-ins that keep only their arrays; any other global in the file
    is refused before it runs.

    Parameters
    ----------
    path
        The ``.pkl`` file.
    side
        ``"left"`` or ``"right"``; ``None`` takes it from the file name (``LEFT`` / ``RIGHT``).
    fix_left_shapedirs
        The official left model's ``shapedirs`` have the x components of the right model's
        (the known bug, smplx issue 48); ``True`` negates them, as smplx users, HaMeR and
        DexYCB do, so that equal betas give mirror-image hands. Pass ``False`` for a left
        file that has already been corrected. Ignored for the right hand.

    Returns
    -------
    HandParams
        Joints are ``J_regressor @ v_template`` (and likewise for ``shapedirs``), exactly as
        MANO regresses them; the fingertips are vertices 745, 317, 444, 556, 673.

    Raises
    ------
    InputError
        Missing or unreadable file, a refused global, a missing key, or an array of the
        wrong shape (one line naming the file and the problem).
    """
    path = os.fspath(path)
    side = _side_from_name(path) if side is None else side
    if side not in SIDES:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    data = safe_load(path, allow=_mano_allow(), encoding="latin1")
    if not isinstance(data, dict):
        raise InputError(
            path, f"not a MANO model file: expected a dict, found {type(data).__name__}"
        )
    v_template = _mano_array(data, "v_template", path)
    shapedirs = _mano_array(data, "shapedirs", path).copy()
    posedirs = _mano_array(data, "posedirs", path)
    regressor = _mano_array(data, "J_regressor", path)
    weights = _mano_array(data, "weights", path)
    faces = _mano_array(data, "f", path)
    kintree = _mano_array(data, "kintree_table", path)
    hands_mean = _mano_array(data, "hands_mean", path) if "hands_mean" in data else np.zeros(45)
    parents = kintree[0].astype(np.int64)
    if tuple(parents[1:]) != MANO_PARENTS[1:] or tuple(kintree[1].astype(np.int64)) != tuple(
        range(16)
    ):
        raise InputError(path, "'kintree_table' is not MANO's hand skeleton")
    if faces.min() < 0 or faces.max() >= 778 or np.any(faces != np.round(faces)):
        raise InputError(path, "'f' holds indices that are not vertices")
    if side == "left" and fix_left_shapedirs:
        shapedirs[:, 0, :] *= -1.0
    return HandParams(
        side=side,
        v_template=v_template,
        shapedirs=shapedirs,
        posedirs=posedirs,
        joints=regressor @ v_template,
        joint_shapedirs=np.einsum("jv,vck->jck", regressor, shapedirs),
        weights=weights,
        faces=faces.astype(np.int64),
        tip_vertex_ids=np.array(MANO_TIP_VERTEX_IDS, dtype=np.int64),
        hands_mean=hands_mean,
        source=path,
    )
