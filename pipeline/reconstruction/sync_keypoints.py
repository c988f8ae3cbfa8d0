"""Camera offsets from the 2D keypoints: the shift that makes the views agree geometrically.

A joint seen by two calibrated cameras at the same instant lies on its epipolar line in the
other view; a camera whose frames are shifted in time sees the moving hands elsewhere, off the
line. So for each camera the offset (frames) that minimises the epipolar distance of its
detections to the reference camera's, over the whole recording, is its offset on the common
timeline (the contract's convention: common frame ``f`` is frame ``f + offset_c`` of camera
``c``). It needs no audio, and it does not care what the music is; it is as precise as the hands
move fast (a tenth of a frame on the demo) and fails where they hardly move.

The search is coarse first (integer shifts over the whole range, on at most
:data:`COARSE_FRAMES` reference frames), then fine (tenths of a frame around the best, the
camera's detections interpolated linearly between its frames, on every frame), and the minimum
is refined by a parabola. Its confidence compares the best shift's error with the best one more
than :data:`EXCLUSION_FRAMES` away.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipeline.data.calibration import Calibration, Camera
from pipeline.data.keypoints2d import CameraKeypoints

__all__ = ["KeypointOffset", "keypoint_offset", "keypoint_offsets"]

#: Detections below this confidence take no part.
MIN_SCORE = 0.3
#: Epipolar distances are capped here (px at the image's width of 1920): an outlier or a swapped
#: hand counts as a miss, not as a large number.
CAP_PX = 20.0
#: The coarse search looks at this many reference frames at most (spread evenly).
COARSE_FRAMES = 300
#: The second-best shift is sought this far (frames) from the best at least.
EXCLUSION_FRAMES = 5
#: A shift needs this many joint pairs seen by both cameras to be rated.
MIN_PAIRS = 200
#: ... and at least this share of the joint pairs of the best-overlapping shift.
MIN_OVERLAP = 0.5
#: A trusted estimate: the best shift's error is below this share of the second best's ...
MAX_ERROR_RATIO = 0.7
#: ... and below this (px at 1920 width): the views agree at all.
MAX_ERROR_PX = 6.0


@dataclass(frozen=True)
class KeypointOffset:
    """What the keypoints say of one camera's offset.

    Attributes
    ----------
    offset_frames
        The offset (frames) with the least epipolar error; ``None`` when too few joints were
        seen by both cameras.
    error_px, second_px
        The mean capped epipolar distance (px, scaled to a 1920 px wide image) at that offset,
        and the least one more than :data:`EXCLUSION_FRAMES` away from it.
    pairs
        Joint detections paired between the two cameras at that offset.
    """

    offset_frames: float | None
    error_px: float
    second_px: float
    pairs: int

    @property
    def confidence(self) -> float:
        """In [0, 1]: ``1 - error / second`` (0 without an estimate)."""
        if self.offset_frames is None or not self.second_px > 0:
            return 0.0
        return float(np.clip(1.0 - self.error_px / self.second_px, 0.0, 1.0))

    @property
    def trusted(self) -> bool:
        return (
            self.offset_frames is not None
            and self.error_px <= MAX_ERROR_PX
            and self.error_px <= MAX_ERROR_RATIO * self.second_px
        )

    def problem(self) -> str:
        """Why the estimate is not trusted ('' when it is)."""
        if self.offset_frames is None:
            return f"too few joints seen by both cameras (fewer than {MIN_PAIRS})"
        if self.error_px > MAX_ERROR_PX:
            return (
                f"the views never agree (epipolar error {self.error_px:.1f} px at best, "
                f"{MAX_ERROR_PX:g} px at most)"
            )
        if self.error_px > MAX_ERROR_RATIO * self.second_px:
            return (
                f"another offset fits almost as well ({self.error_px:.1f} px against "
                f"{self.second_px:.1f} px)"
            )
        return ""


def keypoint_offsets(
    keypoints: Mapping[str, CameraKeypoints],
    calibration: Calibration,
    cameras: list[str] | tuple[str, ...],
    *,
    max_offset_frames: float,
) -> dict[str, KeypointOffset]:
    """Every non-reference camera's offset against ``cameras[0]`` from the keypoints.

    Parameters
    ----------
    keypoints
        Each camera's detections on its own frames (``(F_c, 2, 21, 2)`` px and scores).
    calibration
        The cameras (for the epipolar geometry).
    cameras
        The session's cameras, the reference first.
    max_offset_frames
        Offsets searched: ``-max .. max`` frames.
    """
    reference = cameras[0]
    ref_rays = _normalized(keypoints[reference], calibration[reference])
    return {
        name: keypoint_offset(
            ref_rays,
            _normalized(keypoints[name], calibration[name]),
            calibration[reference],
            calibration[name],
            max_offset_frames=max_offset_frames,
        )
        for name in cameras[1:]
        if name in keypoints
    }


def keypoint_offset(
    reference_xy: NDArray[np.float64],
    other_xy: NDArray[np.float64],
    reference: Camera,
    other: Camera,
    *,
    max_offset_frames: float,
) -> KeypointOffset:
    """One camera's offset against the reference from their undistorted detections.

    Parameters
    ----------
    reference_xy, other_xy
        ``(F_r, J, 2)`` and ``(F_c, J, 2)`` undistorted normalized coordinates of the same ``J``
        joints in each camera's own frames; NaN where not detected (or not confident).
    reference, other
        The two cameras.
    max_offset_frames
        Offsets searched (frames).
    """
    essential = _essential(reference, other)
    lines = _epipolar_lines(reference_xy, essential)  # (F_r, J, 3), in the other camera
    scale = 1920.0 / other.size[0] * float(other.matrix[0, 0])  # normalized units -> px at 1920
    span = int(np.ceil(max_offset_frames))
    shifts = np.arange(-span, span + 1)
    step = max(-(-len(lines) // COARSE_FRAMES), 1)
    coarse, counts = _errors(lines[::step], other_xy, shifts, step, scale)
    # Shifts that pair only a sliver of the recording would rate a few frames by chance.
    usable = (counts * step >= MIN_PAIRS) & (counts >= MIN_OVERLAP * counts.max())
    if not usable.any():
        return KeypointOffset(None, np.inf, np.inf, 0)
    coarse = np.where(usable, coarse, np.inf)
    best = int(shifts[np.argmin(coarse)])
    fine_shifts = best + np.arange(-15, 16) / 10.0
    fine, fine_counts = _errors(lines, other_xy, fine_shifts, 1, scale)
    i = int(np.argmin(fine))
    offset = float(fine_shifts[i] + 0.1 * _parabola(fine, i))
    far = np.abs(shifts - offset) > EXCLUSION_FRAMES
    second = float(coarse[far].min()) if far.any() else np.inf
    return KeypointOffset(offset, float(fine[i]), second, int(fine_counts[i]))


def _normalized(keypoints: CameraKeypoints, camera: Camera) -> NDArray[np.float64]:
    """``(F, 42, 2)`` undistorted normalized coordinates; NaN where not confidently detected."""
    xy = np.asarray(keypoints.xy, dtype=np.float64).reshape(len(keypoints.xy), -1, 2)
    score = np.asarray(keypoints.score, dtype=np.float64).reshape(len(keypoints.xy), -1)
    xy = np.where((score >= MIN_SCORE)[..., None], xy, np.nan)
    return camera.undistort_points(xy).astype(np.float32)


def _essential(reference: Camera, other: Camera) -> NDArray[np.float64]:
    """``(3, 3)`` E with ``x_other^T E x_ref = 0`` for normalized homogeneous points."""
    rotation = other.rotation_matrix @ reference.rotation_matrix.T
    translation = other.tvec - rotation @ reference.tvec
    tx, ty, tz = translation
    cross = np.array([[0.0, -tz, ty], [tz, 0.0, -tx], [-ty, tx, 0.0]])
    return cross @ rotation


def _epipolar_lines(xy: NDArray[np.float64], essential: NDArray[np.float64]) -> NDArray:
    """``(F, J, 3)`` lines ``(a, b, c)`` in the other view, scaled so that ``a^2 + b^2 = 1``."""
    homogeneous = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
    lines = homogeneous @ essential.T
    return (lines / np.hypot(lines[..., 0], lines[..., 1])[..., None]).astype(np.float32)


def _errors(
    lines: NDArray[np.float64],
    other_xy: NDArray[np.float64],
    shifts: NDArray,
    step: int,
    scale: float,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Mean capped distance (px) and pair count at each shift.

    ``lines[k]`` is reference frame ``k * step``; at shift ``s`` it pairs with the other
    camera's frame ``k * step + s``, interpolated linearly for a fractional ``s``. Shifts are
    evaluated :data:`_SHIFTS_PER_CHUNK` at a time, as whole-array expressions.
    """
    frames = np.arange(len(lines)) * step
    errors = np.full(len(shifts), np.inf)
    counts = np.zeros(len(shifts), np.int64)
    for start in range(0, len(shifts), _SHIFTS_PER_CHUNK):
        chunk = np.asarray(shifts[start : start + _SHIFTS_PER_CHUNK], dtype=np.float64)
        points = _sample(other_xy, frames[None, :] + chunk[:, None])  # (s, n, J, 2)
        distance = (
            np.abs(lines[..., 0] * points[..., 0] + lines[..., 1] * points[..., 1] + lines[..., 2])
            * scale
        )
        valid = np.isfinite(distance)
        total = np.where(valid, np.minimum(distance, CAP_PX), 0.0).sum(axis=(1, 2))
        count = valid.sum(axis=(1, 2))
        counts[start : start + len(chunk)] = count
        errors[start : start + len(chunk)] = np.where(
            count > 0, total / np.maximum(count, 1), np.inf
        )
    return errors, counts


_SHIFTS_PER_CHUNK = 32


def _sample(xy: NDArray[np.float64], at: NDArray[np.float64]) -> NDArray[np.float64]:
    """``xy`` (``(F, J, 2)``) at fractional frames ``at`` (any shape): linear between the two
    neighbouring frames; NaN outside the recording or where a neighbour that counts is NaN."""
    lower = np.floor(at).astype(np.int64)
    last = len(xy) - 1
    if np.all(lower == at):  # whole frames: a gather, no interpolation
        inside = (lower >= 0) & (lower <= last)
        return np.where(inside[..., None, None], xy[np.clip(lower, 0, last)], np.nan)
    weight = (at - lower)[..., None, None]
    inside = (lower >= 0) & ((lower < last) | ((lower == last) & (weight[..., 0, 0] == 0)))
    low = xy[np.clip(lower, 0, last)]
    high = xy[np.clip(lower + 1, 0, last)]
    out = np.where(weight == 0, low, (1 - weight) * low + weight * high)
    return np.where(inside[..., None, None], out, np.nan)


def _parabola(values: NDArray[np.float64], i: int) -> float:
    """Vertex offset in (-0.5, 0.5) of the parabola through ``values[i-1 : i+2]`` (a minimum)."""
    if i == 0 or i == len(values) - 1 or not np.all(np.isfinite(values[i - 1 : i + 2])):
        return 0.0
    left, centre, right = values[i - 1], values[i], values[i + 1]
    curvature = left - 2 * centre + right
    if curvature <= 0:
        return 0.0
    return float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5))
