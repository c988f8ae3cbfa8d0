"""Rotation conversions: checked against scipy, round trips, edge angles and gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from pipeline.core.rotations import (
    axis_angle_to_matrix,
    euler_angles_to_matrix,
    matrix_to_axis_angle,
    matrix_to_euler_angles,
    matrix_to_quaternion_wxyz,
    quaternion_wxyz_to_matrix,
    rotation_about_axis,
)

ORDERS = ["xyz", "xzy", "yxz", "yzx", "zxy", "zyx"]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def _rotvecs(rng: np.random.Generator, n: int, max_angle: float = math.pi) -> np.ndarray:
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * rng.uniform(0.0, max_angle, size=(n, 1))


def test_axis_angle_to_matrix_matches_scipy(rng):
    v = _rotvecs(rng, 500)
    ours = axis_angle_to_matrix(torch.from_numpy(v)).numpy()
    np.testing.assert_allclose(ours, Rotation.from_rotvec(v).as_matrix(), atol=1e-14)


def test_batch_dimensions_are_kept(rng):
    v = torch.from_numpy(_rotvecs(rng, 24).reshape(2, 3, 4, 3))
    r = axis_angle_to_matrix(v)
    assert r.shape == (2, 3, 4, 3, 3)
    np.testing.assert_allclose(r[1, 2, 3].numpy(), axis_angle_to_matrix(v[1, 2, 3]).numpy())
    assert matrix_to_axis_angle(r).shape == (2, 3, 4, 3)
    assert matrix_to_quaternion_wxyz(r).shape == (2, 3, 4, 4)


def test_matrix_to_axis_angle_inverts_including_near_zero_and_pi(rng):
    angles = np.array([0.0, 1e-9, 1e-5, 1e-3, 0.5, 2.0, math.pi - 1e-6, math.pi])
    axes = rng.normal(size=(angles.size, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    v = torch.from_numpy(axes * angles[:, None])
    r = axis_angle_to_matrix(v)
    back = matrix_to_axis_angle(r)
    # The rotation is recovered exactly; at pi the vector itself may flip sign.
    np.testing.assert_allclose(axis_angle_to_matrix(back).numpy(), r.numpy(), atol=1e-12)
    np.testing.assert_allclose(back[:-1].numpy(), v[:-1].numpy(), atol=1e-9)
    np.testing.assert_allclose(back.norm(dim=-1).numpy(), angles, atol=1e-9)


def test_axis_angle_of_a_half_turn_about_x():
    r = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    np.testing.assert_allclose(matrix_to_axis_angle(r).abs().numpy(), [math.pi, 0, 0], atol=1e-12)


def test_small_angles_keep_float32_precision():
    # 1 - cos(t) cancels in float32; the half-angle form does not.
    v = torch.tensor([[1e-3, -2e-3, 5e-4]], dtype=torch.float32)
    r = axis_angle_to_matrix(v)[0].double()
    exact = axis_angle_to_matrix(v.double())[0]
    assert (r - exact).abs().max() < 1e-7


def test_quaternions_match_scipy_and_round_trip(rng):
    v = _rotvecs(rng, 300)
    r = torch.from_numpy(Rotation.from_rotvec(v).as_matrix())
    q = matrix_to_quaternion_wxyz(r).numpy()
    expected = Rotation.from_rotvec(v).as_quat()[:, [3, 0, 1, 2]]  # scipy is xyzw
    expected *= np.sign(expected[:, :1])
    np.testing.assert_allclose(q, expected, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(
        quaternion_wxyz_to_matrix(torch.from_numpy(q)).numpy(), r.numpy(), atol=1e-12
    )


@pytest.mark.parametrize("axes", ORDERS)
def test_euler_angles_are_intrinsic_as_in_scipy_uppercase(axes, rng):
    a = rng.uniform(-1.5, 1.5, size=(200, 3))
    ours = euler_angles_to_matrix(torch.from_numpy(a), axes).numpy()
    np.testing.assert_allclose(ours, Rotation.from_euler(axes.upper(), a).as_matrix(), atol=1e-14)
    back = matrix_to_euler_angles(torch.from_numpy(ours), axes).numpy()
    np.testing.assert_allclose(back, a, atol=1e-12)


@pytest.mark.parametrize("axes", ORDERS)
def test_matrix_to_euler_recomposes_any_rotation(axes, rng):
    r = torch.from_numpy(Rotation.from_rotvec(_rotvecs(rng, 300)).as_matrix())
    angles = matrix_to_euler_angles(r, axes)
    assert angles[:, 1].abs().max() <= math.pi / 2 + 1e-12
    np.testing.assert_allclose(euler_angles_to_matrix(angles, axes).numpy(), r.numpy(), atol=1e-12)


def test_euler_at_gimbal_lock_still_recomposes():
    a = torch.tensor([[0.3, math.pi / 2, -0.4]], dtype=torch.float64)
    r = euler_angles_to_matrix(a, "xyz")
    np.testing.assert_allclose(
        euler_angles_to_matrix(matrix_to_euler_angles(r, "xyz"), "xyz").numpy(),
        r.numpy(),
        atol=1e-7,
    )


def test_rotation_about_axis():
    r = rotation_about_axis(torch.tensor([0.0, 0.0, 1.0]), torch.tensor(math.pi / 2))
    np.testing.assert_allclose((r @ torch.tensor([1.0, 0.0, 0.0])).numpy(), [0, 1, 0], atol=1e-6)


def test_bad_axes_are_refused():
    with pytest.raises(ValueError, match="three distinct letters"):
        euler_angles_to_matrix(torch.zeros(3), "xxz")


def test_gradients_at_the_identity_are_finite_and_exact():
    v = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    r = axis_angle_to_matrix(v)
    (grad,) = torch.autograd.grad(r[0, 1, 0] - r[0, 0, 1], v)
    # d/dw_z of (R10 - R01) at the identity is 2.
    np.testing.assert_allclose(grad.numpy(), [[0, 0, 2], [0, 0, 0]], atol=1e-12)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (v,))


def test_gradcheck_away_from_the_identity(rng):
    v = torch.from_numpy(_rotvecs(rng, 4, max_angle=3.0)).requires_grad_()
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (v,))
    r = torch.from_numpy(Rotation.from_rotvec(_rotvecs(rng, 3, 2.5)).as_matrix())
    w = torch.from_numpy(_rotvecs(rng, 3, 1.0)).requires_grad_()
    assert torch.autograd.gradcheck(
        lambda x: matrix_to_axis_angle(axis_angle_to_matrix(x) @ r), (w,)
    )
    a = torch.from_numpy(rng.uniform(-1, 1, size=(3, 3))).requires_grad_()
    assert torch.autograd.gradcheck(lambda x: euler_angles_to_matrix(x, "yxz"), (a,))


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)))
def test_property_axis_angle_round_trip(v):
    if np.linalg.norm(v) >= math.pi - 1e-6:
        v = v * (math.pi - 1e-3) / np.linalg.norm(v)
    t = torch.from_numpy(v)
    r = axis_angle_to_matrix(t)
    np.testing.assert_allclose((r.T @ r).numpy(), np.eye(3), atol=1e-12)
    assert abs(torch.linalg.det(r).item() - 1.0) < 1e-12
    np.testing.assert_allclose(matrix_to_axis_angle(r).numpy(), v, atol=1e-9)
