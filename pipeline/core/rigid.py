"""Rigid transforms as 4x4 matrices: ``[[R, t], [0, 0, 0, 1]]`` maps ``x`` to ``R @ x + t``.

The session's ``piano_pose`` (world to piano) and the piano registration use them. Points are
``(..., 3)`` arrays in metres; a transform's rotation is proper (``det R = +1``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "RIGID_TOLERANCE",
    "apply_rigid",
    "fit_rigid",
    "invert_rigid",
    "rigid_from",
    "rigid_problem",
    "rotation_angle_deg",
]

#: How far from orthonormal (max |R^T R - I|) and from ``[0, 0, 0, 1]`` a rigid matrix may be.
RIGID_TOLERANCE = 1e-6


def rigid_from(rotation: ArrayLike, translation: ArrayLike) -> NDArray[np.float64]:
    """``(4, 4)`` from a ``(3, 3)`` rotation and a ``(3,)`` translation."""
    matrix = np.eye(4)
    matrix[:3, :3] = np.asarray(rotation, dtype=np.float64)
    matrix[:3, 3] = np.asarray(translation, dtype=np.float64)
    return matrix


def apply_rigid(matrix: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """``(..., 3)`` points moved by the ``(4, 4)`` transform (NaN stays NaN)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def invert_rigid(matrix: ArrayLike) -> NDArray[np.float64]:
    """The inverse ``(4, 4)``: ``[[R^T, -R^T t], [0, 1]]``."""
    matrix = np.asarray(matrix, dtype=np.float64)
    rotation = matrix[:3, :3].T
    return rigid_from(rotation, -rotation @ matrix[:3, 3])


def rotation_angle_deg(matrix: ArrayLike) -> float:
    """The angle (degrees) of the transform's rotation, in [0, 180]."""
    rotation = np.asarray(matrix, dtype=np.float64)[:3, :3]
    cosine = (np.trace(rotation) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(cosine, -1.0, 1.0))))


def rigid_problem(value: object) -> str | None:
    """Why ``value`` is not a 4x4 rigid transform (``None`` when it is one)."""
    try:
        matrix = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return "must be a 4x4 matrix of numbers"
    if matrix.shape != (4, 4):
        return f"must be a 4x4 matrix (got shape {matrix.shape})"
    if not np.isfinite(matrix).all():
        return "must hold finite numbers"
    if np.abs(matrix[3] - [0.0, 0.0, 0.0, 1.0]).max() > RIGID_TOLERANCE:
        return "must end with the row [0, 0, 0, 1]"
    rotation = matrix[:3, :3]
    if np.abs(rotation.T @ rotation - np.eye(3)).max() > RIGID_TOLERANCE:
        return "must have an orthonormal rotation (no scale, no shear)"
    if np.linalg.det(rotation) < 0:
        return "must be a proper rotation (it mirrors the world)"
    return None


def fit_rigid(
    source: ArrayLike, target: ArrayLike, weights: ArrayLike | None = None
) -> NDArray[np.float64]:
    """The rigid transform that maps ``source`` onto ``target`` in least squares (Kabsch).

    Parameters
    ----------
    source, target
        ``(N, 3)`` corresponding points, N >= 3 and not all on one line, metres.
    weights
        ``(N,)`` non-negative weight of each pair; ``None``: all 1.

    Returns
    -------
    ``(4, 4)`` minimising ``sum w_i |R source_i + t - target_i|^2`` with ``det R = +1``.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    source_mean = w @ source
    target_mean = w @ target
    covariance = (source - source_mean).T @ ((target - target_mean) * w[:, None])
    u, _, vt = np.linalg.svd(covariance)
    # The sign fix keeps the rotation proper where the best orthogonal map would be a mirror.
    sign = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rotation = vt.T @ np.diag([1.0, 1.0, sign]) @ u.T
    return rigid_from(rotation, target_mean - rotation @ source_mean)
