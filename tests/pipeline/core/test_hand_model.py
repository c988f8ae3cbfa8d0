"""The hand layer: template anatomy, shape space, skin, kinematics against a naive twin,
mirror symmetry, gradients, bad input, and the official MANO loader on files the test writes."""

from __future__ import annotations

import itertools
import os
import pickle
import sys
import types
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import torch
from scipy.spatial.transform import Rotation

from pipeline.core.errors import InputError
from pipeline.core.hand_model import (
    MANO_JOINT_NAMES,
    MANO_PARENTS,
    MANO_TIP_VERTEX_IDS,
    MANO_TO_MEDIAPIPE,
    HandModel,
    HandParams,
    load_mano_pkl,
    mirror_pose,
)
from pipeline.core.hand_template import builtin_hand_params, builtin_skin_for
from pipeline.core.skeleton import FINGERTIPS, JOINT_NAMES

FLIP = np.array([-1.0, 1.0, 1.0])
CM = 0.01


@pytest.fixture(scope="module")
def right() -> HandModel:
    return HandModel("right", dtype=torch.float64)


@pytest.fixture(scope="module")
def left() -> HandModel:
    return HandModel("left", dtype=torch.float64)


def _random_inputs(rng: np.random.Generator, n: int, pose_scale: float = 0.4):
    return (
        torch.from_numpy(rng.normal(size=(n, 3))),
        torch.from_numpy(rng.normal(scale=pose_scale, size=(n, 45))),
        torch.from_numpy(rng.normal(size=(n, 10))),
        torch.from_numpy(rng.normal(scale=0.2, size=(n, 3))),
    )


# ------------------------------------------------------------------------ naive twin


def _naive(params: HandParams, go, pose, betas, transl):
    """One frame, joint by joint with 4x4 matrices, as MANO's own code does it."""
    rots = Rotation.from_rotvec(np.concatenate([go, pose]).reshape(16, 3)).as_matrix()
    joints = params.joints + params.joint_shapedirs @ betas
    verts = params.v_template + params.shapedirs @ betas
    if params.posedirs is not None:
        verts = verts + params.posedirs @ (rots[1:] - np.eye(3)).ravel()
    world = []
    for j in range(16):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        local[:3, 3] = joints[j] - (joints[MANO_PARENTS[j]] if j else 0.0)
        world.append(local if j == 0 else world[MANO_PARENTS[j]] @ local)
    world = np.stack(world)
    skin = world.copy()
    skin[:, :3, 3] -= np.einsum("jab,jb->ja", world[:, :3, :3], joints)
    blended = np.einsum("vj,jab->vab", params.weights, skin)
    verts = np.einsum("vab,vb->va", blended[:, :3, :3], verts) + blended[:, :3, 3] + transl
    joints16 = world[:, :3, 3] + transl
    mano21 = np.concatenate([joints16, verts[params.tip_vertex_ids]])
    return mano21[list(MANO_TO_MEDIAPIPE)], joints16, world[:, :3, :3], verts


def _check_against_twin(model: HandModel, rng: np.random.Generator, n: int = 3) -> None:
    go, pose, betas, transl = _random_inputs(rng, n)
    out = model(go, pose, betas, transl, return_verts=True)
    for i in range(n):
        j21, j16, rot, verts = _naive(
            model.params, go[i].numpy(), pose[i].numpy(), betas[i].numpy(), transl[i].numpy()
        )
        np.testing.assert_allclose(out.joints21[i].numpy(), j21, atol=1e-12)
        np.testing.assert_allclose(out.joints16[i].numpy(), j16, atol=1e-12)
        np.testing.assert_allclose(out.rotations16[i].numpy(), rot, atol=1e-12)
        np.testing.assert_allclose(out.verts[i].numpy(), verts, atol=1e-12)


def test_layer_matches_naive_twin(right, left):
    rng = np.random.default_rng(1)
    _check_against_twin(right, rng)
    _check_against_twin(left, rng)


# ------------------------------------------------------------------------ the template


def _segment(joints, a, b) -> float:
    return float(np.linalg.norm(joints[b] - joints[a]))


def _joints21(model: HandModel, betas=None) -> np.ndarray:
    out = model(torch.zeros(3), torch.zeros(45), betas)
    return out.joints21.double().numpy()


# Joint-centre segment lengths, cm, adult ranges (mean +- ~2.5 SD) from published phalanx and
# metacarpal lengths (Buryanov & Kotiuk 2010; Hamilton & Dunsmuir 2002; soft tissue at the tip).
SEGMENT_RANGES_CM = {
    ("thumb", 0): (3.8, 5.4),
    ("thumb", 1): (2.6, 3.8),
    ("thumb", 2): (2.2, 3.2),
    ("index", 0): (3.4, 4.6),
    ("index", 1): (2.0, 2.9),
    ("index", 2): (1.8, 2.6),
    ("middle", 0): (3.9, 5.1),
    ("middle", 1): (2.4, 3.3),
    ("middle", 2): (1.9, 2.8),
    ("ring", 0): (3.6, 4.8),
    ("ring", 1): (2.2, 3.2),
    ("ring", 2): (1.9, 2.8),
    ("pinky", 0): (2.7, 3.9),
    ("pinky", 1): (1.5, 2.4),
    ("pinky", 2): (1.7, 2.5),
}
DIGIT_21 = {"thumb": 1, "index": 5, "middle": 9, "ring": 13, "pinky": 17}


def test_template_has_adult_proportions(right):
    j = _joints21(right)
    hand_length = _segment(j, 0, 12)
    assert 18.0 * CM < hand_length < 20.0 * CM
    for (digit, k), (lo, hi) in SEGMENT_RANGES_CM.items():
        base = DIGIT_21[digit]
        assert lo * CM < _segment(j, base + k, base + k + 1) < hi * CM, (digit, k)
    # Palm breadth across the knuckles, on the skin (8.5 cm is the adult mean).
    verts = right.params.v_template
    not_thumb = right.params.weights[:, 13:16].sum(axis=1) == 0
    knuckles = verts[not_thumb & (np.abs(verts[:, 0] - j[[5, 17], 0].mean()) < 0.6 * CM)]
    assert 7.5 * CM < np.ptp(knuckles[:, 2]) < 9.5 * CM
    # The middle finger is the longest, the pinky the shortest finger.
    reach = {d: _segment(j, 0, DIGIT_21[d] + 3) for d in DIGIT_21}
    assert reach["middle"] == max(reach.values())
    assert reach["pinky"] == min(reach[d] for d in ("index", "middle", "ring", "pinky"))


def test_template_frame_fingers_minus_x_back_plus_y_thumb_plus_z(right):
    j = _joints21(right)
    assert (j[12] - j[0])[0] < -0.15  # fingers along -x
    assert j[4, 2] > j[8, 2] > j[12, 2] > j[16, 2] > j[20, 2]  # thumb side +z, pinky -z
    verts = right.params.v_template
    # The palm pad (-y) is thicker than the back of the hand (+y) about the bones.
    assert -verts[:, 1].min() > verts[:, 1].max()


def test_skin_is_closed_outward_and_hand_sized(right, left):
    for model in (right, left):
        verts, faces = model.params.v_template, model.faces
        assert 300 <= verts.shape[0] <= 2000 and faces.dtype == np.int64
        edges = Counter()
        for tri in faces:
            for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
                edges[(min(a, b), max(a, b))] += 1
        assert set(edges.values()) == {2}  # every edge shared by two triangles: no holes
        tri = verts[faces]
        volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
        # Outward winding gives a positive volume; an adult hand displaces 300-500 ml.
        assert 300e-6 < volume < 500e-6
        w = model.params.weights
        assert np.all(w >= 0) and np.allclose(w.sum(axis=1), 1.0)


def test_skin_blends_across_every_joint(right):
    """Each joint moves skin that its parent moves too, so bending opens no gap."""
    w = right.params.weights
    for j in range(1, 16):
        parent = MANO_PARENTS[j]
        shared = (w[:, j] > 0.2) & (w[:, parent] > 0.2)
        assert shared.sum() >= 10, MANO_JOINT_NAMES[j]


def test_skin_does_not_tear_in_a_fist(right):
    pose = np.zeros((15, 3))
    for digit in range(4):  # index, middle, pinky, ring: flex MCP, PIP, DIP about +z
        pose[3 * digit : 3 * digit + 3, 2] = np.radians([80, 100, 70])
    out = right(torch.zeros(3), torch.from_numpy(pose.ravel()), return_verts=True)
    faces = right.faces

    def edge_lengths(v):
        return np.linalg.norm(v[faces] - v[np.roll(faces, 1, axis=1)], axis=-1)

    stretch = edge_lengths(out.verts.numpy()) / edge_lengths(right.params.v_template)
    assert stretch.max() < 3.0


def test_fingertips_are_skin_vertices(right):
    rng = np.random.default_rng(2)
    go, pose, betas, transl = _random_inputs(rng, 4)
    out = right(go, pose, betas, transl, return_verts=True)
    tips = out.verts[:, list(right.params.tip_vertex_ids)]
    np.testing.assert_allclose(out.joints21[:, list(FINGERTIPS)].numpy(), tips.numpy(), atol=1e-12)


# ------------------------------------------------------------------------ shape space


def test_shape_space_is_exactly_linear():
    rng = np.random.default_rng(3)
    params = builtin_hand_params("right")
    for _ in range(3):
        betas = rng.normal(scale=1.5, size=10)
        joints, verts = builtin_skin_for(betas)
        np.testing.assert_allclose(
            joints, params.joints + params.joint_shapedirs @ betas, atol=1e-12
        )
        np.testing.assert_allclose(verts, params.v_template + params.shapedirs @ betas, atol=1e-12)


def test_shape_coefficients_are_independent_and_orthogonal_ish():
    params = builtin_hand_params("right")
    vertex_basis = params.shapedirs.reshape(-1, 10)
    assert np.linalg.matrix_rank(vertex_basis, tol=1e-6) == 10
    joint_basis = np.concatenate(
        [params.joint_shapedirs, params.shapedirs[params.tip_vertex_ids]]
    ).reshape(-1, 10)
    for basis in (joint_basis, vertex_basis):
        norms = np.linalg.norm(basis, axis=0)
        used = norms > 1e-9  # girth and palm thickness move no joint
        unit = basis[:, used] / norms[used]
        cosine = np.abs(unit.T @ unit - np.eye(used.sum()))
        assert cosine.max() < 0.45
    # The proportion coefficients are exactly size-neutral.
    size = joint_basis[:, 0] / np.linalg.norm(joint_basis[:, 0])
    for k in (2, 9):
        assert abs(size @ joint_basis[:, k]) / np.linalg.norm(joint_basis[:, k]) < 0.01


def _lengths(model, betas) -> dict[str, float]:
    j = _joints21(model, torch.tensor(betas, dtype=torch.float64))
    fingers = [DIGIT_21[d] for d in ("index", "middle", "ring", "pinky")]
    return {
        "hand": _segment(j, 0, 12),
        "palm_width": _segment(j, 5, 17),
        "palm_length": _segment(j, 0, 9),
        "fingers": sum(_segment(j, b, b + 3) for b in fingers),
        "proximal": sum(_segment(j, b, b + 1) for b in fingers),
        "outer": sum(_segment(j, b + 1, b + 3) for b in fingers),
        "thumb": _segment(j, 1, 4),
        "index": _segment(j, 5, 8),
        "ring": _segment(j, 13, 16),
        "pinky": _segment(j, 17, 20),
        "arch": j[9, 1] - 0.5 * (j[5, 1] + j[17, 1]),
    }


@pytest.mark.parametrize(
    ("coefficient", "grows", "shrinks", "fixed"),
    [
        (0, ["hand", "palm_width", "palm_length", "fingers", "thumb", "pinky", "arch"], [], []),
        (1, ["palm_width"], [], ["fingers", "thumb", "arch"]),
        (2, ["fingers", "proximal", "outer"], ["palm_length"], ["thumb", "arch"]),
        (3, ["thumb"], [], ["hand", "fingers", "palm_width", "palm_length"]),
        (4, ["arch"], [], ["hand", "fingers", "thumb", "palm_width"]),
        (6, ["index"], ["ring"], ["hand", "pinky", "thumb", "palm_length"]),
        (7, ["pinky"], [], ["hand", "thumb", "palm_width", "index"]),
        (9, ["proximal"], ["outer"], ["palm_length", "palm_width", "arch"]),
    ],
)
def test_shape_coefficients_change_lengths_monotonically(right, coefficient, grows, shrinks, fixed):
    values = []
    for beta in np.linspace(-3, 3, 7):
        betas = np.zeros(10)
        betas[coefficient] = beta
        values.append(_lengths(right, betas))
    for names, sign in ((grows, 1.0), (shrinks, -1.0)):
        for name in names:
            series = [sign * v[name] for v in values]
            assert all(b > a for a, b in itertools.pairwise(series)), name
    for name in fixed:
        series = [v[name] for v in values]
        assert max(series) - min(series) < 1e-9, name


def test_one_unit_of_size_is_about_one_standard_deviation(right):
    base = _lengths(right, np.zeros(10))["hand"]
    bigger = _lengths(right, np.eye(10)[0])["hand"]
    # Adult hand length SD is about 0.9-1.1 cm.
    assert 0.7 * CM < bigger - base < 1.3 * CM


def test_girth_and_palm_thickness_change_skin_not_joints():
    params = builtin_hand_params("right")
    for k in (5, 8):
        assert np.abs(params.joint_shapedirs[:, :, k]).max() < 1e-15
        assert np.abs(params.shapedirs[:, :, k]).max() > 5e-4  # metres per unit


# ------------------------------------------------------------------------ kinematics


def test_rest_pose_returns_the_template(right):
    out = right(torch.zeros(3), torch.zeros(45), return_verts=True)
    np.testing.assert_allclose(out.joints16.numpy(), right.params.joints, atol=1e-15)
    np.testing.assert_allclose(out.verts.numpy(), right.params.v_template, atol=1e-15)
    np.testing.assert_allclose(out.rotations16.numpy(), np.broadcast_to(np.eye(3), (16, 3, 3)))


def test_global_rotation_turns_about_the_shaped_wrist_then_translates(right):
    rng = np.random.default_rng(4)
    betas = torch.from_numpy(rng.normal(size=10))
    go = torch.tensor([0.3, -1.2, 0.5], dtype=torch.float64)
    transl = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    rest = right(torch.zeros(3), torch.zeros(45), betas).joints16.numpy()
    posed = right(go, torch.zeros(45), betas, transl).joints16.numpy()
    r = Rotation.from_rotvec(go.numpy()).as_matrix()
    j0 = right.rest_joints(betas)[0].numpy()
    np.testing.assert_allclose(posed, (rest - j0) @ r.T + j0 + transl.numpy(), atol=1e-12)
    np.testing.assert_allclose(posed[0], j0 + transl.numpy(), atol=1e-12)


def test_rotation_matrices_are_accepted_for_orientation_and_pose(right):
    rng = np.random.default_rng(5)
    go, pose, betas, transl = _random_inputs(rng, 6)
    expected = right(go, pose, betas, transl)
    go_m = torch.from_numpy(Rotation.from_rotvec(go.numpy()).as_matrix())
    pose_m = torch.from_numpy(
        Rotation.from_rotvec(pose.numpy().reshape(-1, 3)).as_matrix()
    ).reshape(6, 15, 3, 3)
    for g, p in ((go_m, pose), (go, pose_m), (go_m, pose_m)):
        got = right(g, p, betas, transl)
        np.testing.assert_allclose(got.joints21.numpy(), expected.joints21.numpy(), atol=1e-12)


def test_batch_shapes_shared_betas_and_numpy_inputs(right):
    rng = np.random.default_rng(6)
    go, pose, _, transl = _random_inputs(rng, 6)
    betas = rng.normal(size=10)
    flat = right(go, pose, torch.from_numpy(np.tile(betas, (6, 1))), transl)
    grid = right(
        go.reshape(2, 3, 3).numpy(),
        pose.reshape(2, 3, 45).numpy(),
        betas,
        transl.reshape(2, 3, 3),
        return_verts=True,
    )
    assert grid.joints21.shape == (2, 3, 21, 3) and grid.rotations16.shape == (2, 3, 16, 3, 3)
    assert grid.verts.shape == (2, 3, right.num_verts, 3)
    np.testing.assert_allclose(
        grid.joints21.reshape(6, 21, 3).numpy(), flat.joints21.numpy(), atol=1e-12
    )
    single = right(go[0], pose[0], betas, transl[0])
    assert single.joints21.shape == (21, 3)
    np.testing.assert_allclose(single.joints21.numpy(), flat.joints21[0].numpy(), atol=1e-12)


def test_world_rotations_carry_the_bones(right):
    rng = np.random.default_rng(8)
    go, pose, betas, transl = _random_inputs(rng, 2)
    out = right(go, pose, betas, transl)
    rest = right.rest_joints(betas).numpy()
    for j in range(1, 16):
        p = MANO_PARENTS[j]
        bone = out.joints16[:, j] - out.joints16[:, p]
        expected = np.einsum("bij,bj->bi", out.rotations16[:, p].numpy(), rest[:, j] - rest[:, p])
        np.testing.assert_allclose(bone.numpy(), expected, atol=1e-12)


def test_left_is_the_mirror_of_right(right, left):
    params_r, params_l = right.params, left.params
    np.testing.assert_allclose(params_l.v_template, params_r.v_template * FLIP)
    np.testing.assert_allclose(params_l.joints, params_r.joints * FLIP)
    rng = np.random.default_rng(9)
    go, pose, betas, transl = _random_inputs(rng, 4)
    out_r = right(go, pose, betas, transl, return_verts=True)
    out_l = left(
        mirror_pose(go),
        mirror_pose(pose),
        betas,
        transl * torch.from_numpy(FLIP),
        return_verts=True,
    )
    np.testing.assert_allclose(out_l.joints21.numpy(), out_r.joints21.numpy() * FLIP, atol=1e-12)
    np.testing.assert_allclose(out_l.verts.numpy(), out_r.verts.numpy() * FLIP, atol=1e-12)
    # And, as in MANO, the *same* pose values do not mirror: flexing +z curls the right hand's
    # fingers into the palm (-y) but the left hand's out of it.
    pose = torch.zeros(45, dtype=torch.float64)
    pose[(5 - 1) * 3 + 2] = 1.0  # middle finger PIP (MANO joint 5) about +z
    tip_r = right(torch.zeros(3), pose).joints21[12, 1]
    tip_l = left(torch.zeros(3), pose).joints21[12, 1]
    assert tip_r < -0.01 < 0.01 < tip_l


def test_gradcheck_double_precision(right):
    rng = np.random.default_rng(10)
    inputs = tuple(t.clone().requires_grad_() for t in _random_inputs(rng, 2))
    sample = torch.arange(0, right.num_verts, 97)

    def joints(go, pose, betas, transl):
        return right(go, pose, betas, transl).joints21

    def verts(go, pose, betas, transl):
        return right(go, pose, betas, transl, return_verts=True).verts[:, sample]

    assert torch.autograd.gradcheck(joints, inputs)
    assert torch.autograd.gradcheck(verts, inputs)
    # Also at the rest pose, where Rodrigues switches to its series.
    zeros = (
        torch.zeros(2, 3, dtype=torch.float64, requires_grad=True),
        torch.zeros(2, 45, dtype=torch.float64, requires_grad=True),
        inputs[2],
        inputs[3],
    )
    assert torch.autograd.gradcheck(joints, zeros)


def test_float32_agrees_with_float64(right):
    rng = np.random.default_rng(11)
    go, pose, betas, transl = _random_inputs(rng, 64)
    single = HandModel("right")(go.float(), pose.float(), betas.float(), transl.float())
    double = right(go, pose, betas, transl)
    assert single.joints21.dtype == torch.float32
    assert (single.joints21.double() - double.joints21).abs().max() < 1e-6


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((torch.zeros(3), torch.zeros(44)), r"pose must have shape \(\.\.\., 45\)"),
        ((torch.zeros(2, 3), torch.zeros(3, 45)), "global_orient must have shape"),
        ((torch.zeros(3), torch.zeros(45), torch.zeros(9)), r"betas must have shape \(10,\)"),
        ((torch.zeros(3), torch.zeros(45), None, torch.zeros(2, 3)), "transl must have shape"),
        ((torch.zeros(3), torch.full((45,), float("nan"))), "pose contains NaN"),
        ((torch.tensor([0.0, float("inf"), 0.0]), torch.zeros(45)), "global_orient contains NaN"),
        ((torch.zeros(3), torch.zeros(45), torch.full((10,), float("nan"))), "betas contains NaN"),
    ],
)
def test_bad_input_is_a_clear_value_error(right, args, message):
    with pytest.raises(ValueError, match=message):
        right(*args)


def test_bad_construction():
    with pytest.raises(ValueError, match="side"):
        HandModel("both")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="left hand, not the right"):
        HandModel("right", builtin_hand_params("left"))


def test_names_and_index_maps_agree():
    assert len(JOINT_NAMES) == 21 and len(MANO_JOINT_NAMES) == 16
    mano21 = [*MANO_JOINT_NAMES, "thumb_tip", "index_tip", "middle_tip", "ring_tip", "pinky_tip"]
    assert [mano21[i] for i in MANO_TO_MEDIAPIPE] == list(JOINT_NAMES)
    assert [JOINT_NAMES[i] for i in FINGERTIPS] == [
        f"{d}_tip" for d in ("thumb", "index", "middle", "ring", "pinky")
    ]


def test_runs_on_cuda_when_present():
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    model = HandModel("right", device="cuda")
    out = model(torch.zeros(8, 3), torch.zeros(8, 45), return_verts=True)
    assert out.joints21.device.type == "cuda"
    cpu = HandModel("right")(torch.zeros(8, 3), torch.zeros(8, 45))
    assert (out.joints21.cpu() - cpu.joints21).abs().max() < 1e-6


# ------------------------------------------------------------------------ official MANO files


@pytest.fixture
def fake_chumpy(monkeypatch):
    """A stand-in ``chumpy.ch.Ch`` that pickles as the real one does (a state dict with x)."""
    package = types.ModuleType("chumpy")
    module = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x)
            self.label = None
            self._dirty_vars = set()
            self._cache = {"r": None}

        def __getstate__(self):
            state = dict(self.__dict__)
            del state["_cache"]  # as chumpy drops its caches
            return state

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    module.Ch = Ch
    package.ch = module
    monkeypatch.setitem(sys.modules, "chumpy", package)
    monkeypatch.setitem(sys.modules, "chumpy.ch", module)
    return Ch


def _fake_mano_arrays(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A right-hand model with MANO's shapes and a hand-like skeleton: the built-in joints and
    tips placed on chosen vertices, the rest scattered about the hand."""
    template = builtin_hand_params("right")
    v = template.v_template[rng.choice(template.num_verts, 778)] + rng.normal(
        scale=1e-3, size=(778, 3)
    )
    joint_vertex = np.arange(16) * 3 + 100
    v[joint_vertex] = template.joints
    v[list(MANO_TIP_VERTEX_IDS)] = template.v_template[template.tip_vertex_ids]
    regressor = np.zeros((16, 778))
    regressor[np.arange(16), joint_vertex] = 0.9
    regressor[np.arange(16), joint_vertex + 1] = 0.1
    weights = rng.uniform(size=(778, 16)) ** 8
    weights /= weights.sum(axis=1, keepdims=True)
    return {
        "v_template": v,
        "f": rng.integers(0, 778, size=(1538, 3)).astype(np.uint32),
        "J_regressor": regressor,
        "weights": weights,
        "kintree_table": np.array(
            [[4294967295, *MANO_PARENTS[1:]], list(range(16))], dtype=np.int64
        ),
        "shapedirs": rng.normal(scale=2e-3, size=(778, 3, 10)),
        "posedirs": rng.normal(scale=2e-3, size=(778, 3, 135)),
        "hands_mean": rng.normal(scale=0.1, size=45),
        "hands_components": rng.normal(size=(45, 45)),
    }


def _mirror_arrays(
    arrays: dict[str, np.ndarray], keep_shapedirs_bug: bool
) -> dict[str, np.ndarray]:
    """The left model: geometry mirrored; pose correctives mirrored through the pose feature."""
    left = dict(arrays)
    left["v_template"] = arrays["v_template"] * FLIP
    left["f"] = arrays["f"][:, [0, 2, 1]]
    # MANO_LEFT.pkl's known bug: shapedirs' x components are the right model's.
    left["shapedirs"] = arrays["shapedirs"] * (1.0 if keep_shapedirs_bug else FLIP[:, None])
    # Feature element (j, a, b) of R - I changes sign with FLIP[a] * FLIP[b] under mirroring.
    feature_sign = np.tile(np.outer(FLIP, FLIP).ravel(), 15)
    left["posedirs"] = arrays["posedirs"] * FLIP[None, :, None] * feature_sign
    return left


def _write_mano(path: Path, arrays: dict[str, np.ndarray], ch) -> Path:
    """Pickle as the official file is laid out: chumpy shapedirs, a CSC J_regressor, old
    module names (numpy.core, scipy.sparse.csc, __builtin__) at protocol 2."""
    data = dict(arrays)
    data["shapedirs"] = ch(arrays["shapedirs"])
    data["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])
    data["bs_style"], data["bs_type"] = "lbs", "lrotmin"
    raw = pickle.dumps(data, protocol=2)
    raw = raw.replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    raw = raw.replace(b"scipy.sparse._csc", b"scipy.sparse.csc")
    assert b"chumpy.ch\nCh" in raw and b"scipy.sparse.csc\ncsc_matrix" in raw
    path.write_bytes(raw)
    return path


def test_mano_file_loads_without_chumpy_and_runs(tmp_path, fake_chumpy, monkeypatch):
    rng = np.random.default_rng(12)
    arrays = _fake_mano_arrays(rng)
    path = _write_mano(tmp_path / "MANO_RIGHT.pkl", arrays, fake_chumpy)
    # Loading must not need chumpy: take the fake module away again.
    monkeypatch.delitem(sys.modules, "chumpy.ch")
    monkeypatch.delitem(sys.modules, "chumpy")
    params = load_mano_pkl(path)
    assert params.side == "right" and params.source == str(path)
    np.testing.assert_allclose(params.joints, arrays["J_regressor"] @ arrays["v_template"])
    np.testing.assert_allclose(params.shapedirs, arrays["shapedirs"])
    np.testing.assert_allclose(params.hands_mean, arrays["hands_mean"])
    model = HandModel.from_mano_pkl(path, dtype=torch.float64)
    assert model.faces.shape == (1538, 3)
    _check_against_twin(model, rng)  # posedirs, regressed joints, tip vertices
    out = model(torch.zeros(3), torch.zeros(45), return_verts=True)
    np.testing.assert_allclose(
        out.joints21[list(FINGERTIPS)].numpy(),
        arrays["v_template"][list(MANO_TIP_VERTEX_IDS)],
        atol=1e-12,
    )


def test_mano_left_file_gets_its_shapedirs_fixed_and_mirrors_right(tmp_path, fake_chumpy):
    rng = np.random.default_rng(13)
    arrays = _fake_mano_arrays(rng)
    right_path = _write_mano(tmp_path / "MANO_RIGHT.pkl", arrays, fake_chumpy)
    left_path = _write_mano(tmp_path / "MANO_LEFT.pkl", _mirror_arrays(arrays, True), fake_chumpy)
    right_model = HandModel.from_mano_pkl(right_path, dtype=torch.float64)
    left_model = HandModel.from_mano_pkl(left_path, dtype=torch.float64)
    assert left_model.side == "left"
    go, pose, betas, transl = _random_inputs(rng, 3)
    out_r = right_model(go, pose, betas, transl, return_verts=True)
    out_l = left_model(
        mirror_pose(go),
        mirror_pose(pose),
        betas,
        transl * torch.from_numpy(FLIP),
        return_verts=True,
    )
    np.testing.assert_allclose(out_l.verts.numpy(), out_r.verts.numpy() * FLIP, atol=1e-12)
    np.testing.assert_allclose(out_l.joints21.numpy(), out_r.joints21.numpy() * FLIP, atol=1e-12)
    unfixed = load_mano_pkl(left_path, fix_left_shapedirs=False)
    np.testing.assert_allclose(unfixed.shapedirs, arrays["shapedirs"])


def test_mano_side_comes_from_the_name_or_the_caller(tmp_path, fake_chumpy):
    arrays = _fake_mano_arrays(np.random.default_rng(14))
    path = _write_mano(tmp_path / "hand_model.pkl", arrays, fake_chumpy)
    with pytest.raises(InputError, match="pass side="):
        load_mano_pkl(path)
    assert load_mano_pkl(path, "right").side == "right"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: a.pop("weights"), "has no 'weights'"),
        (
            lambda a: a.update(v_template=np.zeros((700, 3))),
            r"'v_template' must have shape \(778, 3\)",
        ),
        (lambda a: a.update(posedirs=np.zeros((778, 3, 10))), "'posedirs' must have shape"),
        (lambda a: a.update(kintree_table=np.zeros((2, 16))), "not MANO's hand skeleton"),
        (lambda a: a.update(f=np.full((1538, 3), 900)), "indices that are not vertices"),
        (lambda a: a.update(weights=np.full((778, 16), np.nan)), "'weights' contains NaN"),
    ],
)
def test_malformed_mano_file_is_bad_input(tmp_path, fake_chumpy, change, message):
    arrays = _fake_mano_arrays(np.random.default_rng(15))
    change(arrays)
    raw = pickle.dumps({**arrays, "shapedirs": fake_chumpy(arrays["shapedirs"])}, protocol=2)
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(raw)
    with pytest.raises(InputError, match=message):
        load_mano_pkl(path)


class _Hostile:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_hostile_mano_file_is_refused_without_running(tmp_path, fake_chumpy):
    marker = tmp_path / "pwned"
    arrays = _fake_mano_arrays(np.random.default_rng(16))
    arrays["hands_mean"] = _Hostile(marker)
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(
        pickle.dumps({**arrays, "shapedirs": fake_chumpy(arrays["shapedirs"])}, protocol=2)
    )
    with pytest.raises(InputError, match=r"refusing to load this pickle: it asks for \w+\.system"):
        HandModel.from_mano_pkl(path)
    assert not marker.exists()


def test_mano_file_with_other_chumpy_classes_is_refused(tmp_path, fake_chumpy, monkeypatch):
    module = types.ModuleType("chumpy.ch_ops")

    class add:  # chumpy's own (lower-case) class name
        def __init__(self):
            self.a = 1

    add.__module__, add.__qualname__ = "chumpy.ch_ops", "add"
    module.add = add
    monkeypatch.setitem(sys.modules, "chumpy.ch_ops", module)
    monkeypatch.setattr(sys.modules["chumpy"], "ch_ops", module, raising=False)
    arrays = _fake_mano_arrays(np.random.default_rng(17))
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(pickle.dumps({**arrays, "J": add()}, protocol=2))
    with pytest.raises(InputError, match=r"chumpy\.ch_ops\.add"):
        load_mano_pkl(path)
