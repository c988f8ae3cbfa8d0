"""Batched rotation conversions in torch.

Every function takes arbitrary leading batch dimensions: ``(..., 3)`` rotation vectors,
``(..., 3, 3)`` matrices, ``(..., 4)`` quaternions. Names say what converts to what, and
quaternions carry their component order in the name (``wxyz``, MuJoCo's order).

Conventions
-----------
- A rotation matrix ``R`` rotates column vectors: ``v' = R @ v``.
- An axis-angle (Rodrigues) vector is ``angle * unit_axis``, angle in radians, right-hand rule.
- Euler angles are *intrinsic*: ``euler_angles_to_matrix(a, "xyz")`` is
  ``Rx(a[0]) @ Ry(a[1]) @ Rz(a[2])``; each later rotation turns about an axis that the earlier
  ones have already moved. This is the order of hinge joints listed one after the other in a
  MuJoCo body.

Every function is differentiable, with finite gradients at the identity (the small-angle
branches use Taylor series rather than dividing by a vanishing angle).
"""

from __future__ import annotations

import torch

__all__ = [
    "axis_angle_to_matrix",
    "euler_angles_to_matrix",
    "matrix_to_axis_angle",
    "matrix_to_euler_angles",
    "matrix_to_quaternion_wxyz",
    "quaternion_wxyz_to_matrix",
    "rotation_about_axis",
]

# Below this |x| the sinc is taken from its Taylor series; the series' first neglected term
# (x**6 / 5040) is then under 1e-15, so both branches agree to double precision.
_SMALL = 1e-2

_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def _sinc(x: torch.Tensor) -> torch.Tensor:
    """``sin(x) / x`` with a smooth value and gradient at 0."""
    small = x.abs() < _SMALL
    x_safe = torch.where(small, torch.ones_like(x), x)
    x2 = x * x
    series = 1.0 - x2 / 6.0 + x2 * x2 / 120.0
    return torch.where(small, series, torch.sin(x_safe) / x_safe)


def _sinc_of_sqrt(t2: torch.Tensor) -> torch.Tensor:
    """``sin(t) / t`` for ``t = sqrt(t2)``, smooth in ``t2`` (no sqrt of 0 in the gradient)."""
    small = t2 < _SMALL * _SMALL
    t2_safe = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2_safe)
    series = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
    return torch.where(small, series, torch.sin(t) / t)


def _skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrices ``[v]x``, ``(..., 3) -> (..., 3, 3)``."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack((zero, -z, y, z, zero, -x, -y, x, zero), dim=-1).reshape(*v.shape[:-1], 3, 3)


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula.

    Parameters
    ----------
    axis_angle
        ``(..., 3)`` rotation vectors, radians.

    Returns
    -------
    torch.Tensor
        ``(..., 3, 3)`` rotation matrices.
    """
    theta2 = (axis_angle * axis_angle).sum(-1)
    # R = I + A [w]x + B [w]x^2 with A = sin(t)/t and B = (1 - cos t)/t^2 = sinc(t/2)^2 / 2.
    # Writing B through the half-angle sinc avoids the cancellation in 1 - cos t for small t,
    # which would cost float32 three significant digits at t = 0.01.
    a = _sinc_of_sqrt(theta2)
    half = _sinc_of_sqrt(theta2 / 4.0)
    b = 0.5 * half * half
    k = _skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def rotation_about_axis(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotations by ``angle`` about the unit vectors ``axis``.

    Parameters
    ----------
    axis
        ``(..., 3)`` unit vectors (not normalised here).
    angle
        ``(...)`` radians, broadcast against ``axis[..., 0]``.

    Returns
    -------
    torch.Tensor
        ``(..., 3, 3)`` rotation matrices.
    """
    return axis_angle_to_matrix(axis * angle[..., None])


def matrix_to_quaternion_wxyz(matrix: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(w, x, y, z)`` with ``w >= 0`` from rotation matrices.

    Parameters
    ----------
    matrix
        ``(..., 3, 3)`` rotation matrices.

    Returns
    -------
    torch.Tensor
        ``(..., 4)`` quaternions, scalar first.
    """
    m = matrix
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # Four estimates, each exact but well conditioned only where its leading component is
    # large (Shepperd's method); pick per rotation the one with the largest leading component.
    four_sq = torch.stack(
        (
            1.0 + m00 + m11 + m22,
            1.0 + m00 - m11 - m22,
            1.0 - m00 + m11 - m22,
            1.0 - m00 - m11 + m22,
        ),
        dim=-1,
    )
    lead = torch.sqrt(torch.clamp(four_sq, min=1e-12))
    candidates = torch.stack(
        (
            torch.stack((lead[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01), dim=-1),
            torch.stack((m21 - m12, lead[..., 1] ** 2, m10 + m01, m02 + m20), dim=-1),
            torch.stack((m02 - m20, m10 + m01, lead[..., 2] ** 2, m12 + m21), dim=-1),
            torch.stack((m10 - m01, m20 + m02, m21 + m12, lead[..., 3] ** 2), dim=-1),
        ),
        dim=-2,
    ) / (2.0 * lead[..., :, None])
    best = four_sq.argmax(dim=-1)
    index = best[..., None, None].expand(*best.shape, 1, 4)
    quat = torch.gather(candidates, -2, index).squeeze(-2)
    quat = quat / torch.linalg.vector_norm(quat, dim=-1, keepdim=True)
    return torch.where(quat[..., :1] < 0, -quat, quat)


def quaternion_wxyz_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from quaternions ``(w, x, y, z)`` (normalised here).

    Parameters
    ----------
    quaternion
        ``(..., 4)`` quaternions, scalar first, any non-zero norm.

    Returns
    -------
    torch.Tensor
        ``(..., 3, 3)`` rotation matrices.
    """
    q = quaternion / torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        (
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """Rotation vectors with angle in ``[0, pi]`` from rotation matrices.

    Goes through the quaternion, which stays accurate near 0 and near pi (where the usual
    ``acos((trace - 1) / 2)`` loses the axis).

    Parameters
    ----------
    matrix
        ``(..., 3, 3)`` rotation matrices.

    Returns
    -------
    torch.Tensor
        ``(..., 3)`` rotation vectors, radians.
    """
    q = matrix_to_quaternion_wxyz(matrix)
    w, v = q[..., 0], q[..., 1:]
    s2 = (v * v).sum(-1)
    # angle / |v| = 2 atan2(|v|, w) / |v|; for small |v| (w close to 1) its series in |v|^2.
    small = s2 < _SMALL * _SMALL
    s_safe = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    exact = 2.0 * torch.atan2(s_safe, w) / s_safe
    series = 2.0 / w * (1.0 - s2 / (3.0 * w * w))
    return v * torch.where(small, series, exact)[..., None]


def _parse_axes(axes: str) -> tuple[int, int, int]:
    """``"xyz"`` -> ``(0, 1, 2)``; only Tait-Bryan orders (three distinct axes)."""
    if len(axes) != 3 or sorted(axes.lower()) != ["x", "y", "z"]:
        raise ValueError(f"axes must be three distinct letters of 'xyz', got {axes!r}")
    i, j, k = (_AXIS_INDEX[c] for c in axes.lower())
    return i, j, k


def _basic_rotation(axis: int, angle: torch.Tensor) -> torch.Tensor:
    """Rotation about coordinate axis 0, 1 or 2, ``(...) -> (..., 3, 3)``."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == 0:
        rows = (one, zero, zero, zero, c, -s, zero, s, c)
    elif axis == 1:
        rows = (c, zero, s, zero, one, zero, -s, zero, c)
    else:
        rows = (c, -s, zero, s, c, zero, zero, zero, one)
    return torch.stack(rows, dim=-1).reshape(*angle.shape, 3, 3)


def euler_angles_to_matrix(angles: torch.Tensor, axes: str = "xyz") -> torch.Tensor:
    """Intrinsic Euler (Tait-Bryan) angles to rotation matrices.

    Parameters
    ----------
    angles
        ``(..., 3)`` radians, one per letter of ``axes``.
    axes
        Three distinct letters, e.g. ``"xyz"``: the result is
        ``R_axes[0](angles[..., 0]) @ R_axes[1](angles[..., 1]) @ R_axes[2](angles[..., 2])``.

    Returns
    -------
    torch.Tensor
        ``(..., 3, 3)`` rotation matrices.
    """
    i, j, k = _parse_axes(axes)
    return (
        _basic_rotation(i, angles[..., 0])
        @ _basic_rotation(j, angles[..., 1])
        @ _basic_rotation(k, angles[..., 2])
    )


def matrix_to_euler_angles(matrix: torch.Tensor, axes: str = "xyz") -> torch.Tensor:
    """Inverse of :func:`euler_angles_to_matrix`.

    Parameters
    ----------
    matrix
        ``(..., 3, 3)`` rotation matrices.
    axes
        Three distinct letters, as in :func:`euler_angles_to_matrix`.

    Returns
    -------
    torch.Tensor
        ``(..., 3)`` radians: the first and last in ``(-pi, pi]``, the middle in
        ``[-pi/2, pi/2]``. At the middle angle's singularity (+-pi/2, gimbal lock) only the
        sum or difference of the outer two is determined; the split returned there is arbitrary.
    """
    i, j, k = _parse_axes(axes)
    # +1 for cyclic orders (xyz, yzx, zxy), -1 for the others.
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    r = matrix
    middle = torch.atan2(sign * r[..., i, k], torch.sqrt(r[..., i, i] ** 2 + r[..., i, j] ** 2))
    first = torch.atan2(-sign * r[..., j, k], r[..., k, k])
    last = torch.atan2(-sign * r[..., i, j], r[..., i, i])
    return torch.stack((first, middle, last), dim=-1)
