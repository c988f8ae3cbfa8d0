"""Cameras placed as in the paper's capture: around and above the keyboard, seeing both hands.

The paper's studio (Fig. 3) has five GoPros around a grand piano. Here the default rig is one
camera high behind the player's head, two at the front corners, and two over the piano's body
looking back at the hands; with another count the cameras spread over the same arc. Each aims at
the middle of the playing area and stands as far from it as its lens needs to see the whole area
the hands cover; intrinsics are a lens of about 60 degrees horizontally with mild barrel
distortion, all jittered a little by the seed.
"""

from __future__ import annotations

import numpy as np

from pipeline.data.calibration import Calibration, Camera, intrinsic_matrix, look_at

# Directions from the playing area to the cameras of the five-camera rig, in the piano frame
# (x along the keys, y from the keys' front edge toward the fallboard, z up).
_RIG_5 = np.array(
    [
        [0.00, -0.60, 0.80],  # above and behind the player's head
        [-0.62, -0.55, 0.56],  # front left
        [0.62, -0.55, 0.56],  # front right
        [-0.45, 0.55, 0.70],  # over the piano, left, looking back at the hands
        [0.45, 0.55, 0.70],  # over the piano, right
    ]
)
_AIM_Y, _AIM_Z = 0.05, 0.03
HORIZONTAL_FOV_DEG = 60.0


def camera_names(count: int) -> list[str]:
    """``cam0`` .. ``cam{count-1}``."""
    return [f"cam{i}" for i in range(count)]


def rig_directions(count: int) -> np.ndarray:
    """(count, 3) unit directions from the playing area to each camera."""
    if count < 2:
        raise ValueError("a capture needs at least two cameras")
    if count == 5:
        directions = _RIG_5.copy()
    else:
        # An arc from front left over the player to front right, then over the piano.
        angles = np.linspace(-np.pi * 0.85, np.pi * 0.85, count)
        directions = np.stack(
            [0.75 * np.sin(angles), -0.6 * np.cos(angles), 0.55 + 0.25 * np.abs(np.cos(angles))],
            axis=-1,
        )
    return directions / np.linalg.norm(directions, axis=-1, keepdims=True)


def synthetic_calibration(
    count: int, size: tuple[int, int], seed: int, *, focus_x: float = 0.0, span_m: float = 0.9
) -> Calibration:
    """A calibrated rig of ``count`` cameras for images of ``size`` (width, height) pixels.

    The cameras aim at ``focus_x`` (the middle of the hands' range, metres along the keys) and
    stand far enough to see ``span_m`` of keyboard across the image.
    """
    rng = np.random.default_rng(seed)
    width, height = size
    distance = 0.6 * span_m / np.tan(np.radians(HORIZONTAL_FOV_DEG) / 2) + 0.1
    target = np.array([focus_x, _AIM_Y, _AIM_Z])
    cameras = []
    for name, direction in zip(camera_names(count), rig_directions(count), strict=True):
        centre = target + direction * distance + rng.normal(0.0, 0.02, 3)
        aim = target + rng.normal(0.0, 0.015, 3)
        rvec, tvec = look_at(centre, aim)
        cameras.append(
            Camera(
                name=name,
                size=(width, height),
                matrix=_intrinsics(width, height, rng),
                distortions=_mild_distortion(rng),
                rvec=rvec,
                tvec=tvec,
            )
        )
    return Calibration(tuple(cameras))


def _intrinsics(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    focal = (width / 2) / np.tan(np.radians(HORIZONTAL_FOV_DEG) / 2)
    focal *= 1.0 + rng.normal(0.0, 0.02)
    cx = width / 2 + rng.normal(0.0, 0.004 * width)
    cy = height / 2 + rng.normal(0.0, 0.004 * height)
    return intrinsic_matrix(focal, focal * (1.0 + rng.normal(0.0, 0.001)), cx, cy)


def _mild_distortion(rng: np.random.Generator) -> np.ndarray:
    k1 = rng.uniform(-0.06, -0.02)
    k2 = rng.uniform(0.0, 0.02)
    p1, p2 = rng.normal(0.0, 3e-4, 2)
    return np.array([k1, k2, p1, p2, 0.0])
