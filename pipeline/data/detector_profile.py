"""How a 2D hand detector errs, as measured against the truth: a detector profile.

A profile says where a detector puts each landmark relative to the hand model's joint (a 3D
offset in the joint's own anatomical frame, :func:`joint_frames`), how its 2D error spreads around
that biased place (per joint and per view angle: a Gaussian core with a heavy tail, plus a shift
shared by the hand's joints and correlated over frames), and how often, for how long, it swaps,
misses or doubles a whole hand. The synthetic generator draws detections from it
(:mod:`pipeline.synthetic.realistic_detections`); the reconstruction may use it to undo the bias
and weigh the joints. ``scripts/calibrate_detector_profile.py`` measures one from renders with a
known truth; docs/synthetic.md, "Detections", gives the built-in profile's figures.

The view angle of a hand in a camera is the angle between the direction from the hand's wrist to
the camera's centre and the hand's dorsal normal: 0 when the camera looks straight at the back of
the hand, pi/2 edge-on, beyond pi/2 the palm side.

File layout (JSON, ``"format": "furelise-detector-profile"``, ``"version": 1``); B is the number
of view-angle bins, pixel figures are at :data:`REFERENCE_WIDTH_PX` image width::

    detector               str
    view_angle_edges_rad   (B + 1,) increasing bin edges, the first 0 and the last pi
    offset_m               (2, 21, 3) metres, (along, thumbward, dorsal) in the joint's frame
    sigma_px               (B, 21) the core's standard deviation per image axis
    tail_share             (B, 21) share of the detections drawn from the tail
    tail_scale             (B, 21) the tail's standard deviation over the core's
    joint_noise_frames     frames, the correlation time of a joint's core error (AR(1))
    hand_shift_px          (B,) standard deviation per image axis of the hand's shared shift
    hand_shift_frames      frames, the correlation time of that shift (AR(1))
    events                 {"swap" | "miss" | "double": {"enter": (B,), "mean_run_frames": x,
                            "share": (B,)}}
    score_levels           (Q,) cumulative probabilities, 0 to 1
    score_quantiles        {"correct": (Q,), "wrong": (Q,)} hand scores at those levels
    measured_on            free-form provenance (sessions, commit, counts)
    pressing_offset_m      optional (2, 5, 3) metres: the fingertips' offsets while they press
                           a key (the tip then hides in the key's gap and the detector puts it
                           higher, back along the finger); absent: ``offset_m``'s
    pressing_reach_m       optional metres: the 90th percentile of a pressing fingertip's
                           distance from where its pressing offset puts it; absent: unknown
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core import json_limits
from pipeline.core.atomic import atomic_write_text
from pipeline.core.errors import InputError
from pipeline.core.skeleton import FINGERTIPS, HANDS, JOINTS, PARENTS, SIDES

FORMAT = "furelise-detector-profile"
VERSION = 1
#: The image width that the profile's pixel figures refer to; scale by ``width / 1920``.
REFERENCE_WIDTH_PX = 1920.0
#: The whole-hand events a profile models, each a two-state Markov chain over frames.
EVENTS: tuple[str, ...] = ("swap", "miss", "double")
#: The built-in detector's profile, measured on renders (docs/synthetic.md, "Detections").
BUILTIN_PROFILE = (
    Path(__file__).resolve().parents[2] / "resources" / "detector_profiles" / "mediapipe_hands.json"
)
#: The joints whose frame is the palm's: the wrist and the five finger bases.
PALM_FRAME_JOINTS: tuple[int, ...] = (0, 1, 5, 9, 13, 17)


# ----------------------------------------------------------------------------------------------
# Anatomical frames


def joint_frames(joints: NDArray[np.floating], sides: Sequence[str] = SIDES) -> NDArray[np.float64]:
    """Each joint's anatomical frame: columns (along, thumbward, dorsal).

    The wrist and the finger bases take the palm's frame: along = unit(X9 - X0) (wrist to middle
    knuckle), thumbward = unit(X5 - X17) made orthogonal to it, dorsal = s (along x thumbward)
    with s = +1 for a right hand and -1 for a left one, so that dorsal points out of the back of
    either hand and a component means the same in both. Every other joint j with parent p:
    along = unit(X_j - X_p), thumbward = the palm's thumbward made orthogonal to along (a finger
    flexes about it, so it stays well defined however far the finger curls: a fingertip
    pointing straight down has no "dorsal" to take from the palm), dorsal = s (along x
    thumbward).

    Parameters
    ----------
    joints
        ``(..., H, 21, 3)`` metres, the hand axis named by ``sides``.
    sides
        The side of each of the H hands, ``"left"`` or ``"right"``.

    Returns
    -------
    ``(..., H, 21, 3, 3)``: orthonormal matrices whose columns are the frame's axes in the
    joints' coordinates; their determinant is s (a right hand's frames are rotations, a left
    hand's their mirror images). NaN where a joint the frame needs is NaN or two coincide.
    """
    x = np.asarray(joints, dtype=np.float64)
    if x.ndim < 3 or x.shape[-2:] != (JOINTS, 3) or x.shape[-3] != len(sides):
        raise ValueError(f"joints must be (..., {len(sides)}, {JOINTS}, 3), got {x.shape}")
    s = np.array([_side_sign(side) for side in sides], dtype=np.float64)[:, None]  # (H, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        along_palm = _unit(x[..., 9, :] - x[..., 0, :])  # (..., H, 3)
        thumbward_palm = _orthogonal_unit(x[..., 5, :] - x[..., 17, :], along_palm)
        dorsal_palm = s * np.cross(along_palm, thumbward_palm)
        parents = np.array(PARENTS[1:])
        along = _unit(x[..., 1:, :] - x[..., parents, :])  # (..., H, 20, 3)
        lateral = np.broadcast_to(thumbward_palm[..., None, :], along.shape)
        thumbward = _orthogonal_unit(lateral, along)
        dorsal = s[..., None] * np.cross(along, thumbward)
    frames = np.stack([along, thumbward, dorsal], axis=-1)  # (..., H, 20, 3, 3)
    palm = np.stack([along_palm, thumbward_palm, dorsal_palm], axis=-1)[..., None, :, :]
    frames = np.concatenate([np.broadcast_to(palm, (*palm.shape[:-3], 1, 3, 3)), frames], axis=-3)
    # The finger bases sit on the palm: their own bone (from the wrist) is not their frame.
    frames[..., PALM_FRAME_JOINTS, :, :] = palm
    # A frame with one undefined axis is undefined: no half frames for callers to trip on.
    frames[np.isnan(frames).any(axis=(-2, -1))] = np.nan
    return frames


def dorsal_normals(
    joints: NDArray[np.floating], sides: Sequence[str] = SIDES
) -> NDArray[np.float64]:
    """``(..., H, 3)`` unit normals out of the back of each hand (the palm frame's dorsal axis)."""
    return joint_frames(joints, sides)[..., 0, :, 2]


def view_angles(
    joints: NDArray[np.floating], camera_centre: NDArray[np.floating], sides: Sequence[str] = SIDES
) -> NDArray[np.float64]:
    """``(..., H)`` radians between each wrist's direction to the camera and its dorsal normal.

    ``joints`` ``(..., H, 21, 3)`` and ``camera_centre`` ``(3,)`` in metres, one frame of
    reference. NaN where the hand's palm frame is.
    """
    x = np.asarray(joints, dtype=np.float64)
    normal = dorsal_normals(x, sides)
    with np.errstate(invalid="ignore", divide="ignore"):
        towards = _unit(np.asarray(camera_centre, dtype=np.float64) - x[..., 0, :])
        cosine = np.clip(np.sum(towards * normal, axis=-1), -1.0, 1.0)
    return np.arccos(cosine)


def _side_sign(side: str) -> float:
    if side not in SIDES:
        raise ValueError(f"a side is 'left' or 'right', got {side!r}")
    return 1.0 if side == "right" else -1.0


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v / |v|`` along the last axis; NaN for a zero or NaN vector (callers silence warnings)."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(norm > 1e-12, norm, np.nan)


def _orthogonal_unit(v: NDArray[np.float64], axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """The unit part of ``v`` orthogonal to the unit vector ``axis``."""
    return _unit(v - np.sum(v * axis, axis=-1, keepdims=True) * axis)


# ----------------------------------------------------------------------------------------------
# The profile


@dataclass(frozen=True)
class EventChain:
    """A whole-hand event as a two-state Markov chain over a camera's frames.

    Attributes
    ----------
    enter
        ``(B,)`` probability per frame that a hand not in the event enters it, by the hand's
        view-angle bin in that frame.
    mean_run_frames
        Mean length of a run in the event, frames: a hand in it leaves with probability
        ``1 / mean_run_frames`` per frame.
    share
        ``(B,)`` share of the hand-frames found in the event where it was measured.
    """

    enter: NDArray[np.float64]
    mean_run_frames: float
    share: NDArray[np.float64]

    @property
    def leave(self) -> float:
        """Probability per frame that a hand in the event leaves it."""
        return 1.0 / max(self.mean_run_frames, 1.0)


@dataclass(frozen=True)
class DetectorProfile:
    """A detector's measured errors (module docstring for the figures' meaning and units).

    Attributes
    ----------
    detector
        The detector measured, such as ``"mediapipe_hands"``.
    view_angle_edges_rad
        ``(B + 1,)`` the view-angle bins' edges, radians, from 0 to pi.
    offset_m
        ``(2, 21, 3)`` metres: the landmark's mean place in its joint's frame,
        ``landmark = joint + R_j @ offset_j`` with ``R_j`` from :func:`joint_frames`.
    sigma_px, tail_share, tail_scale
        ``(B, 21)`` the 2D error around the biased landmark's projection, after the hand's shift:
        with probability ``1 - tail_share`` a Gaussian of ``sigma_px`` per axis, else one of
        ``sigma_px * tail_scale``. Pixels at 1920 px width; both hands pooled.
    joint_noise_frames
        Correlation time (frames) of a joint's core error.
    hand_shift_px
        ``(B,)`` standard deviation per axis of the shift that all of a hand's landmarks share.
    hand_shift_frames
        Correlation time (frames) of that shift.
    events
        ``"swap"`` (the hand given the other hand's label), ``"miss"`` (not detected),
        ``"double"`` (its detection under both labels, the other hand then missing).
    score_levels, score_quantiles
        ``(Q,)`` cumulative probabilities and the hand scores at them, for correctly labelled
        hands (``"correct"``) and swapped or doubled ones (``"wrong"``).
    measured_on
        Where the figures come from: sessions, commit, counts.
    pressing_offset_m
        ``(2, 5, 3)`` metres, the fingertips' landmark offsets while they press a key, in their
        frames; ``None``: not measured.
    pressing_reach_m
        Metres: the 90th percentile of a pressing fingertip's distance from where its pressing
        offset puts it (the MIDI-based IK may move a fingertip that far); ``None``: unknown.
    """

    detector: str
    view_angle_edges_rad: NDArray[np.float64]
    offset_m: NDArray[np.float64]
    sigma_px: NDArray[np.float64]
    tail_share: NDArray[np.float64]
    tail_scale: NDArray[np.float64]
    joint_noise_frames: float
    hand_shift_px: NDArray[np.float64]
    hand_shift_frames: float
    events: dict[str, EventChain]
    score_levels: NDArray[np.float64]
    score_quantiles: dict[str, NDArray[np.float64]]
    measured_on: dict[str, Any] = field(default_factory=dict)
    pressing_offset_m: NDArray[np.float64] | None = None
    pressing_reach_m: float | None = None

    @property
    def pressing_offsets(self) -> NDArray[np.float64]:
        """``(2, 5, 3)`` the fingertips' offsets while pressing (``offset_m``'s where not
        measured)."""
        if self.pressing_offset_m is not None:
            return self.pressing_offset_m
        return self.offset_m[:, list(FINGERTIPS)]

    @property
    def bins(self) -> int:
        """The number of view-angle bins, B."""
        return len(self.view_angle_edges_rad) - 1

    def angle_bin(self, angle_rad: NDArray[np.floating]) -> NDArray[np.int64]:
        """Bin index of each view angle (radians); NaN goes to the last (worst) bin."""
        angle = np.nan_to_num(np.asarray(angle_rad, dtype=np.float64), nan=math.pi)
        inner = self.view_angle_edges_rad[1:-1]
        return np.searchsorted(inner, angle, side="right").astype(np.int64)

    def landmarks(
        self, joints: NDArray[np.floating], sides: Sequence[str] = SIDES
    ) -> NDArray[np.float64]:
        """``(..., 2, 21, 3)`` metres: where the detector puts the landmarks of ``joints``."""
        frames = joint_frames(joints, sides)
        hands = [SIDES.index(side) for side in sides]
        offset = self.offset_m[hands]  # (H, 21, 3)
        return np.asarray(joints, dtype=np.float64) + np.einsum("...ab,...b->...a", frames, offset)

    def check(self, path: str | os.PathLike[str] | None = None) -> None:
        """Raise :class:`InputError` (naming ``path``) for figures no detector could have."""
        for problem in _problems(self):
            raise InputError(path, f"not a usable detector profile: {problem}")


def _problems(p: DetectorProfile) -> list[str]:
    b = p.bins
    edges = p.view_angle_edges_rad
    shapes = {
        "offset_m": (p.offset_m, (HANDS, JOINTS, 3)),
        "sigma_px": (p.sigma_px, (b, JOINTS)),
        "tail_share": (p.tail_share, (b, JOINTS)),
        "tail_scale": (p.tail_scale, (b, JOINTS)),
        "hand_shift_px": (p.hand_shift_px, (b,)),
        "pressing_offset_m": (p.pressing_offsets, (HANDS, len(FINGERTIPS), 3)),
    }
    problems = [
        f"{name} has shape {value.shape}, expected {shape}"
        for name, (value, shape) in shapes.items()
        if value.shape != shape
    ]
    if problems:
        return problems
    checks = [
        (b >= 1 and edges[0] == 0.0 and abs(edges[-1] - math.pi) < 1e-6, "bin edges 0 .. pi"),
        (bool(np.all(np.diff(edges) > 0)), "increasing view_angle_edges_rad"),
        (bool(np.all(np.abs(p.offset_m) < 0.1)), "offsets under 0.1 m"),
        (bool(np.all(np.abs(p.pressing_offsets) < 0.1)), "pressing offsets under 0.1 m"),
        (p.pressing_reach_m is None or 0 < p.pressing_reach_m < 0.2, "pressing reach 0-0.2 m"),
        (bool(np.all(p.sigma_px > 0)), "positive sigma_px"),
        (bool(np.all((p.tail_share >= 0) & (p.tail_share <= 1))), "tail_share in [0, 1]"),
        (bool(np.all(p.tail_scale >= 1)), "tail_scale of at least 1"),
        (bool(np.all(p.hand_shift_px >= 0)), "hand_shift_px not negative"),
        (p.joint_noise_frames >= 0 and p.hand_shift_frames >= 0, "correlation times >= 0"),
        (set(p.events) == set(EVENTS), f"events {', '.join(EVENTS)}"),
        (set(p.score_quantiles) == {"correct", "wrong"}, "score_quantiles correct and wrong"),
    ]
    problems = [f"expected {what}" for ok, what in checks if not ok]
    for name, chain in p.events.items():
        if chain.enter.shape != (b,) or chain.share.shape != (b,):
            problems.append(f"events.{name} needs {b} values per bin")
        elif not (np.all((chain.enter >= 0) & (chain.enter <= 1)) and chain.mean_run_frames >= 1):
            problems.append(f"events.{name}: enter in [0, 1] and mean_run_frames >= 1")
    levels = p.score_levels
    if len(levels) < 2 or levels[0] != 0 or levels[-1] != 1 or np.any(np.diff(levels) <= 0):
        problems.append("score_levels increasing from 0 to 1")
    for name, values in p.score_quantiles.items():
        if values.shape != levels.shape or np.any(np.diff(values) < 0):
            problems.append(f"score_quantiles.{name}: one non-decreasing value per level")
        elif values[0] < 0 or values[-1] > 1:
            problems.append(f"score_quantiles.{name} within [0, 1]")
    return problems


def builtin_profile() -> DetectorProfile:
    """The built-in detector's (MediaPipe Hands') profile, measured on renders."""
    return read_profile(BUILTIN_PROFILE)


def read_profile(path: str | os.PathLike[str]) -> DetectorProfile:
    """Read a detector profile; a file that is not one is an :class:`InputError` naming it."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(path, f"cannot read the detector profile: {error}") from None
    data = json_limits.loads(text, path)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(path, f"not a detector profile (expected format {FORMAT!r})")
    if data.get("version") != VERSION:
        raise InputError(path, f"detector profile version {data.get('version')!r} is not known")
    try:
        profile = _from_dict(data)
    except (KeyError, TypeError, ValueError) as error:
        raise InputError(path, f"not a usable detector profile: {_why(error)}") from None
    profile.check(path)
    return profile


def write_profile(path: str | os.PathLike[str], profile: DetectorProfile) -> None:
    """Write ``profile`` to ``path`` as JSON, atomically."""
    profile.check(path)
    atomic_write_text(path, json.dumps(_to_dict(profile), indent=1) + "\n")


def _why(error: Exception) -> str:
    if isinstance(error, KeyError):
        return f"missing {error.args[0]!r}"
    return str(error).splitlines()[0] if str(error) else type(error).__name__


def _array(value: Any, name: str) -> NDArray[np.float64]:
    array = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} holds a value that is not a finite number")
    return array


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a number")
    return float(value)


def _from_dict(data: dict[str, Any]) -> DetectorProfile:
    detector = data["detector"]
    if not isinstance(detector, str):
        raise ValueError("detector must be a string")
    events = data["events"]
    quantiles = data["score_quantiles"]
    measured_on = data.get("measured_on", {})
    if not isinstance(events, dict) or not isinstance(quantiles, dict):
        raise ValueError("events and score_quantiles must be objects")
    return DetectorProfile(
        detector=detector,
        view_angle_edges_rad=_array(data["view_angle_edges_rad"], "view_angle_edges_rad"),
        offset_m=_array(data["offset_m"], "offset_m"),
        sigma_px=_array(data["sigma_px"], "sigma_px"),
        tail_share=_array(data["tail_share"], "tail_share"),
        tail_scale=_array(data["tail_scale"], "tail_scale"),
        joint_noise_frames=_number(data["joint_noise_frames"], "joint_noise_frames"),
        hand_shift_px=_array(data["hand_shift_px"], "hand_shift_px"),
        hand_shift_frames=_number(data["hand_shift_frames"], "hand_shift_frames"),
        events={name: _chain(events[name], name) for name in EVENTS},
        score_levels=_array(data["score_levels"], "score_levels"),
        score_quantiles={
            name: _array(quantiles[name], f"score_quantiles.{name}")
            for name in ("correct", "wrong")
        },
        measured_on=measured_on if isinstance(measured_on, dict) else {},
        pressing_offset_m=(
            _array(data["pressing_offset_m"], "pressing_offset_m")
            if "pressing_offset_m" in data
            else None
        ),
        pressing_reach_m=(
            _number(data["pressing_reach_m"], "pressing_reach_m")
            if "pressing_reach_m" in data
            else None
        ),
    )


def _chain(data: Any, name: str) -> EventChain:
    if not isinstance(data, dict):
        raise ValueError(f"events.{name} must be an object")
    return EventChain(
        enter=_array(data["enter"], f"events.{name}.enter"),
        mean_run_frames=_number(data["mean_run_frames"], f"events.{name}.mean_run_frames"),
        share=_array(data["share"], f"events.{name}.share"),
    )


def _to_dict(p: DetectorProfile) -> dict[str, Any]:
    def rounded(array: NDArray[np.float64], digits: int) -> Any:
        return np.round(np.asarray(array, dtype=np.float64), digits).tolist()

    return {
        "format": FORMAT,
        "version": VERSION,
        "detector": p.detector,
        "view_angle_edges_rad": rounded(p.view_angle_edges_rad, 6),
        "offset_m": rounded(p.offset_m, 6),
        "sigma_px": rounded(p.sigma_px, 3),
        "tail_share": rounded(p.tail_share, 4),
        "tail_scale": rounded(p.tail_scale, 3),
        "joint_noise_frames": round(p.joint_noise_frames, 3),
        "hand_shift_px": rounded(p.hand_shift_px, 3),
        "hand_shift_frames": round(p.hand_shift_frames, 3),
        "events": {
            name: {
                "enter": rounded(chain.enter, 6),
                "mean_run_frames": round(chain.mean_run_frames, 3),
                "share": rounded(chain.share, 5),
            }
            for name, chain in p.events.items()
        },
        "score_levels": rounded(p.score_levels, 4),
        "score_quantiles": {name: rounded(v, 4) for name, v in p.score_quantiles.items()},
        "measured_on": p.measured_on,
        **(
            {}
            if p.pressing_offset_m is None
            else {"pressing_offset_m": rounded(p.pressing_offset_m, 6)}
        ),
        **(
            {}
            if p.pressing_reach_m is None
            else {"pressing_reach_m": round(float(p.pressing_reach_m), 6)}
        ),
    }
