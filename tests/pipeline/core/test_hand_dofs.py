"""The 27-DoF mapping: table, frames, round trips both ways, signs, mirror, a MuJoCo model of
the same joints, and joint limits (hypothesis properties)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.core.hand_dofs import (
    DOF_NAMES,
    DOFS,
    NUM_DOFS,
    DofFrames,
    clamp_to_limits,
    dof_limits,
    dofs_to_pose,
    dofs_to_rotations,
    mirror_dofs,
    pose_to_dofs,
    rotations_to_dofs,
    within_limits,
    wrist_rest_rotation,
)
from pipeline.core.hand_model import MANO_JOINT_NAMES, MANO_PARENTS, HandModel, HandParams
from pipeline.core.hand_template import builtin_hand_params
from pipeline.core.rotations import axis_angle_to_matrix
from pipeline.core.skeleton import FINGERTIPS

FLIP = np.array([-1.0, 1.0, 1.0])
DOUBLE = torch.float64


@pytest.fixture(scope="module", params=["right", "left"])
def model(request) -> HandModel:
    return HandModel(request.param, dtype=DOUBLE)


@pytest.fixture(scope="module")
def right() -> HandModel:
    return HandModel("right", dtype=DOUBLE)


@pytest.fixture(scope="module")
def left() -> HandModel:
    return HandModel("left", dtype=DOUBLE)


def _random_dofs(rng: np.random.Generator, n: int, margin: float = 1e-3) -> torch.Tensor:
    """Uniform inside the limits (slides within +-0.5 m)."""
    lower, upper = (t.numpy() for t in dof_limits(DOUBLE))
    lower, upper = np.maximum(lower, -0.5) + margin, np.minimum(upper, 0.5) - margin
    lower[:3], upper[:3] = -0.5, 0.5
    return torch.from_numpy(rng.uniform(lower, upper, size=(n, NUM_DOFS)))


def _index(name: str) -> int:
    return DOF_NAMES.index(name)


# ------------------------------------------------------------------------ the table


def test_table_has_the_papers_27_dofs():
    assert len(DOFS) == NUM_DOFS == 27 and len(set(DOF_NAMES)) == 27
    per_joint = {}
    for dof in DOFS:
        per_joint[dof.joint] = per_joint.get(dof.joint, 0) + 1
    assert per_joint[0] == 6  # wrist: 3 slides + 3 hinges
    assert [d.kind for d in DOFS[:6]] == ["slide"] * 3 + ["hinge"] * 3
    assert per_joint[13] == 3  # thumb base
    for j in (1, 4, 7, 10):
        assert per_joint[j] == 2, MANO_JOINT_NAMES[j]  # finger MCPs
    for j in (2, 3, 5, 6, 8, 9, 11, 12, 14, 15):
        assert per_joint[j] == 1, MANO_JOINT_NAMES[j]
    assert DOF_NAMES[:6] == ("wrist_tx", "wrist_ty", "wrist_tz", "wrist_rx", "wrist_ry", "wrist_rz")
    assert DOF_NAMES[6:11] == (
        "thumb_cmc_abd",
        "thumb_cmc_flex",
        "thumb_cmc_rot",
        "thumb_mcp_flex",
        "thumb_ip_flex",
    )
    assert DOF_NAMES[11:15] == (
        "index_mcp_abd",
        "index_mcp_flex",
        "index_pip_flex",
        "index_dip_flex",
    )


def test_frames_are_rotations_and_mirror_between_hands(right, left):
    for m in (right, left):
        f = m.dof_frames.joint_frames
        np.testing.assert_allclose(
            np.einsum("jab,jac->jbc", f, f), np.broadcast_to(np.eye(3), f.shape), atol=1e-12
        )
        np.testing.assert_allclose(np.linalg.det(f), 1.0, atol=1e-12)
    # Left frames are -M @ right frames (axial vectors mirror with a sign).
    np.testing.assert_allclose(
        left.dof_frames.joint_frames,
        -FLIP[None, :, None] * right.dof_frames.joint_frames,
        atol=1e-12,
    )


# ------------------------------------------------------------------------ round trips


def test_dofs_to_pose_to_dofs_is_exact(model):
    dofs = _random_dofs(np.random.default_rng(0), 300)
    go, pose, transl = dofs_to_pose(dofs, model.dof_frames)
    assert go.shape == (300, 3) and pose.shape == (300, 45) and transl.shape == (300, 3)
    back = pose_to_dofs(go, pose, transl, model.dof_frames)
    np.testing.assert_allclose(back.numpy(), dofs.numpy(), atol=1e-9)


def test_pose_in_the_subspace_to_dofs_to_pose_is_exact(model):
    dofs = _random_dofs(np.random.default_rng(1), 100)
    go, pose, transl = dofs_to_pose(dofs, model.dof_frames)
    again = dofs_to_pose(pose_to_dofs(go, pose, transl, model.dof_frames), model.dof_frames)
    # Compare rotations (a rotation vector near pi may flip sign); joints too.
    np.testing.assert_allclose(
        axis_angle_to_matrix(again[1].reshape(-1, 15, 3)).numpy(),
        axis_angle_to_matrix(pose.reshape(-1, 15, 3)).numpy(),
        atol=1e-9,
    )
    np.testing.assert_allclose(
        model(*again[:2], None, again[2]).joints21.numpy(),
        model(go, pose, None, transl).joints21.numpy(),
        atol=1e-9,
    )


def test_forward_dofs_equals_forward_of_the_pose(model):
    dofs = _random_dofs(np.random.default_rng(2), 20)
    betas = torch.from_numpy(np.random.default_rng(3).normal(size=10))
    go, pose, transl = dofs_to_pose(dofs, model.dof_frames)
    np.testing.assert_allclose(
        model.forward_dofs(dofs, betas).joints21.numpy(),
        model(go, pose, betas, transl).joints21.numpy(),
        atol=1e-12,
    )


def test_general_poses_project_onto_the_subspace(model):
    """Any MANO pose maps to DoFs; mapping the result again changes nothing."""
    rng = np.random.default_rng(4)
    go = torch.from_numpy(rng.normal(size=(50, 3)))
    pose = torch.from_numpy(rng.normal(scale=0.5, size=(50, 45)))
    transl = torch.from_numpy(rng.normal(scale=0.1, size=(50, 3)))
    dofs = pose_to_dofs(go, pose, transl, model.dof_frames)
    assert torch.isfinite(dofs).all()
    again = pose_to_dofs(*dofs_to_pose(dofs, model.dof_frames), model.dof_frames)
    np.testing.assert_allclose(again.numpy(), dofs.numpy(), atol=1e-9)


def test_projection_keeps_each_bone_pointing_the_same_way(model):
    """Dropping the MCP twist (about the bone itself) leaves the PIP joint in place."""
    rng = np.random.default_rng(5)
    dofs = _random_dofs(rng, 10)
    frames = model.dof_frames
    global_rotation, local, transl = dofs_to_rotations(dofs, frames)
    twisted = local.clone()
    for joint in (1, 4, 7, 10):  # finger MCPs
        axis = torch.from_numpy(frames.joint_frames[joint - 1][:, 2])
        spin = axis_angle_to_matrix(axis * torch.from_numpy(rng.uniform(-0.5, 0.5, size=(10, 1))))
        twisted[:, joint - 1] = local[:, joint - 1] @ spin
    recovered = rotations_to_dofs(global_rotation, twisted, transl, frames)
    np.testing.assert_allclose(recovered.numpy(), dofs.numpy(), atol=1e-9)
    full = model(global_rotation, twisted, None, transl).joints16
    projected = model.forward_dofs(recovered).joints16
    pips = [2, 5, 8, 11]
    np.testing.assert_allclose(projected[:, pips].numpy(), full[:, pips].numpy(), atol=1e-12)


def test_pose_to_dofs_takes_a_rotation_matrix_orientation(right):
    dofs = _random_dofs(np.random.default_rng(6), 5)
    global_rotation, _, _ = dofs_to_rotations(dofs, right.dof_frames)
    _, pose, transl = dofs_to_pose(dofs, right.dof_frames)
    np.testing.assert_allclose(
        pose_to_dofs(global_rotation, pose, transl, right.dof_frames).numpy(),
        dofs.numpy(),
        atol=1e-9,
    )


def test_frames_come_from_any_models_rest_pose():
    """A model with other proportions (here the template with jittered joints) gets its own
    frames, and the round trip stays exact."""
    base = builtin_hand_params("right")
    rng = np.random.default_rng(7)
    params = HandParams(
        side="right",
        v_template=np.array(base.v_template),
        shapedirs=np.array(base.shapedirs),
        posedirs=rng.normal(scale=1e-3, size=(base.num_verts, 3, 135)),
        joints=base.joints + rng.normal(scale=3e-3, size=(16, 3)),
        joint_shapedirs=np.array(base.joint_shapedirs),
        weights=np.array(base.weights),
        faces=np.array(base.faces),
        tip_vertex_ids=np.array(base.tip_vertex_ids),
        hands_mean=np.zeros(45),
    )
    model = HandModel("right", params, dtype=DOUBLE)
    assert not np.allclose(
        model.dof_frames.joint_frames, HandModel("right").dof_frames.joint_frames
    )
    dofs = _random_dofs(rng, 50)
    back = pose_to_dofs(*dofs_to_pose(dofs, model.dof_frames), model.dof_frames)
    np.testing.assert_allclose(back.numpy(), dofs.numpy(), atol=1e-9)


# ------------------------------------------------------------------------ meaning of the DoFs


def _model_frame_tip_motion(model: HandModel, name: str, tip: int) -> np.ndarray:
    """How a fingertip moves (model frame, betas 0, no wrist motion) for +0.3 rad of ``name``."""
    dofs = torch.zeros(NUM_DOFS, dtype=DOUBLE)
    _, local0, _ = dofs_to_rotations(dofs, model.dof_frames)
    dofs[_index(name)] = 0.3
    _, local, _ = dofs_to_rotations(dofs, model.dof_frames)
    eye = torch.eye(3, dtype=DOUBLE)
    return (model(eye, local).joints21[tip] - model(eye, local0).joints21[tip]).numpy()


@pytest.mark.parametrize("digit", ["index", "middle", "ring", "pinky"])
def test_positive_flexion_curls_into_the_palm_and_abduction_goes_thumbwards(model, digit):
    tip = FINGERTIPS[["thumb", "index", "middle", "ring", "pinky"].index(digit)]
    for joint in ("mcp", "pip", "dip"):
        move = _model_frame_tip_motion(model, f"{digit}_{joint}_flex", tip)
        assert move[1] < -0.002, joint  # the palm faces -y for both hands
    assert _model_frame_tip_motion(model, f"{digit}_mcp_abd", tip)[2] > 0.005  # thumb at +z


def test_thumb_flexion_crosses_the_palm(model):
    for name in ("thumb_cmc_flex", "thumb_mcp_flex", "thumb_ip_flex"):
        move = _model_frame_tip_motion(model, name, 4)
        assert move[1] < 0 and move[2] < 0, name  # palmar and towards the fingers
    move = _model_frame_tip_motion(model, "thumb_cmc_abd", 4)
    assert move[2] > 0.005  # opens the web space, away from the index
    assert np.abs(_model_frame_tip_motion(model, "thumb_cmc_rot", 4)).max() < 1e-12


def test_zero_wrist_is_palm_down_fingers_forward(model):
    out = model.forward_dofs(torch.zeros(NUM_DOFS, dtype=DOUBLE)).joints21.numpy()
    forward = out[12] - out[0]
    assert forward[1] > 0.18  # fingers along world +y, away from the player
    across = out[5] - out[17]  # index knuckle minus pinky knuckle
    # forward x across points out of the back of a right hand (and of the palm of a left one).
    palm_normal = np.cross(forward, across) * (-1.0 if model.side == "right" else 1.0)
    assert palm_normal[2] < -0.9 * np.linalg.norm(palm_normal)  # palm faces down
    # The thumb points towards the middle of the keyboard.
    assert (out[4, 0] < out[20, 0]) == (model.side == "right")
    np.testing.assert_allclose(
        model.forward_dofs(torch.zeros(NUM_DOFS, dtype=DOUBLE)).rotations16[0].numpy(),
        wrist_rest_rotation(model.side),
    )


def test_slides_are_mano_transl(model):
    rng = np.random.default_rng(8)
    dofs = _random_dofs(rng, 5)
    betas = torch.from_numpy(rng.normal(size=10))
    wrist = model.forward_dofs(dofs, betas).joints21[:, 0]
    np.testing.assert_allclose(
        wrist.numpy(), (model.rest_joints(betas)[0] + dofs[:, :3]).numpy(), atol=1e-12
    )
    assert torch.equal(dofs_to_pose(dofs, model.dof_frames)[2], dofs[:, :3])


def test_mirror_dofs_mirror_the_motion_in_the_world(right, left):
    dofs = _random_dofs(np.random.default_rng(9), 20)
    betas = torch.from_numpy(np.random.default_rng(10).normal(size=10))
    out_r = right.forward_dofs(dofs, betas, return_verts=True)
    out_l = left.forward_dofs(mirror_dofs(dofs), betas, return_verts=True)
    np.testing.assert_allclose(out_l.joints21.numpy(), out_r.joints21.numpy() * FLIP, atol=1e-12)
    np.testing.assert_allclose(out_l.verts.numpy(), out_r.verts.numpy() * FLIP, atol=1e-12)
    assert torch.equal(mirror_dofs(mirror_dofs(dofs)), dofs)


def test_gradcheck_of_forward_dofs(right):
    dofs = _random_dofs(np.random.default_rng(11), 2).requires_grad_()
    assert torch.autograd.gradcheck(lambda d: right.forward_dofs(d).joints21, (dofs,))


def test_bad_shapes_are_value_errors(right):
    with pytest.raises(ValueError, match=r"\(\.\.\., 27\)"):
        dofs_to_pose(torch.zeros(26), right.dof_frames)
    with pytest.raises(ValueError, match="global_orient must have shape"):
        pose_to_dofs(torch.zeros(4), torch.zeros(45), torch.zeros(3), right.dof_frames)
    with pytest.raises(ValueError, match=r"local_rotations must have shape"):
        rotations_to_dofs(torch.eye(3), torch.zeros(16, 3, 3), torch.zeros(3), right.dof_frames)
    with pytest.raises(ValueError, match="global_rotation and transl"):
        rotations_to_dofs(torch.eye(3), torch.zeros(15, 3, 3), torch.zeros(2, 3), right.dof_frames)
    with pytest.raises(ValueError, match="side"):
        DofFrames.from_rest_pose(np.zeros((16, 3)), np.zeros((5, 3)), "middle")  # type: ignore[arg-type]


# ------------------------------------------------------------------------ a MuJoCo model


def _mjcf(model: HandModel) -> str:
    """A MuJoCo hand built from the DoF table exactly as the module docstring says."""
    frames = model.dof_frames
    joints = model.params.joints
    axes = frames.hinge_axes()
    rest = frames.wrist_rest
    quat = _quat_wxyz(rest)

    def joint_xml(i: int, axis: np.ndarray) -> str:
        dof = DOFS[i]
        kind = "slide" if dof.kind == "slide" else "hinge"
        return (
            f'<joint name="{dof.name}" type="{kind}" axis="{axis[0]:.17g} {axis[1]:.17g} '
            f'{axis[2]:.17g}" limited="false"/>'
        )

    def body(j: int, children: str) -> str:
        offset = joints[j] - joints[MANO_PARENTS[j]]
        dofs = "".join(joint_xml(i, axes[i]) for i, d in enumerate(DOFS) if d.joint == j)
        return (
            f'<body name="{MANO_JOINT_NAMES[j]}" pos="{offset[0]:.17g} {offset[1]:.17g} '
            f'{offset[2]:.17g}">{dofs}<geom type="sphere" size="0.005"/>{children}</body>'
        )

    # Wrist slides and hinges are world axes; the body is turned by R0, so give them in its frame.
    wrist = "".join(joint_xml(i, rest.T @ axes[i]) for i in range(6))
    digits = ""
    for chain in ((13, 14, 15), (1, 2, 3), (4, 5, 6), (10, 11, 12), (7, 8, 9)):  # table order
        digits += body(chain[0], body(chain[1], body(chain[2], "")))
    j0 = joints[0]
    return (
        f'<mujoco><worldbody><body name="wrist" pos="{j0[0]:.17g} {j0[1]:.17g} {j0[2]:.17g}" '
        f'quat="{" ".join(f"{q:.17g}" for q in quat)}">{wrist}<geom type="sphere" size="0.01"/>'
        f"{digits}</body></worldbody></mujoco>"
    )


def _quat_wxyz(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(r).as_quat()
    return np.array([w, x, y, z])


def test_a_mujoco_model_of_the_table_moves_like_the_layer(model):
    mujoco = pytest.importorskip("mujoco")
    sim = mujoco.MjModel.from_xml_string(_mjcf(model))
    assert [sim.joint(i).name for i in range(sim.njnt)] == list(DOF_NAMES)  # qpos order
    data = mujoco.MjData(sim)
    dofs = _random_dofs(np.random.default_rng(12), 10)
    out = model.forward_dofs(dofs)
    for k in range(dofs.shape[0]):
        data.qpos[:] = dofs[k].numpy()
        mujoco.mj_kinematics(sim, data)
        for j, name in enumerate(MANO_JOINT_NAMES):
            body = sim.body(name).id
            np.testing.assert_allclose(data.xpos[body], out.joints16[k, j].numpy(), atol=1e-9)
            np.testing.assert_allclose(
                data.xmat[body].reshape(3, 3), out.rotations16[k, j].numpy(), atol=1e-9
            )


# ------------------------------------------------------------------------ joint limits

_ANGLES = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, NUM_DOFS, elements=_ANGLES),
    st.floats(-2.0, 2.0),
    st.sampled_from(["left", "right"]),
)
def test_property_clamped_dofs_are_legal_and_give_a_plausible_hand(raw, beta, side):
    model = HandModel(side, dtype=DOUBLE)
    dofs = torch.from_numpy(raw)
    clamped = clamp_to_limits(dofs)
    assert bool(within_limits(clamped))
    assert torch.equal(clamp_to_limits(clamped), clamped)  # idempotent
    inside = within_limits(dofs)
    assert bool(inside) == bool(torch.equal(clamped, dofs))
    out = model.forward_dofs(clamped, torch.full((10,), beta, dtype=DOUBLE), return_verts=True)
    assert torch.isfinite(out.joints21).all() and torch.isfinite(out.verts).all()
    reach = (out.joints21[list(FINGERTIPS)] - out.joints21[0]).norm(dim=-1)
    assert bool(((reach > 0.03) & (reach < 0.23)).all()), reach
    # A legal DoF vector survives the round trip through the pose.
    back = pose_to_dofs(*dofs_to_pose(clamped, model.dof_frames), model.dof_frames)
    np.testing.assert_allclose(back[6:].numpy(), clamped[6:].numpy(), atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(st.integers(6, NUM_DOFS - 1), st.floats(1e-3, 1.0), st.booleans())
def test_property_any_violation_is_caught(index, excess, above):
    lower, upper = dof_limits(DOUBLE)
    dofs = 0.5 * (lower + upper)
    dofs[:3] = 0.0
    assert bool(within_limits(dofs))
    dofs[index] = upper[index] + excess if above else lower[index] - excess
    assert not bool(within_limits(dofs))
    assert bool(within_limits(clamp_to_limits(dofs)))


def test_limits_hold_the_rest_pose_and_reject_nan():
    zero = torch.zeros(NUM_DOFS)
    assert bool(within_limits(zero))
    lower, upper = dof_limits()
    assert torch.isinf(lower[:3]).all() and torch.isfinite(lower[3:]).all()
    assert bool((lower[3:] < 0).all() and (upper[3:] > 0).all())
    nan = zero.clone()
    nan[12] = float("nan")
    assert not bool(within_limits(nan))
    # Limits that suit piano playing: fingers flex well past 90 deg at the PIP, the MCP stops
    # short of the 90 deg singularity, and every hinge range is narrower than a full turn.
    assert upper[_index("index_pip_flex")] > math.radians(100)
    assert upper[_index("index_mcp_flex")] < math.radians(90)
    assert bool((upper[6:] - lower[6:] < math.pi).all())


def test_clamp_passes_gradients_inside_the_limits():
    dofs = torch.zeros(NUM_DOFS, requires_grad=True)
    clamp_to_limits(dofs).sum().backward()
    assert torch.equal(dofs.grad, torch.ones(NUM_DOFS))
